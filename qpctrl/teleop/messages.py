"""The typed messages between the master and the slave station, and their binary codec.

Every message is a frozen dataclass with a sequence number ``seq`` (stamped by the sending
:class:`~qpctrl.teleop.link.Link`, 0, 1, 2, ... per direction) and a send time ``t_sent`` [s] on the
sender's clock. One compact little-endian codec (``struct``) writes them:

    header  "QP" | version (u8) | kind (u8) | session (u32) | seq (u32) | t_sent (f64)   20 bytes
    body    the message's fields, fixed layout per kind (ExecutePath: a count, then its samples)

:func:`decode` never raises: it returns the message, or ``None`` with the reason for a malformed
one (wrong magic, unknown version or kind, wrong length, a non-finite number, an out-of-range
enum value). The link counts what it drops.

Master -> slave:

- :class:`StreamCommand`, once per master tick: what the slave should do this tick (grasp ramp,
  hold, cooperative twist, redundant-axis rates, or follow the path it was given). Loss-tolerant:
  the next one replaces it.
- :class:`Hello`: the master asks for the slave (its credential: a certificate or a public key);
  sent until the slave reports the master's session as its owner
  (:mod:`qpctrl.teleop.admission`).
- :class:`ExecutePath`, :class:`PhaseChange`, :class:`Resume`, :class:`EndSession`: must arrive.
  Each carries an ``msg_id``; the slave acknowledges it (:class:`Ack`) and the master re-sends it
  until acknowledged; the slave acts on an ``msg_id`` once.

Slave -> master:

- :class:`SlaveState`, once per slave tick: what the master logs and monitors (joints, forces,
  the true internal force of the simulator, the object pose, SAFE_HOLD and its reason, the
  execution progress, the echo that measures the round trip).
- :class:`Ack`.
"""

from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass, field, fields, replace
from typing import ClassVar

import numpy as np

__all__ = ["VERSION", "MAX_ARM_JOINTS", "CommandKind", "HoldReason", "Message", "StreamCommand", "Hello",
           "ExecutePath", "PhaseChange", "Resume", "EndSession", "Ack", "SlaveState", "encode", "decode",
           "MUST_ARRIVE", "MAX_PATH_SAMPLES"]

# 2: PhaseChange and ExecutePath carry the redundant joints; 3: SlaveState its joint count;
# 4: Hello, and SlaveState carries the session's owner and the slave's challenge
VERSION = 4
#: the most joints per arm a message carries (a redundant joint index is below it)
MAX_ARM_JOINTS = 32
_MAGIC = b"QP"
_HEADER = struct.Struct("<2sBBIId")
MAX_PATH_SAMPLES = 100_000  # an ExecutePath longer than this is malformed (1000 s at 10 ms)
MAX_CREDENTIAL = 4096  # bytes: a Hello's certificate or public key (DER)
CHALLENGE_SIZE = 16  # bytes


class CommandKind(enum.IntEnum):
    """What a :class:`StreamCommand` asks of the slave this tick."""

    GRASP = 0        # squeeze along the ramp (``scale`` of the setpoint), ``release`` the fixture
    HOLD = 1         # object twist zero, internal-force control on
    COOPERATIVE = 2  # carry the object with ``twist``
    RATES = 3        # redundancy control with ``rates``
    FOLLOW = 4       # follow the last ExecutePath


class HoldReason(enum.IntEnum):
    """Why the slave is in SAFE_HOLD (0: it is not)."""

    NONE = 0
    SENSOR = 1      # a wrist reading failed validation
    LINK = 2        # no valid master message for [link].timeout
    CONTROLLER = 3  # the controller raised or returned a failed / non-finite tick


@dataclass(frozen=True)
class Message:
    """Base of every message: ``seq`` (stamped by the link) and ``t_sent`` [s, sender's clock].

    ``session`` (keyword only) is the sending link's random id: a restarted station starts a new
    session, whose sequence numbers start again at 0.
    """

    KIND: ClassVar[int] = -1
    seq: int = 0
    t_sent: float = 0.0
    session: int = field(default=0, kw_only=True)


