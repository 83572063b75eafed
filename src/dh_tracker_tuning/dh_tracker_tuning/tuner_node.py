"""tuner: PSO tuning of the tracker (Algorithm 1) as a ROS 2 node.

Its parameters are the options of the ``tune`` command (:data:`~dh_tracker_tuning.tune.
OPTIONS`): episode bags, output_dir, D, Algorithm 1's settings, executor. It checks them
and reads the episodes at start-up (bad values end the process with exit code 2 and a
message naming them), runs the tuning in a worker thread so the node stays responsive,
publishes :class:`dh_tracker_msgs.msg.TuningProgress` on ``tuner/progress`` after every
PSO iteration, refinement evaluation and validation, writes the outputs
(tuned_params.yaml, tuning_report.json) and exits with code 0 when done (1 if the tuning
failed). Ctrl-C stops it after the current evaluation; the checkpoints in
``output_dir/checkpoints`` are kept and a restart with the same parameters resumes.

    ros2 run dh_tracker_tuning tuner --ros-args --params-file config/tuner.yaml
"""

from __future__ import annotations

import math
import sys
import threading
import time
from typing import Any

from rclpy.duration import Duration
from rclpy.exceptions import ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter

from dh_tracker_common import topics
from dh_tracker_common.params import Param, declare, run_node
from dh_tracker_msgs.msg import TuningProgress

from .tune import OPTIONS, OptionError, prepare, run, write_outputs

__all__ = ["TUNER_PARAMS", "Tuner", "main"]

_ARRAYS = {o.name: o for o in OPTIONS if isinstance(o.default, list)}
#: The node's parameters: every scalar option of ``tune`` (the arrays are declared typed).
TUNER_PARAMS = tuple(Param(o.name, o.default, o.description, o.low, o.high, o.choices,
                           read_only=True)
                     for o in OPTIONS if o.name not in _ARRAYS)
_PHASES = {"PSO": TuningProgress.PHASE_PSO, "REFINE": TuningProgress.PHASE_REFINE,
           "VALIDATE": TuningProgress.PHASE_VALIDATE, "DONE": TuningProgress.PHASE_DONE}
_M_PER_NM = 1e-9


class Tuner(Node):
    """The tuning node; see the module docstring."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("tuner", **kwargs)
        values = declare(self, TUNER_PARAMS, also=list(_ARRAYS))
        from rcl_interfaces.msg import ParameterDescriptor

        for name, o in _ARRAYS.items():
            kind = Parameter.Type.DOUBLE_ARRAY if o.name.startswith("bounds_") \
                else Parameter.Type.STRING_ARRAY
            self.declare_parameter(name, o.default if o.default else kind,
                                   ParameterDescriptor(name=name, description=o.description,
                                                       read_only=True))
            try:
                value = self.get_parameter(name).value
            except ParameterUninitializedException:   # declared typed, no value given
                value = None
            values[name] = list(value) if value is not None else []
        try:
            self._job = prepare(values)
        except OptionError as error:
            from dh_tracker_common.core.validation import ConfigError
            raise ConfigError(str(error)) from None
        self._pub = self.create_publisher(TuningProgress, topics.TUNER_PROGRESS,
                                          topics.EVENTS_QOS)
        self._stop = threading.Event()
        self.finished = False
        self.exit_code = 0
        self.result: Any = None
        if self._job.has_checkpoints() and self._job.options["resume"]:
            self.get_logger().info(f"resuming from {self._job.checkpoint_dir}")
        self.get_logger().info(
            f"tuning on {self._job.train.n_episodes} episodes of {self._job.base.duration_s:g} s "
            f"at D = {self._job.base.motion.diffusion_um2_per_s:g} um^2/s, swarm "
            f"{self._job.config.swarm_size} x <= {self._job.config.max_iter} iterations, "
            f"executor {self._job.options['executor']}")
        self._thread = threading.Thread(target=self._work, name="tuning", daemon=True)
        self._thread.start()

    # -- the tuning thread ------------------------------------------------------------
    def _publish(self, p: Any) -> None:
        theta = p.best_theta
        msg = TuningProgress(
            phase=_PHASES[p.phase], attempt=int(p.attempt),
            max_attempts=self._job.config.max_restarts + 1, iteration=int(p.iteration),
            max_iter=int(p.max_iter), best_j=float(p.best_j), best_g=float(theta[0]),
            best_r=float(theta[1]) * _M_PER_NM, best_n_circle_pts=int(round(theta[2])),
            best_r_scan=float(theta[3]) * _M_PER_NM, best_k3=float(theta[4]) * _M_PER_NM,
            rho=float(p.rho), evaluations=int(p.evaluations), elapsed=float(p.elapsed_s))
        msg.header.stamp = self.get_clock().now().to_msg()
        self._pub.publish(msg)
        if p.phase != "REFINE" or p.iteration % 10 == 0:
            rho = "-" if math.isnan(p.rho) else f"{p.rho:.2f}"
            self.get_logger().info(f"attempt {p.attempt} {p.phase} {p.iteration}: best J "
                                   f"{p.best_j:.4f} s, rho {rho}, {p.evaluations} evaluations")

    def _work(self) -> None:
        from .core.parallel import TuningInterruptedError

        try:
            result, wall = run(self._job, callback=self._on_progress, stop=self._stop.is_set)
            paths = write_outputs(self._job, result, wall)
            self.result = result
            self.get_logger().info(f"tuned: {result.theta_named}, J = {result.j:.4f} s, rho = "
                                   f"{result.rho:.3f}; wrote {', '.join(map(str, paths.values()))}")
            self._pub.wait_for_all_acked(Duration(seconds=2.0))   # the DONE report
        except TuningInterruptedError:
            text = (f"interrupted; the checkpoints in {self._job.checkpoint_dir} are kept: "
                    "restart with the same parameters to resume")
            if self.context.ok():
                self.get_logger().info(text)
            else:            # shutting down (Ctrl-C): rosout is gone, say it on stderr
                print(f"[tuner] {text}", file=sys.stderr, flush=True)
        except Exception as error:  # the node reports it and exits non-zero
            text = str(error).replace("pass resume=False", "set the parameter resume to false")
            self.get_logger().error(f"tuning failed: {type(error).__name__}: {text}")
            self.exit_code = 1
        finally:
            self.finished = True

    def _on_progress(self, progress: Any) -> bool:
        self._publish(progress)
        return self._stop.is_set()

    def destroy_node(self) -> None:
        """Stop the tuning (after the current evaluation) and wait for the thread."""
        self._stop.set()
        deadline = time.monotonic() + 30.0
        while self._thread.is_alive() and time.monotonic() < deadline:
            self._thread.join(0.1)
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    """Entry point of ``ros2 run dh_tracker_tuning tuner``."""
    made: list[Tuner] = []

    def factory() -> Tuner:
        made.append(Tuner())
        return made[0]

    run_node(factory, args, finished=lambda node: node.finished)  # type: ignore[attr-defined]
    if made and made[0].exit_code:
        raise SystemExit(made[0].exit_code)


if __name__ == "__main__":
    main()
