"""The settings of a teleoperation session, typed and frozen, below the stations that read them.

:class:`TeleopConfig` gathers the task file's ``[control]``, ``[link]`` and ``[teleop]`` tables;
:class:`SensorLimits` is what the slave accepts as a valid wrist or joint reading.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from ..safety import SafetyLimits

__all__ = ["TeleopConfig", "SensorLimits"]


@dataclass(frozen=True)
class SensorLimits:
    """What a valid wrist reading (and joint reading) looks like.

    Attributes:
        force_range: |each force component| below this [N]; torque_range: [N m].
        max_force_rate: change of any force component per second [N/s]; max_torque_rate [N m/s].
        agreement: |[h_r]_x - [h_r,d]_x| and |f_a - m g| (the arms carry the object's weight)
            below this [N], once the grasp is under way.
        freeze_ticks: this many bit-identical readings in a row is a frozen sensor.
        settle_time: after a step of the setpoint, the internal force is not compared for this
            long [s].
        recover_time: readings good for this long end a sensor SAFE_HOLD [s].
        joint_margin: a joint reading beyond its position limit by more than this is bad [rad].
        joint_jump: a joint reading further from the last good reading than twice the joint's
            velocity limit times the time since the previous reading, plus this, is bad (an
            encoder glitch) [rad]. While readings are bad the servos hold their targets (zero
            rates), so the joints do not move away from the last good reading.
    """

    force_range: float = 300.0
    torque_range: float = 30.0
    max_force_rate: float = 1500.0
    max_torque_rate: float = 300.0
    agreement: float = 20.0
    freeze_ticks: int = 5
    recover_time: float = 0.1
    settle_time: float = 1.0
    joint_margin: float = 0.05
    joint_jump: float = 0.01


@dataclass(frozen=True)
class TeleopConfig:
    """Settings of a teleoperation session (the task file's [control], [link], [teleop] tables).

    Attributes:
        dt: control tick [s]; physics_dt: simulator step [s].
        solver: QP back-end; redundant_joint: the redundant axis of both arms (a name common to
            both, or an index), a pair (one per arm, name or index), ``"default"`` (the robot
            spec's: the PA10's S3) or ``"auto"``: the stopped arm's chosen at each stop from its
            self-motion map (:meth:`~qpctrl.teleop.master_station.MasterStation._choose_joints`).
        delay, jitter: one-way link delay and its jitter [s].
        threshold, hysteresis: manipulability switch to HOLD and its release band [m, rad].
        K_a: eq. 6 gain, master z-force to redundant-axis rate [(rad/s)/N].
        internal_force: h_r,d in Sigma_a [N, N m]; force_gain [(m/s)/N]; moment_gain
            [(rad/s)/(N m)]; pose_gain [1/s].
        squeeze_time, settle_time, after_release: the grasp phase before the operator starts [s].
        ghost: preview on a ghost (False: lever up goes straight to REDUNDANCY).
        rehearsal_speed: the virtual arm runs the ghost path this many times faster than scrubbed.
        track_gain: feedback on the redundant-joint path error while following a path [1/s].
        arrive_tolerance: redundant-joint error that counts as arrived [rad].
        divergence_tolerance: virtual/slave flange distance that the monitor reports [m].
        safety: the rehearsal's thresholds.
        timeout: the link watchdog: no valid message for this long is a lost link [s].
        loss: in-process link: probability that a message is dropped, each direction.
        resend_after: a must-arrive message unacknowledged this long is sent again [s].
        sensors: the slave's wrist-reading validation (:class:`~qpctrl.teleop.slave_station.SensorLimits`).
        relative_mode: the per-axis relative control, six "force" | "position".
        collision: arm–arm and arm–object collision-avoidance rows in every controller tick
            (master twin, ghost and slave; :class:`~qpctrl.qp.CollisionAvoidance` defaults: 2 cm
            minimum, rows within 10 cm, no effect farther apart).
        object_mass: the simulated object's mass [kg] (None: the scene's).
        model: the robot model (a folder under models/).
    """

    dt: float = 0.01
    physics_dt: float = 0.001
    solver: str = "daqp"
    redundant_joint: str | int | tuple = "default"
    delay: float = 0.5
    jitter: float = 0.0
    threshold: float = 0.1
    hysteresis: float = 0.005
    K_a: float = 0.01
    internal_force: tuple[float, ...] = (50.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    force_gain: float = 0.001
    moment_gain: float = 0.015
    pose_gain: float = 5.0
    squeeze_time: float = 1.5
    settle_time: float = 1.0
    after_release: float = 1.0
    ghost: bool = True
    rehearsal_speed: float = 1.0
    track_gain: float = 2.0
    arrive_tolerance: float = 2e-3
    divergence_tolerance: float = 0.01
    safety: SafetyLimits = field(default_factory=SafetyLimits)
    timeout: float = 0.2
    loss: float = 0.0
    resend_after: float = 0.25
    sensors: SensorLimits = field(default_factory=SensorLimits)
    relative_mode: tuple[str, ...] = ("force",) * 6
    collision: bool = True
    object_mass: float | None = None
    model: str = "dual_pa10"

    @property
    def grasp_duration(self) -> float:
        return self.squeeze_time + self.settle_time + self.after_release
