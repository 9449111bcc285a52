"""Tables cached in memory and on disk.

Disk layout: <cache dir>/<package version>/<name>-<key>.npz. The cache dir is
$CONEFMU_CACHE_DIR if set, else the platform cache directory ($XDG_CACHE_HOME/conefmu or
~/.cache/conefmu; %LOCALAPPDATA%\\conefmu on Windows). Files are written to a temporary name
and renamed, so two processes building the same table never read a half-written file; a file
that does not load is rebuilt with a warning; a cache directory that cannot be written is
skipped with a warning (the table is still built and used).
"""

from __future__ import annotations

import os
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np

from .._version import __version__

__all__ = ["cache_dir", "load_or_build", "TABLE_FORMAT"]

# Part of every file name: bump it whenever the content of a table changes, so that tables
# written by older code in the same package version are not reused.
TABLE_FORMAT = "t1"


def cache_dir() -> Path:
    env = os.environ.get("CONEFMU_CACHE_DIR")
    if env:
        base = Path(env)
    elif sys.platform == "win32":
        base = Path(os.environ.get("LOCALAPPDATA", Path.home())) / "conefmu"
    else:
        base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "conefmu"
    return base / __version__


def load_or_build(name: str, key: str, build, required=(), check=None) -> dict:
    """The arrays stored under (name, key), built by `build()` -> dict of arrays if absent;
    a file lacking one of the `required` arrays, or whose arrays `check(arrays)` rejects (by
    raising ValueError: wrong shape, non-finite values), counts as corrupt."""
    key = f"{key}-{TABLE_FORMAT}"
    path = cache_dir() / f"{name}-{key}.npz"
    if os.environ.get("CONEFMU_NO_DISK_CACHE"):
        return build()
    if path.exists():
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {k: data[k] for k in data.files}
            missing = [k for k in required if k not in arrays]
            if missing:
                raise ValueError(f"missing arrays {missing}")
            if arrays.get("_key", np.array("")).item() != key:
                raise ValueError("key mismatch")
            arrays.pop("_key")
            if check is not None:
                check(arrays)
            return arrays
        except Exception as exc:  # corrupt, truncated or foreign file: rebuild it
            warnings.warn(f"conefmu: cache file {path} is unreadable ({exc}); rebuilding it",
                          RuntimeWarning, stacklevel=2)
    arrays = build()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.stem, suffix=".tmp")
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, _key=np.array(key), **arrays)
        os.replace(tmp, path)
    except OSError as exc:
        warnings.warn(f"conefmu: cannot write the table cache in {path.parent} ({exc}); "
                      "set CONEFMU_CACHE_DIR to a writable folder", RuntimeWarning, stacklevel=2)
        try:
            os.unlink(tmp)
        except (OSError, UnboundLocalError):
            pass
    return arrays
