"""New HDF5 files written through GuardedFile: HDF5 never sees a failed write, a short
write is completed, a Ctrl-C inside a write is remembered, and the file is the same HDF5
file the library's own driver writes."""
import errno
import os

import h5py
import numpy as np
import pytest

from vibroelasto._util import interrupt
from vibroelasto.io import h5write
from vibroelasto.io.h5write import GuardedFile, new_hdf5

DATA = np.arange(4 * 8 * 64, dtype=np.int16).reshape(4, 8, 64)   # a known ramp


def _write(f):
    f.attrs["format"] = "test"
    f.create_dataset("rf", data=DATA, chunks=(1, 8, 64), fletcher32=True)


def test_a_file_written_through_the_guard_reads_back_as_written(tmp_path):
    path = tmp_path / "a.h5"
    with new_hdf5(path) as (f, guard):
        _write(f)
    assert guard.error is None
    with h5py.File(path, "r") as f:                     # read by the library's own driver
        assert f.attrs["format"] == "test"
        np.testing.assert_array_equal(f["rf"][...], DATA)


def test_a_failed_write_is_kept_from_hdf5_and_raised_after_a_normal_close(tmp_path,
                                                                           monkeypatch):
    # the disk fills after 2048 bytes: every later write "succeeds" into nothing, the
    # library closes the file normally, and the first failure is raised then
    real = os.pwrite
    written = {"n": 0}

    def pwrite(fd, data, offset):
        if offset + len(data) > 2048:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        written["n"] += len(data)
        return real(fd, data, offset)

    monkeypatch.setattr(h5write.os, "pwrite", pwrite)
    path = tmp_path / "full.h5"
    with pytest.raises(OSError) as info:
        with new_hdf5(path) as (f, guard):
            _write(f)
    assert info.value.errno == errno.ENOSPC and info.value.filename == str(path)
    assert not f.id.valid                               # closed, by the library, normally
    assert os.path.getsize(path) <= 2048


def test_a_short_write_is_completed_and_reads_past_the_end_are_zeros(tmp_path, monkeypatch):
    real = os.pwrite
    monkeypatch.setattr(h5write.os, "pwrite",           # at most 3 bytes per call
                        lambda fd, data, offset: real(fd, bytes(data[:3]), offset))
    g = GuardedFile(tmp_path / "g.bin")
    try:
        assert g.write(b"0123456789") == 10
        g.seek(0)
        assert g.read(10) == b"0123456789"
        g.seek(8)
        assert g.read(6) == b"89" + bytes(4)            # 2 on disk, 4 beyond the end
        assert g.error is None
    finally:
        g.close()


def test_a_ctrl_c_inside_a_write_completes_it_and_is_remembered(tmp_path, monkeypatch):
    # Python runs the SIGINT handler wherever the main thread is: here, inside HDF5's call
    # of the guard's write. The write is repeated and done; the next check raises it
    real = os.pwrite
    calls = {"n": 0}

    def pwrite(fd, data, offset):
        calls["n"] += 1
        if calls["n"] == 1:
            raise KeyboardInterrupt
        return real(fd, data, offset)

    monkeypatch.setattr(h5write.os, "pwrite", pwrite)
    interrupt.clear()
    g = GuardedFile(tmp_path / "g.bin")
    try:
        assert g.write(b"abc") == 3
        g.seek(0)
        assert g.read(3) == b"abc" and calls["n"] == 2
        with pytest.raises(KeyboardInterrupt):
            g.check()
    finally:
        g.close()
        interrupt.clear()
