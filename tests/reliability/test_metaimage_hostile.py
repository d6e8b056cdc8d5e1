"""Hostile MetaImage headers: a few bytes never buy memory or time (docs/FORMATS.md,
"MetaImage", "Ceilings"). The header is bounded in bytes and parsed in linear time; a
pattern or LIST is counted against DimSize before any name is built and names each file
once; compressed data are held against the array limit in total and inflated as read;
messages echo values cut short. The sweep at the end runs the cases as ``info`` in a child
process under limits (address space, file size, CPU time)."""
from __future__ import annotations

import os
import resource
import subprocess
import sys
import tracemalloc
import zlib
from pathlib import Path

import numpy as np
import pytest

from vibroelasto import testing as fx
from vibroelasto.errors import InputError, SchemaError
from vibroelasto.io.limits import LimitExceededError
from vibroelasto.io.metaimage import INFLATE_BLOCK_BYTES, open_part, read_header
from vibroelasto.io.readers import read_rf

from .checks import LIMIT_AS_BYTES, LIMIT_FILE_BYTES, one_line, sha, temporaries

ROOT = Path(__file__).resolve().parents[2]
RF = fx.example_rf(4, 8, 64, seed=4)          # 4 frames of 8 lines x 64 float32: 2048 B each
HEAD = ("ObjectType = Image\nNDims = 3\nDimSize = 8 64 4\nElementType = MET_FLOAT\n"
        "ElementSpacing = 0.3 0.0192 1\n")


def _header(d: Path, text: str, name="h.mhd") -> Path:
    (d / name).write_bytes(text.encode("utf-8") if isinstance(text, str) else text)
    return d / name


def test_a_pattern_of_a_trillion_names_is_counted_not_built(tmp_path):
    path = _header(tmp_path, HEAD + "ElementDataFile = f%d.raw 0 1000000000000\n")
    with pytest.raises(SchemaError, match=r"names 1,000,000,000,001 files, DimSize implies "
                                          r"4 frames"):
        read_header(path)


@pytest.mark.parametrize("data, fragment", [
    ("f%.0s.raw 1 4 1", "names the data file f.raw twice (frames 0 and 1)"),
    ("LIST\na.raw\nb.raw\na.raw\nc.raw", "names the data file a.raw twice (frames 0 and 2)"),
    ("LIST\na.raw\n./a.raw\nb.raw\nc.raw", "a.raw (file 1) is a.raw (file 0)"),
])
def test_a_file_named_twice_is_refused(tmp_path, data, fragment):
    for n in "abc":
        (tmp_path / f"{n}.raw").write_bytes(bytes(2048))
    path = _header(tmp_path, HEAD + f"ElementDataFile = {data}\n")
    with pytest.raises(SchemaError, match="each frame is a file of its own") as e:
        open_part(path)
    assert fragment in str(e.value)


