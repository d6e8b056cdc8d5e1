"""The library's run refuses outputs that would touch an input as the command does
(docs/FORMATS.md, "Output paths"): ``run_scan`` with a folder that is the input, or that
holds the input (or a file of it, or the configuration file, by path or hard link) under
the name of a product, is a ConfigError before any work, every input byte for byte as it
was and nothing written."""
import hashlib
import os
from pathlib import Path

import pytest

from vibroelasto import testing as fx
from vibroelasto.errors import ConfigError
from vibroelasto.pipeline import load_config, run_scan
from vibroelasto.pipeline.batch import run_batch

#: A pair of frames: tracked and imaged, not identified (quick), 6 lines of 1024 samples.
RF = fx.example_rf(2, 6, 1024, seed=5)
CONFIG = load_config(overrides={"image.dpi": 30})


def _digest(folder: Path) -> dict:
    """Every file under ``folder`` (links followed) and its SHA-256."""
    return {p: hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _npz(path: Path) -> Path:
    return fx.write_npz_fixture(path, RF, fx.EXAMPLE_METADATA)


def _refused(tmp_path, input_path, out, match, config=CONFIG):
    before = _digest(tmp_path)
    names = sorted(tmp_path.rglob("*"))
    with pytest.raises(ConfigError, match=match):
        run_scan(input_path, out, config, progress=False)
    assert _digest(tmp_path) == before           # every input byte for byte
    assert sorted(tmp_path.rglob("*")) == names  # and nothing written (no lock, no folder)


def test_an_output_folder_that_is_the_input_file(tmp_path):
    scan = _npz(tmp_path / "scan.npz")
    _refused(tmp_path, scan, scan, r"--out .*scan\.npz exists and is not a folder")


@pytest.mark.parametrize("how", ["same path", "hard link"])
def test_an_output_folder_holding_the_input_as_a_product(tmp_path, how):
    out = tmp_path / "D"
    out.mkdir()
    if how == "same path":      # an RF file that happens to bear a product's name
        scan = _npz(out / "displacement.h5")
    else:                       # the input elsewhere, a hard link to it in the folder
        scan = _npz(tmp_path / "scan.npz")
        os.link(scan, out / "displacement.h5")
    _refused(tmp_path, scan, out, r"the input .* is the displacement\.h5 this command "
                                  r"writes into .*D: it would be overwritten")


def test_a_data_file_of_the_input_linked_as_a_product(tmp_path):
    # the command refused this before; run_scan checked the header alone
    header = fx.write_metaimage_fixture(tmp_path / "s.mhd", RF, data="pattern")
    out = tmp_path / "D"
    out.mkdir()
    os.link(tmp_path / "s_02.raw", out / "summary.json")
    _refused(tmp_path, header, out, r"a data file of the input .*s\.mhd is the summary\.json")


def test_the_sidecar_beside_the_input_linked_as_a_product(tmp_path):
    scan = _npz(tmp_path / "scan.npz")
    (tmp_path / "scan.toml").write_text("speed_of_sound_m_s = 1540.0\n")
    out = tmp_path / "D"
    out.mkdir()
    os.link(tmp_path / "scan.toml", out / "report.html")
    _refused(tmp_path, scan, out, r"the sidecar read beside the input .*scan\.npz is the "
                                  r"report\.html")


def test_the_configuration_file_and_a_sidecar_it_names(tmp_path):
    scan = _npz(tmp_path / "scan.npz")
    out = tmp_path / "D"
    out.mkdir()
    config_file = tmp_path / "c.toml"
    config_file.write_text("[image]\ndpi = 30\n")
    os.link(config_file, out / "strain.png")
    _refused(tmp_path, scan, out, r"the configuration file .*c\.toml is the strain\.png",
             config=load_config(config_file))
    os.unlink(out / "strain.png")
    side = tmp_path / "given.toml"
    side.write_text("line_pitch_m = 3e-4\n")
    os.link(side, out / "bmode.png")
    _refused(tmp_path, scan, out, r"the sidecar .*given\.toml is the bmode\.png",
             config=load_config(overrides={"image.dpi": 30,
                                           "ingest.reader.sidecar": str(side)}))


def test_an_input_in_the_folder_under_its_own_name_is_read_not_replaced(tmp_path):
    out = tmp_path / "D"
    out.mkdir()
    scan = _npz(out / "scan.npz")
    before = _digest(out)[scan]
    run = run_scan(scan, out, CONFIG, progress=False)
    assert run["identification"]["run"] is False and (out / "displacement.png").is_file()
    assert _digest(out)[scan] == before


def test_batch_refuses_an_input_linked_as_its_index(tmp_path):
    scan = _npz(tmp_path / "scan.npz")
    out = tmp_path / "B"
    out.mkdir()
    os.link(scan, out / "index.html")
    before = _digest(tmp_path)
    with pytest.raises(ConfigError, match=r"the input .*scan\.npz is the index\.html this "
                                          r"command writes into"):
        run_batch([scan], out, CONFIG, executor="serial", progress=False)
    assert _digest(tmp_path) == before and sorted(os.listdir(out)) == ["index.html"]
