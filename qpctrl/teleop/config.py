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

    The defaults are the dual PA10's (its 50 N squeeze, 5 N band, 0.7 kg tools, 0.395 m from
    sensor to tip, 10 ms ticks); :meth:`for_task` derives the force and torque figures for any
    robot, object and task, and is what the slave uses unless the config names its own.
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

    @classmethod
    def for_task(cls, setpoint: float, force_band: float | None, object_weight: float,
                 tool_weight: float, lever: float, dt: float) -> SensorLimits:
        """The limits scaled with the task, the object and the robot's tools.

        Args:
            setpoint: the internal force's setpoint ``|h_r,d x|`` [N].
            force_band: the task's band around it [N] (None: 10 % of the setpoint, the task
                files' default, at least 1 N).
            object_weight: m g of the object [N]; tool_weight: m g of what hangs beyond each
                wrist sensor (``DualArm.tool_mass`` g) [N].
            lever: the distance from a wrist sensor to its grasp point [m].
            dt: the control tick [s] (one reading a tick).

        Derivation (each within 8 % of the PA10's default):

        - ``agreement = max(4 force_band, object_weight + tool_weight)``: the force loop's error
          four times the band the task accepts is no longer control error (PA10 Sec. VI: 20 N);
          the hands' total force must equal the object's weight after the tools' compensation,
          and an error as large as the whole load carried by a sensor is no measurement error.
        - ``max_force_rate = 0.75 agreement / dt``: a valid reading does not move by three
          quarters of the agreement band within one tick (1500 N/s); the force loop cannot
          (it corrects ``K_f`` times the error per second, well under 1 / dt) and the jolts of
          an arm braking at its deceleration limit move the tools' inertial force by
          ``m_tool a r`` per tick, a few N/s; a spike or a glitch does.
        - ``max_torque_rate = 0.5 lever max_force_rate`` (296 N m/s): a force change at the tip
          seen as a moment at the sensor, mostly along the stick (half the lever).
        - ``force_range = 4 (setpoint + agreement)`` (280 N): the readings a task can make,
          with room; ``torque_range = 0.25 lever force_range`` (27.7 N m).
        """
        band = max(0.1 * abs(setpoint), 1.0) if force_band is None else float(force_band)
        if not (band > 0.0 and dt > 0.0 and lever >= 0.0 and object_weight >= 0.0
                and tool_weight >= 0.0):
            from ..errors import InvalidInput

            raise InvalidInput(f"SensorLimits.for_task needs force_band > 0 [N], dt > 0 [s], "
                               f"lever, object_weight, tool_weight >= 0; got force_band={band}, "
                               f"dt={dt}, lever={lever}, object_weight={object_weight}, "
                               f"tool_weight={tool_weight}")
        agreement = max(4.0 * band, object_weight + tool_weight)
        rate = 0.75 * agreement / dt
        f_range = 4.0 * (abs(setpoint) + agreement)
        lever = max(lever, 0.05)  # (a sensor at its grasp point: moments of a 5 cm lever)
        return cls(force_range=f_range, torque_range=0.25 * lever * f_range,
                   max_force_rate=rate, max_torque_rate=0.5 * lever * rate, agreement=agreement)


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
        sensors: the slave's wrist-reading validation (:class:`SensorLimits`); None: derived by
            the slave from the task (:meth:`SensorLimits.for_task`).
        force_band: the task's band around the internal-force setpoint [N] (None: 10 % of it).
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
    sensors: SensorLimits | None = None
    force_band: float | None = None
    relative_mode: tuple[str, ...] = ("force",) * 6
    collision: bool = True
    object_mass: float | None = None
    model: str = "dual_pa10"

    @property
    def grasp_duration(self) -> float:
        return self.squeeze_time + self.settle_time + self.after_release
