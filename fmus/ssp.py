"""``tedhr export-ssp``: the closed loop as an SSP 1.0 package, and the reader of its wiring.

The package (``.ssp``, a zip) holds ``SystemStructure.ssd`` and the five FMUs of the loop
under ``resources/``. The SSD is the one description of the wiring: :data:`WIRING` lists
it signal by signal, :func:`system_structure` expands it into scalar connections from the
FMUs' own model descriptions (names, causalities, types and units are read, never
re-typed), the exporter writes it, and the fmpy orchestrator (:mod:`tedhr_fmu.orchestrator.host`)
parses the same document (:class:`Wiring`) and takes the inputs it sets from it.

Components (their names are the orchestrator's instance names):

- ``reference`` TedhrReference: every output -> the controller input of the same name;
- ``sensors``   TedhrSensors:    p_m, v_m, q_m, euler_m, omega_m -> controller p, v, q, euler, omega;
- ``controller`` TedhrFC or TedhrHC (HC+: parameter binding ``rate_feedforward = true``):
  u -> plant u;
- ``plant``     TedhrPlant:      p, v, q, omega -> sensors p, v, q, omega (the feedback), and
  p, v -> wind p, v;
- ``wind``      TedhrWind:       wind, rho -> plant wind, rho.

Parameter bindings (``--profile``, ``--param``, HC+'s ``rate_feedforward``) are written into the SSD and
also carried by the packaged FMUs as their start values (:func:`carrying_bindings`: the FMU's
``resources/tedhr_start_values.json`` and its ``modelDescription.xml``), so a master that ignores the
SSD's bindings (fmpy's ``simulate_ssp`` applies only a ``parameter_set`` it is given) flies the same
loop as one that applies them. A bad value is refused before anything is written.

Timing. SSP 1.0 has no way to state a transport delay: a plain SSP master connects the
plant outputs to the sensors without delay. The paper's exact 12 ms feedback delay (not a
multiple of the 10 ms control step) is the master's job: ``tedhr run --backend fmu`` steps
the plant at the delayed sampling instants t_k - t_f and feeds the sensors the state of
that instant. The SSD says so in the descriptions of the feedback connections and in a
``org.tedhr-fmu.timing`` annotation of the system. The default experiment is 0-60 s with a
fixed step of 1/rate = 0.01 s (also as the libcosim ``com.opensimulationplatform``
annotation, so libcosim picks the step up).

Validation (:func:`validate`) uses lxml and the official SSP 1.0 XML schemas vendored in
``fmus/ssp_schema/`` (BSD licence, see the folder's README); the export validates when
lxml is installed, and exporting and parsing otherwise need only the standard library.
"""

from __future__ import annotations

import argparse
import datetime
import sys
import tempfile
import zipfile
from pathlib import Path
from typing import Any, NamedTuple
from xml.etree import ElementTree as ET
from tedhr_fmu.signals import CONTROLLER_INPUTS, INPUT, MEASUREMENT, REFERENCE, STATE, WIND

import tedhr_fmu

from .ssp_bindings import carrying_bindings
from .ssp_read import (NS, SCHEMA_DIR, SCHEMAS, SSD_NAME, Connection, SspError, Wiring, _q, read_components,  # noqa: F401
                       read_connections, read_parameters, read_ssd, validate)
from .units import UNITS

CONTROLLERS = ("fc", "hc", "hcplus")
CONTROLLER_MODEL = {"fc": "TedhrFC", "hc": "TedhrHC", "hcplus": "TedhrHC"}
CONTROLLER_PARAMETERS: dict[str, dict[str, Any]] = {"fc": {}, "hc": {}, "hcplus": {"rate_feedforward": True}}
"""Parameter bindings of the controller component per controller (HC+ is TedhrHC with rate feed-forward)."""

_LABEL = {"fc": "FC", "hc": "HC", "hcplus": "HC+"}
COMPONENTS = ("reference", "sensors", "controller", "plant", "wind")
_MODELS = {"reference": "TedhrReference", "sensors": "TedhrSensors", "plant": "TedhrPlant", "wind": "TedhrWind"}

FEEDBACK = ("plant", "sensors")
"""The connections between these two components carry the delayed feedback (see the module doc)."""

_MEASURED_AS = dict(zip(MEASUREMENT.names, CONTROLLER_INPUTS.names))
WIRING: tuple[tuple[str, str, str, str], ...] = (
    *(("reference", s, "controller", s) for s in REFERENCE.names),
    *(("sensors", s, "controller", _MEASURED_AS[s]) for s in MEASUREMENT.names),
    *(("controller", s, "plant", s) for s in INPUT.names),
    *(("plant", s, "sensors", s) for s in STATE.names),
    *(("plant", s, "wind", s) for s in STATE.names[:2]),
    *(("wind", s, "plant", s) for s in WIND.names),
)
"""The closed loop signal by signal: (start component, output, end component, input)."""

