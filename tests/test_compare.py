"""benchmarks/compare.py's set-up of a baseline revision (no timing is asserted: the figures are for reading)."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def compare():
    spec = importlib.util.spec_from_file_location("compare", ROOT / "benchmarks" / "compare.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_baseline_is_exported_once_and_imports_from_its_own_tree(compare, tmp_path):
    """HEAD exported with git archive: its files are those git holds, a second call reuses the folder,
    and with PYTHONPATH on its src/ and root, tedhr_fmu, orchestrator and fmus come from that folder,
    not from the tree this interpreter has installed."""
    tree, sha = compare.baseline_tree("HEAD", tmp_path)
    assert sha == subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True,
                                 text=True, check=True).stdout.strip()
    held = subprocess.run(["git", "-C", str(ROOT), "show", "HEAD:orchestrator/campaign.py"], capture_output=True,
                          text=True, check=True).stdout
    assert (tree / "orchestrator" / "campaign.py").read_text() == held
    marker = tree / "marker"
    marker.write_text("kept")
    assert compare.baseline_tree("HEAD", tmp_path) == (tree, sha) and marker.exists()  # reused, not re-exported
    python, env, how = compare.baseline_python(tree, own_venv=False)
    assert python == sys.executable and "PYTHONPATH" in how
    assert compare.imports_from(python, env, tree)
    # without the path trick the same interpreter imports the installed tree: the check tells them apart
    plain = {k: v for k, v in env.items() if k != "PYTHONPATH"}
    assert not compare.imports_from(python, plain, tree)


def test_bad_arguments_are_refused(compare, capsys):
    with pytest.raises(SystemExit) as exc:
        compare.main(["nosuch"])
    assert exc.value.code == 2 and "unknown benchmark nosuch" in capsys.readouterr().err
    assert compare.main(["core-flight", "--baseline", "no-such-revision", "--cache", "/nonexistent/x"]) == 2
    assert "compare: error: git rev-parse" in capsys.readouterr().err


def test_tree_import_maps_the_tree_s_own_sub_packages(compare, tmp_path):
    """A tree with the package namespace (tedhr_fmu.orchestrator from orchestrator/, as pyproject's
    package-dir says): the measuring processes and the processes they start (RUN_MODULE) import its
    sub-packages from its folders. Before, the installed tree's editable finder supplied
    tedhr_fmu.orchestrator, and a baseline's hil bridge ran the current master on the baseline's core."""
    tree = tmp_path / "tree"
    (tree / "src" / "tedhr_fmu").mkdir(parents=True)
    (tree / "src" / "tedhr_fmu" / "__init__.py").write_text("")
    (tree / "orchestrator").mkdir()
    (tree / "orchestrator" / "__init__.py").write_text("")
    (tree / "orchestrator" / "probe.py").write_text("import sys\nprint(__file__)\n")
    (tree / "pyproject.toml").write_text('[tool.setuptools.package-dir]\n"" = "src"\n'
                                         '"tedhr_fmu.orchestrator" = "orchestrator"\n')
    env = {**__import__("os").environ, "PYTHONPATH": str(tree / "src")}
    out = subprocess.run([sys.executable, "-c", compare.RUN_MODULE, str(tree), "tedhr_fmu.orchestrator.probe"],
                         capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0, out.stderr
    assert Path(out.stdout.strip()).resolve() == (tree / "orchestrator" / "probe.py").resolve()
