"""What the slave lets in: one owner per session, and no value the robot cannot do.

Two pure functions decide, each from plain data, and are tested by a table:

- :func:`admit` ``(session, message) -> (decision, reason)``: whether a message from the link may
  reach the slave station at all. The slave's :class:`Session` is owned by at most one master,
  bound by that master's :class:`~qpctrl.teleop.messages.Hello` to the master's link session id
  and its public key (from its certificate with ``--tls``). A message is admitted only when it is
  sealed by the owner's key for this slave's challenge, carries the owner's session id and a
  sequence number above every one admitted before: a rogue publisher (no or a wrong seal), a
  recording replayed to a fresh slave (sealed for another challenge), the same session replayed
  (an old sequence number), a second master (another session), or a third peer's ``Ack`` (not a
  master message) are refused, each with its reason. Only admitted messages feed the watchdog.
- :func:`vet` ``(limits, message, q) -> reason``: whether an admitted command asks for something
  this robot can do (:class:`CommandLimits`); "" when it does.

:class:`Gatekeeper` is the impure shell the slave's :class:`~qpctrl.teleop.link.Link` calls per
payload: it opens the seal (:mod:`qpctrl.teleop.security`), asks :func:`admit`, applies the
decision and counts refusals by reason.
"""

from __future__ import annotations

import enum
import hashlib
import os
from collections import Counter
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from . import messages as m

__all__ = ["Decision", "Session", "Incoming", "admit", "after", "Gatekeeper", "CommandLimits", "vet",
           "limits_for"]


class Decision(enum.Enum):
    ACCEPT = "accept"  # the owner's next message
    BIND = "bind"      # a Hello that makes its sender the owner
    REFUSE = "refuse"


@dataclass(frozen=True)
class Session:
    """The slave's session as :func:`admit` sees it.

    Attributes:
        owner: the owner's link session id (None: free, the next valid Hello binds).
        key_id: fingerprint of the owner's public key ("" when free).
        last_seq: the highest sequence number admitted from the owner (-1: none yet).
    """

    owner: int | None = None
    key_id: str = ""
    last_seq: int = -1


@dataclass(frozen=True)
class Incoming:
    """The facts about one decoded payload that :func:`admit` decides on.

    Attributes:
        kind: the message class name (``"StreamCommand"``, ``"Hello"``, ...).
        session, seq: from its header.
        sealed_by: fingerprint of the key whose seal for this slave's challenge it carries: the
            owner's (checked against the owner's key) or, for a Hello, the key of its own
            credential; "" when it has no valid seal.
        credential_error: for a Hello whose credential was refused (not signed by the CA, not a
            master's, not a key): why; "" otherwise.
    """

    kind: str
    session: int
    seq: int
    sealed_by: str = ""
    credential_error: str = ""


_MASTER_KINDS = {"StreamCommand", "ExecutePath", "PhaseChange", "Resume", "EndSession", "Hello"}


def admit(session: Session, msg: Incoming) -> tuple[Decision, str]:
    """Whether ``msg`` may reach the slave (see the module docstring); the reason names the rule.

    The rules, in order: not a master's kind -> "not a master message"; a Hello: its credential
    refused -> "credential refused", no valid seal by that credential's key -> "unsealed", the
    session free -> BIND, another session owns it -> "slave taken"; any other message: no owner
    -> "no session", another session -> "not the owner", not sealed by the owner's key for this
    challenge -> "unsealed"; then (both) a sequence number not above the last admitted ->
    "replayed"; else ACCEPT.
    """
    if msg.kind not in _MASTER_KINDS:
        return Decision.REFUSE, "not a master message"
    if msg.kind == "Hello":
        if msg.credential_error:
            return Decision.REFUSE, "credential refused"
        if not msg.sealed_by:
            return Decision.REFUSE, "unsealed"
        if session.owner is None:
            return Decision.BIND, "bound"
        if session.owner != msg.session:
            return Decision.REFUSE, "slave taken"
    elif session.owner is None:
        return Decision.REFUSE, "no session"
    elif msg.session != session.owner:
        return Decision.REFUSE, "not the owner"
    if msg.sealed_by != session.key_id:
        return Decision.REFUSE, "unsealed"
    if msg.seq <= session.last_seq:
        return Decision.REFUSE, "replayed"
    return Decision.ACCEPT, ""


