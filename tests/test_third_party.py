"""The closed loop in a co-simulation master that is not ours: libcosim (Open Simulation Platform)
through ``libcosimpy``, loading the package that ``tedhr export-ssp`` writes.

libcosim reads the SSD itself (components, connectors, connections, parameter bindings, the
``com.opensimulationplatform`` fixed-step annotation: 0.01 s) and runs its fixed-step
algorithm: every FMU steps over [t, t + h] with the outputs of the others at t. That adds a
step of transport lag on each connection but no 12 ms feedback delay (a plain SSP master has
none, see fmus/ssp.py); the sensors' noise is switched off with libcosim's own initial-value
API. Scenario A without delay or noise must be tracked with e_p = mean ||p - p_r|| < 0.1 m,
computed here from libcosim's time-series observer at the 100 Hz communication points.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("libcosimpy", reason="libcosimpy is not installed (pip install libcosimpy, Linux/Windows x86-64 "
                                        "wheels on PyPI)")
from libcosimpy.CosimEnums import CosimVariableType  # noqa: E402
from libcosimpy.CosimExecution import CosimExecution  # noqa: E402
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level  # noqa: E402
from libcosimpy.CosimObserver import CosimObserver  # noqa: E402

from tedhr_fmu.fmus import ssp  # noqa: E402

NS_PER_S = 1_000_000_000
STEPS = 6000  # 60 s at 0.01 s


@pytest.fixture(scope="module")
def packages(tmp_path_factory):
    from tedhr_fmu.fmus.build import build_all
    fmus_dir = tmp_path_factory.mktemp("fmus")
    build_all(fmus_dir)
    out = tmp_path_factory.mktemp("ssp")
    return {c: ssp.export_ssp(c, out / f"{c}.ssp", fmu_dir=fmus_dir) for c in ("hc", "hcplus", "fc")}


def _load(path):
    log_output_level(CosimLogLevel.WARNING)
    ex = CosimExecution.from_ssp_file(str(path))  # step size from the SSD's OSP annotation
    index = {s.name.decode(): s.index for s in ex.slave_infos()}
    refs = {c: {v.name.decode(): v.reference for v in ex.slave_variables(i)} for c, i in index.items()}
    return ex, index, refs


def test_libcosim_flies_scenario_a_from_the_ssp(packages):
    ex, index, refs = _load(packages["hc"])
    assert set(index) == set(ssp.COMPONENTS)
    # scenario A without delay (libcosim has none) and without noise
    assert ex.boolean_initial_value(index["sensors"], refs["sensors"]["enabled"], False)
    obs = CosimObserver.create_time_series()
    ex.add_observer(obs)
    signals = [("plant", f"p[{i}]") for i in (1, 2, 3)] + [("reference", f"p_r[{i}]") for i in (1, 2, 3)]
    for comp, name in signals:
        assert obs.start_time_series(index[comp], refs[comp][name], CosimVariableType.REAL)
    assert ex.simulate_until(60 * NS_PER_S)
    cols, times = [], None
    for comp, name in signals:
        t, steps, x = obs.time_series_real_samples(index[comp], refs[comp][name], from_step=1, sample_count=STEPS)
        assert len(x) == STEPS and steps[0] == 1 and steps[-1] == STEPS
        times = np.array(t) / NS_PER_S if times is None else times
        cols.append(np.array(x))
    np.testing.assert_allclose(times, 0.01 * np.arange(1, STEPS + 1), rtol=0, atol=1e-9)
    p, p_r = np.array(cols[:3]).T, np.array(cols[3:]).T
    err = np.linalg.norm(p - p_r, axis=1)
    e_p = float(err.mean())
    print(f"libcosim closed loop, scenario A without delay or noise: e_p = {e_p:.4f} m, max {err.max():.3f} m")
    assert np.all(np.isfinite(p))
    assert e_p < 0.1
    # still on the circle at the end, not just on average: the last 5 s, after the transient of the last
    # attitude step at 50 s (0.16 m: libcosim's one-step lag per connection feeds back 20 ms late)
    assert err[-500:].max() < 0.1
    assert np.ptp(p[:, 0]) > 3.5  # it really flew the 2 m circle


def test_libcosim_applies_the_hcplus_parameter_binding(packages):
    ex, index, refs = _load(packages["hcplus"])
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    assert ex.simulate_until(NS_PER_S // 10)
    assert obs.last_boolean_values(index["controller"], [refs["controller"]["rate_feedforward"]]) == [True]
    p = obs.last_real_values(index["plant"], [refs["plant"][f"p[{i}]"] for i in (1, 2, 3)])
    assert np.all(np.isfinite(p))


def test_reinstantiation_after_the_importer_deleted_its_unzip_folder(packages, tmp_path):
    """libcosim (like fmpy's simulate_fmu) deletes its unzip folder when an execution ends; a
    second execution of the same build in the same process must still instantiate the FMUs
    (pythonfmu 0.7.0 re-executes the entry script with the first load's __file__)."""
    import subprocess
    import sys
    import textwrap
    script = textwrap.dedent(f'''
        from libcosimpy.CosimExecution import CosimExecution
        from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
        log_output_level(CosimLogLevel.ERROR)
        for path in ({str(packages["hc"])!r}, {str(packages["hcplus"])!r}, {str(packages["hc"])!r}):
            ex = CosimExecution.from_ssp_file(path)
            assert ex.simulate_until(10 ** 8)
            del ex
        print("THREE RUNS OK")
    ''')
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert "THREE RUNS OK" in proc.stdout, proc.stdout[-2000:] + proc.stderr[-3000:]


_MISSING = r"""
import os, sys
sys.modules["numpy"] = None  # as if numpy were not installed (libcosimpy does not need it)
from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
log_output_level(CosimLogLevel.WARNING)
try:
    CosimExecution.from_ssp_file(sys.argv[1])
    print("LOADED")
except Exception as e:
    print("FAILED", e)
sys.stdout.flush()
os._exit(0)
"""


def test_libcosim_names_a_missing_requirement(packages, tmp_path):
    """Without numpy (the one package the FMUs need), libcosim's own error is still "Unable to create
    execution from path", but the FMU's log message, which libcosim prints, names the package and how to
    install it."""
    import os
    import subprocess
    import sys
    proc = subprocess.run([sys.executable, "-c", _MISSING, str(packages["fc"])], capture_output=True, text=True,
                          timeout=300, cwd=str(tmp_path), env=dict(os.environ, TEDHR_FMU_CACHE=str(tmp_path / "c")))
    text = proc.stdout + proc.stderr
    assert "FAILED" in proc.stdout, text[-2000:]
    assert "needs the Python package(s) 'numpy'" in text and "pip install numpy" in text, text[-2000:]
