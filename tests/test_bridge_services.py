"""The bridge's services have narrow interfaces (issue 25).

- No module of mavlink_bridge/ imports ``bridge.py`` (not under TYPE_CHECKING, not inside a
  function) except the entry points: the services receive their parts, the bridge builds them.
- A service built on its own, without a Bridge, from the parts it declares (an
  :class:`~tedhr_fmu.mavlink_bridge.outbox.Outbox`, a parameter store, a clock, ...), answers real
  MAVLink messages: each request is packed by a ground station's pymavlink and decoded as the
  vehicle receives it; each answer is packed as the vehicle sends it and decoded by the ground
  station. The only stand-in is the socket: :class:`WireLink` carries the bytes.
"""

from __future__ import annotations

import ast
import math
import subprocess
import sys
from pathlib import Path

import pytest

from tedhr_fmu.mavlink_bridge import flight as fl
from tedhr_fmu.mavlink_bridge.command_service import CommandService
from tedhr_fmu.mavlink_bridge.link import mavlink as M
from tedhr_fmu.mavlink_bridge.outbox import Outbox
from tedhr_fmu.mavlink_bridge.param_service import PARAMS_PER_CALL, ParamService
from tedhr_fmu.mavlink_bridge.parameters import PARAM_TYPE_INT32, PARAM_TYPE_REAL32, ParamStore, decode_value, \
    encode_value
from tedhr_fmu.mavlink_bridge.ports import LoopStats, Setup, VehicleState
from tedhr_fmu.mavlink_bridge.telemetry_service import Telemetry
from tedhr_fmu.mavlink_bridge.timesync_service import Timesync
from tedhr_fmu.orchestrator.host.frames import Home

pytestmark = pytest.mark.timeout(120)

BRIDGE_DIR = Path(__file__).resolve().parents[1] / "mavlink_bridge"
PKG = "tedhr_fmu.mavlink_bridge"
BRIDGE_MODULE = f"{PKG}.bridge"
ENTRY_POINTS = {"cli.py", "__main__.py", "__init__.py"}
"""The modules that may import bridge.py: the package and the command line, which start a Bridge."""


# ---------------------------------------------------------------- (1) no service imports bridge.py
def _module_name(path: Path) -> str:
    parts = path.relative_to(BRIDGE_DIR).with_suffix("").parts
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join((PKG,) + parts)


def bridge_imports(source: str, module: str, is_package: bool = False) -> list[int]:
    """The line numbers where ``source`` (the text of ``module``) imports ``bridge.py``: ``import``
    and ``from ... import`` statements anywhere (module level, functions, TYPE_CHECKING blocks),
    relative ones resolved against ``module``'s package, and ``importlib.import_module`` /
    ``__import__`` calls with a literal name."""
    package = module if is_package else module.rpartition(".")[0]

    def absolute(name: str | None, level: int) -> str:
        if level == 0:
            return name or ""
        base = package.split(".")
        base = base[:len(base) - (level - 1)]
        return ".".join(base + ([name] if name else []))

    def is_bridge(name: str) -> bool:
        return name == BRIDGE_MODULE or name.startswith(BRIDGE_MODULE + ".")

    lines = []
    for node in ast.walk(ast.parse(source)):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = absolute(node.module, node.level)
            names = [base] + [f"{base}.{a.name}" for a in node.names]  # from <pkg> import bridge
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant) \
                and isinstance(node.args[0].value, str):
            fn = node.func
            fname = fn.attr if isinstance(fn, ast.Attribute) else fn.id if isinstance(fn, ast.Name) else ""
            if fname in ("import_module", "__import__"):
                target = node.args[0].value
                if target.startswith("."):  # import_module(".bridge", package)
                    level = len(target) - len(target.lstrip("."))
                    target = absolute(target.lstrip(".") or None, level)
                names = [target]
        if any(is_bridge(n) for n in names):
            lines.append(node.lineno)
    return sorted(lines)


@pytest.mark.parametrize("source, found", [
    ("from .bridge import Bridge", True),
    ("from . import bridge", True),
    ("from . import outbox, bridge as b", True),
    ("import tedhr_fmu.mavlink_bridge.bridge", True),
    ("import tedhr_fmu.mavlink_bridge.bridge as b", True),
    ("from tedhr_fmu.mavlink_bridge import bridge", True),
    ("from tedhr_fmu.mavlink_bridge.bridge import BridgeConfig", True),
    ("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .bridge import Bridge", True),
    ("def f():\n    from .bridge import Bridge\n    return Bridge", True),
    ("import importlib\nimportlib.import_module('tedhr_fmu.mavlink_bridge.bridge')", True),
    ("import importlib\nimportlib.import_module('.bridge', 'tedhr_fmu.mavlink_bridge')", True),
    ("from .outbox import Outbox", False),
    ("from .bridge_tools import x", False),
    ("from tedhr_fmu.orchestrator.host import bridge", False),
    ("bridge = 1\nfrom . import ports", False),
])
def test_the_import_check_sees_every_form(source, found):
    """The checker itself: every way of importing bridge.py is seen, nothing else is."""
    assert bool(bridge_imports(source, f"{PKG}.some_service")) is found


