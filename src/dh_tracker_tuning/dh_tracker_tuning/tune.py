"""tune: PSO tuning of Theta = [G, R, n_CirclePts, r_scan, k_3] against recorded episodes.

Runs Algorithm 1 (:func:`dh_tracker_tuning.core.algorithm1.tune`) on episode bags (or, without
``--episodes``, on simulated episodes of the configured seeds) and writes to ``--output-dir``:

* ``tuned_params.yaml``: ``instrument:`` and ``tracker:`` sections with the tuned values
  under the names those nodes declare; load it as a last ``--params-file``
  (``graph --params-file OUT/tuned_params.yaml``);
* ``tuning_report.json``: J, rho, mean T_track, mean C_bar, per-axis MAE, the Theta
  history of every attempt and iteration, the settings, the episodes' sources, wall time;
* ``tuning_history.png``: best J per iteration;
* ``checkpoints/``: the state after every iteration. Ctrl-C keeps it; the same command
  resumes to the identical result.

    tune --episodes episodes/d_1um2_per_s --output-dir tuning --swarm-size 64 --max-iter 150

The option table :data:`OPTIONS` is shared with the ``tuner`` node (its ROS parameters).
No ROS is needed here.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .core.algorithm1 import PAPER_BOUNDS

__all__ = ["OPTIONS", "Option", "TuningJob", "main", "prepare", "tuned_parameters",
           "write_outputs"]


@dataclass(frozen=True)
class Option:
    """One setting of a tuning run: a ``tune`` option and a ``tuner`` node parameter."""

    name: str
    default: Any
    description: str
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] = ()


#: Every setting, with its default (the paper's), unit and range.
OPTIONS: tuple[Option, ...] = (
    Option("episodes", [], "training episode bags (bag directories, directories of bags or "
           "globs); empty: simulated episodes of the train seeds"),
    Option("validation_episodes", [], "validation episode bags, at least t_val + one scan "
           "long; empty: simulated fresh episodes of the validation seeds"),
    Option("output_dir", "tuning", "where tuned_params.yaml, tuning_report.json and "
           "checkpoints/ go"),
    Option("resume", True, "continue from output_dir/checkpoints if they exist"),
    Option("diffusion_um2_per_s", -1.0, "D the tuning is for, um^2/s (negative: the "
           "episodes' D; 1.0 for simulated episodes)", -1.0, 1000.0),
    Option("duration_s", 0.0, "training episode length, s (0: the episodes' length; 9 s "
           "for simulated episodes)", 0.0, 1e5),
    Option("executor", "process", "where candidates are evaluated",
           choices=("process", "serial", "dask")),
    Option("dask_scheduler_address", "", "Dask scheduler (executor dask), e.g. "
           "tcp://host:8786"),
    Option("workers", 0, "worker processes of executor process (0: os.cpu_count())", 0, 4096),
    Option("backend", "auto", "evaluator backend (auto, numpy, numba, ...)"),
    # Algorithm 1 (TuneConfig)
    Option("alpha", 0.01, "weight of E[C_bar] in J, s per count", 0.0, 1e6),
    Option("lambda_std", 0.5, "weight of Std(T_track) in J", 0.0, 1e6),
    Option("bounds_G", list(PAPER_BOUNDS[0]), "[low, high] of G, counts per scan point"),
    Option("bounds_R_nm", list(PAPER_BOUNDS[1]), "[low, high] of R, nm"),
    Option("bounds_n_points", list(PAPER_BOUNDS[2]), "[low, high] of n_CirclePts (integer)"),
    Option("bounds_r_scan_nm", list(PAPER_BOUNDS[3]), "[low, high] of r_scan, nm"),
    Option("bounds_k3_nm_per_rad", list(PAPER_BOUNDS[4]), "[low, high] of k_3, nm/rad"),
    Option("geometry_reading", "swapped", "how Theta's R and r_scan map to the scan and lobe "
           "radii (docs/paper_study.md)", choices=("swapped", "literal")),
    Option("n_train_episodes", 20, "simulated training episodes |S_opt|", 2, 10**6),
    Option("train_seed_start", 0, "first simulated training seed", 0, 2**62),
    Option("n_val_episodes", 100, "simulated validation episodes N_s", 1, 10**7),
    Option("val_seed_start", 1_000_000, "first simulated validation seed", 0, 2**62),
    Option("t_val_s", 0.0, "validation time t_val, s (0: 9 s for D <= 7 um^2/s, else 1 s)",
           0.0, 1e5),
    Option("rho_star", 0.9, "required validation success rate rho*", 0.0, 1.0),
    Option("max_restarts", 3, "R_max: PSO restarts while rho < rho*", 0, 1000),
    Option("swarm_size", 64, "PSO particles", 2, 10**6),
    Option("max_iter", 150, "PSO iterations at most", 1, 10**6),
    Option("velocity_tol", 1e-4, "stop when max |v| / width falls below this", 0.0, 1e3),
    Option("stall_iterations", 20, "stop when the best J improved by less than "
           "function_tolerance over this many iterations (MATLAB particleswarm's rule; 0: off)",
           0, 10**6),
    Option("function_tolerance", 1e-6, "stall tolerance, relative to max(1, |J|)", 0.0, 1e3),
    Option("inertia", 0.7298, "PSO inertia w", -1.0, 1.0),
    Option("cognitive", 1.49618, "PSO cognitive coefficient c1", 0.0, 10.0),
    Option("social", 1.49618, "PSO social coefficient c2", 0.0, 10.0),
    Option("max_velocity", 0.5, "velocity clip, fraction of the bound width", 1e-9, 10.0),
    Option("seed_swarm_with_base", True, "put the current parameters into the first swarm"),
    Option("refine", True, "local refinement after each PSO (episodes fixed)"),
    Option("refine_method", "Powell", "scipy.optimize.minimize method",
           choices=("Powell", "L-BFGS-B")),
    Option("refine_maxfev", 200, "refinement evaluations at most", 1, 10**7),
    Option("pso_seed", 0, "seed of the PSO's random numbers", 0, 2**62),
    # Fixed parts of the model (the paper's)
    Option("lobe_sigma_nm", 200.0, "sigma_DH, nm", 1.0, 1e5),
    Option("rotation_rad_per_nm", 0.001, "k_theta, rad/nm", 1e-9, 10.0),
    Option("background_counts", 1.0, "N_B, counts per scan point", 0.0, 50.0),
    Option("k1_nm_per_count", 2.0, "gain on e_x, nm per count", 0.0, 1e4),
    Option("k2_nm_per_count", 2.0, "gain on e_y, nm per count", 0.0, 1e4),
    Option("gamma_nm", 500.0, "loss threshold gamma, nm", 1e-9, 1e6),
    Option("rate_hz", 2000.0, "scan rate, Hz", 1.0, 1e5),
    Option("delay_scans", 0, "the loop's delay m: the command answering scan k acts on scan "
           "k + 1 + m (with m > 0 the delay-compensated command, a = |K| J)", 0, 10_000),
)

_BY_NAME = {o.name: o for o in OPTIONS}
_BOUND_OPTIONS = ("bounds_G", "bounds_R_nm", "bounds_n_points", "bounds_r_scan_nm",
                  "bounds_k3_nm_per_rad")
_TUNE_FIELDS = ("alpha", "lambda_std", "geometry_reading", "n_train_episodes",
                "train_seed_start", "n_val_episodes", "val_seed_start", "rho_star",
                "max_restarts", "swarm_size", "max_iter", "velocity_tol", "stall_iterations",
                "function_tolerance", "inertia",
                "cognitive", "social", "max_velocity", "seed_swarm_with_base", "refine",
                "refine_method", "refine_maxfev", "pso_seed", "backend")


class OptionError(ValueError):
    """A bad setting of a tuning run (names it, its value and what was expected)."""


def _check(values: Mapping[str, Any]) -> dict[str, Any]:
    unknown = sorted(set(values) - set(_BY_NAME))
    if unknown:
        raise OptionError(f"unknown tuning option(s) {unknown}; expected some of "
                          f"{sorted(_BY_NAME)}")
    out = {o.name: values.get(o.name, o.default) for o in OPTIONS}
    for o in OPTIONS:
        v = out[o.name]
        if o.choices and v not in o.choices:
            raise OptionError(f"{o.name} = {v!r} is invalid; expected one of {o.choices}")
        if o.low is not None and isinstance(v, (int, float)) and not isinstance(v, bool) \
                and not (o.low <= v <= o.high):  # type: ignore[operator]
            raise OptionError(f"{o.name} = {v!r} is out of range; expected a value in "
                              f"[{o.low:g}, {o.high:g}]")
    for name in ("episodes", "validation_episodes"):
        out[name] = [str(p) for p in (out[name] or []) if str(p)]
    for name in _BOUND_OPTIONS:
        pair = list(out[name])
        if len(pair) != 2:
            raise OptionError(f"{name} = {pair!r} is invalid; expected [low, high]")
        try:
            low, high = (float(v) for v in pair)
        except (TypeError, ValueError):
            raise OptionError(f"{name} = {pair!r} is not numeric; expected [low, high]") \
                from None
        if not (math.isfinite(low) and math.isfinite(high) and low < high):
            raise OptionError(f"{name} = [{low:g}, {high:g}] is invalid; expected finite "
                              "low < high")
        if name == "bounds_n_points" and math.ceil(low) > math.floor(high):
            raise OptionError(f"{name} = [{low:g}, {high:g}] holds no integer; expected at "
                              "least one number of scan points")
    if out["executor"] == "dask" and not out["dask_scheduler_address"]:
        raise OptionError("executor = 'dask' needs dask_scheduler_address (e.g. "
                          "tcp://127.0.0.1:8786)")
    return out


@dataclass
class TuningJob:
    """A prepared tuning run: checked settings, the episodes, the configurations."""

    options: dict[str, Any]
    base: Any                 # EpisodeConfig
    config: Any               # TuneConfig
    train: Any                # RecordedEpisodes
    validation: Any | None    # RecordedEpisodes or None (simulated by tune)
    output_dir: Path

    @property
    def checkpoint_dir(self) -> Path:
        return self.output_dir / "checkpoints"

    def has_checkpoints(self) -> bool:
        return self.checkpoint_dir.is_dir() and any(self.checkpoint_dir.glob("pso_attempt*"))


def _load_bags(name: str, paths: Sequence[str], n_scans: int | None) -> Any:
    from dh_tracker_bag.core import BagError

    from .episode_bags import load_episodes

    for p in paths:
        if not any(ch in p for ch in "*?[") and not os.path.exists(p):
            raise OptionError(f"{name}: {p!r} does not exist; expected an episode bag "
                              "directory, a directory of bags or a glob")
    try:
        return load_episodes(paths, n_scans=n_scans)
    except BagError as error:
        raise OptionError(f"{name}: {error}") from None


def prepare(values: Mapping[str, Any]) -> TuningJob:
    """Check the settings, read the episodes, build the configurations.

    Raises:
        OptionError: a bad setting, a missing episode path, unreadable bags, episodes of
            another D than ``diffusion_um2_per_s``.
        ConfigError: invalid model or Algorithm 1 settings (naming them).
    """
    from dh_tracker_control.core.tracker import ControllerConfig
    from dh_tracker_sim.core.config import MotionConfig, PsfConfig, ScanConfig

    from .core.algorithm1 import TuneConfig
    from .core.episode import EpisodeConfig
    from .core.recorded import RecordedEpisodes

    o = _check(values)
    d = o["diffusion_um2_per_s"]
    train = _load_bags("episodes", o["episodes"], None) if o["episodes"] else None
    if train is not None:
        if d >= 0 and not math.isclose(train.diffusion_um2_per_s, d, rel_tol=1e-9,
                                       abs_tol=1e-12):
            raise OptionError(f"diffusion_um2_per_s = {d:g} but the episodes have D = "
                              f"{train.diffusion_um2_per_s:g} um^2/s ({train.sources[0]}); "
                              "expected the episodes' D (or a negative value to take it)")
        d = train.diffusion_um2_per_s
        if not math.isclose(train.rate_hz, o["rate_hz"], rel_tol=1e-9):
            raise OptionError(f"rate_hz = {o['rate_hz']:g} but the episodes were recorded at "
                              f"{train.rate_hz:g} Hz; expected the episodes' rate")
    elif d < 0:
        d = 1.0
    duration = o["duration_s"] or (train.duration_s if train is not None else 9.0)
    psf = PsfConfig(lobe_sigma_nm=o["lobe_sigma_nm"], rotation_rad_per_nm=o["rotation_rad_per_nm"],
                    background_counts=o["background_counts"])
    base = EpisodeConfig(
        psf=psf, scan=ScanConfig(rate_hz=o["rate_hz"]),
        motion=MotionConfig(diffusion_um2_per_s=d),
        controller=ControllerConfig(k1_nm_per_count=o["k1_nm_per_count"],
                                    k2_nm_per_count=o["k2_nm_per_count"],
                                    rotation_rad_per_nm=o["rotation_rad_per_nm"]),
        gamma_nm=o["gamma_nm"], duration_s=float(duration),
        delay_scans=int(o["delay_scans"]), delay_compensation=int(o["delay_scans"]) > 0)
    cfg = TuneConfig(
        **{k: o[k] for k in _TUNE_FIELDS},
        bounds=tuple(tuple(float(v) for v in o[b]) for b in _BOUND_OPTIONS),
        t_val_s=o["t_val_s"] or None)
    if train is None:
        from .core.episode import n_scans as steps_of
        train = RecordedEpisodes.simulate(cfg.train_seeds, d, steps_of(base), o["rate_hz"])
    validation = None
    if o["validation_episodes"]:
        validation = _load_bags("validation_episodes", o["validation_episodes"], None)
    return TuningJob(o, base, cfg, train, validation, Path(o["output_dir"]))


def tuned_parameters(theta: Sequence[float], base: Any, geometry_reading: str
                     ) -> dict[str, dict[str, Any]]:
    """``{node: {parameter: value}}`` of Theta, under the names the instrument and tracker
    nodes declare (Theta's R and r_scan mapped by ``evaluator.theta_to_config``)."""
    from .core.evaluator import theta_to_config

    c = theta_to_config(np.asarray(theta, dtype=float), base, geometry_reading)  # type: ignore
    return {
        "instrument": {
            "diffusion_um2_per_s": float(c.motion.diffusion_um2_per_s),
            "rate_hz": float(c.scan.rate_hz),
            "peak_counts": float(c.psf.peak_counts),
            "lobe_radius_nm": float(c.psf.lobe_radius_nm),
            "lobe_sigma_nm": float(c.psf.lobe_sigma_nm),
            "rotation_rad_per_nm": float(c.psf.rotation_rad_per_nm),
            "background_counts": float(c.psf.background_counts),
            "n_points": int(c.scan.n_points),
            "scan_radius_nm": float(c.scan.scan_radius_nm),
        },
        "tracker": {
            "k1_nm_per_count": float(c.controller.k1_nm_per_count),
            "k2_nm_per_count": float(c.controller.k2_nm_per_count),
            "k3_nm_per_rad": float(c.controller.k3_nm_per_rad),
            "xy_error_sign": int(c.controller.xy_error_sign),
            "z_error_sign": int(c.controller.z_error_sign),
            "min_peak_separation_rad": float(c.controller.min_peak_separation_rad),
            "rotation_rad_per_nm": float(c.controller.rotation_rad_per_nm),
            **_compensation(c),
        },
    }


def _compensation(c: Any) -> dict[str, Any]:
    """The tracker's delay-compensated command as tuned (only for a delayed loop)."""
    if not c.delay_compensation:
        return {}
    from dh_tracker_control.core.tracker import loop_gains_of

    a = loop_gains_of(c.controller.gains)
    return {"delay_compensation": True, "compensation_loop_gain_xy": float(a[0]),
            "compensation_loop_gain_z": float(a[2])}


def _json_float(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def write_outputs(job: TuningJob, result: Any, wall_time_s: float) -> dict[str, Path]:
    """Write tuned_params.yaml, tuning_report.json and tuning_history.png; their paths."""
    import yaml

    from .core.checkpoint import write_atomic
    from .core.evaluator import THETA_NAMES

    out = job.output_dir
    out.mkdir(parents=True, exist_ok=True)
    params = tuned_parameters(result.theta, job.base, job.config.geometry_reading)
    header = (f"# Tuned by `tune` (PSO, Algorithm 1) for D = "
              f"{job.base.motion.diffusion_um2_per_s:g} um^2/s: J = {result.j:.6g} s, "
              f"rho = {result.rho:.3g}.\n# Load after config/graph.yaml: graph --params-file "
              f"{out / 'tuned_params.yaml'}\n")
    write_atomic(out / "tuned_params.yaml", header + yaml.safe_dump(
        {node: {"ros__parameters": p} for node, p in params.items()}, sort_keys=False))
    attempts = [{
        "attempt": a.attempt, "j": a.j, "rho": a.validation.rho,
        "theta": dict(zip(THETA_NAMES, a.theta.tolist(), strict=True)),
        "pso": {"nit": a.pso.nit, "nfev": a.pso.nfev, "success": a.pso.success,
                "message": a.pso.message},
        "refine": None if a.refined is None else {"nfev": a.refined.nfev,
                                                  "improved": a.refined.improved},
        "j_history": a.j_history.tolist(),
        "theta_history": [dict(zip(THETA_NAMES, row, strict=True))
                          for row in a.theta_history.tolist()],
        "validation_mean_tracking_time_s": a.validation.mean_tracking_time_s,
    } for a in result.attempts]
    report = {
        "j_s": result.j, "rho": result.rho, "success": result.success,
        "rho_star": job.config.rho_star,
        "mean_tracking_time_s": result.mean_tracking_time_s,
        "mean_counts_per_scan": _json_float(result.mean_counts_per_scan),
        "mae_nm": dict(zip(("x", "y", "z"), (_json_float(v) for v in result.mae_nm),
                           strict=True)),
        "theta": result.theta_named, "best_attempt": result.best_attempt,
        "tuned_params": params, "attempts": attempts,
        "evaluations": result.evaluations, "wall_time_s": wall_time_s,
        "diffusion_um2_per_s": job.base.motion.diffusion_um2_per_s,
        "training_episodes": {"n": job.train.n_episodes, "duration_s": job.base.duration_s,
                              "sources": list(job.train.sources),
                              "seeds": job.train.seeds.tolist()},
        "validation_episodes": ({"n": result.n_val_episodes, "sources": ["simulated"],
                                 "seeds": job.config.val_seeds.tolist()}
                                if job.validation is None else
                                {"n": job.validation.n_episodes,
                                 "sources": list(job.validation.sources),
                                 "seeds": job.validation.seeds.tolist()}),
        "t_val_s": result.attempts[result.best_attempt].validation.t_val_s,
        "options": job.options,
        "tune_config": {k: (list(v) if isinstance(v, tuple) else v)
                        for k, v in dataclasses.asdict(job.config).items()},
        "base_config": dataclasses.asdict(job.base),
    }
    write_atomic(out / "tuning_report.json", json.dumps(report, indent=1, default=str))
    paths = {"params": out / "tuned_params.yaml", "report": out / "tuning_report.json"}
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 3.5))
        for a in result.attempts:
            line, = ax.plot(np.arange(1, a.pso.nit + 1), a.j_history, marker=".",
                            label=f"attempt {a.attempt} (rho = {a.validation.rho:.2f})")
            if a.refined is not None:
                ax.plot([a.pso.nit + 0.5], [a.j], marker="*", ms=10, ls="none",
                        color=line.get_color(), label=f"attempt {a.attempt} refined")
        ax.set_xlabel("PSO iteration")
        ax.set_ylabel("best J [s]")
        ax.set_title(f"PSO tuning, D = {job.base.motion.diffusion_um2_per_s:g} um$^2$/s")
        ax.legend()
        fig.tight_layout()
        fig.savefig(out / "tuning_history.png", dpi=100)
        plt.close(fig)
        paths["plot"] = out / "tuning_history.png"
    except ImportError:  # pragma: no cover - matplotlib is in the requirements
        pass
    return paths


