"""Whether a scan is long enough to identify: the one rule `vibroelasto run`, `batch` and a
notebook share (:func:`identification_plan`).

A scan too short for its identification method (a pre/post compression pair, a freehand
sequence of a few frames) still gets its B-mode, displacement and strain images and a
report; the pipeline then leaves out compensation and identification and says why in one
line (:attr:`IdentificationPlan.message`). A scan long enough that identification then
refuses for another reason (no coherent band, a still scan) is an error as before.

The minimums are the identification methods' own (``identification/_tf.py``
``check_input``: two Welch segments of 8 frames; ``identification/_msd.py``: the band-pass
derivative's edge frames); ``tests/pipeline/test_plan.py`` holds this rule to the
methods' refusals at the threshold, so a change there fails a test here.
"""
from __future__ import annotations

from dataclasses import dataclass

#: Frames every method's spectra need: two Welch segments of 8 frames (the transfer
#: functions of ``tf`` and ``fem``).
MIN_FRAMES_SPECTRA = 16


@dataclass(frozen=True)
class IdentificationPlan:
    """Whether identification runs on a scan, and if not, why.

    Attributes
    ----------
    run : bool
        The scan has the frames the method needs.
    method : str
        The identification method the rule was applied for.
    n_frames : int
        Frames of the scan.
    min_frames : int
        The fewest frames the method accepts at this frame rate.
    reason : str
        Why identification is not run, with the numbers ("" when it runs).
    """
    run: bool
    method: str
    n_frames: int
    min_frames: int
    reason: str = ""

    @property
    def message(self) -> str:
        """The one line the command prints when identification is not run ("" when it
        runs)."""
        return "" if self.run else f"identification not run: {self.reason}"


def identification_plan(n_frames: int, *, frame_rate_hz: float, params=None
                        ) -> IdentificationPlan:
    """Whether a scan of ``n_frames`` frames at ``frame_rate_hz`` is long enough for the
    identification ``params`` asks for.

    Parameters
    ----------
    n_frames : int
        Frames of the scan (at least 2: tracking needs a pair).
    frame_rate_hz : float
        Frames per second, in Hz.
    params : IdentificationParams, optional
        Default: the defaults (method ``tf``).

    Returns
    -------
    IdentificationPlan

    Examples
    --------
    A pre/post compression pair, and a 2 s vibration scan:

    >>> from vibroelasto.pipeline import identification_plan
    >>> plan = identification_plan(2, frame_rate_hz=23.0)
    >>> plan.run, plan.min_frames
    (False, 16)
    >>> print(plan.message)
    identification not run: 2 frames, transfer functions need at least 16 (two Welch
    segments of 8); images of B-mode, displacement and strain only
    >>> identification_plan(200, frame_rate_hz=100.0).run
    True
    """
    from vibroelasto.identification import IdentificationParams

    params = IdentificationParams() if params is None else params
    n = int(n_frames)
    method = str(params.method)
    tail = "; images of B-mode, displacement and strain only"
    if n < MIN_FRAMES_SPECTRA:
        what = ("transfer functions" if not params.msd_method else
                f"{method}'s choice of band (Welch spectra)")
        return IdentificationPlan(False, method, n, MIN_FRAMES_SPECTRA,
                                  f"{n} frames, {what} need at least {MIN_FRAMES_SPECTRA} "
                                  f"(two Welch segments of 8){tail}")
    if params.msd_method and params.msd.derivative == "bandpass":
        from vibroelasto.identification import BandpassFilter

        fs = float(frame_rate_hz)
        # the edge frames depend on the high-pass corner alone (the low-pass corner given
        # is the rule's default at this frame rate)
        edge = BandpassFilter(cutoff_hz=params.msd.cutoff_for(fs),
                              highpass_hz=params.msd.highpass_hz).edge_frames(1.0 / fs)
        need = 4 * edge + 1
        if n < need:
            return IdentificationPlan(
                False, method, n, need,
                f"{n} frames ({n / fs:.3g} s at {fs:g} frames/s), {method}'s "
                f"{params.msd.highpass_hz:g} Hz band-pass high-pass needs more than "
                f"{4 * edge} frames ({4 * edge / fs:.3g} s; it spoils {edge} at each end)"
                f"{tail}")
        return IdentificationPlan(True, method, n, need)
    return IdentificationPlan(True, method, n, MIN_FRAMES_SPECTRA)


def check_node_stride(params, n_windows: int) -> None:
    """Refuse a ``node_stride`` set larger than the tracked column allows: every
    ``node_stride``-th window is a node, and every method needs 3 nodes (2 elements) per
    line. With enough windows but too large a stride, the setting is wrong, not the file
    (a :class:`~vibroelasto.errors.ConfigError`, exit 2); too few windows whatever the
    stride is the method's own input error."""
    from vibroelasto.errors import ConfigError
    from vibroelasto.identification.params import section_of

    if params is None:
        return
    # method "auto" picks tf or fem (every window a node): tf's stride is the one to check
    name = "tf" if params.method == "auto" else section_of(params.method)
    if name == "tf":
        stride, key = params.tf.node_stride, "identify.tf.node_stride"
    elif name == "msd":
        stride, key = params.msd.node_stride, "identify.msd.node_stride"
    else:
        return
    if stride is None or n_windows < 3:
        return
    nodes = len(range(0, n_windows, int(stride)))
    if nodes < 3:
        most = (n_windows - 1) // 2
        raise ConfigError(
            f"{key}={stride} leaves {nodes} node(s) per line on {n_windows} tracking "
            f"windows, and identification needs at least 3 (2 elements): set node_stride "
            f"to at most {most} (--node-stride {most})")
