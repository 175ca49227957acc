"""The grammar of a parameter sweep: ``--param KEY=SPEC``, several of them a grid.

KEY is either a field of a scenario section, ``<section>.<field>`` (``wind.w20``,
``timing.delay``, ``vehicle.mass``, ``vehicle.drag_law``, ``fc.q_att``, ``hc.k_att``, one
component of a vector ``wind.gust_amplitude[2]``), which sets that field on plant and
controller alike, or one of the derived keys of :data:`DERIVED`:

- ``wind.gust_scale``    k: the scenario's gust amplitude vector times k (scenario B: k [2, 2, 1] m/s);
- ``sensors.noise_scale`` k: every noise standard deviation times k (variances times k^2);
- ``mismatch.mass``      k: the plant's mass is k times the mass the controller's model holds;
- ``mismatch.inertia``   k: the plant's inertia is k times the model's (every component).

The controllers are built from the vehicle of the scenario (their model); a mismatch key
changes only the plant, so k = 1 is no mismatch and k = 1.2 a plant 20 % heavier (or with
20 % more inertia) than the controller believes.

SPEC is one of
- ``lo:hi:n``        n values spaced linearly from lo to hi, both included (n = 1: lo alone);
- ``log:lo:hi:n``    n values spaced geometrically from lo to hi (0 < lo, hi);
- ``a,b,c``          a list: numbers, ``true``/``false`` or words (``vehicle.drag_law=paper,quadratic``);
  a single value is a list of one.

Every value is checked against the parameter's bounds (:data:`tedhr_fmu.params.BOUNDS`) by
applying it to the base scenario, so ``wind.w20=ten`` or ``wind.w20=0:40:5`` is refused with
the key, the value and the allowed values; a derived key has its own bound (:data:`DERIVED`)
and the parameters it changes are checked as well.
"""

from __future__ import annotations

import itertools
import math
import re
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np

from .params import Bound, ParameterError, VehicleParams, _Params, validate_parameter_change
from .scenarios import Scenario

MAX_POINTS = 200
"""Most values of one axis (a range's n)."""

MAX_CELLS = 10_000
"""Most cells of a grid: each cell is a configuration of the store, each flown ``runs`` times."""

DERIVED: dict[str, Bound] = {
    "wind.gust_scale": Bound(0.0, 100.0, "a factor >= 0 on the scenario's gust amplitude vector (the gust "
                             "itself stays within +-30 m/s)"),
    "sensors.noise_scale": Bound(0.0, 1000.0, "a factor >= 0 on every noise standard deviation (the variances "
                                 "stay within their bounds)"),
    "mismatch.mass": Bound(0.0, 10.0, "the plant's mass over the controller model's, positive", lo_open=True),
    "mismatch.inertia": Bound(0.0, 10.0, "the plant's inertia over the controller model's, positive",
                              lo_open=True),
}
"""The derived keys and their accepted factors."""

_SECTIONS = tuple(f.name for f in fields(Scenario) if f.name not in ("name", "description"))
_NUMBER = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$")
_INTEGER = re.compile(r"^[+-]?\d+$")


class SweepError(ValueError):
    """A sweep spec cannot be used; the message names the key, the value and what is allowed."""


@dataclass(frozen=True)
class Axis:
    """One swept key and its values, in the order given."""

    key: str
    values: tuple[Any, ...]

    def to_dict(self) -> dict[str, Any]:
        return {"key": self.key, "values": list(self.values)}


def _token(text: str) -> Any:
    """A list item as a value: an integer, a number, a boolean, else the word itself (the bounds
    check then says whether the key takes words)."""
    t = text.strip()
    if _INTEGER.match(t):
        return int(t)
    if _NUMBER.match(t):
        return float(t)
    if t.lower() in ("true", "false"):
        return t.lower() == "true"
    return t


def _clean(x: float) -> float:
    """A grid value without the last-bit noise of the arithmetic (0.30000000000000004 -> 0.3)."""
    return float(f"{x:.12g}")


def _range_number(key: str, spec: str, text: str, what: str) -> float:
    if not _NUMBER.match(text.strip()):
        raise SweepError(f"--param {key}={spec}: {what} {text!r} is not a number; write lo:hi:n, log:lo:hi:n "
                         "or a comma list (see docs/sweeps.md)")
    return float(text)


def _count(key: str, spec: str, text: str) -> int:
    if not _INTEGER.match(text.strip()) or not 1 <= int(text) <= MAX_POINTS:
        raise SweepError(f"--param {key}={spec}: the number of values n = {text!r}; allowed an integer in "
                         f"[1, {MAX_POINTS}]")
    return int(text)


