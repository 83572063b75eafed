"""stage: simulated galvo (x, y) and piezo (z) actuator.

Subscribes ``stage/command`` and publishes ``stage/state`` (both geometry_msgs/PointStamped,
m). The state's stamp is the stamp of the command it realises, so the instrument can tell
which scan a state answers.

Each command is applied at once (one model step) and answered by a state, so the state
answering scan k reaches the instrument before it measures scan k+1.

* ``lockstep``: one model step of one period per command; time stands still between
  commands.
* ``realtime``: a command is applied the moment it arrives, as a galvo driver would: the
  first-order lag model is advanced over the wall time elapsed since its last update
  (towards the previous target), the new target is set and the state is published at once.
  A timer at ``rate_hz`` keeps advancing the model over the elapsed time and publishing the
  state, so a lagging stage reports its motion between commands. An ideal stage (both
  bandwidths 0) is at its (clipped) target the moment a command arrives and has nothing
  to step in between: its timer is paused (no 2 kHz wake-ups) until a parameter change
  gives it a lag.

stage/command is taken as CDR bytes (a raw subscription) and stage/state published as
bytes packed into a buffer kept per frame (dh_tracker_common.core.cdr): the same messages
on the wire without rclpy's message conversion.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from geometry_msgs.msg import PointStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from dh_tracker_common import topics
from dh_tracker_common.core.cdr import PointStampedPacker, unpack_point_stamped
from dh_tracker_common.params import (
    CallbackTiming,
    Param,
    declare,
    queue_qos,
    run_node,
    validate_changes,
)
from dh_tracker_common.unpack import unpack_or_log

from .core.config import StageConfig
from .core.physics import stage_step_nm

__all__ = ["STAGE_PARAMS", "Stage", "main"]

STAGE_PARAMS = (
    Param("bandwidth_xy_hz", 0.0, "galvo -3 dB bandwidth, Hz (0: ideal, no lag)", 0.0, 1e7),
    Param("bandwidth_z_hz", 0.0, "piezo -3 dB bandwidth, Hz (0: ideal, no lag)", 0.0, 1e7),
    Param("travel_xy_nm", 100_000.0, "galvo half-range: x, y clipped to +/- this, nm", 1.0, 1e9),
    Param("travel_z_nm", 100_000.0, "piezo half-range: z clipped to +/- this, nm", 1.0, 1e9),
    Param("rate_hz", 2000.0, "model update rate (realtime state publication rate), Hz",
          1.0, 1e5, read_only=True),
    Param("clock_mode", "lockstep", "answer each command (lockstep) or run on a timer",
          choices=("lockstep", "realtime"), read_only=True),
    Param("frame_id", "stage", "frame of the published state"),
    Param("command_best_effort", False,
          "subscribe stage/command best-effort (no acknowledgements; real time)",
          read_only=True),
    Param("command_queue_depth", 1000,
          "stage/command messages kept for the stage (1: always realise the newest command, "
          "as real time wants; lockstep has one command in flight)", 1, 100_000,
          read_only=True),
)


def build_config(values: dict[str, Any]) -> StageConfig:
    """Core configuration from parameter values; raises ConfigError when invalid."""
    return StageConfig(bandwidth_xy_hz=values["bandwidth_xy_hz"],
                       bandwidth_z_hz=values["bandwidth_z_hz"],
                       travel_xy_nm=values["travel_xy_nm"], travel_z_nm=values["travel_z_nm"])


class Stage(Node):
    """Simulated stage; see the module docstring."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("stage", **kwargs)
        values = declare(self, STAGE_PARAMS)
        self._config = build_config(values)
        self._period_s = 1.0 / values["rate_hz"]
        self._frame = str(values["frame_id"])
        validate_changes(self, STAGE_PARAMS, build_config, self._apply)
        self._position_nm = np.zeros(3)
        self._target_nm = np.zeros(3)
        self._updated_ns = 0      # realtime: steady time the model was last advanced to
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        now = self.get_clock().now().to_msg()
        self._stamp = (now.sec, now.nanosec)
        self._state_cdr = PointStampedPacker(self._frame)   # reused: publish copies it
        self._state_pub = self.create_publisher(PointStamped, topics.STAGE_STATE,
                                                topics.STATE_PUBLISHER_QOS)
        self.states_published = 0
        self._timing = timing = CallbackTiming.from_env(self.get_name())
        self._send_state = timing.wrap("publish stage/state", self._state_pub.publish)
        self.create_subscription(PointStamped, topics.STAGE_COMMAND,
                                 timing.wrap("on_command", self._on_command),
                                 queue_qos(int(values["command_queue_depth"]),
                                           bool(values["command_best_effort"])), raw=True)
        self._lockstep = values["clock_mode"] == "lockstep"
        if not self._lockstep:
            self._timer = self.create_timer(self._period_s, timing.wrap("tick", self._tick),
                                            clock=self._steady)
            self._pause_timer_if_ideal()
        self._publish()   # latched: late subscribers learn where the stage is
        self.get_logger().info(f"stage ready: {values['clock_mode']}, "
                               f"bandwidth xy {self._config.bandwidth_xy_hz:g} Hz, "
                               f"z {self._config.bandwidth_z_hz:g} Hz")

    def _apply(self, config: object, values: dict[str, Any]) -> None:
        self._config = config  # type: ignore[assignment]
        self._frame = str(values["frame_id"])
        self._state_cdr = PointStampedPacker(self._frame)
        self._pause_timer_if_ideal()

    def _pause_timer_if_ideal(self) -> None:
        timer = getattr(self, "_timer", None)
        if timer is None:
            return
        ideal = self._config.lag_factors(self._period_s) == (1.0, 1.0)
        if ideal and not timer.is_canceled():
            timer.cancel()
        elif not ideal and timer.is_canceled():
            timer.reset()

    def _advance_to_now(self) -> None:
        """realtime: advance the model over the wall time since its last update."""
        now = self._steady.now().nanoseconds
        elapsed_s = (now - self._updated_ns) * 1e-9 if self._updated_ns else 0.0
        self._updated_ns = now
        if elapsed_s > 0.0:
            self._step(elapsed_s)

    def _step(self, dt_s: float | None = None) -> None:
        config = self._config
        lag_xy, lag_z = config.lag_factors(self._period_s if dt_s is None else dt_s)
        target = self._target_nm
        if lag_xy == 1.0 and lag_z == 1.0:
            # stage_step_nm's ideal-actuator case (the position is the clipped command) in
            # Python floats: min/max give np.clip's values for finite numbers.
            txy, tz = config.travel_xy_nm, config.travel_z_nm
            self._position_nm = np.array([min(max(target[0], -txy), txy),
                                          min(max(target[1], -txy), txy),
                                          min(max(target[2], -tz), tz)])
            return
        self._position_nm = stage_step_nm(self._position_nm, target, lag_xy, lag_z,
                                          config.travel_xy_nm, config.travel_z_nm)

    def _publish(self) -> None:
        x, y, z = self._position_nm.tolist()
        self._send_state(self._state_cdr.pack(*self._stamp, x / 1e9, y / 1e9, z / 1e9))
        self.states_published += 1

    def _on_command(self, data: bytes) -> None:
        msg = unpack_or_log(unpack_point_stamped, data, self.get_logger(), "stage command")
        if msg is None:
            return
        target = [msg.x * 1e9, msg.y * 1e9, msg.z * 1e9]
        if not all(map(math.isfinite, target)):
            self.get_logger().error(f"dropping non-finite stage command {target} nm",
                                    throttle_duration_sec=1.0)
            return
        if self._lockstep or self._config.lag_factors(self._period_s) == (1.0, 1.0):
            # lockstep: one period's step; an ideal stage: at its target on arrival
            self._target_nm = target
            self._step()
        else:
            self._advance_to_now()     # towards the previous target until now
            self._target_nm = target
        self._stamp = (msg.sec, msg.nanosec)
        self._publish()

    def _tick(self) -> None:
        self._advance_to_now()
        self._publish()

    def destroy_node(self) -> None:
        # what a recording of the run can be checked against
        self.get_logger().info(f"{self.states_published} stage/state messages published")
        self._timing.write(states_published=self.states_published)
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    """Entry point of ``ros2 run dh_tracker_sim stage``."""
    run_node(Stage, args)


if __name__ == "__main__":
    main()
