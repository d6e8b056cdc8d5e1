"""A frame sequence (one file per frame) through ``run`` and ``batch``: the same products as
the scan in one file, and a hash over every frame file."""
import numpy as np
import pytest

from tests.pipeline.conftest import h5_datasets


def _split(scan_file, folder, stop=None):
    """The frames of a native scan as one .npz per frame, with the metadata it states."""
    from vibroelasto.io import read_rf

    folder.mkdir()
    with read_rf(scan_file) as scan:
        meta = dict(sampling_frequency_hz=scan.sampling_frequency_hz,
                    center_frequency_hz=scan.center_frequency_hz,
                    frame_rate_hz=scan.frame_rate_hz, speed_of_sound_m_s=scan.speed_of_sound_m_s,
                    line_pitch_m=scan.line_pitch_m)
        rf = scan.frames(0, stop)
    for k, frame in enumerate(rf):
        np.savez(folder / f"frame{k}.npz", rf=frame[None], **meta)
    return rf


@pytest.mark.slow                 # over a second
def test_run_on_a_folder_of_frame_files_tracks_the_same_motion(tmp_path, scan_file,
                                                               small_config, run_dir):
    # construction: the session's three-layer scan split into 200 one-frame .npz files (its
    # truth and probe records stay behind): the tracked motion is the one-file run's, bit
    # for bit (the same frames, the same tracker)
    from vibroelasto.pipeline.runner import run_scan

    _split(scan_file, tmp_path / "frames")
    out = tmp_path / "out"
    run = run_scan(tmp_path / "frames", out, small_config, progress=False)
    assert all(s["ran"] for s in run["stages"].values())
    ref = h5_datasets(run_dir[0] / "displacement.h5")
    got = h5_datasets(out / "displacement.h5")
    np.testing.assert_array_equal(got["displacement_m"], ref["displacement_m"])
    # a second run skips every stage; a frame file changed makes the products stale
    again = run_scan(tmp_path / "frames", out, small_config, progress=False)
    assert not any(s["ran"] for s in again["stages"].values())
    f = tmp_path / "frames" / "frame7.npz"
    with np.load(f) as z:
        d = dict(z)
    d["rf"] = d["rf"] + 1
    np.savez(f, **d)
    third = run_scan(tmp_path / "frames", out, small_config, progress=False)
    assert third["stages"]["ingest"]["ran"] and third["input_sha256"] != run["input_sha256"]


def test_batch_with_sequences_takes_each_folder_as_one_scan(tmp_path, scan_file,
                                                          small_config):
    from vibroelasto.pipeline.batch import expand_inputs

    for name in ("a", "b"):
        _split(scan_file, tmp_path / name, stop=20)
    got = expand_inputs([str(tmp_path / "*")], sequences=True)
    assert [p.name for p in got] == ["a", "b"]
    # without it a folder's files are scans each
    assert len(expand_inputs([tmp_path / "a"])) == 20
