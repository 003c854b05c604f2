r"""The configuration of a run: one frozen object, every parameter defined once.

A run is described by a :class:`Config`. It is built by :func:`load_config` from, in
increasing order of precedence,

1. the schema defaults (the :data:`SCHEMA` below, one :class:`Param` per key),
2. the defaults of the chosen built-in case (:func:`register_case`, :data:`CASES`),
3. a TOML file (optional; its top-level ``case`` key names the built-in case it
   specialises, its tables override that case's defaults),
4. ``key=value`` overrides (``parsph run CASE --set fluid.yield_stress_pa=16``),
5. the ``spacing`` and ``end_time`` shortcuts (``--spacing``, ``--end-time``).

All of them go through the same validation: the key must exist (otherwise the closest
known keys are suggested), the value must have the right type and lie in the allowed
range, and after merging the cross-key checks of the case must pass. The first problem
found, in a fixed order, raises a :class:`ConfigError` whose one-line message names the
key, the bad value and what is allowed, e.g.::

    fluid.viscosity_pa_s = -3.0: must be >= 0 (plastic viscosity, Pa s)

Keys carry their unit in the name (``spacing_m``, ``viscosity_pa_s``); values are SI.

Layout of the keys::

    case, spacing_m, end_time_s, h_over_dx, gravity_m_s2, seed     (top level)
    fluid.*     density and regularised Bingham rheology
    solver.*    time step, linear solvers, free surface, shifting
    walls.*     wall boundary condition
    output.*    snapshot and checkpoint cadence, verbosity
    parallel.*  slab decomposition
    geometry.*  declared by each case (a key the case does not declare is unknown)

Examples
--------
>>> cfg = load_config("dam-break", ["fluid.viscosity_pa_s=0.01"], spacing=0.004)
>>> cfg.fluid.viscosity_pa_s, cfg.spacing_m, cfg.geometry.column_width_m
(0.01, 0.004, 0.1)
>>> cfg.get("solver.cfl")
0.2
"""
from __future__ import annotations

import dataclasses
import difflib
import math
import os
import re
import tomllib
import types
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

__all__ = [
    "CASES",
    "SCHEMA",
    "SECTIONS",
    "CaseInfo",
    "Config",
    "ConfigError",
    "Param",
    "Vector",
    "case_params",
    "check_resolution",
    "config_from_dict",
    "dumps_toml",
    "load_config",
    "parse_override",
    "parse_value",
    "register_case",
]

#: The tables of a configuration, in the order they are validated and written.
SECTIONS = ("fluid", "solver", "walls", "fibres", "output", "parallel", "geometry")


class ConfigError(Exception):
    """A configuration problem, with one message naming the key, the value and what is
    allowed.

    Parameters
    ----------
    message : str
        The whole message, one line, ready to print after ``parsph: error:``.
    key : str, optional
        The dotted key concerned, when there is one.
    """

    def __init__(self, message: str, key: str | None = None):
        super().__init__(message)
        self.message = message
        self.key = key

    def __str__(self) -> str:
        return self.message


# ---------------------------------------------------------------------------
# parameters
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Vector:
    """The type of a fixed-length vector of floats (e.g. ``Vector(3)`` for gravity)."""

    length: int

    def __repr__(self) -> str:
        return f"Vector({self.length})"


