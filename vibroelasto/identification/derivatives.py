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
- :class:`KalmanSmoother`: a Rauch-Tung-Striebel smoother of a white-jerk kinematic
  model (state x, v, a), vectorised across every series at once.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import signal

from vibroelasto._util.validate import check_option, check_positive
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
        aliasing error of the kernel (below 1e-9 while ``cutoff_hz`` is under a fifth of
        the frame rate).
    """
    cutoff_hz: float = 30.0
    name = "consistent"

    def __post_init__(self):
        check_positive("cutoff_hz", self.cutoff_hz)

    def _estimate(self, x, dt_s):
        fs = 1.0 / dt_s
        if self.cutoff_hz > fs / 5:
            raise ValueError(f"cutoff_hz={self.cutoff_hz} must be at most a fifth of the frame "
                             f"rate ({fs / 5:g} Hz) for the sampled Gaussian derivatives to be "
                             "exact; lower it or record faster")
        sigma = math.sqrt(math.log(2.0)) / (2 * math.pi * self.cutoff_hz)
        half = int(math.ceil(6 * sigma / dt_s))
        t = np.arange(-half, half + 1) * dt_s
        g = np.exp(-t * t / (2 * sigma * sigma)) / (math.sqrt(2 * math.pi) * sigma) * dt_s
        g1 = -t / sigma ** 2 * g                              # g'(t)
        g2 = (t * t / sigma ** 4 - 1 / sigma ** 2) * g        # g''(t)
        return Kinematics(x=_convolve(x, g), v=_convolve(x, g1), a=_convolve(x, g2),
                          trim=min(half, x.shape[0] // 4))


def _convolve(x, kernel):
    """``y[n] = sum_k kernel[k] x[n - k + half]`` along axis 0, 'same' length."""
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


ESTIMATORS = {"thesis": ThesisFilter, "consistent": ConsistentFilter, "kalman": KalmanSmoother}


def make_estimator(name: str, cutoff_hz: float) -> DerivativeEstimator:
    """The estimator called ``name`` (``thesis``, ``consistent``, ``kalman``)."""
    check_option("derivative", name, ESTIMATORS)
    return ESTIMATORS[name](cutoff_hz=cutoff_hz)
