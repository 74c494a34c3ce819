"""ssao-service: ambient occlusion, normal and depth images of a triangle mesh over HTTP."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path

__version__ = "0.1.0"

NUMBA_FALLBACK = "ssao-numba-cache"  # the cache's folder in the temp folder, where Numba has no other


def _writable(path: Path) -> bool:
    """Whether ``path`` could be made and written: its nearest existing folder is writable."""
    for folder in (path, *path.parents):
        if folder.exists():
            return folder.is_dir() and os.access(folder, os.W_OK)
    return False


def numba_cache_dir(
    package: Path, user_cache: Path, temp: Path, writable: Callable[[Path], bool] = _writable
) -> str | None:
    """Where Numba should cache the service's compiled kernels (``cache=True``), if not where it looks itself:
    beside their sources (``package``) or in the user's cache folder. A read-only root filesystem (deploy/k8s:
    readOnlyRootFilesystem, /tmp the one writable folder) has neither, and Numba then refused at import every
    module with a kernel ("cannot cache function ...: no locator available"): the server could not start.
    None where Numba finds a place."""
    if writable(package) or writable(user_cache):
        return None
    return str(temp / NUMBA_FALLBACK)


if not os.environ.get("NUMBA_CACHE_DIR"):  # before any module imports Numba: it reads this once
    _user = Path(os.environ.get("XDG_CACHE_HOME") or Path(os.environ.get("HOME") or "/") / ".cache") / "numba"
    _chosen = numba_cache_dir(Path(__file__).resolve().parent, _user, Path(tempfile.gettempdir()))
    if _chosen is not None:
        os.environ["NUMBA_CACHE_DIR"] = _chosen
