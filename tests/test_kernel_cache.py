"""numba's cache of compiled kernels never outlives the sources it was compiled from (``_jit.drop_stale_caches``).

numba checks a cached function against its own file only, but a compiled function carries the functions
it calls: two modules, ``outer`` calling ``inner``, ``inner`` edited; with the project's stamp ``outer``
gives the new answer.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from tedhr_fmu import _jit

pytestmark = pytest.mark.skipif(not _jit.ENABLED, reason="numba's cache only")

INIT = """
from pathlib import Path
import os
if os.environ.get("GUARD") == "1":
    from tedhr_fmu._jit import drop_stale_caches
    drop_stale_caches(Path(__file__).resolve().parent)
"""
OUTER = """
from tedhr_fmu._jit import jit
from .inner import g

@jit
def f(x):
    return g(x) + 1.0
"""


def _package(root: Path, inner_value: float) -> None:
    pkg = root / "kpkg"
    pkg.mkdir(exist_ok=True)
    (pkg / "__init__.py").write_text(INIT)
    (pkg / "outer.py").write_text(OUTER)
    # the edit a user makes: another constant, and a size change, so that numba sees inner.py changed
    (pkg / "inner.py").write_text(textwrap.dedent(f"""
        from tedhr_fmu._jit import jit

        @jit
        def g(x):
            return x * {inner_value!r}
        """))


def _f(root: Path, guard: bool) -> float:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(root), *sys.path]), GUARD="1" if guard else "0")
    out = subprocess.run([sys.executable, "-c", "from kpkg.outer import f; print(f(2.0))"], env=env,
                         capture_output=True, text=True, timeout=300, check=True)
    return float(out.stdout)


def test_an_edited_callee_is_compiled_again(tmp_path):
    """With the stamp, an edit of the callee ``inner`` reaches the cached caller ``outer``. Without it,
    numba 0.68.1 (measured here) returned the old 21.0 from outer's cache: it checks a cached function
    against its own file only. That half is not asserted: a later numba may track callees itself."""
    _package(tmp_path, 10.0)
    assert _f(tmp_path, True) == 21.0
    assert list((tmp_path / "kpkg" / "__pycache__").glob("outer.f-*.nbi"))  # cached
    _package(tmp_path, 100.5)
    assert _f(tmp_path, True) == 202.0  # 2 * 100.5 + 1: outer compiled again with the new inner


def test_the_stamp_drops_only_on_a_change(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "__pycache__").mkdir(parents=True)
    (pkg / "a.py").write_text("x = 1\n")
    cached = pkg / "__pycache__" / "a.f-3.py311.nbi"
    cached.write_bytes(b"index")
    assert _jit.drop_stale_caches(pkg) and not cached.exists()  # no stamp yet: nothing is trusted
    cached.write_bytes(b"index")
    assert not _jit.drop_stale_caches(pkg) and cached.exists()  # the same sources: kept
    os.utime(pkg / "a.py", (1, 1))
    assert not _jit.drop_stale_caches(pkg) and cached.exists()  # a touched file, the same contents: kept
    (pkg / "a.py").write_text("x = 2\n")
    assert _jit.drop_stale_caches(pkg) and not cached.exists()
    assert (pkg / "__pycache__" / "tedhr_kernels.stamp").read_text() and not list(pkg.rglob("*.tmp"))
