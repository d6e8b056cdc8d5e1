"""Speed of controlsim: a 10 s combined-system DR run and an operational range.

Run: .venv/bin/python benchmarks/controlsim.py

1. 10 s of the combined system (Tables 3.1-3.4, DR tuned to 10 Hz, 1 N tone) at dt = 1e-4 s,
   the step at which halving changes the result by far less than 0.1 % (printed here, and
   tested in tests/controlsim/test_simulate.py). Target: under 1 s. Baselines in the same
   process: the same RK4 stepper as a plain Python loop (1 s of the record, scaled by 10), and
   scipy's solve_ivp (RK45, rtol 1e-8) on the PI system, which has no delay (0.5 s, scaled).
2. The DR operational range of Tables 3.1-3.4 (scan 0.5-100 Hz every 0.25 Hz, edges bisected to
   1e-4 Hz). Target: under 2 s. Baseline: the same root count on a 0.01 Hz grid, no bisection.
3. A 10 kHz accelerometer low-pass on an ideal actuator (issue 15: a realistic value that "must
   work in normal memory and a few seconds"): the DR operational range, a DR tuning with its
   range check, and a 3 s run of the four absorbers, each command in a fresh process (wall
   time and the process's peak RSS, the interpreter and imports included). Baseline in the
   same run: the same commands on Tables 3.1-3.4 (80 Hz low-pass, the actuator), and a process
   that only imports the package. This section on the checkout before the root count
   stopped at a wide band where the delayed term is larger than the rest (docs/controlsim.md)
   printed: range 13.3 s, 1121 MB; tune 12.8 s, 1121 MB; 3 s run 13.1 s, 1171 MB (the
   Tables 3.1-3.4 baseline 1.5-2.5 s, 135-186 MB, on the same 2-core machine), and the DR
   run gave NaN (the RK4 sub-step of 1e-4 s was unstable at the filter's 62,832 1/s).
"""
from __future__ import annotations

import subprocess
import sys
import time

import numpy as np

_WIDEBAND = ("from vibroelasto.controlsim.paramfile import parameters_from_dict as f; "
             "P = f({'filters': {'lowpass_hz': 10000.0, 'highpass_hz': 0.5}})")
_THESIS = "from vibroelasto.controlsim import named_parameters as f; P = f('thesis-ch3')"
_COMMANDS = {
    "range": "from vibroelasto.controlsim import operational_range as r; r(P, 'dr')",
    "tune": ("from vibroelasto.controlsim.stability import check_in_range as c; "
             "from vibroelasto.controlsim.tuning import tune_dr as t; t(P, 10.0); "
             "c(P, 'dr', 10.0, 10.0)"),
    "3 s run": ("from vibroelasto.controlsim import probe_motion as m; "
                "from vibroelasto.controlsim.excitation import tone; "
                "e = tone(10.0, duration_s=3.0); "
                "[m(e.force_n, e.dt_s, absorber=a, params=P, tune_frequency_hz=10.0) "
                "for a in ('none', 'passive', 'dr', 'pi')]"),
}


_PEAK = ("\nimport resource\ntry:\n    hwm = [l for l in open('/proc/self/status') "
         "if l.startswith('VmHWM')][0].split()[1]\nexcept OSError:\n"
         "    hwm = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\nprint(hwm)")


def _in_child(code: str) -> tuple[float, float]:
    """Wall time (s) and peak RSS (MB) of ``python -c code`` in a fresh process. The peak
    is the child's own (VmHWM, which its exec resets; the rusage of a child counts the
    parent's pages it was forked with)."""
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", code + _PEAK], capture_output=True,
                          text=True)
    if done.returncode:
        raise RuntimeError(f"the benchmark's child failed ({done.returncode}): {code}\n"
                           f"{done.stderr}")
    return time.perf_counter() - t0, int(done.stdout.split()[-1]) / 1024


def wideband_lowpass() -> None:
    t_imp, rss_imp = _in_child("import vibroelasto.controlsim.stability, "
                               "vibroelasto.controlsim.simulate")
    print(f"10 kHz accelerometer low-pass, ideal actuator (fresh processes; importing the "
          f"package alone: {t_imp:.2f} s, {rss_imp:.0f} MB):")
    for name, code in _COMMANDS.items():
        t_w, rss_w = _in_child(f"{_WIDEBAND}; {code}")
        t_t, rss_t = _in_child(f"{_THESIS}; {code}")
        print(f"  {name:8s} {t_w:5.2f} s, {rss_w:4.0f} MB peak RSS; Tables 3.1-3.4 (80 Hz "
              f"low-pass): {t_t:5.2f} s, {rss_t:4.0f} MB -> {t_w / t_t:.2f}x the time")


