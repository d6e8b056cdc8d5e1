"""Identification parameters for the tests' chains.

The chains these tests simulate have one mass per tracking window (the thesis's set-ups,
5.1.4 and 5.2.2), so every window is a node (``node_stride = 1``, where the default 4
averages four windows of a finer continuum), and the transfer-function band rule looks up
to 5 Hz (their excitations are coherent from the lowest bins, where the default 10 Hz
suits the default 5-25 Hz sweep). Their masses are lumped at the nodes, so the MSD
methods use the thesis's lumped mass model (the default, consistent bar elements, is
for elements that span a continuum).
"""
from vibroelasto.identification import IdentificationParams
from vibroelasto.identification.params import section_of

#: The settings above, per section of the parameters.
PER_WINDOW = {"tf": {"node_stride": 1, "max_band_hz": 5.0},
              "msd": {"node_stride": 1, "mass_model": "lumped"}, "fem": {}}


def chain_params(method: str = "tf", **kw) -> IdentificationParams:
    """``IdentificationParams`` of ``method`` with :data:`PER_WINDOW` under ``kw``."""
    return IdentificationParams(method=method, **{**PER_WINDOW[section_of(method)], **kw})


def per_window_flags(method: str = "tf") -> list:
    """The same settings as ``vibroelasto identify`` flags, for ``method``."""
    if section_of(method) == "msd":
        return ["--node-stride", "1", "--mass-model", "lumped"]
    return ["--node-stride", "1", "--max-band", "5"]