def _show(value: Any) -> str:
    """A value as the user would write it in TOML (strings quoted as in the message)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return repr(value)
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_show(v) for v in value) + "]"
    if isinstance(value, Mapping):
        # a key as TOML writes it: bare, or quoted (so a message stays one line)
        return "{" + ", ".join(f"{k if _BARE_KEY.fullmatch(str(k)) else repr(k)} = {_show(v)}"
                               for k, v in value.items()) + "}"
    return str(value)


def _num(x: float) -> str:
    """A bound or derived number, short (``0``, ``1e+05``, ``0.02``)."""
    return f"{x:.6g}"


#: a number followed by a unit, as in "5 mm" or "0.3m" (the key names the unit instead)
_WITH_UNIT = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?\s*[A-Za-z][A-Za-z0-9/^*. ]*")


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


@dataclass(frozen=True)
class Param:
    """One configuration parameter: its key, type, default, unit, allowed values and doc.

    Parameters
    ----------
    key : str
        Dotted key, ``"spacing_m"`` or ``"fluid.yield_stress_pa"``; the unit is in the name.
    type : type or Vector
        ``float``, ``int``, ``bool``, ``str`` or ``Vector(n)`` (n floats).
    default : object
        The default value; it is validated when the parameter is defined.
    unit : str
        The unit (``"m"``, ``"Pa s"``), ``""`` for a dimensionless number.
    doc : str
        One line saying what it is; it ends the range messages and the TOML comments.
    min, max : float, optional
        Bounds of a number; ``min_inclusive``/``max_inclusive`` say whether they are allowed.
    choices : tuple, optional
        The only values allowed.
    check : callable, optional
        ``check(value) -> str | None``: an error text (without the key) or None.

    Notes
    -----
    Floats must be finite; an int is accepted (and converted) where a float is expected,
    but a float is not accepted for an int and a number is not accepted for a bool.
    """

    key: str
    type: Any
    default: Any
    unit: str
    doc: str
    min: float | None = None
    max: float | None = None
    min_inclusive: bool = True
    max_inclusive: bool = True
    choices: tuple | None = None
    check: Callable[[Any], str | None] | None = field(default=None, compare=False)

    def __post_init__(self):
        if not re.fullmatch(r"[a-z][a-z0-9_]*(\.[a-z][a-z0-9_]*)?", self.key):
            raise ValueError(f"bad parameter key {self.key!r}")
        if not (self.type in (float, int, bool, str) or isinstance(self.type, Vector)):
            raise ValueError(f"{self.key}: unsupported type {self.type!r}")
        try:  # the custom check may need the registry, not yet filled: type and range only
            v = self._coerce_type(self.default)
            msg = self._range_error(v)
            if msg:
                raise ConfigError(f"{self.key} = {_show(v)}: {msg}")
            object.__setattr__(self, "default", v)
        except ConfigError as e:
            raise ValueError(f"bad default: {e}") from None

    @property
    def section(self) -> str | None:
        """The table the key belongs to, None at top level."""
        return self.key.split(".")[0] if "." in self.key else None

    @property
    def name(self) -> str:
        """The key within its table."""
        return self.key.rsplit(".", 1)[-1]

    @property
    def annotation(self) -> Any:
        """The Python type of a validated value."""
        return tuple[float, ...] if isinstance(self.type, Vector) else self.type

    def _unit_suffix(self) -> str:
        return f" ({self.unit})" if self.unit else ""

    def _about(self) -> str:
        return f" ({self.doc}, {self.unit})" if self.unit else f" ({self.doc})"

    def _type_error(self, value: Any, expected: str) -> ConfigError:
        return ConfigError(f"{self.key} = {_show(value)}: {expected}{self._unit_suffix()}", self.key)

    def _coerce_type(self, value: Any) -> Any:
        t = self.type
        if t is float:
            if not _is_number(value):
                if self.unit and isinstance(value, str) and _WITH_UNIT.fullmatch(value.strip()):
                    raise self._type_error(value, "expected a plain number, the unit is in "
                                                  "the key's name")
                raise self._type_error(value, "expected a number")
            try:
                v = float(value)
            except OverflowError:
                v = math.inf
            if not math.isfinite(v):
                raise self._type_error(value, "must be a finite number")
            return v
        if t is int:
            if not isinstance(value, int) or isinstance(value, bool):
                raise self._type_error(value, "expected an integer")
            return int(value)
        if t is bool:
            if not isinstance(value, bool):
                raise self._type_error(value, "expected true or false")
            return value
        if t is str:
            if not isinstance(value, str):
                raise self._type_error(value, "expected a string")
            return value
        # Vector
        n = t.length
        if not isinstance(value, (list, tuple)) or len(value) != n or not all(map(_is_number, value)):
            raise self._type_error(value, f"expected {n} numbers")
        try:
            v = tuple(float(x) for x in value)
        except OverflowError:
            v = (math.inf,)
        if not all(math.isfinite(x) for x in v):
            raise self._type_error(value, f"expected {n} finite numbers")
        return v

    def _range_error(self, v: Any) -> str | None:
        if self.choices is not None and v not in self.choices:
            return "must be one of " + ", ".join(_show(c) for c in self.choices)
        lo, hi = self.min, self.max
        if lo is not None and (v < lo if self.min_inclusive else v <= lo) or \
                hi is not None and (v > hi if self.max_inclusive else v >= hi):
            if lo is not None and hi is not None:
                return (f"must be in {'[' if self.min_inclusive else '('}{_num(lo)}, "
                        f"{_num(hi)}{']' if self.max_inclusive else ')'}")
            if lo is not None:
                return f"must be {'>=' if self.min_inclusive else '>'} {_num(lo)}"
            return f"must be {'<=' if self.max_inclusive else '<'} {_num(hi)}"
        return None

    def validate(self, value: Any) -> Any:
        """Return ``value`` converted to this parameter's type, or raise ConfigError.

        Parameters
        ----------
        value : object
            A value as read from TOML or parsed from an override.

        Returns
        -------
        object
            float, int, bool, str, or a tuple of floats for a vector.
        """
        v = self._coerce_type(value)
        msg = self._range_error(v)
        if msg:
            raise ConfigError(f"{self.key} = {_show(v)}: {msg}{self._about()}", self.key)
        if self.check is not None:
            msg = self.check(v)
            if msg:
                raise ConfigError(f"{self.key} = {_show(v)}: {msg}", self.key)
        return v

    def describe(self) -> str:
        """One line for TOML comments and listings: doc, unit and allowed values."""
        unit = f" [{self.unit}]" if self.unit else ""
        return f"{self.doc}{unit}"


def _case_check(name: str) -> str | None:
    if name in CASES:
        return None
    return "unknown case" + _suggest_case(name)


def _suggest_case(name: str) -> str:
    close = difflib.get_close_matches(name, list(CASES), n=1)
    if close:
        return f"; did you mean {close[0]!r}?"
    return "; built-in cases: " + ", ".join(sorted(CASES))


#: Every parameter except the geometry of a case, in validation (and output) order.
SCHEMA: tuple[Param, ...] = (
    Param("case", str, "hydrostatic", "", "the built-in case", check=_case_check),
    Param("spacing_m", float, 0.01, "m", "particle spacing dx", min=0.0, min_inclusive=False),
    Param("end_time_s", float, 1.0, "s", "simulated time", min=0.0, min_inclusive=False),
    Param("h_over_dx", float, 1.3, "", "smoothing length over particle spacing", min=1.0, max=2.0),
    Param("gravity_m_s2", Vector(3), (0.0, 0.0, -9.81), "m/s^2", "gravitational acceleration"),
    Param("seed", int, 1, "", "random seed", min=0),
    Param("fluid.density_kg_m3", float, 2400.0, "kg/m^3", "density", min=0.0, min_inclusive=False),
    Param("fluid.viscosity_pa_s", float, 40.0, "Pa s", "plastic viscosity", min=0.0),
    Param("fluid.yield_stress_pa", float, 0.0, "Pa", "yield stress", min=0.0),
    Param("fluid.regularisation_s", float, 1e5, "s",
          "m of tau = eta*gdot + tau0*(1 - exp(-m*gdot))", min=0.0, min_inclusive=False),
    Param("fluid.viscosity_cap_pa_s", float, 0.0, "Pa s",
          "cap on the apparent viscosity, 0 for no cap", min=0.0),
    Param("fluid.aggregate_volume_fraction", float, 0.0, "",
          "share of the mix's volume in coarse aggregate, carried by particles of kind aggregate",
          min=0.0, max=0.6),
    Param("fluid.aggregate_density_kg_m3", float, 2700.0, "kg/m^3",
          "particle density of the coarse aggregate", min=0.0, min_inclusive=False),
    Param("fluid.lab_slump_flow_m", float, 0.0, "m",
          "the mix's laboratory slump flow SF, reported beside the simulated spread (0: unknown)",
          min=0.0),
    Param("fluid.lab_t500_s", float, 0.0, "s",
          "the mix's laboratory t500, reported beside the simulated one (0: unknown)", min=0.0),
    Param("solver.cfl", float, 0.2, "", "CFL number", min=0.0, max=1.0, min_inclusive=False),
    Param("solver.dt_max_s", float, 1e-2, "s", "largest time step", min=0.0, min_inclusive=False),
    Param("solver.pressure_rtol", float, 1e-8, "", "relative residual of the pressure CG",
          min=0.0, max=1.0, min_inclusive=False, max_inclusive=False),
    Param("solver.viscous_rtol", float, 1e-8, "", "relative residual of the viscous CG",
          min=0.0, max=1.0, min_inclusive=False, max_inclusive=False),
    Param("solver.cg_maxiter", int, 5000, "", "most CG iterations per solve", min=1),
    Param("solver.free_surface_threshold", float, 2.2, "",
          "divergence of position below which a particle is on the free surface",
          min=0.0, max=3.0, min_inclusive=False, max_inclusive=False),
    Param("solver.shifting", float, 2.0, "",
          "particle shifting coefficient A of Lind et al. (2012), dr = -A h U dt grad C",
          min=0.0),
    Param("solver.shifting_speed", str, "own", "",
          "the speed U of the shift: own, every particle its own |u| (Lind et al. 2012), which "
          "leaves the slow layers on a no-slip wall to pair up; largest, the mix's largest "
          "speed for the particles inside and their own on the free surface, which orders "
          "those layers but leaves a spread's upper layers dilute (experimental: "
          "docs/slump-notes.md, \"The shift's speed\")",
          choices=("own", "largest")),
    Param("solver.density_relaxation", float, 0.01, "",
          "share of the density error (1 - rho/rho0) removed per step by the pressure "
          "(stabilised ISPH, Asai et al. 2012)", min=0.0, max=1.0),
    Param("solver.picard_iterations", int, 1, "",
          "most fixed-point passes per step between the apparent viscosity and the "
          "viscous solve (1: viscosity from the start of the step)", min=1),
    Param("solver.max_steps", int, 0, "", "most time steps, 0 for no limit", min=0),
    Param("solver.body_force_dt", float, 0.05, "",
          "C of the body-force limit dt <= C sqrt(h / |g|)", min=0.0, max=1.0, min_inclusive=False),
    Param("solver.body_force_dt_after_lift", float, 0.0, "",
          "C of the body-force limit once a lifted wall (the slump's cone, the L-box's gate) "
          "has stopped, with the strain rate from the viscous prediction from then on "
          "(solver.rheology_from_prediction); 0: solver.body_force_dt throughout (and with an "
          "instant removal)",
          min=0.0, max=1.0),
    Param("solver.dt_max_after_lift_s", float, 0.0, "s",
          "largest time step once a lifted wall has stopped (with "
          "solver.body_force_dt_after_lift); 0: solver.dt_max_s throughout",
          min=0.0),
    Param("solver.preconditioner", str, "two-level", "",
          "preconditioner of both CG solves: two-level (Jacobi plus a coarse correction on "
          "cells of 3 dx; iteration counts independent of the rank count) or jacobi",
          choices=("two-level", "jacobi")),
    Param("solver.incremental_projection", bool, True, "",
          "the viscous predictor carries the last step's pressure gradient and the projection "
          "adds the change of the pressure (false: the predictor sees the body force alone)"),
    Param("solver.surface_offset", str, "kernel-sum", "",
          "where the pressure's p = 0 lies beyond a free-surface particle: half a spacing "
          "(half-spacing), or as deep as the particle's kernel sum puts it below a flat "
          "surface, from half a spacing on the top layer to 1.5 below it (kernel-sum)",
          choices=("half-spacing", "kernel-sum")),
    Param("solver.rheology_from_prediction", bool, False, "",
          "the apparent viscosity from the strain rate of the last step's viscous prediction "
          "instead of its projected velocity, whose particle-scale noise yields a resting plug "
          "(experimental: docs/performance-log.md)"),
    Param("solver.neighbour_skin", float, 0.0, "",
          "skin of the neighbour lists, in particle spacings: the lists are searched at "
          "2h plus the skin and kept until a particle has moved by half of it (Verlet "
          "lists), where the flow is slow enough for them to serve 4 steps; 0: a new "
          "search every step", min=0.0, max=2.0),
    Param("solver.free_surface_hysteresis", float, 0.15, "",
          "band of div r about the free-surface threshold within which a particle keeps its "
          "side (0: none)", min=0.0, max=0.5),
    Param("solver.surface_weight_floor", float, 0.05, "",
          "least weight of a free-surface particle's p = 0 beyond it, over its row's sum of "
          "couplings: a particle whose surface direction is unclear follows its neighbours "
          "(0: it gets p = 0)", min=0.0, max=1.0),
    Param("walls.slip", bool, False, "", "free-slip walls instead of no-slip"),
    Param("walls.keep_mix_out", bool, False, "",
          "a matrix particle (mix, aggregate) that a step takes into a wall's lattice cell is "
          "put back on the wall's surface, as a fibre end is (on for the seed mixes' slump, "
          "J-ring and L-box)"),
    Param("fibres.length_m", float, 0.03, "m", "fibre length L0", min=0.0, min_inclusive=False),
    Param("fibres.diameter_m", float, 0.00055, "m", "fibre diameter d_f", min=0.0, min_inclusive=False),
    Param("fibres.density_kg_m3", float, 7850.0, "kg/m^3", "density of the fibre steel",
          min=0.0, min_inclusive=False),
    Param("fibres.end_mass", str, "fibre", "",
          "what an end particle weighs: 'fibre', the matrix particle it replaces plus half "
          "the fibre's excess steel (the design's, for a fluid density without the steel); "
          "'matrix', that particle alone (the concrete cases', whose density carries all "
          "the fibres' steel already: docs/slump-notes.md, \"The mix settles\")",
          choices=("fibre", "matrix")),
    Param("fibres.volume_fraction", float, 0.0, "",
          "fibre volume fraction Vf; the seed's count is round(Vf x fluid particles)",
          min=0.0, max=0.1, max_inclusive=False),
    Param("fibres.count", int, 0, "", "number of fibres; overrides the volume fraction when > 0",
          min=0),
    Param("output.interval_s", float, 0.1, "s", "simulated time between snapshots",
          min=0.0, min_inclusive=False),
    Param("output.checkpoint_interval_s", float, 1.0, "s",
          "simulated time between checkpoints (one is also written at the end)",
          min=0.0, min_inclusive=False),
    Param("output.quiet", bool, False, "", "log warnings only"),
    Param("parallel.axis", int, 0, "", "axis of the slab decomposition", choices=(0, 1, 2)),
    Param("parallel.rebalance_threshold", float, 1.1, "",
          "max/mean particles per rank above which the slabs are recut", min=1.0),
)

_SCHEMA_BY_KEY: dict[str, Param] = {p.key: p for p in SCHEMA}
_TOP = tuple(p for p in SCHEMA if p.section is None)


# ---------------------------------------------------------------------------
# sections and the Config object
# ---------------------------------------------------------------------------


def _section_to_dict(self) -> dict[str, Any]:
    return {p.name: (list(v) if isinstance(v := getattr(self, p.name), tuple) else v)
            for p in self._params}


def _section_post_init(self) -> None:
    for p in self._params:
        object.__setattr__(self, p.name, p.validate(getattr(self, p.name)))


def _section_reduce(self):
    return (_section_from_dict, (self._case, self._section, self.to_dict()))


def _section_from_dict(case: str | None, section: str, values: Mapping[str, Any]):
    cls = CASES[case].geometry_class if section == "geometry" else _SECTION_CLASSES[section]
    return cls(**values)


def _make_section_class(section: str, params: Sequence[Param], case: str | None = None) -> type:
    """A frozen, keyword-only dataclass holding one table of validated values."""
    base = "".join(w.capitalize() for w in re.split(r"[-_ ]", case)) if case else ""
    name = f"{base}{section.capitalize()}Config"
    lines = "\n".join(f"    {p.name} : {p.describe()}" for p in params) or "    (none)"
    ns = {
        "__module__": __name__,
        "__doc__": f"The [{section}] table{f' of case {case!r}' if case else ''}.\n\n"
                   f"Attributes\n----------\n{lines}\n",
        "_params": tuple(params),
        "_section": section,
        "_case": case,
        "__post_init__": _section_post_init,
        "__reduce__": _section_reduce,
        "to_dict": _section_to_dict,
    }
    cls = dataclasses.make_dataclass(name, [(p.name, p.annotation) for p in params],
                                     namespace=ns, frozen=True, kw_only=True)
    cls.__module__ = __name__
    return cls


_SECTION_CLASSES: dict[str, type] = {
    s: _make_section_class(s, [p for p in SCHEMA if p.section == s]) for s in SECTIONS if s != "geometry"
}


def _fmt_config_doc() -> str:
    lines = [f"    {p.key} : {p.describe()}" for p in SCHEMA]
    return "\n".join(lines)


def _cross_check(cfg: "Config") -> None:
    """Checks that involve several keys: the general ones, then the case's own."""
    cap, eta = cfg.fluid.viscosity_cap_pa_s, cfg.fluid.viscosity_pa_s
    if cap and cap < eta:
        raise ConfigError(
            f"fluid.viscosity_cap_pa_s = {_show(cap)}: below the plastic viscosity "
            f"fluid.viscosity_pa_s = {_show(eta)}; must be 0 (no cap) or >= {_show(eta)} (Pa s)",
            "fluid.viscosity_cap_pa_s")
    phi, rho_a = cfg.fluid.aggregate_volume_fraction, cfg.fluid.aggregate_density_kg_m3
    if phi > 0 and not phi * rho_a < cfg.fluid.density_kg_m3:
        raise ConfigError(
            f"fluid.aggregate_volume_fraction = {_show(phi)} at fluid.aggregate_density_kg_m3 = "
            f"{_show(rho_a)} leaves the mortar no mass: phi x rho_a must stay below "
            f"fluid.density_kg_m3 = {_show(cfg.fluid.density_kg_m3)}", "fluid.aggregate_volume_fraction")
    info = CASES[cfg.case]
    msg = (info.check(cfg) if info.check is not None else None) or _check_random_fibres(cfg, info)
    if msg:
        raise ConfigError(msg)


