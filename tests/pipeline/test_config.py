"""Configuration: precedence, unknown keys, TOML round trip, hashes per stage."""
import dataclasses

import numpy as np
import pytest

from vibroelasto.errors import ConfigError
from vibroelasto.pipeline.config import (STAGE_SECTIONS, default_config, load_config,
                                         parse_override)
from vibroelasto.pipeline.hashing import config_sha256, file_sha256
from vibroelasto.pipeline.toml_out import dump_toml


def test_precedence_defaults_file_flags(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[track]\nwindow_m = 0.002\noverlap = 0.25\n[image]\ndpi = 80\n")
    c = load_config(cfg, overrides=["track.window_m=0.0025"])
    d = default_config()
    assert c.track.window_m == 0.0025          # flag beats file
    assert c.track.overlap == 0.25             # file beats default
    assert c.image.dpi == 80
    assert c.track.search_m == d.track.search_m  # untouched: default
    assert c.source == str(cfg)


def test_unknown_key_named_with_suggestion(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[track]\nwindw_m = 0.002\n")
    with pytest.raises(ConfigError, match=r"unknown key 'track.windw_m' in .*c.toml "
                                          r"\(did you mean 'window_m'\?\)"):
        load_config(cfg)
    with pytest.raises(ConfigError, match=r"unknown key 'trak'"):
        load_config(overrides={"trak.window_m": 1.0})
    cfg.write_text("[tracking]\nwindow_m = 0.002\n")
    with pytest.raises(ConfigError, match=r"unknown key 'tracking'.*valid keys: .*track"):
        load_config(cfg)


def test_bad_values_are_config_errors(tmp_path):
    with pytest.raises(ConfigError, match=r"track.window_m='2mm'.* must be a number"):
        load_config(overrides=["track.window_m='2mm'"])
    with pytest.raises(ConfigError, match=r"\[track\].*overlap"):
        load_config(overrides=["track.overlap=1.5"])
    with pytest.raises(ConfigError, match=r"executor"):
        load_config(overrides=["batch.executor=threads"])
    with pytest.raises(ConfigError, match="SECTION.KEY=VALUE"):
        parse_override("window_m")
    bad = tmp_path / "bad.toml"
    bad.write_text("[track\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)


def test_dump_defaults_round_trips(tmp_path):
    d = default_config()
    text = dump_toml(d)
    p = tmp_path / "d.toml"
    p.write_text(text)
    back = load_config(p)
    assert back.as_dict() == d.as_dict()
    for name in d.as_dict():
        assert f"[{name}]" in text


def test_changed_setting_round_trips(tmp_path):
    c = load_config(overrides=["track.window_m=0.002", "image.report_lines=[1, 5]",
                               "ingest.reader={frame_rate_hz = 500.0}"])
    p = tmp_path / "c.toml"
    p.write_text(dump_toml(c))
    assert load_config(p).as_dict() == c.as_dict()
    assert load_config(p).image.report_lines == (1, 5)


def test_config_hash_covers_own_and_upstream_sections_only():
    d = default_config()
    t = load_config(overrides=["track.window_m=0.002"])
    i = load_config(overrides=["image.dpi=80"])
    b = load_config(overrides=["batch.workers=3"])
    # ingest is upstream of track: unchanged; track and everything downstream change
    assert config_sha256(t, "ingest") == config_sha256(d, "ingest")
    for stage in STAGE_SECTIONS[1:]:
        assert config_sha256(t, stage) != config_sha256(d, stage)
    # an image setting changes only the image stage's hash
    for stage in STAGE_SECTIONS[:-1]:
        assert config_sha256(i, stage) == config_sha256(d, stage)
    assert config_sha256(i, "image") != config_sha256(d, "image")
    # the batch section never changes a product
    assert all(config_sha256(b, s) == config_sha256(d, s) for s in STAGE_SECTIONS)


def test_config_hash_is_stable_across_equal_configs():
    a = load_config(overrides=["track.window_m=0.002"])
    b = default_config().replace(track=dataclasses.replace(default_config().track,
                                                           window_m=0.002))
    assert config_sha256(a, "image") == config_sha256(b, "image")


def test_file_hash_streams_in_chunks(tmp_path):
    import hashlib

    data = bytes(range(256)) * 5000
    p = tmp_path / "x.bin"
    p.write_bytes(data)
    # oracle: hashlib over the whole content at once
    assert file_sha256(p, chunk_bytes=1000) == hashlib.sha256(data).hexdigest()


def test_one_set_of_defaults_for_the_library_the_commands_and_the_pipeline():
    # a construction: the pipeline's defaults are the parameter classes' own
    from vibroelasto.identification import IdentificationParams
    from vibroelasto.tracking import TrackingParams

    d = default_config()
    assert d.track == TrackingParams() and d.identify == IdentificationParams()
    assert (d.track.replace_outliers, d.identify.tf.node_stride, d.identify.msd.node_stride,
            d.identify.tf.max_band_hz) == (True, 4, None, 10.0)
    # msd node_stride None: elements of at least msd.element_m
    assert d.identify.msd.node_stride_for(0.75e-3) == \
        int(np.ceil(d.identify.msd.element_m / 0.75e-3 - 1e-6))
    assert load_config(overrides=["identify.tf.node_stride=1"]).identify.tf.node_stride == 1
    assert load_config(overrides=["track.replace_outliers=false"]).track.replace_outliers \
        is False


def test_identify_sections_from_a_file_and_flags_are_built_once(tmp_path):
    from vibroelasto.errors import ConfigError

    p = tmp_path / "c.toml"
    p.write_text('[identify.msd]\nprobe = "external"\nmax_iter = 20\n'
                 '[identify.tf]\n', encoding="utf-8")
    # the method from the command line, its options from the file: the section is built
    # from both, after every layer is read
    c = load_config(p, overrides=["identify.method=msd-iv"])
    assert (c.identify.method, c.identify.msd.probe, c.identify.msd.max_iter) == \
        ("msd-iv", "external", 20)
    # the same file with the default method: its [identify.msd] is not read by tf, refused
    # naming what it sets and the file
    with pytest.raises(ConfigError, match=r"\[identify.msd\] sets probe='external', "
                                          r"max_iter=20, but method='auto' does not read it"):
        load_config(p)
    with pytest.raises(ConfigError, match="unknown key 'identify.msd.probes' .*did you mean 'probe'"):
        load_config(overrides=["identify.msd.probes=1"])


def test_the_flat_keys_of_before_are_read_with_a_note_naming_the_new_key(tmp_path):
    from vibroelasto.errors import SettingDeprecationWarning

    p = tmp_path / "old.toml"
    p.write_text('[identify]\nmethod = "msd-iv"\nprobe = "external"\nmsd_element_m = 0.01\n',
                 encoding="utf-8")
    with pytest.warns(SettingDeprecationWarning) as caught:
        old = load_config(p)
    texts = [str(w.message) for w in caught]
    assert any(f"identify.probe in {p} is now identify.msd.probe" in t for t in texts)
    assert any("identify.msd_element_m" in t and "identify.msd.element_m" in t for t in texts)
    new = load_config(overrides={"identify.method": "msd-iv", "identify.msd.probe": "external",
                                 "identify.msd.element_m": 0.01})
    assert old.identify == new.identify
    # a flat key shared by two methods goes to the section of the method in effect
    with pytest.warns(SettingDeprecationWarning, match="identify.band_hz .* is now "
                                                       "identify.fem.band_hz"):
        c = load_config(overrides={"identify.method": "fem", "identify.band_hz": [4, 8]})
    assert c.identify.fem.band_hz == (4, 8)


def test_the_command_prints_a_deprecated_key_as_one_note(tmp_path):
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "vibroelasto", "config", "--set",
                        "identify.fem_max_iter=30", "--set", "identify.method=fem"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stderr.splitlines() == [
        "note: identify.fem_max_iter (command line) is now identify.fem.max_iter (section "
        "[identify.fem]); the flat form is read until vibroelasto 0.3"]
    assert "[identify.fem]\n" in r.stdout and "max_iter = 30" in r.stdout
