"""numba's kernel cache follows the whole package (pipeline/kernelcache.py): a kernel whose
callee in another file changed is recompiled, where numba's own stamp (the kernel's file
alone) loads the stale machine code."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pipeline
from pipeline import kernelcache

ROOT = Path(pipeline.__file__).resolve().parent
CALLEE = "from numba import njit\n\n\n@njit(cache=True)\ndef g():\n    return {value}\n"
CALLER = "from numba import njit\n\nfrom ._t_callee import g\n\n\n@njit(cache=True)\ndef f():\n    return g()\n"


def _package(tmp: Path) -> Path:
    """A package named pipeline holding the locators and a caller/callee pair of kernels."""
    pkg = tmp / "pipeline"
    pkg.mkdir()
    for name in ("__init__.py", "kernelcache.py"):
        shutil.copy(ROOT / name, pkg / name)
    (pkg / "_t_callee.py").write_text(CALLEE.format(value=1))
    (pkg / "_t_caller.py").write_text(CALLER)
    return pkg


def _run(tmp: Path, locators: str | None) -> int:
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_CACHE")}
    env["PYTHONPATH"] = str(tmp)
    if locators is not None:
        env["NUMBA_CACHE_LOCATOR_CLASSES"] = locators
    out = subprocess.run([sys.executable, "-c", "from pipeline._t_caller import f; print(f())"], env=env, cwd=tmp,
                         capture_output=True, text=True, check=True)
    return int(out.stdout.strip())


def _stale_check(tmp: Path, locators: str | None) -> tuple[int, int]:
    pkg = _package(tmp)
    first = _run(tmp, locators)  # compiles and caches f with g inlined
    (pkg / "_t_callee.py").write_text(CALLEE.format(value=2))  # only the callee's file changes
    return first, _run(tmp, locators)


def test_a_changed_callee_recompiles_its_callers(tmp_path):
    assert _stale_check(tmp_path, None) == (1, 2)  # the package's locators (installed by pipeline/__init__)


def test_numbas_own_stamp_would_load_the_stale_caller(tmp_path):
    # the hazard the package's locators remove: numba's default locators keep f's old code
    defaults = "numba.core.caching.InTreeCacheLocator,numba.core.caching.UserWideCacheLocator"
    assert _stale_check(tmp_path, defaults) == (1, 1)


def test_the_stamp_holds_the_package_digest_and_the_digest_follows_every_file(tmp_path, monkeypatch):
    from pipeline import physics  # a module of kernels
    from numba.core.dispatcher import Dispatcher

    kernel = next(v for v in vars(physics).values() if isinstance(v, Dispatcher) and v._cache.__class__.__name__
                  != "NullCache")
    loc = kernel._cache._impl._locator
    assert isinstance(loc, kernelcache.LOCATORS) and loc.get_source_stamp()[1] == kernelcache.package_digest()
    pkg = _package(tmp_path)
    monkeypatch.setattr(kernelcache, "PACKAGE_DIR", str(pkg))
    kernelcache.package_digest.cache_clear()
    try:
        before = kernelcache.package_digest()
        (pkg / "_t_callee.py").write_text(CALLEE.format(value=3))
        kernelcache.package_digest.cache_clear()
        assert kernelcache.package_digest() != before
    finally:
        kernelcache.package_digest.cache_clear()