def parse_values(key: str, spec: str) -> tuple[Any, ...]:
    """The values of SPEC (grammar above), not yet checked against the key's bounds."""
    s = spec.strip()
    if not s:
        raise SweepError(f"--param {key}=: no values; write lo:hi:n, log:lo:hi:n or a comma list")
    if ":" in s:
        parts = s.split(":")
        log = parts[0].strip().lower() == "log"
        if log:
            parts = parts[1:]
        if len(parts) != 3:
            raise SweepError(f"--param {key}={spec}: a range is lo:hi:n or log:lo:hi:n (three fields after "
                             f"'log'), got {len(parts)}")
        lo = _range_number(key, spec, parts[0], "lo")
        hi = _range_number(key, spec, parts[1], "hi")
        n = _count(key, spec, parts[2])
        if log:
            if lo <= 0 or hi <= 0:
                raise SweepError(f"--param {key}={spec}: a log range needs lo > 0 and hi > 0")
            vals = np.geomspace(lo, hi, n) if n > 1 else np.array([lo])
        else:
            vals = np.linspace(lo, hi, n) if n > 1 else np.array([lo])
        out: tuple[Any, ...] = tuple(_clean(float(v)) for v in vals)
    else:
        items = s.split(",")
        if any(not i.strip() for i in items):
            raise SweepError(f"--param {key}={spec}: an empty item in the list")
        out = tuple(_token(i) for i in items)
    for v in out:
        if isinstance(v, float) and not math.isfinite(v):
            raise SweepError(f"--param {key}={spec}: {v} is not a finite number")
    if len(set(map(repr, out))) != len(out):
        raise SweepError(f"--param {key}={spec}: a value appears twice")
    return out


def parse_param(text: str) -> Axis:
    """``KEY=SPEC`` as an :class:`Axis` (key checked, values parsed; bounds by :func:`check_axes`)."""
    key, sep, spec = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise SweepError(f"--param {text!r}: write KEY=SPEC, e.g. wind.w20=0:20:11 (see docs/sweeps.md)")
    check_key(key)
    return Axis(key, parse_values(key, spec))


def known_keys() -> str:
    return (f"<section>.<field> with section one of {', '.join(_SECTIONS)}, or a derived key "
            f"({', '.join(DERIVED)})")


def check_key(key: str) -> None:
    """Refuse a key that names no scenario parameter and no derived key."""
    if key in DERIVED:
        return
    section, dot, name = key.partition(".")
    if not dot or section not in _SECTIONS:
        raise SweepError(f"--param {key}: unknown key; allowed {known_keys()}")
    params = getattr(Scenario(), section)
    field_name = name.partition("[")[0]
    names = sorted(f.name for f in fields(params))
    if field_name not in names:
        raise SweepError(f"--param {key}: {section} has no parameter {field_name!r}; known: {', '.join(names)}")
    if "[" not in name and isinstance(getattr(params, field_name), tuple):
        extra = " or its scale wind.gust_scale" if key == "wind.gust_amplitude" else ""
        extra = " or the noise scale sensors.noise_scale" if section == "sensors" else extra
        raise SweepError(f"--param {key}: a vector; sweep one component ({key}[0]){extra}")


def _apply_field(sc: Scenario, key: str, value: Any) -> Scenario:
    section, _, name = key.partition(".")
    params: _Params = getattr(sc, section)
    return replace(sc, **{section: validate_parameter_change(params, name, value)})


def _scaled(sc: Scenario, key: str, k: float, model: VehicleParams) -> tuple[Scenario, VehicleParams]:
    if key == "wind.gust_scale":
        gust = tuple(k * g for g in sc.wind.gust_amplitude)
        return replace(sc, wind=sc.wind.replace(gust_amplitude=gust)), model
    if key == "sensors.noise_scale":
        s = sc.sensors
        k2 = k * k
        return replace(sc, sensors=s.replace(var_p=tuple(k2 * v for v in s.var_p),
                                             var_euler_deg=tuple(k2 * v for v in s.var_euler_deg),
                                             var_v=tuple(k2 * v for v in s.var_v),
                                             var_omega_deg=tuple(k2 * v for v in s.var_omega_deg))), model
    if key == "mismatch.mass":
        return replace(sc, vehicle=sc.vehicle.replace(mass=k * model.mass)), model
    if key == "mismatch.inertia":
        return replace(sc, vehicle=sc.vehicle.replace(inertia=tuple(k * j for j in model.inertia))), model
    raise SweepError(f"--param {key}: unknown derived key; allowed {', '.join(DERIVED)}")


def _order(key: str) -> int:
    """Fields first, then the scales, mismatch last: a mismatch scales the model's (swept) values."""
    return 2 if key.startswith("mismatch.") else (1 if key in DERIVED else 0)


