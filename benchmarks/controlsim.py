"""Speed of controlsim: a 10 s combined-system DR run and an operational range.

Run: .venv/bin/python benchmarks/controlsim.py

1. 10 s of the combined system (Tables 3.1-3.4, DR tuned to 10 Hz, 1 N tone) at dt = 1e-4 s,
   the step at which halving changes the result by far less than 0.1 % (printed here, and
   tested in tests/controlsim/test_simulate.py). Target: under 1 s. Baselines in the same
   process: the same RK4 stepper as a plain Python loop (1 s of the record, scaled by 10), and
   scipy's solve_ivp (RK45, rtol 1e-8) on the PI system, which has no delay (0.5 s, scaled).
2. The DR operational range of Tables 3.1-3.4 (scan 0.5-100 Hz every 0.25 Hz, edges bisected to
   1e-4 Hz). Target: under 2 s. Baseline: the same root count on a 0.01 Hz grid, no bisection.
"""
from __future__ import annotations

import time

import numpy as np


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


if __name__ == "__main__":
    main()
