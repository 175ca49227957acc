"""The MAVLink parameter table: names, defaults, validation, persistence.

Every controller gain and wind setting is a field of a core dataclass
(:class:`~tedhr_fmu.params.FCGains`, :class:`~tedhr_fmu.params.HCGains`,
:class:`~tedhr_fmu.params.WindParams`); the table maps a MAVLink name (at most 16
characters) to that field, and a new value is validated by building the core dataclass
with it -- so the core's :class:`~tedhr_fmu.params.ParameterError` decides, with the core's
ranges. Bridge-only parameters (PX4 names where PX4 has one) are checked against the
ranges below, also raising ParameterError.

Types on the wire, as PX4: choices, switches and seeds are MAV_PARAM_TYPE_INT32, the rest
MAV_PARAM_TYPE_REAL32. Integers travel byte-wise in PARAM_VALUE/PARAM_SET's float field
(the int32's four bytes reinterpreted as a float32, MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE;
:func:`encode_value`/:func:`decode_value`), so QGroundControl, MAVSDK's get/set_param_int
and MAVProxy read them exactly. A PARAM_SET of an integer parameter sent as REAL32 (a
C-cast client) is accepted when the value is a whole number.

A set is atomic (:meth:`ParamStore.set`): the value is validated (bridge ranges here, the
core dataclass for core fields), then handed to ``apply(groups, trial_values)`` -- the bridge
re-configures the controller / wind with it -- and only when that succeeds is it stored and
persisted. Anything ``apply`` raises refuses the value and leaves everything as it was.

Persistence: ``--params FILE`` (``.json`` or ``.toml``) holds ``{NAME: value}`` of the
values that differ from the defaults; it is read at start-up (unknown names or bad values
are an error) and rewritten after accepted PARAM_SETs by a writer thread (off the control
loop; a burst of sets is coalesced into one write). Each write goes to a temporary file in
the target's folder, fsync, rename (at most one write per WRITE_INTERVAL = 0.2 s): a crash leaves the old or the new file, never half of
one. A symlinked FILE is written through (its target is replaced); the file keeps its mode,
or gets 0666 minus the umask when new.
"""

from __future__ import annotations

import json
import math
import os
import stat
import tempfile
import threading
import time
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Callable

from tedhr_fmu.orchestrator.host.wire import (CONTROLLERS, PARAM_TYPE_INT32, PARAM_TYPE_REAL32,  # noqa: F401
                                              SCENARIOS, decode_value, encode_value)
from tedhr_fmu.params import FCGains, HCGains, ParameterError, VehicleParams, WindParams
from tedhr_fmu.tomlfiles import read_text

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: tomli, the package tomllib was made from (a dependency there)
    import tomli as tomllib

WRITE_INTERVAL = 0.2
"""[s] shortest time between two writes of the parameter file (later sets are coalesced)."""

@dataclass(frozen=True)
class ParamDef:
    name: str
    group: str          # 'fc', 'hc', 'wind', 'vehicle', 'ctrl', 'bridge'
    field: str          # field of the core dataclass (fc/hc/wind) or bridge key
    default: float
    lo: float = -math.inf
    hi: float = math.inf
    integer: bool = False
    doc: str = ""
    refused: tuple[tuple[float, str], ...] = ()  # values within the range that are refused: (value, why)

    @property
    def mav_type(self) -> int:
        """MAV_PARAM_TYPE on the wire: INT32 for whole-number parameters, else REAL32."""
        return PARAM_TYPE_INT32 if self.integer else PARAM_TYPE_REAL32


