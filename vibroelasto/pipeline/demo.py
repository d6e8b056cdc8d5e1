"""``vibroelasto demo``: simulate the three-layer phantom, scanned by the hand-held probe with
its PI absorber, and run the whole pipeline on it.

The scan is kept modest so that the demo runs in well under a minute on a laptop: 64 lines,
4 cm deep at 40 MHz (2078 samples), 3 s at 200 frames/s (600 frames), the default 5-25 Hz
swept-sine excitation compressed into those 3 s. The scan carries an accelerometer record
of the probe (``/probe_acceleration_m_s2``, 0.05 m/s^2 of noise), which the MSD methods use
as the probe's acceleration: an accelerometer is the realistic sensor on a hand-held probe
(the thesis's probe already carries one, on its absorber mass, for the absorber's
feedback: 2.2.3, Fig. 3.1); the transfer functions do not use it.

A second demo into the same folder with the same settings reuses the simulated scan (its
root attribute ``demo_key`` is the SHA-256 of the scan's configuration and the code
version) and, through the pipeline's provenance, every product, so it rewrites nothing.
"""
from __future__ import annotations

import hashlib
import sys
import time

DEMO_SCAN = "simulated_scan.h5"
DEMO = {"phantom": "three-layer", "duration_s": 3.0, "frame_rate_hz": 200.0, "n_lines": 64,
        "write_probe_acceleration": True}
#: The simulated scan's root attribute that says which settings and code made it.
KEY_ATTR = "demo_key"


def demo_scan_config(*, absorber: str = "pi", seed: int = 1, **changes):
    """The demo's :class:`vibroelasto.data.ScanConfig` (``changes`` override its fields)."""
    from vibroelasto.data import Excitation, ScanConfig, named_phantom

    kw = dict(DEMO)
    kw.update(changes)
    phantom = kw.pop("phantom")
    duration = kw["duration_s"]
    return ScanConfig(phantom=named_phantom(phantom) if isinstance(phantom, str) else phantom,
                      absorber=absorber, seed=seed,
                      excitation=kw.pop("excitation", Excitation(sweep_s=duration)), **kw)


def demo_key(scan_config) -> str:
    """Hex SHA-256 of a scan configuration (its ``repr``, every field, arrays printed in
    full at round-trip precision) and the code version
    (:func:`~vibroelasto.pipeline.hashing.code_version`): the same key, the same scan."""
    import numpy as np

    from vibroelasto.pipeline.hashing import code_version

    with np.printoptions(threshold=sys.maxsize, floatmode="unique"):
        text = repr(scan_config)
    return hashlib.sha256(f"{text}\0{code_version()}".encode()).hexdigest()


def recorded_key(path) -> str | None:
    """The ``demo_key`` a simulated scan records, or None (absent, unreadable)."""
    from vibroelasto.pipeline.provenance import read_provenance

    return (read_provenance(path) or {}).get(KEY_ATTR)


def run_demo(out, config=None, *, absorber: str = "pi", seed: int = 1,
             progress: bool | None = None, **changes) -> dict:
    """Simulate the demo scan into ``out/simulated_scan.h5`` and run the pipeline into
    ``out``; ``changes`` override :data:`DEMO` (``n_lines``, ``duration_s``, ...).
    A scan there from the same settings and code is reused (``simulated`` False), and
    the pipeline skips every stage whose products are current. Returns timings, the run
    summary and where the elastogram is (None for a scan too short to identify, which has
    none)."""
    from vibroelasto._util.outputs import check_output_folder, output_folder

    out = check_output_folder(out)   # before the simulation, not after it
    sc = demo_scan_config(absorber=absorber, seed=seed, **changes)
    with output_folder(out):
        return _run_demo(out, sc, config, absorber=absorber, progress=progress)


def _run_demo(out, sc, config, *, absorber, progress) -> dict:
    from vibroelasto.data import simulate_scan
    from vibroelasto.pipeline.runner import run_scan

    t0 = time.perf_counter()
    key = demo_key(sc)
    scan_file = out / DEMO_SCAN
    simulated = recorded_key(scan_file) != key
    if simulated:
        scan_file = simulate_scan(sc, scan_file, progress=progress,
                                  provenance={KEY_ATTR: key})
    t1 = time.perf_counter()
    config, method_note = demo_method(sc, config)
    run = run_scan(scan_file, out, config, progress=progress)
    t2 = time.perf_counter()
    desc = (f"{sc.phantom.name} phantom, absorber {absorber}, {sc.n_lines} lines, "
            f"{sc.duration_s:g} s at {sc.frame_rate_hz:g} frames/s")
    return {"scan_file": str(scan_file), "scan_description": desc, "simulated": simulated,
            "simulate_s": round(t1 - t0, 3), "pipeline_s": round(t2 - t1, 3),
            "elastogram": str(out / "elastogram.png") if run["identification"]["run"]
            else None, "report": str(out / "report.html"), "method_note": method_note,
            "run": run}


def demo_method(sc, config):
    """``(config, note)``: the demo's phantom simulated as 1-D chains (``tissue="chain"``,
    one per line: tissue 1-D by construction) is identified by ``tf``, the model of that
    tissue, where the identification method is left at ``auto`` (which would choose the
    2-D inversion for its 64 lines); the note says so ("" where nothing was changed)."""
    from vibroelasto.identification import IdentificationParams
    from vibroelasto.pipeline.config import PipelineConfig

    config = PipelineConfig() if config is None else config
    if sc.tissue != "chain" or config.identify.method != "auto":
        return config, ""
    config = config.replace(identify=IdentificationParams(method="tf", tf=config.identify.tf))
    return config, ("method: tf, since the demo's phantom is simulated as 1-D chains, one "
                    "per line (a continuum scan of 16 lines or more gets the 2-D inversion, "
                    "method 'auto'; `vibroelasto simulate --tissue fem` makes one)")
