"""The link between the stations: typed messages over an in-process or a Zenoh transport.

Three layers:

- a **channel** carries opaque payloads one way (:class:`Channel`: ``send``/``receive``).
  :class:`DelayLine` simulates one in-process and deterministically (seeded delay, jitter, loss);
  the paper's model-based teleoperation drives the virtual environment at once and the slave
  through such a link (0.5 s one way in the Sec. VI task);
- a **transport** is a pair of channels, one per direction, carrying bytes:
  :func:`in_process_pair` (two DelayLines) or :class:`ZenohTransport` (two key expressions on a
  Zenoh session in peer mode, multicast scouting off, endpoints explicit);
- a :class:`Link` is one station's end: it stamps ``seq`` and ``t_sent`` on every message, encodes
  it (:mod:`qpctrl.teleop.messages`), and decodes what arrives, dropping and counting what is
  malformed or stale (a sequence number not newer than the last one accepted), never raising into
  the station. Must-arrive messages are re-sent until acknowledged (:meth:`Link.send_reliable`,
  :meth:`Link.acknowledge`). Between two processes the master's link seals what it sends
  (``sealer``, :mod:`qpctrl.teleop.security`) and asks for the slave with a
  :class:`~qpctrl.teleop.messages.Hello` while the slave reports no owner; the slave's link lets
  in only what its ``gate`` (:class:`~qpctrl.teleop.admission.Gatekeeper`) admits, counting the
  rest by reason.

Semantics of :class:`DelayLine`:

- ``send(t, payload)`` stamps the next sequence number (0, 1, 2, ...) and returns it.
- Each message is lost with probability ``loss``; a lost message still consumes its sequence number,
  so the receiver sees the gap.
- A delivered message arrives at ``t_delivered = max(t_sent + delay + u, previous t_delivered)`` with
  ``u ~ Uniform[0, jitter]``: ``delay`` is the minimum one-way latency [s], jitter only adds to it,
  and jitter never reorders messages (a message that would overtake its predecessor waits for it,
  as on an in-order transport).
- ``receive(t)`` returns every message whose delivery time has come (``t_delivered <= t``, with a
  1e-9 s tolerance for tick arithmetic), in send order, as a :class:`Received` list whose
  ``skipped`` attribute names the sequence numbers found missing (the receiver's view of loss).
"""

from __future__ import annotations

import logging
import math
import os
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from .._validate import finite_time, nonnegative_float
from ..errors import InvalidInput, QpctrlError

__all__ = ["Message", "Received", "Channel", "DelayLine", "Link", "LinkStats", "in_process_pair",
           "ZenohTransport", "zenoh_config", "LinkError", "check_endpoint"]

log = logging.getLogger("qpctrl")

_TIME_TOL = 1e-9  # [s] a message due at t_delivered is delivered to receive(t) if t >= t_delivered - tol


@dataclass(frozen=True)
class Message:
    """One message through a link.

    Attributes:
        seq: sequence number stamped by the sender (0, 1, 2, ... in send order).
        t_sent: send time [s].
        t_delivered: delivery time [s] (>= t_sent).
        payload: whatever the sender passed (not copied: send immutable data or a copy).
    """

    seq: int
    t_sent: float
    t_delivered: float
    payload: Any


class Received(list):
    """The messages of one ``receive`` call (a ``list[Message]`` in send order).

    Attributes:
        skipped: sequence numbers the receiver found missing in this call, ascending: the gaps
            before each delivered message (a loss is seen once a later message arrives).
    """

    def __init__(self, messages: list[Message] | tuple[Message, ...] = (), skipped: tuple[int, ...] = ()):
        super().__init__(messages)
        self.skipped: tuple[int, ...] = tuple(skipped)


@runtime_checkable
class Channel(Protocol):
    """A one-way channel (in-process simulation or one direction of a network transport)."""

    def send(self, t: float, payload: Any) -> int:
        """Send ``payload`` at time ``t`` [s]; return its sequence number."""
        ...

    def receive(self, t: float) -> list[Message]:
        """Every message delivered by time ``t`` [s] and not yet received, in send order."""
        ...


