"""One validation vocabulary: a bad parameter value is a configuration error (exit 2)
wherever it is caught, a bad value read from a file an input error (exit 1)."""
import ast
from pathlib import Path

import numpy as np
import pytest

from vibroelasto import cli
from vibroelasto._util.validate import (check_integer, check_option, check_positive,
                                        check_range)
from vibroelasto.errors import ConfigError, InputError, PhysicalRangeError
from vibroelasto.identification import IdentificationParams
from vibroelasto.pipeline.config import ImageParams, IngestParams
from vibroelasto.tracking import TrackingParams

PACKAGE = Path(__file__).resolve().parents[1] / "vibroelasto"


@pytest.mark.parametrize("make", [
    lambda: IdentificationParams(min_coherence=2),       # a range check
    lambda: IdentificationParams(n_reference=0),         # an integer check
    lambda: IdentificationParams(method="fem-3d"),          # an option check
    lambda: TrackingParams(overlap=1.0),
    lambda: TrackingParams(chunk_frames=2.5),
    lambda: TrackingParams(window_m=float("nan")),
    lambda: ImageParams(dpi=True),
    lambda: IngestParams(dtype="int8"),
])
def test_a_bad_parameter_is_a_configuration_error_whichever_check_finds_it(make):
    with pytest.raises(ConfigError) as err:
        make()
    assert not isinstance(err.value, InputError)


def test_the_same_exit_code_for_every_bad_parameter_value(tmp_path, capsys):
    codes = set()
    for setting in ("identify.tf.min_coherence=2", "identify.tf.n_reference=0",
                    "identify.method='fem-3d'", "track.overlap=1.0"):
        codes.add(cli.main(["config", "--set", setting]))
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "configuration error" in err
    assert codes == {2}


def test_a_bad_value_in_a_file_is_an_input_error():
    with pytest.raises(PhysicalRangeError, match=r"scan\.h5: speed_of_sound_m_s=15"):
        check_range("speed_of_sound_m_s", 15.0, 300.0, 3000.0, where="scan.h5",
                    error=PhysicalRangeError)


def test_messages_name_the_value_and_the_rule():
    with pytest.raises(ConfigError, match=r"^mode='acumulate' must be one of accumulate, "
                                          r"reference \(did you mean 'accumulate'\?\)$"):
        check_option("mode", "acumulate", ("accumulate", "reference"))
    with pytest.raises(ConfigError, match=r"^overlap=1\.0 must be in \[0, 1\)$"):
        check_range("overlap", 1.0, 0.0, 1.0, hi_open=True)
    with pytest.raises(ConfigError, match=r"^cutoff_hz=-1\.0 must be > 0; in Hz$"):
        check_positive("cutoff_hz", -1, fix="in Hz")
    with pytest.raises(ConfigError, match=r"^x=True must be a real number"):
        check_positive("x", True)


@pytest.mark.parametrize("value", [True, 2.5, "3", float("inf"), None])
def test_integer_check_refuses_what_is_not_a_whole_number(value):
    with pytest.raises(ConfigError, match="must be an integer"):
        check_integer("n", value)


def test_integer_check_takes_whole_numbers_and_bounds():
    assert check_integer("n", 3.0) == 3 and check_integer("n", np.int64(4)) == 4
    with pytest.raises(ConfigError, match=r"n=0 must be >= 1"):
        check_integer("n", 0, minimum=1)
    with pytest.raises(ConfigError, match=r"n=9 must be <= 8"):
        check_integer("n", 9, maximum=8)


def _docstrings(tree) -> set:
    """The ids of the docstring constants of a module's tree (an example there may quote a
    message; it does not write one)."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) \
                and node.body and isinstance(node.body[0], ast.Expr) \
                and isinstance(node.body[0].value, ast.Constant):
            out.add(id(node.body[0].value))
    return out


def test_no_hand_written_option_messages_in_the_package():
    # every "must be one of" message comes from check_option
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        if path.name == "validate.py":
            continue
        tree = ast.parse(path.read_text(encoding="utf-8"))
        docs = _docstrings(tree)
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and isinstance(node.value, str) \
                    and "must be one of" in node.value and id(node) not in docs:
                found.append(f"{path.relative_to(PACKAGE)}:{node.lineno}")
    assert not found