def _check_random_fibres(cfg: "Config", info: "CaseInfo") -> str | None:
    """Fibres placed at random (``fibres.count`` or ``fibres.volume_fraction``) must be
    slender, resolved by the spacing and shorter than every extent of the fluid region
    the case names (:attr:`CaseInfo.fibre_room`), or no placement can put both ends of a
    fibre inside the fluid."""
    f = cfg.fibres
    if not (f.count or f.volume_fraction) or info.fibre_room is None:
        return None
    L0 = f.length_m
    if not f.diameter_m < L0:
        return (f"fibres.diameter_m = {_show(f.diameter_m)}: must be smaller than the fibre "
                f"length fibres.length_m = {_show(L0)} (a fibre is a slender rod)")
    if L0 < cfg.spacing_m * (1 - 1e-9):
        return (f"fibres.length_m = {_show(L0)}: shorter than the particle spacing spacing_m = "
                f"{_show(cfg.spacing_m)}; a fibre's two end particles must be at least one "
                f"spacing apart (a finer spacing_m, or longer fibres)")
    what, room = min(info.fibre_room(cfg), key=lambda named: named[1])
    if not L0 < room:
        return (f"fibres.length_m = {_show(L0)}: longer than the fluid region allows; must be "
                f"shorter than {_num(room)} m ({what}, the smallest extent of the fluid) so that "
                f"both ends of a fibre lie in the fluid")
    return None


class _ConfigMethods:
    """Methods of :class:`Config` (the class itself is generated from :data:`SCHEMA`)."""

    def __post_init__(self) -> None:
        for p in _TOP:
            object.__setattr__(self, p.name, p.validate(getattr(self, p.name)))
        for s in SECTIONS:
            want = CASES[self.case].geometry_class if s == "geometry" else _SECTION_CLASSES[s]
            if type(getattr(self, s)) is not want:
                raise TypeError(f"Config.{s} must be a {want.__name__}, not {type(getattr(self, s)).__name__}")
        _cross_check(self)

    def to_dict(self) -> dict[str, Any]:
        """The configuration as a nested plain dict (top-level values first, then one dict
        per table), serialisable as JSON or TOML; vectors are lists."""
        out: dict[str, Any] = {}
        for p in _TOP:
            v = getattr(self, p.name)
            out[p.name] = list(v) if isinstance(v, tuple) else v
        for s in SECTIONS:
            out[s] = getattr(self, s).to_dict()
        return out

    def get(self, key: str) -> Any:
        """The value of a dotted key, e.g. ``cfg.get("fluid.yield_stress_pa")``.

        Raises
        ------
        ConfigError
            If the key is unknown for this configuration's case (with a suggestion).
        """
        params = case_params(self.case)
        if key not in params:
            raise ConfigError(_unknown_key_message(key, params, self.case), key)
        p = params[key]
        return getattr(getattr(self, p.section), p.name) if p.section else getattr(self, p.name)

    def updated(self, values: Mapping[str, Any]) -> "Config":
        """A new Config with some dotted keys changed, validated like everything else.

        Parameters
        ----------
        values : mapping
            ``{"fluid.yield_stress_pa": 16.0, ...}``; the case cannot be changed.
        """
        flat = _flatten_config(self)
        params = case_params(self.case)
        for k, v in values.items():
            if k not in params:
                raise ConfigError(_unknown_key_message(k, params, self.case), k)
            if k == "case" and v != self.case:
                raise ConfigError(f"case = {_show(v)}: the case of a Config cannot be changed", k)
            flat[k] = v
        return _build(self.case, flat)

    def to_toml(self) -> str:
        """The configuration as a TOML document that :func:`load_config` reads back."""
        params = case_params(self.case)
        comments = {k: p.describe() for k, p in params.items()}
        header = (f"# parsph configuration, case {self.case!r}: {CASES[self.case].description}\n"
                  f"# load it with: parsph run FILE.toml\n")
        return header + dumps_toml(self.to_dict(), comments)

    def __reduce__(self):
        # Rebuilt through the validation on the receiving side (pickling, MPI bcast).
        return (config_from_dict, (self.to_dict(),))


Config = dataclasses.make_dataclass(
    "Config",
    [(p.name, p.annotation) for p in _TOP] + [(s, Any) for s in SECTIONS],
    bases=(_ConfigMethods,),
    namespace={"__module__": __name__},
    frozen=True,
    kw_only=True,
)
Config.__module__ = __name__
Config.__doc__ = f"""The validated configuration of a run: frozen, hashable, keyword-only.

Build it with :func:`load_config` (or :func:`config_from_dict`); construction validates
every value and the cross-key checks, so a Config always holds a valid configuration.
Top-level values are attributes (``cfg.spacing_m``), tables are frozen sub-objects
(``cfg.fluid.yield_stress_pa``, ``cfg.geometry.column_width_m``).

Keys
----
{_fmt_config_doc()}
    geometry.* : declared by the case (see ``CASES[cfg.case].geometry_params``)
"""


