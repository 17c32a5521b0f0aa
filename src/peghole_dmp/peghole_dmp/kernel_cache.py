"""Numba's on-disk kernel cache, kept honest across modules.

Why this exists: numba keys a cached kernel on its own source file only (the cache index
records that file's stamp). A kernel that calls kernels of another module has their code
compiled into it, so an edit there leaves the cached caller running the old code until its own
file changes (numba's cache does not track dependencies; numba issue #6845). Call
:func:`drop_stale_cache` at the top of a kernel module, before its ``@numba.njit(cache=True)``
definitions, with the modules whose kernels it calls: cache entries of this module older than
any of them are removed, so its kernels compile afresh (once) on this import.

Only the cache beside the source (``__pycache__``, numba's default when it is writable) is
looked at: that is where a source checkout, the place files get edited, keeps it.
"""
from __future__ import annotations

from pathlib import Path

__all__ = ["drop_stale_cache"]


def drop_stale_cache(module_file: str, dependencies: list[str]) -> int:
    """Remove ``module_file``'s numba cache files older than the newest of ``dependencies``.

    Parameters
    ----------
    module_file : str
        The kernel module's ``__file__``.
    dependencies : list of str
        Source files (``__file__``) of the modules whose kernels it calls.

    Returns
    -------
    int
        How many cache files were removed.
    """
    source = Path(module_file).resolve()
    cache_dir = source.parent / "__pycache__"
    if not cache_dir.is_dir():
        return 0
    newest = max(Path(d).resolve().stat().st_mtime for d in dependencies)
    removed = 0
    for entry in cache_dir.glob(f"{source.stem}.*"):
        if entry.suffix not in (".nbi", ".nbc"):
            continue
        try:
            if entry.stat().st_mtime < newest:
                entry.unlink()
                removed += 1
        except FileNotFoundError:  # another process removed it first
            pass
    return removed