def test_no_module_but_the_entry_points_imports_the_bridge():
    """Services, control sides, flight logic, ports...: none imports bridge.py (the cycle
    bridge <-> services is gone); cli.py does (the check is not vacuous)."""
    files = sorted(BRIDGE_DIR.rglob("*.py"))
    assert len(files) > 20
    found = {str(p.relative_to(BRIDGE_DIR)): bridge_imports(p.read_text(), _module_name(p), p.name == "__init__.py")
             for p in files}
    assert found["cli.py"], "cli.py starts a Bridge: the check must see its import"
    offenders = {name: lines for name, lines in found.items() if lines and name not in ENTRY_POINTS}
    assert not offenders, f"modules importing bridge.py (file: lines): {offenders}"


def test_the_services_import_without_the_bridge():
    """At run time too: importing every service module (a fresh interpreter) loads no bridge.py."""
    mods = sorted(p.stem for p in BRIDGE_DIR.glob("*.py")
                  if p.name not in ENTRY_POINTS | {"bridge.py", "fmu_backends.py"})
    code = (f"import sys\nfor m in {mods!r}:\n    __import__('{PKG}.' + m)\n"
            f"print('{BRIDGE_MODULE}' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=100)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "False"


# ---------------------------------------------------------------- (2) services on their own
class WireLink:
    """A link without a socket. :meth:`send` (what the Outbox calls) packs the message as the vehicle
    sends it (MAVLink 2, system 1, component 1) and the ground station decodes the bytes into
    :attr:`received`; :meth:`request` packs a ground station's message (system 255, component 190)
    and returns it decoded as the vehicle receives it."""

    def __init__(self) -> None:
        self.vehicle_out, self.gcs_in = M.MAVLink(None, 1, 1), M.MAVLink(None)
        self.gcs_out, self.vehicle_in = M.MAVLink(None, 255, 190), M.MAVLink(None)
        self.received: list = []
        self.bad = 0

    def send(self, msg) -> None:
        got = self.gcs_in.parse_buffer(msg.pack(self.vehicle_out)) or []
        assert len(got) == 1 and got[0].get_type() != "BAD_DATA", got
        assert (got[0].get_srcSystem(), got[0].get_srcComponent()) == (1, 1)
        self.received.append(got[0])

    def request(self, msg):
        got = self.vehicle_in.parse_buffer(msg.pack(self.gcs_out)) or []
        assert len(got) == 1 and got[0].get_type() == msg.get_type(), got
        return got[0]

    def take(self) -> list:
        out, self.received = self.received, []
        return out


def _name(param_id) -> str:
    return (param_id.decode() if isinstance(param_id, bytes) else param_id).rstrip("\x00")


def test_timesync_service_answers_a_request_on_its_own():
    """TIMESYNC on an Outbox and a clock: tc1 = the sim time [ns], ts1 echoed, on the link asked;
    an answer (tc1 != 0) is not answered."""
    link, other = WireLink(), WireLink()
    state = VehicleState(t=12.345)
    service = Timesync(Outbox([link, other]), state.now)
    service.on_timesync(link, link.request(M.MAVLink_timesync_message(0, 987654321)), 0.0)
    (reply,) = link.take()
    assert reply.get_type() == "TIMESYNC"
    assert (reply.tc1, reply.ts1) == (int(12.345 * 1e9), 987654321)
    assert other.take() == []  # the answer goes back where the request came from
    state.t = 20.0  # the clock is read when asked
    service.on_timesync(link, link.request(M.MAVLink_timesync_message(0, 5)), 0.0)
    assert link.take()[0].tc1 == 20_000_000_000
    service.on_timesync(link, link.request(M.MAVLink_timesync_message(7, 5)), 0.0)
    assert link.take() == []


@pytest.fixture
def store():
    st = ParamStore(None)
    yield st
    st.close()


def test_param_service_reads_sets_and_refuses_on_its_own(store):
    """The parameter protocol on a store and an Outbox: a read by name, a set stored and broadcast,
    a refused set answered with the unchanged value and a STATUSTEXT, an integer set byte-wise."""
    link, other = WireLink(), WireLink()
    service = ParamService(store, Outbox([link, other]))
    n, i = len(store.defs), store.index["MPC_XY_VEL_MAX"]

    service.on_request_read(link, link.request(M.MAVLink_param_request_read_message(1, 1, b"MPC_XY_VEL_MAX", -1)), 0)
    (pv,) = link.take()
    assert pv.get_type() == "PARAM_VALUE" and _name(pv.param_id) == "MPC_XY_VEL_MAX"
    assert (pv.param_value, pv.param_type, pv.param_count, pv.param_index) == (2.0, PARAM_TYPE_REAL32, n, i)
    assert other.take() == []

    service.on_set(link, link.request(M.MAVLink_param_set_message(1, 1, b"MPC_XY_VEL_MAX", 3.5,
                                                                  PARAM_TYPE_REAL32)), 0)
    assert store["MPC_XY_VEL_MAX"] == 3.5
    for lk in (link, other):  # a changed value goes out on every link
        (pv,) = lk.take()
        assert (_name(pv.param_id), pv.param_value, pv.param_index) == ("MPC_XY_VEL_MAX", 3.5, i)

    service.on_set(link, link.request(M.MAVLink_param_set_message(1, 1, b"MPC_XY_VEL_MAX", 99.0,
                                                                  PARAM_TYPE_REAL32)), 0)
    assert store["MPC_XY_VEL_MAX"] == 3.5
    got = link.take()
    texts = [m.text for m in got if m.get_type() == "STATUSTEXT"]
    assert texts and texts[0].startswith("MPC_XY_VEL_MAX refused") and got[0].severity == M.MAV_SEVERITY_WARNING
    assert [m.param_value for m in got if m.get_type() == "PARAM_VALUE"] == [3.5]  # the value kept
    assert [m.get_type() for m in other.take()] == ["PARAM_VALUE"]

    service.on_set(link, link.request(M.MAVLink_param_set_message(1, 1, b"TEDHR_SCENARIO",
                                                                  encode_value(2, PARAM_TYPE_INT32),
                                                                  PARAM_TYPE_INT32)), 0)
    assert store["TEDHR_SCENARIO"] == 2
    (pv,) = link.take()
    assert pv.param_type == PARAM_TYPE_INT32 and decode_value(pv.param_value, PARAM_TYPE_INT32) == 2


def test_param_service_paces_a_list_on_its_own(store):
    """PARAM_REQUEST_LIST: nothing at once, then PARAMS_PER_CALL PARAM_VALUEs per call until every
    index went out once, on the link that asked."""
    link = WireLink()
    service = ParamService(store, Outbox([link]))
    service.on_request_list(link, link.request(M.MAVLink_param_request_list_message(1, 1)), 0)
    assert link.take() == []
    batches = []
    while service.queue:
        service.send_queued()
        batches.append(link.take())
    assert all(len(b) == PARAMS_PER_CALL for b in batches[:-1]) and 0 < len(batches[-1]) <= PARAMS_PER_CALL
    values = [m for b in batches for m in b]
    assert [m.param_index for m in values] == list(range(len(store.defs)))
    assert [_name(m.param_id) for m in values] == [d.name for d in store.defs]


def _command_service(store, mode: str = "sitl"):
    """A CommandService from its parts: a flight logic standing on the ground, the telemetry it asks
    for messages, the parameter store."""
    link = WireLink()
    out = Outbox([link])
    setup = Setup(mode, Home(), 1, 0.01, 6972.25)
    state = VehicleState()
    flight = fl.FlightLogic(store, 0.0, state.x.copy())
    flight.update(0.0, 0.0, state.x)
    telemetry = Telemetry(out, setup, state, flight, LoopStats(), [link], lambda u: u)
    params = ParamService(store, out)
    return CommandService(out, setup, state.now, flight, store, telemetry, params.value), flight, link


def _command(link, cmd: int, *p: float):
    p = list(p) + [0.0] * (7 - len(p))
    return link.request(M.MAVLink_command_long_message(1, 1, cmd, 0, *p))


def test_command_service_arms_and_answers_a_message_request_on_its_own(store):
    """COMMAND_LONG on the flight logic, the telemetry and the parameters it is given: ARM accepted
    (COMMAND_ACK to the sender), REQUEST_MESSAGE acked first, then the message."""
    service, flight, link = _command_service(store)
    service.on_command_long(link, _command(link, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0), 0.0)
    (ack,) = link.take()
    assert (ack.get_type(), ack.command, ack.result) == ("COMMAND_ACK", M.MAV_CMD_COMPONENT_ARM_DISARM,
                                                         M.MAV_RESULT_ACCEPTED)
    assert (ack.target_system, ack.target_component) == (255, 190)
    assert flight.armed

    service.on_command_long(link, _command(link, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION), 0.0)
    ack, version = link.take()
    assert (ack.get_type(), ack.result) == ("COMMAND_ACK", M.MAV_RESULT_ACCEPTED)
    assert version.get_type() == "AUTOPILOT_VERSION" and version.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2

    i = store.index["MIS_TAKEOFF_ALT"]
    service.on_command_long(link, _command(link, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_PARAM_VALUE, i), 0.0)
    pv, ack = link.take()  # PARAM_VALUE from the parameter service's builder, then the ack
    assert (_name(pv.param_id), pv.param_value, ack.result) == ("MIS_TAKEOFF_ALT", 1.0, M.MAV_RESULT_ACCEPTED)


def test_command_service_in_hil_refuses_flight_commands_on_its_own(store):
    """Given a hil set-up, a flight command is DENIED with the reason as STATUSTEXT; the flight
    logic is left alone."""
    service, flight, link = _command_service(store, mode="hil")
    service.on_command_long(link, _command(link, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, math.nan), 0.0)
    text, ack = link.take()
    assert text.get_type() == "STATUSTEXT" and "hil mode" in text.text
    assert (ack.command, ack.result) == (M.MAV_CMD_NAV_TAKEOFF, M.MAV_RESULT_DENIED)
    assert not flight.armed and flight.mode == fl.HOLD
