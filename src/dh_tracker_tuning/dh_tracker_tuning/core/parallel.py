"""Candidate evaluation through any ``concurrent.futures.Executor`` (processes, Dask, serial).

:class:`ParallelEvaluator` has the call signature of
:func:`~dh_tracker_tuning.core.evaluator.evaluate_batch` and gives the identical
:class:`~dh_tracker_tuning.core.evaluator.BatchEvaluation`: the ``P x E`` grid of
(parameter vector, episode) closed loops is cut into blocks (blocks of Theta rows when the
swarm is large, blocks of episodes as well when it is small, e.g. the single points of the
refinement and the validation), each block runs ``evaluate_batch`` on a worker, and the
per-row metrics are put back in row order ``p * E + e``. Every closed loop is independent
and its photon noise depends only on (seed, step, point), so each row's metrics are the
same bit for bit whatever the blocks; ``scans_run`` is the maximum and ``scan_steps`` /
``photon_samples`` the sums over the blocks, as one batch counts them.

Shipping the episodes. A block needs the base configuration, the seeds and the trajectories
(20 episodes x 9 s at 2 kHz are 8.6 MB, the validation set 43 MB). Each worker process
keeps the episode sets it has seen in a small per-process cache keyed by a SHA-256 of their
content (:data:`CACHE_SIZE` sets, least recently used dropped), so a set travels to each
worker about once: a block carries only the key; the first blocks of a new set carry the
data, and a worker that answers "not cached" gets the block again with the data. This is
the one piece of process-level state, it is invisible in the results (the key is the
content), and it works the same for a local process pool, a Dask cluster (workers are
long-lived processes) and a thread pool.

Threads: a worker process runs one block at a time, single-threaded; the first block a
process runs in a process other than the caller's sets numba's parallel regions to 1 thread
(``NUMBA_NUM_THREADS`` before numba is imported, ``numba.set_num_threads`` after) and
``OMP_NUM_THREADS`` / ``OPENBLAS_NUM_THREADS`` / ``MKL_NUM_THREADS`` to 1 for anything it
starts (numpy's elementwise arithmetic, all the evaluator does, is single-threaded anyway;
BLAS pools already started stay idle).

Executors: :func:`make_executor` builds ``"process"`` (a spawn-context
``ProcessPoolExecutor``, os.cpu_count() workers by default), ``"dask"``
(``distributed.Client(address).get_executor(pure=False)``) or ``"serial"`` (no executor: the
whole batch in the calling thread, as ``evaluate_batch`` itself).
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import dataclasses
import hashlib
import itertools
import math
import os
import sys
import threading
from collections import OrderedDict
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dh_tracker_sim.core.metrics import EpisodeMetrics

from .episode import EpisodeConfig
from .evaluator import BatchEvaluation, evaluate_batch

__all__ = [
    "CACHE_SIZE",
    "EXECUTORS",
    "EpisodeSet",
    "ParallelEvaluator",
    "TuningInterruptedError",
    "executor_workers",
    "make_executor",
    "merge_blocks",
]

#: Executor kinds :func:`make_executor` builds.
EXECUTORS: tuple[str, ...] = ("process", "serial", "dask")
#: Episode sets a worker process keeps (training, validation and one spare).
CACHE_SIZE = 3


class TuningInterruptedError(Exception):
    """A stop request ended an evaluation (or a tuning) early; nothing was lost."""


# --------------------------------------------------------------------------- episode sets

@dataclass(frozen=True)
class EpisodeSet:
    """What a block needs besides its Theta rows; ``key`` is a hash of all of it.

    Attributes:
        base: every setting except Theta (its duration sets the scans run).
        seeds: ``(E,)`` uint64.
        trajectories_nm: ``(E, K, 3)`` nm, or None for the seeds' own trajectories.
        geometry_reading, backend: passed to ``evaluate_batch`` unchanged.
        key: SHA-256 (hex) of the above.
    """

    base: EpisodeConfig
    seeds: NDArray[np.uint64]
    trajectories_nm: NDArray[np.float64] | None
    geometry_reading: str
    backend: str
    key: str = ""

    @classmethod
    def make(cls, base: EpisodeConfig, seeds: ArrayLike, trajectories_nm: ArrayLike | None,
             geometry_reading: str, backend: str) -> EpisodeSet:
        seeds = np.ascontiguousarray(np.atleast_1d(np.asarray(seeds)).astype(np.uint64))
        traj = None if trajectories_nm is None else \
            np.ascontiguousarray(np.asarray(trajectories_nm, dtype=float))
        digest = hashlib.sha256()
        digest.update(repr((base, str(geometry_reading), str(backend))).encode())
        digest.update(seeds.tobytes())
        if traj is not None:
            digest.update(repr(traj.shape).encode())
            digest.update(traj.tobytes())
        return cls(base, seeds, traj, str(geometry_reading), str(backend), digest.hexdigest())

    def evaluate(self, theta: ArrayLike, episodes: slice) -> BatchEvaluation:
        """``evaluate_batch`` of ``theta`` on the episodes ``episodes`` of this set."""
        traj = None if self.trajectories_nm is None else self.trajectories_nm[episodes]
        return evaluate_batch(theta, self.base, self.seeds[episodes], traj,
                              geometry_reading=self.geometry_reading,  # type: ignore[arg-type]
                              backend=self.backend)


_MISSING = "dh_tracker.parallel.missing"
# Per-process cache of episode sets (see the module docstring); touched only by
# _run_block, under its lock (Dask workers may run threads).
_CACHE: OrderedDict[str, EpisodeSet] = OrderedDict()
_CACHE_LOCK = threading.Lock()
_THREADS_LIMITED: list[bool] = []


def _limit_threads() -> None:
    """One thread per worker process: numba's parallel regions (if a backend uses them)
    and the BLAS/OpenMP pools of processes it starts. numba is not imported for it (a
    numpy-backend worker never needs it): where it is not imported yet, NUMBA_NUM_THREADS
    = 1 is what it will read; where it is, ``numba.set_num_threads(1)`` (numba refuses a
    change of NUMBA_NUM_THREADS once its threads exist)."""
    for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[name] = "1"
    numba = sys.modules.get("numba")
    if numba is None:
        os.environ["NUMBA_NUM_THREADS"] = "1"
        return
    try:
        numba.set_num_threads(1)
    except Exception:      # numba without a threading layer
        pass


def _pool_worker_init() -> None:
    """Worker of our process pool: one thread; Ctrl-C is the caller's (which shuts the pool
    down), so a terminal's SIGINT does not kill the workers mid-block."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _limit_threads()


