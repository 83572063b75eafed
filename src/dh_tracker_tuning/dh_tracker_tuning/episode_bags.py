"""Episodes as rosbag2 MCAP bags: write a simulated episode the way the lockstep graph
would have recorded it, and load recorded episodes (library bags or live graph runs) as
:class:`~dh_tracker_tuning.core.recorded.RecordedEpisodes` for the tuner.

An episode bag holds the graph's topics (names as in ``dh_tracker_common.topics``, absolute):

* ``/episode/event`` (dh_tracker_msgs/EpisodeEvent): START before scan 0 and END after the
  last scan, with the seed, D (m^2/s) and the planned duration (s);
* ``/particle/ground_truth`` (geometry_msgs/PointStamped): the particle at every scan, m,
  stamped with its scan's stamp;
* with ``reference_run`` (the library's default), the closed-loop run at the given
  parameters: ``/photon_scan``, ``/stage/command``, ``/stage/state``, ``/tracker/estimate``,
  ``/episode/result``. Commands and estimates are what the tracker node computes from the
  written scans (bit for bit: the scan centre in m, as on the wire); states and the result
  are the core runner's (within ~1e-7 nm of the graph, which rounds positions to m).

Stamps are the lockstep graph's: scan k of an episode that starts after ``first_scan``
scans is stamped ``(first_scan + k) * period``, and so is its bag (receive) time. The
reference run covers every scan of the trajectory (it does not stop at loss; the result
message says whether and when the episode was lost), so the trajectory is complete.

No rclpy import: messages are CDR-serialized with rosbags and the project's .msg files.
"""

from __future__ import annotations

import glob
import math
import shutil
import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from dh_tracker_bag.core import BagError, BagReader, BagWriter, make_qos, make_typestore
from dh_tracker_common.core.validation import ConfigError
from dh_tracker_control.core.tracker import estimate, next_command_nm
from dh_tracker_sim.core.config import MotionConfig
from dh_tracker_sim.core.physics import brownian_trajectory_nm, scan_angles_rad, stage_step_nm

from .core.episode import EpisodeBatch, EpisodeConfig, n_scans, run_episodes
from .core.recorded import RecordedEpisodes

__all__ = ["TOPICS", "EpisodeBagSummary", "RecordedEpisodeWarning", "episode_bag_paths",
           "library_config", "library_dir", "load_episodes", "write_episode_bag", "write_library"]

#: the graph's topic names (dh_tracker_common.topics, which imports rclpy), absolute
TOPICS = {
    "photon_scan": "/photon_scan",
    "stage_command": "/stage/command",
    "stage_state": "/stage/state",
    "tracker_estimate": "/tracker/estimate",
    "ground_truth": "/particle/ground_truth",
    "episode_event": "/episode/event",
    "episode_result": "/episode/result",
}
_TYPES = {
    "photon_scan": "dh_tracker_msgs/msg/PhotonScan",
    "stage_command": "geometry_msgs/msg/PointStamped",
    "stage_state": "geometry_msgs/msg/PointStamped",
    "tracker_estimate": "dh_tracker_msgs/msg/TrackerEstimate",
    "ground_truth": "geometry_msgs/msg/PointStamped",
    "episode_event": "dh_tracker_msgs/msg/EpisodeEvent",
    "episode_result": "dh_tracker_msgs/msg/EpisodeResult",
}
# The QoS the graph's publishers offer (dh_tracker_common.topics LOOP / STATE / EVENTS).
_LOOP = make_qos(depth=20000)
_QOS = {
    "photon_scan": _LOOP, "stage_command": _LOOP, "tracker_estimate": _LOOP,
    "ground_truth": _LOOP,
    "stage_state": make_qos(depth=1000, transient_local=True),
    "episode_event": make_qos(depth=100, transient_local=True),
    "episode_result": make_qos(depth=100, transient_local=True),
}
EVENT_START, EVENT_END = 0, 1
STATE_LOCKED = 1
_M = 1e-9  # m per nm


@dataclass(frozen=True)
class EpisodeBagSummary:
    """What :func:`write_episode_bag` wrote."""

    path: Path
    seed: int
    diffusion_um2_per_s: float
    n_scans: int
    messages: int
    tracking_time_s: float | None   #: of the reference run (None without one)
    lost: bool | None


