"""numba's kernel cache, invalidated by any change to the package, not only to the
kernel's own file.

numba (``cache=True``) stamps a cached kernel with a hash of the one source file that
defines it. A kernel compiles its callees into itself, so when a callee in another file
changes (a checkout, a rebase, an edit) the caller's cached machine code still holds the
old callee and is loaded as valid: the process runs code that is in no source file.
These locators are numba's own (in-tree ``__pycache__``, ``NUMBA_CACHE_DIR``, the
per-user folder) with one difference for kernels of this package: the stamp also holds
``package_digest()``, a hash of every ``.py`` file of pipeline/, so any change to the
package recompiles its kernels once, and an unchanged package loads them as before.
Files outside the package get numba's stamp unchanged. pipeline/__init__.py installs them
(``PACKAGE_LOCATORS``) through numba's NUMBA_CACHE_LOCATOR_CLASSES, or directly when numba
was imported first. This module imports numba; nothing in it does file I/O beyond
reading the package's sources to hash them.
"""

from __future__ import annotations

import functools
import hashlib
import os

from numba.core import caching

PACKAGE_DIR = os.path.dirname(os.path.abspath(__file__))


@functools.lru_cache(maxsize=1)
def package_digest() -> str:
    """sha256 of the package's sources: every .py file under pipeline/ (relative path and
    bytes, in sorted order); computed once per process."""
    h = hashlib.sha256()
    for root, dirs, files in os.walk(PACKAGE_DIR):
        dirs[:] = sorted(d for d in dirs if d != "__pycache__")
        for name in sorted(f for f in files if f.endswith(".py")):
            path = os.path.join(root, name)
            h.update(os.path.relpath(path, PACKAGE_DIR).encode())
            with open(path, "rb") as fh:
                h.update(hashlib.sha256(fh.read()).digest())
    return h.hexdigest()


def in_package(py_file: str) -> bool:
    return os.path.abspath(py_file).startswith(PACKAGE_DIR + os.sep)


class _PackageStamp:
    """Mixin: the stamp of a kernel of this package also holds the package's digest."""

    def get_source_stamp(self):
        stamp = super().get_source_stamp()
        return (stamp, package_digest()) if in_package(self._py_file) else stamp


class UserProvidedLocator(_PackageStamp, caching.UserProvidedCacheLocator):
    """numba's NUMBA_CACHE_DIR locator with the package stamp."""


class InTreeLocator(_PackageStamp, caching.InTreeCacheLocator):
    """numba's __pycache__ locator with the package stamp."""


class UserWideLocator(_PackageStamp, caching.UserWideCacheLocator):
    """numba's per-user cache folder locator with the package stamp."""


LOCATORS = (UserProvidedLocator, InTreeLocator, UserWideLocator)


def install() -> None:
    """Put the package's locators first in numba's list (numba already imported)."""
    impl = caching.CacheImpl
    if not any(c in impl._locator_classes for c in LOCATORS):
        impl._locator_classes[:0] = list(LOCATORS)


__all__ = ["InTreeLocator", "LOCATORS", "UserProvidedLocator", "UserWideLocator", "install", "package_digest"]