# ---------------------------------------------------------------------------
# the case registry
# ---------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class CaseInfo:
    """A built-in case: its name, one-line description, geometry parameters, defaults
    (dotted key -> value, over the schema defaults) and optional cross-key check.

    ``check(cfg) -> str | None`` returns a whole error message (naming the key, its value
    and what is allowed) or None. ``fibre_room(cfg)`` names the extents of the fluid
    region that a fibre placed at random must be shorter than, as (what, length in m)
    pairs; None for a case that places its own fibres.
    """

    name: str
    description: str
    geometry_params: tuple[Param, ...]
    defaults: Mapping[str, Any]
    check: Callable[[Any], str | None] | None
    geometry_class: type = field(repr=False)
    fibre_room: Callable[[Any], Sequence[tuple[str, float]]] | None = None

    @property
    def params(self) -> dict[str, Param]:
        """Every parameter of this case, dotted key -> Param, in validation order."""
        return case_params(self.name)


#: The built-in cases, name -> CaseInfo, in registration order.
CASES: dict[str, CaseInfo] = {}
_PARAMS_CACHE: dict[str, dict[str, Param]] = {}


def case_params(case: str) -> dict[str, Param]:
    """All parameters of a case (schema then geometry), dotted key -> Param."""
    if case not in _PARAMS_CACHE:
        d = dict(_SCHEMA_BY_KEY)
        d.update((p.key, p) for p in CASES[case].geometry_params)
        _PARAMS_CACHE[case] = d
    return _PARAMS_CACHE[case]


def register_case(name: str, description: str, geometry_params: Iterable[Param],
                  defaults: Mapping[str, Any], check: Callable[[Any], str | None] | None = None,
                  fibre_room: Callable[[Any], Sequence[tuple[str, float]]] | None = None
                  ) -> CaseInfo:
    """Register a built-in case (metadata only: the solver attaches its builder elsewhere).

    Parameters
    ----------
    name : str
        The case name used on the command line (``parsph run NAME``).
    description : str
        One line, listed by ``parsph cases``.
    geometry_params : iterable of Param
        The case's ``geometry.*`` keys (a key without a dot is put under ``geometry.``).
    defaults : mapping
        Dotted key -> value overriding the schema defaults for this case.
    check : callable, optional
        ``check(cfg) -> str | None``, the cross-key check run after all values are merged.
    fibre_room : callable, optional
        ``fibre_room(cfg) -> [(what, length_m), ...]``: the extents of the fluid region a
        fibre placed at random must be shorter than (see :class:`CaseInfo`).

    Returns
    -------
    CaseInfo

    Raises
    ------
    ValueError
        If the name is taken, a geometry key is malformed, or the defaults do not validate.
    """
    if name in CASES:
        raise ValueError(f"case {name!r} is already registered")
    geo = []
    for p in geometry_params:
        if "." not in p.key:
            p = dataclasses.replace(p, key=f"geometry.{p.key}")
        if p.section != "geometry":
            raise ValueError(f"case {name!r}: geometry parameter {p.key!r} is not under geometry.")
        geo.append(p)
    if len({p.key for p in geo}) != len(geo):
        raise ValueError(f"case {name!r}: duplicate geometry keys")
    info = CaseInfo(name=name, description=description, geometry_params=tuple(geo),
                    defaults=types.MappingProxyType(dict(defaults)), check=check,
                    geometry_class=_make_section_class("geometry", geo, case=name),
                    fibre_room=fibre_room)
    CASES[name] = info
    _PARAMS_CACHE.pop(name, None)
    try:
        params = case_params(name)
        for k in info.defaults:
            if k not in params or k == "case":
                raise ConfigError(_unknown_key_message(k, params, name), k)
        _build(name, {})
    except ConfigError as e:
        del CASES[name]
        _PARAMS_CACHE.pop(name, None)
        raise ValueError(f"case {name!r}: bad defaults: {e}") from None
    return info


# ---------------------------------------------------------------------------
# building a Config
# ---------------------------------------------------------------------------


def _unknown_key_message(key: str, params: Mapping[str, Param], case: str) -> str:
    known = list(params)
    # a key without its unit ("spacing" for "spacing_m") first, then difflib
    close = [k for k in known if k.startswith(key + "_")][:1] if key else []
    close = close or difflib.get_close_matches(key, known, n=1, cutoff=0.7)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    section = key.split(".")[0] if "." in key else None
    if key in SECTIONS:
        names = [p.name for p in params.values() if p.section == key]
        return f"{key!r} is a table, not a key; its keys: {', '.join(names) or '(none)'}"
    if section is not None and section not in SECTIONS:
        if not hint:
            cs = difflib.get_close_matches(section, SECTIONS, n=1)
            hint = (f"; did you mean [{cs[0]}]?" if cs else
                    "; tables are: " + ", ".join(SECTIONS))
        return f"unknown section {section!r} in key {key!r}{hint}"
    if section == "geometry":
        if not hint:
            names = [p.name for p in params.values() if p.section == "geometry"]
            hint = f"; its geometry keys: {', '.join(names) or '(none)'}"
        return f"unknown key {key!r} for case {case!r}{hint}"
    if not hint and section is not None:
        names = [p.name for p in params.values() if p.section == section]
        hint = f"; keys in [{section}]: {', '.join(names)}"
    return f"unknown key {key!r}{hint}"


def _defaults(case: str) -> dict[str, Any]:
    flat = {k: p.default for k, p in case_params(case).items()}
    flat.update(CASES[case].defaults)
    flat["case"] = case
    return flat


def _flatten_config(cfg: Any) -> dict[str, Any]:
    return {k: cfg.get(k) for k in case_params(cfg.case)}


def _build(case: str, changes: Mapping[str, Any], sources: Mapping[str, str] | None = None) -> Any:
    """Validate ``changes`` (dotted keys, already known) over the case defaults, in schema
    order, and construct the Config (which runs the cross-key checks). ``sources`` names
    the file that set each key; its errors are reported with that file."""
    sources = sources or {}
    params = case_params(case)
    flat = _defaults(case)
    flat.update(changes)
    values: dict[str, Any] = {}
    for k, p in params.items():
        try:
            values[k] = p.validate(flat[k])
        except ConfigError as e:
            raise _from_file(e, sources.get(k), k) from None
    kw: dict[str, Any] = {p.name: values[p.key] for p in _TOP}
    for s in SECTIONS:
        cls = CASES[case].geometry_class if s == "geometry" else _SECTION_CLASSES[s]
        kw[s] = cls(**{p.name: values[p.key] for p in params.values() if p.section == s})
    try:
        return Config(**kw)
    except ConfigError as e:
        # a check of several keys (_cross_check): the file that set the key it is about,
        # or else the file the configuration came from (there is at most one)
        raise _from_file(e, sources.get(e.key) or next(iter(sources.values()), None), e.key) from None


def _from_file(e: ConfigError, src: str | None, key: str | None) -> ConfigError:
    """``e`` about ``key``, with the file ``src`` it came from named first (none: as it is)."""
    return ConfigError(f"{src}: {e.message}", key) if src else e


def _flatten_mapping(data: Mapping[str, Any]) -> list[tuple[str, Any]]:
    """Nested TOML tables -> (dotted key, value), in document order. A table under a key
    that is not a section is kept as a nested key (so it is reported as unknown)."""
    out: list[tuple[str, Any]] = []
    for k, v in data.items():
        if isinstance(v, Mapping) and k not in _SCHEMA_BY_KEY:
            for k2, v2 in _flatten_mapping(v):
                out.append((f"{k}.{k2}", v2))
        else:
            out.append((k, v))
    return out


#: the cases whose material is a concrete mix: a document may give it as a ``[mix]`` table
MIX_CASE_PREFIXES = ("slump-", "jring-", "lbox-")


def mix_changes(mix: Any) -> dict[str, Any]:
    """The keys a mix (:class:`parsph.mixes.Mix`) sets: the concrete's density with all
    its fibres' steel, carried by every particle (so the fibre ends weigh as the particles
    they replace: :mod:`parsph.mixes`), the plastic viscosity, the yield stress inferred
    from the lab spread at that density, the fibres, the coarse aggregate and the lab's
    slump flow and t500."""
    return {"fluid.density_kg_m3": round(mix.density_kg_m3, 2), "fibres.end_mass": "matrix",
            "fluid.viscosity_pa_s": mix.plastic_viscosity_pa_s,
            "fluid.yield_stress_pa": round(mix.yield_stress_pa, 2),
            "fibres.volume_fraction": mix.fibre_volume_fraction, "fibres.length_m": mix.fibre_length_m,
            "fluid.aggregate_volume_fraction": round(mix.aggregate_volume_fraction, 4),
            "fluid.aggregate_density_kg_m3": mix.aggregate_density_kg_m3,
            "fluid.lab_slump_flow_m": mix.lab_spread_m, "fluid.lab_t500_s": mix.lab_t500_s}