class DelayLine:
    """A simulated link with one-way delay, jitter and loss (see the module docstring).

    Args:
        delay: minimum one-way latency [s], >= 0.
        jitter: extra latency drawn uniformly in [0, jitter] per message [s], >= 0.
        loss: probability that a message is dropped, 0 <= loss < 1.
        seed: seed of the generator for jitter and loss (runs are reproducible).

    Attributes:
        lost: how many messages were dropped so far (the sender-side truth).
        sent: how many messages were sent so far.
    """

    def __init__(self, delay: float = 0.5, jitter: float = 0.0, loss: float = 0.0, seed: int = 0):
        self.delay = nonnegative_float(delay, "delay", "s")
        self.jitter = nonnegative_float(jitter, "jitter", "s")
        try:
            p = float(loss)
        except (TypeError, ValueError) as err:
            raise InvalidInput(f"loss must be a probability in [0, 1), got {loss!r}") from err
        if not (0.0 <= p < 1.0):
            raise InvalidInput(f"loss must be a probability in [0, 1), got {loss!r}")
        self.loss = p
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
            raise InvalidInput(f"seed must be an integer, got {seed!r}")
        self.seed = int(seed)
        self._rng = np.random.default_rng(self.seed)
        self._queue: deque[Message] = deque()
        self._next_seq = 0
        self._expected_seq = 0  # receiver side: the next sequence number it expects
        self._last_send = -math.inf
        self._last_delivery = -math.inf
        self._last_receive = -math.inf
        self.lost = 0
        self.sent = 0

    def send(self, t: float, payload: Any) -> int:
        """Send ``payload`` at time ``t`` [s] (non-decreasing across calls); return its sequence number."""
        t = finite_time(t, "send time t")
        if t < self._last_send:
            raise InvalidInput(f"send time t={t} is before the previous send at t={self._last_send}")
        self._last_send = t
        seq = self._next_seq
        self._next_seq += 1
        self.sent += 1
        # Draw both numbers for every message so that the jitter of message k does not depend on loss.
        u_loss, u_jitter = self._rng.random(2)
        if u_loss < self.loss:
            self.lost += 1
            return seq
        t_delivered = max(t + self.delay + self.jitter * float(u_jitter), self._last_delivery)
        self._last_delivery = t_delivered
        self._queue.append(Message(seq=seq, t_sent=t, t_delivered=t_delivered, payload=payload))
        return seq

    def receive(self, t: float) -> Received:
        """Every message with ``t_delivered <= t`` not yet received, in send order.

        Returns:
            a :class:`Received` list; its ``skipped`` names the sequence numbers missing before the
            delivered messages (lost on the way).
        """
        t = finite_time(t, "receive time t")
        if t < self._last_receive:
            raise InvalidInput(f"receive time t={t} is before the previous receive at t={self._last_receive}")
        self._last_receive = t
        out: list[Message] = []
        skipped: list[int] = []
        while self._queue and self._queue[0].t_delivered <= t + _TIME_TOL:
            msg = self._queue.popleft()
            skipped.extend(range(self._expected_seq, msg.seq))
            self._expected_seq = msg.seq + 1
            out.append(msg)
        return Received(out, tuple(skipped))

    @property
    def in_flight(self) -> int:
        """How many messages are sent and not yet received (lost ones excluded)."""
        return len(self._queue)

    @property
    def next_delivery(self) -> float | None:
        """Delivery time [s] of the next message in flight, or None when nothing is in flight."""
        return self._queue[0].t_delivered if self._queue else None

    def __repr__(self) -> str:
        return (f"DelayLine(delay={self.delay}, jitter={self.jitter}, loss={self.loss}, seed={self.seed}; "
                f"sent={self.sent}, lost={self.lost}, in_flight={self.in_flight})")


# ----------------------------------------------------------------------------------------------
# transports: one station's pair of byte channels


class Transport(Protocol):
    """One station's end of a two-way byte transport."""

    def send(self, t: float, data: bytes) -> None:
        """Send ``data`` at time ``t`` [s, this station's clock]."""
        ...

    def receive(self, t: float) -> list[bytes]:
        """Everything that arrived by time ``t`` [s] and was not yet received, in order."""
        ...

    def close(self) -> None:
        """Release the transport."""
        ...