def _stamp(store: Any, ns: int) -> Any:
    Time = store.types["builtin_interfaces/msg/Time"]
    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def _point(store: Any, xyz_nm: ArrayLike) -> Any:
    # As dh_tracker_common.conversions.nm_to_point: the same floats as the nodes send.
    x, y, z = (float(v) / 1e9 for v in np.asarray(xyz_nm, dtype=float))
    return store.types["geometry_msgs/msg/Point"](x=x, y=y, z=z)


def write_episode_bag(
    path: str | Path,
    *,
    seed: int,
    config: EpisodeConfig,
    trajectory_nm: ArrayLike | None = None,
    reference_run: bool = True,
    episode_index: int = 0,
    first_scan: int = 0,
    frame_id: str = "stage",
    reference: EpisodeBatch | None = None,
    reference_index: int = 0,
) -> EpisodeBagSummary:
    """Write one episode as a bag directory ``path``.

    Args:
        seed: the episode's seed (photon stream; and the trajectory's, unless given).
        config: the episode (D in ``config.motion``, duration, rate, PSF, gains used by the
            reference run).
        trajectory_nm: the particle at each scan, ``(K, 3)`` nm, starting at the stage
            origin; default: the seed's own Brownian motion (what the instrument draws).
        reference_run: also write the closed-loop run at ``config`` (scans, commands,
            states, estimates, result).
        episode_index, first_scan: the graph's episode counter and the scans before this
            episode (its stamps start at ``first_scan * period``).
        reference, reference_index: a precomputed ``run_episodes(config, seeds,
            record=True, stop_on_loss=False)`` batch and this episode's row in it (batching
            the seeds of a library is much faster than one run per bag); its trajectory is
            used.

    Raises:
        BagError: ``path`` exists.
        ConfigError: a trajectory of the wrong shape.
    """
    steps = n_scans(config)
    period_ns = int(round(1e9 / config.scan.rate_hz))
    seeds = np.array([seed], dtype=np.uint64)
    if reference is not None:
        if reference.trace is None or int(reference.seeds[reference_index]) != int(seed):
            raise ConfigError(f"reference row {reference_index} is not a recorded run of "
                              f"seed {seed}")
        traj = reference.trace.particle_nm[reference_index]
    elif trajectory_nm is None:
        traj = brownian_trajectory_nm(seeds, steps, config.motion.diffusion_um2_per_s,
                                      config.scan.period_s)[0]
    else:
        traj = np.asarray(trajectory_nm, dtype=float)
        if traj.ndim != 2 or traj.shape[1] != 3 or traj.shape[0] < steps:
            raise ConfigError(f"trajectory_nm has shape {traj.shape}; expected (>= {steps}, 3)")
        traj = traj[:steps]
    store = make_typestore()
    T = store.types
    stamps = [(first_scan + k) * period_ns for k in range(steps)]
    d_m2 = config.motion.diffusion_um2_per_s * 1e-12
    duration = steps * config.scan.period_s
    messages = 0
    tracking = lost = None

    with BagWriter(path, typestore=store, chunk_interval_s=0.0,
                   chunk_size_bytes=1 << 20) as bag:
        wanted = list(TOPICS) if reference_run else ["ground_truth", "episode_event"]
        ch = {key: bag.add_topic(TOPICS[key], _TYPES[key], qos=[_QOS[key]]) for key in wanted}

        def put(key: str, stamp_ns: int, msg: Any) -> None:
            nonlocal messages
            bag.write(ch[key], stamp_ns, store.serialize_cdr(msg, _TYPES[key]))
            messages += 1

        def header(ns: int) -> Any:
            return T["std_msgs/msg/Header"](stamp=_stamp(store, ns), frame_id=frame_id)

        def event(kind: int, ns: int, scans: int) -> Any:
            return T["dh_tracker_msgs/msg/EpisodeEvent"](
                header=header(ns), episode_index=episode_index, seed=int(seed),
                diffusion_coefficient=d_m2, duration=duration, scans=scans, event=kind)

        PS = T["geometry_msgs/msg/PointStamped"]
        start_ns = stamps[0]
        put("episode_event", start_ns, event(EVENT_START, start_ns, 0))
        if not reference_run:
            for k in range(steps):
                put("ground_truth", stamps[k], PS(header=header(stamps[k]),
                                                  point=_point(store, traj[k])))
        else:
            i = reference_index if reference is not None else 0
            run = reference if reference is not None else run_episodes(
                config, seeds, trajectories_nm=traj[None], record=True, stop_on_loss=False)
            tr = run.trace
            assert tr is not None
            angles = scan_angles_rad(config.scan.n_points)
            ctrl = config.controller
            est = estimate(tr.counts[i], angles, ctrl.min_peak_separation_rad)
            lag_xy, lag_z = config.stage.lag_factors(config.scan.period_s)
            stage = tr.stage_nm[i]
            last_state = stage_step_nm(stage[-1], tr.command_nm[i, -1], lag_xy, lag_z,
                                       config.stage.travel_xy_nm, config.stage.travel_z_nm)
            states = np.vstack([stage[1:], last_state[None]])
            # The tracker node acts on the centre as it crossed the wire (m), so its
            # commands can differ from the core's by an ulp: write what the node computes.
            wire_nm = np.array([[float(v) / 1e9 for v in c] for c in stage]) * 1e9
            commands_nm = next_command_nm(wire_nm, est, ctrl)
            angle_list = angles.tolist()
            Scan = T["dh_tracker_msgs/msg/PhotonScan"]
            Est = T["dh_tracker_msgs/msg/TrackerEstimate"]
            for k in range(steps):
                ns = stamps[k]
                put("photon_scan", ns, Scan(
                    header=header(ns), scan_index=k, episode_index=episode_index,
                    centre=_point(store, stage[k]), radius=config.scan.scan_radius_nm * _M,
                    angles=np.asarray(angle_list, dtype=np.float64),
                    counts=tr.counts[i, k].astype(np.uint32),
                    dwell_time=config.scan.dwell_time_s))
                put("ground_truth", ns, PS(header=header(ns), point=_point(store, traj[k])))
                command = _point(store, commands_nm[k])
                put("stage_command", ns, PS(header=header(ns), point=command))
                put("tracker_estimate", ns, Est(
                    header=header(ns), scan_index=k, e_x=float(est.e_x[k]),
                    e_y=float(est.e_y[k]), theta_hat=float(est.theta_hat[k]),
                    z_error=-float(est.theta_hat[k]) / ctrl.rotation_rad_per_nm * _M,
                    total_counts=int(est.total[k]), command=command,
                    lock_state=STATE_LOCKED))
                put("stage_state", ns, PS(header=header(ns), point=_point(store, states[k])))
            m = run.metrics
            end_ns = stamps[-1] + period_ns
            tracking, lost = float(m.tracking_time_s[i]), bool(m.lost[i])
            result = T["dh_tracker_msgs/msg/EpisodeResult"](
                header=header(end_ns), episode_index=episode_index, seed=int(seed),
                diffusion_coefficient=d_m2, duration=duration, tracking_time=tracking,
                lost=lost, scans=int(m.tracked_scans[i]),
                error_xy=float(m.error_xy_nm[i]) * _M, error_xyz=float(m.error_xyz_nm[i]) * _M,
                mae=np.asarray(m.mae_nm[i], dtype=np.float64) * _M,
                mean_counts_per_scan=float(m.mean_counts_per_scan[i]),
                count_rate=float(m.count_rate_kcps[i]) * 1e3,
                # a simulated episode meets every deadline of its declared delay
                loop_delay_scans=int(config.delay_scans), deadline_misses=0, max_lateness=0.0)
        end_ns = stamps[-1] + period_ns
        put("episode_event", end_ns, event(EVENT_END, end_ns, steps))
        if reference_run:
            put("episode_result", end_ns, result)
    return EpisodeBagSummary(Path(path), int(seed), config.motion.diffusion_um2_per_s, steps,
                             messages, tracking, lost)


