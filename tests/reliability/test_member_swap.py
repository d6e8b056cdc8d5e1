"""Containment for the whole read (issue 25, item 3): a member of a frame sequence swapped
after the scan was opened, for a symbolic link to a file outside the input or for a FIFO,
is never read. MetaImage data are reopened for each block of frames, by a non-blocking open
checked by descriptor against the file first opened; the other formats hold their file
open. Each swap happens in-process between opening the scan and converting it, so nothing
waits on timing."""
from __future__ import annotations

import os

import numpy as np
import pytest

from vibroelasto import testing as fx
from vibroelasto.errors import CorruptFileError
from vibroelasto.io.native import write_native
from vibroelasto.io.readers import read_rf

from .checks import temporaries

RF = fx.example_rf(3, 8, 64, seed=5)          # 3 frames, one per member
OUTSIDE = fx.example_rf(1, 8, 64, seed=6)     # what a swapped-in link would show
OPTS = dict(center_frequency_hz=5e6, frame_rate_hz=100.0)


def _mha_members(d):
    d.mkdir()
    for k in range(3):
        fx.write_metaimage_fixture(d / f"f{k}.mha", RF[k:k + 1], data="local")
    return d


def _swap(member, how, outside):
    member.unlink()
    if how == "link":
        member.symlink_to(outside)
    else:
        os.mkfifo(member)


@pytest.mark.parametrize("how", ["link", "fifo"])
def test_a_metaimage_member_swapped_after_opening_is_never_read(tmp_path, how):
    seq = _mha_members(tmp_path / "seq")
    outside = fx.write_metaimage_fixture(tmp_path / "outside.mha", OUTSIDE, data="local")
    out = tmp_path / "out"
    out.mkdir()
    with read_rf(seq, **OPTS) as scan:
        _swap(seq / "f2.mha", how, outside)
        with pytest.raises(CorruptFileError, match=r"f2\.mha.*was replaced after the scan "
                                                   r"was opened.*nothing of it is read"):
            write_native(out / "rf.h5", scan)
    assert sorted(os.listdir(out)) == [] and temporaries(tmp_path) == []


def test_a_metaimage_member_left_alone_reads_as_written(tmp_path):
    # the control: the same read without the swap gives the frames written
    seq = _mha_members(tmp_path / "seq")
    with read_rf(seq, **OPTS) as scan:
        np.testing.assert_array_equal(scan.frames(0, 3), RF.astype("<f4"))


@pytest.mark.parametrize("how", ["link", "fifo"])
def test_a_reopened_member_swapped_after_opening_is_refused(tmp_path, how):
    # a sequence holds one member file open at a time: the others are opened again when
    # their frames are read, and must be the files first opened
    seq = tmp_path / "seq"
    seq.mkdir()
    rf = fx.example_rf(4, 8, 64, seed=7)
    for k in range(2):
        fx.write_npz_fixture(seq / f"f{k}.npz", rf[2 * k:2 * k + 2], fx.EXAMPLE_METADATA)
    outside = fx.write_npz_fixture(tmp_path / "outside.npz", rf[:2] * 0 + 1,
                                   fx.EXAMPLE_METADATA)
    with read_rf(seq) as scan:
        np.testing.assert_array_equal(scan.frames(0, 2), rf[:2])
        _swap(seq / "f1.npz", how, outside)
        with pytest.raises(CorruptFileError, match=r"f1\.npz.*was replaced after the scan "
                                                   r"was opened"):
            scan.frames(2, 4)
