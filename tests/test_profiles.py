"""Profiles: loading, layering under scenarios, errors, and the places they reach (core and FMU flights,
run.json, a campaign's fingerprint, FMU start values, SSP bindings, the bridge's parameter table).

Truth: the core's parameter classes (a built-in must equal them bit for bit), the in-process loop (an
FMU flight on a profile must equal it bit for bit), the FMUs' model descriptions, and the refusal
messages naming profile, section and key.
"""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tedhr_fmu.orchestrator.run import apply_overrides, fly
from tedhr_fmu.orchestrator.scenarios import load_scenario
from tedhr_fmu.params import FCGains, HCGains, VehicleParams
from tedhr_fmu.profiles import ProfileError, builtin_names, load_profile, profile_from_dict

BIN = Path(sys.executable).parent / "tedhr"
PROFILE = """description = "test: Hexa-X, opposite spins, other J and gains"
[vehicle]
rotor_azimuth_offset = 0.5235987755982988
rotor1_spin = -1
inertia = [0.0624, 0.0624, 0.0546]
[fc]
q_att = 358.1
q_omega = 14.93
[hc]
k_att = 760.8
k_rate = 74.14
"""


@pytest.fixture
def profile_file(tmp_path) -> Path:
    path = tmp_path / "turned.toml"
    path.write_text(PROFILE)
    return path


def tedhr(*args, timeout=300):
    return subprocess.run([str(BIN), *args], capture_output=True, text=True, timeout=timeout)


def test_builtins_the_default_profile_is_the_classes_defaults():
    assert {"legacy-design", "paper"} <= set(builtin_names())
    assert load_profile(None).name == "paper"  # the default: the calibrated vehicle (docs/reproduction.md)
    paper = load_profile("paper")
    assert paper.description and paper.sections() == {"vehicle": {}, "fc": {}, "hc": {}}
    assert paper.vehicle_params() == VehicleParams() and paper.fc_gains() == FCGains() and paper.hc_gains() == HCGains()
    legacy = load_profile("legacy-design")  # the first design, every value written out
    assert legacy.vehicle_params().rotor_azimuth_offset == 0.0 and legacy.vehicle_params().rotor1_spin == 1
    assert np.array_equal(legacy.vehicle_params().J, np.diag([0.06, 0.06, 0.11])) and legacy.hc_gains().k_pp == 31.5
    assert set(legacy.sources()["vehicle"].values()) == {"profile legacy-design"}


def test_profiles_layer_with_extends(tmp_path):
    """A profile changes only the keys it names, on top of the defaults or of the profile it extends
    (a built-in or a file relative to it), and says where each value came from."""
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "base.toml").write_text('extends = "legacy-design"\n[hc]\nk_pp = 40.0\n')
    top = tmp_path / "top.toml"
    top.write_text('extends = "sub/base.toml"\n[fc]\nq_att = 100.0\n[hc]\nk_pd = 30.0\n')
    p = load_profile(str(top))
    legacy = load_profile("legacy-design")
    assert p.vehicle_params() == legacy.vehicle_params() and p.extends == ("base", "legacy-design")
    assert p.fc_gains() == legacy.fc_gains().replace(q_att=100.0)
    assert p.hc_gains() == legacy.hc_gains().replace(k_pp=40.0, k_pd=30.0)
    src = p.sources()
    assert src["hc"]["k_pp"] == "profile base" and src["hc"]["k_pd"] == "profile top"
    assert src["fc"]["q_att"] == "profile top" and src["fc"]["q_p"] == "profile legacy-design"
    # without extends: on top of the default profile
    plain = tmp_path / "plain.toml"
    plain.write_text("[hc]\nk_pp = 50.0\n")
    q = load_profile(str(plain))
    assert q.vehicle_params() == VehicleParams() and q.fc_gains() == FCGains() and q.hc_gains() == HCGains(k_pp=50.0)
    assert src["vehicle"]["mass"] == "profile legacy-design" and q.sources()["vehicle"]["mass"] == "default"


@pytest.mark.parametrize("text, message", [
    ('extends = "nope"\n', r"profile 'a' .*extends 'nope', which is not a built-in"),
    ("extends = 3\n", r"extends = 3 must name a profile"),
    ('extends = "a.toml"\n', r"extends 'a.toml', which extends it again \(a cycle"),
    ('extends = "b.toml"\n', r"which extends it again \(a cycle: .*a.toml -> .*b.toml -> .*a.toml"),
    ('extends = "legacy-design"\n[vehicle]\nrotor1_spin = 0\n', r"profile 'a' .*\[vehicle\] rotor1_spin = 0"),
])
def test_extends_errors_name_the_problem(tmp_path, text, message):
    (tmp_path / "b.toml").write_text('extends = "a.toml"\n')
    (tmp_path / "a.toml").write_text(text)
    with pytest.raises(ProfileError, match=message):
        load_profile(str(tmp_path / "a.toml"))