# -- loading ----------------------------------------------------------------------------------
def _is_bag(path: Path) -> bool:
    return path.is_dir() and (path / "metadata.yaml").is_file()


def episode_bag_paths(paths: str | Path | Iterable[str | Path]) -> list[Path]:
    """Bag directories named by ``paths``: bag directories, directories holding bags (at any
    depth), or glob patterns; sorted within each entry.

    Raises:
        BagError: an entry matches nothing, or a directory holds no bag.
    """
    entries = [paths] if isinstance(paths, (str, Path)) else list(paths)
    out: list[Path] = []
    for entry in entries:
        p = Path(entry)
        if _is_bag(p):
            out.append(p)
        elif p.is_dir():
            found = sorted(m.parent for m in p.rglob("metadata.yaml"))
            if not found:
                interrupted = sorted(m.parent for m in p.rglob("*.mcap"))
                hint = (f" ({len(interrupted)} interrupted recordings without metadata.yaml: "
                        "run `recover` on them)" if interrupted else "")
                raise BagError(p, f"holds no rosbag2 bag{hint}")
            out.extend(found)
        else:
            matches = sorted(Path(m) for m in glob.glob(str(entry)))
            bags = [m for m in matches if _is_bag(m)]
            if not bags:
                raise BagError(p, "no such bag directory, and no bag matches it as a glob")
            out.extend(bags)
    return out


