"""Hostile inputs to the readers: each gets a clear refusal (issue 15, the reader part).

Every case builds its hostile file in ``tmp_path`` (tests/reliability/hostile.py), asserts
the exception class (hence the exit code: input errors 1, configuration errors 2) and a
fragment of the message, and through a command the exit code and that no output or
temporary file is left. The memory cases assert that the refusal comes before the
allocation: a tracemalloc peak far below the declared size, and one run under an address-
space limit smaller than the bombs.
"""
from __future__ import annotations

import os
import re
import subprocess
import sys
import threading
import tracemalloc
import zipfile
import zlib
from pathlib import Path

import h5py
import numpy as np
import pytest

from vibroelasto.cli import main
from vibroelasto.errors import (ConfigError, CorruptFileError, InputError, PhysicalRangeError,
                                SchemaError, UnsupportedFormatError)
from vibroelasto.io import read_rf
from vibroelasto.io.limits import ENV_MAX_ARRAY_BYTES, ENV_MAX_UPSAMPLE, LimitExceededError
from vibroelasto.testing import (example_rf, write_mat_v73_fixture, write_npz_fixture,
                                 write_uff_fixture)

from . import hostile
from .checks import one_line
from .hostile import META, RF, native

PRODUCTS = ("rf.h5", "displacement.h5", "compensated.h5", "results.h5", "summary.json")


def _listing(folder) -> list[str]:
    return sorted(os.listdir(folder)) if os.path.exists(folder) else []


def _refused_by_commands(tmp_path, path, capsys, *, code=1, match=None, extra=()):
    """``info``, ``convert`` and ``run`` on ``path`` exit ``code`` with one line naming the
    file, and leave no output and no temporary file."""
    out = tmp_path / "out"
    out.mkdir(exist_ok=True)
    before = _listing(path.parent)
    for argv in (["info", str(path)], ["convert", str(path), str(out / "rf.h5")],
                 ["run", str(path), "--out", str(out / "scan")]):
        assert main(argv + list(extra)) == code, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "Traceback" not in err, err
        assert str(path) in err, err
        if match:
            assert match in err, err
    assert _listing(out) in (["scan"], [])                    # no rf.h5, no temp file
    assert set(_listing(out / "scan")) <= {".vibroelasto-lock"}   # no product written
    assert _listing(path.parent) == before                    # nothing beside the input


def _refusal_peak(path, exc) -> int:
    """The peak of traced allocations (numpy's included) while ``read_rf(path)`` raises
    ``exc``."""
    tracemalloc.start()
    try:
        with pytest.raises(exc):
            read_rf(path)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return peak


def _finishes(func, timeout_s=20.0):
    """Run ``func`` in a thread; its result (or exception) if it ends within the time."""
    box = {}

    def target():
        try:
            box["value"] = func()
        except BaseException as exc:  # noqa: BLE001 - handed to the test
            box["error"] = exc

    t = threading.Thread(target=target, daemon=True)
    t.start()
    t.join(timeout_s)
    assert not t.is_alive(), f"still running after {timeout_s} s (it hangs)"
    return box


# -- 1. one containment layer for the HDF5-based formats ------------------------------------
@pytest.fixture
def outside(tmp_path):
    """A file outside the input's folder that a hostile link tries to read."""
    folder = tmp_path / "elsewhere"
    folder.mkdir()
    with h5py.File(folder / "secret.h5", "w") as f:
        f["rf"] = RF + 1
        f["truth/rf"] = RF + 2
    return folder / "secret.h5"


def test_rf_as_soft_link_to_external_link_is_refused_by_every_command(tmp_path, outside,
                                                                       capsys):
    # today's hole: /rf -> (soft) /ext/rf, /ext -> (external) secret.h5:/
    (tmp_path / "in").mkdir()

    def build(f):
        f["ext"] = h5py.ExternalLink(str(outside), "/")
        f["rf"] = h5py.SoftLink("/ext/rf")

    path = native(tmp_path / "in" / "scan.h5", build)
    with pytest.raises(InputError, match=r"/ext is an external link to .*secret\.h5:/ "
                                         r"\(reached through /rf, a soft link to /ext/rf\)"):
        read_rf(path)
    _refused_by_commands(tmp_path, path, capsys, match="external link")


def _soft_into_external_group(f, outside):
    f["g"] = h5py.ExternalLink(str(outside), "/truth")
    f["rf"] = h5py.SoftLink("g/rf")


def _external_record(f, outside):
    f["probe_displacement_m"] = h5py.ExternalLink(str(outside), "/rf")


def _external_in_truth(f, outside):
    f.create_group("truth")["node_depth_m"] = h5py.ExternalLink(str(outside), "/rf")


def _chain_of_soft_links(f, outside):
    f["a"] = h5py.SoftLink("/b")
    f["b"] = h5py.SoftLink("/c")
    f["c"] = h5py.ExternalLink(str(outside), "/rf")
    f["rf"] = h5py.SoftLink("/a")


def _external_storage(f, outside):
    raw = outside.parent / "raw.bin"
    raw.write_bytes(RF.tobytes())
    f.create_dataset("rf", shape=RF.shape, dtype=RF.dtype, external=[(str(raw), 0, RF.nbytes)])


def _virtual_dataset(f, outside):
    layout = h5py.VirtualLayout(shape=RF.shape, dtype=RF.dtype)
    layout[:] = h5py.VirtualSource(str(outside), "rf", shape=RF.shape)
    f.create_virtual_dataset("rf", layout)