def _document_mix(data: Mapping[str, Any], case: str, pre: str) -> dict[str, Any]:
    """The keys set by a document's ``[mix]`` table (a user-defined mix, with the rows of
    ``data/seed_mixes.csv`` as its keys), or none."""
    if "mix" not in data:
        return {}
    table = data["mix"]
    if not case.startswith(MIX_CASE_PREFIXES):
        raise ConfigError(f"{pre}a [mix] table is for the concrete cases (slump-*, jring-*, "
                          f"lbox-*), not {case!r}", "mix")
    if not isinstance(table, Mapping):
        raise ConfigError(f"{pre}mix = {_show(table)}: must be a table of the quantities of "
                          f"data/seed_mixes.csv", "mix")
    from .mixes import MixError, user_mix

    try:
        return mix_changes(user_mix(str(table.get("name", "user")),
                                    {k: v for k, v in table.items() if k != "name"}))
    except MixError as e:
        raise ConfigError(pre + str(e), "mix") from None


def _document_changes(data: Mapping[str, Any], source: str | None) -> tuple[str, dict[str, Any]]:
    """The case named by a document and its (known) dotted keys -> values; a ``[mix]``
    table sets the mix's keys first (:func:`mix_changes`), which the document's own keys
    override."""
    pre = f"{source}: " if source else ""
    if "case" not in data:
        raise ConfigError(f"{pre}missing top-level key 'case' naming the built-in case it "
                          f"specialises (one of: {', '.join(CASES)})", "case")
    try:
        case = _SCHEMA_BY_KEY["case"].validate(data["case"])
    except ConfigError as e:
        raise ConfigError(pre + e.message, "case") from None
    params = case_params(case)
    changes: dict[str, Any] = _document_mix(data, case, pre)
    for k, v in _flatten_mapping({k: v for k, v in data.items() if k != "mix"}):
        if k not in params:
            raise ConfigError(pre + _unknown_key_message(k, params, case), k)
        changes[k] = v
    return case, changes


def config_from_dict(data: Mapping[str, Any], source: str | None = None) -> Any:
    """Build a Config from a nested dict such as :meth:`Config.to_dict` or a TOML document.

    Parameters
    ----------
    data : mapping
        Must hold ``case`` (a built-in case name); everything else overrides that case's
        defaults.
    source : str, optional
        Where the data came from (a file name), put in front of the error messages.

    Raises
    ------
    ConfigError
    """
    case, changes = _document_changes(data, source)
    try:
        return _build(case, changes, {k: source for k in changes} if source else None)
    except ConfigError as e:
        # the cross-key checks name no single key's source: put the document in front
        if source and not e.message.startswith(f"{source}: "):
            raise ConfigError(f"{source}: {e.message}", e.key) from None
        raise


# ---------------------------------------------------------------------------
# overrides
# ---------------------------------------------------------------------------


def _toml_scalar(text: str) -> tuple[bool, Any]:
    """(True, value) if ``text`` is one TOML value, else (False, None)."""
    try:
        d = tomllib.loads(f"v = {text}")
    except Exception:  # noqa: BLE001 - anything tomllib rejects is not a TOML value
        return False, None
    return (True, d["v"]) if list(d) == ["v"] else (False, None)


def _scalar_or_bare(text: str) -> Any:
    s = text.strip()
    ok, v = _toml_scalar(s)
    return v if ok else s


def parse_value(text: str, param: Param | None = None) -> Any:
    """Parse the value of a ``key=value`` override, TOML-ish.

    Numbers, ``true``/``false``, quoted strings and arrays are read as TOML; ``a,b,c``
    (or ``[a, b, c]`` with bare words) as a list; anything else is a bare string. For a
    string parameter the text is taken as it is (unless quoted).

    Parameters
    ----------
    text : str
        The text after the ``=``.
    param : Param, optional
        The parameter it is for.

    Examples
    --------
    >>> parse_value("1e-3"), parse_value("true"), parse_value("0,0,-9.81"), parse_value("abc")
    (0.001, True, [0, 0, -9.81], 'abc')
    """
    s = text.strip()
    if param is not None and param.type is str:
        if len(s) >= 2 and s[0] == s[-1] and s[0] in "'\"":
            ok, v = _toml_scalar(s)
            if ok and isinstance(v, str):
                return v
        return s
    ok, v = _toml_scalar(s)
    if ok:
        return v
    inner = s[1:-1] if s.startswith("[") and s.endswith("]") else None
    if inner is not None or "," in s:
        parts = (s if inner is None else inner).split(",")
        if len(parts) > 1 and not parts[-1].strip():
            parts = parts[:-1]  # a trailing comma
        if parts == [""]:
            return []
        return [_scalar_or_bare(p) for p in parts]
    return s


def parse_override(text: str, params: Mapping[str, Param], case: str) -> tuple[str, Any]:
    """Split and parse one ``key=value`` override for a case; the key must be known.

    Returns
    -------
    (key, value) : tuple
        The dotted key and the parsed (not yet validated) value.
    """
    if "=" not in text:
        raise ConfigError(f"override {text!r}: expected key=value, e.g. fluid.yield_stress_pa=16")
    key, _, raw = text.partition("=")
    key = key.strip()
    if not key:
        raise ConfigError(f"override {text!r}: expected key=value, e.g. fluid.yield_stress_pa=16")
    if key not in params:
        raise ConfigError(_unknown_key_message(key, params, case), key)
    return key, parse_value(raw, params[key])


# ---------------------------------------------------------------------------
# load_config
# ---------------------------------------------------------------------------


def _read_toml(path: str) -> dict[str, Any]:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except OSError as e:
        raise ConfigError(f"cannot read config file {path!r}: {e.strerror or e}") from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"{path}: invalid TOML: not UTF-8 text ({e.reason})") from None
    except tomllib.TOMLDecodeError as e:
        msg = str(e)
        m = re.search(r"\s*\(at line (\d+), column (\d+)\)$", msg)
        if m:
            raise ConfigError(f"{path}, line {m.group(1)}, column {m.group(2)}: invalid TOML: "
                              f"{msg[:m.start()]}") from None
        m = re.search(r"\s*\(at end of document\)$", msg)
        if m:
            raise ConfigError(f"{path}, at the end: invalid TOML: {msg[:m.start()]}") from None
        raise ConfigError(f"{path}: invalid TOML: {msg}") from None
    except ValueError as e:  # a name open() refuses: one with a NUL byte
        raise ConfigError(f"cannot read config file {path!r}: not a file name ({e})") from None


def _is_path(arg: str) -> bool:
    return arg.endswith(".toml") or os.sep in arg or (os.altsep or os.sep) in arg or os.path.isfile(arg)


def load_config(case_or_path: str, overrides: Sequence[str] = (), spacing: float | None = None,
                end_time: float | None = None) -> Any:
    """Load, merge and validate a configuration.

    Parameters
    ----------
    case_or_path : str
        A built-in case name (see :data:`CASES`) or the path of a TOML file whose
        top-level ``case`` key names the built-in case it specialises.
    overrides : sequence of str
        ``key=value`` strings (``--set``), applied in order after the file.
    spacing : float, optional
        Particle spacing ``spacing_m`` (``--spacing``), applied last.
    end_time : float, optional
        Simulated time ``end_time_s`` (``--end-time``), applied last.

    Returns
    -------
    Config

    Raises
    ------
    ConfigError
        On the first problem, in this order: the case or file, unknown keys (file, then
        overrides), values in schema order, the cross-key checks.

    Notes
    -----
    Precedence: schema default < case defaults < TOML file < overrides < spacing/end_time.
    """
    if case_or_path in CASES:
        case, file_changes, source = case_or_path, {}, None
    elif _is_path(case_or_path):
        source = case_or_path
        case, file_changes = _document_changes(_read_toml(source), source)
    else:
        raise ConfigError(f"unknown case {case_or_path!r}{_suggest_case(case_or_path)}")

    params = case_params(case)
    changes: dict[str, Any] = dict(file_changes)
    sources = {k: source for k in file_changes} if source else {}
    for text in overrides:
        key, value = parse_override(text, params, case)
        if key == "case" and value != case:
            raise ConfigError(f"case = {_show(value)}: the case is chosen by the CASE argument "
                              f"(or the 'case' key of a TOML file), not by an override", "case")
        changes[key] = value
        sources.pop(key, None)
    if spacing is not None:
        changes["spacing_m"] = spacing
        sources.pop("spacing_m", None)
    if end_time is not None:
        changes["end_time_s"] = end_time
        sources.pop("end_time_s", None)
    return _build(case, changes, sources)


# ---------------------------------------------------------------------------
# TOML output
# ---------------------------------------------------------------------------

_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


def _toml_key(k: str) -> str:
    return k if _BARE_KEY.fullmatch(k) else _toml_string(k)


def _toml_string(s: str) -> str:
    out = ['"']
    for ch in s:
        if ch in '"\\':
            out.append("\\" + ch)
        elif ch == "\n":
            out.append("\\n")
        elif ch == "\t":
            out.append("\\t")
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    out.append('"')
    return "".join(out)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return _toml_string(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, Mapping):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {type(v).__name__} {v!r} as TOML")


