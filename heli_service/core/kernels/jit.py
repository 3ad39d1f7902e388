"""The one decorator every kernel is compiled with, and where numba caches what it compiles.

numba's on-disk cache notices a change only in the file that defines the cached function: a
loop in :mod:`.loop` that calls a law in :mod:`.seed` kept its old machine code after the
law was edited (``../shared/notes/numba-dask.md``, measured). So the cache lives in a folder
named by a digest of every kernel module's source: an edit anywhere here is a new folder,
compiled afresh, and nothing compiled from older source is ever loaded.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numba

KERNELS = Path(__file__).parent


def source_digest(folder: Path = KERNELS) -> str:
    """A digest of the source of every module in ``folder`` (file names and contents)."""
    digest = hashlib.sha256()
    for path in sorted(folder.glob("*.py")):
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def cache_dir() -> Path:
    """Where the kernels' compiled code is cached: ``NUMBA_CACHE_DIR`` (or this package's
    ``__pycache__``), then the folder of :func:`source_digest`."""
    base = os.environ.get("NUMBA_CACHE_DIR") or str(KERNELS / "__pycache__" / "numba")
    return Path(base) / source_digest()


# before the first @jit below: each dispatcher picks its cache folder when it is decorated
numba.config.CACHE_DIR = str(cache_dir())  # type: ignore[attr-defined]

#: nopython, cached on disk in :func:`cache_dir`
jit = numba.njit(cache=True)
#: the same, with ``numba.prange`` loops run on numba's threads
jit_parallel = numba.njit(cache=True, parallel=True)
