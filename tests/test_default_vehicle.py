"""One vehicle everywhere (issue 21): what is built, exported or run without a profile is the default
profile, and a profile that names one gain keeps every other value of it, on every command.

Truth: the parameter classes of tedhr_fmu.params (their defaults are the default profile), read
back from what each command leaves behind: run.json, feasibility.json, a campaign's and a sweep's
store, the bridge's parameter table, the FMUs' model descriptions, an SSP's parameter bindings.
"""

from __future__ import annotations

import argparse
import json
import math
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest
from fmpy import read_model_description

from tedhr_fmu.params import FCGains, HCGains, VehicleParams
from tedhr_fmu.profiles import load_profile

BIN = Path(sys.executable).parent / "tedhr"
ROOT = Path(__file__).resolve().parents[1]
K_PP = 50.0
DEFAULT = {"vehicle": VehicleParams().to_dict(), "fc": FCGains().to_dict(),
           "hc": {k: v for k, v in HCGains().to_dict().items() if k != "rate_feedforward"}}
ONE_GAIN = {**DEFAULT, "hc": {**DEFAULT["hc"], "k_pp": K_PP}}


def _plain(d: dict) -> dict:
    return json.loads(json.dumps(d))


def tedhr(*args: str, cwd: Path | None = None, timeout: float = 600) -> subprocess.CompletedProcess:
    r = subprocess.run([str(BIN), *args], capture_output=True, text=True, timeout=timeout, cwd=cwd)
    assert r.returncode == 0, (args, r.stdout[-2000:], r.stderr[-2000:])
    return r


