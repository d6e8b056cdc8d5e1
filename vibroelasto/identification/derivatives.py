"""Derivative estimators: displacement -> (displacement, velocity, acceleration).

Interchangeable strategies behind one small base class (the pysindy pattern). Every
estimator works along axis 0 (time) of an array of any shape and returns the three
signals it estimates on the same samples, plus how many samples at each end are
unreliable (filter transients), which the identification drops.

- :class:`ThesisFilter`: the derivative filters of the thesis (5.1.4): velocity
  ``s (a/(s+a))^2 x`` and acceleration ``s^2 (a/(s+a))^2 x``, causal, while the
  displacement is used unfiltered. Kept to reproduce the thesis and its bias: the
  low-pass delays and attenuates v and a but not x, so ``M a + B v + K x = 0`` no longer
  holds between the three.
- :class:`ConsistentFilter`: one zero-phase Gaussian low-pass ``G`` applied to x, and its
  exact derivatives ``G'``, ``G''`` giving v and a. Because the same linear filter acts
  on all three, the filtered signals satisfy the chain's equation exactly (the
  state-variable-filter idea of continuous-time identification).
- :class:`BandpassFilter`: :class:`ConsistentFilter` with a high-pass as well: the
  difference of two zero-phase Gaussians, with their exact derivatives. Still one linear
  filter on x, v and a, so the chain's equation still holds for the filtered signals, and
  the drift of motion accumulated by a tracker (a random walk, whose power grows as
  1 / f^2 towards 0 Hz) no longer reaches the stiffness terms.
- :class:`KalmanSmoother`: a Rauch-Tung-Striebel smoother of a white-jerk kinematic
  model (state x, v, a), vectorised across every series at once.

Every estimator also smooths a signal that is already an acceleration (an accelerometer
record) the way it smooths the acceleration it derives (:meth:`DerivativeEstimator.smooth`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vibroelasto._util.validate import check_option, check_positive
from vibroelasto.errors import ConfigError
from vibroelasto.identification._kalman import rts_vectorised


@dataclass(frozen=True)
class Kinematics:
    """Displacement, velocity and acceleration estimated on the same samples.

    Attributes
    ----------
    x, v, a : ndarray
        Same shape as the input; metres, m/s and m/s^2 for a displacement input.
    trim : int
        Samples at each end to discard (filter transients and edge effects).
    """
    x: np.ndarray
    v: np.ndarray
    a: np.ndarray
    trim: int


class DerivativeEstimator:
    """Base class: ``estimator(x, dt_s)`` returns :class:`Kinematics` along axis 0."""

    name = "base"

    def __call__(self, x, dt_s: float) -> Kinematics:
        x = np.asarray(x, dtype=float)
        dt_s = check_positive("dt_s", dt_s)
        if x.ndim == 0 or x.shape[0] < 3:
            raise ValueError(f"need at least 3 samples along axis 0 to differentiate, got "
                             f"shape {x.shape}")
        return self._estimate(x, dt_s)

    def smooth(self, y, dt_s: float) -> np.ndarray:
        """``y`` (an acceleration record) through the filter that gives the estimated
        acceleration from the true one: for the linear, zero-phase estimators the same
        filter as x, so that ``a`` of a displacement record and ``smooth`` of its exact
        second derivative agree; the others smooth it as a displacement."""
        return self(y, dt_s).x

    def _estimate(self, x: np.ndarray, dt_s: float) -> Kinematics:  # pragma: no cover
        raise NotImplementedError


@dataclass(frozen=True)
class ThesisFilter(DerivativeEstimator):
    """Thesis derivative filters (5.1.4): low-pass ``(a/(s+a))^2`` on v and a only.

    Parameters
    ----------
    cutoff_hz : float
        The low-pass corner ``a / (2 pi)``, in Hz; the thesis sets it to the edge of the
        excitation band (15 Hz).
    """
    cutoff_hz: float = 15.0
    name = "thesis"

    def __post_init__(self):
        check_positive("cutoff_hz", self.cutoff_hz)

    def _estimate(self, x, dt_s):
        fs = 1.0 / dt_s
        if self.cutoff_hz >= fs / 2:
            raise ValueError(f"cutoff_hz={self.cutoff_hz} must be below the Nyquist "
                             f"frequency {fs / 2:g} Hz")
        from scipy import signal

        w = 2 * math.pi * self.cutoff_hz
        den = np.polymul([1.0, w], [1.0, w])                  # (s + a)^2
        # H_v(s) = s a^2 / (s + a)^2, H_a(s) = s^2 a^2 / (s + a)^2, discretised by Tustin
        # with the corner pre-warped; causal, as in the thesis's Simulink model.
        bv, av = signal.bilinear([w * w, 0.0], den, fs=fs)
        ba, aa = signal.bilinear([w * w, 0.0, 0.0], den, fs=fs)
        x0 = x[:1]
        v = signal.lfilter(bv, av, x - x0, axis=0)
        a = signal.lfilter(ba, aa, x - x0, axis=0)
        trim = int(math.ceil(8.0 / (w * dt_s)))              # transient: e^-8 of the start
        return Kinematics(x=x.copy(), v=v, a=a, trim=min(trim, x.shape[0] // 4))


@dataclass(frozen=True)
class ConsistentFilter(DerivativeEstimator):
    """One zero-phase Gaussian low-pass on x, with its exact derivatives for v and a.

    Parameters
    ----------
    cutoff_hz : float
        The -3 dB frequency of the Gaussian low-pass, in Hz. Its kernel
        ``g(t) = exp(-t^2 / (2 sigma^2)) / (sqrt(2 pi) sigma)`` has
        ``sigma = sqrt(ln 2) / (2 pi cutoff_hz)``; v and a use ``g'`` and ``g''``
        sampled on the same grid, so ``v = d x_f / dt`` and ``a = d v / dt`` hold to the
        sampling error of the kernels while ``cutoff_hz`` is at most an eighth of the frame
        rate (their sigma then spans at least 1.3 frames; at a fifth, 0.7 frames, an
        identification of a 24-mass chain, noise-free, was off by 40 %, at an eighth by
        5e-6).
    """
    cutoff_hz: float = 30.0
    name = "consistent"

    def __post_init__(self):
        check_positive("cutoff_hz", self.cutoff_hz)

    def _estimate(self, x, dt_s):
        fs = 1.0 / dt_s
        if self.cutoff_hz > fs / GAUSSIAN_RATE:
            raise ValueError(f"cutoff_hz={self.cutoff_hz} must be at most an eighth of the "
                             f"frame rate ({fs / GAUSSIAN_RATE:g} Hz) for the sampled Gaussian "
                             "derivatives to be exact; lower it or record faster")
        half, g, g1, g2 = gaussian_kernels(self.cutoff_hz, dt_s)
        return Kinematics(x=_convolve(x, g), v=_convolve(x, g1), a=_convolve(x, g2),
                          trim=min(half, x.shape[0] // 4))


#: The Gaussian filters' ``cutoff_hz`` is at most ``frame_rate_hz / GAUSSIAN_RATE``.
GAUSSIAN_RATE = 8.0


def gaussian_kernels(cutoff_hz: float, dt_s: float, *, half_sigmas: float = 6.0):
    """``(half, g, g', g'')`` of the unit-gain Gaussian low-pass whose -3 dB frequency is
    ``cutoff_hz`` (``sigma = sqrt(ln 2) / (2 pi cutoff_hz)``), sampled at ``dt_s`` out to
    ``half_sigmas`` standard deviations either side (``half`` samples)."""
    sigma = math.sqrt(math.log(2.0)) / (2 * math.pi * cutoff_hz)
    half = int(math.ceil(half_sigmas * sigma / dt_s))
    t = np.arange(-half, half + 1) * dt_s
    g = np.exp(-t * t / (2 * sigma * sigma)) / (math.sqrt(2 * math.pi) * sigma) * dt_s
    return half, g, -t / sigma ** 2 * g, (t * t / sigma ** 4 - 1 / sigma ** 2) * g


@dataclass(frozen=True)
class BandpassFilter(DerivativeEstimator):
    """A zero-phase Gaussian band-pass on x, with its exact derivatives for v and a.

    The filter is ``G_hi - G_lo``: the Gaussian low-pass of :class:`ConsistentFilter` at
    ``cutoff_hz`` minus a wider one at ``highpass_hz``. Its gain is
    ``exp(-ln2 (f/f_hi)^2 / 2) - exp(-ln2 (f/f_lo)^2 / 2)``: 0 at 0 Hz, 0.71 - 0.71 at
    each corner's own Gaussian; with the defaults (2 and 30 Hz) 0.87 at 5 Hz, 0.62 at 25
    Hz. v and a use the first and second derivatives of the same kernel, so ``M a + B v
    + K x = 0`` holds for the filtered signals exactly (to the kernels' sampling error,
    while ``cutoff_hz`` is at most an eighth of the frame rate, as for
    :class:`ConsistentFilter`), and an acceleration record is smoothed by the zero-order
    kernel alone.

    Parameters
    ----------
    cutoff_hz : float
        The low-pass corner, in Hz.
    highpass_hz : float
        The high-pass corner, in Hz; below the band the tissue is driven in and above the
        tracker's drift (a random walk has most of its power at the lowest frequencies).
    """
    cutoff_hz: float = 30.0
    highpass_hz: float = 2.0
    name = "bandpass"

    def __post_init__(self):
        check_positive("cutoff_hz", self.cutoff_hz)
        check_positive("highpass_hz", self.highpass_hz)
        if self.highpass_hz >= self.cutoff_hz:
            raise ConfigError(f"highpass_hz={self.highpass_hz:g} must be below "
                              f"cutoff_hz={self.cutoff_hz:g}")

    def _kernels(self, dt_s):
        fs = 1.0 / dt_s
        if self.cutoff_hz > fs / GAUSSIAN_RATE:
            raise ValueError(f"cutoff_hz={self.cutoff_hz} must be at most an eighth of the "
                             f"frame rate ({fs / GAUSSIAN_RATE:g} Hz) for the sampled Gaussian "
                             "derivatives to be exact; lower it or record faster")
        _, *hi = gaussian_kernels(self.cutoff_hz, dt_s)
        # the wide Gaussian to 4 sigma: its tail beyond holds 6e-5 of its weight
        half, *lo = gaussian_kernels(self.highpass_hz, dt_s, half_sigmas=4.0)
        out = []
        for h, w in zip(hi, lo):
            k = -w.copy()
            mid = (len(h) - 1) // 2
            k[half - mid:half + mid + 1] += h
            out.append(k)
        return half, out

    def edge_frames(self, dt_s: float) -> int:
        """Samples at each end where the filtered signals do not obey the equation (the
        wide Gaussian's half-length), all of which :meth:`_estimate` trims."""
        return gaussian_kernels(self.highpass_hz, dt_s, half_sigmas=4.0)[0]

    def _estimate(self, x, dt_s):
        half, (g, g1, g2) = self._kernels(dt_s)
        if x.shape[0] <= 4 * half:
            raise ValueError(f"{x.shape[0]} samples are too few for the {self.highpass_hz:g} "
                             f"Hz high-pass, which spoils {half} at each end: need more than "
                             f"{4 * half}; raise highpass_hz or record longer")
        return Kinematics(x=_convolve(x, g), v=_convolve(x, g1), a=_convolve(x, g2),
                          trim=half)

    def smooth(self, y, dt_s):
        y = np.asarray(y, dtype=float)
        half, (g, _, _) = self._kernels(check_positive("dt_s", dt_s))
        return _convolve(y, g)


def _convolve(x, kernel):
    """``y[n] = sum_k kernel[k] x[n - k + half]`` along axis 0, 'same' length."""
    from scipy import signal

    return signal.oaconvolve(x, kernel.reshape((-1,) + (1,) * (x.ndim - 1)), mode="same",
                             axes=0)


@dataclass(frozen=True)
class KalmanSmoother(DerivativeEstimator):
    """RTS smoother of a white-jerk kinematic model, vectorised across series.

    State ``[x, v, a]``; jerk is white with spectral density ``q``; x is measured with
    variance ``r``. Only ``q / r`` shapes the estimate; it is set from ``cutoff_hz``,
    where the equivalent steady-state (Wiener) smoother of x,
    ``H(w) = 1 / (1 + (w / w_c)^6)``, has gain one half: ``q = r dt w_c^6``.

    Parameters
    ----------
    cutoff_hz : float
        Bandwidth of the smoother (gain 1/2), in Hz.
    """
    cutoff_hz: float = 30.0
    name = "kalman"

    def __post_init__(self):
        check_positive("cutoff_hz", self.cutoff_hz)

    def model(self, dt_s: float):
        """``F, Q, H, R`` of the discrete white-jerk model (R = 1, Q scaled)."""
        return kinematic_model(dt_s, self.cutoff_hz)

    def _estimate(self, x, dt_s):
        if self.cutoff_hz >= 0.5 / dt_s:
            raise ValueError(f"cutoff_hz={self.cutoff_hz} must be below the Nyquist frequency "
                             f"{0.5 / dt_s:g} Hz")
        shape = x.shape
        flat = x.reshape(shape[0], -1)
        xs, vs, as_ = rts_vectorised(flat, *self.model(dt_s))
        trim = int(math.ceil(2.0 / (self.cutoff_hz * dt_s)))
        return Kinematics(x=xs.reshape(shape), v=vs.reshape(shape), a=as_.reshape(shape),
                          trim=min(trim, shape[0] // 4))


def kinematic_model(dt_s: float, cutoff_hz: float):
    """The discrete white-jerk model: ``x_{k+1} = F x_k + w``, ``w ~ N(0, Q)``, ``z = H x + e``."""
    T = dt_s
    F = np.array([[1.0, T, T * T / 2], [0.0, 1.0, T], [0.0, 0.0, 1.0]])
    q = T * (2 * math.pi * cutoff_hz) ** 6                  # q = r dt w_c^6 with r = 1
    Q = q * np.array([[T ** 5 / 20, T ** 4 / 8, T ** 3 / 6],
                      [T ** 4 / 8, T ** 3 / 3, T ** 2 / 2],
                      [T ** 3 / 6, T ** 2 / 2, T]])
    H = np.array([[1.0, 0.0, 0.0]])
    R = np.array([[1.0]])
    return F, Q, H, R


ESTIMATORS = {"bandpass": BandpassFilter, "kalman": KalmanSmoother,
              "consistent": ConsistentFilter, "thesis": ThesisFilter}


# kalman: 20 Hz, the bandwidth the earlier figures of docs/identification.md used
DEFAULT_CUTOFF_HZ = {"bandpass": 30.0, "kalman": 20.0, "consistent": 30.0, "thesis": 15.0}


def default_cutoff_hz(name: str, frame_rate_hz: float) -> float:
    """The bandwidth ``name`` uses when none is given: its class default, for the Gaussian
    filters at most an eighth of the frame rate (where their sampled derivatives stay
    exact)."""
    check_option("derivative", name, ESTIMATORS)
    c = DEFAULT_CUTOFF_HZ[name]
    if name in ("bandpass", "consistent"):
        c = min(c, frame_rate_hz / GAUSSIAN_RATE)
    return c


def make_estimator(name: str, cutoff_hz: float, *, highpass_hz: float | None = None
                   ) -> DerivativeEstimator:
    """The estimator called ``name`` (``bandpass``, ``kalman``, ``consistent``, ``thesis``);
    ``highpass_hz`` for ``bandpass`` only (None: its default)."""
    check_option("derivative", name, ESTIMATORS)
    if name == "bandpass" and highpass_hz is not None:
        return BandpassFilter(cutoff_hz=cutoff_hz, highpass_hz=highpass_hz)
    return ESTIMATORS[name](cutoff_hz=cutoff_hz)
