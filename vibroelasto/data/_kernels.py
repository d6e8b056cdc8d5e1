"""Numba kernels of the RF synthesis (hot loops only; see rf.py for the model)."""
from __future__ import annotations

import numba
import numpy as np


@numba.njit(parallel=True, cache=True, fastmath=False)
def render_columns(z_rest, amp, y_elev, col_line, disp, probe, y_probe, elev_k, use_elev,
                   table, table_os, half_taps, dl, n_nodes, dz, start_depth, out):
    """Scatter-add a sampled pulse for every scatterer of every column and frame.

    z_rest, amp, y_elev : (C, S) rest depth (m), amplitude, elevation (m) of each scatterer
    col_line : (C,) the line whose chain moves column c
    disp : (F, L, n_nodes) absolute node displacement (m); probe, y_probe : (F,) axial and
    elevational probe displacement (m); elev_k = 4 ln2 / fwhm_e^2
    table : (table_os + 1, n_taps) polyphase pulse: table[i, j] = pulse at
        (j - half_taps - i / table_os) RF samples
    out : (F, C, n_samples) float32, overwritten
    """
    n_frames, n_cols, n_samples = out.shape
    n_scat = z_rest.shape[1]
    n_taps = table.shape[1]
    boundary = n_nodes * dl
    for job in numba.prange(n_frames * n_cols):
        f = job // n_cols
        c = job % n_cols
        line = col_line[c]
        buf = out[f, c]
        for n in range(n_samples):
            buf[n] = 0.0
        p = probe[f]
        yp = y_probe[f]
        for s in range(n_scat):
            z = z_rest[c, s]
            a = amp[c, s]
            if use_elev:
                dy = y_elev[c, s] - yp
                a = a * np.exp(-elev_k * dy * dy)
            # tissue displacement at z: linear between nodes, 0 at the fixed boundary
            pos = z / dl
            i = int(pos)
            w = pos - i
            u0 = disp[f, line, i] if i < n_nodes else 0.0
            u1 = disp[f, line, i + 1] if i + 1 < n_nodes else 0.0
            if z >= boundary:
                u0 = 0.0
                u1 = 0.0
            depth = z + u0 * (1.0 - w) + u1 * w - p       # seen from the moving probe
            tau = (depth - start_depth) / dz               # in RF samples
            base = int(np.floor(tau))
            ph = (tau - base) * table_os                    # polyphase index of the delay
            iph = int(ph)
            wph = ph - iph
            a1 = a * (1.0 - wph)
            a2 = a * wph
            lo = base - half_taps                           # sample of tap 0
            j0 = 0
            j1 = n_taps
            if lo < 0:
                j0 = -lo
            if lo + n_taps > n_samples:
                j1 = n_samples - lo
            t1 = table[iph]
            t2 = table[iph + 1]
            for j in range(j0, j1):
                buf[lo + j] += a1 * t1[j] + a2 * t2[j]


_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_STAR = np.uint64(0x2545F4914F6CDD1D)


@numba.njit(inline="always")
def _splitmix64(x):
    z = x + _GOLDEN
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    return z ^ (z >> np.uint64(31))


@numba.njit(inline="always")
def _xorshift64star(x):
    x ^= x >> np.uint64(12)
    x ^= x << np.uint64(25)
    x ^= x >> np.uint64(27)
    return x, x * _STAR


@numba.njit(parallel=True, cache=True)
def mix_lines(cols, weights, noise_seed, first_frame, use_noise, noise_sigma, gain, scale,
              to_int, out):
    """Lateral beam profile, electronic noise, TGC and output scaling.

    out[f, l] = scale * gain * (sum_d weights[d] cols[f, l + d] + noise_sigma * n[f, l])

    The noise ``n`` is standard Gaussian (Box-Muller on a xorshift64* stream), its stream
    keyed by ``(noise_seed, first_frame + f, l)`` so that a sample does not depend on
    how frames are chunked or on the thread that makes it.
    """
    n_frames, n_lines, n_samples = out.shape
    n_w = weights.shape[0]
    for job in numba.prange(n_frames * n_lines):
        f = job // n_lines
        l = job % n_lines
        acc = np.zeros(n_samples, dtype=np.float32)
        for d in range(n_w):
            wd = weights[d]
            col = cols[f, l + d]
            for n in range(n_samples):
                acc[n] += wd * col[n]
        if use_noise:
            key = np.uint64((first_frame + f) * n_lines + l)
            state = _splitmix64(noise_seed ^ _splitmix64(key))
            if state == np.uint64(0):
                state = _GOLDEN
            for n in range(0, n_samples, 2):
                state, r1 = _xorshift64star(state)
                state, r2 = _xorshift64star(state)
                u1 = ((r1 >> np.uint64(11)) + np.uint64(1)) * (1.0 / 9007199254740992.0)
                u2 = (r2 >> np.uint64(11)) * (1.0 / 9007199254740992.0)
                rad = np.sqrt(-2.0 * np.log(u1)) * noise_sigma
                acc[n] += rad * np.cos(2.0 * np.pi * u2)
                if n + 1 < n_samples:
                    acc[n + 1] += rad * np.sin(2.0 * np.pi * u2)
        o = out[f, l]
        for n in range(n_samples):
            v = scale * gain[n] * acc[n]
            if to_int:
                v = np.floor(v + 0.5)
                if v > 32767.0:
                    v = 32767.0
                elif v < -32768.0:
                    v = -32768.0
            o[n] = v
