"""dpp.pipeline: the domain model and offline stages. Pure computation, no file I/O.

Importing the package makes numba's kernel cache follow the whole package
(pipeline/kernelcache.py): without numba loaded yet, through numba's own setting
NUMBA_CACHE_LOCATOR_CLASSES (unless the environment sets it), so importing pipeline
does not import numba; with numba loaded, directly."""

import os as _os
import sys as _sys

PACKAGE_LOCATORS = ",".join(["pipeline.kernelcache.UserProvidedLocator", "pipeline.kernelcache.InTreeLocator",
                             "pipeline.kernelcache.UserWideLocator", "numba.core.caching.IPythonCacheLocator",
                             "numba.core.caching.ZipCacheLocator"])
"""numba's cache locators in the order numba tries them, the package's variants first."""

if "numba" in _sys.modules:
    from .kernelcache import install as _install

    _install()
else:
    _os.environ.setdefault("NUMBA_CACHE_LOCATOR_CLASSES", PACKAGE_LOCATORS)
