"""The parameters of the identification stage: :class:`IdentificationParams`, the method and
one section of options per method family (:class:`TFParams`, :class:`MSDParams`,
:class:`InversionParams`).

Options may also be given as keywords, routed to the chosen method's section::

    IdentificationParams(method="msd-iv", probe="external")
    == IdentificationParams(method="msd-iv", msd=MSDParams(probe="external"))

An option of another method is refused, naming it; so is a section of another method that
is not at its defaults. The flat names of earlier versions (``fem_element_m``,
``msd_element_m``, ``reference_node``, and every option outside its section in a
configuration file) are read for one release with a :class:`SettingDeprecationWarning`
that names the new form.
"""
from __future__ import annotations

import dataclasses
import difflib
import warnings
from dataclasses import dataclass, field

from vibroelasto._util.validate import check_option, shorten
from vibroelasto.errors import ConfigError, SettingDeprecationWarning
from vibroelasto.identification._fem import InversionParams
from vibroelasto.identification._msd import METHODS as MSD_METHODS, MSDParams
from vibroelasto.identification._tf import TFParams

METHODS = ("auto", "tf") + MSD_METHODS + ("fem",)
#: The section of each method: its name in ``IdentificationParams`` and in ``[identify.*]``
#: (``auto`` has none of its own: it reads the section of the method it picks).
SECTION_OF = {"tf": "tf", "msd-ls": "msd", "msd-iv": "msd", "msd-vp": "msd", "fem": "fem"}
#: ``method="auto"``: the 2-D inversion (``fem``) on scans of at least this many lines,
#: ``tf`` on fewer (a line or a few: each read as a 1-D chain).
AUTO_MIN_LINES = 16
#: The sections ``method="auto"`` may read (the methods it picks).
AUTO_SECTIONS = ("tf", "fem")
SECTION_CLASSES = {"tf": TFParams, "msd": MSDParams, "fem": InversionParams}
#: The methods that read each section, as a message names them.
_READERS = {"tf": "method 'tf'", "msd": "the MSD methods ('msd-ls', 'msd-iv', 'msd-vp')",
            "fem": "method 'fem'"}
#: Names of earlier versions that changed: old -> (section, new name).
RENAMED = {"fem_element_m": ("fem", "element_m"),
           "fem_regularization": ("fem", "regularization"),
           "fem_pad_m": ("fem", "pad_m"), "fem_bottom": ("fem", "bottom"),
           "fem_max_iter": ("fem", "max_iter"), "msd_element_m": ("msd", "element_m"),
           "reference_node": ("tf", "relative_to_node")}


def _options(section: str) -> tuple:
    return tuple(f.name for f in dataclasses.fields(SECTION_CLASSES[section]))


def section_of(method: str) -> str:
    """The section (``tf``, ``msd`` or ``fem``) of ``method``."""
    check_option("method", method, METHODS)
    if method == "auto":
        raise ConfigError("method='auto' has no section of its own: it reads [identify.tf] "
                          f"or [identify.fem], for the method it picks per scan (fem on "
                          f"{AUTO_MIN_LINES} lines or more, else tf); choose a method to "
                          "set options by name")
    return SECTION_OF[method]


