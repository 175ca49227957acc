"""The packaged FMUs of an SSP export carry its bindings as their start values (:func:`carrying_bindings`),
so a master that ignores the SSD's bindings (fmpy's ``simulate_ssp``) flies the same loop."""

from __future__ import annotations

import re
import tempfile
import zipfile
from pathlib import Path
from typing import Any
from xml.etree import ElementTree as ET

from .ssp_read import SspError

def carrying_bindings(fmu: str | Path, component: str, values: dict[str, Any], dest: str | Path) -> Path:
    """A copy at ``dest`` of the built FMU ``fmu`` whose variables ``values`` (``{variable name: value}``,
    scalar names, values as a master that applies the SSD's bindings sets them) start at those values.

    The copy's ``resources/tedhr_start_values.json`` gets them as per-variable start values (read by the
    slave at instantiation, :data:`tedhr_fmu.fmus.start_values.START_VARIABLES`), and every ``start`` attribute
    of its ``modelDescription.xml`` is written as the build writes it: from an instance of this
    installation's slave class on that file (the outputs' starts follow the parameters, e.g. the wind
    at t = 0), so the description and the binary agree, and the values are checked by the slave's own
    checks (an out-of-range binding is an :class:`SspError` naming component and parameters). That needs
    the FMU to carry this installation's code (else: rebuild). The copy has a GUID of its own (in the
    description and the manifest), derived from the FMU's and the values."""
    import json
    import uuid

    from . import slaves, stamp
    from .start_values import START_VALUES_FILE, START_VARIABLES
    fmu, dest = Path(fmu), Path(dest)
    model = fmu.stem
    names = ", ".join(f"{component}.{k}" for k in values)
    try:
        with zipfile.ZipFile(fmu) as z:
            members = {i.filename: (i, z.read(i.filename)) for i in z.infolist()}
        manifest = json.loads(members[f"resources/{stamp.MANIFEST}"][1])
        root = ET.fromstring(members["modelDescription.xml"][1])
    except (OSError, KeyError, ValueError, zipfile.BadZipFile, ET.ParseError) as e:
        raise SspError(f"cannot read {fmu} to give it the bindings {names} as start values: {e!r}") from None
    here = stamp.package_hashes(stamp.installed_roots())
    for name in stamp.PACKAGES:
        if manifest.get("packages", {}).get(name, {}).get("hash") != here[name]:
            raise SspError(f"{fmu} carries other {name} code than this installation, so its start values cannot be "
                           f"set to the bindings {names}: rebuild the FMUs (`tedhr build-fmus --out {fmu.parent}`) "
                           "or export without --fmus")
    start = members.get(f"resources/{START_VALUES_FILE}")
    given = json.loads(start[1]) if start else {}
    given.setdefault(START_VARIABLES, {}).setdefault(model, {}).update(values)
    text = json.dumps(given, indent=1, sort_keys=True)
    with tempfile.TemporaryDirectory(prefix="tedhr_start_") as res:  # as the FMU's binary instantiates it
        (Path(res) / START_VALUES_FILE).write_text(text)
        try:
            slave = getattr(slaves, model)(instance_name=component, resources=res)
            want = slave.to_xml()
        except Exception as e:  # noqa: BLE001 - the slave's checks of the values (FmuError, ParameterError, ...)
            # the bindings the message names (the core's messages name the field), else all of them
            named = [k for k in values if re.search(rf"\b{re.escape(k.split('[')[0])}\b", str(e))] or list(values)
            shown = ", ".join(f"{component}.{k} = {values[k]!r}" for k in named[:8]) + (" ..." if len(named) > 8 else "")
            raise SspError(f"component {component} ({model}): bad parameter binding {shown}: {e}") from None

    def starts(node: ET.Element) -> list[tuple[tuple, ET.Element]]:
        out = []
        for sv in node.iter("ScalarVariable"):
            typ = next(c for c in sv if c.tag in ("Real", "Integer", "Boolean", "String", "Enumeration"))
            out.append(((sv.get("name"), sv.get("valueReference"), sv.get("causality"), typ.tag), typ))
        return out
    got, new = starts(root), starts(want)
    if [k for k, _ in got] != [k for k, _ in new]:
        raise SspError(f"{fmu}: its model description does not list the variables of its code; rebuild the FMUs")
    for (_, typ), (_, ref) in zip(got, new):
        if ref.get("start") is None:
            typ.attrib.pop("start", None)
        else:
            typ.set("start", ref.get("start"))
    guid = str(uuid.uuid5(uuid.UUID(root.get("guid")), text))
    root.set("guid", guid)
    manifest["guid"] = guid
    ET.indent(root, space="  ")
    replaced = {"modelDescription.xml": ET.tostring(root, encoding="UTF-8", xml_declaration=True),
                f"resources/{stamp.MANIFEST}": json.dumps(manifest, indent=2).encode(),
                f"resources/{START_VALUES_FILE}": text.encode()}
    dest.parent.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED) as z:
        for name, (info, data) in members.items():
            z.writestr(info, replaced.pop(name, data))
        for name, data in replaced.items():  # the start values file of an FMU built without one
            z.writestr(name, data)
    return dest