def test_a_header_past_its_byte_limit_is_refused(tmp_path, monkeypatch):
    monkeypatch.setenv("VIBROELASTO_LIMIT_HEADER_BYTES", str(1 << 20))
    # a LIST followed by 2 MiB of names, and a 2 MiB line without an end
    listed = _header(tmp_path, HEAD + "ElementDataFile = LIST\n" + "x.raw\n" * ((2 << 20) // 6))
    long_line = _header(tmp_path, "ObjectType = " + "x" * (2 << 20), name="g.mhd")
    for path in (listed, long_line):
        with pytest.raises(LimitExceededError, match="VIBROELASTO_LIMIT_HEADER_BYTES=1,048,576"):
            read_header(path)


def test_bytes_after_a_single_data_file_are_not_read(tmp_path, monkeypatch):
    # the junk is 4x the header limit: read, it would be refused; it is not read at all
    monkeypatch.setenv("VIBROELASTO_LIMIT_HEADER_BYTES", str(1 << 20))
    (tmp_path / "d.raw").write_bytes(np.ascontiguousarray(RF.transpose(0, 2, 1))
                                     .astype("<f4").tobytes())
    path = _header(tmp_path, (HEAD + "ElementDataFile = d.raw\n").encode() + bytes(4 << 20))
    assert read_header(path).data_files == (tmp_path / "d.raw",)


def test_compressed_data_are_held_against_the_limit_in_total(tmp_path, monkeypatch):
    fx.write_metaimage_fixture(tmp_path / "c.mhd", RF, data="pattern", compressed=True)
    # each file inflates to 2048 bytes (8 x 64 float32), the four to 8192 (construction)
    monkeypatch.setenv("VIBROELASTO_LIMIT_ARRAY_BYTES", "4096")
    with pytest.raises(LimitExceededError, match=r"the compressed data of 4 frames .* in 4 "
                                                 r"files\) declares 8,192 bytes"):
        open_part(tmp_path / "c.mhd")
    monkeypatch.setenv("VIBROELASTO_LIMIT_ARRAY_BYTES", "8192")
    np.testing.assert_array_equal(open_part(tmp_path / "c.mhd").frames[0:4],
                                  RF.astype("<f4"))


def test_a_huge_file_holding_a_short_stream_is_not_read_whole(tmp_path):
    blob = zlib.compress(np.ascontiguousarray(RF.transpose(0, 2, 1)).astype("<f4").tobytes())
    raw = tmp_path / "z.raw"
    raw.write_bytes(blob)
    os.truncate(raw, 256 << 20)                     # a sparse 256 MiB tail after the stream
    path = _header(tmp_path, HEAD + "CompressedData = True\nElementDataFile = z.raw\n")
    tracemalloc.start()
    try:
        part = open_part(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    np.testing.assert_array_equal(part.frames[0:4], RF.astype("<f4"))
    # read a block at a time: a few blocks and the 8 kB inflated, not the 256 MiB file
    assert peak < 4 * INFLATE_BLOCK_BYTES


@pytest.mark.parametrize("edit, fragment", [
    ({"NDims": ""}, "header NDims = '', DimSize = '8 64 4': expected 2 or 3 dimensions"),
    ({"DimSize": "8 64 " + "9" * 5000}, "(5005 characters) must be integers"),
    ({"HeaderSize": "-2"}, "HeaderSize = -2 must be >= 0 (bytes before the data) or -1"),
])
def test_messages_name_the_field_cut_short(tmp_path, edit, fragment):
    fx.write_metaimage_fixture(tmp_path / "s.mhd", RF, extra=edit)
    with pytest.raises(InputError) as e:
        read_rf(tmp_path / "s.mhd", center_frequency_hz=5e6, frame_rate_hz=100.0)
    assert fragment in str(e.value) and len(str(e.value)) < 400


def test_a_data_file_name_is_read_as_utf8(tmp_path):
    disk = np.ascontiguousarray(RF.transpose(0, 2, 1)).astype("<f4").tobytes()
    (tmp_path / "dé.raw").write_bytes(disk)
    path = _header(tmp_path, HEAD + "ElementDataFile = dé.raw\n")
    with read_rf(path, center_frequency_hz=5e6, frame_rate_hz=100.0) as scan:
        np.testing.assert_array_equal(scan.frames(0, 4), RF.astype("<f4"))


# -- the sweep: info in a child process under limits ----------------------------------------
LIMIT_CPU_SECONDS = 20


def _run_info(path: Path, *extra):
    def limits():
        resource.setrlimit(resource.RLIMIT_AS, (LIMIT_AS_BYTES, LIMIT_AS_BYTES))
        resource.setrlimit(resource.RLIMIT_FSIZE, (LIMIT_FILE_BYTES, LIMIT_FILE_BYTES))
        resource.setrlimit(resource.RLIMIT_CPU, (LIMIT_CPU_SECONDS, LIMIT_CPU_SECONDS))

    return subprocess.run([sys.executable, "-m", "vibroelasto", "info", str(path), *extra,
                           "--center-frequency", "5e6", "--frame-rate", "100"],
                          capture_output=True, text=True, timeout=120, cwd=ROOT,
                          preexec_fn=limits)


def _quadratic(d):       # 100 kB of blanks inside a value: 57 s with a lazy regex
    return _header(d, HEAD + "Offset = 0" + " " * 100_000 + "1\nElementDataFile = d.raw\n")


def _million_missing(d):
    return _header(d, HEAD.replace("8 64 4", "8 64 1000000") + "ElementDataFile = LIST\n"
                   + "".join(f"m{k}.raw\n" for k in range(1_000_000)))


def _listed_twice(d, second):
    for n in "abc":
        (d / f"{n}.raw").write_bytes(bytes(2048))
    return _header(d, HEAD + f"ElementDataFile = LIST\na.raw\n{second}\nb.raw\nc.raw\n")


SWEEP = [
    ("a trillion-name pattern", lambda d: _header(
        d, HEAD + "ElementDataFile = f%d.raw 0 1000000000000\n"), 1, "DimSize implies 4"),
    ("one file a million times", lambda d: _header(
        d, HEAD.replace("8 64 4", "8 64 1000000") + "ElementDataFile = f%.0s.raw 1 1000000 1\n"),
     1, "twice"),
    ("blanks in a value", _quadratic, 1, "d.raw (frames 0-3) named by h.mhd does not exist"),
    ("a million missing names", _million_missing, 1, "m0.raw (frame 0) named by h.mhd does not"),
    # test_a_file_named_twice_is_refused, as the command meets them
    ("a LIST naming a file twice", lambda d: _listed_twice(d, "a.raw"), 1,
     "names the data file a.raw twice (frames 0 and 1)"),
    ("a LIST naming a file twice by another path", lambda d: _listed_twice(d, "./a.raw"), 1,
     "a.raw (file 1) is a.raw (file 0)"),
]


@pytest.mark.slow
@pytest.mark.parametrize("build, code, fragment", [c[1:] for c in SWEEP],
                         ids=[c[0] for c in SWEEP])
def test_info_on_a_hostile_header_under_limits(tmp_path, build, code, fragment):
    path = build(tmp_path)
    before, names = sha(path), sorted(os.listdir(tmp_path))
    res = _run_info(path)
    assert res.returncode == code, res.stderr
    assert fragment in one_line(res.stderr)
    assert sha(path) == before and sorted(os.listdir(tmp_path)) == names
    assert temporaries(tmp_path) == []