WALL_TIME_FILE = "wall_time.json"


def _prior_wall_time_s(job: TuningJob) -> float:
    """Wall time the interrupted runs this one resumes have spent (0 without a resume)."""
    path = job.checkpoint_dir / WALL_TIME_FILE
    if not (job.options["resume"] and job.has_checkpoints() and path.is_file()):
        return 0.0
    try:
        return float(json.loads(path.read_text())["wall_time_s"])
    except (OSError, ValueError, KeyError, TypeError):
        return 0.0


def run(job: TuningJob, *, callback: Callable[[Any], Any] | None = None,
        stop: Callable[[], bool] | None = None) -> tuple[Any, float]:
    """Run the tuning of ``job`` (executor from its options); (TuneResult, wall time s).

    The wall time counts every part of a tuning: the time of the runs it resumes is kept in
    ``checkpoints/wall_time.json`` (updated after every progress report) and added."""
    from .core.algorithm1 import tune
    from .core.checkpoint import write_atomic
    from .core.parallel import ParallelEvaluator, make_executor

    o = job.options
    prior = _prior_wall_time_s(job)
    started = time.monotonic()
    wall_file = job.checkpoint_dir / WALL_TIME_FILE

    def save_wall() -> float:
        total = prior + time.monotonic() - started
        write_atomic(wall_file, json.dumps({"wall_time_s": total}))
        return total

    def on_progress(p: Any) -> Any:
        save_wall()
        return callback(p) if callback is not None else None

    try:
        with make_executor(o["executor"], workers=o["workers"] or None,
                           scheduler_address=o["dask_scheduler_address"] or None) as executor:
            evaluator = ParallelEvaluator(executor, stop=stop)
            result = tune(job.base, job.config, train=job.train, validation=job.validation,
                          evaluator=evaluator, checkpoint_dir=job.checkpoint_dir,
                          resume=bool(o["resume"]), callback=on_progress)
    finally:
        total = save_wall()
    return result, total