def _dangling_soft_link(f, outside):
    f["rf"] = h5py.SoftLink("/nowhere")


def _soft_link_loop(f, outside):
    f["rf"] = h5py.SoftLink("/loop")
    f["loop"] = h5py.SoftLink("/rf")


def _null_dataspace(f, outside):
    f.create_dataset("rf", data=h5py.Empty("int16"))


def _record_as_group(f, outside):
    f.create_group("probe_displacement_m")


def _truth_as_dataset(f, outside):
    f["truth"] = np.zeros(4)


def _scalar_where_array_belongs(f, outside):
    f["lateral_m"] = 0.001


CONTAINMENT = [
    (_soft_into_external_group, InputError, r"/g is an external link .*reached through /rf"),
    (_external_record, InputError, r"/probe_displacement_m is an external link"),
    (_external_in_truth, InputError, r"/truth/node_depth_m is an external link"),
    (_chain_of_soft_links, InputError, r"/c is an external link .*reached through /rf, a "
                                       r"soft link to /a, /a, a soft link to /b"),
    (_external_storage, InputError, r"dataset /rf keeps its data in other files .*raw\.bin"),
    (_virtual_dataset, InputError, r"dataset /rf is a virtual dataset \(VDS\)"),
    (_dangling_soft_link, SchemaError, r"/rf is a soft link to /nowhere, which does not exist"),
    (_soft_link_loop, SchemaError, r"more than 16 soft links in a row"),
    (_null_dataspace, SchemaError, r"dataset /rf has a null dataspace"),
    (_record_as_group, SchemaError, r"/probe_displacement_m is a group, expected a dataset"),
    (_truth_as_dataset, SchemaError, r"/truth is a dataset, expected a group"),
    (_scalar_where_array_belongs, SchemaError, r"dataset /lateral_m has shape \(\), expected "
                                               r"a vector"),
]


@pytest.mark.parametrize("build, exc, match", CONTAINMENT,
                         ids=[c[0].__name__.lstrip("_") for c in CONTAINMENT])
def test_native_containment(tmp_path, outside, build, exc, match):
    path = native(tmp_path / "scan.h5", lambda f: build(f, outside))
    with pytest.raises(exc, match=match) as info:
        read_rf(path)
    assert str(path) in str(info.value)


def test_uff_and_mat73_go_through_the_same_layer(tmp_path, outside):
    uff = write_uff_fixture(tmp_path / "scan.uff", RF, META)
    with h5py.File(uff, "a") as f:
        del f["b_data/scan"]
        f["b_data/scan"] = h5py.SoftLink("/elsewhere_scan")
        f["elsewhere_scan"] = h5py.ExternalLink(str(outside), "/")
    with pytest.raises(InputError, match=r"/elsewhere_scan is an external link"):
        read_rf(uff)
    mat = write_mat_v73_fixture(tmp_path / "scan.mat", RF, META)
    with h5py.File(mat, "a") as f:
        del f["rf"]
        f["rf"] = h5py.ExternalLink(str(outside), "/rf")
    with pytest.raises(InputError, match=r"/rf is an external link"):
        read_rf(mat)


# -- 2. declared data that is not there ------------------------------------------------------
def test_a_30kb_file_declaring_a_million_frames_is_refused_before_any_work(tmp_path, capsys):
    (tmp_path / "in").mkdir()
    path = native(tmp_path / "in" / "scan.h5", lambda f: f.create_dataset(
        "rf", shape=(1_000_000, 128, 2048), dtype="int16", chunks=(1, 128, 2048)))
    assert path.stat().st_size < 30_000
    declared = 1_000_000 * 128 * 2048 * 2
    assert _refusal_peak(path, SchemaError) < 10 << 20    # nothing of the 524 GB allocated
    with pytest.raises(SchemaError, match=rf"dataset /rf declares {declared:,} bytes .* but "
                                          r"stores 0: 0 of the 1,000,000 chunks"):
        read_rf(path)
    _refused_by_commands(tmp_path, path, capsys, match="never written")


def _half_written(f):
    ds = f.create_dataset("rf", shape=RF.shape, dtype=RF.dtype, chunks=(1,) + RF.shape[1:])
    ds[:2] = RF[:2]


def _half_written_gzip(f):
    ds = f.create_dataset("rf", shape=RF.shape, dtype=RF.dtype, chunks=(1,) + RF.shape[1:],
                          compression="gzip")
    ds[:2] = RF[:2]


def _contiguous_fill_value_only(f):
    f.create_dataset("rf", shape=RF.shape, dtype=RF.dtype, fillvalue=3)


def _record_never_written(f):
    f.create_dataset("probe_displacement_m", shape=(4,), dtype="f8")


@pytest.mark.parametrize("build, match", [
    (_half_written, r"declares 4,096 bytes .* stores 2,048: 2 of the 4 chunks"),
    (_half_written_gzip, r"2 of the 4 chunks its shape needs are written"),
    (_contiguous_fill_value_only, r"/rf declares 4,096 bytes .* stores 0 \(contiguous\)"),
    (_record_never_written, r"/probe_displacement_m declares 32 bytes .* stores 0"),
], ids=["half-the-frames", "half-the-frames-gzip", "fill-value-only", "record"])
def test_unwritten_data_is_refused_not_read_as_zeros(tmp_path, build, match):
    path = native(tmp_path / "scan.h5", build)
    with pytest.raises(SchemaError, match=match):
        read_rf(path)