def after(session: Session, msg: Incoming, decision: Decision) -> Session:
    """The session once ``decision`` about ``msg`` is applied."""
    if decision is Decision.BIND:
        return Session(owner=msg.session, key_id=msg.sealed_by, last_seq=msg.seq)
    if decision is Decision.ACCEPT:
        return replace(session, last_seq=msg.seq)
    return session


def key_id(key: Any) -> str:
    """A public key's fingerprint (SHA-256 of its DER form, hex)."""
    from cryptography.hazmat.primitives import serialization

    der = key.public_bytes(serialization.Encoding.DER, serialization.PublicFormat.SubjectPublicKeyInfo)
    return hashlib.sha256(der).hexdigest()


class Gatekeeper:
    """The slave's admission, applied to raw payloads (``Link(..., gate=Gatekeeper(...))``).

    Args:
        ca: the CA certificate (``--tls``): a Hello must carry a master certificate it signed;
            None: any public key (loopback only, trust on first use).

    Attributes:
        challenge: this slave's random challenge (16 bytes), sent in every SlaveState.
        session: the :class:`Session`.
        refused: refusals by reason (a Counter).
        binds: how many masters were bound (the first, then one per take-over after a link loss).
    """

    def __init__(self, ca: Path | None = None) -> None:
        self.ca = ca
        self.challenge = os.urandom(m.CHALLENGE_SIZE)
        self.session = Session()
        self.refused: Counter[str] = Counter()
        self.binds = 0
        self._owner_key: Any = None
        self._key_ids: dict[bytes, tuple[Any, str, str]] = {}  # credential -> key, id, error

    @property
    def owner(self) -> int:
        """The owner's link session id (0: none)."""
        return self.session.owner or 0

    def release(self) -> None:
        """Free the session (the owner fell silent: the next master's Hello may bind)."""
        self.session = Session(last_seq=-1)
        self._owner_key = None

    def _credential(self, cred: bytes) -> tuple[Any, str, str]:
        if cred not in self._key_ids:  # verified once per credential, not on every repeat
            from .security import public_key_of

            key, why = public_key_of(cred, self.ca)
            if len(self._key_ids) > 64:
                self._key_ids.clear()
            self._key_ids[cred] = (key, key_id(key) if key is not None else "", why)
        return self._key_ids[cred]

    def check(self, data: bytes) -> tuple[m.Message | None, str]:
        """The admitted message of payload ``data``, or (None, the refusal's reason); a payload
        that is not a message at all gives (None, "malformed: ...")."""
        from .security import SEAL_SIZE, open_seal

        msg, why = m.decode(data[:-SEAL_SIZE]) if len(data) > SEAL_SIZE else (None, "too short")
        if msg is None:
            bare, _ = m.decode(data)  # a well-formed message without a seal (an old or rogue peer)
            if bare is None:
                return None, f"malformed: {why}"
            msg, sealed = bare, b""
        else:
            sealed = data
        sealed_by, cred_err, key = "", "", None
        if isinstance(msg, m.Hello):
            key, kid, cred_err = self._credential(msg.credential)
            if key is not None and sealed and open_seal(key, self.challenge, sealed) is not None:
                sealed_by = kid
        elif self._owner_key is not None and sealed and msg.session == self.session.owner and \
                open_seal(self._owner_key, self.challenge, sealed) is not None:
            sealed_by = self.session.key_id
        inc = Incoming(type(msg).__name__, msg.session, msg.seq, sealed_by, cred_err)
        decision, reason = admit(self.session, inc)
        if decision is Decision.REFUSE:
            self.refused[reason] += 1
            return None, reason
        if decision is Decision.BIND:
            self._owner_key = key
            self.binds += 1
        self.session = after(self.session, inc, decision)
        return msg, ""