@dataclass
class _Episode:
    bag: Path
    index: int
    seed: int
    d_m2_per_s: float
    start_ns: int
    end_ns: int | None = None
    truth: list[tuple[int, tuple[float, float, float]]] | None = None
    centre_nm: np.ndarray | None = None
    rate_hz: float | None = None        #: from scan 0's dwell time x points, when recorded


def _read_bag(path: Path) -> list[_Episode]:
    wanted = [TOPICS["episode_event"], TOPICS["ground_truth"], TOPICS["photon_scan"]]
    with BagReader(path) as bag:
        names = {t.topic for t in bag.topics()}
        for need in (TOPICS["episode_event"], TOPICS["ground_truth"]):
            if need not in names:
                raise BagError(path, f"has no {need} topic; an episode bag needs "
                               f"{TOPICS['episode_event']} and {TOPICS['ground_truth']}")
        episodes: dict[int, _Episode] = {}
        order: list[int] = []
        scans: dict[int, tuple[int, int, np.ndarray]] = {}   # stamp -> episode, k, centre
        scan_rates: dict[int, float] = {}                    # episode -> 1 / (dwell * n)
        truth: list[tuple[int, tuple[float, float, float]]] = []
        for msg in bag.messages(wanted):
            m = bag.decode(msg)
            if msg.topic == TOPICS["episode_event"]:
                ns = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
                if m.event == EVENT_START:
                    episodes[int(m.episode_index)] = _Episode(
                        path, int(m.episode_index), int(m.seed),
                        float(m.diffusion_coefficient), ns)
                    order.append(int(m.episode_index))
                elif m.event == EVENT_END and int(m.episode_index) in episodes:
                    episodes[int(m.episode_index)].end_ns = ns
            elif msg.topic == TOPICS["photon_scan"]:
                ns = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
                scans[ns] = (int(m.episode_index), int(m.scan_index),
                             np.array([m.centre.x, m.centre.y, m.centre.z]) * 1e9)
                if m.dwell_time > 0 and len(m.counts):
                    scan_rates.setdefault(int(m.episode_index),
                                          1.0 / (float(m.dwell_time) * len(m.counts)))
            else:
                ns = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
                truth.append((ns, (m.point.x, m.point.y, m.point.z)))
    if not order:
        raise BagError(path, f"has no START event on {TOPICS['episode_event']}; cannot tell "
                       "its episodes apart")
    for e in episodes.values():
        e.truth = []
        e.rate_hz = scan_rates.get(e.index)
    starts = sorted((episodes[i].start_ns, i) for i in order)
    seen: set[int] = set()
    for ns, xyz in truth:
        if ns in seen:                      # a lockstep re-send repeats scan and truth
            continue
        seen.add(ns)
        if ns in scans:                     # paired with its scan: exact episode
            index, k, centre = scans[ns]
            if index not in episodes:
                continue
            if k == 0:
                episodes[index].centre_nm = centre
        else:                               # by time: the last START at or before it
            before = [i for s, i in starts if s <= ns]
            if not before:
                continue
            index = before[-1]
            end = episodes[index].end_ns
            if end is not None and ns >= end:
                continue
        episodes[index].truth.append((ns, xyz))  # type: ignore[union-attr]
    return [episodes[i] for i in order]


