"""Numba kernels of the RF synthesis (hot loops only; see rf.py for the model)."""
from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def _echo_delay(depth, start_depth, dz, table_os, half_taps):
    """``(lo, iph)`` of an echo from ``depth`` (m, from the probe): its pulse's tap 0 goes
    to sample ``lo``, from the table's row ``iph`` (the delay rounded to the nearest
    ``1 / table_os`` sample)."""
    tau = (depth - start_depth) / dz                # in RF samples
    base = int(np.floor(tau))
    iph = int((tau - base) * table_os + 0.5)        # nearest polyphase delay
    if iph == table_os:
        iph = 0
        base += 1
    return base - half_taps, iph


@numba.njit(cache=True)
def _add_echo(acc, a, t1, lo):
    """``acc[n_taps + lo + j] += a t1[j]`` for every tap ``j``: ``acc`` holds the line's
    samples with a margin of ``n_taps = t1.size`` either side (:func:`_line_buffer`), so
    that an echo whose taps overlap the line needs no clipping (a loop of fixed length,
    which vectorizes); an echo wholly outside the line is skipped."""
    n_taps = t1.shape[0]
    if lo <= -n_taps or lo >= acc.shape[0] - 2 * n_taps:
        return
    o = lo + n_taps
    for j in range(n_taps):
        acc[o + j] += a * t1[j]


@numba.njit(cache=True)
def _line_buffer(n_samples, n_taps):
    """A zeroed accumulator for one line and its margins (:func:`_add_echo`)."""
    return np.zeros(n_samples + 2 * n_taps)


@numba.njit(parallel=True, cache=True, fastmath=False)
def render_columns(z_rest, amp, y_elev, col_line, disp, probe, y_probe, elev_k, use_elev,
                   table, table_os, half_taps, dl, n_nodes, dz, start_depth, out):
    """Scatter-add a sampled pulse for every scatterer of every column and frame.

    z_rest, amp, y_elev : (C, S) rest depth (m), amplitude, elevation (m) of each scatterer
    col_line : (C,) the line whose chain moves column c
    disp : (F, L, n_nodes) absolute node displacement (m); probe, y_probe : (F,) axial and
    elevational probe displacement (m); elev_k = 4 ln2 / fwhm_e^2
    table : (table_os, n_taps) polyphase pulse: table[i, j] = pulse at
        (j - half_taps - i / table_os) RF samples; the echo delay is rounded to the
        nearest 1 / table_os sample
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
        acc = _line_buffer(n_samples, n_taps)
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
            lo, iph = _echo_delay(depth, start_depth, dz, table_os, half_taps)
            _add_echo(acc, a, table[iph], lo)
        for n in range(n_samples):
            buf[n] = acc[n_taps + n]


@numba.njit(cache=True)
def _cell(v, v0, step, n):
    """Grid cell ``i`` and weight ``w`` of ``v`` on the axis ``v0 + k step`` (``k < n``):
    ``v`` lies ``w`` of the way from node ``i`` to ``i + 1``; clamped to the end nodes."""
    pos = (v - v0) / step
    if pos <= 0.0:
        return 0, 0.0
    if pos >= n - 1:
        return n - 2, 1.0
    i = int(pos)
    return i, pos - i


@numba.njit(cache=True)
def _between(u, iz, wz, ix, wx):
    """``u`` (nz, nx) interpolated laterally at ``(ix, wx)`` on rows ``iz`` and ``iz + 1``."""
    u0 = u[iz, ix] * (1.0 - wx) + u[iz, ix + 1] * wx
    u1 = u[iz + 1, ix] * (1.0 - wx) + u[iz + 1, ix + 1] * wx
    return u0, u1


@numba.njit(parallel=True, cache=True, fastmath=False)
def render_field_lines(z_rest, x_rest, amp, y_elev, uz, ux, z0, dgz, x0, dgx, bottom, probe,
                       y_probe, elev_k, use_elev, line_x, beam_k, reach, table, table_os,
                       half_taps, dz, start_depth, out):
    """Every line's noise-free RF from scatterers moved by a 2-D displacement field.

    z_rest, x_rest, amp, y_elev : (C, S) rest depth (m), rest lateral position (m),
        amplitude, elevation (m) of each scatterer
    uz, ux : (F, nz, nx) absolute axial (+ deeper) and lateral displacement (m) on the
        regular grid ``z0 + i dgz``, ``x0 + k dgx``; bilinear inside, the nearest edge value
        outside, 0 below ``bottom`` (the fixed bottom, m)
    probe, y_probe : (F,) axial and elevational probe displacement (m); elev_k = 4 ln2 / fwhm_e^2
    line_x : (L,) lateral position of each line (m); beam_k = 4 ln2 / fwhm^2: a scatterer at
        displaced lateral x adds to line l with weight exp(-beam_k (x - line_x[l])^2) when
        |x - line_x[l]| <= reach (m)
    table : the polyphase pulse of :func:`render_columns` (delay rounded to 1 / table_os)
    out : (F, L, n_samples) float32, overwritten

    First pass (frames x columns): each scatterer's displacement, delay and elevation
    weight, computed once per frame; second pass (frames x lines): the scatter-add of the
    scatterers within the beam's reach of the line.
    """
    n_frames, n_lines, n_samples = out.shape
    n_cols, n_scat = z_rest.shape
    n_taps = table.shape[1]
    nz = uz.shape[1]
    nx = uz.shape[2]
    base = np.empty((n_frames, n_cols, n_scat), np.int64)
    phase = np.empty((n_frames, n_cols, n_scat), np.int64)
    weight = np.empty((n_frames, n_cols, n_scat))
    x_disp = np.empty((n_frames, n_cols, n_scat))
    x_lo = np.empty((n_frames, n_cols))
    x_hi = np.empty((n_frames, n_cols))
    for job in numba.prange(n_frames * n_cols):
        f = job // n_cols
        c = job % n_cols
        p = probe[f]
        yp = y_probe[f]
        lo = np.inf
        hi = -np.inf
        for s in range(n_scat):
            z = z_rest[c, s]
            x = x_rest[c, s]
            a = amp[c, s]
            if use_elev:
                dy = y_elev[c, s] - yp
                a = a * np.exp(-elev_k * dy * dy)
            depth = z - p
            if z <= bottom:
                iz, wz = _cell(z, z0, dgz, nz)
                ix, wx = _cell(x, x0, dgx, nx)
                u0, u1 = _between(uz[f], iz, wz, ix, wx)
                # the column kernel's sum in its order, so that a field equal to a chain's
                # gives the same delays to the last bit
                depth = z + u0 * (1.0 - wz) + u1 * wz - p    # seen from the moving probe
                v0, v1 = _between(ux[f], iz, wz, ix, wx)
                x = x + v0 * (1.0 - wz) + v1 * wz
            lo_s, iph = _echo_delay(depth, start_depth, dz, table_os, half_taps)
            base[f, c, s] = lo_s
            phase[f, c, s] = iph
            weight[f, c, s] = a
            x_disp[f, c, s] = x
            lo = min(lo, x)
            hi = max(hi, x)
        x_lo[f, c] = lo
        x_hi[f, c] = hi
    for job in numba.prange(n_frames * n_lines):
        f = job // n_lines
        l = job % n_lines
        xl = line_x[l]
        acc = _line_buffer(n_samples, n_taps)
        for c in range(n_cols):
            if x_hi[f, c] < xl - reach or x_lo[f, c] > xl + reach:
                continue
            for s in range(n_scat):
                dx = x_disp[f, c, s] - xl
                if dx > reach or dx < -reach:
                    continue
                a = weight[f, c, s] * np.exp(-beam_k * dx * dx)   # lateral beam profile
                _add_echo(acc, a, table[phase[f, c, s]], base[f, c, s])
        o = out[f, l]
        for n in range(n_samples):
            o[n] = acc[n_taps + n]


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


def _ziggurat_tables():
    """Tables of Marsaglia & Tsang's ziggurat for the standard normal (128 layers)."""
    m1 = 2147483648.0
    dn = tn = 3.442619855899
    vn = 9.91256303526217e-3
    kn = np.zeros(128)
    wn = np.zeros(128)
    fn = np.zeros(128)
    q = vn / np.exp(-0.5 * dn * dn)
    kn[0] = (dn / q) * m1
    kn[1] = 0.0
    wn[0] = q / m1
    wn[127] = dn / m1
    fn[0] = 1.0
    fn[127] = np.exp(-0.5 * dn * dn)
    for i in range(126, 0, -1):
        dn = np.sqrt(-2.0 * np.log(vn / dn + np.exp(-0.5 * dn * dn)))
        kn[i + 1] = (dn / tn) * m1
        tn = dn
        fn[i] = np.exp(-0.5 * dn * dn)
        wn[i] = dn / m1
    return kn, wn, fn