def _run_block(key: str, data: EpisodeSet | None, theta: NDArray[np.float64], start: int,
               stop: int, caller_pid: int) -> BatchEvaluation | str:
    """Worker side: evaluate one block, or answer ``_MISSING`` if the set is not cached."""
    with _CACHE_LOCK:
        if os.getpid() != caller_pid and not _THREADS_LIMITED:
            _limit_threads()
            _THREADS_LIMITED.append(True)
        if data is not None:
            _CACHE[key] = data
        episodes = _CACHE.get(key)
        if episodes is None:
            return _MISSING
        _CACHE.move_to_end(key)
        while len(_CACHE) > CACHE_SIZE:
            _CACHE.popitem(last=False)
    return episodes.evaluate(theta, slice(start, stop))


# --------------------------------------------------------------------------- merging

def merge_blocks(theta: NDArray[np.float64], seeds: NDArray[np.uint64],
                 blocks: list[tuple[slice, slice, BatchEvaluation]]) -> BatchEvaluation:
    """One :class:`BatchEvaluation` of the full ``(P, E)`` grid from disjoint blocks.

    Args:
        theta: ``(P, 5)``; seeds: ``(E,)``.
        blocks: ``(rows, episodes, evaluation)``, the blocks covering the grid exactly once.
    """
    n_par, n_ep = theta.shape[0], seeds.size
    fields = {}
    for f in dataclasses.fields(EpisodeMetrics):
        sample = getattr(blocks[0][2].metrics, f.name)
        grid = np.empty((n_par, n_ep) + sample.shape[1:], dtype=sample.dtype)
        for rows, episodes, ev in blocks:
            grid[rows, episodes] = ev.grid(f.name)
        fields[f.name] = grid.reshape((n_par * n_ep,) + sample.shape[1:])
    return BatchEvaluation(
        theta=theta, seeds=seeds, metrics=EpisodeMetrics(**fields),
        scans_run=max(ev.scans_run for _, _, ev in blocks),
        scan_steps=sum(ev.scan_steps for _, _, ev in blocks),
        photon_samples=sum(ev.photon_samples for _, _, ev in blocks))