def _core_defs(fc: FCGains, hc: HCGains, v: VehicleParams) -> list[ParamDef]:
    """The core-backed parameters; their defaults are the values of ``fc``, ``hc`` and ``v``."""
    defs = []
    for f in fields(FCGains):
        defs.append(ParamDef(f"FC_{f.name.upper()}", "fc", f.name, float(getattr(fc, f.name)),
                             doc=f"FC LQR weight {f.name}"))
    for f in fields(HCGains):
        if f.name == "rate_feedforward":  # chosen by TEDHR_CTRL (hc / hcplus)
            continue
        defs.append(ParamDef(f"HC_{f.name.upper()}", "hc", f.name, float(getattr(hc, f.name)),
                             doc=f"HC gain {f.name}"))
    w = WindParams()
    for name, fld, doc in (("WIND_W20", "w20", "wind speed at 20 ft [m/s]"),
                           ("WIND_Z0_FT", "z0_ft", "surface roughness [ft]"),
                           ("WIND_DIR_DEG", "direction_deg", "mean wind heading from ENU x, ccw [deg]"),
                           ("WIND_TURB", "turbulence", "Dryden turbulence on (1) / off (0)"),
                           ("WIND_HMIN_FT", "h_min_ft", "Dryden altitude floor [ft]"),
                           ("WIND_VMIN", "airspeed_min", "Dryden airspeed floor [m/s]"),
                           ("WIND_GUST_T0", "gust_start", "gust start [s]"),
                           ("WIND_GUST_LEN", "gust_length", "gust rise time [s]"),
                           ("WIND_SEED", "seed", "turbulence seed")):
        integer = fld in ("turbulence", "seed")
        hi = 1.0 if fld == "turbulence" else (2.0 ** 24 if fld == "seed" else math.inf)
        defs.append(ParamDef(name, "wind", fld, float(getattr(w, fld)), 0.0 if integer else -math.inf, hi,
                             integer, doc))
    for name, fld, lo, hi, integer, doc in (
            ("TEDHR_ROT_AZ", "rotor_azimuth_offset", -math.pi, math.pi, False,
             "azimuth of rotor 1 from body x [rad] (0 Hexa +, pi/6 Hexa X); applies at the next start"),
            ("TEDHR_ROT1_DIR", "rotor1_spin", -1.0, 1.0, True,
             "rotor 1 spin: 1 counter-clockwise, -1 clockwise; applies at the next start")):
        defs.append(ParamDef(name, "vehicle", fld, float(getattr(v, fld)), lo, hi, integer, doc))
    for i, axis in enumerate("ENU"):
        defs.append(ParamDef(f"WIND_GUST_{axis}", "wind", f"gust_amplitude[{i}]", float(w.gust_amplitude[i]),
                             doc=f"gust amplitude, ENU {axis} [m/s]"))
    return defs


BRIDGE_DEFS = [
    ParamDef("TEDHR_CTRL", "ctrl", "controller", 1.0, 0, 2, True, "controller: 0 fc, 1 hc, 2 hcplus"),
    ParamDef("TEDHR_SCENARIO", "bridge", "scenario", 0.0, 0, 2, True,
             "hil reference scenario: 0 steps, 1 ramps, 2 level"),
    ParamDef("MIS_TAKEOFF_ALT", "bridge", "takeoff_alt", 1.0, 0.2, 50.0, doc="default take-off altitude [m]"),
    ParamDef("RTL_RETURN_ALT", "bridge", "rtl_alt", 1.0, 0.0, 150.0,
             doc="RTL: climb to this height above home first (at most GF_MAX_VER_DIST) [m]"),
    ParamDef("MPC_XY_VEL_MAX", "bridge", "v_xy", 2.0, 0.1, 10.0, doc="horizontal speed bound [m/s]"),
    ParamDef("MPC_XY_CRUISE", "bridge", "v_cruise", 2.0, 0.1, 10.0,
             doc="horizontal speed of take-off, goto, mission and RTL legs (at most MPC_XY_VEL_MAX) [m/s]"),
    ParamDef("MPC_Z_VEL_MAX", "bridge", "v_z", 1.0, 0.1, 5.0, doc="vertical speed bound [m/s]"),
    ParamDef("MPC_ACC_HOR", "bridge", "a_max", 2.0, 0.1, 10.0, doc="acceleration bound [m/s^2]"),
    ParamDef("MPC_LAND_SPEED", "bridge", "land_speed", 0.7, 0.1, 3.0, doc="landing descent speed [m/s]"),
    ParamDef("TEDHR_TILT_MAX", "bridge", "tilt_max_deg", 20.0, 0.0, 30.0, doc="attitude set-point roll/pitch bound [deg]"),
    ParamDef("GF_MAX_HOR_DIST", "bridge", "max_hor", 100.0, 1.0, 10000.0, doc="set-point radius from home [m]"),
    ParamDef("GF_MAX_VER_DIST", "bridge", "max_ver", 50.0, 1.0, 1000.0, doc="set-point altitude above home [m]"),
    ParamDef("GF_ACTION", "bridge", "fence_action", 2.0, 0, 5, True,
             "geofence breach: 0 none, 1 warning, 2 hold, 3 return, 4 terminate, 5 land (PX4)"),
    ParamDef("GF_PREDICT", "bridge", "fence_predict", 1.0, 0, 1, True,
             "geofence breach on the predicted stopping point (1) or the position only (0)"),
    ParamDef("RTL_TYPE", "bridge", "rtl_type", 0.0, 0, 3, True,
             "return to: 0 nearest of home and rally points, 1 nearest rally point or mission landing "
             "(home if none), 3 nearest of home, rally points and mission landing; 2 (mission path) refused",
             refused=((2.0, "the mission-path return (PX4's RTL_TYPE 2) is not flown by this vehicle; "
                            "use 0, 1 or 3"),)),
    ParamDef("COM_DL_LOSS_T", "bridge", "link_timeout", 10.0, 0.1, 300.0,
             doc="GCS link loss timeout [s, wall clock]"),
    ParamDef("COM_OF_LOSS_T", "bridge", "offboard_timeout", 1.0, 0.1, 60.0,
             doc="offboard set-point loss timeout [s, wall clock]"),
    ParamDef("TEDHR_FS_HOLD", "bridge", "failsafe_hold", 5.0, 0.0, 600.0,
             doc="failsafe: hold this long [s, sim time] before landing"),
    ParamDef("COM_DISARM_LAND", "bridge", "disarm_land", 1.0, 0.0, 20.0, doc="auto-disarm after landing [s]"),
]