def cell(base: Scenario, assignment: dict[str, Any]) -> tuple[Scenario, VehicleParams | None]:
    """The plant scenario of one grid cell and the controller's model vehicle (None: the plant's own).

    Raises :class:`SweepError` naming the key and the value when a value is out of its bounds."""
    sc = base
    for key in sorted(assignment, key=_order):
        value = assignment[key]
        try:
            if key in DERIVED:
                b = DERIVED[key]
                if isinstance(value, bool) or not isinstance(value, (int, float)) or not b.contains(float(value)):
                    raise ParameterError(f"{key} = {value!r} is not allowed; allowed a number in {b.text()}: {b.why}")
                sc, _ = _scaled(sc, key, float(value), _model_of(sc, base, assignment))
            else:
                sc = _apply_field(sc, key, value)
        except ParameterError as exc:
            raise SweepError(_message(key, str(exc))) from None
    mismatch = any(k.startswith("mismatch.") for k in assignment)
    return sc, (_model_of(sc, base, assignment) if mismatch else None)


def _message(key: str, text: str) -> str:
    """``--param wind.w20 = 'ten' is a string; ...``: the bound's message with the full key; a
    message about another parameter (the plant mass of a mismatch) keeps its own name after the key."""
    field = key.partition(".")[2]
    if text.startswith(key + " "):
        return f"--param {text}"
    if key not in DERIVED and text.startswith(field + " "):
        return f"--param {key}{text[len(field):]}"
    return f"--param {key}: {text}"


def _model_of(sc: Scenario, base: Scenario, assignment: dict[str, Any]) -> VehicleParams:
    """The controller's model: the base vehicle with the swept vehicle.* fields (never a mismatch)."""
    model = base.vehicle
    for key, value in assignment.items():
        if key.startswith("vehicle."):
            model = validate_parameter_change(model, key.partition(".")[2], value)
    return model


def grid(axes: list[Axis]) -> list[dict[str, Any]]:
    """Every cell of the grid, the last axis varying fastest."""
    return [dict(zip([a.key for a in axes], combo)) for combo in itertools.product(*[a.values for a in axes])]


def check_axes(axes: list[Axis], base: Scenario) -> list[Axis]:
    """Refuse a repeated key, a grid too large, or any value out of bounds (each applied to ``base``);
    returns the axes with each value as the scenario holds it (``5`` for a speed is 5.0), so that
    ``5`` and ``5.0`` are one spec."""
    keys = [a.key for a in axes]
    if not axes:
        raise SweepError("no --param given; e.g. --param wind.w20=0:20:11 (or choose a --study)")
    if len(set(keys)) != len(keys):
        raise SweepError(f"--param names {sorted(k for k in set(keys) if keys.count(k) > 1)} more than once")
    n = math.prod(len(a.values) for a in axes)
    if n > MAX_CELLS:
        raise SweepError(f"the grid has {n} cells; allowed at most {MAX_CELLS}: use fewer values")
    out = []
    for a in axes:
        applied = [cell(base, {a.key: v})[0] for v in a.values]  # refuses a value out of bounds
        values = tuple(float(v) if a.key in DERIVED else base_value(sc, a.key) for v, sc in zip(a.values, applied))
        if len(set(map(repr, values))) != len(values):
            raise SweepError(f"--param {a.key}: two values are the same number ({', '.join(map(repr, a.values))})")
        out.append(Axis(a.key, values))
    for c in grid(out):  # combinations too (a mismatch on a swept mass must stay within the mass bound)
        cell(base, c)
    return out


def base_value(sc: Scenario, key: str) -> Any:
    """The value of ``key`` in a scenario as it is: the field's value, 1 for a factor."""
    if key in DERIVED:
        return 1.0
    section, _, name = key.partition(".")
    field_name, _, index = name.partition("[")
    value = getattr(getattr(sc, section), field_name)
    return value[int(index.rstrip("]"))] if index else value


def format_value(v: Any) -> str:
    """A value as written in a name: short when that is exact (10, 0.5), else every digit."""
    if isinstance(v, float):
        return f"{v:g}" if float(f"{v:g}") == v else repr(v)
    return str(v)


def cell_label(assignment: dict[str, Any]) -> str:
    """``wind.w20=10,wind.gust_scale=1``: a cell's part of its configuration name."""
    return ",".join(f"{k}={format_value(v)}" for k, v in assignment.items())


__all__ = ["Axis", "SweepError", "DERIVED", "MAX_POINTS", "MAX_CELLS", "parse_param", "parse_values", "check_key",
           "check_axes", "cell", "grid", "base_value", "cell_label", "format_value", "known_keys"]