def _split(n: int, parts: int) -> list[slice]:
    """``n`` items in ``parts`` contiguous, nearly equal slices (none empty)."""
    parts = max(1, min(n, parts))
    edges = np.linspace(0, n, parts + 1).round().astype(int)
    return [slice(int(a), int(b)) for a, b in itertools.pairwise(edges) if b > a]


# --------------------------------------------------------------------------- evaluator

class ParallelEvaluator:
    """``evaluate_batch`` with the ``(P, E)`` grid spread over an Executor's workers.

    Args:
        executor: any ``concurrent.futures.Executor`` (``submit`` is used), or None to run
            the whole batch in the calling thread (``evaluate_batch`` itself).
        workers: how many blocks run at once (default: :func:`executor_workers`).
        blocks_per_worker: blocks per worker and batch (> 1 balances blocks whose rows are
            lost early against blocks that track to the end).
        stop: polled while waiting for blocks; when it returns true the pending blocks are
            cancelled and :class:`TuningInterruptedError` is raised.

    Calling it is calling ``evaluate_batch`` (same arguments, same result).
    """

    def __init__(self, executor: cf.Executor | None = None, *, workers: int | None = None,
                 blocks_per_worker: int = 2, stop: Callable[[], bool] | None = None) -> None:
        if executor is not None and not hasattr(executor, "submit"):
            raise ValueError(f"executor = {executor!r} has no submit(); expected a "
                             "concurrent.futures.Executor or None")
        if workers is None:
            workers = executor_workers(executor)
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ValueError(f"workers = {workers!r} is invalid; expected an integer >= 1")
        if isinstance(blocks_per_worker, bool) or not isinstance(blocks_per_worker, int) \
                or blocks_per_worker < 1:
            raise ValueError(f"blocks_per_worker = {blocks_per_worker!r} is invalid; "
                             "expected an integer >= 1")
        self.executor = executor
        self.workers = workers
        self.blocks_per_worker = blocks_per_worker
        self.stop = stop
        self._sent: set[str] = set()
        #: blocks submitted, blocks that carried the episodes, blocks sent again because a
        #: worker did not have them cached.
        self.stats = {"blocks": 0, "with_data": 0, "resent": 0}

    def __call__(self, theta: ArrayLike, base: EpisodeConfig, seeds: ArrayLike,
                 trajectories_nm: ArrayLike | None = None, *,
                 geometry_reading: str = "swapped", backend: str = "auto") -> BatchEvaluation:
        """Same as ``evaluate_batch(theta, base, seeds, trajectories_nm, ...)``."""
        episodes = EpisodeSet.make(base, seeds, trajectories_nm, geometry_reading, backend)
        return self.evaluate(theta, episodes)

    def evaluate(self, theta: ArrayLike, episodes: EpisodeSet) -> BatchEvaluation:
        """``theta`` ``(P, 5)`` (or ``(5,)``) on every episode of ``episodes``."""
        rows = np.array(theta, dtype=float)
        if rows.ndim == 1:
            rows = rows[None, :]
        if self.executor is None:
            return episodes.evaluate(rows, slice(None))
        if rows.ndim != 2 or rows.shape[0] == 0:
            # evaluate_batch names the problem
            return episodes.evaluate(rows, slice(None))
        n_par, n_ep = rows.shape[0], episodes.seeds.size
        target = self.workers * self.blocks_per_worker
        row_blocks = _split(n_par, target)
        ep_blocks = _split(n_ep, math.ceil(target / len(row_blocks)))
        grid = [(r, e) for r in row_blocks for e in ep_blocks]
        pid = os.getpid()
        first = episodes.key not in self._sent

        def submit(r: slice, e: slice, with_data: bool) -> cf.Future:
            self.stats["blocks"] += 1
            self.stats["with_data"] += int(with_data)
            return self.executor.submit(  # type: ignore[union-attr]
                _run_block, episodes.key, episodes if with_data else None, rows[r],
                e.start, e.stop, pid)

        # A new set goes with the first round of blocks (one per worker), by key after.
        futures = {submit(r, e, first and i < self.workers): (r, e)
                   for i, (r, e) in enumerate(grid)}
        self._sent.add(episodes.key)
        done: list[tuple[slice, slice, BatchEvaluation]] = []
        try:
            while futures:
                finished, _ = cf.wait(list(futures), timeout=0.2,
                                      return_when=cf.FIRST_COMPLETED)
                if self.stop is not None and self.stop():
                    raise TuningInterruptedError("evaluation stopped on request")
                for fut in finished:
                    r, e = futures.pop(fut)
                    value = fut.result()
                    if isinstance(value, str) and value == _MISSING:
                        self.stats["resent"] += 1
                        futures[submit(r, e, True)] = (r, e)
                    else:
                        done.append((r, e, value))
        finally:
            for fut in futures:
                fut.cancel()
        return merge_blocks(rows, episodes.seeds, done)


