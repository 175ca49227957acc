"""Reading an SSP 1.0 package or SSD: its components, connections and parameter bindings, the wiring a
master realises (:class:`Wiring`), and validation against the official schemas (:func:`validate`, lxml).

Standard library only, but for the validation. The writer is :mod:`tedhr_fmu.fmus.ssp`.
"""

from __future__ import annotations

import io
import zipfile
from pathlib import Path
from typing import Any, NamedTuple
from xml.etree import ElementTree as ET

HERE = Path(__file__).resolve().parent
SCHEMA_DIR = HERE / "ssp_schema"
SSD_NAME = "SystemStructure.ssd"

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
    "tedhr": "urn:tedhr-fmu:ssp",
}
SCHEMAS = {"ssd": "SystemStructureDescription.xsd", "ssv": "SystemStructureParameterValues.xsd"}

class SspError(ValueError):
    """An SSP cannot be written or read; the message names the component, variable or file."""


class Connection(NamedTuple):
    """One scalar connection of the SSD."""

    start_element: str
    start_connector: str
    end_element: str
    end_connector: str


def _q(prefix: str, tag: str) -> str:
    return f"{{{NS[prefix]}}}{tag}"


def read_ssd(source: str | Path | bytes) -> bytes:
    """The SSD document of an ``.ssp`` package, an ``.ssd`` file, or SSD bytes."""
    if isinstance(source, (bytes, bytearray)):
        return bytes(source)
    path = Path(source)
    try:
        if zipfile.is_zipfile(path):
            with zipfile.ZipFile(path) as z:
                return z.read(SSD_NAME)
        return path.read_bytes()
    except (OSError, KeyError) as e:
        raise SspError(f"cannot read the SSD of {path}: {e}") from None


def _system(source) -> ET.Element:
    try:
        root = ET.fromstring(read_ssd(source))
    except ET.ParseError as e:
        raise SspError(f"SSD is not well-formed XML: {e}") from None
    system = root.find("ssd:System", NS)
    if root.tag != _q("ssd", "SystemStructureDescription") or system is None:
        raise SspError("not an SSP 1.0 SystemStructureDescription")
    return system


def read_connections(source: str | Path | bytes) -> list[Connection]:
    """The connections of the SSD's top-level system, in document order."""
    out = []
    for c in _system(source).iterfind("ssd:Connections/ssd:Connection", NS):
        try:
            out.append(Connection(c.attrib["startElement"], c.attrib["startConnector"],
                                  c.attrib["endElement"], c.attrib["endConnector"]))
        except KeyError as e:
            raise SspError(f"connection without {e.args[0]} (system-level connectors are not used here)") from None
    return out


def read_components(source: str | Path | bytes) -> dict[str, str]:
    """``{component name: source URI}`` of the top-level system."""
    return {c.get("name"): c.get("source") for c in _system(source).iterfind("ssd:Elements/ssd:Component", NS)}


def read_parameters(source: str | Path | bytes) -> dict[str, dict[str, Any]]:
    """The inline parameter bindings, ``{component: {scalar name: value}}`` typed by their ssv element."""
    out: dict[str, dict[str, Any]] = {}
    conv = {"Real": float, "Integer": int, "Boolean": lambda s: s.strip() in ("true", "1"), "String": str}
    for comp in _system(source).iterfind("ssd:Elements/ssd:Component", NS):
        path = "ssd:ParameterBindings/ssd:ParameterBinding/ssd:ParameterValues/ssv:ParameterSet/ssv:Parameters/ssv:Parameter"
        for p in comp.iterfind(path, NS):
            for kind, f in conv.items():
                v = p.find(f"ssv:{kind}", NS)
                if v is not None:
                    out.setdefault(comp.get("name"), {})[p.get("name")] = f(v.get("value"))
    return out


# ---------------------------------------------------------------------- validation
def validate(source: str | Path | bytes) -> list[str]:
    """Problems of the SSD against the official SSP 1.0 XML schemas (empty when valid); needs lxml.

    The SystemStructureDescription schema validates inline parameter sets laxly; the
    ParameterValues schema is loaded alongside, so ``ssv:ParameterSet`` content is validated too.
    """
    from lxml import etree
    driver = ("<xs:schema xmlns:xs='http://www.w3.org/2001/XMLSchema'>"
              + "".join(f"<xs:import namespace='{NS[p]}' schemaLocation='{f}'/>" for p, f in SCHEMAS.items())
              + "</xs:schema>")
    schema = etree.XMLSchema(etree.parse(io.BytesIO(driver.encode()), base_url=(SCHEMA_DIR / "driver.xsd").as_uri()))
    try:
        doc = etree.fromstring(read_ssd(source))
    except etree.XMLSyntaxError as e:
        return [f"not well-formed: {e}"]
    if doc.tag != _q("ssd", "SystemStructureDescription"):
        return [f"root element is {doc.tag}, not ssd:SystemStructureDescription"]
    if schema.validate(doc):
        return []
    return [f"line {e.line}: {e.message}" for e in schema.error_log]


class Wiring:
    """The connections of an SSD as a master uses them: which input each output it reads feeds.

    :meth:`inputs` maps outputs of one component, in the master's order, to the inputs of
    another that the SSD connects them to; :meth:`check_complete` then fails if the master
    left a connection of the SSD unrealised.
    """

    def __init__(self, connections: list[Connection]) -> None:
        self.connections = list(connections)
        self._by_start: dict[tuple[str, str, str], Connection] = {}
        for c in self.connections:
            key = (c.start_element, c.start_connector, c.end_element)
            if key in self._by_start:
                raise SspError(f"{c.start_element}.{c.start_connector} feeds two inputs of {c.end_element}: "
                               f"{self._by_start[key].end_connector} and {c.end_connector}")
            self._by_start[key] = c
        self._unused = set(self.connections)

    @classmethod
    def of(cls, source: str | Path | bytes) -> "Wiring":
        return cls(read_connections(source))

    def inputs(self, start: str, outputs: list[str], end: str) -> list[str]:
        """The inputs of ``end`` that the outputs ``outputs`` of ``start`` feed, in that order."""
        out = []
        for o in outputs:
            c = self._by_start.get((start, o, end))
            if c is None:
                raise SspError(f"the SSP does not connect {start}.{o} to any input of {end}")
            out.append(c.end_connector)
            self._unused.discard(c)
        return out

    def check_complete(self) -> None:
        if self._unused:
            missing = sorted(f"{c.start_element}.{c.start_connector} -> {c.end_element}.{c.end_connector}"
                             for c in self._unused)
            raise SspError(f"the master does not realise {len(missing)} connection(s) of the SSP: "
                           + ", ".join(missing[:8]) + (" ..." if len(missing) > 8 else ""))