def test_half_written_file_is_not_processed_by_run(tmp_path, capsys):
    (tmp_path / "in").mkdir()
    rf = example_rf(8, 8, 256, seed=4)
    path = native(tmp_path / "in" / "scan.h5", lambda f: f.create_dataset(
        "rf", shape=rf.shape, dtype=rf.dtype, chunks=(1,) + rf.shape[1:])
        .__setitem__(slice(0, 4), rf[:4]))
    _refused_by_commands(tmp_path, path, capsys, match="4 of the 8 chunks")


def test_mat73_with_unwritten_rf_is_refused(tmp_path):
    path = write_mat_v73_fixture(tmp_path / "scan.mat", RF, META)
    with h5py.File(path, "a") as f:
        del f["rf"]
        ds = f.create_dataset("rf", shape=(1000, 8, 64), dtype="int16", chunks=(1, 8, 64))
        ds.attrs["MATLAB_class"] = np.bytes_("int16")
        ds[0] = RF[0]
    with pytest.raises(SchemaError, match=r"dataset /rf declares 1,024,000 bytes .* 1 of the "
                                          r"1,000 chunks"):
        read_rf(path)


# -- 3. bombs, ceilings and values -----------------------------------------------------------
def test_npz_member_inflating_to_4gb_is_refused_before_inflating(tmp_path, capsys):
    (tmp_path / "in").mkdir()
    path = hostile.npz_bomb(tmp_path / "in" / "scan.npz")
    assert path.stat().st_size < 5 << 20
    with zipfile.ZipFile(path) as z:                    # it truly inflates to 4.2 GB
        assert z.getinfo("rf.npy").file_size == 128 + 4_194_304_000
    match = (r"array 'rf' \(compressed, shape \(1000, 1024, 1024\) float32.* declares "
             r"4,194,304,000 bytes .* VIBROELASTO_LIMIT_ARRAY_BYTES=1,073,741,824")
    with pytest.raises(LimitExceededError, match=match):
        read_rf(path)
    assert _refusal_peak(path, LimitExceededError) < 16 << 20
    _refused_by_commands(tmp_path, path, capsys, match=ENV_MAX_ARRAY_BYTES)


def test_mat5_element_inflating_to_2_6gb_is_refused_before_inflating(tmp_path):
    path = hostile.mat5_bomb(tmp_path / "scan.mat")
    assert path.stat().st_size < 3 << 20
    # 2048 x 128 x 1240 doubles and the element's 72 bytes of tags, flags, size and name
    match = (r"variable 'rf' \(size 2048 x 128 x 1240, double\) declares 2,600,468,552 bytes")
    with pytest.raises(LimitExceededError, match=match):
        read_rf(path)
    assert _refusal_peak(path, LimitExceededError) < 16 << 20


def test_mat5_nested_tag_claiming_more_than_its_variable_allocates_nothing(tmp_path):
    # the variable and its element declare 512 bytes; the tag inside claims 2.6 GB and the
    # stream truly inflates that far: refused from the element's header
    path = hostile.mat5_bomb(tmp_path / "scan.mat", lie=True)
    with pytest.raises(CorruptFileError, match=r"variable 'rf': its real part's tag claims "
                                               r"2,600,468,480 bytes, but its element "
                                               r"declares 512 bytes"):
        read_rf(path)
    assert _refusal_peak(path, CorruptFileError) < 16 << 20


@pytest.mark.parametrize("kind, match", [
    ("cell-lie", r"variable 'rf': its real part's tag claims 2,600,468,480 bytes, but its "
                 r"element declares 64 bytes for it"),
    ("struct-lie", r"variable 'rf': its real part's tag claims 2,600,468,480 bytes, but its "
                   r"element declares 64 bytes for it"),
    ("nested-compressed", r"variable 'rf': its element 0 is of type 15, not a matrix"),
])
def test_mat5_tags_inside_cells_and_structs_are_checked_before_loading(tmp_path, kind, match):
    # scipy allocates what a nested tag claims before its read fails: 2.6 GB for a
    # compressed element of a few hundred bytes. Every tag inside the variable is held to
    # the room its element declares, at any depth, from the headers alone
    path = hostile.mat5_nested(tmp_path / "scan.mat", kind)
    assert path.stat().st_size < 4096
    with pytest.raises(CorruptFileError, match=match):
        read_rf(path)
    assert _refusal_peak(path, CorruptFileError) < 16 << 20