def dumps_toml(data: Mapping[str, Any], comments: Mapping[str, str] | None = None) -> str:
    """Write a nested dict as a TOML document (values first, then one table per dict).

    Parameters
    ----------
    data : mapping
        str keys; values bool, int, float, str, lists of those, or mappings (tables).
    comments : mapping, optional
        Dotted key -> text written as a ``# text`` comment after the value.

    Returns
    -------
    str
    """
    comments = comments or {}
    lines: list[str] = []

    def table(d: Mapping[str, Any], path: tuple[str, ...]) -> None:
        scalars = [(k, v) for k, v in d.items() if not isinstance(v, Mapping)]
        tables = [(k, v) for k, v in d.items() if isinstance(v, Mapping)]
        if path:
            if lines:
                lines.append("")
            lines.append("[" + ".".join(_toml_key(k) for k in path) + "]")
        for k, v in scalars:
            text = f"{_toml_key(k)} = {_toml_value(v)}"
            c = comments.get(".".join((*path, k)))
            if c:
                text += "  # " + c.replace("\n", " ")
            lines.append(text)
        for k, v in tables:
            table(v, (*path, k))

    table(data, ())
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------
# built-in cases (metadata; the solver attaches the builders)
# ---------------------------------------------------------------------------


def check_resolution(cfg: Any, names: Sequence[str], particles_across: int = 10) -> str | None:
    """Cross-check that the spacing resolves the smallest of some geometry lengths.

    Parameters
    ----------
    cfg : Config
    names : sequence of str
        Geometry keys (without ``geometry.``) that are lengths in m.
    particles_across : int
        The spacing must be at most ``min(lengths) / particles_across``.

    Returns
    -------
    str or None
        The error message, or None when the spacing is fine.
    """
    smallest = min(getattr(cfg.geometry, n) for n in names)
    limit = smallest / particles_across
    dx = cfg.spacing_m
    if dx <= limit * (1.0 + 1e-9):
        return None
    if dx >= smallest:
        why = f"larger than the domain (smallest geometry length {_num(smallest)} m)"
    else:
        why = (f"too coarse for the domain (smallest geometry length {_num(smallest)} m, "
               f"at least {particles_across} particles across)")
    return f"spacing_m = {_show(dx)}: {why}; must be at most {_num(limit)} m"


def _check_periodic(cfg: Any, names: Sequence[str]) -> str | None:
    """A periodic length must hold two kernel supports (2 x 2h), so that a particle
    never meets its own periodic image inside its support (minimum image)."""
    need = 2.0 * 2.0 * cfg.h_over_dx * cfg.spacing_m
    for n in names:
        length = getattr(cfg.geometry, n)
        whole = _whole_spacings(length, cfg.spacing_m)
        if whole < need * (1.0 - 1e-9):
            rounded = "" if whole == length else f" ({_num(whole)} m in whole spacings)"
            return (f"geometry.{n} = {_show(length)}{rounded}: a periodic length must be at least "
                    f"two kernel supports, 4 h = {_num(need)} m at spacing_m = {_show(cfg.spacing_m)}, "
                    f"h_over_dx = {_show(cfg.h_over_dx)}")
    return None


def _whole_spacings(length: float, dx: float) -> float:
    """A periodic length as the lattice takes it: a whole number (at least one) of
    spacings (:func:`parsph.cases.common.periodic_lengths`)."""
    n = length / dx
    return max(round(n), 1) * dx if n < 1e15 else length


def _geometry_room(*names: str) -> Callable[[Any], list[tuple[str, float]]]:
    """A case's ``fibre_room``: some of its geometry lengths, named with their values."""
    def room(cfg: Any) -> list[tuple[str, float]]:
        return [(f"geometry.{n} = {_show(getattr(cfg.geometry, n))}", getattr(cfg.geometry, n))
                for n in names]
    return room


def _length(key: str, default: float, doc: str) -> Param:
    return Param(key, float, default, "m", doc, min=0.0, min_inclusive=False)


def _check_hydrostatic(cfg: Any) -> str | None:
    return check_resolution(cfg, ["column_height_m", "box_width_m"])


def _channel_room(cfg: Any) -> list[tuple[str, float]]:
    """A fibre in a periodic channel: shorter than the gap and than half of each periodic
    length (so that the nearest image of one end is the other end)."""
    g = cfg.geometry
    L, D = (_whole_spacings(v, cfg.spacing_m) for v in (g.length_m, g.depth_m))
    return [(f"the gap, twice geometry.half_width_m = {_show(g.half_width_m)}", 2 * g.half_width_m),
            (f"half the periodic length geometry.length_m = {_num(L)}", 0.5 * L),
            (f"half the periodic depth geometry.depth_m = {_num(D)}", 0.5 * D)]


def _check_poiseuille(cfg: Any) -> str | None:
    return (check_resolution(cfg, ["half_width_m"])
            or _check_periodic(cfg, ["length_m", "depth_m"]))


def _check_dam_break(cfg: Any) -> str | None:
    g = cfg.geometry
    if not g.column_width_m < g.tank_length_m:
        return (f"geometry.column_width_m = {_show(g.column_width_m)}: must be smaller than "
                f"geometry.tank_length_m = {_show(g.tank_length_m)} (the column stands in the tank)")
    return check_resolution(cfg, ["column_width_m", "column_height_m", "tank_length_m", "tank_depth_m"])


register_case(
    "hydrostatic",
    "a column of fluid at rest in a box; base pressure against rho*g*H",
    [_length("column_height_m", 0.2, "height H of the fluid column"),
     _length("box_width_m", 0.1, "width of the square box")],
    {"fluid.viscosity_pa_s": 1.0, "fluid.yield_stress_pa": 0.0, "end_time_s": 1.0,
     "spacing_m": 0.01, "fluid.density_kg_m3": 1000.0},
    check=_check_hydrostatic,
    fibre_room=_geometry_room("box_width_m", "column_height_m"),
)

register_case(
    "poiseuille-bingham",
    "plane channel between plates at y = +-H, periodic along x, driven by a body force; "
    "Bingham profile of REFERENCES.md",
    [_length("half_width_m", 0.05, "half-width H of the channel (plates at y = +-H)"),
     _length("length_m", 0.05, "periodic length along x"),
     _length("depth_m", 0.03, "periodic extent along z"),
     Param("geometry.body_force_m_s2", float, 1.0, "m/s^2", "body force per unit mass along x",
           min=0.0, min_inclusive=False)],
    {"gravity_m_s2": (0.0, 0.0, 0.0), "fluid.density_kg_m3": 1000.0, "fluid.viscosity_pa_s": 10.0,
     "fluid.yield_stress_pa": 0.0, "spacing_m": 0.002, "end_time_s": 0.6,
     "geometry.length_m": 0.012, "geometry.depth_m": 0.012},
    check=_check_poiseuille,
    fibre_room=_channel_room,
)

register_case(
    "dam-break",
    "Martin & Moyce water column collapse, n^2 = 2; surge front Z/a against T = t sqrt(2g/a)",
    [_length("column_width_m", 0.1, "width a of the water column"),
     _length("column_height_m", 0.2, "height of the water column (n^2 a)"),
     _length("tank_length_m", 0.6, "length of the tank along x"),
     _length("tank_depth_m", 0.05, "extent of the tank across, along y")],
    {"fluid.density_kg_m3": 1000.0, "fluid.viscosity_pa_s": 1e-3, "fluid.yield_stress_pa": 0.0,
     "spacing_m": 0.005, "end_time_s": 0.25},
    check=_check_dam_break,
    fibre_room=_geometry_room("column_width_m", "tank_depth_m", "column_height_m"),
)


def _check_shear_fibre(cfg: Any) -> str | None:
    g, f = cfg.geometry, cfg.fibres
    # ten spacings across the gap 2H
    coarse = check_resolution(cfg, ["half_width_m"], particles_across=5)
    if coarse:
        return coarse
    if f.volume_fraction:
        return (f"fibres.volume_fraction = {_show(f.volume_fraction)}: the shear-fibre case "
                f"places its own five fibres; leave it at 0 (fibres.count adds random ones)")
    if not f.diameter_m < f.length_m:
        return (f"fibres.diameter_m = {_show(f.diameter_m)}: must be smaller than the fibre "
                f"length fibres.length_m = {_show(f.length_m)} (a fibre is a slender rod)")
    if not f.length_m < g.half_width_m:
        return (f"fibres.length_m = {_show(f.length_m)}: must be shorter than "
                f"geometry.half_width_m = {_show(g.half_width_m)} (the fibres turn between the plates)")
    if not f.length_m < 0.5 * g.length_m:
        return (f"fibres.length_m = {_show(f.length_m)}: must be shorter than half the periodic "
                f"length geometry.length_m = {_show(g.length_m)}")
    if not 4 * cfg.h_over_dx * cfg.spacing_m < g.depth_m:
        return (f"geometry.depth_m = {_show(g.depth_m)}: the periodic depth must exceed two kernel "
                f"supports, 4 h = {_show(4 * cfg.h_over_dx * cfg.spacing_m)} m")
    return None


