"""Physical parameters of the probe, its absorber, the voice-coil actuator and the filters.

All values are SI. The named sets are the thesis's tables:

- ``"thesis-ch3"``: Tables 3.1 (actuator), 3.2 (absorber), 3.3 (primary: probe and hand) and
  3.4 (80 Hz low-pass on the accelerometer, 0.5 Hz high-pass before integration).
- ``"thesis-ch4"``: Tables 4.1 (absorber) and 4.2 (primary), the filters of Table 3.4, and no
  actuator dynamics (an ideal force actuator), as the thesis simulates them in 4.1.4.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from vibroelasto._util.limits import check_ceiling
from vibroelasto._util.validate import check_nonnegative, check_positive
from vibroelasto.errors import ConfigError


#: The magnitudes (SI units) a parameter of the models may take: far beyond any probe or
#: hand, and small enough that the combined system's polynomials (products of up to eight
#: parameters) never overflow.
VALUE_RANGE = (1e-9, 1e9)


def _value(name: str, value, *, zero: bool = False, fix: str | None = None) -> float:
    """``value`` checked: finite, > 0 (or >= 0 with ``zero``) and, unless 0, within
    VALUE_RANGE; a ConfigError naming the parameter otherwise."""
    v = (check_nonnegative if zero else check_positive)(name, value, fix=fix)
    lo, hi = VALUE_RANGE
    if v != 0 and not lo <= v <= hi:
        raise ConfigError(f"{name}={v:g} is outside [{lo:g}, {hi:g}], the magnitudes (SI "
                          "units) the models compute with" + (f"; {fix}" if fix else ""))
    return v


@dataclass(frozen=True)
class AbsorberParams:
    """The absorber: a mass on a spring and damper inside the probe housing.

    Parameters
    ----------
    mass_kg : float
        Absorber mass ``ma``, in kg (> 0).
    stiffness_n_per_m : float
        Absorber spring ``ka``, in N/m (> 0).
    damping_n_s_per_m : float
        Absorber viscous damping ``ba``, in N s/m (>= 0).
    coulomb_friction_n : float
        Coulomb friction force ``Ff`` between the absorber mass and the housing, in N (>= 0).
    friction_slope_n_s_per_m : float
        Slope ``M`` of the continuous friction model ``f = Ff clip(M v / Ff, -1, 1)`` (thesis
        Fig 4.11), in N s/m (> 0); 100 N s/m in the thesis.
    """

    mass_kg: float = 0.2
    stiffness_n_per_m: float = 637.0
    damping_n_s_per_m: float = 3.6
    coulomb_friction_n: float = 0.0
    friction_slope_n_s_per_m: float = 100.0

    def __post_init__(self):
        _value("absorber.mass_kg", self.mass_kg)
        _value("absorber.stiffness_n_per_m", self.stiffness_n_per_m)
        _value("absorber.damping_n_s_per_m", self.damping_n_s_per_m, zero=True)
        _value("absorber.coulomb_friction_n", self.coulomb_friction_n, zero=True)
        _value("absorber.friction_slope_n_s_per_m", self.friction_slope_n_s_per_m)

    @property
    def natural_frequency_hz(self) -> float:
        return math.sqrt(self.stiffness_n_per_m / self.mass_kg) / (2 * math.pi)

    @property
    def damping_ratio(self) -> float:
        return self.damping_n_s_per_m / (2 * math.sqrt(self.stiffness_n_per_m * self.mass_kg))


@dataclass(frozen=True)
class PrimaryParams:
    """The primary system: the probe and the hand that holds it.

    Parameters
    ----------
    mass_kg : float
        Probe mass ``mp`` (without the absorber mass), in kg (> 0).
    stiffness_n_per_m : float
        Stiffness of the hand ``kp``, in N/m (> 0); hands vary over 100-800 N/m.
    damping_n_s_per_m : float
        Damping of the hand ``bp``, in N s/m (>= 0); hands vary over 2-20 N s/m.
    """

    mass_kg: float = 1.0
    stiffness_n_per_m: float = 140.0
    damping_n_s_per_m: float = 2.0

    def __post_init__(self):
        _value("primary.mass_kg", self.mass_kg)
        _value("primary.stiffness_n_per_m", self.stiffness_n_per_m)
        _value("primary.damping_n_s_per_m", self.damping_n_s_per_m, zero=True)


@dataclass(frozen=True)
class ActuatorParams:
    """The voice-coil actuator that pushes the absorber mass against the probe.

    ``L I' + R I + Kb (xa' - xp') = ec`` and the force on the absorber is ``Kf I``.

    Parameters
    ----------
    resistance_ohm : float
        Coil resistance ``R``, in ohm (> 0).
    inductance_h : float
        Coil inductance ``L``, in H (> 0).
    force_constant_n_per_a : float
        Force sensitivity ``Kf``, in N/A (> 0).
    back_emf_v_s_per_m : float
        Back-emf constant ``Kb``, in V s/m (>= 0).
    """

    resistance_ohm: float = 6.5
    inductance_h: float = 1.07e-3
    force_constant_n_per_a: float = 5.56
    back_emf_v_s_per_m: float = 5.58

    def __post_init__(self):
        _value("actuator.resistance_ohm", self.resistance_ohm)
        _value("actuator.inductance_h", self.inductance_h)
        _value("actuator.force_constant_n_per_a", self.force_constant_n_per_a)
        _value("actuator.back_emf_v_s_per_m", self.back_emf_v_s_per_m, zero=True)


@dataclass(frozen=True)
class FilterParams:
    """First-order filters on the absorber accelerometer.

    Parameters
    ----------
    lowpass_hz : float or None
        Corner of the low-pass ``wlp / (s + wlp)`` on the accelerometer (DR and PI), in Hz;
        None for no filter.
    highpass_hz : float or None
        Corner of the high-pass ``s / (s + whp)`` before the PI integrator, in Hz; None for a
        plain integrator (the integral of acceleration is then the velocity).
    """

    lowpass_hz: float | None = 80.0
    highpass_hz: float | None = 0.5

    def __post_init__(self):
        for name, kind in (("lowpass_hz", "low-pass"), ("highpass_hz", "high-pass")):
            value = getattr(self, name)
            if value is not None:
                fix = f"leave the key out for no {kind} filter"
                check_ceiling(f"filters.{name}", _value(f"filters.{name}", value, fix=fix),
                              "controlsim_frequency_hz", fix=fix)

    @property
    def lowpass_rad_s(self) -> float | None:
        return None if self.lowpass_hz is None else 2 * math.pi * self.lowpass_hz

    @property
    def highpass_rad_s(self) -> float | None:
        return None if self.highpass_hz is None else 2 * math.pi * self.highpass_hz


@dataclass(frozen=True)
class SystemParams:
    """The whole probe: absorber, primary, actuator (None: an ideal force actuator), filters."""

    absorber: AbsorberParams = field(default_factory=AbsorberParams)
    primary: PrimaryParams = field(default_factory=PrimaryParams)
    actuator: ActuatorParams | None = field(default_factory=ActuatorParams)
    filters: FilterParams = field(default_factory=FilterParams)

    def __post_init__(self):
        for name, kind in (("absorber", AbsorberParams), ("primary", PrimaryParams),
                           ("filters", FilterParams)):
            if not isinstance(getattr(self, name), kind):
                raise TypeError(f"SystemParams.{name} must be a {kind.__name__}, "
                                f"not {type(getattr(self, name)).__name__}")
        if self.actuator is not None and not isinstance(self.actuator, ActuatorParams):
            raise TypeError("SystemParams.actuator must be an ActuatorParams or None "
                            f"(ideal force actuator), not {type(self.actuator).__name__}")

    def without_actuator(self) -> "SystemParams":
        return replace(self, actuator=None)

    def without_filters(self) -> "SystemParams":
        return replace(self, filters=FilterParams(lowpass_hz=None, highpass_hz=None))


def _ch3() -> SystemParams:
    # Tables 3.1-3.4.
    return SystemParams(
        absorber=AbsorberParams(mass_kg=0.2, stiffness_n_per_m=637.0, damping_n_s_per_m=3.6),
        primary=PrimaryParams(mass_kg=1.0, stiffness_n_per_m=140.0, damping_n_s_per_m=2.0),
        actuator=ActuatorParams(resistance_ohm=6.5, inductance_h=1.07e-3,
                                force_constant_n_per_a=5.56, back_emf_v_s_per_m=5.58),
        filters=FilterParams(lowpass_hz=80.0, highpass_hz=0.5))


def _ch4() -> SystemParams:
    # Tables 4.1-4.2 with the filters of Table 3.4, no actuator dynamics (thesis 4.1.4).
    return SystemParams(
        absorber=AbsorberParams(mass_kg=0.2, stiffness_n_per_m=200.0, damping_n_s_per_m=1.26),
        primary=PrimaryParams(mass_kg=0.75, stiffness_n_per_m=600.0, damping_n_s_per_m=5.0),
        actuator=None,
        filters=FilterParams(lowpass_hz=80.0, highpass_hz=0.5))


NAMED_SETS = {
    "thesis-ch3": (_ch3, "Tables 3.1-3.4: BEI voice coil, ma 0.2 kg, ka 637 N/m, ba 3.6 N s/m, "
                         "mp 1 kg, kp 140 N/m, bp 2 N s/m, 80 Hz low-pass, 0.5 Hz high-pass"),
    "thesis-ch4": (_ch4, "Tables 4.1-4.2: ma 0.2 kg, ka 200 N/m, ba 1.26 N s/m, mp 0.75 kg, "
                         "kp 600 N/m, bp 5 N s/m, filters of Table 3.4, ideal force actuator"),
}


def named_parameters(name: str = "thesis-ch3") -> SystemParams:
    """Return a named parameter set (``"thesis-ch3"`` or ``"thesis-ch4"``)."""
    try:
        factory = NAMED_SETS[name][0]
    except (KeyError, TypeError):
        raise ConfigError(f"{name=} is not a named parameter set; choose one of "
                          f"{sorted(NAMED_SETS)} or give a TOML file") from None
    return factory()
