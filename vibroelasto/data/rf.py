"""RF speckle synthesis: moving scatterers seen from a moving probe.

Model (docs/simulation.md):

- **Pulse**: ``p(t) = exp(-t^2 / (2 s^2)) cos(2 pi f0 t)``; its amplitude spectrum falls to
  -6 dB at ``f0 (1 +- B/2)`` for fractional bandwidth ``B``:
  ``s = 2 sqrt(2 ln 2) / (2 pi B f0)`` (scipy.signal.gausspulse with ``bwr=-6``).
- **Scatterers** (2-D, depth x lateral, plus an elevation used only for out-of-plane
  motion): uniform positions, ``scatterers_per_cell`` per resolution cell (axial
  -6 dB envelope length times lateral beam FWHM), Gaussian or Rayleigh (random sign)
  amplitudes. Each scatterer lives in the lateral column of its nearest A-line and moves
  with that line's chain: depth ``z + u(z, t)`` with ``u`` interpolated between nodes.
- **Echo**: each column's RF is ``sum_s a_s p(t - 2 (z_s + u_s - x_probe) / c)``: the
  scatterers move, not the image, and every echo is timed from the moving probe face.
- **Lateral beam profile**: the A-line at lateral position ``x_l`` is the sum of the
  columns at ``x_l + d pitch`` weighted by a Gaussian beam of FWHM ``beam_fwhm_m``
  (``d`` up to the 1e-2 point), i.e. a separable point-spread function whose lateral part
  is sampled at the line pitch.
- **2-D motion** (:meth:`RFRenderer.frames_field`): each scatterer also has a lateral rest
  position ``x_s``, uniform within its column's cell, and moves with a displacement field
  ``(u_z, u_x)`` given on a grid (bilinear); its echo goes to every line within the beam's
  reach, weighted by the same Gaussian at its displaced lateral position,
  ``exp(-4 ln2 (x_s + u_x - x_l)^2 / fwhm^2)``. With every scatterer at its column's
  centre and no lateral motion this is the column model above.
- **Out-of-plane motion** (optional): scatterer amplitudes are weighted by a Gaussian
  elevational beam ``exp(-4 ln2 (y_s - y_probe)^2 / fwhm_e^2)`` with the probe's
  elevational displacement ``y_probe = out_of_plane_fraction * x_probe``.
- **Attenuation** (optional, narrow-band at ``f0``): amplitude ``10^(-2 alpha f0 z / 20)``
  with ``alpha`` in dB/(cm MHz); **TGC** multiplies sample depth ``z`` by the inverse gain.
- **Noise**: white Gaussian, RMS = RMS of the first frame's noise-free RF / 10^(snr_db/20).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vibroelasto._util.validate import check_nonnegative, check_positive, check_range

#: Pulse table oversampling (phases per RF sample): each echo's delay is rounded to the
#: nearest 1/1024 sample (error uniform in +-0.0005 sample, independent between
#: scatterers, i.e. phase noise about -70 dB at f0/fs = 1/8).
TABLE_OVERSAMPLE = 1024
#: Envelope level at which the pulse is cut, relative to its peak.
PULSE_CUTOFF = 1e-3
#: Lateral beam weight below which a neighbouring column (or, with 2-D motion, a
#: scatterer) is left out of a line.
BEAM_CUTOFF = 1e-2


#: The strongest attenuation simulated (bone's); beyond it the echoes vanish within
#: millimetres.
MAX_ATTENUATION_DB_PER_CM_MHZ = 20.0


@dataclass(frozen=True)
class RFParams:
    """How the RF is formed.

    Parameters
    ----------
    sampling_frequency_hz : float
        Axial sampling frequency, Hz (default 40 MHz).
    center_frequency_hz : float
        Pulse centre frequency, Hz (default 5 MHz).
    fractional_bandwidth : float
        -6 dB width of the pulse's amplitude spectrum over ``center_frequency_hz`` (0.6).
    speed_of_sound_m_s : float
        m/s (1540).
    depth_m : float or None
        Imaged depth from ``start_depth_m``, metres; default the phantom's depth.
    start_depth_m : float
        Depth of sample 0, metres (0: the probe face).
    line_pitch_m : float
        Lateral distance between A-lines, metres (0.3 mm).
    beam_fwhm_m : float
        Lateral -6 dB beam width, metres (0.6 mm: about lambda times an f-number of 2).
    scatterers_per_cell : float
        Scatterers per resolution cell (10: fully developed speckle).
    amplitudes : str
        ``gaussian`` or ``rayleigh`` (Rayleigh magnitude with a random sign).
    snr_db : float or None
        Electronic noise, signal RMS over noise RMS in dB (40); None for no noise.
    attenuation_db_per_cm_mhz : float
        0 (off); soft tissue is about 0.5.
    tgc : bool
        Compensate the attenuation with a depth gain (applied to signal and noise).
    out_of_plane_fraction : float
        Elevational probe motion over axial probe motion (0: none).
    elevation_fwhm_m : float
        Elevational -6 dB slice thickness, metres (1.5 mm).
    dtype : str
        ``int16`` (scaled so the first frame's peak is a quarter of full scale) or ``float32``.
    """
    sampling_frequency_hz: float = 40e6
    center_frequency_hz: float = 5e6
    fractional_bandwidth: float = 0.6
    speed_of_sound_m_s: float = 1540.0
    depth_m: float | None = None
    start_depth_m: float = 0.0
    line_pitch_m: float = 0.3e-3
    beam_fwhm_m: float = 0.6e-3
    scatterers_per_cell: float = 10.0
    amplitudes: str = "gaussian"
    snr_db: float | None = 40.0
    attenuation_db_per_cm_mhz: float = 0.0
    tgc: bool = False
    out_of_plane_fraction: float = 0.0
    elevation_fwhm_m: float = 1.5e-3
    dtype: str = "int16"

    def __post_init__(self):
        fs = check_positive("sampling_frequency_hz", self.sampling_frequency_hz)
        f0 = check_positive("center_frequency_hz", self.center_frequency_hz)
        if f0 >= fs / 2:
            raise ValueError(f"center_frequency_hz={f0:g} must be below sampling_frequency_hz/2"
                             f"={fs / 2:g}")
        check_range("fractional_bandwidth", self.fractional_bandwidth, 0.05, 1.5)
        check_range("speed_of_sound_m_s", self.speed_of_sound_m_s, 1000, 2000, unit="m/s")
        if self.depth_m is not None:
            check_positive("depth_m", self.depth_m)
        check_nonnegative("start_depth_m", self.start_depth_m)
        check_positive("line_pitch_m", self.line_pitch_m)
        check_positive("beam_fwhm_m", self.beam_fwhm_m)
        check_positive("scatterers_per_cell", self.scatterers_per_cell)
        if self.amplitudes not in ("gaussian", "rayleigh"):
            raise ValueError(f"amplitudes={self.amplitudes!r} must be 'gaussian' or 'rayleigh'")
        if self.snr_db is not None:
            check_range("snr_db", self.snr_db, -20, 200, unit="dB")
        check_range("attenuation_db_per_cm_mhz", self.attenuation_db_per_cm_mhz, 0,
                    MAX_ATTENUATION_DB_PER_CM_MHZ, unit="dB/cm/MHz",
                    fix="soft tissue is about 0.5, bone about 20")
        check_nonnegative("out_of_plane_fraction", self.out_of_plane_fraction)
        check_positive("elevation_fwhm_m", self.elevation_fwhm_m)
        if self.dtype not in ("int16", "float32"):
            raise ValueError(f"dtype={self.dtype!r} must be 'int16' or 'float32'")

    @property
    def axial_step_m(self) -> float:
        return self.speed_of_sound_m_s / (2 * self.sampling_frequency_hz)

    @property
    def pulse_sigma_s(self) -> float:
        """Standard deviation of the pulse's Gaussian envelope, in seconds."""
        sigma_f = self.fractional_bandwidth * self.center_frequency_hz / (2 * np.sqrt(2 * np.log(2)))
        return 1.0 / (2 * np.pi * sigma_f)

    @property
    def axial_resolution_m(self) -> float:
        """-6 dB (half-amplitude) length of the pulse envelope in depth, metres."""
        return 2 * np.sqrt(2 * np.log(2)) * self.pulse_sigma_s * self.speed_of_sound_m_s / 2

    def n_samples(self, depth_m: float) -> int:
        return int(np.floor(depth_m / self.axial_step_m)) + 1


def pulse(t_s, params: RFParams) -> np.ndarray:
    """The transmit-receive pulse at times ``t_s`` (seconds)."""
    s = params.pulse_sigma_s
    t = np.asarray(t_s, float)
    return np.exp(-t ** 2 / (2 * s ** 2)) * np.cos(2 * np.pi * params.center_frequency_hz * t)


def pulse_table(params: RFParams):
    """Polyphase pulse table ``(TABLE_OVERSAMPLE, n_taps)`` and ``half_taps``.

    ``table[i, j]`` is the pulse at ``j - half_taps - i / TABLE_OVERSAMPLE`` RF samples: an
    echo delayed by ``tau = base + i / TABLE_OVERSAMPLE`` samples adds ``table[i]`` at
    samples ``base - half_taps ...``.
    """
    s_samples = params.pulse_sigma_s * params.sampling_frequency_hz
    half = s_samples * np.sqrt(-2 * np.log(PULSE_CUTOFF))
    half_taps = int(np.ceil(half))
    j = np.arange(2 * half_taps + 2)
    i = np.arange(TABLE_OVERSAMPLE)[:, None]
    x = j[None, :] - half_taps - i / TABLE_OVERSAMPLE
    return np.ascontiguousarray(pulse(x / params.sampling_frequency_hz, params)), half_taps


def beam_profile(params: RFParams):
    """The lateral beam ``exp(-k x^2)``: ``(k, reach_m)``, ``k = 4 ln2 / beam_fwhm_m^2`` in
    1/m^2 and ``reach_m`` the lateral distance where it falls to :data:`BEAM_CUTOFF`."""
    k = 4 * np.log(2) / params.beam_fwhm_m ** 2
    return k, float(np.sqrt(-np.log(BEAM_CUTOFF) / k))


def beam_weights(params: RFParams) -> np.ndarray:
    """Lateral beam profile sampled at the line pitch, ``(2 D + 1,)``, peak 1."""
    k, reach_m = beam_profile(params)
    d_max = int(np.floor(reach_m / params.line_pitch_m))
    d = np.arange(-d_max, d_max + 1) * params.line_pitch_m
    return np.exp(-k * d ** 2)


def line_lateral_m(params: RFParams, n_lines: int, *, n_pad: int = 0) -> np.ndarray:
    """Lateral positions of lines ``-n_pad .. n_lines - 1 + n_pad``, metres: the lines are
    ``line_pitch_m`` apart and centred on lateral 0 (as ``ScanConfig.lateral_m``)."""
    return (np.arange(-n_pad, n_lines + n_pad) - (n_lines - 1) / 2.0) * params.line_pitch_m


@dataclass(frozen=True)
class Scatterers:
    """Scatterers of every lateral column.

    Attributes
    ----------
    depth_m, amplitude, elevation_m : (n_columns, n_per_column) arrays
    column_line : (n_columns,) the line whose chain moves each column (edge columns reuse
        the edge line).
    n_pad : int
        Columns beyond each edge (the beam's half width in lines).
    lateral_m : (n_columns, n_per_column) array or None
        Lateral rest position of each scatterer, metres, uniform within its column's cell
        (:func:`line_lateral_m` +- half a pitch); needed for 2-D motion only, None where
        not drawn.
    """
    depth_m: np.ndarray
    amplitude: np.ndarray
    elevation_m: np.ndarray
    column_line: np.ndarray
    n_pad: int
    lateral_m: np.ndarray | None = None


def make_scatterers(params: RFParams, *, n_lines: int, tissue_depth_m: float,
                    rng: np.random.Generator,
                    lateral_rng: np.random.Generator | None = None) -> Scatterers:
    """Random scatterers over ``[0, tissue_depth_m]`` for ``n_lines`` lines.

    ``lateral_rng`` (for 2-D motion) draws each scatterer's lateral rest position, uniform
    within its column's cell; it is a stream of its own so that ``rng``'s draws (depth,
    amplitude, elevation) are the same with it or without it.
    """
    n_pad = (len(beam_weights(params)) - 1) // 2
    n_cols = n_lines + 2 * n_pad
    cells = (tissue_depth_m / params.axial_resolution_m) * (params.line_pitch_m /
                                                            params.beam_fwhm_m)
    n_per = max(1, int(round(params.scatterers_per_cell * cells)))
    z = rng.uniform(0.0, tissue_depth_m, (n_cols, n_per))
    if params.amplitudes == "gaussian":
        a = rng.standard_normal((n_cols, n_per))
    else:
        a = rng.rayleigh(np.sqrt(0.5), (n_cols, n_per)) * rng.choice([-1.0, 1.0], (n_cols, n_per))
    y = rng.uniform(-1.5, 1.5, (n_cols, n_per)) * params.elevation_fwhm_m
    if params.attenuation_db_per_cm_mhz > 0:
        a = a * attenuation_gain(z, params)
    col_line = np.clip(np.arange(n_cols) - n_pad, 0, n_lines - 1).astype(np.int64)
    x = None
    if lateral_rng is not None:
        x = line_lateral_m(params, n_lines, n_pad=n_pad)[:, None] + \
            params.line_pitch_m * lateral_rng.uniform(-0.5, 0.5, (n_cols, n_per))
    return Scatterers(depth_m=z, amplitude=a.astype(np.float32), elevation_m=y,
                      column_line=col_line, n_pad=n_pad, lateral_m=x)


def attenuation_gain(depth_m, params: RFParams) -> np.ndarray:
    """Two-way amplitude factor ``10^(-2 alpha f0 z / 20)`` (alpha in dB/(cm MHz))."""
    db = 2 * params.attenuation_db_per_cm_mhz * (params.center_frequency_hz / 1e6) * \
        (np.asarray(depth_m) * 100)
    return 10 ** (-db / 20)


def _regular_axis(name: str, axis) -> tuple[float, float, int]:
    """``(first, step, n)`` of a regular, increasing grid axis of at least two points."""
    a = np.asarray(axis, dtype=np.float64)
    if a.ndim != 1 or a.size < 2 or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be a 1-D array of at least 2 finite values, got shape "
                         f"{a.shape}")
    step = (a[-1] - a[0]) / (a.size - 1)
    if not step > 0 or np.max(np.abs(np.diff(a) - step)) > 1e-6 * step:
        raise ValueError(f"{name} must be increasing and evenly spaced (a regular grid); its "
                         f"steps range over {np.diff(a).min():g}..{np.diff(a).max():g} m")
    return float(a[0]), float(step), int(a.size)