register_case(
    "shear-fibre",
    "fibres in simple shear between moving plates, periodic along x and z; "
    "angle against Jeffery's cot(phi) = cot(phi0) + gdot t",
    [_length("half_width_m", 0.04, "half-width H of the gap (plates at y = +-H)"),
     _length("length_m", 0.12, "periodic length along x"),
     _length("depth_m", 0.03, "periodic extent along z"),
     Param("geometry.shear_rate_1_s", float, 1.0, "1/s", "shear rate gdot (plates at +-gdot H)",
           min=0.0, min_inclusive=False)],
    {"gravity_m_s2": (0.0, 0.0, 0.0), "fluid.density_kg_m3": 1000.0, "fluid.viscosity_pa_s": 10.0,
     "fluid.yield_stress_pa": 0.0, "spacing_m": 0.004, "end_time_s": 10.0,
     # the angle error converges with the spacing (largest of the five fibres, 2 ranks:
     # 2.06% at 5 mm, 0.77% at 4 mm), not with the step (1.92% at 5 mm with 0.01 s)
     "solver.dt_max_s": 0.02},
    check=_check_shear_fibre,
)


def _check_slump(cfg: Any) -> str | None:
    g = cfg.geometry
    coarse = check_resolution(cfg, ["cone_top_diameter_m", "cone_height_m"], particles_across=5)
    if coarse:
        return coarse
    if not g.cone_top_diameter_m < g.cone_base_diameter_m:
        return (f"geometry.cone_top_diameter_m = {_show(g.cone_top_diameter_m)}: must be smaller than "
                f"geometry.cone_base_diameter_m = {_show(g.cone_base_diameter_m)}")
    if not g.plate_diameter_m > g.cone_base_diameter_m + 8 * cfg.spacing_m:
        return (f"geometry.plate_diameter_m = {_show(g.plate_diameter_m)}: must exceed the cone's base "
                f"geometry.cone_base_diameter_m = {_show(g.cone_base_diameter_m)} by 8 spacings")
    if g.lift_time_s > 0 and not g.lift_height_m >= 2 * cfg.spacing_m:
        return (f"geometry.lift_height_m = {_show(g.lift_height_m)}: must be at least two spacings, "
                f"{_show(2 * cfg.spacing_m)} m")
    return None


#: the slump's body-force limit on the time step, dt <= C sqrt(h/g): the viscous mix
#: falls slowly (the general 0.05 keeps a water column's volume; here it would take
#: 2 ms steps at 12 mm where the CFL limit allows 10 ms). With the strain rate from the
#: viscous prediction (solver.rheology_from_prediction) the Roussel & Coussot spread of
#: 200 Pa rests with 0.35 and 0.4 too, and Mix 1's 20 s take 536 s with 0.35 against
#: 698 s, but its t500 moves by 4.5%, beyond the speed issue's 2% (docs/performance-log.md):
#: this factor is kept for the lift, and the longer step taken after it (below)
SLUMP_BODY_FORCE_DT = 0.25
#: the slump's factor once the cone has stopped (solver.body_force_dt_after_lift, with the
#: strain rate from the prediction; not the J-ring's, below): 20 ms steps at the paper's
#: spacing after the 2 s lift (SLUMP_DT_MAX_AFTER_LIFT_S), where the CFL limit allows
#: them. Against 0.35 and 10 ms (docs/performance-log.md, "Twice the step after the lift"):
#: t500, read during the lift, does not move; Mix 2's SF 755.5 against 755.9 mm, at rest
#: at 57.26 against 58.77 s, in 867 against 1,296 s on 2 ranks; Mix 1's 715.4 against
#: 712.3 mm, in 674.5 against 847 s
SLUMP_BODY_FORCE_DT_AFTER_LIFT = 0.7
#: the slump's longest step once the cone has stopped (solver.dt_max_after_lift_s); the
#: lift keeps the general 10 ms
SLUMP_DT_MAX_AFTER_LIFT_S = 0.02
#: the relative residual of both CG solves of the slump and the J-ring (the general 1e-8
#: is kept for the verification cases and the L-boxes, whose figures were measured with
#: it; the tests that compare rank counts set 1e-10 themselves): from
#: the 20 s state of Mix 1's slump, 14.0 pressure and 16.4 viscous iterations a step
#: against 20.4 and 21.3 at 1e-8, and a warm-started pressure error of 1e-6 of the
#: right-hand side moves the velocity by about 1e-6 m/s, a thousandth of the spread's
#: creep. Mix 1's t500 moves by +0.7%, its spread at 20 s by -0.1%, SF by +1.4% (731.0
#: mm at rest at 54.55 s against 720.7 mm at 46.52 s: the creep's rest time turns on
#: small differences) (docs/performance-log.md, "Looser CG tolerances")
SLUMP_CG_RTOL = 1e-6
#: the skin of the slump's and the J-ring's neighbour lists, in spacings (parsph.verlet):
#: after the lift the mix moves by a few hundredths of a spacing a step, so a search
#: serves about 6 steps; the lists hold the pairs of a search every step, so the run
#: differs by rounding alone (t500 by 1e-11) (docs/performance-log.md, "Neighbour lists
#: kept over steps")
SLUMP_NEIGHBOUR_SKIN = 0.5
#: the seed mixes' slumps, J-rings and L-boxes keep their mix out of the walls
#: (walls.keep_mix_out). The walls' pressure alone lets a thin layer's mix into them:
#: without it, Mix 1's slump at 4.5 mm lost a mortar particle through its three-layer
#: plate at 16 s and stopped (with it the same run rests at 710.5 mm), and in the L-box at
#: 10 mm two particles of the skin on the leg's back wall were pushed a spacing deep among
#: the wall particles, a pocket with no free surface on which the pressure solve diverged
#: at 38 s (with it the run rests at 32 s). At the paper's spacing it moves Mix 1's SF by
#: +0.4% (709.6 against 706.7 mm) and t500 by +2.5%, Mix 2's by -0.7% and +1.8%, and
#: takes Mix 1's J-ring from -12.0% of volume drift to -7.3% (docs/slump-notes.md, "The
#: mix kept out of the walls" and L-box)
MIX_KEEP_MIX_OUT = True


def _slump_geometry() -> list[Param]:
    """The geometry keys of every slump case: the Abrams cone, the plate, the lift."""
    return [_length("cone_base_diameter_m", 0.2, "base diameter of the Abrams cone"),
            _length("cone_top_diameter_m", 0.1, "top diameter of the Abrams cone"),
            _length("cone_height_m", 0.3, "height of the Abrams cone"),
            _length("plate_diameter_m", 1.0, "diameter of the base plate"),
            Param("geometry.lift_time_s", float, 2.0, "s",
                  "time to lift the cone (EN: 1 to 3 s); 0 removes it at once", min=0.0),
            _length("lift_height_m", 0.3, "how far the cone is lifted"),
            Param("geometry.cone_slip", bool, True, "",
                  "the cone is a free-slip wall (wetted steel); false: no-slip, which lifts a "
                  "skin of the mix with the cone")]


def _mix_summary(mix: Any) -> str:
    """One line on a seed mix's material, for the case descriptions."""
    return (f"eta = {mix.plastic_viscosity_pa_s} Pa s, tau0 = {mix.yield_stress_pa:.1f} Pa "
            f"inferred from the lab spread {1e3 * mix.lab_spread_m:.0f} mm by Roussel & Coussot, "
            f"Vf = {100 * mix.fibre_volume_fraction:g}%")


def _slump_mix(name: str):
    from .mixes import seed_mix

    mix = seed_mix(name)
    register_case(
        f"slump-{name}",
        f"slump flow (EN 12350-8) of the seed's {name.replace('mix', 'Mix ')} ({_mix_summary(mix)})",
        _slump_geometry(),
        {**mix_changes(mix),
         # the paper's resolution: 23,581 particles in the 5.50 L cone
         "spacing_m": 0.00615, "end_time_s": 20.0, "solver.body_force_dt": SLUMP_BODY_FORCE_DT,
         "solver.body_force_dt_after_lift": SLUMP_BODY_FORCE_DT_AFTER_LIFT,
         "solver.dt_max_after_lift_s": SLUMP_DT_MAX_AFTER_LIFT_S,
         "solver.pressure_rtol": SLUMP_CG_RTOL, "solver.viscous_rtol": SLUMP_CG_RTOL,
         "solver.neighbour_skin": SLUMP_NEIGHBOUR_SKIN, "walls.keep_mix_out": MIX_KEEP_MIX_OUT},
        check=_check_slump,
        fibre_room=_geometry_room("cone_top_diameter_m", "cone_height_m"),
    )


_slump_mix("mix1")
_slump_mix("mix2")
register_case(
    "slump-bingham",
    "Roussel & Coussot check: a Bingham fluid without fibres slumps from the Abrams cone; "
    "final spread radius against R = (225 rho g Omega^2 / (128 pi^2 tau0))^(1/5); with "
    "tau0 = 0 and an instant release, the radius against Huppert's viscous current "
    "R = 0.894 (rho g Omega^3 t / (3 eta))^(1/8)",
    _slump_geometry(),
    {"fluid.density_kg_m3": 2300.0, "fluid.viscosity_pa_s": 40.0, "fluid.yield_stress_pa": 100.0,
     "fibres.volume_fraction": 0.0, "spacing_m": 0.00615, "end_time_s": 20.0,
     "solver.body_force_dt": SLUMP_BODY_FORCE_DT},
    check=_check_slump,
)