# --------------------------------------------------------------------------- command

def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="tune", description=__doc__.splitlines()[0])
    for o in OPTIONS:
        flag = "--" + o.name.replace("_", "-")
        text = o.description + (f" (default {o.default!r})" if o.default not in ([], "") else "")
        if isinstance(o.default, bool):
            parser.add_argument(flag, dest=o.name, action=argparse.BooleanOptionalAction,
                                default=o.default, help=text)
        elif isinstance(o.default, list) and o.name.startswith("bounds_"):
            parser.add_argument(flag, dest=o.name, type=float, nargs=2, default=o.default,
                                metavar=("LOW", "HIGH"), help=text)
        elif isinstance(o.default, list):
            parser.add_argument(flag, dest=o.name, nargs="+", default=o.default, help=text)
        else:
            parser.add_argument(flag, dest=o.name, type=type(o.default), default=o.default,
                                choices=o.choices or None, help=text)
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument("--params-file", action="append", default=[], metavar="FILE",
                        help="read the settings from the tuner: section of this ROS params "
                             "file (config/tuner.yaml, the tuner node's); options given here "
                             "override it (repeatable, later files win)")
    return parser


def params_file_settings(files: Sequence[str]) -> dict[str, Any]:
    """The ``tuner:`` section of these params files (later files win), checked: the file
    must parse and every name must be an option.

    Raises:
        OptionError: one line naming the file and line (a YAML error, or an unknown name
            with the closest option).
    """
    from dh_tracker_common.core.params_files import (
        ParamsFileError,
        check_params_files,
        own_overrides,
        unknown_overrides_message,
    )

    try:
        parsed = check_params_files(files)
    except ParamsFileError as error:
        raise OptionError(f"invalid params file: {error}") from None
    given = own_overrides(parsed, [], "/tuner")
    message = unknown_overrides_message("tune (the tuner: section)", given, _BY_NAME)
    if message:
        raise OptionError(message)
    return {name: o.value for name, o in given.items()}