class ParamStore:
    """Values by name, with core-backed validation and optional persistence.

    ``apply(changed_groups, trial_values)`` is called before a changed value is stored and may
    raise to refuse it; ``on_change(changed_groups)`` after it is stored (and after loading the file).
    ``fc``, ``hc`` and ``vehicle`` give the defaults of the core-backed parameters (a profile's
    values; the core's defaults when not given).
    """

    def __init__(self, path: str | os.PathLike | None = None, overrides: dict[str, float] | None = None,
                 on_change: Callable[[set[str]], None] | None = None,
                 apply: Callable[[set[str], dict[str, float]], None] | None = None, fc: FCGains | None = None,
                 hc: HCGains | None = None, vehicle: VehicleParams | None = None) -> None:
        self.defs = _core_defs(fc or FCGains(), hc or HCGains(), vehicle or VehicleParams()) + BRIDGE_DEFS
        self.by_name = {d.name: d for d in self.defs}
        for d in self.defs:
            assert len(d.name) <= 16, d.name
        self.index = {d.name: i for i, d in enumerate(self.defs)}
        self.values: dict[str, float] = {d.name: d.default for d in self.defs}
        self.path = Path(path) if path else None
        self.on_change = on_change
        self.apply = apply
        self.save_error: str | None = None  # the last failed background write, for the bridge to report
        self._cond = threading.Condition()
        self._wanted = self._written = 0     # persist generations: requested, done
        self.writes = 0                      # files written by the writer thread
        self._writer: threading.Thread | None = None
        self._closing = False
        self._umask = _current_umask()
        if self.path is not None and self.path.exists():
            self._load()
        for name, value in (overrides or {}).items():
            self.set(name, value, persist=False)

    # -- core objects built from the table --
    def fc_gains(self, values: dict[str, float] | None = None) -> FCGains:
        v = values or self.values
        return FCGains(**{d.field: v[d.name] for d in self.defs if d.group == "fc"})

    def hc_gains(self, values: dict[str, float] | None = None) -> HCGains:
        v = values or self.values
        return HCGains(**{d.field: v[d.name] for d in self.defs if d.group == "hc"})

    def wind(self, values: dict[str, float] | None = None, altitude_home: float = 0.0) -> WindParams:
        v = values or self.values
        kw: dict[str, Any] = {}
        gust = [0.0, 0.0, 0.0]
        for d in self.defs:
            if d.group != "wind":
                continue
            if d.field.startswith("gust_amplitude["):
                gust[int(d.field[-2])] = v[d.name]
            elif d.field == "turbulence":
                kw[d.field] = bool(v[d.name])
            elif d.field == "seed":
                kw[d.field] = int(v[d.name])
            else:
                kw[d.field] = v[d.name]
        return WindParams(gust_amplitude=tuple(gust), altitude_home=altitude_home, **kw)

    def vehicle(self, base: VehicleParams, values: dict[str, float] | None = None) -> VehicleParams:
        """``base`` with the table's vehicle fields (the rotor layout and spin)."""
        v = values or self.values
        return base.replace(**{d.field: int(v[d.name]) if d.integer else v[d.name]
                               for d in self.defs if d.group == "vehicle"})

    def controller(self, values: dict[str, float] | None = None) -> str:
        return CONTROLLERS[int((values or self.values)["TEDHR_CTRL"])]

    def scenario(self) -> str:
        return SCENARIOS[int(self.values["TEDHR_SCENARIO"])]

    def __getitem__(self, name: str) -> float:
        return self.values[name]

    # -- validation and set --
    def validate(self, name: str, value: Any) -> float:
        """The accepted float value, or ParameterError naming the parameter and the range."""
        d = self.by_name.get(name)
        if d is None:
            raise ParameterError(f"unknown parameter {name!r}")
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise ParameterError(f"{name} = {value!r} is not a number") from None
        if not math.isfinite(v):
            raise ParameterError(f"{name} = {v!r} is not finite")
        if d.integer and not v.is_integer():
            raise ParameterError(f"{name} = {v!r}; allowed a whole number in [{d.lo:g}, {d.hi:g}]")
        if not (d.lo <= v <= d.hi):
            raise ParameterError(f"{name} = {v!r} is out of range; allowed [{d.lo:g}, {d.hi:g}]")
        why = dict(d.refused).get(v)
        if why is not None:
            raise ParameterError(f"{name} = {v:g}: {why}")
        trial = dict(self.values)
        trial[name] = v
        try:  # the core decides for its own fields
            if d.group == "fc":
                self.fc_gains(trial)
            elif d.group == "hc":
                self.hc_gains(trial)
            elif d.group == "wind":
                self.wind(trial)
            elif d.group == "vehicle":
                self.vehicle(VehicleParams(), trial)
        except ParameterError as e:
            raise ParameterError(f"{name}: {e}") from None
        return v

    def set(self, name: str, value: Any, persist: bool = True) -> float:
        """Validate, apply (``apply`` hook), then store and persist; ParameterError refuses it
        and leaves the stored value, the file and the applied configuration unchanged."""
        v = self.validate(name, value)
        if self.values[name] == v:
            return v
        groups = {self.by_name[name].group}
        trial = dict(self.values)
        trial[name] = v
        if self.apply is not None:
            try:
                self.apply(groups, trial)
            except ParameterError:
                raise
            except Exception as e:  # noqa: BLE001 - whatever the re-configuration raised refuses the value
                raise ParameterError(f"{name} = {v:g} could not be applied: {e}") from None
        self.values[name] = v
        if persist and self.path is not None:
            self.persist()
        if self.on_change is not None:
            self.on_change(groups)
        return v

    def wire_value(self, name: str) -> float:
        """PARAM_VALUE.param_value of ``name`` (integers byte-wise)."""
        return encode_value(self.values[name], self.by_name[name].mav_type)

    # -- persistence --
    def _load(self) -> None:
        # a regular file of at most 1 MiB (not /dev/zero behind a symlink), UTF-8
        text = read_text(self.path, "parameter", ParameterError)
        kind = "TOML" if self.path.suffix.lower() == ".toml" else "JSON"
        try:
            if kind == "TOML":
                data = tomllib.loads(text)
            else:
                data = json.loads(text) if text.strip() else {}
        except (ValueError, tomllib.TOMLDecodeError) as e:  # JSONDecodeError is a ValueError; both name the line
            raise ParameterError(f"{self.path}: not a valid {kind} file ({e}); fix or delete it") from None
        except RecursionError:
            raise ParameterError(f"{self.path}: not a valid {kind} file (nested too deeply); it holds "
                                 "NAME = value pairs only") from None
        if not isinstance(data, dict):
            raise ParameterError(f"{self.path}: expected a table of NAME = value")
        for name, value in data.items():
            if name not in self.by_name:
                raise ParameterError(f"{self.path}: unknown parameter {name!r}")
            # as PARAM_SET carries them: a number; true/false or "0.05" is a typing error, not a value
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ParameterError(f"{self.path}: {name} = {value!r} is {type(value).__name__}, not a number; "
                                     "write the number itself")
            try:
                self.values[name] = self.validate(name, value)
            except ParameterError as e:  # e.g. a file written before the bounds existed
                raise ParameterError(f"{self.path}: {e}; fix or remove the value") from None

    def _text(self, values: dict[str, float]) -> str:
        data: dict[str, float | int] = {d.name: (int(values[d.name]) if d.integer else values[d.name])
                                        for d in self.defs if values[d.name] != d.default}
        if self.path.suffix.lower() == ".toml":
            return "".join(f"{k} = {v!r}\n" for k, v in data.items())
        return json.dumps(data, indent=1, sort_keys=True) + "\n"

    def save(self) -> None:
        """Write the file now, in the calling thread (atomic, through a symlink, umask honoured)."""
        self._write(self._text(dict(self.values)))

    def _write(self, text: str) -> None:
        target = Path(os.path.realpath(self.path))  # write through a symlink: replace its target
        target.parent.mkdir(parents=True, exist_ok=True)
        try:
            mode = stat.S_IMODE(os.stat(target).st_mode)  # an existing file keeps its mode
        except FileNotFoundError:
            mode = 0o666 & ~self._umask                    # a new one: what open() would give
        fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
        try:
            with os.fdopen(fd, "w") as f:
                f.write(text)
                f.flush()
                os.fsync(f.fileno())
            os.chmod(tmp, mode)  # mkstemp makes it 0600
            os.replace(tmp, target)
        except BaseException:
            try:
                os.unlink(tmp)
            except OSError:
                pass
            raise

    def persist(self) -> None:
        """Ask the writer thread to write the current values (coalesced, never blocks the caller)."""
        with self._cond:
            idle = self._written >= self._wanted
            self._wanted += 1
            if self._writer is None:
                self._writer = threading.Thread(target=self._writer_loop, name="tedhr-params-writer", daemon=True)
                self._writer.start()
            if idle:  # a writer with a write pending sleeps out its interval: a flood does not wake it
                self._cond.notify_all()

    def _writer_loop(self) -> None:
        last = -math.inf
        while True:
            with self._cond:
                while self._written >= self._wanted and not self._closing:
                    self._cond.wait()
                if self._written >= self._wanted and self._closing:
                    return
                # at most one write per WRITE_INTERVAL: a flood of sets becomes a few writes (and
                # this thread does not compete with the control loop for the interpreter)
                wait = last + WRITE_INTERVAL - time.monotonic()
                if wait > 0 and not self._closing:
                    self._cond.wait(wait)
                    continue
                gen = self._wanted
                values = dict(self.values)
            last = time.monotonic()
            try:
                self._write(self._text(values))
                self.writes += 1
                err = None
            except OSError as e:
                err = f"cannot write {self.path}: {e.strerror or e}"
            with self._cond:
                self._written = gen
                self.save_error = err if err is not None else self.save_error
                self._cond.notify_all()

    def flush(self, timeout: float = 10.0) -> bool:
        """Wait until every requested write is on disk; False on time-out."""
        with self._cond:
            return self._cond.wait_for(lambda: self._written >= self._wanted, timeout)

    def close(self, timeout: float = 10.0) -> None:
        """Flush pending writes and stop the writer thread."""
        with self._cond:
            self._closing = True
            self._cond.notify_all()
        if self._writer is not None:
            self._writer.join(timeout)


def _current_umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


__all__ = ["ParamStore", "ParamDef", "CONTROLLERS", "SCENARIOS", "BRIDGE_DEFS", "encode_value", "decode_value",
           "PARAM_TYPE_REAL32", "PARAM_TYPE_INT32"]
