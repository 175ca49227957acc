"""tedhr_fmu: physics and control core of the TedHR co-simulation suite.

Everything here is plain numpy/scipy and knows nothing of FMI, MAVLink or Dask;
the FMUs, the orchestrator and the MAVLink bridge are thin adapters over it.
"""

from pathlib import Path as _Path

__version__ = "0.1.0"

# In a checkout the sub-packages fmus, orchestrator and mavlink_bridge live in the repository's
# top-level folders (an installed wheel has them inside this package; an editable install maps them):
# with src/ on sys.path and nothing installed, tedhr_fmu.<name> is found there too.
_ROOT = _Path(__file__).resolve().parents[2]
if (_ROOT / "orchestrator" / "__init__.py").is_file() and (_ROOT / "src" / "tedhr_fmu").is_dir():
    __path__.append(str(_ROOT))  # type: ignore[name-defined]  # noqa: F821 - a package's own __path__