def test_profile_values_and_layering_under_a_scenario(profile_file, tmp_path):
    p = load_profile(str(profile_file))
    assert p.name == "turned" and p.vehicle["rotor1_spin"] == -1
    sc = load_scenario("B", p)
    assert sc.vehicle.rotor_azimuth_offset == math.radians(30.0) and sc.vehicle.rotor1_spin == -1
    assert np.array_equal(sc.vehicle.J, np.diag([0.0624, 0.0624, 0.0546]))
    assert sc.fc.q_att == 358.1 and sc.fc.q_p == FCGains().q_p and sc.hc.k_rate == 74.14
    assert sc.wind.w20 == 10.0  # the scenario's own settings stay
    assert sc.gains("hcplus").rate_feedforward and not sc.gains("hc").rate_feedforward
    # a scenario file's own [vehicle] / [fc] keys win over the profile's
    own = tmp_path / "own.toml"
    own.write_text("[vehicle]\nrotor1_spin = 1\ndrag_law = \"quadratic\"\n[fc]\nq_att = 100.0\n")
    sc2 = load_scenario(str(own), p)
    assert sc2.vehicle.rotor1_spin == 1 and sc2.vehicle.drag_law == "quadratic"
    assert sc2.vehicle.rotor_azimuth_offset == math.radians(30.0) and sc2.fc.q_att == 100.0
    assert p.to_dict()["vehicle"]["rotor1_spin"] == -1 and "rate_feedforward" not in p.to_dict()["hc"]


@pytest.mark.parametrize("text, message", [
    ("[vehicle]\nrotor_spin = 1\n", r"profile 'bad' \(.*bad.toml\): \[vehicle\] unknown VehicleParams parameter\(s\) "
                                    r"\['rotor_spin'\]"),
    ("[fc]\nq_att = -1.0\n", r"\[fc\] q_att = -1.0 is out of range"),
    ("[vehicle]\nrotor_azimuth_offset = 4.0\n", r"\[vehicle\] rotor_azimuth_offset = 4.0 is out of range; allowed "
                                                r"\[-3.14"),
    ("[vehicle]\nrotor1_spin = 0\n", r"\[vehicle\] rotor1_spin = 0; allowed one of 1, -1"),
    ("[hc]\nrate_feedforward = true\n", r"rate_feedforward is chosen by the controller"),
    ("[wind]\nw20 = 3.0\n", r"unknown section\(s\) \['wind'\]; a profile has description, extends, \[vehicle\], \[fc\] and \[hc\]"),
    ("[vehicle\n", r"bad TOML in profile file"),
    ("vehicle = 3\n", r"\[vehicle\] must be a table"),
])
def test_profile_errors_name_the_problem(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ProfileError, match=message):
        load_profile(str(path))


def test_unknown_profile_name():
    with pytest.raises(ProfileError, match=r"unknown profile 'nope': not a built-in \(legacy-design, paper"):
        load_profile("nope")
    with pytest.raises(ProfileError, match="must be a string"):
        profile_from_dict({"description": 3}, "x")


@pytest.mark.parametrize("command", [["run", "--backend", "core"], ["campaign", "--backend", "core"],
                                     ["feasibility"], ["bridge", "--backend", "inprocess"], ["build-fmus"],
                                     ["export-ssp", "--controller", "hc"]])
def test_every_command_refuses_an_unknown_profile_cleanly(tmp_path, command):
    out = ["--out", str(tmp_path / "o")] if command[0] != "bridge" else []
    r = tedhr(*command, "--profile", "nope", *out)
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert "unknown profile 'nope'" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "o").exists()  # nothing half-written