class _InProcessEnd:
    """One end of an in-process transport: sends on one DelayLine, receives from the other."""

    def __init__(self, out: DelayLine, inc: DelayLine) -> None:
        self.out, self.inc = out, inc

    def send(self, t: float, data: bytes) -> None:
        self.out.send(t, data)

    def receive(self, t: float) -> list[bytes]:
        return [m.payload for m in self.inc.receive(t)]

    def close(self) -> None:
        pass


def in_process_pair(delay: float = 0.0, jitter: float = 0.0, loss: float = 0.0,
                    seed: int = 1) -> tuple[_InProcessEnd, _InProcessEnd]:
    """(master end, slave end) of a deterministic in-process transport.

    Args:
        delay, jitter: one-way latency and its jitter, each direction [s] (see :class:`DelayLine`).
        loss: probability that a message is dropped, each direction.
        seed: master -> slave uses ``seed``, slave -> master ``seed + 1``.
    """
    to_slave = DelayLine(delay, jitter, loss, seed=seed)
    to_master = DelayLine(delay, jitter, loss, seed=seed + 1)
    return _InProcessEnd(to_slave, to_master), _InProcessEnd(to_master, to_slave)


class LinkError(QpctrlError):
    """The network link cannot be opened (bad, busy or refused endpoint; unusable keys)."""


_LOOPBACK = ("127.", "localhost", "[::1]", "::1")


def check_endpoint(name: str, ep: str, tls: bool, insecure: bool = False) -> tuple[str, str, bool]:
    """Parse a Zenoh endpoint ``PROTO/HOST:PORT`` and apply the link's rules.

    Returns ``(proto, host, loopback)``. Raises :class:`~qpctrl.errors.InvalidInput` for a
    malformed one, for ``tls/`` without keys, ``tcp/`` with keys, and for a ``tcp/`` endpoint
    off the loopback interface without ``insecure`` (cleartext across a network: anyone on it
    could read and drive the robot).
    """
    hint = ("make keys with `qpctrl keys new KEYDIR`, copy KEYDIR to both stations and give "
            "`--tls KEYDIR` with a tls/HOST:PORT endpoint")
    if not isinstance(ep, str) or "/" not in ep:
        raise InvalidInput(f"--{name} endpoint must look like tcp/HOST:PORT or tls/HOST:PORT, got {ep!r}")
    proto, addr = ep.split("/", 1)
    host, sep, port = addr.rpartition(":")
    if proto not in ("tcp", "tls") or not sep or not host or not port.isdigit() or \
            not 0 <= int(port) <= 65535:
        raise InvalidInput(f"--{name} endpoint must look like tcp/HOST:PORT or tls/HOST:PORT "
                           f"(PORT 0..65535), got {ep!r}")
    loopback = host.startswith(_LOOPBACK)
    if proto == "tls" and not tls:
        raise InvalidInput(f"--{name} {ep}: a tls/ endpoint needs the stations' keys; {hint}")
    if proto == "tcp" and tls:
        raise InvalidInput(f"--{name} {ep}: with --tls the endpoint is tls/{addr}")
    if proto == "tcp" and not loopback and not insecure:
        raise InvalidInput(f"--{name} {ep}: refused: a plain tcp/ link off this machine is cleartext "
                           f"that anyone on the network can read and use; {hint} "
                           "(or pass --insecure on a network you trust entirely)")
    return proto, host, loopback