# --------------------------------------------------------------------------- executors

@contextlib.contextmanager
def make_executor(kind: str = "process", *, workers: int | None = None,
                  scheduler_address: str | None = None) -> Iterator[cf.Executor | None]:
    """The executor of a tuning run, shut down on exit.

    Args:
        kind: ``"process"`` (local ``ProcessPoolExecutor``, spawn context), ``"dask"``
            (a running Dask scheduler) or ``"serial"`` (yields None: no executor).
        workers: process count (default os.cpu_count()); ignored for Dask (its workers).
        scheduler_address: the Dask scheduler, e.g. ``"tcp://10.0.0.5:8786"``; required
            for ``"dask"``.

    Raises:
        ValueError: unknown kind, bad worker count, missing scheduler address, or
            ``distributed`` not installed.
    """
    if kind not in EXECUTORS:
        raise ValueError(f"executor = {kind!r} is invalid; expected one of {EXECUTORS}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 1):
        raise ValueError(f"workers = {workers!r} is invalid; expected an integer >= 1")
    if kind == "serial":
        yield None
        return
    if kind == "process":
        import multiprocessing

        pool = cf.ProcessPoolExecutor(max_workers=workers or os.cpu_count() or 1,
                                      mp_context=multiprocessing.get_context("spawn"),
                                      initializer=_pool_worker_init)
        try:
            yield pool
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
        return
    if not scheduler_address:
        raise ValueError("executor = 'dask' needs a scheduler address (e.g. "
                         "'tcp://127.0.0.1:8786'); none was given")
    try:
        from distributed import Client
    except ImportError as exc:  # pragma: no cover - distributed is in the requirements
        raise ValueError(f"executor = 'dask' needs the 'distributed' package: {exc}") from None
    client = Client(scheduler_address)
    try:
        # pure=False: blocks are never deduplicated by Dask (a "not cached" answer must
        # not be reused for the same arguments).
        executor = client.get_executor(pure=False)
        try:
            yield executor
        finally:
            executor.shutdown(wait=False)
    finally:
        client.close()


def executor_workers(executor: Any) -> int:
    """How many tasks an executor runs at once: a pool's ``_max_workers``, a Dask
    executor's total worker threads, else os.cpu_count()."""
    count = getattr(executor, "_max_workers", None)
    client = getattr(executor, "_client", None)
    if count is None and client is not None and hasattr(client, "nthreads"):
        with contextlib.suppress(Exception):
            count = sum(int(n) for n in client.nthreads().values())
    return max(1, int(count or os.cpu_count() or 1))