def test_out_of_bounds_profile_value_on_the_command_line(tmp_path):
    bad = tmp_path / "oob.toml"
    bad.write_text("[vehicle]\narm_length = -0.3\n")
    r = tedhr("run", "--backend", "core", "--profile", str(bad), "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "profile 'oob'" in r.stderr and "[vehicle] arm_length = -0.3 is out of range" in r.stderr, r.stderr


@pytest.mark.parametrize("controller", ["fc", "hc"])
def test_profile_flight_through_the_fmus_equals_the_core(profile_file, controller):
    """Layout, spins, J and gains of a profile reach both FMU loops; bit for bit the core's flight,
    and not the default vehicle's."""
    p = load_profile(str(profile_file))
    sc = apply_overrides(load_scenario("A", p), seed=4, duration=10.0)
    a, b = fly(controller, sc, "core"), fly(controller, sc, "fmu")
    for key in a.series:
        np.testing.assert_array_equal(b.series[key], a.series[key], err_msg=key)
    assert a.kpis == b.kpis
    # the gains alone change the flight (same vehicle, default gains)
    plain = dataclasses.replace(sc, fc=FCGains(), hc=HCGains())
    assert np.abs(fly(controller, plain, "core").series["u"] - a.series["u"]).max() > 1.0


def test_run_json_records_the_profile(profile_file, tmp_path):
    out = tmp_path / "r"
    r = tedhr("run", "--config", "hc-A", "--backend", "core", "--duration", "2", "--no-plots", "--quiet",
              "--profile", str(profile_file), "--out", str(out))
    assert r.returncode == 0, r.stderr
    rec = json.loads((out / "run.json").read_text())["profile"]
    assert rec["name"] == "turned" and rec["vehicle"]["rotor1_spin"] == -1 and rec["fc"]["q_att"] == 358.1
    assert rec["vehicle"]["inertia"] == [0.0624, 0.0, 0.0, 0.0, 0.0624, 0.0, 0.0, 0.0, 0.0546]


def test_campaign_fingerprint_holds_the_profile(profile_file, tmp_path, capsys):
    from tedhr_fmu.orchestrator.campaign import run_campaign
    from tedhr_fmu.orchestrator.configs import parse_config
    from tedhr_fmu.orchestrator.store import StoreError
    cfg = [parse_config("hc-A")]
    run_campaign(cfg, 1, 3, tmp_path / "legacy", workers=1, overrides={"duration": 51.0}, quiet=False,
                 profile=load_profile("legacy-design"))
    assert "warning: scenario A asks for an infeasible wrench at t = 50.87 s in segment 6" in capsys.readouterr().err
    run_campaign(cfg, 1, 3, tmp_path, workers=1, overrides={"duration": 0.5}, quiet=True,
                 profile=load_profile(str(profile_file)))
    with pytest.raises(StoreError, match=r"'hc-A' .* different settings \(.*profile\.vehicle\.rotor1_spin: -1 -> 1"):
        run_campaign(cfg, 1, 3, tmp_path, workers=1, overrides={"duration": 0.5}, quiet=True,
                     profile=load_profile("legacy-design"))


def test_build_fmus_with_a_profile_sets_the_start_values(profile_file, tmp_path):
    """The model description declares the profile's values, and an instance that is not given any
    parameter runs with them (the slave reads them from its resources)."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    r = tedhr("build-fmus", "--only", "TedhrHC", "--profile", str(profile_file), "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    fmu = tmp_path / "TedhrHC.fmu"
    md = read_model_description(str(fmu))
    start = {v.name: v.start for v in md.modelVariables}
    assert float(start["rotor_azimuth_offset"]) == math.radians(30.0) and int(start["rotor1_spin"]) == -1
    assert float(start["inertia[9]"]) == 0.0546 and float(start["k_att"]) == 760.8
    assert float(start["k_pp"]) == HCGains().k_pp
    vr = {v.name: v.valueReference for v in md.modelVariables}
    d = extract(str(fmu), unzipdir=str(tmp_path / "x"))
    s = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName="p")
    s.instantiate()
    try:
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.exitInitializationMode()
        assert s.getReal([vr["rotor_azimuth_offset"], vr["k_att"]]) == [math.radians(30.0), 760.8]
        assert s.getInteger([vr["rotor1_spin"]]) == [-1]
    finally:
        s.terminate()
        s.freeInstance()


def test_export_ssp_binds_the_profile(profile_file, tmp_path):
    from tedhr_fmu.fmus import ssp
    from tedhr_fmu.orchestrator.host.builds import ensure_fmus
    out = tmp_path / "loop.ssp"
    r = tedhr("export-ssp", "--controller", "fc", "--fmus", str(ensure_fmus(None)), "--profile", str(profile_file),
              "--param", "controller.q_p=50", "--out", str(out))
    assert r.returncode == 0, r.stderr
    got = ssp.read_parameters(out)
    assert got["plant"]["rotor1_spin"] == -1 and got["plant"]["inertia[9]"] == 0.0546
    assert got["controller"]["q_att"] == 358.1 and got["controller"]["q_p"] == 50.0  # --param wins
    assert "k_att" not in got["controller"] and "q_att" not in got["plant"]


def test_bridge_takes_the_profile(profile_file):
    from tedhr_fmu.mavlink_bridge.bridge import Bridge, BridgeConfig
    p = load_profile(str(profile_file))
    bridge = Bridge(BridgeConfig(endpoints=("udpout:127.0.0.1:9",), controller="fc"), p.vehicle_params(),
                    p.fc_gains(), p.hc_gains())
    try:
        assert bridge.vehicle == p.vehicle_params()
        assert bridge.params["FC_Q_ATT"] == 358.1 and bridge.params.by_name["FC_Q_ATT"].default == 358.1
        assert bridge.params["HC_K_ATT"] == 760.8 and bridge.params["TEDHR_ROT1_DIR"] == -1.0
        assert bridge.controller.impl.gains == p.fc_gains()
    finally:
        bridge.close()
