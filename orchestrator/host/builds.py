"""The built FMUs a flight uses: where they are, whether they are fit to use, and their rebuild.

:func:`ensure_fmus` gives the folder of the six FMUs: an explicit one must hold usable FMUs; the
default one (``$TEDHR_FMU_DIR``, else ``fmus/build``) is built or rebuilt when an FMU is missing,
stale (it carries other code than this installation) or damaged, under a file lock so that the
processes of a campaign neither race nor see half a file (:func:`fmu_problem` says what is wrong).
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import NamedTuple
from xml.etree import ElementTree as ET

MODELS = ("TedhrPlant", "TedhrWind", "TedhrReference", "TedhrSensors", "TedhrFC", "TedhrHC")


class FmuMissing(RuntimeError):
    """An FMU is missing or unusable; the message names it and what to do."""


FMU_DIR_ENV = "TEDHR_FMU_DIR"
"""The folder of built FMUs used when none is given (default ``fmus/build``); unlike an explicit
``--fmu-dir`` it is (re)built when missing or stale, like the default one."""


def default_fmu_dir() -> Path:
    """``$TEDHR_FMU_DIR`` if set, else ``fmus/build`` of the installed package."""
    import os
    env = os.environ.get(FMU_DIR_ENV, "").strip()
    if env:
        return Path(env).expanduser().resolve()
    from tedhr_fmu import fmus
    return Path(fmus.__file__).resolve().parent / "build"


class Variable(NamedTuple):
    """A variable as its FMU's modelDescription.xml declares it."""
    name: str
    valueReference: int | str  # the text when it is not a number (fmu_problem reports it)
    causality: str
    variability: str
    type: str  # Real, Integer, Boolean or String


class Description(NamedTuple):
    """What the host reads of an FMI 2.0 modelDescription.xml: the GUID, the co-simulation model
    identifier and the variables in their order."""
    guid: str | None
    model: str | None
    variables: tuple[Variable, ...]


def read_description(xml: bytes) -> Description:
    """:class:`Description` of the text of a modelDescription.xml (the standard library's XML parser:
    the host reads three things of its own FMUs, and fmpy's reader would load lxml into every worker
    for them, some 4 MB of its memory, besides reading the file a second time after the check)."""
    md = ET.fromstring(xml)
    cs = md.find("CoSimulation")
    out = []
    for sv in md.iter("ScalarVariable"):
        kind = next((c.tag for c in sv if c.tag in ("Real", "Integer", "Boolean", "String")), None)
        vr = sv.get("valueReference", "")
        out.append(Variable(sv.get("name"), int(vr) if vr.isdigit() else vr, sv.get("causality", "local"),
                            sv.get("variability", "continuous"), kind))
    return Description(md.get("guid"), cs.get("modelIdentifier") if cs is not None else None, tuple(out))


def _expected_variables(model: str) -> tuple:
    """(name, valueReference, causality, variability, type) of every variable the slave class of
    ``model`` in this process declares: what the FMU's modelDescription.xml must say."""
    if model not in _EXPECTED:
        from tedhr_fmu.fmus import slaves
        slave = getattr(slaves, model)(instance_name="check", declared_only=True)
        _EXPECTED[model] = tuple((v.name, int(v.value_reference), v.causality.name, v.variability.name,
                                  type(v).__name__) for v in slave.vars.values())
    return _EXPECTED[model]


_EXPECTED: dict[str, tuple] = {}


def fmu_problem(fmu: Path) -> str | None:
    """None when ``fmu`` is fit to use, else what is wrong with it, in words.

    Checked before an FMU is used, besides the code hash of its manifest: a readable zip with
    only relative member paths, a modelDescription.xml whose model identifier is the file's
    model, whose GUID is the one the build wrote into the manifest and whose variables (names,
    valueReferences, causality, variability, type) are those the slave class declares (a
    description with swapped valueReferences would otherwise run, wrongly), and a binary for
    this platform."""
    from tedhr_fmu.fmus import native
    from tedhr_fmu.fmus.stamp import MANIFEST, installed_roots, package_hashes
    model = fmu.stem
    try:
        with zipfile.ZipFile(fmu) as z:
            names = z.namelist()
            bad = [n for n in names if n.startswith(("/", "\\")) or ".." in Path(n).parts or ":" in n.split("/")[0]]
            if bad:
                return f"{fmu.name} holds a file outside the FMU's folder ({bad[0]!r}): refused, not extracted"
            manifest = json.loads(z.read(f"resources/{MANIFEST}"))
            md = read_description(z.read("modelDescription.xml"))
            lib = f"binaries/{native.platform_folder()}/{model}.so"
            if lib not in names or z.getinfo(lib).file_size == 0:
                return f"{fmu.name} has no binary {lib} for this platform"
    except KeyError as e:
        return f"{fmu.name} lacks {e.args[0]}" if e.args else f"{fmu.name} is incomplete"
    except (OSError, zipfile.BadZipFile, ValueError, ET.ParseError) as e:
        return f"{fmu.name} is not a readable FMU ({e})"
    here = package_hashes(installed_roots())
    for name, h in here.items():
        if manifest.get("packages", {}).get(name, {}).get("hash") != h:
            return f"{fmu.name} carries other {name} code than this installation (out of date)"
    if md.model != model:
        return f"{fmu.name}: modelIdentifier {md.model!r} in modelDescription.xml, expected {model!r}"
    if manifest.get("guid") != md.guid:
        return (f"{fmu.name}: modelDescription.xml guid {md.guid!r} is not the build's "
                f"{manifest.get('guid')!r} (the description was replaced or edited)")
    if model not in MODELS:
        return f"{fmu.name}: unknown model {model!r}; known: {', '.join(MODELS)}"
    got = tuple(tuple(v) for v in md.variables)
    want = _expected_variables(model)
    if got != want:
        diff = next((f"{g} instead of {w}" for g, w in zip(got, want) if g != w),
                    f"{len(got)} variables instead of {len(want)}")
        return f"{fmu.name}: its model description does not match its code ({diff})"
    return None