_DELAY_NOTE = ("feedback: the paper's 12 ms delay (TimingParams.delay, exact, not rounded to the control step) "
               "is not part of SSP 1.0; a plain SSP master connects it without delay, the tedhr orchestrator "
               "steps the plant at the delayed sampling instants")


class Variable(NamedTuple):
    name: str
    causality: str
    type: str
    unit: str | None
    description: str


# ---------------------------------------------------------------------- FMUs
def model_of(component: str, controller: str) -> str:
    if controller not in CONTROLLERS:
        raise SspError(f"unknown controller {controller!r}; choose one of {', '.join(CONTROLLERS)}")
    return CONTROLLER_MODEL[controller] if component == "controller" else _MODELS[component]


def fmu_variables(fmu: str | Path) -> list[Variable]:
    """The model variables of a built FMU, in model-description order."""
    try:
        with zipfile.ZipFile(fmu) as z:
            root = ET.fromstring(z.read("modelDescription.xml"))
    except (OSError, KeyError, zipfile.BadZipFile, ET.ParseError) as e:
        raise SspError(f"cannot read the model description of {fmu}: {e}") from None
    out = []
    for sv in root.iter("ScalarVariable"):
        kind = next(c for c in sv if c.tag in ("Real", "Integer", "Boolean", "String", "Enumeration"))
        out.append(Variable(sv.get("name"), sv.get("causality", "local"), kind.tag, kind.get("unit"),
                            sv.get("description", "")))
    return out


def _signal(variables: dict[str, Variable], name: str) -> list[str]:
    """The scalar names of a signal: ``name`` or ``name[1]`` .. ``name[n]``."""
    if name in variables:
        return [name]
    out, i = [], 1
    while f"{name}[{i}]" in variables:
        out.append(f"{name}[{i}]")
        i += 1
    return out


def _expand(controller: str, variables: dict[str, dict[str, Variable]]) -> list[Connection]:
    conns = []
    for a, out, b, inp in WIRING:
        src, dst = _signal(variables[a], out), _signal(variables[b], inp)
        ma, mb = model_of(a, controller), model_of(b, controller)
        if not src or len(src) != len(dst):
            raise SspError(f"{a}.{out} ({ma}, {len(src)} scalars) cannot feed {b}.{inp} ({mb}, {len(dst)} scalars): "
                           "rebuild the FMUs")
        for s, d in zip(src, dst):
            vs, vd = variables[a][s], variables[b][d]
            if vs.causality != "output" or vd.causality != "input" or vs.type != vd.type or vs.unit != vd.unit:
                raise SspError(f"{a}.{s} ({vs.causality} {vs.type} [{vs.unit}]) cannot feed {b}.{d} "
                               f"({vd.causality} {vd.type} [{vd.unit}])")
            conns.append(Connection(a, s, b, d))
    return conns


# ---------------------------------------------------------------------- writing
def _sub(parent: ET.Element, prefix: str, tag: str, **attrs) -> ET.Element:
    return ET.SubElement(parent, _q(prefix, tag), {k: str(v) for k, v in attrs.items() if v is not None})


def _value_text(kind: str, value: Any) -> str:
    if kind == "Real":
        return repr(float(value))
    if kind == "Integer":
        if isinstance(value, str):
            value = int(value)
        if isinstance(value, bool) or int(value) != value:
            raise ValueError(f"{value!r} is not an integer")
        return str(int(value))
    if kind == "Boolean":
        if isinstance(value, str):
            if value.lower() not in ("true", "false", "1", "0"):
                raise ValueError(f"{value!r} is not a boolean")
            return "true" if value.lower() in ("true", "1") else "false"
        return "true" if value else "false"
    return str(value)


def _scalar_bindings(component: str, params: dict[str, Any],
                     variables: dict[str, Variable]) -> list[tuple[Variable, str]]:
    """The bindings ``params`` of ``component`` scalar by scalar (vectors as ``name[1..n]``), each with
    the text of its value; an unknown name or a value of the wrong type is an :class:`SspError`."""
    out = []
    for name, value in params.items():
        scalars = ([(name, value)] if not isinstance(value, (tuple, list))
                   else [(f"{name}[{i + 1}]", x) for i, x in enumerate(value)])
        for sname, x in scalars:
            var = variables.get(sname)
            if var is None or var.causality not in ("parameter", "input"):
                raise SspError(f"component {component} has no parameter {sname!r}")
            try:
                out.append((var, _value_text(var.type, x)))
            except (TypeError, ValueError) as e:
                raise SspError(f"parameter {component}.{sname} ({var.type}): {e}") from None
    return out


