"""Dibble's DEM core.

Two process-wide settings are made here, before any kernel is compiled or any OpenMP runtime
starts; each gives way to the user's own environment variable.

* ``GOMP_SPINCOUNT`` = 1000.  OpenMP threads (Numba's preferred layer here, see
  :mod:`dem.engine`) that wait at the end of a parallel region spin before they sleep.  GNU
  OpenMP's default spin (300,000 iterations) makes a two-thread run collapse when the cores are
  shared with other work: on the 2-core reference machine, beside a two-worker calibration
  campaign, the 10k-bed benchmark on 2 threads ran at 0.31 M particle-steps/s with the default
  against 3.36 M with 1,000 spins, and on an idle machine both gave the same (5.3-6.5 M).
  (``OMP_WAIT_POLICY`` set by the user also leaves it alone.)
* ``NUMBA_CACHE_DIR`` = ``~/.cache/dibble/numba/<digest of dem's sources>``.  Numba keys a cached
  kernel on its own file only, while the force kernel inlines the contact laws of other files:
  after an edit of ``dem/contact/jkr.py`` the cached force pass would still run the old law.
  A cache per source digest recompiles after any change to the package (a few MB per version;
  old versions' folders are left for the user to delete).  If that folder cannot be made,
  Numba's default place is kept.
"""
import hashlib
import os
import sys
from pathlib import Path

if "GOMP_SPINCOUNT" not in os.environ and "OMP_WAIT_POLICY" not in os.environ:
    os.environ["GOMP_SPINCOUNT"] = "1000"


def source_digest(root: Path | str | None = None) -> str:
    """SHA-1 (16 hex digits) over the relative paths and contents of the ``.py`` files under
    ``root`` (default: this package)."""
    root = Path(root) if root is not None else Path(__file__).resolve().parent
    h = hashlib.sha1()
    for path in sorted(root.rglob("*.py")):
        h.update(path.relative_to(root).as_posix().encode())
        h.update(b"\0")
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def _use_versioned_numba_cache():
    if "NUMBA_CACHE_DIR" in os.environ:
        return
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "dibble" / "numba"
    folder = base / source_digest()
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return
    os.environ["NUMBA_CACHE_DIR"] = str(folder)
    if "numba" in sys.modules:          # imported before us: its configuration is already read
        sys.modules["numba"].config.CACHE_DIR = str(folder)


_use_versioned_numba_cache()