class RecordedEpisodeWarning(UserWarning):
    """An episode bag that :func:`load_episodes` reads, but not as a whole episode."""


def load_episodes(paths: str | Path | Iterable[str | Path], *,
                  n_scans: int | None = None) -> RecordedEpisodes:
    """Recorded episodes from bags, for the tuner and the batch evaluator.

    Args:
        paths: bag directories, directories of bags, or glob patterns (see
            :func:`episode_bag_paths`); multi-episode bags (a graph run with several
            episodes) are split at their START events.
        n_scans: keep the first ``n_scans`` scans of every episode (episodes must have at
            least that many). Default: every episode must have the same length.

    Returns:
        :class:`RecordedEpisodes` with trajectories in nm relative to each episode's first
        scan centre (the stage start; the first ground-truth sample where the bag has no
        photon scans), seeds from the START events, the rate from the scans' dwell time x
        points (else from the stamps' spacing), sources ``"<bag>"`` or
        ``"<bag>#<episode_index>"`` for multi-episode bags.

    Raises:
        BagError: a bag is missing, interrupted, corrupt, or not an episode bag; episodes
            have different D, rates or lengths (naming the bags and the values).
    """
    bags = episode_bag_paths(paths)
    episodes: list[_Episode] = []
    for bag in bags:
        found = _read_bag(bag)
        episodes.extend(found)
    if not episodes:
        raise BagError(bags[0] if bags else Path(str(paths)), "holds no episodes")
    multi = {e.bag for e in episodes if sum(x.bag == e.bag for x in episodes) > 1}
    sources = [f"{e.bag}#{e.index}" if e.bag in multi else str(e.bag) for e in episodes]

    ds = sorted({e.d_m2_per_s for e in episodes})
    if len(ds) > 1:
        by_d = {d: next(s for s, e in zip(sources, episodes, strict=True) if e.d_m2_per_s == d)
                for d in ds}
        listing = ", ".join(f"{d * 1e12:g} um^2/s ({src})" for d, src in by_d.items())
        raise BagError(bags[0], f"episodes have {len(ds)} different D values: {listing}; "
                       "expected one D per set (load each D's bags separately)")
    # The scan rate: each scan's dwell time x points is its period (exact, whatever the wall
    # clock did in a real-time run); without scans, the lockstep stamps' spacing.
    rates = []
    for e, src in zip(episodes, sources, strict=True):
        if len(e.truth or []) < 2:
            raise BagError(e.bag, f"episode {e.index} ({src}) has {len(e.truth or [])} "
                           "ground-truth samples; expected at least 2")
        if e.rate_hz is not None:
            rates.append(e.rate_hz)
            continue
        dt = np.diff(np.array([t for t, _ in e.truth]))  # type: ignore[union-attr]
        rates.append(1e9 / float(np.median(dt)))
    rate = float(np.median(rates))
    if abs(rate - round(rate)) < 1e-6 * rate:
        rate = float(round(rate))
    for e, src in zip(episodes, sources, strict=True):
        first_ns = e.truth[0][0]  # type: ignore[index]
        missed = int(round((first_ns - e.start_ns) * 1e-9 * rate))
        if missed > 0:
            warnings.warn(f"{src}: episode {e.index} (seed {e.seed}) is recorded from scan "
                          f"{missed} on, not from its START: the recording joined the running "
                          "episode (its START event came as the latched copy); its "
                          "trajectory is the recorded part, relative to the first recorded "
                          "position", RecordedEpisodeWarning, stacklevel=2)
    for r, src in zip(rates, sources, strict=True):
        if abs(r - rate) > 0.01 * rate:
            raise BagError(Path(src.split("#")[0]), f"scan rate {r:.6g} Hz differs from the "
                           f"others' {rate:.6g} Hz; expected one rate per set")
    lengths = [len(e.truth or []) for e in episodes]
    if n_scans is None:
        if len(set(lengths)) > 1:
            listing = ", ".join(f"{src}: {n}" for src, n in zip(sources, lengths, strict=True))
            raise BagError(bags[0], f"episodes have different lengths (scans: {listing}); "
                           "pass n_scans to cut them to a common length")
        keep = lengths[0]
    else:
        short = [(src, n) for src, n in zip(sources, lengths, strict=True) if n < n_scans]
        if short:
            raise BagError(Path(short[0][0].split("#")[0]),
                           f"episode has {short[0][1]} scans; expected at least n_scans = "
                           f"{n_scans}")
        keep = int(n_scans)
    traj = np.empty((len(episodes), keep, 3))
    for i, e in enumerate(episodes):
        xyz = np.array([p for _, p in e.truth[:keep]]) * 1e9  # type: ignore[index]
        origin = e.centre_nm if e.centre_nm is not None else xyz[0]
        traj[i] = xyz - origin
    return RecordedEpisodes(np.array([e.seed for e in episodes], dtype=np.uint64), traj,
                            ds[0] * 1e12, rate, tuple(sources))


