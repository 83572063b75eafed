"""episode_library: generate N recorded episodes (bags) for the tuner.

One bag per (D, seed) at ``OUT/d_<D>um2_per_s/seed_<seed>``: ground truth, episode events
and the closed-loop reference run at the default parameters (see
:mod:`dh_tracker_tuning.episode_bags`). ``load_episodes(OUT/d_1um2_per_s)`` reads one D's set.

    episode_library --out episodes --episodes 20 --seed-start 0 \\
        --diffusion-um2-per-s 1 --duration-s 9
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

__all__ = ["main"]


def _parse(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="episode_library",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, type=Path, help="output directory")
    parser.add_argument("--episodes", type=int, default=20, help="episodes per D")
    parser.add_argument("--seed-start", type=int, default=0,
                        help="seed of the first episode; episode i has seed seed_start + i")
    parser.add_argument("--diffusion-um2-per-s", type=float, nargs="+", default=[1.0],
                        help="one or more D values, um^2/s")
    parser.add_argument("--duration-s", type=float, default=9.0, help="episode length, s")
    parser.add_argument("--rate-hz", type=float, default=2000.0, help="scan rate, Hz")
    parser.add_argument("--no-reference-run", action="store_true",
                        help="write only ground truth and events (smaller, faster)")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    """Write the library; returns the exit code."""
    args = _parse(argv)
    from dataclasses import replace

    from dh_tracker_bag.core import BagError
    from dh_tracker_common.core.validation import ConfigError
    from dh_tracker_sim.core.config import ScanConfig

    from .core.episode import EpisodeConfig
    from .episode_bags import write_library

    if args.episodes < 1:
        print(f"episode_library: --episodes {args.episodes}; expected >= 1", file=sys.stderr)
        return 2
    if args.seed_start < 0:
        print(f"episode_library: --seed-start {args.seed_start}; expected >= 0",
              file=sys.stderr)
        return 2
    started = time.monotonic()

    def progress(done: int, total: int, summary: object) -> None:
        s = summary  # EpisodeBagSummary
        lost = "" if s.lost is None else (" lost" if s.lost else " tracked")  # type: ignore
        print(f"\r[{done}/{total}] {s.path} ({s.n_scans} scans, D = "  # type: ignore
              f"{s.diffusion_um2_per_s:g} um^2/s{lost}) "  # type: ignore
              f"{time.monotonic() - started:.0f} s   ", end="", flush=True)

    try:
        base = replace(EpisodeConfig(), scan=ScanConfig(rate_hz=args.rate_hz))
        written = write_library(args.out, range(args.seed_start, args.seed_start + args.episodes),
                                args.diffusion_um2_per_s, args.duration_s, base=base,
                                reference_run=not args.no_reference_run, progress=progress)
    except (BagError, ConfigError, ValueError) as error:
        print(f"\nepisode_library: {error}", file=sys.stderr)
        return 2
    print()
    size = sum(f.stat().st_size for f in args.out.rglob("*") if f.is_file())
    print(f"wrote {len(written)} episode bags ({sum(s.messages for s in written)} messages, "
          f"{size / 2**20:.1f} MiB) to {args.out} in {time.monotonic() - started:.1f} s")
    for d in args.diffusion_um2_per_s:
        mine = [s for s in written if s.diffusion_um2_per_s == d]
        tracked = [s.tracking_time_s for s in mine if s.tracking_time_s is not None]
        lost = sum(bool(s.lost) for s in mine)
        line = f"  D = {d:g} um^2/s: {len(mine)} episodes in {args.out / f'd_{d:g}um2_per_s'}"
        if tracked:
            line += (f"; reference run: mean T_track {sum(tracked) / len(tracked):.3f} s, "
                     f"{lost} of {len(mine)} lost")
        print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
