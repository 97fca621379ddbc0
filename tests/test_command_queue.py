"""The slave's command queue, by tables: which command each tick plays and whether it is fresh."""

from __future__ import annotations

import pytest

from qpctrl.teleop.command_queue import CommandQueue
from qpctrl.teleop.messages import CommandKind, StreamCommand

C, R, H = CommandKind.COOPERATIVE, CommandKind.RATES, CommandKind.HOLD


def cmd(kind: CommandKind, tick: int, v: float = 0.01) -> StreamCommand:
    return StreamCommand(kind=kind, tick=tick, twist=(v, 0.0, 0.0, 0.0, 0.0, 0.0), rates=(v, -v))


def play(queue: CommandQueue, arrivals: list[list[StreamCommand]],
         following: list[bool] | None = None) -> list[tuple[str, int, bool]]:
    """Each tick: push that tick's arrivals, then take the tick's command: (kind, tick, fresh)."""
    out = []
    for k, arriving in enumerate(arrivals):
        for m in arriving:
            queue.push(m)
        c, fresh = queue.next(True if following is None else following[k])
        out.append((c.kind.name, c.tick, fresh))
    return out


# (arrivals per tick, expected (kind, master tick, fresh) per tick)
TABLE = [
    # in order, one per tick
    ([[cmd(C, 0)], [cmd(C, 1)], [cmd(C, 2)]],
     [("COOPERATIVE", 0, True), ("COOPERATIVE", 1, True), ("COOPERATIVE", 2, True)]),
    # two arrive at once (jitter): played one per tick, the next tick plays the second
    ([[cmd(C, 0), cmd(C, 1)], [], [cmd(C, 2)]],
     [("COOPERATIVE", 0, True), ("COOPERATIVE", 1, True), ("COOPERATIVE", 2, True)]),
    # one lost: the last twist is repeated once (extrapolated), then the stream goes on
    ([[cmd(C, 0)], [], [cmd(C, 2)]],
     [("COOPERATIVE", 0, True), ("COOPERATIVE", 0, True), ("COOPERATIVE", 2, True)]),
    # one late: played ahead by extrapolation, dropped when it arrives
    ([[cmd(C, 0)], [], [cmd(C, 1), cmd(C, 2)]],
     [("COOPERATIVE", 0, True), ("COOPERATIVE", 0, True), ("COOPERATIVE", 2, True)]),
    # a HOLD is never extrapolated: no command, no motion
    ([[cmd(H, 0)], [], []],
     [("HOLD", 0, True), ("HOLD", 0, False), ("HOLD", 0, False)]),
    # rates are extrapolated like twists
    ([[cmd(R, 0)], [], [cmd(R, 2)]],
     [("RATES", 0, True), ("RATES", 0, True), ("RATES", 2, True)]),
]


@pytest.mark.parametrize(("arrivals", "expected"), TABLE)
def test_the_queue_plays_each_command_once_in_order(arrivals, expected):
    assert play(CommandQueue(max_backlog=5, max_extrapolation=2), arrivals) == expected


def test_extrapolation_stops_after_its_budget():
    q = CommandQueue(max_backlog=5, max_extrapolation=2)
    got = play(q, [[cmd(C, 0)], [], [], [], []])
    assert [f for *_, f in got] == [True, True, True, False, False]
    assert q.extrapolated == 2


def test_a_far_backlog_is_merged_keeping_the_total_motion():
    q = CommandQueue(max_backlog=3, max_extrapolation=0)
    for k in range(6):
        q.push(cmd(C, k, v=0.01))
    played = [q.next(True)[0] for _ in range(3)]
    # six waiting, three allowed: the three oldest are spread over the three newest, in order
    assert [c.tick for c in played] == [3, 4, 5] and len(q) == 0
    assert sum(c.twist[0] for c in played) == pytest.approx(0.06)
    assert sum(c.rates[1] for c in played) == pytest.approx(-0.06)
    # in shares: no tick plays more than twice its own share (merged into one, the first had 4x)
    assert max(c.twist[0] for c in played) < 0.03


