"""numba's kernel cache for the tests: where it is, and filling it before a test run.

The tests keep numba's compiled kernels (``cache=True``) in build/numba_cache/<digest of
the core sources> (:func:`cache_dir`; test/conftest.py sets ``NUMBA_CACHE_DIR`` to it).
With an empty cache the first test to call a kernel compiles it, and two pytest-xdist
workers compile the same kernels side by side. ``python test/numba_warmup.py`` compiles
them once, into the same cache: the fused evaluator's kernels (both estimators, one and
several threads) and the nodes' one-scan ML filter, imported from src/ as the tests import
them. ``make test`` runs it beside the colcon build; it does nothing once the cache of these
sources is filled.
"""

from __future__ import annotations

import hashlib
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: the packages whose sources the tests import (pyproject.toml's pytest ``pythonpath``)
SOURCES = ("dh_tracker_common", "dh_tracker_sim", "dh_tracker_control", "dh_tracker_tuning")
MARKER = ".filled"


def cache_dir(root: Path = ROOT) -> Path:
    """build/numba_cache/<digest of the core sources>: numba (cache=True) checks only the
    timestamp of the file a kernel is defined in, yet the evaluator's kernels inline
    functions of other modules (ml_tracker.inverse3_into); a cache per version of the
    core sources is never stale."""
    digest = hashlib.sha1()
    for path in sorted(root.glob("src/*/*/core/**/*.py")):
        digest.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes())
    return root / "build" / "numba_cache" / digest.hexdigest()[:12]


def compile_kernels() -> None:
    """Call every cached kernel once, on a tiny episode."""
    import numpy as np

    from dh_tracker_control.core.ml_tracker import MlSettings, PsfModel, SingleScanMl
    from dh_tracker_control.core.tracker import ControllerConfig
    from dh_tracker_tuning.core import EpisodeConfig
    from dh_tracker_tuning.core.evaluator import config_to_theta, evaluate_batch

    for estimator in ("halves", "ml"):
        config = EpisodeConfig(duration_s=0.005, controller=ControllerConfig(estimator=estimator))
        for threads in (1, 2):
            evaluate_batch(config_to_theta(config), config, np.arange(2, dtype=np.uint64),
                           backend="fused", threads=threads)
    SingleScanMl(PsfModel(), MlSettings())


def main() -> int:
    target = Path(os.environ.get("NUMBA_CACHE_DIR") or cache_dir())    # as test/conftest.py
    if (target / MARKER).exists():
        return 0
    target.mkdir(parents=True, exist_ok=True)
    os.environ["NUMBA_CACHE_DIR"] = str(target)
    sys.path[:0] = [str(ROOT / "src" / package) for package in SOURCES]
    start = time.monotonic()
    compile_kernels()
    (target / MARKER).write_text("")
    print(f"numba_warmup: the kernels are in {target} "
          f"({time.monotonic() - start:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
