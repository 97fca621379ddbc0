"""The master -> slave link: order, delay, jitter, loss, argument validation."""

from __future__ import annotations

import numpy as np
import pytest

from qpctrl.errors import InvalidInput
from qpctrl.teleop.link import Channel, DelayLine, Message, Received

DT = 0.01  # [s] control tick


def run(line: DelayLine, n_send: int, t_end: float) -> list[Message]:
    """Send one message per tick for n_send ticks (payload = tick index) and receive until t_end."""
    got: list[Message] = []
    for k in range(int(round(t_end / DT)) + 1):
        t = k * DT
        if k < n_send:
            line.send(t, k)
        got.extend(line.receive(t))
    return got


def test_is_a_channel():
    assert isinstance(DelayLine(), Channel)


def test_delay_exact_without_jitter():
    line = DelayLine(delay=0.5)
    assert line.send(0.0, "a") == 0
    assert line.send(0.1, "b") == 1
    assert line.receive(0.49) == []
    first = line.receive(0.5)
    assert [m.payload for m in first] == ["a"]
    assert first[0] == Message(seq=0, t_sent=0.0, t_delivered=0.5, payload="a")
    assert line.in_flight == 1 and line.next_delivery == pytest.approx(0.6)
    assert line.receive(0.59) == []
    assert [m.seq for m in line.receive(0.6)] == [1]
    assert line.receive(10.0) == [] and line.in_flight == 0 and line.next_delivery is None


def test_tick_arithmetic_delivers_on_the_due_tick():
    # t = k * 0.01 is not exact in binary; a message due at k*dt + delay arrives on tick k + 50, not later.
    got = run(DelayLine(delay=0.5), n_send=100, t_end=2.0)
    assert len(got) == 100
    for m in got:
        assert m.t_delivered == pytest.approx(m.t_sent + 0.5)


def test_zero_delay_same_tick():
    line = DelayLine(delay=0.0)
    line.send(1.0, "x")
    assert [m.payload for m in line.receive(1.0)] == ["x"]


def test_several_due_messages_come_in_send_order():
    line = DelayLine(delay=0.2)
    for k in range(5):
        line.send(0.01 * k, k)
    got = line.receive(1.0)
    assert isinstance(got, Received) and got.skipped == ()
    assert [m.payload for m in got] == [0, 1, 2, 3, 4]


def test_jitter_never_reorders_and_stays_in_bounds():
    delay, jitter = 0.5, 0.2  # jitter >> tick: raw samples would overtake each other
    got = run(DelayLine(delay=delay, jitter=jitter, seed=3), n_send=300, t_end=5.0)
    assert [m.seq for m in got] == list(range(300))
    assert [m.payload for m in got] == list(range(300))
    latency = np.array([m.t_delivered - m.t_sent for m in got])
    assert latency.min() >= delay - 1e-12
    # in-order delivery can hold a message behind a slow predecessor: bounded by delay + jitter
    assert latency.max() <= delay + jitter + 1e-12
    assert latency.std() > 0.01  # the jitter is really there
    t_del = np.array([m.t_delivered for m in got])
    assert np.all(np.diff(t_del) >= 0.0)


def test_jitter_is_seeded():
    a = run(DelayLine(delay=0.1, jitter=0.05, seed=7), n_send=50, t_end=1.0)
    b = run(DelayLine(delay=0.1, jitter=0.05, seed=7), n_send=50, t_end=1.0)
    c = run(DelayLine(delay=0.1, jitter=0.05, seed=8), n_send=50, t_end=1.0)
    assert [m.t_delivered for m in a] == [m.t_delivered for m in b]
    assert [m.t_delivered for m in a] != [m.t_delivered for m in c]


def test_loss_of_a_message_is_visible_as_a_gap():
    line = DelayLine(delay=0.5, loss=0.3, seed=1)
    got = run(line, n_send=400, t_end=5.0)
    assert line.sent == 400
    assert 0 < line.lost < 400
    assert len(got) + line.lost == 400
    seqs = [m.seq for m in got]
    assert seqs == sorted(seqs)
    missing = sorted(set(range(400)) - set(seqs))
    assert line.lost == pytest.approx(0.3 * 400, abs=40)  # binomial: sd ~ 9
    # the receiver reported every gap before the last delivered message, once
    line2 = DelayLine(delay=0.5, loss=0.3, seed=1)
    skipped: list[int] = []
    for k in range(int(5.0 / DT) + 1):
        if k < 400:
            line2.send(k * DT, k)
        skipped.extend(line2.receive(k * DT).skipped)
    assert skipped == [s for s in missing if s < seqs[-1]]


def test_single_lost_message_reported_with_the_next_one():
    # find a seed whose first three draws lose exactly message 1
    for seed in range(200):
        line = DelayLine(delay=0.1, loss=0.5, seed=seed)
        line.send(0.0, "a")
        line.send(0.01, "b")
        line.send(0.02, "c")
        if line.lost == 1:
            got = line.receive(1.0)
            if [m.seq for m in got] == [0, 2]:
                break
    else:  # pragma: no cover
        pytest.fail("no seed in 0..199 loses exactly the middle message")
    assert got.skipped == (1,)
    assert [m.payload for m in got] == ["a", "c"]


def test_loss_keeps_jitter_stream():
    # the jitter drawn for a message does not depend on whether earlier ones were lost
    a = DelayLine(delay=0.1, jitter=0.05, loss=0.0, seed=5)
    b = DelayLine(delay=0.1, jitter=0.05, loss=0.5, seed=5)
    for k in range(20):
        a.send(k * 1.0, k)  # far apart: no in-order clamping
        b.send(k * 1.0, k)
    ta = {m.seq: m.t_delivered for m in a.receive(100.0)}
    tb = {m.seq: m.t_delivered for m in b.receive(100.0)}
    assert tb and all(ta[s] == tb[s] for s in tb)


@pytest.mark.parametrize("kwargs, word", [
    ({"delay": -0.1}, "delay"),
    ({"delay": float("nan")}, "delay"),
    ({"delay": "soon"}, "delay"),
    ({"jitter": -1.0}, "jitter"),
    ({"jitter": float("inf")}, "jitter"),
    ({"loss": 1.0}, "loss"),
    ({"loss": -0.1}, "loss"),
    ({"loss": None}, "loss"),
    ({"seed": 1.5}, "seed"),
])
def test_invalid_arguments(kwargs, word):
    with pytest.raises(InvalidInput, match=word):
        DelayLine(**kwargs)


def test_time_must_not_go_backwards():
    line = DelayLine()
    line.send(1.0, "a")
    with pytest.raises(InvalidInput, match="before the previous send"):
        line.send(0.5, "b")
    line.receive(2.0)
    with pytest.raises(InvalidInput, match="before the previous receive"):
        line.receive(1.0)
    with pytest.raises(InvalidInput, match="finite"):
        line.send(float("nan"), "c")