def zenoh_config(listen: str | None = None, connect: str | None = None, tls: Any = None) -> Any:
    """A Zenoh configuration: peer mode, multicast and gossip scouting off, explicit endpoints.

    Args:
        listen: an endpoint to listen on, e.g. ``tcp/127.0.0.1:7447`` (the slave).
        connect: an endpoint to connect to (the master).
        tls: a :class:`~qpctrl.teleop.security.KeyDir`: mutual TLS (``tls/`` endpoints) with
            this station's certificate; only peers with a certificate of the same CA get in.
    """
    import json

    try:
        import zenoh
    except ImportError as err:  # pragma: no cover - the net extra is part of the test install
        from ..errors import DeviceNotAvailable

        raise DeviceNotAvailable("the Zenoh transport needs eclipse-zenoh: "
                                 "pip install 'qpctrl[net]'") from err
    for name, ep in (("listen", listen), ("connect", connect)):
        if ep is not None and (not isinstance(ep, str) or "/" not in ep):
            raise InvalidInput(f"{name} endpoint must look like tcp/HOST:PORT, got {ep!r}")
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps("peer"))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("scouting/gossip/enabled", "false")
    cfg.insert_json5("listen/endpoints", json.dumps([listen] if listen else []))
    cfg.insert_json5("connect/endpoints", json.dumps([connect] if connect else []))
    if tls is not None:
        from .security import tls_config

        cfg.insert_json5("transport/link/tls", json.dumps(tls_config(tls)))
    return cfg


class ZenohTransport:
    """Bytes over Zenoh: publish on ``KEY/m2s`` or ``KEY/s2m``, subscribe to the other.

    Args:
        role: ``"slave"`` (publishes on ``KEY/s2m``) or ``"master"`` (on ``KEY/m2s``).
        listen, connect: Zenoh endpoints (``tcp/127.0.0.1:PORT``); the slave usually listens and
            the master connects.
        key: the key-expression prefix shared by both stations.
        capacity: messages buffered on reception; the oldest are dropped beyond it (a slow
            station never blocks the network thread).
        tls: a :class:`~qpctrl.teleop.security.KeyDir` for mutual TLS (see :func:`zenoh_config`).

    Raises:
        LinkError: Zenoh cannot open the endpoint (in use, not an address of this machine,
            unreadable keys), in one line.
    """

    def __init__(self, role: str, listen: str | None = None, connect: str | None = None,
                 key: str = "qpctrl", capacity: int = 4096, tls: Any = None) -> None:
        import zenoh

        if role not in ("slave", "master"):
            raise InvalidInput(f"role must be 'slave' or 'master', got {role!r}")
        self.role, self.key = role, key
        out_key, in_key = (f"{key}/s2m", f"{key}/m2s") if role == "slave" else \
            (f"{key}/m2s", f"{key}/s2m")
        self.out_key, self.in_key = out_key, in_key
        self.capacity = int(capacity)
        self._inbox: deque[tuple[float, bytes]] = deque()
        self.overflow = 0
        self.last_arrivals: list[float] = []
        try:
            self.session = zenoh.open(zenoh_config(listen, connect, tls))
        except zenoh.ZError as err:
            what = " ".join(str(err).split())  # Zenoh's multi-line error as one line
            ep = listen or connect
            raise LinkError(f"cannot open the link on {ep}: {what[:300]} (is the port in use, "
                            "the address this machine's, the keys readable?)") from None
        self._pub = self.session.declare_publisher(out_key, express=True,
                                                   congestion_control=zenoh.CongestionControl.DROP)
        self._sub = self.session.declare_subscriber(in_key, self._on_sample)

    def _on_sample(self, sample: Any) -> None:
        # Zenoh's thread: stamp the arrival on the monotonic clock, keep the bytes
        if len(self._inbox) >= self.capacity:
            self._inbox.popleft()
            self.overflow += 1
        self._inbox.append((time.monotonic(), sample.payload.to_bytes()))

    @staticmethod
    def clock() -> float:
        """The clock of :attr:`last_arrivals` (``time.monotonic``) [s]."""
        return time.monotonic()

    def send(self, t: float, data: bytes) -> None:
        self._pub.put(data)

    def receive(self, t: float) -> list[bytes]:
        out, arrivals = [], []
        while self._inbox:
            when, data = self._inbox.popleft()
            arrivals.append(when)
            out.append(data)
        self.last_arrivals = arrivals
        return out

    def close(self) -> None:
        try:
            self._sub.undeclare()
            self._pub.undeclare()
        finally:
            self.session.close()


# ----------------------------------------------------------------------------------------------
# the typed link


