"""What the benchmarks share: the source tree on sys.path, the machine's load and per-thread
floor, a process's CPU time, busy processes to run beside a measurement, a bag counted
against its publishers, the paper's optimum Theta, where results go, and the options and
environment of a bench that runs itself in several processes."""

from __future__ import annotations

import argparse
import contextlib
import os
import subprocess
import sys
import time
from collections.abc import Iterator, Mapping
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

#: Theta = [G, R (nm), n_points, r_scan (nm), k3 (nm/rad)], the paper's D = 1 optimum in the
#: project's default (swapped) reading: config_to_theta(EpisodeConfig()).
PAPER_OPTIMUM = np.array([22.565, 1200.0, 15, 971.9, 62.19])


def use_source_tree() -> None:
    """Import the pure-Python cores from src/ (no colcon build needed)."""
    for sub in ("src/dh_tracker_common", "src/dh_tracker_sim", "src/dh_tracker_control",
                "src/dh_tracker_bag", "src/dh_tracker_tuning"):
        if str(ROOT / sub) not in sys.path:
            sys.path.insert(0, str(ROOT / sub))


def load() -> list[float]:
    """The 1, 5 and 15 minute load averages."""
    return [round(v, 2) for v in os.getloadavg()]


def cpu_seconds(pid: int) -> float | None:
    """utime + stime of a process (all its threads), s; None once it has exited."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def per_thread_floor() -> float | None:
    """Photon samples per second of bench_evaluator's arithmetic floor, one thread (M/s);
    None where numba is missing. The best of 5 calls of 2 M samples."""
    try:
        from bench_evaluator import floor_call
    except Exception:
        return None
    rng = np.random.default_rng(1)
    call = floor_call(rng.uniform(1.0, 25.0, 10_000), 2_000_000)
    best = float("inf")
    for _ in range(5):
        t0 = time.perf_counter()
        call()
        best = min(best, time.perf_counter() - t0)
    return 2_000_000 / best * 1e-6


@contextlib.contextmanager
def busy_processes(n: int) -> Iterator[list[subprocess.Popen]]:
    """``n`` busy processes (``python3 -c 'while True: pass'``, nice 0) for the duration of
    the ``with`` block: the one-busy-process load a measurement states beside itself."""
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]
    try:
        yield procs
    finally:
        for p in procs:
            p.kill()
            p.wait()


def bag_counts(bag: Path, published: Mapping[str, int | None]) -> dict:
    """Each topic of ``published`` as ``{"in_bag": messages in the bag, "published": what
    its publisher counted}`` (None where it did not say); ``{"error": ...}`` for a bag that
    cannot be read."""
    from dh_tracker_bag.core import BagError, BagReader
    try:
        with BagReader(bag) as reader:
            counts = {t.topic: t.count for t in reader.topics()}
    except BagError as error:
        return {"error": str(error)}
    return {t: {"in_bag": counts.get(t, 0), "published": n} for t, n in published.items()}


def bag_complete(counts: Mapping[str, dict], topics: tuple[str, ...] = (
        "/stage/command", "/stage/state")) -> bool:
    """Every message of ``topics`` their publishers counted is in the bag (``bag_counts``)."""
    return all(counts.get(t, {}).get("published") is not None
               and counts[t]["in_bag"] == counts[t]["published"] for t in topics)


#: where a run's results go unless ``--out`` names a file: a fresh file outside the
#: committed bench/results/ (git ignores build/)
RUNS_DIR = ROOT / "build" / "bench"


def default_out(name: str) -> Path:
    """``build/bench/<name>_<UTC time>.json``: never one of the committed results."""
    return RUNS_DIR / f"{name}_{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime())}.json"


class _Formatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows "(default: ...)" except for flags and options without a default."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        if action.default in (None, False) or action.default is argparse.SUPPRESS:
            return action.help
        return super()._get_help_string(action)


def parser(doc: str, name: str) -> argparse.ArgumentParser:
    """An argument parser that shows every default in ``--help`` and has ``--out``.

    ``--out`` defaults to :func:`default_out` (a fresh file under build/bench/); the
    committed bench/results/<name>.json is rewritten only when named explicitly."""
    p = argparse.ArgumentParser(description=doc,
                                formatter_class=_Formatter)
    p.add_argument("--out", type=Path, default=None,
                   help=f"results file (default: a new build/bench/{name}_<UTC time>.json; "
                        f"the committed results are bench/results/{name}.json)")
    return p


def out_path(args: argparse.Namespace, name: str) -> Path:
    """The results file of a run: ``--out`` or a fresh default; its folder is created."""
    path = args.out if args.out is not None else default_out(name)
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


def add_process_options(p: argparse.ArgumentParser, roles: tuple[str, ...],
                        default_domain: int) -> None:
    """``--domain`` (the ROS domain the bench's processes share; a default of its own per
    bench, so that two benches never meet) and ``--role`` (which part this process plays:
    ``main``, which starts the others as this script with ``--role``, or one of ``roles``)."""
    p.add_argument("--domain", type=int,
                   default=int(os.environ.get("ROS_DOMAIN_ID", str(default_domain))),
                   help="ROS_DOMAIN_ID")
    p.add_argument("--role", choices=("main", *roles), default="main",
                   help="internal: the role of this process")


def child_env(domain: int, profile: Path | None = None) -> dict[str, str]:
    """The environment of a bench's own processes: its domain, discovery on this machine
    only, unbuffered output (the parent reads their result lines); with ``profile``, that
    Fast DDS XML file instead of the project's loopback profile (the discovery range then
    SYSTEM_DEFAULT, so that the rmw keeps the file's discovery settings)."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")
    if profile is not None:
        path = str(Path(profile).resolve())
        env.update(FASTRTPS_DEFAULT_PROFILES_FILE=path, FASTDDS_DEFAULT_PROFILES_FILE=path,
                   ROS_AUTOMATIC_DISCOVERY_RANGE="SYSTEM_DEFAULT")
    return env