@dataclass(frozen=True)
class StreamCommand(Message):
    """The master's command for one tick.

    Attributes:
        kind: :class:`CommandKind`.
        tick: the master's tick index (the slave plays commands out one per tick, in order).
        twist: (6,) object twist, world axes [m/s, rad/s] (COOPERATIVE).
        rates: (2,) redundant-axis rates of arm 1, arm 2 [rad/s] (RATES).
        scale: fraction of the internal-force setpoint to apply (GRASP ramp; 1 otherwise).
        release: the fixture lets the object go from this tick on.
        internal_force: (6,) the operator's setpoint h_r,d in Sigma_a [N, N m]; all NaN: the
            task's.
        position_mask: bit i set = relative axis i under position control, clear = force
            control; 255: the task's modes.
    """

    KIND: ClassVar[int] = 1
    kind: CommandKind = CommandKind.HOLD
    tick: int = 0
    twist: tuple[float, ...] = (0.0,) * 6
    rates: tuple[float, float] = (0.0, 0.0)
    scale: float = 1.0
    release: bool = False
    internal_force: tuple[float, ...] = (math.nan,) * 6
    position_mask: int = 255


@dataclass(frozen=True)
class ExecutePath(Message):
    """Must arrive: the rehearsed path for the slave to follow (redundant joints only).

    Attributes:
        msg_id: the must-arrive id (acknowledged by :class:`Ack`).
        times: (N,) times from the path's start [s], increasing.
        joints: (N, 2) redundant-joint angles of arm 1, arm 2 [rad].
        redundant_joints: which joint of each arm (index 0..n-1) ``joints`` are the angles of;
            -1: the slave's current one.
    """

    KIND: ClassVar[int] = 2
    msg_id: int = 0
    times: tuple[float, ...] = ()
    joints: tuple[tuple[float, float], ...] = ()
    redundant_joints: tuple[int, int] = (-1, -1)


@dataclass(frozen=True)
class PhaseChange(Message):
    """Must arrive: the master's phase changed (``phase`` is a :class:`~qpctrl.teleop.Phase` name).

    ``redundant_joints``: each arm's redundant joint (index 0..n-1) from this phase on, e.g. the
    one ``redundant_joint = "auto"`` chose at the stop; -1: unchanged.
    """

    KIND: ClassVar[int] = 3
    msg_id: int = 0
    phase: str = ""
    redundant_joints: tuple[int, int] = (-1, -1)


@dataclass(frozen=True)
class Resume(Message):
    """Must arrive: the operator's explicit action that lets the slave leave a link SAFE_HOLD."""

    KIND: ClassVar[int] = 4
    msg_id: int = 0


@dataclass(frozen=True)
class EndSession(Message):
    """Must arrive: the master has finished its script; the slave writes its outputs and stops."""

    KIND: ClassVar[int] = 5
    msg_id: int = 0


@dataclass(frozen=True)
class Ack(Message):
    """The slave received must-arrive message ``msg_id``."""

    KIND: ClassVar[int] = 6
    msg_id: int = 0