def test_mat5_files_scipy_writes_are_read_whole(tmp_path):
    # what MATLAB -v6 (plain) and -v7 (compressed) write, as scipy.io.savemat writes it: the
    # RF in each numeric class, small data elements (the names, one-byte scalars), the
    # metadata as double or integer scalars; read back sample for sample
    import scipy.io

    rf = example_rf(6, 4, 128, seed=2)                    # (frames, lines, samples)
    for dtype in ("int8", "uint8", "int16", "uint16", "int32", "int64", "float32", "float64"):
        data = (rf // 256 if dtype in ("int8", "uint8") else rf).astype(dtype)
        if dtype.startswith("u"):
            data = data - data.min()
        for compressed in (False, True):
            meta = {k: (np.uint16(v) if v == int(v) and 0 <= v < 2 ** 16 else np.float64(v))
                    for k, v in META.items()}
            path = tmp_path / f"{dtype}-{compressed}.mat"
            scipy.io.savemat(path, {"rf": data.transpose(2, 1, 0), **meta},
                             do_compression=compressed)
            with read_rf(path) as s:
                assert s.frame_rate_hz == META["frame_rate_hz"]
                np.testing.assert_array_equal(s.frames(0, s.n_frames), data)


def test_mat5_nested_checks_pass_what_matlab_writes(tmp_path):
    # the nested check walks structs, cells (a struct inside one), char, sparse, complex,
    # logical and empty arrays as scipy writes them, and refuses none
    import scipy.io
    import scipy.sparse

    from vibroelasto.io.mat5 import Mat5View

    rng = np.random.default_rng(0)
    cell = np.empty((2, 3), dtype=object)
    for i in range(6):
        cell.flat[i] = rng.standard_normal((i + 1, 2))
    cell.flat[4] = {"a": np.arange(3), "b": "text"}
    variables = {"s": {"x": 1.0, "y": np.arange(10, dtype=np.int16), "z": {"deep": np.ones(3)}},
                 "c": cell, "ch": "hello world", "cx": rng.standard_normal(5) * (1 + 1j),
                 "sp": scipy.sparse.random(20, 20, density=0.1, random_state=0),
                 "lg": np.array([True, False]), "e": np.zeros((0, 3)),
                 "sa": np.array([(1.0, 2), (3.0, 4)], dtype=[("p", "f8"), ("q", "i4")])}
    for compressed in (False, True):
        path = tmp_path / f"all-{compressed}.mat"
        scipy.io.savemat(path, variables, do_compression=compressed)
        names = [n for n, _, _ in scipy.io.whosmat(path)]
        with Mat5View(path) as view:
            for k, name in enumerate(names):
                view.check_element(k, name)
            view.seek(0)
            loaded = scipy.io.loadmat(view)
        assert sorted(names) == sorted(variables)
        np.testing.assert_array_equal(loaded["s"]["y"][0, 0].ravel(), np.arange(10))


def test_a_mat4_file_is_named_as_such(tmp_path):
    import scipy.io

    path = tmp_path / "scan.mat"
    scipy.io.savemat(path, {"rf": np.zeros((64, 8))}, format="4")
    with pytest.raises(UnsupportedFormatError, match=r"is a MATLAB v4 MAT-file \(no header; "
                                                     r"-v4\), .*save it with -v7 or -v7\.3"):
        read_rf(path)


def test_a_raised_ceiling_lets_the_compressed_member_through(tmp_path, monkeypatch):
    # the limit is the environment variable's: 64 frames of 8 x 4096 float32 (8 MiB)
    rf = np.zeros((64, 8, 4096), np.float32)
    path = write_npz_fixture(tmp_path / "scan.npz", rf, META, compressed=True)
    monkeypatch.setenv(ENV_MAX_ARRAY_BYTES, str(4 << 20))
    with pytest.raises(LimitExceededError, match=r"declares 8,388,608 bytes .* "
                                                 r"VIBROELASTO_LIMIT_ARRAY_BYTES=4,194,304"):
        read_rf(path)
    monkeypatch.setenv(ENV_MAX_ARRAY_BYTES, str(16 << 20))
    with read_rf(path) as s:
        assert s.frames(0, 2).shape == (2, 8, 4096)
    monkeypatch.setenv(ENV_MAX_ARRAY_BYTES, "lots")
    with pytest.raises(ConfigError, match=r"VIBROELASTO_LIMIT_ARRAY_BYTES='lots' must be a "
                                          "positive integer"):
        read_rf(path)


_UNDER_RLIMIT = r"""
import resource, sys
from vibroelasto.io import read_rf
from vibroelasto.io.limits import LimitExceededError
resource.setrlimit(resource.RLIMIT_AS, (1 << 30, 1 << 30))   # 1 GiB: less than either bomb
for p in sys.argv[1:]:
    try:
        read_rf(p)
    except LimitExceededError as exc:
        print("refused", type(exc).__name__)
"""


@pytest.mark.skipif(sys.platform != "linux", reason="RLIMIT_AS is Linux's")
def test_bombs_are_refused_under_a_1gib_address_space_limit(tmp_path):
    npz = hostile.npz_bomb(tmp_path / "scan.npz")
    mat = hostile.mat5_bomb(tmp_path / "scan.mat")
    done = subprocess.run([sys.executable, "-c", _UNDER_RLIMIT, str(npz), str(mat)],
                          capture_output=True, text=True, timeout=120,
                          env={**os.environ, "PYTHONPATH": str(Path(__file__).parents[2])})
    assert done.returncode == 0, done.stderr
    assert done.stdout.split("\n")[:2] == ["refused LimitExceededError"] * 2


def _iq_uff(path, f_mod_hz=None):
    path = write_uff_fixture(path, example_rf(4, 4, 64, seed=5), META, iq=True)
    if f_mod_hz is not None:
        with h5py.File(path, "a") as f:
            f["b_data/modulation_frequency"][...] = f_mod_hz
    return path


def test_uff_modulation_frequency_setting_502x_upsampling_is_refused(tmp_path):
    fs = META["sampling_frequency_hz"]
    # U = floor(2 f_mod / fs + 1) + 1 = 502 for f_mod = 250.25 fs (docs/FORMATS.md)
    path = _iq_uff(tmp_path / "scan.uff", f_mod_hz=250.25 * fs)
    with pytest.raises(LimitExceededError, match=r"modulation_frequency=1\.001e\+10 Hz with a "
                                                 r"sampling frequency of 4e\+07 Hz needs 502 "
                                                 r"times upsampling.*VIBROELASTO_LIMIT_UPSAMPLE"
                                                 r"=32"):
        read_rf(path)


@pytest.mark.parametrize("option, match", [
    ("upsample=1000000", r"option upsample=1000000 .*beyond the limit VIBROELASTO_LIMIT_UPSAMPLE"
                         r"=32"),
    ("channel=inf", r"option channel=inf .*must be a finite integer"),
    ("wave=nan", r"option wave=nan .*must be a finite integer"),
], ids=["upsample", "channel-inf", "wave-nan"])
def test_absurd_uff_options_exit_2(tmp_path, capsys, option, match):
    path = _iq_uff(tmp_path / "scan.uff")
    assert main(["info", str(path), "--option", option]) == 2
    err = capsys.readouterr().err
    assert "configuration error" in err and "Traceback" not in err
    assert re.search(match, err), err


def test_upsample_ceiling_is_raised_by_its_environment_variable(tmp_path, monkeypatch):
    path = _iq_uff(tmp_path / "scan.uff")
    with pytest.raises(ConfigError, match="upsample=40"):
        read_rf(path, upsample=40)
    monkeypatch.setenv(ENV_MAX_UPSAMPLE, "64")
    with read_rf(path, upsample=40) as s:
        assert s.n_samples == 40 * 64                  # 64 depths, 40 times upsampled


def _npz(path, **extra):
    return write_npz_fixture(path, RF, META, extra=extra)


def test_npz_bit_flip_in_a_stored_member_is_caught(tmp_path):
    path = _npz(tmp_path / "scan.npz")
    with zipfile.ZipFile(path) as z:
        info = z.getinfo("rf.npy")
    raw = bytearray(path.read_bytes())
    at = info.header_offset + 30 + len(info.filename) + 128 + 1000   # inside the samples
    raw[at] ^= 0x04
    path.write_bytes(bytes(raw))
    with pytest.raises(CorruptFileError, match=r"array 'rf' fails its ZIP CRC-32 check"):
        read_rf(path)


def test_npz_header_declaring_more_than_the_member_holds(tmp_path):
    header = hostile.npy_header((40, 8, 64), "<i2")       # 10 times the frames it holds
    data = header + RF.astype("<i2").tobytes()
    path = tmp_path / "scan.npz"
    path.write_bytes(hostile.zip_archive([hostile.stored("rf.npy", data)]
                                         + hostile.metadata_members()))
    with pytest.raises(CorruptFileError, match=r"header declares shape \(40, 8, 64\) of int16 = "
                                               r"40,960 bytes, but the member holds 4,096"):
        read_rf(path)


@pytest.mark.parametrize("flags, method, match", [
    (0x1, 0, r"member 'rf.npy' is encrypted"),
    (0, 99, r"member 'rf.npy' uses ZIP compression method 99"),
], ids=["encrypted", "unknown-method"])
def test_npz_member_encrypted_or_of_unknown_compression(tmp_path, flags, method, match):
    path = tmp_path / "scan.npz"
    path.write_bytes(hostile.zip_archive(
        [hostile.stored("rf.npy", hostile.npy_bytes(RF), flags=flags, method=method)]
        + hostile.metadata_members()))
    with pytest.raises(UnsupportedFormatError, match=match):
        read_rf(path)


def _uff(path, edit):
    path = write_uff_fixture(path, RF, META)
    with h5py.File(path, "a") as f:
        edit(f)
    return path


@pytest.mark.parametrize("edit, exc, match", [
    (lambda f: f["b_data/sequence/sequence_0001/sound_speed"].__setitem__(..., 0.0),
     PhysicalRangeError, r"sound_speed=0\.0 must be in \[1000, 2000\] m/s"),
    (lambda f: f["b_data"].attrs.__setitem__("class", np.array([117, 102, 102, 70000.0])),
     SchemaError, r"attribute 'class' of /b_data holds character codes that are not text"),
    (lambda f: f["b_data"].attrs.__setitem__("class", np.array([117, np.nan, 102])),
     SchemaError, r"attribute 'class' of /b_data holds character codes"),
    (lambda f: f["b_data/sampling_frequency"].__setitem__(..., np.inf),
     PhysicalRangeError, r"dataset /b_data/sampling_frequency holds inf"),
], ids=["sound-speed-zero", "class-code-out-of-range", "class-code-nan", "fs-inf"])
def test_uff_values(tmp_path, edit, exc, match):
    with pytest.raises(exc, match=match):
        read_rf(_uff(tmp_path / "scan.uff", edit), format="uff")


@pytest.mark.parametrize("value", [np.inf, np.nan, -5e6], ids=["inf", "nan", "negative"])
def test_uff_iq_modulation_frequency_not_finite_or_negative(tmp_path, value):
    path = _iq_uff(tmp_path / "scan.uff", f_mod_hz=value)
    with pytest.raises(PhysicalRangeError, match=r"/b_data/modulation_frequency"):
        read_rf(path)


@pytest.mark.parametrize("kind", ["dangling", "empty"])
def test_mat73_references_are_refused_not_followed(tmp_path, kind):
    path = write_mat_v73_fixture(tmp_path / "scan.mat", RF, META)
    with h5py.File(path, "a") as f:
        del f["rf"]
        target = f.create_dataset("#refs#/a", data=RF)
        ref = target.ref if kind == "dangling" else h5py.Reference()
        ds = f.create_dataset("rf", data=np.array([[ref]], dtype=h5py.ref_dtype))
        ds.attrs["MATLAB_class"] = np.bytes_("cell")
        if kind == "dangling":
            del f["#refs#/a"]
    with pytest.raises(SchemaError, match=r"variable 'rf' holds object references \(MATLAB "
                                          r"class cell\); readers do not follow references"):
        read_rf(path)


@pytest.mark.parametrize("attrs, match", [
    (dict(format=np.array([b"vibroelasto.rf", b"x"])),
     r"root attribute 'format' is an array of shape \(2,\)"),
    (dict(format_version=np.array([1, 1])), r"'format_version' is an array of shape \(2,\)"),
    (dict(format_version=np.nan), r"'format_version' is nan, expected a finite number"),
    (dict(format_version="1"), r"'format_version' is '1' \(<U1\), expected a number"),
    (dict(format_version=1.5), r"format_version=1\.5 is not an integer"),
    (dict(sampling_frequency_hz="4e7"), r"'sampling_frequency_hz' is '4e7' .*expected a number"),
    (dict(frame_rate_hz=np.array([100.0, 50.0])), r"'frame_rate_hz' is an array of shape"),
], ids=["format-array", "version-array", "version-nan", "version-text", "version-fraction",
        "number-as-text", "number-array"])
def test_attributes_of_the_wrong_kind(tmp_path, capsys, attrs, match):
    path = native(tmp_path / "scan.h5", **attrs)
    with pytest.raises(SchemaError, match=match):
        read_rf(path)
    assert main(["info", str(path)]) == 1               # the file's fault: exit 1, not 2
    assert "configuration error" not in capsys.readouterr().err


def test_format_attribute_of_invalid_utf8(tmp_path):
    def build(f):
        f.attrs.create("format", b"vibroelasto.rf\xff", dtype=h5py.string_dtype("utf-8", 15))

    with pytest.raises(SchemaError, match=r"root attribute 'format' is not valid UTF-8 text"):
        read_rf(native(tmp_path / "scan.h5", build))


def test_absurd_sampling_frequency_is_blamed_on_the_file(tmp_path, capsys):
    (tmp_path / "in").mkdir()
    path = native(tmp_path / "in" / "scan.h5", rf=example_rf(4, 8, 512, seed=6),
                  sampling_frequency_hz=1e300, center_frequency_hz=5e6)
    with pytest.raises(PhysicalRangeError, match=r"sampling_frequency_hz=1e\+300 must be in "
                                                 r"\[100000, 1e\+10\] Hz"):
        read_rf(path)
    assert main(["track", str(path), "--out", str(tmp_path / "d.h5")]) == 1
    err = capsys.readouterr().err
    assert "sampling_frequency_hz=1e+300" in err and "window_m" not in err
    assert not (tmp_path / "d.h5").exists()


@pytest.mark.parametrize("pitch", [1e6, 1e-9], ids=["1e6", "1e-9"])
def test_a_line_pitch_in_other_units_is_refused(tmp_path, capsys, pitch):
    path = native(tmp_path / "scan.h5", line_pitch_m=pitch)
    with pytest.raises(PhysicalRangeError, match=rf"line_pitch_m={pitch!r} must be in "
                                                 r"\[1e-06, 0\.01\] m"):
        read_rf(path)


def test_samples_of_4e34_are_refused_at_read_time(tmp_path, capsys):
    (tmp_path / "in").mkdir()
    big = (example_rf(6, 8, 512, seed=3) / np.float32(32768) * np.float32(4e34))
    big = big.astype(np.float32)
    assert np.isfinite(big).all() and np.abs(big).max() > 1e33     # finite float32
    path = native(tmp_path / "in" / "scan.h5", rf=big)
    with read_rf(path) as s, pytest.raises(PhysicalRangeError,
                                           match=r"rf holds \d+ sample\(s\) beyond \+-1e\+15 "
                                                 r"in this block, the first at index \(0, "):
        s.frames(0, 1)
    out = tmp_path / "d.h5"
    assert main(["track", str(path), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "beyond +-1e+15" in err and "displacement" not in err
    assert not out.exists() and _listing(tmp_path) == ["in"]


def test_complex_probe_record_is_refused_not_cast(tmp_path):
    path = native(tmp_path / "scan.h5", lambda f: f.create_dataset(
        "probe_displacement_m", data=np.full(4, 1e-3 + 1e-4j)))
    with pytest.raises(SchemaError, match=r"/probe_displacement_m holds complex numbers"):
        read_rf(path)
    npz = _npz(tmp_path / "scan.npz", probe_displacement_m=np.full(4, 1e-3 + 1e-4j))
    with pytest.raises(SchemaError, match=r"array 'probe_displacement_m' .*dtype complex128"):
        read_rf(npz)


@pytest.mark.parametrize("kind, match", [
    ("devnull", r"sidecar /dev/null is a character device, not a regular file"),
    ("fifo", r"sidecar .*side\.toml is a FIFO \(named pipe\), not a regular file"),
    ("folder", r"sidecar .*side\.toml is a folder, not a regular file"),
], ids=["dev-null", "fifo", "folder"])
def test_sidecar_that_is_not_a_regular_file(tmp_path, capsys, kind, match):
    path = _npz(tmp_path / "scan.npz")
    side = Path("/dev/null") if kind == "devnull" else tmp_path / "side.toml"
    if kind == "fifo":
        os.mkfifo(side)
    elif kind == "folder":
        side.mkdir()
    box = _finishes(lambda: read_rf(path, sidecar=side))
    assert isinstance(box.get("error"), ConfigError)
    assert re.search(match, str(box["error"])), box["error"]
    assert main(["info", str(path), "--sidecar", str(side)]) == 2
    assert "does not exist" not in capsys.readouterr().err


def test_sidecar_fifo_found_beside_the_input_does_not_hang(tmp_path):
    path = _npz(tmp_path / "scan.npz")
    os.mkfifo(tmp_path / "scan.toml")
    box = _finishes(lambda: read_rf(path))
    assert isinstance(box.get("error"), ConfigError)
    assert "is a FIFO (named pipe)" in str(box["error"])


def test_a_fifo_named_like_a_frame_in_a_folder_sequence_is_refused_not_skipped(tmp_path,
                                                                                capsys):
    # construction: frames f0 and f1, and a FIFO f2.npz between them in natural order;
    # skipped, the scan would have two frames and say nothing
    d = tmp_path / "d"
    d.mkdir()
    for i in (0, 1):
        write_npz_fixture(d / f"f{i}.npz", example_rf(1, 8, 64, seed=i), META)
    os.mkfifo(d / "f2.npz")
    box = _finishes(lambda: read_rf(d))
    assert isinstance(box.get("error"), InputError), box
    assert "f2.npz is named like a frame of this sequence but is a FIFO" in str(box["error"])
    out = tmp_path / "out"
    out.mkdir()
    assert _finishes(lambda: main(["convert", str(d), str(out / "rf.h5")]))["value"] == 1
    assert "f2.npz" in capsys.readouterr().err
    assert list(out.iterdir()) == []


def test_recursive_glob_does_not_follow_a_symlink_loop(tmp_path):
    d = tmp_path / "d"
    (d / "sub").mkdir(parents=True)
    for i, where in enumerate([d, d, d / "sub"]):
        write_npz_fixture(where / f"f{i}.npz", example_rf(1, 8, 64, seed=i), META)
    os.symlink("..", d / "up")          # two loops: a walk that follows them never ends
    os.symlink(".", d / "self")
    box = _finishes(lambda: read_rf(str(d / "**" / "*.npz")))
    assert "error" not in box, box.get("error")
    with box["value"] as s:
        assert [Path(f).name for f, _ in s.sequence] == ["f0.npz", "f1.npz", "f2.npz"]
        assert s.n_frames == 3


def test_glob_matching_one_file_twice_through_a_link_is_refused(tmp_path):
    d = tmp_path / "d"
    d.mkdir()
    for i in range(2):
        write_npz_fixture(d / f"f{i}.npz", example_rf(1, 8, 64, seed=i), META)
    os.symlink("f0.npz", d / "f2.npz")
    with pytest.raises(InputError, match=r"f0\.npz and .*f2\.npz are the same file"):
        read_rf(str(d / "*.npz"))


@pytest.mark.parametrize("fmt", [None, "npz", "native", "mat"])
def test_fifo_as_input_does_not_hang(tmp_path, capsys, fmt):
    fifo = tmp_path / "scan.npz"
    os.mkfifo(fifo)
    box = _finishes(lambda: read_rf(fifo, **({"format": fmt} if fmt else {})))
    assert isinstance(box.get("error"), CorruptFileError), box
    assert "the input is a FIFO (named pipe), not a regular file" in str(box["error"])
    argv = ["info", str(fifo)] + (["--format", fmt] if fmt else [])
    assert _finishes(lambda: main(argv))["value"] == 1
    assert "FIFO" in capsys.readouterr().err


# -- 4. one boundary: whatever a reader raises becomes an input error -------------------------
def _scipy_error():
    from scipy.io.matlab import MatReadError

    return MatReadError("Mat file appears to be corrupt")


def _unicode_error():
    return UnicodeDecodeError("utf-8", b"\xff", 0, 1, "invalid start byte")


RAISED = [
    (OSError("Unable to open object (bad symbol table)"), CorruptFileError, "OSError"),
    (ValueError("cannot reshape array"), SchemaError, "ValueError"),
    (KeyError("rf"), SchemaError, "KeyError"),
    (TypeError("unhashable type"), SchemaError, "TypeError"),
    (IndexError("index 0 is out of bounds"), SchemaError, "IndexError"),
    (zipfile.BadZipFile("Bad CRC-32"), CorruptFileError, "BadZipFile"),
    (zlib.error("invalid stored block lengths"), CorruptFileError, "error"),
    (__import__("struct").error("unpack requires a buffer"), CorruptFileError, "error"),
    (_unicode_error(), SchemaError, "not valid UTF-8"),
    (RuntimeError("Unspecified error in H5Dread (h5py)"), CorruptFileError, "RuntimeError"),
    (_scipy_error(), CorruptFileError, "MatReadError"),
    (np.exceptions.AxisError(3, 2), SchemaError, "AxisError"),
    (OverflowError("cannot convert float infinity to integer"), PhysicalRangeError,
     "OverflowError"),
    (MemoryError("Unable to allocate 4.00 GiB"), InputError, "needs more memory"),
    (EOFError("Compressed file ended"), CorruptFileError, "EOFError"),
    (NotImplementedError("compression method"), UnsupportedFormatError, "NotImplementedError"),
]


@pytest.mark.parametrize("raised, exc, fragment", RAISED,
                         ids=[type(r[0]).__name__ for r in RAISED])
def test_every_exception_a_reader_raises_leaves_as_an_input_error(tmp_path, monkeypatch,
                                                                  capsys, raised, exc,
                                                                  fragment):
    import vibroelasto.io.npz as npz

    path = _npz(tmp_path / "scan.npz")

    def failing(*args, **kwargs):
        raise raised

    monkeypatch.setattr(npz, "read_npz", failing)
    with pytest.raises(exc, match=fragment) as info:
        read_rf(path)
    assert type(info.value) is exc                           # the class decides the exit
    assert str(path) in str(info.value) and "reading it as a .npz archive" in str(info.value)
    assert main(["info", str(path)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err


def test_a_frame_read_that_fails_leaves_as_an_input_error(tmp_path, monkeypatch):
    import vibroelasto.io.chunks as chunks

    path = native(tmp_path / "scan.h5")

    def failing(self, key):
        raise MemoryError("Unable to allocate 400 GiB")

    monkeypatch.setattr(chunks.FrameChunks, "__getitem__", failing)
    with read_rf(path) as s, pytest.raises(InputError, match=r"reading frames 0:2 needs more "
                                                             r"memory"):
        s.frames(0, 2)


def test_a_bug_is_not_blamed_on_the_file(tmp_path, monkeypatch):
    import vibroelasto.io.npz as npz

    def failing(*args, **kwargs):
        raise ImportError("install the extra: pip install vibroelasto[x]")

    monkeypatch.setattr(npz, "read_npz", failing)
    with pytest.raises(ImportError, match=r"install the extra"):
        read_rf(_npz(tmp_path / "scan.npz"))


# -- 5. products read as inputs go through the same containment ------------------------------
@pytest.fixture(scope="module")
def tracked(tmp_path_factory):
    """A displacement product of a small scan (a speckle scan moving a sample per frame)."""
    folder = tmp_path_factory.mktemp("tracked")
    write_npz_fixture(folder / "scan.npz", example_rf(16, 6, 1024, seed=1), META)
    assert main(["track", str(folder / "scan.npz"), "--out", str(folder / "d.h5")]) == 0
    return folder / "d.h5"


def _edited(tmp_path, tracked, edit):
    path = tmp_path / "d.h5"
    path.write_bytes(tracked.read_bytes())
    with h5py.File(path, "a") as f:
        edit(f)
    return path


def _external_displacement(f, outside):
    del f["displacement_m"]
    f["displacement_m"] = h5py.ExternalLink(str(outside), "/rf")


def _depth_as_group(f, outside):
    del f["depth_m"]
    f.create_group("depth_m")


def _displacement_in_other_units(f, outside):
    f["displacement_m"][5, 0, 0] = 1e30


@pytest.mark.parametrize("edit, match", [
    (_external_displacement, r"/displacement_m is an external link to .*secret\.h5:/rf"),
    (_depth_as_group, r"/depth_m is a group, expected a dataset"),
    (_displacement_in_other_units, r"displacement_m holds 1 value\(s\) beyond \+-0\.05 m in "
                                   r"frames 0:\d+, the first at \(5, 0, 0\) \(1e\+30 m\)"),
], ids=["external-link", "axis-as-group", "1e30-m"])
def test_a_hostile_displacement_product_is_refused_by_identify_and_compensate(
        tmp_path, tracked, outside, capsys, edit, match):
    # read with plain h5py these were: data read from the outside file (exit 0), an internal
    # error (exit 3), and a motion of 1e30 m identified (exit 0)
    path = _edited(tmp_path, tracked, lambda f: edit(f, outside))
    for command in ("identify", "compensate"):
        out = tmp_path / f"{command}.h5"
        assert main([command, str(path), "--out", str(out)]) == 1
        line = one_line(capsys.readouterr().err)
        assert re.search(match, line), line
        assert str(path) in line and not out.exists()


def test_image_with_products_missing_is_an_input_error(tmp_path, capsys):
    results = tmp_path / "results.h5"
    results.write_bytes(b"\x89HDF\r\n\x1a\n" + bytes(100))
    assert main(["image", str(results), "--out", str(tmp_path / "img")]) == 1
    assert "the image command needs rf.h5 beside it" in one_line(capsys.readouterr().err)
    assert main(["image", str(tmp_path / "none.h5")]) == 1
    assert "none.h5: no such file" in one_line(capsys.readouterr().err)
    assert sorted(os.listdir(tmp_path)) == ["results.h5"]


def test_a_long_rf_variable_name_is_echoed_cut_short(tmp_path, capsys):
    path = _npz(tmp_path / "scan.npz")
    assert main(["info", str(path), "--rf-variable", "x" * 100_000]) == 1
    line = one_line(capsys.readouterr().err)
    assert "no array 'xxxx" in line and "(100000 characters)" in line and len(line) < 400


def test_image_refuses_a_results_product_with_an_external_link(tmp_path, outside, capsys):
    # read_results walks results.h5 through the containment layer before it reads it
    # whole (identification.product); it used to draw what the outside file held
    write_npz_fixture(tmp_path / "scan.npz", example_rf(32, 6, 1024, seed=1), META)
    folder = tmp_path / "scan"
    assert main(["run", str(tmp_path / "scan.npz"), "--out", str(folder), "--set",
                 "image.dpi=30"]) == 0
    capsys.readouterr()
    with h5py.File(folder / "results.h5", "a") as f:
        del f["coherence"]
        f["coherence"] = h5py.ExternalLink(str(outside), "/rf")
    out = tmp_path / "img"
    assert main(["image", str(folder / "results.h5"), "--out", str(out)]) == 1
    line = one_line(capsys.readouterr().err)
    assert re.search(r"results\.h5: /coherence is an external link to .*secret\.h5:/rf", line)
    assert not out.exists() or sorted(os.listdir(out)) == []