# ----------------------------------------------------------------------------------------------
# values


@dataclass(frozen=True)
class CommandLimits:
    """What this robot can do, for :func:`vet` (from the robot model and the task; see
    :func:`limits_for`).

    Attributes:
        squeeze: (lo, hi) the internal-force setpoint along x_a the gripper takes [N].
        shear: |the setpoint's y, z components| at most [N]; moment: |its moments| at most [N m].
        speed: |object linear velocity| at most [m/s]; spin: |angular velocity| at most [rad/s].
        rates: (2,) |each redundant-axis rate| at most: the redundant joints' velocity limits
            [rad/s].
        lower, upper, velocity: (2n,) the joints' limits [rad, rad/s].
        arm_dof: joints per arm; accepted_joints: per arm, the joint indices the slave accepts
            as its redundant joint.
        path_start: a path's first sample at most this far from the current joint angle [rad].
        path_duration: a path at most this long [s].
    """

    squeeze: tuple[float, float]
    shear: float
    moment: float
    speed: float
    spin: float
    rates: tuple[float, float]
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    velocity: tuple[float, ...]
    arm_dof: int
    accepted_joints: tuple[tuple[int, ...], tuple[int, ...]]
    path_start: float = 0.1
    path_duration: float = 600.0


def _hand_speeds(robot: Any, q: np.ndarray) -> tuple[float, float]:
    """The fastest each hand can move at ``q`` with every joint at its velocity limit: the lesser
    over the two arms of sum_j |J_j| v_j, linear [m/s] and angular [rad/s] (both hands carry the
    object, so it is no faster than the slower one)."""
    J = robot.jacobians(q, frame="hand")  # (2, 6, n)
    v = np.asarray(robot.velocity_limit, dtype=float).reshape(2, -1)
    lin = [float((np.linalg.norm(J[a, :3], axis=0) * v[a]).sum()) for a in range(2)]
    ang = [float((np.linalg.norm(J[a, 3:], axis=0) * v[a]).sum()) for a in range(2)]
    return min(lin), min(ang)


def limits_for(robot: Any, config: Any, q: np.ndarray, redundant: tuple[int, int]) -> CommandLimits:
    """The :class:`CommandLimits` of ``robot`` at configuration ``q`` (2n,) [rad] under the task
    ``config``.

    The squeeze range is (0, twice the task's setpoint), at most half the wrist sensors' range
    (the readings the slave trusts); shear and moments up to an eighth of the sensors' ranges.
    The object's speed and spin are bounded by what the hands can reach at ``q``
    (:func:`_hand_speeds`; the controller's own limits act below). The redundant-axis rates are
    bounded by the redundant joints' velocity limits; a redundant joint is accepted when it takes
    part in the self-motion (:meth:`~qpctrl.robot.DualArm.self_motion_shares`).
    """
    s = config.sensors
    f_task = abs(float(config.internal_force[0]))
    hi = min(max(2.0 * f_task, 10.0), 0.5 * s.force_range)
    v = np.asarray(robot.velocity_limit, dtype=float)
    n = robot.arm_dof
    speed, spin = _hand_speeds(robot, q)
    shares = robot.self_motion_shares()
    accepted = tuple(tuple(int(j) for j in range(n) if shares[a][j] >= 1e-6) for a in range(2))
    return CommandLimits(squeeze=(0.0, hi), shear=0.125 * s.force_range, moment=0.125 * s.torque_range,
                         speed=speed, spin=spin,
                         rates=(float(v[redundant[0]]), float(v[n + redundant[1]])),
                         lower=tuple(map(float, robot.lower)), upper=tuple(map(float, robot.upper)),
                         velocity=tuple(map(float, v)), arm_dof=n,
                         accepted_joints=(accepted[0], accepted[1]))


