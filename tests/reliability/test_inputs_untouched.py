"""Outputs never touch inputs: every file an input consists of (a header's data files, a
LIST's or pattern's members, a sequence's members, the sidecar found beside the input), by
path, hard link and symbolic link, is refused as an output by every command that writes,
before any work (docs/FORMATS.md, "Output paths"). The in-process tests check the list of
files and the rule; the sweep runs each case as the command in a child process under
limits (checks.run_limited) and asserts exit 2, one line, the inputs' bytes unchanged and
nothing left behind."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

from vibroelasto import testing as fx
from vibroelasto._util.outputs import check_output_file, check_output_folder
from vibroelasto.errors import ConfigError
from vibroelasto.io.inputs import input_files

from .checks import run_limited, sha, temporaries

ROOT = Path(__file__).resolve().parents[2]
META = ["--center-frequency", "5e6", "--frame-rate", "100"]
RF = fx.example_rf(4, 8, 64, seed=2)


def _inputs(d: Path) -> Path:
    """A single-file header, a pattern header, a LIST header (4 frames each), a sidecar
    beside the first, and a folder of three one-frame .mha files."""
    fx.write_metaimage_fixture(d / "s.mhd", RF)
    fx.write_metaimage_fixture(d / "p.mhd", RF, data="pattern")
    fx.write_metaimage_fixture(d / "l.mhd", RF, data="list")
    (d / "s.toml").write_text("center_frequency_hz = 5e6\n")
    (d / "seq").mkdir()
    for k in range(3):
        fx.write_metaimage_fixture(d / "seq" / f"f{k}.mha", RF[k:k + 2], data="local")
    return d


def test_every_file_of_an_input_is_listed(tmp_path):
    d = _inputs(tmp_path)
    # the files are the fixture writer's (testing.write_metaimage_fixture): by construction
    assert {p.name for p, _ in input_files(d / "s.mhd").files} == {"s.mhd", "s.raw", "s.toml"}
    assert [p.name for p, _ in input_files(d / "p.mhd").files] == \
        ["p.mhd", "p_01.raw", "p_02.raw", "p_03.raw", "p_04.raw"]
    assert [p.name for p, _ in input_files(d / "l.mhd").files] == \
        ["l.mhd", "l_01.raw", "l_02.raw", "l_03.raw", "l_04.raw"]
    seq = input_files(d / "seq")
    assert [p.name for p, _ in seq.files] == ["f0.mha", "f1.mha", "f2.mha"]
    assert seq.folders == (d / "seq",)
    glob_in = input_files(str(d / "seq" / "f*.mha"))
    assert len(glob_in.files) == 3 and glob_in.patterns == (str(d / "seq" / "f*.mha"),)


def test_a_header_that_cannot_be_parsed_is_only_itself(tmp_path):
    (tmp_path / "bad.mhd").write_text("NDims = 3\n")     # no ElementDataFile
    assert [p.name for p, _ in input_files(tmp_path / "bad.mhd").files] == ["bad.mhd"]


@pytest.mark.parametrize("how", ["path", "hard link", "symbolic link"])
def test_a_data_file_is_refused_by_path_and_by_link(tmp_path, how):
    d = _inputs(tmp_path)
    target = d / "p_03.raw"
    if how != "path":
        target = d / "other.raw"
        (os.link if how == "hard link" else os.symlink)(d / "p_03.raw", target)
    with pytest.raises(ConfigError, match="is a data file of the input .*p.mhd: writing it "
                                          "would replace the input"):
        check_output_file(target, inputs=input_files(d / "p.mhd").files)


def test_a_new_file_joining_a_folder_or_a_pattern_is_refused(tmp_path):
    d = _inputs(tmp_path)
    seq = input_files(d / "seq")
    with pytest.raises(ConfigError, match="inside the input folder"):
        check_output_file(d / "seq" / "new.h5", inputs=seq.files, input_folders=seq.folders)
    pattern = input_files(str(d / "seq" / "f*.mha"))
    with pytest.raises(ConfigError, match="matched by the input pattern"):
        check_output_file(d / "seq" / "f9.mha", inputs=pattern.files,
                          input_patterns=pattern.patterns)
    # a file the pattern does not match may be written beside its members
    assert check_output_file(d / "seq" / "rf.h5", inputs=pattern.files,
                             input_patterns=pattern.patterns) == d / "seq" / "rf.h5"


def test_an_output_folder_inside_an_input_folder_is_refused(tmp_path):
    d = _inputs(tmp_path)
    with pytest.raises(ConfigError, match="inside the input folder"):
        check_output_folder(d / "seq" / "a" / "b", inputs=[d / "seq"])
    assert check_output_folder(d / "elsewhere", inputs=[d / "seq"]) == d / "elsewhere"


# -- the sweep: each command in a child process under limits --------------------------------
# (id, arguments with {d} the folder of the inputs, a fragment of the one line)
SWEEP = [
    ("convert onto the data file", ["convert", "{d}/s.mhd", "{d}/s.raw"], "a data file of"),
    ("track onto the data file", ["track", "{d}/s.mhd", "--out", "{d}/s.raw"],
     "a data file of"),
    ("convert onto a pattern's file", ["convert", "{d}/p.mhd", "{d}/p_02.raw"],
     "a data file of"),
    ("convert onto a LIST's file", ["convert", "{d}/l.mhd", "{d}/l_04.raw"], "a data file of"),
    ("convert onto a folder's member", ["convert", "{d}/seq", "{d}/seq/f1.mha"],
     "a member of the input"),
    ("convert onto a glob's member", ["convert", "{d}/seq/f*.mha", "{d}/seq/f2.mha"],
     "a member of the input"),
    ("convert to a name the glob matches", ["convert", "{d}/seq/f*.mha", "{d}/seq/f7.mha"],
     "matched by the input pattern"),
    ("track into the input folder", ["track", "{d}/seq", "--out", "{d}/seq/f9.mha"],
     "inside the input folder"),
    ("convert onto the sidecar", ["convert", "{d}/s.mhd", "{d}/s.toml"], "the sidecar read"),
    ("sidecar template onto the sidecar", ["info", "{d}/s.mhd", "--sidecar-template",
                                           "{d}/s.toml"], "the sidecar read"),
    ("convert onto a hard link to a member", ["convert", "{d}/seq", "{d}/hard.mha"],
     "a member of the input"),
    ("run into the sequence folder", ["run", "{d}/seq", "--out", "{d}/seq/out"],
     "inside the input folder"),
    ("batch of sequences into one", ["batch", "{d}/seq", "--sequences", "--out",
                                     "{d}/seq/out"], "inside the input folder"),
    # test_a_data_file_is_refused_by_path_and_by_link, as the commands meet it
    ("convert onto a hard link to a pattern's file", ["convert", "{d}/p.mhd", "{d}/hard.raw"],
     "a data file of"),
    ("track onto a symbolic link to a LIST's file", ["track", "{d}/l.mhd", "--out",
                                                     "{d}/soft.raw"], "a data file of"),
    ("convert onto a hard link to the sidecar", ["convert", "{d}/s.mhd", "{d}/side.toml"],
     "the sidecar read"),
    # run_scan's own check (tests/pipeline/test_run_outputs.py), which run relies on
    ("run with a data file linked as its product", ["run", "{d}/s.mhd", "--out", "{d}/out"],
     "a data file of the input"),
    ("run with its configuration linked as a product", ["run", "{d}/p.mhd", "--out",
                                                        "{d}/out2", "--config", "{d}/c.toml"],
     "the configuration file"),
    ("run with --sidecar linked as a product", ["run", "{d}/p.mhd", "--out", "{d}/out2",
                                                "--sidecar", "{d}/given.toml"], "the sidecar"),
]


def _links(d: Path) -> None:
    """Links into the inputs of ``_inputs(d)`` the sweep's cases write onto: a member's and
    a pattern's data file by hard link, a LIST's by symbolic link, the sidecar by hard
    link; in out/ a data file as a run's product; in out2/ a configuration file and a
    sidecar given by flag, each as a product."""
    os.link(d / "seq" / "f0.mha", d / "hard.mha")
    os.link(d / "p_03.raw", d / "hard.raw")
    os.symlink(d / "l_02.raw", d / "soft.raw")
    os.link(d / "s.toml", d / "side.toml")
    (d / "out").mkdir()
    os.link(d / "s.raw", d / "out" / "displacement.h5")
    (d / "out2").mkdir()
    (d / "c.toml").write_text("[image]\ndpi = 30\n")
    os.link(d / "c.toml", d / "out2" / "report.html")
    (d / "given.toml").write_text("center_frequency_hz = 5e6\n")
    os.link(d / "given.toml", d / "out2" / "bmode.png")


@pytest.mark.slow
@pytest.mark.parametrize("argv, fragment", [c[1:] for c in SWEEP], ids=[c[0] for c in SWEEP])
def test_no_command_writes_over_a_file_of_its_input(tmp_path, argv, fragment):
    d = _inputs(tmp_path)
    _links(d)
    files = sorted(p for p in d.rglob("*") if p.is_file())
    before = {p: sha(p) for p in files}
    res = run_limited([a.format(d=d) for a in argv] + META, cwd=ROOT, timeout=60)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in res.stderr, res.stderr
    assert "configuration error" in lines[0] and fragment in lines[0]
    assert {p: sha(p) for p in files} == before
    assert sorted(p for p in d.rglob("*")) == sorted(set(files) | {p.parent for p in files
                                                                     if p.parent != d})
    assert temporaries(d) == []
