"""What a command's start-up imports: the heavy libraries only where they are used.

Each case runs in a fresh interpreter and reads ``sys.modules`` (deterministic: nothing
here is timed; benchmarks/compile.py prints the times)."""
import json
import subprocess
import sys

import pytest

HEAVY = ("numba", "scipy.sparse", "matplotlib", "skfem", "dask")


def loaded(code: str, names=HEAVY) -> list:
    """The modules of ``names`` that are in ``sys.modules`` after ``code`` runs."""
    probe = (f"import sys\n{code}\nimport json\n"
             f"print(json.dumps([m for m in {list(names)!r} if m in sys.modules]))")
    out = subprocess.run([sys.executable, "-c", probe], check=True, capture_output=True,
                         text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def test_the_command_line_package_imports_no_heavy_library():
    assert loaded("import vibroelasto.cli") == []


def test_the_list_of_commands_imports_no_stage_and_no_numerics():
    # `vibroelasto --help` (and --version, an unknown command) lists each command by its
    # HELP line alone: not even NumPy is loaded
    code = ("from vibroelasto.cli import main\n"
            "try:\n    main(['--help'])\nexcept SystemExit:\n    pass")
    assert loaded(code, HEAVY + ("numpy", "scipy", "h5py", "vibroelasto.tracking",
                                 "vibroelasto.io", "vibroelasto.pipeline")) == []


@pytest.mark.parametrize("code", ["import vibroelasto.tracking",
                                  "from vibroelasto.tracking.params import TrackingParams",
                                  "import vibroelasto.cli.track",
                                  "import vibroelasto.cli.identify"])
def test_parameters_and_command_modules_load_without_numba(code):
    # the kernels are imported where a tracker first runs them
    assert loaded(code) == []


def test_the_top_level_help_lists_every_command_with_its_line():
    # the short listing holds what each module's own registration says
    from vibroelasto.cli import COMMAND_MODULES, build_parser

    full = build_parser()
    short = build_parser(["--help"])
    lines = lambda p: {a.dest: a.help for a in p._subparsers._group_actions[0]._choices_actions}
    assert lines(short) == lines(full)
    assert list(lines(full)) == [c for names in COMMAND_MODULES.values() for c in names]


def _quiet(argv: list) -> str:
    """Code that runs ``vibroelasto ARGV`` with its output (and its exit) swallowed."""
    return ("import contextlib, io\nfrom vibroelasto.cli import main\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n"
            f"    try:\n        main({argv!r})\n    except SystemExit:\n        pass")


def test_the_configuration_loader_builds_every_section_without_scipy_signal_or_numba():
    # every stage command reads the whole configuration before it starts; the identify
    # section's defaults are plain values, its spectra (scipy.signal) are imported where
    # they are estimated
    code = "from vibroelasto.pipeline.config import load_config\nload_config()"
    assert loaded(code, HEAVY + ("scipy.signal",)) == []


@pytest.mark.parametrize("argv", [["track", "--help"], ["identify", "--help"],
                                  ["run", "--help"], ["config", "--dump-defaults"]])
def test_a_commands_help_and_the_defaults_import_no_numba_and_no_scipy_signal(argv):
    assert loaded(_quiet(argv), HEAVY + ("scipy.signal",)) == []


def test_opening_a_native_file_imports_no_numba(tmp_path):
    # the checksum kernel (io/_fletcher.py) is imported where a frame is first read
    from vibroelasto.io.native import write_native
    from vibroelasto.testing import small_scan

    path = tmp_path / "two.h5"
    write_native(path, small_scan(n_frames=2, n_lines=4, n_samples=256))
    code = (f"import vibroelasto as ve\nwith ve.read_rf({str(path)!r}) as scan:\n"
            "    scan.n_frames")
    assert loaded(code) == []
    # and reading a frame does import it: the case above is not vacuous
    assert loaded(code + "\n    scan.frames(0, 1)", ("numba",)) == ["numba"]