@pytest.fixture(scope="module")
def one_gain(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("profile") / "one_gain.toml"
    path.write_text(f"[hc]\nk_pp = {K_PP}\n")
    return path


def start_values(fmu: Path) -> dict:
    """The start values of an FMU's parameters, typed by the model description."""
    out = {}
    for v in read_model_description(str(fmu)).modelVariables:
        if v.causality == "parameter" and v.start is not None:
            out[v.name] = {"Real": float, "Integer": int, "Boolean": lambda s: s in ("true", "1"),
                           "String": str}[v.type](v.start)
    return out


def scalars(values: dict) -> dict:
    """A parameter dict with each vector as the FMU's scalars ``name[1..n]``."""
    out = {}
    for k, v in values.items():
        if isinstance(v, (list, tuple)):
            out.update({f"{k}[{i + 1}]": x for i, x in enumerate(v)})
        else:
            out[k] = v
    return out


def assert_carries(fmu: Path, *sections: dict) -> None:
    got = start_values(fmu)
    for section in sections:
        want = scalars(section)
        assert {k: got.get(k) for k in want} == want, fmu.name


def test_the_classes_defaults_are_the_default_profile():
    """The default profile sets nothing; the legacy design is a profile that sets every value."""
    p = load_profile()
    assert p.name == "paper" and p.sections() == {"vehicle": {}, "fc": {}, "hc": {}}
    assert p.vehicle_params() == VehicleParams() and p.fc_gains() == FCGains() and p.hc_gains() == HCGains()
    # the calibrated vehicle (docs/reproduction.md): Hexa-X, rotor 1 clockwise, J = diag(0.03, 0.03, 0.036)
    v = VehicleParams()
    assert v.rotor_azimuth_offset == math.pi / 6 and v.rotor1_spin == -1 and tuple(v.J.diagonal()) == (0.03, 0.03, 0.036)
    legacy = load_profile("legacy-design")
    assert set(legacy.vehicle) == set(DEFAULT["vehicle"]) and legacy.vehicle_params().J[0, 0] == 0.06


def test_build_fmus_carries_the_vehicle_of_a_default_run(tmp_path):
    """`tedhr build-fmus --out D`: the plant's and the controllers' start values are the vehicle and the
    gains that run.json of a default `tedhr run` records."""
    tedhr("build-fmus", "--out", str(tmp_path / "D"), "--only", "TedhrPlant", "TedhrFC", "TedhrHC")
    # B names no vehicle key (A and ideal switch the aerodynamic force off, the paper's reading)
    tedhr("run", "--backend", "core", "--config", "hc-B", "--config", "fc-B", "--duration", "1",
          "--no-plots", "--quiet", "--out", str(tmp_path / "r"))
    run = json.loads((tmp_path / "r" / "run.json").read_text())
    sc = run["scenarios"]["hc-B"]
    assert run["profile"]["name"] == "paper" and _plain(DEFAULT["vehicle"]) == sc["vehicle"]
    hc = {k: v for k, v in sc["hc"].items() if k != "rate_feedforward"}
    assert_carries(tmp_path / "D" / "TedhrPlant.fmu", sc["vehicle"])
    assert_carries(tmp_path / "D" / "TedhrFC.fmu", sc["vehicle"], run["scenarios"]["fc-B"]["fc"])
    assert_carries(tmp_path / "D" / "TedhrHC.fmu", sc["vehicle"], hc)


def test_one_gain_profile_on_run(one_gain, tmp_path):
    tedhr("run", "--backend", "core", "--config", "hc-B", "--duration", "1", "--profile", str(one_gain),
          "--no-plots", "--quiet", "--out", str(tmp_path / "r"))
    run = json.loads((tmp_path / "r" / "run.json").read_text())
    sc = run["scenarios"]["hc-B"]
    assert {k: run["profile"][k] for k in ONE_GAIN} == _plain(ONE_GAIN)
    assert sc["vehicle"] == _plain(DEFAULT["vehicle"]) and sc["fc"] == _plain(DEFAULT["fc"])
    assert {k: v for k, v in sc["hc"].items() if k != "rate_feedforward"} == _plain(ONE_GAIN["hc"])
    # where each value came from
    src = run["sources"]["hc-B"]
    assert src["hc"]["k_pp"] == "profile one_gain" and src["hc"]["k_pd"] == "default"
    assert set(src["vehicle"].values()) == {"default"} and src["sensors"]["seed"] == "option --seed"
    assert src["timing"]["duration"] == "option --duration"


def test_one_gain_profile_on_feasibility(one_gain, tmp_path):
    tedhr("feasibility", "--profile", str(one_gain), "--duration", "2", "--out", str(tmp_path / "f"))
    meta = json.loads((tmp_path / "f" / "feasibility.json").read_text())
    assert {k: meta["profile"][k] for k in ONE_GAIN} == _plain(ONE_GAIN)


def _fingerprints(store: Path) -> list[dict]:
    with sqlite3.connect(store) as db:
        return [json.loads(fp) for (fp,) in db.execute("SELECT fingerprint FROM configs")]


def test_one_gain_profile_on_campaign(one_gain, tmp_path):
    tedhr("campaign", "--runs", "1", "--configs", "hc-B", "--backend", "core", "--duration", "0.5",
          "--workers", "1", "--profile", str(one_gain), "--out", str(tmp_path / "c"), "--quiet")
    (fp,) = _fingerprints(tmp_path / "c" / "store.sqlite")
    assert {k: fp["profile"][k] for k in ONE_GAIN} == _plain(ONE_GAIN)
    assert fp["scenario"]["vehicle"] == _plain(DEFAULT["vehicle"]) and fp["scenario"]["hc"]["k_pp"] == K_PP


def test_one_gain_profile_on_sweep(one_gain, tmp_path):
    tedhr("sweep", "--scenario", "A", "--controllers", "hc", "--param", "timing.delay=0.012", "--runs", "1",
          "--backend", "core", "--duration", "0.5", "--workers", "1", "--profile", str(one_gain),
          "--out", str(tmp_path / "s"), "--quiet")
    stores = list((tmp_path / "s").rglob("*.sqlite"))
    assert stores
    fps = [fp for s in stores for fp in _fingerprints(s)]
    profiles = [fp["profile"] for fp in fps if isinstance(fp.get("profile"), dict)]
    assert profiles and all({k: p[k] for k in ONE_GAIN} == _plain(ONE_GAIN) for p in profiles)


def test_one_gain_profile_on_the_bridge(one_gain):
    """The bridge's parameter table: HC_K_PP the profile's, every other gain and the layout the default's."""
    from tedhr_fmu.mavlink_bridge import cli
    from tedhr_fmu.mavlink_bridge.bridge import Bridge
    p = argparse.ArgumentParser()
    cli.add_arguments(p)
    args = p.parse_args(["--profile", str(one_gain), "--backend", "inprocess"])
    profile = load_profile(args.profile)
    bridge = Bridge(cli.build_config(args), profile.vehicle_params(), profile.fc_gains(), profile.hc_gains())
    try:
        assert bridge.params.hc_gains() == HCGains(k_pp=K_PP) and bridge.params.fc_gains() == FCGains()
        assert bridge.vehicle == VehicleParams()
    finally:
        bridge.close()


def test_one_gain_profile_on_build_fmus_and_export_ssp(one_gain, tmp_path):
    """build-fmus --profile: the one gain in the controller's start values, everything else the
    default's; export-ssp --profile binds only that gain."""
    from tedhr_fmu.fmus import ssp
    d = tmp_path / "D"
    tedhr("build-fmus", "--out", str(d), "--only", "TedhrPlant", "TedhrHC", "--profile", str(one_gain))
    assert_carries(d / "TedhrPlant.fmu", DEFAULT["vehicle"])
    assert_carries(d / "TedhrHC.fmu", DEFAULT["vehicle"], ONE_GAIN["hc"])
    tedhr("build-fmus", "--out", str(d), "--only", "TedhrReference", "TedhrSensors", "TedhrWind")
    tedhr("export-ssp", "--controller", "hc", "--fmus", str(d), "--profile", str(one_gain),
          "--out", str(tmp_path / "loop.ssp"))
    assert ssp.read_parameters(tmp_path / "loop.ssp") == {"controller": {"k_pp": K_PP}}