def _joints_of(limits: CommandLimits, requested: tuple[int, int], current: tuple[int, int]) -> \
        tuple[tuple[int, int] | None, str]:
    out = []
    for a, j in enumerate(requested):
        if j < 0:
            out.append(current[a])
        elif j not in limits.accepted_joints[a]:
            return None, (f"redundant joint {j} of arm {a + 1} is not one this robot accepts "
                          f"({', '.join(map(str, limits.accepted_joints[a]))})")
        else:
            out.append(int(j))
    return (out[0], out[1]), ""


def vet(limits: CommandLimits, msg: m.Message, q: np.ndarray | None,
        redundant: tuple[int, int]) -> str:
    """Why the admitted command ``msg`` is refused, or "" when this robot can do it.

    Args:
        q: (2n,) the current joint reading [rad] (None: unknown; a path's start is not checked).
        redundant: each arm's current redundant joint index.
    """
    if isinstance(msg, m.StreamCommand):
        h = np.asarray(msg.internal_force, dtype=float)
        if not np.all(np.isnan(h)):
            lo, hi = limits.squeeze
            if not lo <= h[0] <= hi:
                return f"internal-force setpoint {h[0]:.4g} N outside the gripper's [{lo:g}, {hi:g}] N"
            if np.abs(h[1:3]).max() > limits.shear or np.abs(h[3:]).max() > limits.moment:
                return (f"internal-force setpoint shear {np.abs(h[1:3]).max():.4g} N or moment "
                        f"{np.abs(h[3:]).max():.4g} N m beyond {limits.shear:g} N / {limits.moment:g} N m")
        if not 0.0 <= msg.scale <= 1.0:
            return f"grasp scale {msg.scale:.4g} outside [0, 1]"
        tw = np.asarray(msg.twist, dtype=float)
        with np.errstate(over="ignore"):  # |1e300| squared is inf: refused all the same
            v, w = float(np.linalg.norm(tw[:3])), float(np.linalg.norm(tw[3:]))
        if v > limits.speed or w > limits.spin:
            return (f"object twist |v| = {v:.4g} m/s, |w| = {w:.4g} rad/s beyond what the arms reach "
                    f"({limits.speed:.3g} m/s, {limits.spin:.3g} rad/s)")
        for a in range(2):
            if abs(msg.rates[a]) > limits.rates[a]:
                return (f"redundant-axis rate {msg.rates[a]:.4g} rad/s of arm {a + 1} beyond its "
                        f"joint's limit {limits.rates[a]:.3g} rad/s")
        return ""
    if isinstance(msg, m.PhaseChange):
        _, why = _joints_of(limits, msg.redundant_joints, redundant)
        return why
    if isinstance(msg, m.ExecutePath):
        joints, why = _joints_of(limits, msg.redundant_joints, redundant)
        if joints is None:
            return "path refused: " + why
        t = np.asarray(msg.times, dtype=float)
        p = np.asarray(msg.joints, dtype=float).reshape(-1, 2)
        if t[0] < 0.0 or t[-1] - t[0] > limits.path_duration:
            return f"path refused: times {t[0]:.3g}..{t[-1]:.3g} s (at most {limits.path_duration:g} s)"
        n = limits.arm_dof
        for a in range(2):
            k = joints[a] + a * n
            lo, hi = limits.lower[k], limits.upper[k]
            if p[:, a].min() < lo or p[:, a].max() > hi:
                return (f"path refused: arm {a + 1}'s joint {joints[a]} leaves its limits "
                        f"[{lo:.3f}, {hi:.3f}] rad")
            if q is not None and abs(p[0, a] - q[k]) > limits.path_start:
                return (f"path refused: arm {a + 1}'s path starts {abs(p[0, a] - q[k]):.3f} rad from "
                        f"the joint's angle (at most {limits.path_start:g})")
            if len(t) > 1:
                dt = np.diff(t)
                fast = np.abs(np.diff(p[:, a])) > limits.velocity[k] * np.maximum(dt, 1e-9) * 1.5 + 1e-6
                if fast.any():
                    return (f"path refused: arm {a + 1}'s joint {joints[a]} would move faster than "
                            f"its limit {limits.velocity[k]:.3g} rad/s")
        return ""
    return ""
