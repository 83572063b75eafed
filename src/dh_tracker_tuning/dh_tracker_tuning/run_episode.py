"""run_episode: closed-loop episodes with the reference runner (one process, no ROS graph).

    python -m dh_tracker_tuning.run_episode --duration-s 30 --episodes 4 --seed 0
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import numpy as np

from dh_tracker_sim.core import ConfigError, MotionConfig
from dh_tracker_sim.core.metrics import first_passage_time_s
from dh_tracker_sim.core.report import format_summary

from .core.episode import EpisodeConfig, run_episodes

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    """Run episodes at the default configuration and print their summary."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration-s", type=float, default=10.0, help="episode length, s")
    parser.add_argument("--episodes", type=int, default=1, help="number of episodes")
    parser.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    parser.add_argument("--diffusion-um2-per-s", type=float, default=1.0, help="D, um^2/s")
    parser.add_argument("--json", help="also write the summary to this JSON file")
    args = parser.parse_args(argv)
    try:
        config = EpisodeConfig(duration_s=args.duration_s,
                               motion=MotionConfig(diffusion_um2_per_s=args.diffusion_um2_per_s))
    except ConfigError as error:
        parser.error(str(error))
    start = time.perf_counter()
    batch = run_episodes(config, np.arange(args.episodes) + args.seed)
    elapsed = time.perf_counter() - start
    summary = batch.metrics.summary()
    summary["episodes"] = args.episodes
    summary["tau_s"] = float(first_passage_time_s(config.scan.scan_radius_nm,
                                                  config.motion.diffusion_um2_per_s))
    title = (f"reference runner: {args.episodes} episode(s) of {args.duration_s:g} s "
             f"at D = {args.diffusion_um2_per_s:g} um^2/s")
    print(format_summary(summary, title))
    print(f"  (simulated in {elapsed:.1f} s wall time)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"summary": summary, "config": dataclasses.asdict(config)}, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