def _problems(d: Path) -> dict[str, str]:
    """What is wrong with each model's FMU in ``d`` (:func:`fmu_problem`), the usable ones left out."""
    found = {m: f"{m}.fmu is missing" if not (d / f"{m}.fmu").is_file() else fmu_problem(d / f"{m}.fmu")
             for m in MODELS}
    return {m: p for m, p in found.items() if p}


def _why(problems: dict[str, str]) -> str:
    """The build notice's words for what is wrong (``problems``: :func:`_problems`)."""
    if len(problems) == len(MODELS) and all(p.endswith(" is missing") for p in problems.values()):
        return "building the FMUs (first use)"
    if any(p.endswith("(out of date)") for p in problems.values()):
        return "rebuilding the FMUs (the code changed)"
    if len(problems) == 1:
        return f"rebuilding the FMUs ({next(iter(problems.values()))})"
    return f"rebuilding the FMUs ({len(problems)} of them are missing or unusable)"


def _rebuild(d: Path) -> None:
    """Build the FMUs of ``d`` that are missing or unusable, under a file lock, through a temporary
    folder and atomic renames, so that concurrent processes (Dask workers on one machine) neither race
    nor see half a file.

    A build says so on stderr (unless :func:`~tedhr_fmu.orchestrator.host.progress.notices_quiet`): why
    (first use, the code changed, ...), one line per FMU as it is built with the seconds it took, and
    the total; nothing when another process built them meanwhile."""
    import fcntl
    import os
    import tempfile
    import time

    from tedhr_fmu.fmus.build import build_all

    from .progress import Progress, notices_quiet
    d.mkdir(parents=True, exist_ok=True)
    note = Progress("FMUs", quiet=notices_quiet(), delay=0.0)
    with open(d / ".build.lock", "w") as lock:
        waited = False
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            waited = True
            note.line(f"tedhr: waiting for another process that builds the FMUs in {d}")
            fcntl.flock(lock, fcntl.LOCK_EX)
        problems = _problems(d)
        if not problems:  # another process built them while we waited
            if waited:
                note.line(f"tedhr: the FMUs in {d} are built ({note.elapsed():.1f} s)")
            return
        todo = [m for m in MODELS if m in problems]
        note.total = len(todo)
        note.line(f"tedhr: {_why(problems)} in {d}")
        t0 = last = time.perf_counter()

        def built(path: Path) -> None:
            nonlocal last
            os.replace(path, d / Path(path).name)
            now, k = time.perf_counter(), todo.index(Path(path).stem) + 1
            note.line(f"  {Path(path).name} ({k}/{len(todo)}) ... {now - last:.1f} s")
            last = now
            note.count(k, f"{todo[k]}.fmu" if k < len(todo) else "")

        with tempfile.TemporaryDirectory(prefix=".build-", dir=d) as tmp:
            note.count(0, f"{todo[0]}.fmu")
            build_all(Path(tmp), names=todo, on_built=built)
        note.done(f"tedhr: {len(todo)} FMU(s) built in {time.perf_counter() - t0:.1f} s", bar=False)


def ensure_fmus(fmu_dir: Path | None) -> Path:
    """The folder of built FMUs: ``fmu_dir``, else :func:`default_fmu_dir`, which is (re)built
    (:func:`_rebuild`, with a notice on stderr) when FMUs are missing or stale."""
    explicit = fmu_dir is not None
    d = Path(fmu_dir) if explicit else default_fmu_dir()
    stale = _problems(d)
    if stale and not explicit:
        _rebuild(d)
        stale = _problems(d)
    if stale:
        raise FmuMissing(f"unusable FMU(s) in {d}: {'; '.join(stale.values())}; "
                         f"build them with `tedhr build-fmus --out {d}`")
    return d