def _best(fn, repeat=3):
    best = np.inf
    out = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main() -> None:
    from scipy.integrate import solve_ivp

    from vibroelasto.controlsim import _kernel, named_parameters, operational_range, probe_motion
    from vibroelasto.controlsim.excitation import tone
    from vibroelasto.controlsim.simulate import _pack
    from vibroelasto.controlsim.stability import _stable
    from vibroelasto.controlsim.tuning import tune_dr, tune_pi

    p = named_parameters("thesis-ch3")
    dt = 1e-4
    ex = tone(10.0, duration_s=10.0, dt_s=dt)
    probe_motion(ex.force_n[:100], dt, absorber="dr", params=p, tune_frequency_hz=10.0)  # compile
    t_dr, m = _best(lambda: probe_motion(ex.force_n, dt, absorber="dr", params=p,
                                         tune_frequency_hz=10.0, check_stability=False))
    m2 = probe_motion(ex.force_n, dt, absorber="dr", params=p, tune_frequency_hz=10.0,
                      max_step_s=dt / 2, check_stability=False)
    rel = np.max(np.abs(m.absorber_displacement_m - m2.absorber_displacement_m)) / \
        np.max(np.abs(m2.absorber_displacement_m))
    print(f"10 s combined DR run, dt = {dt:g} s (1e5 RK4 steps): {t_dr * 1e3:.1f} ms "
          f"(target < 1000 ms); halving the step changes xa by {100 * rel:.2e} % of its peak")

    # Baseline 1: the same stepper, interpreted (numba's py_func, inner calls interpreted too).
    n1 = int(1.0 / dt)
    pars, flags = _pack(p, "dr")
    t = tune_dr(p, 10.0)
    g = np.full(n1, t.gain)
    tau = np.full(n1, t.delay_s)
    z = np.zeros(n1)
    saved = {k: getattr(_kernel, k) for k in ("_deriv", "_delayed", "_friction")}
    try:
        for k, f in saved.items():
            setattr(_kernel, k, f.py_func)
        t0 = time.perf_counter()
        _kernel.run.py_func(ex.force_n[:n1].copy(), 1, dt, pars, _kernel.MODE_DR, *flags, g, tau,
                            z, z, np.zeros((n1, 6)))
        t_py = (time.perf_counter() - t0) * 10
    finally:
        for k, f in saved.items():
            setattr(_kernel, k, f)
    print(f"  baseline, same RK4 as a Python loop: {t_py:.1f} s for 10 s "
          f"(measured on 1 s) -> numba is {t_py / t_dr:.0f}x faster")

    # Baseline 2: solve_ivp on the PI system (no delay), same 10 s.
    tp = tune_pi(p, 10.0)
    out = np.zeros(7)
    work = np.zeros(7)

    def rhs(tt, x):
        k = min(int(tt / dt), ex.force_n.size - 1)
        _kernel._deriv(x, ex.force_n[k], 0.0, tp.kp, tp.ki, pars, _kernel.MODE_PI, flags[0],
                       True, True, work)
        out[:] = work
        return out.copy()

    t_end = 0.5  # solve_ivp is slow: time 0.5 s of the record and scale by 20
    t0 = time.perf_counter()
    sol = solve_ivp(rhs, (0, t_end), np.zeros(7), method="RK45", rtol=1e-8, atol=1e-12,
                    t_eval=ex.time_s[:int(t_end / dt) + 1:100], max_step=dt * 5)
    t_ivp = (time.perf_counter() - t0) * 10.0 / t_end
    t_pi, mp_ = _best(lambda: probe_motion(ex.force_n, dt, absorber="pi", params=p,
                                           tune_frequency_hz=10.0, check_stability=False))
    ours = mp_.absorber_displacement_m[:int(t_end / dt) + 1:100]
    dev = np.max(np.abs(sol.y[2] - ours)) / np.max(np.abs(ours))
    print(f"  baseline, solve_ivp RK45 on the PI system: {t_ivp:.1f} s for 10 s (measured on "
          f"{t_end} s) vs ours {t_pi * 1e3:.1f} ms -> {t_ivp / t_pi:.0f}x; largest difference in "
          f"xa over {t_end} s: {100 * dev:.2e} % of its peak")

    # 2. Operational range.
    t_rng, r = _best(lambda: operational_range.__wrapped__(p, "dr"), repeat=2)
    print(f"DR operational range, Tables 3.1-3.4: {r.stable_intervals_hz} in {t_rng:.2f} s "
          "(target < 2 s)")
    t_pirng, rp = _best(lambda: operational_range.__wrapped__(p, "pi"), repeat=2)
    print(f"PI operational range, Tables 3.1-3.4: {rp.stable_intervals_hz} in {t_pirng:.2f} s")
    fs = np.arange(5.0, 30.0, 0.01)
    t0 = time.perf_counter()
    ok = np.array([_stable(p, "dr", f, False, 1, "exact") for f in fs])
    t_fine = (time.perf_counter() - t0) * (100 - 0.5) / (30 - 5)
    edges = fs[np.flatnonzero(np.diff(ok.astype(int))) + 1]
    print(f"  baseline, 0.01 Hz scan (edges to 0.01 Hz: {edges}): {t_fine:.1f} s for 0.5-100 Hz "
          f"(measured on 5-30 Hz) -> {t_fine / t_rng:.1f}x slower")

    # 3. A kilohertz low-pass.
    wideband_lowpass()


if __name__ == "__main__":
    main()