def library_config(diffusion_um2_per_s: float, duration_s: float,
                   base: EpisodeConfig | None = None) -> EpisodeConfig:
    """``base`` (default: the graph's defaults) with D and the duration replaced."""
    base = base or EpisodeConfig()
    if not math.isfinite(duration_s) or duration_s <= 0:
        raise ConfigError(f"duration_s = {duration_s}; expected > 0 s")
    return replace(base, motion=MotionConfig(diffusion_um2_per_s=diffusion_um2_per_s),
                   duration_s=float(duration_s))


def library_dir(out: str | Path, diffusion_um2_per_s: float) -> Path:
    """The folder of one D's bags in a library written by :func:`write_library`."""
    return Path(out) / f"d_{diffusion_um2_per_s:g}um2_per_s"


def _bag_path(out: Path, d: float, seed: int) -> Path:
    return library_dir(out, d) / f"seed_{seed:06d}"


def _complete_bag(path: Path) -> bool:
    """A bag BagWriter closed: it writes metadata.yaml last."""
    return (path / "metadata.yaml").is_file()


def write_library(out: str | Path, seeds: Sequence[int], diffusion_um2_per_s: Sequence[float],
                  duration_s: float, *, base: EpisodeConfig | None = None,
                  reference_run: bool = True, batch_size: int = 32,
                  progress: Any = None, resume: bool = False) -> list[EpisodeBagSummary]:
    """One bag per (D, seed): ``out/d_<D>um2_per_s/seed_<seed>``; ``load_episodes`` on a
    ``d_*`` directory gives that D's set. The reference runs of ``batch_size`` seeds are
    simulated together (batch-first core), then written one bag each.

    ``resume``: finish a library whose writing was interrupted: a complete bag (one with its
    ``metadata.yaml``) is kept and not written again, an unfinished one (no metadata.yaml:
    the bag being written when it stopped) is removed and written anew; the same seed gives
    the same bag. Returns the bags written by this call.
    """
    out = Path(out)
    written = []
    todo_by_d = {d: [int(x) for x in seeds] for d in diffusion_um2_per_s}
    if resume:
        todo_by_d = {d: [x for x in todo if not _complete_bag(_bag_path(out, d, x))]
                     for d, todo in todo_by_d.items()}
    total = sum(len(todo) for todo in todo_by_d.values())
    for d, todo in todo_by_d.items():
        config = library_config(d, duration_s, base)
        for start in range(0, len(todo), batch_size):
            chunk = todo[start:start + batch_size]
            run = run_episodes(config, np.array(chunk, dtype=np.uint64), record=True,
                               stop_on_loss=False) if reference_run else None
            for row, seed in enumerate(chunk):
                path = _bag_path(out, d, seed)
                if resume and path.exists():
                    shutil.rmtree(path)                 # unfinished: interrupted mid-write
                written.append(write_episode_bag(path, seed=seed, config=config,
                                                 reference_run=reference_run, reference=run,
                                                 reference_index=row))
                if progress is not None:
                    progress(len(written), total, written[-1])
    return written
