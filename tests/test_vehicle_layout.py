"""The rotor layout offset psi_0 and the spin assignment s through every place a vehicle parameter goes.

Truth: the in-process core loop (the FMU flight must equal it bit for bit), the FMUs' own model
description (the new parameters are declared, with the core's defaults and units), and the SSP
that binds them.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from tedhr_fmu.orchestrator.host.builds import ensure_fmus
from tedhr_fmu.orchestrator.run import apply_overrides, fly
from tedhr_fmu.orchestrator.scenarios import load_scenario

LAYOUT = {"rotor_azimuth_offset": 0.0, "rotor1_spin": 1}
"""The legacy design's layout (rotor 1 on x_B, counter-clockwise): not the default vehicle's Hexa-X with
s = -1, so a flight that has it differs from the default one."""


@pytest.mark.parametrize("controller", ["fc", "hc"])
def test_layout_through_the_fmus_equals_the_core(controller):
    """The legacy layout and spins on the default vehicle: the FMU loop and the core loop agree bit for bit,
    and the flight differs from the default vehicle's (the parameters really reach both FMUs)."""
    sc = apply_overrides(load_scenario("A"), seed=3, duration=12.0)
    turned = dataclasses.replace(sc, vehicle=sc.vehicle.replace(**LAYOUT))
    a, b = fly(controller, turned, "core"), fly(controller, turned, "fmu")
    assert set(a.series) == set(b.series)
    for key in a.series:
        np.testing.assert_array_equal(b.series[key], a.series[key], err_msg=key)
    assert a.kpis == b.kpis
    default = fly(controller, sc, "core")
    assert np.abs(default.series["u"] - a.series["u"]).max() > 1.0  # Hz^2: another allocation


def test_fmus_declare_the_layout_parameters():
    from fmpy import read_model_description
    d = ensure_fmus(None)
    for model in ("TedhrPlant", "TedhrFC", "TedhrHC"):
        md = {v.name: v for v in read_model_description(str(d / f"{model}.fmu")).modelVariables}
        off, spin = md["rotor_azimuth_offset"], md["rotor1_spin"]
        # the default vehicle's: Hexa-X (psi_0 = 30 deg, written exactly), rotor 1 clockwise
        assert (off.type, off.causality, float(off.start), off.unit) == ("Real", "parameter", math.pi / 6, "rad"), model
        assert (spin.type, spin.causality, int(spin.start)) == ("Integer", "parameter", -1), model


def test_ssp_binds_the_layout_parameters():
    from tedhr_fmu.fmus import ssp
    d = ensure_fmus(None)
    xml = ssp.system_structure("hc", d, {"plant": dict(LAYOUT), "controller": dict(LAYOUT)})
    got = ssp.read_parameters(xml)
    for comp in ("plant", "controller"):
        assert got[comp]["rotor1_spin"] == 1 and isinstance(got[comp]["rotor1_spin"], int)
        assert got[comp]["rotor_azimuth_offset"] == 0.0
    if ssp.has_validator():
        assert ssp.validate(xml) == []
    with pytest.raises(ssp.SspError, match="rotor1_spin"):
        ssp.system_structure("hc", d, {"plant": {"rotor1_spin": 0.5}})


def test_bridge_layout_parameters(tmp_path):
    """TEDHR_ROT_AZ / TEDHR_ROT1_DIR: validated by the core, persisted, and the vehicle of the next start."""
    import json

    from tedhr_fmu.mavlink_bridge.bridge import Bridge, BridgeConfig
    from tedhr_fmu.mavlink_bridge.parameters import ParamStore
    from tedhr_fmu.geometry import allocation
    from tedhr_fmu.params import ParameterError, VehicleParams

    path = tmp_path / "params.json"
    st = ParamStore(path)
    with pytest.raises(ParameterError, match="TEDHR_ROT1_DIR.*rotor1_spin"):
        st.set("TEDHR_ROT1_DIR", 0)
    with pytest.raises(ParameterError, match="TEDHR_ROT_AZ"):
        st.set("TEDHR_ROT_AZ", 4.0)
    st.set("TEDHR_ROT_AZ", LAYOUT["rotor_azimuth_offset"])
    st.set("TEDHR_ROT1_DIR", LAYOUT["rotor1_spin"])
    assert st.flush()  # the writer thread has written the file
    st.close()
    assert json.loads(path.read_text()) == {"TEDHR_ROT1_DIR": float(LAYOUT["rotor1_spin"]),
                                            "TEDHR_ROT_AZ": LAYOUT["rotor_azimuth_offset"]}
    bridge = Bridge(BridgeConfig(endpoints=("udpout:127.0.0.1:9",), params_file=str(path)))
    try:
        want = VehicleParams(**LAYOUT)
        assert bridge.vehicle == want
        assert bridge.world.plant.vehicle == want  # the simulated world flies the turned layout
        np.testing.assert_array_equal(allocation(bridge.controller.impl.vehicle).G, allocation(want).G)
    finally:
        bridge.close()
