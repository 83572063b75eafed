"""Every benchmark (bench/bench_*.py) has an argument parser: ``--help`` prints the defaults
and runs nothing, and results go where ``--out`` says or to a fresh file under build/bench/,
never over the committed bench/results/ unless that file is named."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
BENCH = ROOT / "bench"
BENCHMARKS = tuple(sorted(p.stem for p in BENCH.glob("bench_*.py")))
#: the benchmarks that import rclpy
NEED_ROS = ("bench_graph", "bench_recorder", "bench_scan_costs")


def _results_state() -> dict[str, float]:
    return {p.name: p.stat().st_mtime_ns for p in (BENCH / "results").iterdir()}


@pytest.mark.parametrize("name", BENCHMARKS)
def test_help_shows_defaults_and_runs_nothing(name):
    if name in NEED_ROS:
        pytest.importorskip("rclpy", reason="this benchmark imports rclpy (run via make test)")
    before = _results_state()
    out = subprocess.run([sys.executable, str(BENCH / f"{name}.py"), "--help"], cwd=ROOT,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "--out OUT" in out.stdout and "(default:" in out.stdout, out.stdout
    assert "build/bench/" in out.stdout
    if name == "bench_evaluator":                   # the slow per-row loop is opt-in
        assert "--loop" in out.stdout and "minutes" in out.stdout
    assert _results_state() == before


def test_the_default_output_is_a_fresh_file_outside_the_committed_results(tmp_path):
    sys.path.insert(0, str(BENCH))
    try:
        import benchlib
    finally:
        sys.path.remove(str(BENCH))
    args = benchlib.parser("x", "evaluator").parse_args([])
    path = benchlib.out_path(args, "evaluator")
    assert path.parent == ROOT / "build" / "bench" and path.name.startswith("evaluator_")
    assert (BENCH / "results") not in path.parents
    named = benchlib.parser("x", "pso").parse_args(["--out", str(tmp_path / "a/b.json")])
    assert benchlib.out_path(named, "pso") == tmp_path / "a/b.json"
    assert (tmp_path / "a").is_dir()



def test_cpu_gaps_finds_a_100_ms_cycle_and_counts_throttling_apart():
    sys.path.insert(0, str(BENCH))
    try:
        import bench_cpu_gaps as gaps
    finally:
        sys.path.remove(str(BENCH))
    # Gaps at a fixed phase of a 100.2 ms cycle, and one of 50 ms (real-time throttling).
    starts = [int((0.0302 + k * 0.1002) * 1e9) for k in range(40)] + [int(2.5e9)]
    lengths = [1_500_000] * 40 + [50_000_000]
    s = gaps.summary({"starts_ns": starts, "lengths_ns": lengths,
                      "nonvoluntary_switches": 3}, seconds=5.0)
    assert (s["gaps"], s["over_1_ms"], s["throttled"]) == (40, 40, 1)
    assert s["gap_ms_total"] == 60.0 and s["throttled_ms_total"] == 50.0
    assert s["coherence_100ms"] > 0.99 and abs(s["period_ms"] - 100.2) < 0.015
    # Phases spread evenly over the cycle: no coherence.
    spread = [int((k * 0.1 + (k % 10) * 0.01) * 1e9) for k in range(40)]
    r, _ = gaps.coherence([t * 1e-9 for t in spread])
    assert r < 0.5
    # A short real spin: its gaps and switches come back as the summary reads them.
    raw = gaps.spin(0.05, 200_000)
    assert len(raw["starts_ns"]) == len(raw["lengths_ns"]) and raw["nonvoluntary_switches"] >= 0
    assert all(n > 200_000 for n in raw["lengths_ns"])