def test_a_merged_backlog_still_ends_a_ramp_at_rest():
    """The shares follow each command's own motion: a slave that plays one command a tick while
    six arrive every five ticks (its loop at 12 ms) keeps every command's motion and still ends a
    carry's ramp down at rest, so the HOLD after it does not stop a moving arm (equal shares left
    it moving at a fifth of the carry's speed: 0.07 mm of HOLD drift over Zenoh)."""
    q = CommandQueue.for_tick(0.01)  # the slave's: 50 commands of backlog
    q.max_extrapolation = 0
    ramp = [0.05] * 400 + [0.05 * (1.0 - k / 100) for k in range(100)] + [0.0] * 20
    stream = [cmd(C, k, v=v) for k, v in enumerate(ramp)] + [cmd(H, len(ramp) + k, v=0.0)
                                                            for k in range(30)]
    played, k = [], 0
    while stream or len(q):
        for _ in range(2 if k % 5 == 0 else 1):  # six arrive in five ticks
            if stream:
                q.push(stream.pop(0))
        c, fresh = q.next(True)
        assert fresh or not stream
        played.append((c.kind, c.twist[0]))
        k += 1
    twists = [v for kind, v in played if kind is C]
    assert sum(twists) == pytest.approx(sum(ramp), rel=1e-12)
    assert max(twists) > 0.05  # it did catch up
    assert twists[-1] < 1e-3 * 0.05  # at rest when the HOLD comes
    steps = [abs(b - a) for a, b in zip(twists, twists[1:], strict=False)]
    assert max(steps) < 0.05 * 0.05, max(steps)  # no jolt (merged: 100 % steps)


def test_a_slowly_growing_backlog_speeds_up_smoothly():
    """A slave that loses one tick in 25 (the master's command of that tick waits): the queue
    grows to its backlog and then plays it a little faster, keeping every command's motion,
    with no step between two ticks above 1 / max_backlog = 5 % of the rate (merging one into the
    next stepped by 100 %: a jolt the grasp feels)."""
    q = CommandQueue(max_backlog=20, max_extrapolation=0)
    v, sent, played, master = 0.15, 0, [], 0
    for k in range(2000):
        q.push(cmd(R, master, v=v))
        master += 1
        sent += 1
        if k % 25 == 24:
            continue  # the slave's loop was late: this tick plays nothing
        c, fresh = q.next(True)
        assert fresh
        played.append(c.rates[0])
    while len(q):
        played.append(q.next(True)[0].rates[0])
    assert sum(played) == pytest.approx(sent * v, rel=1e-12)
    steps = [abs(b - a) for a, b in zip(played, played[1:], strict=False)]
    assert max(steps) <= 0.05 * v + 1e-12, max(steps)  # (1 / max_backlog of the rate)
    assert max(played) > v  # it did catch up


def test_commands_of_other_kinds_are_not_merged():
    q = CommandQueue(max_backlog=1, max_extrapolation=0)
    q.push(cmd(C, 0))
    q.push(cmd(H, 1))
    q.push(cmd(C, 2))
    c, _ = q.next(True)
    # over the backlog, an older command of another kind is dropped, never added to a twist
    assert c.kind is C and c.tick == 2 and c.twist[0] == pytest.approx(0.01)


def test_not_following_plays_nothing_and_keeps_the_queue():
    q = CommandQueue(max_backlog=5, max_extrapolation=2)
    got = play(q, [[cmd(C, 0)], [cmd(C, 1)], []], following=[False, False, True])
    assert got == [("GRASP", 0, False), ("GRASP", 0, False), ("COOPERATIVE", 0, True)]


def test_clear_drops_the_queue_and_the_extrapolation():
    q = CommandQueue(max_backlog=5, max_extrapolation=3)
    play(q, [[cmd(C, 0)], []])
    q.push(cmd(C, 2))
    q.clear(StreamCommand(kind=H))
    c, fresh = q.next(True)
    assert (c.kind, fresh, len(q), q.ahead) == (H, False, 0, 0)


def test_the_slave_queue_for_a_10_ms_tick():
    q = CommandQueue.for_tick(0.01)
    assert (q.max_backlog, q.max_extrapolation) == (50, 5)