ZIGGURAT = _ziggurat_tables()
_ZIG_R = 3.442619855899


@numba.njit(inline="always")
def _uniform(state):
    state, r = _xorshift64star(state)
    return state, ((r >> np.uint64(11)) + np.uint64(1)) * (1.0 / 9007199254740992.0)


@numba.njit(inline="always")
def _normal(state, kn, wn, fn):
    """One standard normal (ziggurat of Marsaglia & Tsang 2000) from a xorshift64* stream.

    The layer index and the signed 32-bit value come from disjoint bits of one draw.
    """
    while True:
        state, r = _xorshift64star(state)
        hz = np.int64(np.int32(np.uint32(r >> np.uint64(32))))
        iz = np.int64((r >> np.uint64(8)) & np.uint64(127))
        if abs(hz) < kn[iz]:
            return state, hz * wn[iz]
        x = hz * wn[iz]
        if iz == 0:                         # the tail beyond R
            while True:
                state, u1 = _uniform(state)
                state, u2 = _uniform(state)
                xt = -np.log(u1) / _ZIG_R
                yt = -np.log(u2)
                if yt + yt >= xt * xt:
                    break
            return state, (_ZIG_R + xt) if hz > 0 else -(_ZIG_R + xt)
        state, u = _uniform(state)
        if fn[iz] + u * (fn[iz - 1] - fn[iz]) < np.exp(-0.5 * x * x):
            return state, x


@numba.njit(parallel=True, cache=True)
def mix_lines(cols, weights, noise_seed, first_frame, use_noise, noise_sigma, gain, scale,
              to_int, out, kn, wn, fn):
    """Lateral beam profile, electronic noise, TGC and output scaling.

    out[f, l] = scale * gain * (sum_d weights[d] cols[f, l + d] + noise_sigma * n[f, l])

    ``out`` is float32 (one compiled signature); with ``to_int`` its values are rounded
    to integers and clipped to the int16 range, for an exact cast afterwards.
    ``kn, wn, fn`` are the ziggurat tables (:data:`ZIGGURAT`).
    The noise ``n`` is standard Gaussian (ziggurat on a xorshift64* stream), its stream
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
            for n in range(n_samples):
                state, g = _normal(state, kn, wn, fn)
                acc[n] += noise_sigma * g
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