def _check_jring(cfg: Any) -> str | None:
    """The slump's checks, then the ring: its bars apart, outside the cone's base, on the
    plate, and resolved (a bar at least one spacing across, a gap of two spacings)."""
    err = _check_slump(cfg)
    if err:
        return err
    g, dx = cfg.geometry, cfg.spacing_m
    R, d = g.ring_diameter_m / 2, g.bar_diameter_m
    gap = 2 * R * math.sin(math.pi / g.bars) - d
    if not gap > 0:
        return (f"geometry.bars = {g.bars}: bars of geometry.bar_diameter_m = {_show(d)} overlap on "
                f"the ring of geometry.ring_diameter_m = {_show(g.ring_diameter_m)} "
                f"(clear gap {_num(gap)} m)")
    if not R - d / 2 >= g.cone_base_diameter_m / 2 + dx:
        return (f"geometry.ring_diameter_m = {_show(g.ring_diameter_m)}: the bars must stand a spacing "
                f"outside the cone's base geometry.cone_base_diameter_m = {_show(g.cone_base_diameter_m)} "
                f"(ring diameter at least {_num(g.cone_base_diameter_m + 2 * dx + d)} m)")
    if not g.plate_diameter_m > g.ring_diameter_m + d + 8 * dx:
        return (f"geometry.plate_diameter_m = {_show(g.plate_diameter_m)}: must exceed the ring's outer "
                f"diameter {_num(g.ring_diameter_m + d)} m by 8 spacings")
    if not d >= dx * (1 - 1e-9):
        return (f"spacing_m = {_show(dx)}: too coarse for the J-ring's bars (geometry.bar_diameter_m = "
                f"{_show(d)}, at least one particle across); must be at most {_num(d)} m")
    if not gap >= 2 * dx * (1 - 1e-9):
        return (f"spacing_m = {_show(dx)}: too coarse for the gaps between the J-ring's bars "
                f"({_num(gap)} m, at least two particles across); must be at most {_num(gap / 2)} m")
    if not g.bar_height_m >= dx:
        return (f"geometry.bar_height_m = {_show(g.bar_height_m)}: must be at least one spacing, "
                f"{_show(dx)} m")
    return None


def _jring_geometry() -> list[Param]:
    """The slump's geometry keys and the J-ring's bars (EN 12350-12)."""
    return _slump_geometry() + [
        _length("ring_diameter_m", 0.3, "diameter of the circle through the bars' axes"),
        _length("bar_diameter_m", 0.018, "diameter of a bar"),
        _length("bar_height_m", 0.1, "height of the bars above the plate"),
        Param("geometry.bars", int, 16, "", "number of bars, evenly spaced on the ring", min=3)]


#: the J-ring's factor once the cone has stopped, with the general 10 ms as its longest
#: step: the slump's 0.7 and 20 ms (SLUMP_BODY_FORCE_DT_AFTER_LIFT) made Mix 1's J-ring go
#: unstable at 28.4 s, from a particle alone between a bar and the plate (2026-12-23,
#: docs/performance-log.md, "Twice the step after the lift")
JRING_BODY_FORCE_DT_AFTER_LIFT = 0.35


def _jring_mix(name: str):
    """The J-ring of a seed mix: the defaults of its slump case but its step after the
    lift (JRING_BODY_FORCE_DT_AFTER_LIFT), the bars added."""
    slump = CASES[f"slump-{name}"]
    register_case(
        f"jring-{name}",
        f"J-ring (EN 12350-12) of the seed's {name.replace('mix', 'Mix ')}: the slump flow "
        f"through 16 bars of 18 mm on a 300 mm circle; SFJ, t500J, blocking step PJ",
        _jring_geometry(),
        {**slump.defaults, "solver.body_force_dt_after_lift": JRING_BODY_FORCE_DT_AFTER_LIFT,
         "solver.dt_max_after_lift_s": 0.0},
        check=_check_jring,
        fibre_room=_geometry_room("cone_top_diameter_m", "cone_height_m"),
    )


_jring_mix("mix1")
_jring_mix("mix2")

def _check_lbox(cfg: Any) -> str | None:
    g, dx = cfg.geometry, cfg.spacing_m
    # five particles across the leg's 100 mm and the trough's 150 mm: dx <= 20 mm
    coarse = check_resolution(cfg, ["leg_length_m", "trough_height_m"], particles_across=5)
    if coarse:
        return coarse
    if not g.trough_height_m < g.leg_height_m:
        return (f"geometry.trough_height_m = {_show(g.trough_height_m)}: must be lower than the leg, "
                f"geometry.leg_height_m = {_show(g.leg_height_m)}")
    if g.bars:
        gap = (g.width_m - g.bars * g.bar_diameter_m) / (g.bars + 1)
        if not gap > 0:
            return (f"geometry.bars = {g.bars} of geometry.bar_diameter_m = {_show(g.bar_diameter_m)}: "
                    f"do not fit across geometry.width_m = {_show(g.width_m)}")
        # the mix must pass between the bars: two particles across each clear gap (20.5 mm
        # for the standard's 3 bars, 29.5 mm for 2); a bar is at least one particle wide
        if not dx <= 0.5 * gap * (1 + 1e-9):
            return (f"spacing_m = {_show(dx)}: too coarse for the bars (clear gap {_num(gap)} m between "
                    f"geometry.bars = {g.bars} of {_show(g.bar_diameter_m)} m across "
                    f"{_show(g.width_m)} m; at most half the gap, {_num(0.5 * gap)} m)")
    if g.gate_lift_time_s > 0 and not g.gate_lift_height_m >= 2 * dx:
        return (f"geometry.gate_lift_height_m = {_show(g.gate_lift_height_m)}: must be at least two "
                f"spacings, {_show(2 * dx)} m")
    return None


def _lbox_geometry() -> list[Param]:
    """The geometry keys of the L-box cases (EN 12350-10)."""
    return [_length("leg_length_m", 0.1, "length of the vertical leg along the trough (x)"),
            _length("width_m", 0.2, "width of the leg and the trough (y)"),
            _length("leg_height_m", 0.6, "height of the vertical leg, filled full with the mix"),
            _length("trough_length_m", 0.7, "length of the horizontal trough from the gate"),
            _length("trough_height_m", 0.15, "height of the trough's walls (open on top)"),
            Param("geometry.bars", int, 3, "",
                  "smooth vertical bars just downstream of the gate (3: 41 mm gaps; 2: 59 mm; 0: none)",
                  choices=(0, 2, 3)),
            _length("bar_diameter_m", 0.012, "diameter of the bars"),
            Param("geometry.gate_lift_time_s", float, 1.0, "s",
                  "time to lift the gate (a quick manual lift); 0 removes it at once", min=0.0),
            _length("gate_lift_height_m", 0.15, "how far the gate is lifted (the trough's height)")]


#: the L-box's body-force factor once the gate has stopped (with the strain rate from the
#: prediction), the J-ring's, with the general 10 ms as its longest step. It was 0.08
#: (2.3 ms at the paper's 6.15 mm) from 2026-12-20, when each step's projection left a
#: velocity noise of about 4 mm/s per 10 ms of step (lbox-mix1 at 20 mm) and H1, then the
#: mean of the columns, wandered. Since the free-surface rows that keep their pressure
#: (2026-12-23) and H1 and H2 by the median of the columns (2026-12-25) both mixes rest
#: with 0.35 at 6.15 mm: by the same rest test, PL 0.757 against 0.769 (Mix 1) and 0.801
#: against 0.805 (Mix 2), H1 and H2 1.5 to 2.9% lower, t200 and t400 the same to 0.4%, in
#: 1,384 s against 4,208 s and 1,784 s against 4,781 s on 2 ranks; the volume gauge
#: drifts twice as far (-11% and -10% against -4.7%) (docs/slump-notes.md, "The L-box's
#: step")
LBOX_BODY_FORCE_DT_AFTER_LIFT = 0.35


def _lbox_mix(name: str):
    from .mixes import seed_mix

    mix = seed_mix(name)
    register_case(
        f"lbox-{name}",
        f"L-box (EN 12350-10) of the seed's {name.replace('mix', 'Mix ')}, gate lifted, 3 bars "
        f"({_mix_summary(mix)}); t200, t400, H1, H2, PL = H2/H1",
        _lbox_geometry(),
        {**mix_changes(mix),
         # the slump's resolution (its 23,581 particles in 5.50 L): 51,000 in the 12 L leg;
         # 40 s, for the run stops itself at rest (at 12 to 17 s from 6.15 to 15 mm, 2026-12-25)
         "spacing_m": 0.00615, "end_time_s": 40.0, "solver.body_force_dt": SLUMP_BODY_FORCE_DT,
         "solver.body_force_dt_after_lift": LBOX_BODY_FORCE_DT_AFTER_LIFT,
         "walls.keep_mix_out": MIX_KEEP_MIX_OUT},
        check=_check_lbox,
        fibre_room=_geometry_room("leg_length_m", "width_m", "leg_height_m"),
    )


_lbox_mix("mix1")
_lbox_mix("mix2")