def _typed(kind: str, text: str) -> Any:
    """The value of an SSD value text as Python (and JSON) has it: what a master that applies it sets."""
    return {"Real": float, "Integer": int, "Boolean": lambda s: s == "true"}.get(kind, str)(text)


def _parameter_set(parent: ET.Element, component: str, params: dict[str, Any], variables: dict[str, Variable]):
    binding = _sub(_sub(parent, "ssd", "ParameterBindings"), "ssd", "ParameterBinding")
    pset = _sub(_sub(binding, "ssd", "ParameterValues"), "ssv", "ParameterSet", version="1.0",
                name=f"{component}-parameters")
    plist = _sub(pset, "ssv", "Parameters")
    for var, text in _scalar_bindings(component, params, variables):
        _sub(_sub(plist, "ssv", "Parameter", name=var.name), "ssv", var.type, value=text,
             unit=var.unit if var.type == "Real" else None)


def _component_variables(controller: str, fmu_dir: Path) -> dict[str, dict[str, Variable]]:
    """``{component: {variable name: Variable}}`` of the loop's FMUs in ``fmu_dir``."""
    out = {}
    for c in COMPONENTS:
        path = fmu_dir / f"{model_of(c, controller)}.fmu"
        if not path.is_file():
            raise SspError(f"missing {path}; build the FMUs with `tedhr build-fmus --out {fmu_dir}`")
        out[c] = {v.name: v for v in fmu_variables(path)}
    return out


def component_bindings(controller: str, parameters: dict[str, dict[str, Any]] | None = None
                       ) -> dict[str, dict[str, Any]]:
    """The parameter bindings of every component: ``parameters`` over the controller's own
    (:data:`CONTROLLER_PARAMETERS`); an unknown component is an :class:`SspError`."""
    model_of("controller", controller)  # an unknown controller is named first
    unknown = set(parameters or {}) - set(COMPONENTS)
    if unknown:
        raise SspError(f"unknown component(s) {sorted(unknown)}; the components are {', '.join(COMPONENTS)}")
    bindings = {c: dict((parameters or {}).get(c, {})) for c in COMPONENTS}
    bindings["controller"] = {**CONTROLLER_PARAMETERS[controller], **bindings["controller"]}
    return bindings