@dataclass(frozen=True)
class SlaveState(Message):
    """The slave's state after one of its ticks.

    Attributes:
        t_slave: the slave's clock [s].
        q: (2n,) measured joints [rad]; qdot: (2n,) measured rates [rad/s] (n joints per arm:
            any count up to :data:`MAX_ARM_JOINTS`, 14 for the PA10 pair).
        h_r: (6,) internal wrench from the wrist sensors, Sigma_a axes [N, N m] (NaN if invalid).
        h_r_true: (6,) internal wrench from the simulator's contact forces [N, N m] (NaN on a
            real robot, which has no such thing).
        h_r_des: (6,) the setpoint applied this tick [N, N m].
        object_pose: (7,) object position [m] and unit quaternion (w, x, y, z) (NaN if unknown).
        safe_hold: :class:`HoldReason` (NONE: not in SAFE_HOLD).
        status: the controller's tick status (0 OK, 1 DEGRADED, 2 FAILED, 3 a station fault).
        done_id: the msg_id of the last ExecutePath the slave has completed (-1: none).
        echo_seq, echo_t: seq and t_sent of the newest master message received (-1, NaN: none).
        echo_age: time between receiving that message and sending this one [s].
        tick_time: the controller's tick time [s] (NaN when no tick ran).
        command: the :class:`CommandKind` the slave executed this tick.
        h_a: (6,) the hands' total wrench on the object from the sensors, world axes [N, N m]
            (NaN if invalid).
        owner: the link session id of the master that owns the slave (0: none; a master that
            reads another's id here is told the slave is taken).
        challenge: (16 bytes) the slave's random challenge; the master seals its messages for it.
    """

    KIND: ClassVar[int] = 7
    t_slave: float = 0.0
    q: tuple[float, ...] = (0.0,) * 14
    qdot: tuple[float, ...] = (0.0,) * 14
    h_r: tuple[float, ...] = (0.0,) * 6
    h_r_true: tuple[float, ...] = (math.nan,) * 6
    h_r_des: tuple[float, ...] = (0.0,) * 6
    object_pose: tuple[float, ...] = (math.nan,) * 7
    safe_hold: HoldReason = HoldReason.NONE
    status: int = 0
    done_id: int = -1
    echo_seq: int = -1
    echo_t: float = math.nan
    echo_age: float = 0.0
    tick_time: float = math.nan
    command: CommandKind = CommandKind.HOLD
    h_a: tuple[float, ...] = (math.nan,) * 6
    owner: int = 0
    challenge: bytes = bytes(CHALLENGE_SIZE)


@dataclass(frozen=True)
class Hello(Message):
    """The master asks to own the slave's session.

    Attributes:
        credential: DER bytes: the master's certificate (``--tls``: signed by the CA) or, on
            loopback without keys, the public key it made for this session; every master message
            is sealed by the matching private key (:mod:`qpctrl.teleop.security`).
    """

    KIND: ClassVar[int] = 8
    credential: bytes = b""


MUST_ARRIVE = (ExecutePath, PhaseChange, Resume, EndSession)

_PHASE_CODE = 16  # PhaseChange.phase: up to 16 ASCII bytes

# body layouts (after the header); the variable part of ExecutePath follows its fixed part
_BODY: dict[type[Message], struct.Struct] = {
    StreamCommand: struct.Struct("<BI6d2dd6dBB"),
    ExecutePath: struct.Struct("<iIbb"),
    PhaseChange: struct.Struct(f"<i{_PHASE_CODE}sbb"),
    Resume: struct.Struct("<i"),
    EndSession: struct.Struct("<i"),
    Ack: struct.Struct("<i"),
    SlaveState: struct.Struct("<dB"),  # t_slave, n; then q, qdot (2n each) and _SLAVE_REST
    Hello: struct.Struct("<H"),  # the credential's length, then the credential
}
_SLAVE_REST = struct.Struct(f"<6d6d6d7dBBiidddB6dI{CHALLENGE_SIZE}s")
_BY_KIND: dict[int, type[Message]] = {cls.KIND: cls for cls in _BODY}
_PATH_SAMPLE = struct.Struct("<3d")