class RFRenderer:
    """Render frames of RF from tissue motion and probe motion.

    Two models of the tissue's motion share the pulse table, the beam, the gain, the noise
    and the output scaling:

    - :meth:`frames`: one 1-D chain per line; each column of scatterers moves with its
      line's chain, and the columns are mixed into lines with :func:`beam_weights`;
    - :meth:`frames_field`: a 2-D (axial, lateral) displacement field on a grid; each
      scatterer moves with the field at its rest position and is weighted by the beam at
      its displaced lateral position (needs ``scatterers.lateral_m``).

    Parameters
    ----------
    params : RFParams
    scatterers : Scatterers
    n_samples : int
    node_spacing_m : float or None
        Distance between chain nodes (node i at depth i * spacing), metres; for
        :meth:`frames` only.
    n_nodes : int or None
        Chain nodes per line; for :meth:`frames` only.
    """

    def __init__(self, params: RFParams, scatterers: Scatterers, *, n_samples: int,
                 node_spacing_m: float | None = None, n_nodes: int | None = None):
        self.params = params
        self.sc = scatterers
        self.table, self.half = pulse_table(params)
        self.weights = beam_weights(params).astype(np.float32)
        self.dl = None if node_spacing_m is None else float(node_spacing_m)
        self.n_nodes = None if n_nodes is None else int(n_nodes)
        self.n_samples = int(n_samples)
        self.n_lines = scatterers.depth_m.shape[0] - 2 * scatterers.n_pad
        z = params.start_depth_m + np.arange(self.n_samples) * params.axial_step_m
        if params.tgc and params.attenuation_db_per_cm_mhz > 0:
            self.gain = (1.0 / attenuation_gain(z, params)).astype(np.float32)
        else:
            self.gain = np.ones(self.n_samples, np.float32)
        self.noise_sigma = None   # set from the first frame
        self.scale = None

    def _probe(self, probe_displacement_m, n_frames: int) -> np.ndarray:
        probe = np.ascontiguousarray(probe_displacement_m, dtype=np.float64)
        if probe.shape != (n_frames,):
            raise ValueError(f"probe_displacement_m has shape {probe.shape}; it must be "
                             f"(n_frames,) = ({n_frames},)")
        return probe

    def columns(self, node_displacement_m, probe_displacement_m) -> np.ndarray:
        """Noise-free RF of every column, ``(F, n_columns, n_samples)`` float32."""
        from vibroelasto.data._kernels import render_columns

        if self.n_nodes is None or self.dl is None:
            raise ValueError("chain motion needs the chain: make the renderer with "
                             "node_spacing_m and n_nodes")
        disp = np.ascontiguousarray(node_displacement_m, dtype=np.float64)
        n_frames = disp.shape[0]
        if disp.shape[1:] != (self.n_lines, self.n_nodes):
            raise ValueError(f"node displacement {disp.shape} must be "
                             f"(F, n_lines={self.n_lines}, n_nodes={self.n_nodes})")
        probe = self._probe(probe_displacement_m, n_frames)
        out = np.empty((n_frames, self.sc.depth_m.shape[0], self.n_samples), np.float32)
        p = self.params
        use_elev = p.out_of_plane_fraction > 0
        render_columns(self.sc.depth_m, self.sc.amplitude, self.sc.elevation_m,
                       self.sc.column_line, disp, probe, probe * p.out_of_plane_fraction,
                       4 * np.log(2) / p.elevation_fwhm_m ** 2, use_elev, self.table,
                       TABLE_OVERSAMPLE, self.half, self.dl, self.n_nodes, p.axial_step_m,
                       p.start_depth_m, out)
        return out

    def lines_field(self, uz_m, ux_m, grid_depth_m, grid_lateral_m, probe_displacement_m, *,
                    bottom_depth_m: float | None = None) -> np.ndarray:
        """Noise-free RF of every line moved by a 2-D field, ``(F, n_lines, n_samples)``
        float32; the arguments are :meth:`frames_field`'s."""
        from vibroelasto.data._kernels import render_field_lines

        if self.sc.lateral_m is None:
            raise ValueError("2-D motion needs each scatterer's lateral position: make the "
                             "scatterers with make_scatterers(..., lateral_rng=...)")
        z0, dgz, nz = _regular_axis("grid_depth_m", grid_depth_m)
        x0, dgx, nx = _regular_axis("grid_lateral_m", grid_lateral_m)
        uz = np.ascontiguousarray(uz_m, dtype=np.float64)
        ux = np.ascontiguousarray(ux_m, dtype=np.float64)
        if uz.ndim != 3 or uz.shape[1:] != (nz, nx) or ux.shape != uz.shape:
            raise ValueError(f"uz_m {uz.shape} and ux_m {ux.shape} must both be "
                             f"(n_frames, nz={nz}, nx={nx}), the grid axes' lengths")
        if not (np.all(np.isfinite(uz)) and np.all(np.isfinite(ux))):
            raise ValueError("uz_m and ux_m must be finite")
        bottom = z0 + dgz * (nz - 1) if bottom_depth_m is None else float(bottom_depth_m)
        n_frames = uz.shape[0]
        probe = self._probe(probe_displacement_m, n_frames)
        p = self.params
        k, reach_m = beam_profile(p)
        out = np.empty((n_frames, self.n_lines, self.n_samples), np.float32)
        render_field_lines(self.sc.depth_m, self.sc.lateral_m, self.sc.amplitude,
                           self.sc.elevation_m, uz, ux, z0, dgz, x0, dgx, bottom, probe,
                           probe * p.out_of_plane_fraction,
                           4 * np.log(2) / p.elevation_fwhm_m ** 2,
                           p.out_of_plane_fraction > 0, line_lateral_m(p, self.n_lines), k,
                           reach_m, self.table, TABLE_OVERSAMPLE, self.half, p.axial_step_m,
                           p.start_depth_m, out)
        return out

    def frames(self, node_displacement_m, probe_displacement_m, *, first_frame: int = 0,
               noise_seed: int = 0) -> np.ndarray:
        """RF frames ``(F, n_lines, n_samples)`` in ``params.dtype``, from chain motion.

        ``node_displacement_m`` is ``(F, n_lines, n_nodes)``, absolute, + deeper;
        ``probe_displacement_m`` ``(F,)``, + into the tissue. ``first_frame`` is the index
        of the first of these frames in the scan: the noise of a frame depends on
        ``(noise_seed, frame index, line)`` only. The noise level and the int16 scale are
        fixed by the first call (of this method or :meth:`frames_field`).
        """
        cols = self.columns(node_displacement_m, probe_displacement_m)
        return self._finish(cols, self.weights, first_frame, noise_seed)

    def frames_field(self, uz_m, ux_m, grid_depth_m, grid_lateral_m, probe_displacement_m,
                     *, first_frame: int = 0, noise_seed: int = 0,
                     bottom_depth_m: float | None = None) -> np.ndarray:
        """RF frames ``(F, n_lines, n_samples)`` in ``params.dtype``, from 2-D motion.

        Parameters
        ----------
        uz_m, ux_m : (F, nz, nx) arrays
            Absolute axial (+ deeper, away from the probe) and lateral (+ towards larger
            lateral position) tissue displacement, metres, on the grid below.
        grid_depth_m : (nz,) array
            Rest depth of each grid row, metres (regular, increasing).
        grid_lateral_m : (nx,) array
            Lateral position of each grid column, metres (regular, increasing), on the
            lines' axis (:func:`line_lateral_m`: lines centred on lateral 0).
        probe_displacement_m : (F,) array
            Absolute probe displacement, metres, + into the tissue; echoes are timed from
            the moving probe.
        first_frame, noise_seed : int
            As in :meth:`frames`; the same keys give the same noise in both.
        bottom_depth_m : float or None
            The fixed bottom: scatterers deeper than it do not move. Default: the grid's
            last row.

        Notes
        -----
        Each scatterer's displacement is the bilinear interpolation of ``(uz, ux)`` at its
        rest position (outside the grid, the nearest edge value); it adds
        ``a exp(-4 ln2 (x_s + u_x - x_l)^2 / beam_fwhm_m^2) p(t - 2 (z_s + u_z - x_probe) / c)``
        to every line ``l`` with ``|x_s + u_x - x_l|`` within the beam's reach (the
        :data:`BEAM_CUTOFF` point), with the elevation and attenuation weighting of
        :meth:`frames`.
        """
        lines = self.lines_field(uz_m, ux_m, grid_depth_m, grid_lateral_m,
                                 probe_displacement_m, bottom_depth_m=bottom_depth_m)
        return self._finish(lines, np.ones(1, np.float32), first_frame, noise_seed)

    def _finish(self, cols, weights, first_frame: int, noise_seed: int) -> np.ndarray:
        """Lines from ``cols`` mixed with ``weights`` (a single weight 1: ``cols`` are the
        lines already), plus noise, gain and the output scaling."""
        from vibroelasto.data._kernels import ZIGGURAT, mix_lines

        n_frames = cols.shape[0]
        p = self.params
        use_noise = p.snr_db is not None
        seed = np.uint64(int(noise_seed) % 2 ** 64)
        if self.noise_sigma is None:
            clean = np.empty((1, self.n_lines, self.n_samples), np.float32)
            mix_lines(cols[:1], weights, seed, 0, False, 0.0, np.ones_like(self.gain),
                      1.0, False, clean, *ZIGGURAT)
            rms = float(np.sqrt(np.mean(clean.astype(np.float64) ** 2)))
            self.noise_sigma = rms / 10 ** (p.snr_db / 20) if use_noise else 0.0
            if p.dtype == "int16":
                peak = (float(np.max(np.abs(clean))) + 4 * self.noise_sigma) * float(self.gain.max())
                self.scale = 0.25 * 32767 / peak if peak > 0 else 1.0
            else:
                self.scale = 1.0
        # the kernel writes float32 only (one compiled signature); int16 samples leave it
        # rounded and clipped, so the cast below is exact
        out = np.empty((n_frames, self.n_lines, self.n_samples), np.float32)
        mix_lines(cols, weights, seed, int(first_frame), use_noise, float(self.noise_sigma),
                  self.gain, float(self.scale), p.dtype == "int16", out, *ZIGGURAT)
        return out.astype(np.int16) if p.dtype == "int16" else out