@dataclass
class LinkStats:
    """What one end of a link saw.

    Attributes:
        sent: messages sent (re-sends included); resent: re-sends of must-arrive messages.
        received: messages accepted; malformed: dropped by the decoder; stale: dropped because
            their sequence number was not newer than the last accepted one; duplicates:
            must-arrive messages received again (acknowledged, not acted on twice);
        lost: sequence numbers skipped (the receiver's view of loss); blocked: messages dropped
            by an injected link fault (either direction); sessions: how many times the other
            end restarted (a new session id); refused: payloads the gate did not admit
            (by reason in ``Link.gate.refused``).
    """

    sent: int = 0
    resent: int = 0
    received: int = 0
    malformed: int = 0
    stale: int = 0
    duplicates: int = 0
    lost: int = 0
    blocked: int = 0
    sessions: int = 0
    refused: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


class Link:
    """One station's end of the link: typed messages, sequence numbers, must-arrive delivery.

    Args:
        transport: this station's :class:`Transport` end.
        resend_after: re-send an unacknowledged must-arrive message after this long [s].
        blocked: optional ``f(t) -> bool``; while true, nothing is sent or received (an injected
            link fault: the bytes are dropped on the floor).
        clock: optional ``f() -> float`` [s] that stamps ``t_sent`` and arrivals (a network
            transport's wall clock, for round-trip times); default: the station time passed in.
        sealer: the master's :class:`~qpctrl.teleop.security.Sealer`: every message is sealed
            for the slave's challenge, and a Hello is sent (at most every ``resend_after``)
            while the slave reports no owner.
        gate: the slave's :class:`~qpctrl.teleop.admission.Gatekeeper`: only what it admits
            is received (and feeds :attr:`last_valid`, the watchdog's clock); each SlaveState
            sent carries its owner and challenge.

    Attributes:
        stats: :class:`LinkStats`.
        last_valid: the time [s] of the last valid message received (None: none yet).
        owner: (master side) the owner the slave last reported (None: no report yet).
        gaps: arrivals more than ``gap`` [s] after the previous one: (when [s, link clock],
            how long [s]) — the link's stalls as this end saw them.
    """

    gap = 0.1  # [s] a silence longer than this between two arrivals is a stall

    def __init__(self, transport: Transport, resend_after: float = 0.1,
                 blocked: Any = None, clock: Any = None, sealer: Any = None, gate: Any = None) -> None:
        from . import messages as m

        self._m = m
        self.transport = transport
        self.resend_after = nonnegative_float(resend_after, "resend_after", "s")
        self.blocked = blocked
        self.clock = clock
        self.stats = LinkStats()
        self.last_valid: float | None = None
        self.last_received: Any = None  # the newest message accepted
        self.last_received_t = math.nan
        self.session = int.from_bytes(os.urandom(4), "little") or 1  # this end's session id
        self.peer_session: int | None = None
        self._seq = 0
        self._last_seq = -1
        self._next_id = 0
        self._pending: dict[int, tuple[Any, float]] = {}
        self._seen_ids: set[int] = set()
        self.sealer, self.gate = sealer, gate
        self.peer_challenge = bytes(m.CHALLENGE_SIZE)
        self.owner: int | None = None
        self._hello_t = -math.inf
        self._last_arrival: float | None = None
        self.gaps: list[tuple[float, float]] = []
        self.bound = False  # (master side) the slave has named this link its owner
        self.reports_not_owned = 0  # slave reports since then naming another owner, or none

    def now(self, t: float) -> float:
        """The link's clock: ``clock()`` if one was given, else the station time ``t`` [s]."""
        return float(self.clock()) if self.clock is not None else t

    def _blocked(self, t: float) -> bool:
        return self.blocked is not None and bool(self.blocked(t))

    def send(self, t: float, msg: Any) -> Any:
        """Stamp ``seq`` and ``t_sent`` on ``msg``, encode it and send it; return the stamped message."""
        from dataclasses import replace

        stamped = replace(msg, seq=self._seq, t_sent=self.now(t), session=self.session)
        if self.gate is not None and isinstance(stamped, self._m.SlaveState):
            stamped = replace(stamped, owner=self.gate.owner, challenge=self.gate.challenge)
        self._seq += 1
        self.stats.sent += 1
        if self._blocked(t):
            self.stats.blocked += 1
            return stamped
        data = self._m.encode(stamped)
        if self.sealer is not None:
            data = self.sealer.seal(self.peer_challenge, data)
        self.transport.send(t, data)
        return stamped

    @property
    def owns_peer(self) -> bool:
        """(master side) the slave's last report names this link's session as its owner."""
        return self.owner == self.session

    def send_reliable(self, t: float, msg: Any) -> int:
        """Send a must-arrive message with a new ``msg_id``; re-sent by :meth:`service` until acked."""
        from dataclasses import replace

        msg_id = self._next_id
        self._next_id += 1
        msg = replace(msg, msg_id=msg_id)
        self._pending[msg_id] = (msg, t)
        self.send(t, msg)
        return msg_id

    @property
    def unacknowledged(self) -> tuple[int, ...]:
        """The msg_ids sent and not yet acknowledged."""
        return tuple(self._pending)

    def service(self, t: float) -> None:
        """Re-send every must-arrive message unacknowledged for ``resend_after``."""
        for msg_id, (msg, t_last) in list(self._pending.items()):
            if t - t_last >= self.resend_after - _TIME_TOL:
                self._pending[msg_id] = (msg, t)
                self.stats.resent += 1
                self.send(t, msg)

    def receive(self, t: float) -> list[Any]:
        """The valid new messages that arrived by ``t`` [s], in order. Never raises.

        Acks are consumed here (they clear :attr:`unacknowledged`); must-arrive messages are
        acknowledged here and returned once per ``msg_id``.
        """
        m = self._m
        raw = self.transport.receive(t)
        if self._blocked(t):
            self.stats.blocked += len(raw)
            return []
        arrivals = getattr(self.transport, "last_arrivals", None)
        if self.clock is None or arrivals is None or len(arrivals) != len(raw):
            arrivals = [self.now(t)] * len(raw)
        out = []
        for data, arrived in zip(raw, arrivals, strict=True):
            if self.gate is not None:
                msg, why = self.gate.check(data)
                if msg is None and not why.startswith("malformed"):
                    self.stats.refused += 1
                    log.debug("link: refused a message: %s", why)
                    continue
            else:
                msg, why = m.decode(data)
            if msg is None:
                self.stats.malformed += 1
                log.debug("link: dropped a message: %s", why)
                continue
            if msg.session != self.peer_session:
                if self.peer_session is not None:  # the other station restarted
                    log.info("link: a new peer session (%08x); its sequence numbers start again",
                             msg.session)
                    self.stats.sessions += 1
                self.peer_session = msg.session
                self._last_seq = -1
                self._seen_ids.clear()
            if msg.seq <= self._last_seq:
                self.stats.stale += 1
                continue
            if self._last_seq >= 0:  # what was sent before this end listened is not lost
                self.stats.lost += msg.seq - self._last_seq - 1
            self._last_seq = msg.seq
            self.stats.received += 1
            self.last_valid = t
            if self._last_arrival is not None and arrived - self._last_arrival > self.gap:
                self.gaps.append((self._last_arrival, arrived - self._last_arrival))
            self._last_arrival = arrived
            self.last_received, self.last_received_t = msg, arrived
            if self.sealer is not None and isinstance(msg, m.SlaveState):
                self.peer_challenge, self.owner = msg.challenge, msg.owner
                if msg.owner == self.session:
                    self.bound = True
                elif self.bound:
                    if self.reports_not_owned == 0:
                        log.warning("link: the slave no longer follows this master (its owner: %08x)",
                                    msg.owner)
                    self.reports_not_owned += 1
                if msg.owner == 0 and t - self._hello_t >= self.resend_after - _TIME_TOL:
                    self._hello_t = t  # the slave is free: ask for it
                    self.send(t, m.Hello(credential=self.sealer.credential))
            if isinstance(msg, m.Ack):
                self._pending.pop(msg.msg_id, None)
                continue
            if isinstance(msg, m.MUST_ARRIVE):
                self.send(t, m.Ack(msg_id=msg.msg_id))
                if msg.msg_id in self._seen_ids:
                    self.stats.duplicates += 1
                    continue
                self._seen_ids.add(msg.msg_id)
            out.append(msg)
        return out

    def close(self) -> None:
        self.transport.close()
