"""The master -> slave link: a one-way channel with delay, jitter and loss.

The paper's model-based teleoperation drives the virtual environment at once and the slave through a
link with a configurable one-way delay (0.5 s in the Sec. VI task). :class:`DelayLine` simulates such
a link in-process and deterministically (seeded); anything with the same ``send``/``receive`` pair
(:class:`Link`) can replace it, e.g. a UDP transport.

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

import math
from collections import deque
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from .._validate import finite_time, nonnegative_float
from ..errors import InvalidInput

__all__ = ["Message", "Received", "Link", "DelayLine"]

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
class Link(Protocol):
    """A one-way master -> slave channel (in-process simulation or a network transport)."""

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
