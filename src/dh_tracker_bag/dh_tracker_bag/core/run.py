"""One tracking episode read from a bag into arrays (no ROS): what ``plot`` draws.

Reads the graph's topics (names as in ``dh_tracker_common.topics``, absolute): scans,
estimates, ground truth, loop timing, episode events and results. Works on the graph's
bags in both clock modes, on ``ros2 bag record`` bags, and on a bag of a hardware run
(no ground truth, no episode events): whatever is missing is left empty and named in
:attr:`RunData.missing`. Times are the scans' header stamps, relative to the episode's
first scan (the lockstep clock or the wall clock of a real-time run).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from dh_tracker_common.core.view import lobe_split, peak_points

from .errors import BagError
from .reader import BagReader

__all__ = ["TOPICS", "RunData", "load_run"]

#: the topics a run is read from (dh_tracker_common.topics, absolute)
TOPICS = {
    "scan": "/photon_scan",
    "estimate": "/tracker/estimate",
    "truth": "/particle/ground_truth",
    "timing": "/loop/timing",
    "event": "/episode/event",
    "result": "/episode/result",
    "clock": "/clock",
}

Array = NDArray[np.float64]

#: scan stamps below this are on the lockstep clock (it starts at 0; a real-time run's
#: stamps are wall time, ~1.8e18 ns since 1970): about 3 years
LOCKSTEP_CLOCK_BELOW_NS = 10**17


@dataclass
class RunData:
    """One episode's arrays (SI units; times in s from the episode's first scan)."""

    bag: str
    episode_index: int
    episodes: list[int]                         #: every episode index the bag has scans of
    t: Array                                    #: scan stamps, s
    scan_index: NDArray[np.int64]
    centre_m: Array                             #: (n, 3) scan centres
    total_counts: NDArray[np.int64]
    lobe_counts: NDArray[np.int64]              #: (n, 2) counts on each lobe's side
    truth_m: Array | None = None                #: (n, 3) particle at each scan (NaN: none)
    est_t: Array = field(default_factory=lambda: np.zeros(0))
    z_error_m: Array = field(default_factory=lambda: np.zeros(0))
    e_xy_counts: Array = field(default_factory=lambda: np.zeros((0, 2)))
    lock_state: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    timing_t: Array = field(default_factory=lambda: np.zeros(0))
    delay_scans: Array = field(default_factory=lambda: np.zeros(0))
    deadline_missed: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, bool))
    slack_s: Array = field(default_factory=lambda: np.zeros(0))
    lockstep: bool = False                      #: /clock in the bag, or lockstep stamps
    seed: int | None = None
    diffusion_m2_per_s: float | None = None
    tracking_time_s: float | None = None        #: from /episode/result
    error_xy_m: float | None = None
    lost: bool | None = None
    missing: list[str] = field(default_factory=list)

    @property
    def error_m(self) -> Array | None:
        """particle - scan centre at each scan, (n, 3), m (None without ground truth)."""
        return None if self.truth_m is None else self.truth_m - self.centre_m


def _stamp_ns(header: object) -> int:
    s = header.stamp  # type: ignore[attr-defined]
    return int(s.sec) * 1_000_000_000 + int(s.nanosec)


def load_run(path: str | Path, episode: int | None = None) -> RunData:
    """The episode ``episode`` (default: the first with scans) of the bag at ``path``.

    Raises:
        BagError: the bag cannot be read, has no /photon_scan, or not that episode.
    """
    path = Path(path)
    with BagReader(path) as reader:
        present = {t.topic for t in reader.topics()}
        if TOPICS["scan"] not in present:
            raise BagError(path, f"has no {TOPICS['scan']} messages; a run is drawn from its "
                                 "scans (topics: " + (", ".join(sorted(present)) or "none") + ")")
        wanted = [t for t in TOPICS.values() if t in present and t != TOPICS["clock"]]
        data = reader.read(wanted)
    scans = [m for _, m in data.get(TOPICS["scan"], [])]
    episodes = sorted({int(m.episode_index) for m in scans})
    if episode is None:
        episode = episodes[0]
    if episode not in episodes:
        raise BagError(path, f"has no scans of episode {episode}; it has episodes "
                             f"{', '.join(map(str, episodes))}")
    # one message per stamp (a lockstep re-send repeats a scan with its stamp)
    by_stamp = {}
    for m in scans:
        if int(m.episode_index) == episode:
            by_stamp.setdefault(_stamp_ns(m.header), m)
    stamps = np.array(sorted(by_stamp), dtype=np.int64)
    ordered = [by_stamp[s] for s in stamps]
    t0 = int(stamps[0])
    lobes = np.zeros((len(ordered), 2), dtype=np.int64)
    for i, m in enumerate(ordered):
        counts = np.asarray(m.counts, dtype=np.int64)
        angles = np.asarray(m.angles, dtype=float)
        peaks = peak_points(counts, angles)
        if peaks is not None:
            lobes[i] = lobe_split(counts, angles, peaks)
    run = RunData(
        bag=str(path), episode_index=episode, episodes=episodes,
        t=(stamps - t0) * 1e-9,
        scan_index=np.array([int(m.scan_index) for m in ordered], dtype=np.int64),
        centre_m=np.array([[m.centre.x, m.centre.y, m.centre.z] for m in ordered]),
        total_counts=np.array([int(np.sum(m.counts)) for m in ordered], dtype=np.int64),
        lobe_counts=lobes,
        lockstep=TOPICS["clock"] in present or t0 < LOCKSTEP_CLOCK_BELOW_NS)
    lo, hi = t0, int(stamps[-1])
    index = {int(s): i for i, s in enumerate(stamps)}

    truth = data.get(TOPICS["truth"], [])
    if truth:
        run.truth_m = np.full((len(ordered), 3), np.nan)
        for _, m in truth:
            i = index.get(_stamp_ns(m.header))
            if i is not None:
                run.truth_m[i] = (m.point.x, m.point.y, m.point.z)
        if np.isnan(run.truth_m[:, 0]).all():
            run.truth_m = None
    if run.truth_m is None:
        run.missing.append(f"{TOPICS['truth']} (particle path and true errors)")

    est = sorted(((_stamp_ns(m.header), m) for _, m in data.get(TOPICS["estimate"], [])
                  if lo <= _stamp_ns(m.header) <= hi), key=lambda p: p[0])
    if est:
        run.est_t = (np.array([s for s, _ in est], dtype=np.int64) - t0) * 1e-9
        run.z_error_m = np.array([m.z_error for _, m in est])
        run.e_xy_counts = np.array([[m.e_x, m.e_y] for _, m in est])
        run.lock_state = np.array([int(m.lock_state) for _, m in est], dtype=np.int64)
    else:
        run.missing.append(TOPICS["estimate"])

    batches = [m for _, m in data.get(TOPICS["timing"], []) if int(m.episode_index) == episode]
    if batches:
        ks, delay, missed, slack = [], [], [], []
        for b in sorted(batches, key=lambda b: int(b.first_scan_index)):
            cmd = np.asarray(b.command_scan_index, dtype=np.int64)
            k = int(b.first_scan_index) + np.arange(cmd.size)
            ks.append(k)
            delay.append(np.where(cmd >= 0, k - cmd, -1).astype(float))
            missed.append(np.asarray(b.deadline_missed, dtype=bool))
            slack.append(np.asarray(b.slack, dtype=float))
        k = np.concatenate(ks)
        d = np.concatenate(delay)
        d[d < 0] = np.nan
        period = float(np.median(np.diff(run.t))) if run.t.size > 1 else 0.0
        run.timing_t = (k - run.scan_index[0]) * period
        run.delay_scans, run.deadline_missed = d, np.concatenate(missed)
        run.slack_s = np.concatenate(slack)
    else:
        run.missing.append(f"{TOPICS['timing']} (loop delay and deadline misses)")

    for _, m in data.get(TOPICS["event"], []):
        if int(m.episode_index) == episode:
            run.seed, run.diffusion_m2_per_s = int(m.seed), float(m.diffusion_coefficient)
    for _, m in data.get(TOPICS["result"], []):
        if int(m.episode_index) == episode:
            run.tracking_time_s, run.error_xy_m = float(m.tracking_time), float(m.error_xy)
            run.lost = bool(m.lost)
            run.seed = int(m.seed)
            run.diffusion_m2_per_s = float(m.diffusion_coefficient)
    return run
