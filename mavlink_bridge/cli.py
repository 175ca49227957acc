"""``tedhr bridge``: options and entry point (a ``tedhr_fmu.commands`` entry point in pyproject.toml
adds it to the ``tedhr`` CLI).

    tedhr bridge [--controller {fc,hc,hcplus}] [--mode {sitl,hil}] [--endpoint URL]...
                 [--speed X] [--signing-key FILE [--create-key]] [--params FILE] [--home LAT,LON,ALT]
                 [--failsafe-timeout S] [--sysid N] [--noise] [--duration S] [--set NAME=VALUE]...
                 [--listen-any] [--profile NAME|FILE] [--tlog PATH]

Also ``python -m tedhr_fmu.mavlink_bridge ...``.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import threading

from tedhr_fmu.params import ParameterError
from tedhr_fmu.profiles import DEFAULT_PROFILE, ProfileError, builtin_names, load_profile

from .parameters import CONTROLLERS

HELP = "the controller as a PX4-like vehicle over MAVLink 2/UDP (sitl or hil)"
DESCRIPTION = ("Run the TedHR controller as flight software over MAVLink 2 (common dialect): sitl simulates the "
               "vehicle here at 100 Hz in real time (--speed), hil steps the controller in lockstep with "
               "HIL_STATE_QUATERNION from an external simulator. See mavlink_bridge/README.md.")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--controller", choices=CONTROLLERS, default=None,
                        help="flight controller (default: the TEDHR_CTRL parameter, hc)")
    parser.add_argument("--mode", choices=("sitl", "hil"), default="sitl",
                        help="sitl: simulate the world here; hil: lockstep controller for an external simulator")
    parser.add_argument("--endpoint", action="append", metavar="URL", default=None,
                        help="pymavlink connection string, repeatable (default udpout:127.0.0.1:14550 "
                             "and udpout:127.0.0.1:14540)")
    parser.add_argument("--speed", type=float, default=1.0, help="sim seconds per wall second (sitl; default 1)")
    parser.add_argument("--signing-key", metavar="FILE", default=None,
                        help="MAVLink 2 signing key file (64 hex digits, 32 raw bytes, or a passphrase)")
    parser.add_argument("--require-signing", action="store_true",
                        help="refuse to start without --signing-key: every unsigned frame is then refused "
                             "except the RADIO_STATUS a telemetry radio injects (as the signing spec allows)")
    parser.add_argument("--create-key", action="store_true",
                        help="with --signing-key FILE: create FILE (mode 0600, a random passphrase) if it does not "
                             "exist, and print how to give the same key to MAVProxy and pymavlink")
    parser.add_argument("--params", metavar="FILE", default=None,
                        help="parameter file (.json or .toml), loaded at start and rewritten on PARAM_SET")
    parser.add_argument("--home", metavar="LAT,LON,ALT", default=None,
                        help="home position [deg, deg, m AMSL] (default 47.397742,8.545594,488)")
    parser.add_argument("--failsafe-timeout", type=float, default=None, metavar="S",
                        help="GCS link loss time-out [wall s] (parameter COM_DL_LOSS_T, default 10)")
    parser.add_argument("--sysid", type=int, default=1, help="MAVLink system id (default 1)")
    parser.add_argument("--noise", action="store_true", help="sitl: add the paper's sensor noise to the feedback")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="stop after S sim seconds (sitl) or S * rate lockstep steps (hil); default: run")
    parser.add_argument("--backend", choices=("fmu", "inprocess"), default="fmu",
                        help="fmu: the plant, wind, sensors and controller FMUs through fmpy (default); "
                             "inprocess: the same core objects without FMI")
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                        help="set a parameter at start (not persisted), repeatable")
    parser.add_argument("--listen-any", action="store_true",
                        help="hear every source: udpout sockets unbound and unconnected, udpin answers "
                             "everyone (default: only the endpoint's peer). Anyone who can reach this "
                             "machine can then fly the vehicle unless --signing-key is set (docs/security.md)")
    parser.add_argument("--profile", default=None, metavar="NAME|FILE",
                        help=f"vehicle and gains ({', '.join(builtin_names())} or a TOML file; default "
                             f"{DEFAULT_PROFILE}): the vehicle flown, and the defaults of the FC_*, HC_* and "
                             "TEDHR_ROT* parameters")
    parser.add_argument("--tlog", metavar="PATH", default=None,
                        help="write every MAVLink frame in and out to PATH, as a .tlog (timestamped frames, "
                             "sim time in sitl) that pymavlink's mavlogdump.py / mavflighttime.py read")


def build_config(args: argparse.Namespace):
    from .bridge import DEFAULT_ENDPOINTS, BridgeConfig
    from tedhr_fmu.orchestrator.host.frames import Home
    from .link import load_key

    overrides = {}
    for item in args.set or []:
        name, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"--set {item!r}: expected NAME=VALUE")
        try:
            overrides[name.strip()] = float(value)
        except ValueError:
            raise ValueError(f"--set {item!r}: the value {value!r} is not a number") from None
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise ValueError(f"--duration {args.duration:g}: expected a positive number of seconds "
                         f"(leave it out to run until stopped)")
    return BridgeConfig(
        mode=args.mode, controller=args.controller,
        endpoints=tuple(args.endpoint) if args.endpoint else DEFAULT_ENDPOINTS,
        speed=args.speed, signing_key=load_key(args.signing_key) if args.signing_key else None,
        params_file=args.params, home=Home.parse(args.home) if args.home else Home(),
        sysid=args.sysid, failsafe_timeout=args.failsafe_timeout, noise=args.noise, backend=args.backend,
        param_overrides=overrides, listen_any=getattr(args, "listen_any", False), tlog=getattr(args, "tlog", None))


UNSIGNED_WARNING = ("tedhr bridge: not signed: any local user who can send from a ground station's address and "
                    "port (for example by binding it while the ground station is not holding it) can command this "
                    "vehicle; sign the link with --signing-key FILE --create-key (docs/security.md)")


def _create_key(path: str) -> None:
    """--create-key: the key file and the recipe for the other side, or nothing when FILE exists."""
    from .link import create_key_file
    try:
        phrase = create_key_file(path)
    except FileExistsError:
        print(f"tedhr bridge: using the existing key file {path}", file=sys.stderr)
        return
    print(f"tedhr bridge: created the signing key file {path} (mode 0600). The same key on the ground station:\n"
          f"  MAVProxy:  signing key {phrase}\n"
          f"  pymavlink: conn.setup_signing(hashlib.sha256(b\"{phrase}\").digest(), sign_outgoing=True)\n"
          f"  MAVSDK:    its Python API has no signing; run it behind MAVProxy (its signing key line) started with\n"
          f"             --out=udpout:127.0.0.1:14540 --source-system=245 --source-component=190 (docs/security.md)",
          file=sys.stderr, flush=True)


def main(args: argparse.Namespace) -> int:
    from .bridge import Bridge

    try:
        if getattr(args, "require_signing", False) and not args.signing_key:
            raise ValueError("--require-signing needs --signing-key FILE (add --create-key to make one)")
        if getattr(args, "create_key", False):
            if not args.signing_key:
                raise ValueError("--create-key needs --signing-key FILE (the file to create)")
            _create_key(args.signing_key)
        cfg = build_config(args)
        profile = load_profile(args.profile)
        bridge = Bridge(cfg, profile.vehicle_params(), profile.fc_gains(), profile.hc_gains())
    except (ValueError, ParameterError, ProfileError, OSError) as e:
        print(f"tedhr bridge: {e}", file=sys.stderr)
        return 2
    stop = threading.Event()

    def _stop(signum, frame):
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            signal.signal(sig, _stop)
        except ValueError:  # not the main thread
            pass
    print(f"tedhr bridge: {cfg.mode} mode, controller {bridge.params.controller()}, sysid {cfg.sysid}, "
          f"speed {cfg.speed:g}, endpoints {', '.join(cfg.endpoints)}"
          + (", signed" if cfg.signing_key else ""), flush=True)
    if not cfg.signing_key:
        print(UNSIGNED_WARNING, file=sys.stderr, flush=True)
    try:
        stats = bridge.run(duration=args.duration, stop=stop)
    finally:
        bridge.close()
    s = stats.summary()
    print(f"tedhr bridge: {s['steps']} steps, {s['hil_steps']} lockstep steps, lateness median "
          f"{s['median_ms']:.3f} ms p99 {s['p99_ms']:.3f} ms max {s['max_ms']:.3f} ms, missed {s['missed']}, "
          f"bad frames {s['bad_frames']}", flush=True)
    return 0


def _standalone(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tedhr_fmu.mavlink_bridge",
                                     description="TedHR MAVLink 2 bridge (PX4-like hexarotor over UDP)")
    add_arguments(parser)
    return main(parser.parse_args(argv))


__all__ = ["add_arguments", "main", "build_config"]