def route(method: str, key: str, *, where: str = "") -> tuple:
    """``(section, option)`` of the keyword option ``key`` for ``method``.

    A name of an earlier version is translated, with a :class:`SettingDeprecationWarning`
    naming the new one; an option of another method, or of none, is a
    :class:`ConfigError` naming it.
    """
    if method == "auto":
        return route_auto(key, where=where)[0]
    own = section_of(method)
    if key in RENAMED:
        sec, new = RENAMED[key]
        warnings.warn(f"{key}= is now {new}= (in IdentificationParams.{sec}); {key} is read "
                      "until vibroelasto 0.3", SettingDeprecationWarning, stacklevel=3)
        if sec != own:
            raise _foreign(method, key, [sec], where)
        return sec, new
    if key in _options(own):
        return own, key
    others = [s for s in SECTION_CLASSES if s != own and key in _options(s)]
    if others:
        raise _foreign(method, key, others, where)
    valid = _options(own)
    close = difflib.get_close_matches(key, valid, n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    raise ConfigError(f"{shorten(key)} is not an option of method={method!r}{where}{hint}; "
                      f"its options: {', '.join(valid)}")


def route_auto(key: str, *, where: str = "") -> list:
    """The options ``[(section, option), ...]`` the keyword ``key`` sets for
    ``method="auto"``: in each of the sections of the methods it may pick (``tf``,
    ``fem``) that has it; one that only the MSD methods have is refused."""
    if key in RENAMED and RENAMED[key][0] in AUTO_SECTIONS:
        return [route(RENAMED[key][0], key, where=where)]   # the section's own method
    having = [(sec, key) for sec in AUTO_SECTIONS if key in _options(sec)]
    if having:
        return having
    if key in _options("msd") or key in RENAMED:
        raise ConfigError(f"{key} is an option of the MSD methods, which "
                          f"method='auto'{where} never picks: choose one (method='msd-iv', "
                          "say) to set it")
    valid = sorted(set(_options("tf")) | set(_options("fem")))
    close = difflib.get_close_matches(key, valid, n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    raise ConfigError(f"{shorten(key)} is not an option of method='auto'{where} (of tf or "
                      f"fem, which it picks){hint}; their options: {', '.join(valid)}")


def _foreign(method: str, key: str, sections: list, where: str) -> ConfigError:
    methods = [m for m, s in SECTION_OF.items() if s in sections]
    readers = " and ".join(_READERS[s] for s in sections)
    return ConfigError(f"{key} is an option of {readers}, not of method={method!r}{where}: "
                       f"drop it, or choose method={' or '.join(map(repr, methods))}")


@dataclass(frozen=True, init=False)
class IdentificationParams:
    """How to identify the tissue: the method and its options.

    Parameters
    ----------
    method : "auto", "tf", "msd-ls", "msd-iv", "msd-vp" or "fem"
        ``auto`` (default): ``fem`` on a 2-D scan (``AUTO_MIN_LINES``, 16, lines or more),
        ``tf`` on fewer (:meth:`for_scan`); tissue is a continuum, and only the 2-D
        inversion reads it as one. ``tf``: transfer-function elasticity (thesis 5.2), relative stiffness per element
        of every line; ``msd-ls``, ``msd-iv``: the thesis iteration (5.1.3.1) for the
        mass-spring-damper chain of every line, each step by least squares or by
        instrumental variables; ``msd-vp``: the same chain by variable projection on the
        ratio form (docs/identification.md); ``fem``: the 2-D model-based inversion of
        the whole image with the continuum's finite elements.
    tf : TFParams
        Options of ``tf`` (section ``[identify.tf]``).
    msd : MSDParams
        Options of ``msd-ls``, ``msd-iv``, ``msd-vp`` (section ``[identify.msd]``).
    fem : InversionParams
        Options of ``fem`` (section ``[identify.fem]``).
    **options
        Options of the chosen method by name (``probe="external"``), put into its
        section; an option of another method is refused, naming it.

    Examples
    --------
    >>> from vibroelasto.identification import IdentificationParams
    >>> p = IdentificationParams(method="msd-iv", probe="external")
    >>> p.msd.probe
    'external'
    >>> p
    IdentificationParams(method='msd-iv', msd=MSDParams(probe='external'))
    >>> IdentificationParams(method="tf", probe="external")
    Traceback (most recent call last):
    ...
    vibroelasto.errors.ConfigError: probe is an option of the MSD methods ('msd-ls', \
'msd-iv', 'msd-vp'), not of method='tf': drop it, or choose method='msd-ls' or 'msd-iv' \
or 'msd-vp'
    """
    method: str = "auto"
    tf: TFParams = field(default_factory=TFParams)
    msd: MSDParams = field(default_factory=MSDParams)
    fem: InversionParams = field(default_factory=InversionParams)

    def __init__(self, method: str = "auto", tf: TFParams | None = None,
                 msd: MSDParams | None = None, fem: InversionParams | None = None,
                 **options):
        check_option("method", method, METHODS)
        sections = {"tf": tf, "msd": msd, "fem": fem}
        for name, value in sections.items():
            cls = SECTION_CLASSES[name]
            if value is None:
                sections[name] = cls()
            elif not isinstance(value, cls):
                raise ConfigError(f"{name} must be a {cls.__name__}, not "
                                  f"{type(value).__name__}")
        changes: dict = {}
        for key, value in options.items():
            targets = route_auto(key) if method == "auto" else [route(method, key)]
            for sec, opt in targets:
                changes.setdefault(sec, {})[opt] = value
        for sec, kw in changes.items():
            try:
                sections[sec] = dataclasses.replace(sections[sec], **kw)
            except TypeError as exc:
                raise ConfigError(f"[identify.{sec}]: {exc}") from None
        object.__setattr__(self, "method", method)
        for name, value in sections.items():
            object.__setattr__(self, name, value)
        self.__post_init__()

    def __post_init__(self):
        own = AUTO_SECTIONS if self.method == "auto" else (section_of(self.method),)
        for name, cls in SECTION_CLASSES.items():
            value = getattr(self, name)
            if name in own or value == cls():
                continue
            changed = [f"{f.name}={getattr(value, f.name)!r}"
                       for f in dataclasses.fields(cls)
                       if getattr(value, f.name) != getattr(cls(), f.name)]
            raise ConfigError(
                f"[identify.{name}] sets {', '.join(changed)}, but method={self.method!r} "
                f"does not read it ({name} is the section of {_READERS[name]}): remove it, "
                f"or choose the method it belongs to")

    @property
    def section(self):
        """The options of the chosen method (``tf``, ``msd`` or ``fem``)."""
        return getattr(self, section_of(self.method))

    def for_scan(self, n_lines: int) -> "IdentificationParams":
        """The parameters for a scan of ``n_lines`` lines: ``method="auto"`` made the
        method it picks (``fem`` on ``AUTO_MIN_LINES`` lines or more, else ``tf``), its
        section kept; any other method as it is.

        >>> from vibroelasto.identification import IdentificationParams
        >>> IdentificationParams().for_scan(128).method, IdentificationParams().for_scan(4).method
        ('fem', 'tf')
        """
        if self.method != "auto":
            return self
        if int(n_lines) >= AUTO_MIN_LINES:
            return IdentificationParams(method="fem", fem=self.fem)
        return IdentificationParams(method="tf", tf=self.tf)

    @property
    def msd_method(self) -> bool:
        """The method is one of the MSD methods."""
        return self.method in MSD_METHODS

    def __repr__(self) -> str:
        inner = ""
        for name in (AUTO_SECTIONS if self.method == "auto" else (section_of(self.method),)):
            sec = getattr(self, name)
            cls = type(sec)
            changed = ", ".join(f"{f.name}={getattr(sec, f.name)!r}"
                                for f in dataclasses.fields(cls)
                                if getattr(sec, f.name) != getattr(cls(), f.name))
            inner += f", {name}={cls.__name__}({changed})" if changed else ""
        return f"IdentificationParams(method={self.method!r}{inner})"

    def as_dict(self) -> dict:
        """``{"method": ..., "tf": {...}, "msd": {...}, "fem": {...}}`` (tuples as lists),
        what :meth:`from_dict` reads back."""
        def plain(v):
            return list(v) if isinstance(v, tuple) else v
        return {"method": self.method,
                **{name: {f.name: plain(getattr(getattr(self, name), f.name))
                          for f in dataclasses.fields(SECTION_CLASSES[name])}
                   for name in SECTION_CLASSES}}

    @staticmethod
    def translate_table(values: dict, *, base, earlier: dict, where: str = "") -> dict:
        """A configuration's ``[identify]`` table with the flat keys of an earlier version
        moved into their sections (:func:`translate_flat`); the hook the pipeline's
        configuration calls."""
        method = earlier.get("method", getattr(base, "method", "tf"))
        return translate_flat(values, method=method, where=where)

    @classmethod
    def from_dict(cls, data: dict) -> "IdentificationParams":
        """The parameters :meth:`as_dict` wrote (lists read back as tuples)."""
        if not isinstance(data, dict) or "method" not in data:
            raise ConfigError("identification parameters must be a table with 'method'")
        sections = {}
        for name, sec_cls in SECTION_CLASSES.items():
            values = data.get(name, {})
            if not isinstance(values, dict):
                raise ConfigError(f"identification parameters: {name} must be a table")
            known = {f.name for f in dataclasses.fields(sec_cls)}
            unknown = sorted(set(values) - known)
            if unknown:
                raise ConfigError(f"identification parameters: unknown {name} option(s) "
                                  f"{', '.join(map(shorten, unknown))}")
            sections[name] = sec_cls(**{k: tuple(v) if isinstance(v, list) else v
                                        for k, v in values.items()})
        return cls(method=data["method"], **sections)


def translate_flat(values: dict, *, method: str, where: str = "") -> dict:
    """A ``[identify]`` table of an earlier version (options beside ``method``) as the
    nested table of this one, each flat option moved into its section with a
    :class:`SettingDeprecationWarning` naming the new key: the one section that has it,
    else the section of ``method`` (the table's own ``method`` where it has one), else the
    first that has it (the parameters then refuse it, naming it). ``method`` and the
    sections stay as they are; an option no section has is left for the caller's
    unknown-key error."""
    own_method = values.get("method", method)
    own = SECTION_OF.get(own_method) if isinstance(own_method, str) else None
    out: dict = {}
    moved = []
    for key, value in values.items():
        if key in RENAMED:
            sec, opt = RENAMED[key]
        else:
            having = [s for s in SECTION_CLASSES if key in _options(s)]
            if key == "method" or key in SECTION_CLASSES or not having:
                out[key] = value
                continue
            sec = own if own in having else having[0]
            opt = key
        moved.append((key, sec, opt, value))
    for key, sec, opt, value in moved:
        target = out.setdefault(sec, {})
        if not isinstance(target, dict):
            raise ConfigError(f"identify.{sec}{where} must be a table [identify.{sec}]")
        target[opt] = value
        warnings.warn(f"identify.{key}{where} is now identify.{sec}.{opt} (section "
                      f"[identify.{sec}]); the flat form is read until vibroelasto 0.3",
                      SettingDeprecationWarning, stacklevel=2)
    return out
