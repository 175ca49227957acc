"""One container FMU of the whole loop, made with fmpy 0.3.26's ``create_fmu_container``.

fmpy removed ``fmpy.fmucontainer`` in 0.3.32 (its new ``fmpy.container_fmu`` has another,
undocumented configuration format). 0.3.26's still works for our FMUs, so this script runs
*with an interpreter that has fmpy 0.3.26* (a separate virtual environment, see README,
"Importing the FMUs into other tools") and needs nothing else from this project: it reads an
SSP package written by ``tedhr export-ssp`` (its SSD with components, connections and parameter
bindings, and the FMUs in ``resources/``) and writes a co-simulation FMU that contains the five
FMUs, wired as the SSD says, with the SSD's parameter bindings as its start values:

    ~/fmpy326/bin/python fmus/container.py loop.ssp loop.fmu

The container exposes the plant's state, the reference position and the controller's u as
outputs (``plant.p[1]``, ``reference.p_r[1]``, ``controller.u[1]``, ...). It steps its
components one after another at its own fixed step (0.01 s, the SSD's default experiment), in
the SSD's component order, with the connections applied between steps; like any plain SSP
master it has no 12 ms feedback delay. Standard library and fmpy only (run outside this
project's environment).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

SSD = "{http://ssp-standard.org/SSP1/SystemStructureDescription}"
SSV = "{http://ssp-standard.org/SSP1/SystemStructureParameterValues}"
OUTPUTS = {"plant": ("p", "v", "q", "omega"), "reference": ("p_r",), "controller": ("u",)}


def _components(root: ET.Element) -> list[tuple[str, str]]:
    """(name, source) of each component, in the SSD's order."""
    return [(c.get("name"), c.get("source")) for c in root.iter(f"{SSD}Component")]


def create(ssp: str | Path, out: str | Path, step: float = 0.01) -> Path:
    """Write the container FMU of the loop in ``ssp`` to ``out``; returns ``out``."""
    import fmpy
    from fmpy import read_model_description
    from fmpy.fmucontainer import (Component, Configuration, Connection, DefaultExperiment, Variable,
                                   create_fmu_container)
    if fmpy.__version__ != "0.3.26":
        print(f"note: tested with fmpy 0.3.26, this is {fmpy.__version__}", file=sys.stderr)
    out = Path(out).resolve()
    with tempfile.TemporaryDirectory(prefix="tedhr_container_") as tmp, zipfile.ZipFile(ssp) as z:
        for name in z.namelist():
            if name.startswith("/") or ".." in Path(name).parts:
                raise ValueError(f"{ssp}: member {name!r} outside the package")
        z.extractall(tmp)
        root = ET.fromstring(Path(tmp, "SystemStructure.ssd").read_bytes())
        comps = _components(root)
        variables, components = [], []
        for name, source in comps:
            path = Path(tmp, source)
            components.append(Component(filename=str(path), name=name))
            md = read_model_description(str(path))
            for v in md.modelVariables:
                if v.causality == "output" and v.name.split("[")[0] in OUTPUTS.get(name, ()):
                    variables.append(Variable(type=v.type, variability=v.variability, causality="output",
                                              initial=None, name=f"{name}.{v.name}",
                                              mapping=[(name, v.name)]))
        # the SSD's parameter bindings become the container's parameters with those start values
        for comp in root.iter(f"{SSD}Component"):
            for p in comp.iter(f"{SSV}Parameter"):
                kind = next(iter(p))
                value = kind.get("value")
                ftype = {"Real": "Real", "Integer": "Integer", "Boolean": "Boolean"}[kind.tag.split("}")[1]]
                variables.append(Variable(type=ftype, variability="fixed", causality="parameter",
                                          initial="exact", name=f"{comp.get('name')}.{p.get('name')}",
                                          start=value, mapping=[(comp.get("name"), p.get("name"))]))
        connections = [Connection(c.get("startElement"), c.get("startConnector"), c.get("endElement"),
                                  c.get("endConnector")) for c in root.iter(f"{SSD}Connection")]
        de = root.find(f"{SSD}DefaultExperiment")
        config = Configuration(
            fmiVersion="2.0", description="TedHR closed loop (container of the SSP's FMUs)",
            variableNamingConvention="structured", parallelDoStep=False,
            defaultExperiment=DefaultExperiment(startTime=de.get("startTime", "0") if de is not None else "0",
                                                stopTime=de.get("stopTime", "60") if de is not None else "60",
                                                stepSize=str(step)),
            variables=variables, components=components, connections=connections)
        out.parent.mkdir(parents=True, exist_ok=True)
        part = out.with_name(out.name + ".part.fmu")
        create_fmu_container(config, part)
        shutil.move(str(part), str(out))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ssp", help="an SSP package from `tedhr export-ssp`")
    ap.add_argument("out", help="the container FMU to write")
    ap.add_argument("--step", type=float, default=0.01, help="the container's fixed step [s] (default 0.01)")
    args = ap.parse_args(argv)
    try:
        print(create(args.ssp, args.out, args.step))
    except ImportError as e:
        print(f"container.py: error: {e}; run this script with a Python that has fmpy 0.3.26 "
              "(python -m venv ~/fmpy326 && ~/fmpy326/bin/pip install fmpy==0.3.26)", file=sys.stderr)
        return 2
    except (OSError, ValueError, KeyError, zipfile.BadZipFile) as e:
        print(f"container.py: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