def system_structure(controller: str, fmu_dir: str | Path,
                     parameters: dict[str, dict[str, Any]] | None = None) -> bytes:
    """``SystemStructure.ssd`` of the closed loop with ``controller``, from the FMUs in ``fmu_dir``.

    ``parameters`` adds parameter bindings ``{component: {name: value}}`` (vectors as tuples)
    on top of the controller's (:data:`CONTROLLER_PARAMETERS`).
    """
    from tedhr_fmu.params import TimingParams
    fmu_dir = Path(fmu_dir)
    models = {c: model_of(c, controller) for c in COMPONENTS}
    bindings = component_bindings(controller, parameters)
    variables = _component_variables(controller, fmu_dir)
    conns = _expand(controller, variables)
    timing = TimingParams()

    for p, uri in NS.items():
        ET.register_namespace(p, uri)
    root = ET.Element(_q("ssd", "SystemStructureDescription"), {
        "version": "1.0", "name": f"tedhr-closed-loop-{controller}",
        "description": f"TedHR closed loop with the {_LABEL[controller]} controller: reference, sensors, "
                       "controller, plant and wind FMUs (FMI 2.0 co-simulation, pythonfmu)",
        "author": "tedhr-fmu", "fileversion": tedhr_fmu.__version__, "license": "MIT",
        "generationTool": f"tedhr export-ssp {tedhr_fmu.__version__}",
        "generationDateAndTime": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")})
    system = _sub(root, "ssd", "System", name="TedhrClosedLoop",
                  description="TedHR hexarotor trajectory tracking: the controller samples the measured state at "
                              f"{timing.rate:g} Hz and holds u; the plant integrates between communication points. "
                              "The plant -> sensors feedback has a 12 ms delay in the paper that a plain SSP master "
                              "does not apply (see the org.tedhr-fmu.timing annotation).")
    elements = _sub(system, "ssd", "Elements")
    used_units: set[str] = set()
    for c in COMPONENTS:
        comp = _sub(elements, "ssd", "Component", name=c, type="application/x-fmu-sharedlibrary",
                    source=f"resources/{models[c]}.fmu", implementation="CoSimulation")
        connectors = _sub(comp, "ssd", "Connectors")
        for v in variables[c].values():
            if v.causality not in ("input", "output"):
                continue
            conn = _sub(connectors, "ssd", "Connector", name=v.name, kind=v.causality, description=v.description)
            _sub(conn, "ssc", v.type, unit=v.unit if v.type == "Real" else None)
            if v.unit:
                used_units.add(v.unit)
        if bindings[c]:
            _parameter_set(comp, c, bindings[c], variables[c])
    connections = _sub(system, "ssd", "Connections")
    for k in conns:
        _sub(connections, "ssd", "Connection", startElement=k.start_element, startConnector=k.start_connector,
             endElement=k.end_element, endConnector=k.end_connector,
             description=_DELAY_NOTE if (k.start_element, k.end_element) == FEEDBACK else None)
    ann = _sub(_sub(system, "ssd", "Annotations"), "ssc", "Annotation", type="org.tedhr-fmu.timing")
    _sub(ann, "tedhr", "Timing", controllerRate=repr(float(timing.rate)), feedbackDelay=repr(float(timing.delay)),
         feedbackFrom=FEEDBACK[0], feedbackTo=FEEDBACK[1],
         description=f"The controller and sensors must be stepped with h = 1/controllerRate. The {FEEDBACK[0]} -> "
                     f"{FEEDBACK[1]} connections are delayed by feedbackDelay [s] in the paper's loop; a plain SSP "
                     "master connects them without delay. The exact delay needs a master that can step the plant "
                     "at the delayed instants t_k - feedbackDelay (the tedhr orchestrator does).")
    units = _sub(root, "ssd", "Units")
    for name in sorted(used_units):
        base, _ = UNITS[name]
        unit = _sub(units, "ssc", "Unit", name=name)
        _sub(unit, "ssc", "BaseUnit", **{k: (repr(float(v)) if k in ("factor", "offset") else int(v))
                                         for k, v in base.items()})
    exp = _sub(root, "ssd", "DefaultExperiment", startTime=repr(0.0), stopTime=repr(float(timing.duration)))
    osp = _sub(_sub(exp, "ssd", "Annotations"), "ssc", "Annotation", type="com.opensimulationplatform")
    _sub(_sub(osp, "osp", "Algorithm"), "osp", "FixedStepAlgorithm", baseStepSize=repr(float(timing.dt)))
    ET.indent(root, space="  ")
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def has_validator() -> bool:
    """Whether :func:`validate` can run (lxml is installed)."""
    try:
        import lxml.etree  # noqa: F401
    except ImportError:
        return False
    return True


def profile_bindings(profile, controller: str) -> dict[str, dict[str, Any]]:
    """Parameter bindings that give the plant and the controller a profile's vehicle and gains (only the
    fields the profile sets; vectors in full, e.g. the 9 entries of the inertia)."""
    vehicle = {k: v for k, v in profile.vehicle_params().to_dict().items() if k in profile.vehicle}
    gains = ({k: v for k, v in profile.fc_gains().to_dict().items() if k in profile.fc} if controller == "fc" else
             {k: v for k, v in profile.hc_gains().to_dict().items() if k in profile.hc})
    return {"plant": vehicle, "controller": {**vehicle, **gains}}


def export_ssp(controller: str, out: str | Path | None = None, fmu_dir: str | Path | None = None,
               parameters: dict[str, dict[str, Any]] | None = None, check: bool | None = None,
               profile=None) -> Path:
    """Write the SSP package of the closed loop; the FMUs are built afresh unless ``fmu_dir`` is given.

    ``profile`` (a :class:`~tedhr_fmu.profiles.Profile`): the plant and controller get its vehicle and
    gains as parameter bindings (under ``parameters``, which win).

    The FMUs in the package carry every binding of their component as start values
    (:func:`carrying_bindings`), so a master that ignores the SSD's bindings (fmpy's ``simulate_ssp``
    applies only a ``parameter_set`` it is given) flies the same loop as one that applies them. The
    FMUs of ``fmu_dir`` are left as they are.

    The SSD is validated against the SSP 1.0 schemas first when ``check`` is true, or, by
    default (None), when lxml is installed; an invalid SSD is not written.
    """
    if check is None:
        check = has_validator()
    from .build import DEFAULT_OUT, build_all
    out = Path(out) if out is not None else DEFAULT_OUT / f"TedhrClosedLoop_{controller}.ssp"
    if out.is_dir():
        raise SspError(f"--out {out} is a folder; give the package's file name, e.g. {out / f'loop_{controller}.ssp'}")
    models = sorted({model_of(c, controller) for c in COMPONENTS})
    with tempfile.TemporaryDirectory(prefix="tedhr_ssp_") as tmp:
        if fmu_dir is None:
            fmu_dir = Path(tmp)
            build_all(fmu_dir, models, profile)
        if profile is not None:
            base = profile_bindings(profile, controller)
            parameters = {c: {**base.get(c, {}), **(parameters or {}).get(c, {})}
                          for c in set(base) | set(parameters or {})}
        ssd = system_structure(controller, fmu_dir, parameters)
        if check:
            problems = validate(ssd)
            if problems:
                raise SspError("the SSD does not validate against the SSP 1.0 schema: " + "; ".join(problems))
        sources = {m: Path(fmu_dir) / f"{m}.fmu" for m in models}
        variables = _component_variables(controller, Path(fmu_dir))
        for c, params in component_bindings(controller, parameters).items():
            if params:
                m = model_of(c, controller)
                values = {var.name: _typed(var.type, text) for var, text in _scalar_bindings(c, params, variables[c])}
                sources[m] = carrying_bindings(sources[m], c, values, Path(tmp) / "carrying" / f"{m}.fmu")
        part = out.with_name(out.name + ".part")
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
            with zipfile.ZipFile(part, "w", zipfile.ZIP_DEFLATED) as z:
                z.writestr(SSD_NAME, ssd)
                for m in models:
                    z.write(sources[m], f"resources/{m}.fmu")
            part.replace(out)
        except OSError as e:  # an unwritable folder, a full disk: no half-written package left behind
            if part.is_file():
                part.unlink()
            raise SspError(f"cannot write {out}: {e.strerror or e}") from None
    return out


# ---------------------------------------------------------------------- reading
# ---------------------------------------------------------------------- command line
def _parse_param(text: str) -> tuple[str, str, Any]:
    try:
        target, value = text.split("=", 1)
        component, name = target.split(".", 1)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected COMPONENT.NAME=VALUE, e.g. sensors.enabled=false") from None
    return component, name, value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--controller", required=True, choices=CONTROLLERS)
    parser.add_argument("--out", default=None, help="SSP file (default fmus/build/TedhrClosedLoop_<controller>.ssp)")
    parser.add_argument("--fmus", default=None, metavar="DIR",
                        help="take the built FMUs from DIR (default: build them afresh)")
    parser.add_argument("--param", action="append", default=[], type=_parse_param, metavar="COMPONENT.NAME=VALUE",
                        help="an extra parameter binding, e.g. sensors.enabled=false or wind.w20=10 (repeatable); "
                             "the packaged FMU carries it as its start value too")
    parser.add_argument("--profile", default=None, metavar="NAME|FILE",
                        help="bind a profile's vehicle and gains (built-in name or TOML file) to the plant and the "
                             "controller; the packaged FMUs carry them as start values too")


def run(args: argparse.Namespace) -> int:
    params: dict[str, dict[str, Any]] = {}
    for component, name, value in args.param:
        params.setdefault(component, {})[name] = value
    if not has_validator():
        print("tedhr export-ssp: note: lxml is not installed, the SSD is not validated against the SSP 1.0 "
              "schema (pip install lxml)", file=sys.stderr)
    from tedhr_fmu.profiles import ProfileError, load_profile
    try:
        profile = load_profile(args.profile) if args.profile else None
        print(export_ssp(args.controller, args.out, args.fmus, params, profile=profile))
    except (SspError, ProfileError) as e:
        print(f"tedhr export-ssp: error: {e}", file=sys.stderr)
        return 2
    return 0


# ---------------------------------------------------------------------- the orchestrator's view
def check_system(source: str | Path | bytes, controller: str) -> None:
    """Fail unless the SSD's components are the models of ``controller``'s loop with its bindings."""
    comps = read_components(source)
    want = {c: f"resources/{model_of(c, controller)}.fmu" for c in COMPONENTS}
    if comps != want:
        raise SspError(f"the SSP's components {comps} are not the {_LABEL[controller]} loop {want}")
    got = read_parameters(source)
    want_params = {"controller": CONTROLLER_PARAMETERS[controller]} if CONTROLLER_PARAMETERS[controller] else {}
    if got != want_params:
        raise SspError(f"the SSP binds parameters {got}; the orchestrator takes parameters from the scenario and "
                       f"applies only the {_LABEL[controller]} loop's own {want_params}")