def encode(msg: Message) -> bytes:
    """The message as bytes (header + body)."""
    cls = type(msg)
    if cls not in _BODY:
        raise TypeError(f"not a qpctrl message: {cls.__name__}")
    head = _HEADER.pack(_MAGIC, VERSION, cls.KIND, msg.session & 0xFFFFFFFF, msg.seq & 0xFFFFFFFF,
                        float(msg.t_sent))
    body = _BODY[cls]
    if isinstance(msg, StreamCommand):
        return head + body.pack(int(msg.kind), msg.tick & 0xFFFFFFFF, *msg.twist, *msg.rates,
                                msg.scale, *msg.internal_force, int(msg.release), msg.position_mask)
    if isinstance(msg, ExecutePath):
        n = len(msg.times)
        parts = [head, body.pack(msg.msg_id, n, *msg.redundant_joints)]
        arr = np.empty((n, 3))
        if n:
            arr[:, 0] = msg.times
            arr[:, 1:] = np.asarray(msg.joints, dtype=float).reshape(n, 2)
        parts.append(arr.astype("<f8").tobytes())
        return b"".join(parts)
    if isinstance(msg, PhaseChange):
        return head + body.pack(msg.msg_id, msg.phase.encode("ascii")[:_PHASE_CODE],
                                *msg.redundant_joints)
    if isinstance(msg, Resume | EndSession | Ack):
        return head + body.pack(msg.msg_id)
    if isinstance(msg, Hello):
        if len(msg.credential) > MAX_CREDENTIAL:
            raise ValueError(f"Hello: credential of {len(msg.credential)} bytes, at most {MAX_CREDENTIAL}")
        return head + body.pack(len(msg.credential)) + bytes(msg.credential)
    assert isinstance(msg, SlaveState)
    nq = len(msg.q)
    if nq != len(msg.qdot) or nq % 2 or not 0 < nq <= 2 * MAX_ARM_JOINTS:
        raise ValueError(f"SlaveState: q and qdot must have one even length up to "
                         f"{2 * MAX_ARM_JOINTS}, got {len(msg.q)} and {len(msg.qdot)}")
    return head + body.pack(msg.t_slave, nq // 2) + struct.pack(f"<{2 * nq}d", *msg.q, *msg.qdot) \
        + _SLAVE_REST.pack(*msg.h_r, *msg.h_r_true, *msg.h_r_des, *msg.object_pose,
                           int(msg.safe_hold), int(msg.status), msg.done_id, msg.echo_seq,
                           msg.echo_t, msg.echo_age, msg.tick_time, int(msg.command), *msg.h_a,
                           msg.owner & 0xFFFFFFFF, bytes(msg.challenge))


def _finite(values: tuple[float, ...]) -> bool:
    return all(math.isfinite(v) for v in values)


def decode(data: bytes) -> tuple[Message | None, str]:
    """Parse one message; never raises.

    Returns:
        ``(message, "")``, or ``(None, reason)`` when ``data`` is malformed.
    """
    try:
        msg, why = _decode(bytes(data))
        if msg is not None:
            msg = replace(msg, session=_HEADER.unpack_from(data)[3])
        return msg, why
    except (struct.error, ValueError, TypeError, UnicodeDecodeError) as err:
        return None, f"malformed: {err}"


def _decode(data: bytes) -> tuple[Message | None, str]:
    if len(data) < _HEADER.size:
        return None, f"too short ({len(data)} bytes)"
    magic, version, kind, _session, seq, t_sent = _HEADER.unpack_from(data)
    if magic != _MAGIC:
        return None, "not a qpctrl message (bad magic)"
    if version != VERSION:
        return None, f"version {version}, this station speaks {VERSION}"
    cls = _BY_KIND.get(kind)
    if cls is None:
        return None, f"unknown message kind {kind}"
    if not math.isfinite(t_sent):
        return None, "non-finite send time"
    body = _BODY[cls]
    rest = data[_HEADER.size:]
    if cls is ExecutePath:
        if len(rest) < body.size:
            return None, "ExecutePath: truncated"
        msg_id, n, j0, j1 = body.unpack_from(rest)
        if not (-1 <= j0 < MAX_ARM_JOINTS and -1 <= j1 < MAX_ARM_JOINTS):
            return None, f"ExecutePath: bad redundant joints ({j0}, {j1})"
        if n > MAX_PATH_SAMPLES or len(rest) != body.size + n * _PATH_SAMPLE.size:
            return None, f"ExecutePath: {n} samples do not match {len(rest)} bytes"
        arr = np.frombuffer(rest, dtype="<f8", count=3 * n, offset=body.size).reshape(n, 3)
        if n == 0 or not np.all(np.isfinite(arr)) or np.any(np.diff(arr[:, 0]) < 0):
            return None, "ExecutePath: empty, non-finite or non-increasing times"
        return ExecutePath(seq, t_sent, msg_id, tuple(arr[:, 0].tolist()),
                           tuple(map(tuple, arr[:, 1:].tolist())), (j0, j1)), ""
    if cls is SlaveState:
        return _decode_slave_state(seq, t_sent, rest)
    if cls is Hello:
        if len(rest) < body.size:
            return None, "Hello: truncated"
        (n_cred,) = body.unpack_from(rest)
        if n_cred > MAX_CREDENTIAL or len(rest) != body.size + n_cred:
            return None, f"Hello: a {n_cred}-byte credential does not match {len(rest)} bytes"
        return Hello(seq, t_sent, bytes(rest[body.size:])), ""
    if len(rest) != body.size:
        return None, f"{cls.__name__}: {len(rest)} body bytes, expected {body.size}"
    v = body.unpack(rest)
    if cls is StreamCommand:
        kind_c, tick, *nums, release, mask = v
        if kind_c not in CommandKind._value2member_map_ or release not in (0, 1):
            return None, f"StreamCommand: bad kind {kind_c} or release {release}"
        force = tuple(nums[9:15])
        if not _finite(tuple(nums[:9])) or not (_finite(force) or all(map(math.isnan, force))):
            return None, "StreamCommand: non-finite value"
        if mask != 255 and mask > 0b111111:
            return None, f"StreamCommand: bad relative-mode mask {mask}"
        return StreamCommand(seq, t_sent, CommandKind(kind_c), tick, tuple(nums[:6]),
                             (nums[6], nums[7]), nums[8], bool(release), force, mask), ""
    if cls is PhaseChange:
        name = v[1].rstrip(b"\0").decode("ascii")
        from .phases import Phase

        if name not in Phase.__members__:
            return None, f"PhaseChange: unknown phase {name!r}"
        if not (-1 <= v[2] < MAX_ARM_JOINTS and -1 <= v[3] < MAX_ARM_JOINTS):
            return None, f"PhaseChange: bad redundant joints ({v[2]}, {v[3]})"
        return PhaseChange(seq, t_sent, v[0], name, (v[2], v[3])), ""
    return cls(seq, t_sent, v[0]), ""  # type: ignore[call-arg]


def _decode_slave_state(seq: int, t_sent: float, rest: bytes) -> tuple[Message | None, str]:
    head = _BODY[SlaveState]
    if len(rest) < head.size:
        return None, "SlaveState: truncated"
    t_slave, n = head.unpack_from(rest)
    nq = 2 * n
    expected = head.size + 16 * nq + _SLAVE_REST.size
    if not 0 < n <= MAX_ARM_JOINTS or len(rest) != expected:
        return None, f"SlaveState: {len(rest)} body bytes, expected {expected} for {n} joints per arm"
    joints = struct.unpack_from(f"<{2 * nq}d", rest, head.size)
    q, qdot = joints[:nq], joints[nq:]
    v = _SLAVE_REST.unpack_from(rest, head.size + 16 * nq)
    h_r, h_true, h_des, pose = v[0:6], v[6:12], v[12:18], v[18:25]
    hold, status, done_id, echo_seq, echo_t, echo_age, tick_time, command = v[25:33]
    h_a = v[33:39]
    owner, challenge = v[39], v[40]
    if command not in CommandKind._value2member_map_:
        return None, f"SlaveState: bad command kind {command}"
    if not (_finite((t_slave, *q, *qdot, *h_des, echo_age)) and math.isfinite(t_slave)):
        return None, "SlaveState: non-finite joints, rates or setpoint"
    if hold not in HoldReason._value2member_map_ or status > 3:
        return None, f"SlaveState: bad SAFE_HOLD reason {hold} or status {status}"
    return SlaveState(seq, t_sent, t_slave, tuple(q), tuple(qdot), tuple(h_r), tuple(h_true),
                      tuple(h_des), tuple(pose), HoldReason(hold), status, done_id, echo_seq,
                      echo_t, echo_age, tick_time, CommandKind(command), tuple(h_a), owner=owner,
                      challenge=challenge), ""


def field_names(cls: type[Message]) -> tuple[str, ...]:
    """The fields of a message class, in codec order (for tests and docs)."""
    return tuple(f.name for f in fields(cls))