def for_command(message: str) -> str:
    """A message about an option, in the command's words: ``bounds_G = ...`` ->
    ``--bounds-G ...``, ``pass resume=False`` -> ``pass --no-resume``."""
    message = message.replace("pass resume=False", "pass --no-resume")
    name, sep, rest = message.partition(" = ")
    if sep and name in _BY_NAME:
        return f"--{name.replace('_', '-')} {rest}"
    return message


def main(argv: list[str] | None = None) -> int:
    """The ``tune`` command; returns the exit code (2: bad options, 130: interrupted)."""
    parser = _parser()
    files = parser.parse_known_args(argv)[0].params_file
    if files:
        try:
            parser.set_defaults(**params_file_settings(files))
        except OptionError as error:
            print(f"tune: {error}", file=sys.stderr)
            return 2
    args = vars(parser.parse_args(argv))
    quiet = args.pop("quiet")
    args.pop("params_file")
    from dh_tracker_common.core.validation import ConfigError

    from .core.parallel import TuningInterruptedError

    try:
        job = prepare(args)
    except (OptionError, ConfigError) as error:
        print(f"tune: {for_command(str(error))}", file=sys.stderr)
        return 2
    if job.has_checkpoints() and job.options["resume"]:
        print(f"tune: resuming from {job.checkpoint_dir}", file=sys.stderr)
    print(f"tune: {job.train.n_episodes} training episodes of {job.base.duration_s:g} s at D = "
          f"{job.base.motion.diffusion_um2_per_s:g} um^2/s, swarm {job.config.swarm_size} x "
          f"<= {job.config.max_iter} iterations, executor {job.options['executor']}",
          file=sys.stderr)
    bar = None
    if not quiet:
        from tqdm import tqdm
        bar = tqdm(total=job.config.max_iter, unit="it", dynamic_ncols=True, file=sys.stderr)

    def on_progress(p: Any) -> None:
        if bar is None:
            return
        if p.phase == "PSO":
            bar.set_description(f"attempt {p.attempt} PSO")
            bar.n = p.iteration
        else:
            bar.set_description(f"attempt {p.attempt} {p.phase}")
        rho = "-" if math.isnan(p.rho) else f"{p.rho:.2f}"
        bar.set_postfix_str(f"best J {p.best_j:.4f} s, rho {rho}, {p.evaluations} evals")
        bar.refresh()

    try:
        result, wall = run(job, callback=on_progress)
    except (KeyboardInterrupt, TuningInterruptedError):
        if bar is not None:
            bar.close()
        print(f"\ntune: interrupted; the checkpoints in {job.checkpoint_dir} are kept: run the "
              "same command again to resume (to the identical result)", file=sys.stderr)
        return 130
    except (ConfigError, ValueError) as error:
        if bar is not None:
            bar.close()
        print(f"tune: {for_command(str(error))}", file=sys.stderr)
        return 2
    if bar is not None:
        bar.close()
    paths = write_outputs(job, result, wall)
    names = ", ".join(f"{k} = {v:.6g}" for k, v in result.theta_named.items())
    print(f"tuned: {names}")
    print(f"  J = {result.j:.4f} s, rho = {result.rho:.3f} ({'>=' if result.success else '<'} "
          f"rho* = {job.config.rho_star:g}), mean T_track = {result.mean_tracking_time_s:.3f} s, "
          f"mean C = {result.mean_counts_per_scan:.2f} counts, MAE = "
          f"{', '.join(f'{v:.1f}' for v in result.mae_nm)} nm")
    print(f"  {len(result.attempts)} attempt(s), {result.evaluations} evaluations, "
          f"{wall:.1f} s")
    for key, path in paths.items():
        print(f"  {key}: {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
