"""What a command says (issue 25, item 6): control characters escaped on stdout as on
stderr, the right reason for a MetaImage among `.npz` files, `batch --sequences` taking
folders only, and the cause of a number too long to read."""
from __future__ import annotations

import json
import os

import pytest

from vibroelasto import testing as fx
from vibroelasto.cli import main
from vibroelasto.errors import SchemaError
from vibroelasto.io.readers import read_rf

from .checks import one_line

ESC_NAME = "a\x1b[31mred\x07.npz"       # ESC [31m recolours a terminal; BEL rings it


def _npz(path):
    return fx.write_npz_fixture(path, fx.example_rf(2, 4, 128, seed=1), fx.EXAMPLE_METADATA)


def test_info_escapes_the_control_characters_of_a_member_name(tmp_path, capsys):
    seq = tmp_path / "seq"
    seq.mkdir()
    _npz(seq / ESC_NAME)
    _npz(seq / "b.npz")
    assert main(["info", str(seq)]) == 0
    out = capsys.readouterr().out
    assert "\x1b" not in out and "\x07" not in out
    assert f"files: {seq}/a\\x1b[31mred\\x07.npz ... {seq}/b.npz" in out


def test_a_message_on_stderr_escapes_them_too(tmp_path, capsys):
    path = tmp_path / "gone\x1b]0;title\x07.npz"       # OSC 0: would retitle the terminal
    assert main(["info", str(path)]) == 1
    line = one_line(capsys.readouterr().err)
    assert "\x1b" not in line and "gone\\x1b]0;title\\x07.npz" in line


def test_json_output_stays_json_with_a_del_in_a_name(tmp_path, capsys):
    from vibroelasto.cli._boundary import boundary
    from vibroelasto.cli._common import print_json

    with boundary():
        print_json({"file": "a\x7fb\x1bc"})
    # json.dumps escapes ESC itself; DEL is written as JSON writes the others
    assert json.loads(capsys.readouterr().out) == {"file": "a\x7fb\x1bc"}


def test_a_metaimage_among_npz_files_is_refused_for_what_it_is(tmp_path):
    seq = tmp_path / "mix"
    seq.mkdir()
    _npz(seq / "a.npz")
    fx.write_metaimage_fixture(seq / "b.mha", fx.example_rf(2, 4, 128, seed=1))
    with pytest.raises(SchemaError, match=r"b\.mha: a MetaImage file among npz files "
                                          r"\(.*a\.npz \.\.\.\): a MetaImage header holds the "
                                          r"sample spacing in mm") as err:
        read_rf(seq)
    assert "differs" not in str(err.value)


def test_batch_sequences_takes_the_folders_a_glob_matches_and_no_loose_file(tmp_path):
    from vibroelasto.pipeline.batch import expand_inputs

    for name in ("s1", "s2"):
        (tmp_path / name).mkdir()
        _npz(tmp_path / name / "f1.npz")
    _npz(tmp_path / "loose.npz")
    (tmp_path / "notes.txt").write_text("not a scan")
    got = expand_inputs([str(tmp_path / "*") + "/"], sequences=True)
    assert [p.name for p in got] == ["s1", "s2"]


def test_batch_sequences_over_files_alone_is_refused_and_makes_no_folder(tmp_path, capsys):
    _npz(tmp_path / "loose.npz")
    out = tmp_path / "out"
    assert main(["batch", str(tmp_path / "*.npz"), "--sequences", "--out", str(out),
                 "--no-progress"]) == 2
    assert one_line(capsys.readouterr().err).endswith(
        "matches 1 file(s) and no folder: with --sequences each folder is one scan; leave "
        "out --sequences to run each file as a scan")
    assert sorted(os.listdir(tmp_path)) == ["loose.npz"]


@pytest.mark.parametrize("field", ["DimSize = 4 {n} 2", "ElementDataFile = f%d.raw 0 {n}"])
def test_a_number_past_the_int_digit_limit_is_named(tmp_path, field):
    # Python refuses int() of more than sys.get_int_max_str_digits() digits (4300 by default)
    big = "9" * 5000
    head = ["ObjectType = Image", "NDims = 3", "DimSize = 4 8 2", "ElementType = MET_SHORT",
            "ElementSpacing = 0.3 0.0192 1", "ElementDataFile = s.raw"]
    key = field.split(" = ")[0]
    head = [h for h in head if not h.startswith(key)] + [field.format(n=big)]
    head.sort(key=lambda h: h.startswith("ElementDataFile"))
    path = tmp_path / "s.mhd"
    path.write_text("\n".join(head) + "\n")
    (tmp_path / "s.raw").write_bytes(bytes(4 * 8 * 2 * 2))
    with pytest.raises(SchemaError, match=r"a number of 5,000 digits, longer than the 4,300 "
                                          r"digits an integer may have \(Python's int-digit "
                                          r"limit\)") as err:
        read_rf(path)
    assert len(str(err.value)) < 400          # the value itself is cut short
