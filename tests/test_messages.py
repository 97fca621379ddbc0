"""Typed messages, the codec, and the typed link: round trips, malformed and stale input, re-sends."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from qpctrl.teleop import messages as m
from qpctrl.teleop.link import Link, in_process_pair

SAMPLES = [
    m.StreamCommand(seq=3, t_sent=1.25, kind=m.CommandKind.COOPERATIVE, tick=125,
                    twist=(0.0, 0.05, 0.0, 0.0, 0.0, 0.01), rates=(0.0, 0.0), scale=1.0),
    m.StreamCommand(seq=4, t_sent=1.5, kind=m.CommandKind.GRASP, tick=150, scale=0.25, release=True,
                    internal_force=(30.0, 0, 0, 0, 0, 0), position_mask=0b111110),
    m.ExecutePath(seq=5, t_sent=2.0, msg_id=7, times=(0.0, 0.01, 0.02),
                  joints=((0.1, -0.2), (0.11, -0.21), (0.12, -0.22)), redundant_joints=(2, 1)),
    m.PhaseChange(seq=6, t_sent=2.5, msg_id=8, phase="SAFE_HOLD"),
    m.PhaseChange(seq=6, t_sent=2.5, msg_id=8, phase="PREVIEW", redundant_joints=(2, 0)),
    m.Resume(seq=7, t_sent=3.0, msg_id=9),
    m.EndSession(seq=8, t_sent=3.5, msg_id=10),
    m.Ack(seq=9, t_sent=4.0, msg_id=10),
    m.SlaveState(seq=10, t_sent=4.5, t_slave=4.49, q=tuple(np.linspace(-1, 1, 14)),
                 qdot=(0.0,) * 14, h_r=(50.0, 0, 0, 0, 0, 0), h_r_true=(49.9, 0, 0, 0, 0, 0),
                 h_r_des=(50.0, 0, 0, 0, 0, 0), object_pose=(0.6, 0.3, 0.7, 1.0, 0, 0, 0),
                 safe_hold=m.HoldReason.LINK, status=1, done_id=7, echo_seq=99, echo_t=4.4,
                 echo_age=0.003, tick_time=2.5e-5),
    m.SlaveState(seq=11, t_sent=4.6, t_slave=4.59, q=tuple(np.linspace(-1, 1, 16)),
                 qdot=tuple(np.linspace(0, 0.1, 16)), h_r_des=(20.0, 0, 0, 0, 0, 0)),  # 8 joints per arm
]


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda x: type(x).__name__)
def test_round_trip(msg):
    data = m.encode(msg)
    back, why = m.decode(data)
    assert why == "" and m.encode(back) == data
    if not isinstance(msg, m.SlaveState | m.StreamCommand):  # those carry NaN defaults
        assert back == msg
    assert data[:2] == b"QP" and data[2] == m.VERSION


def test_stream_command_is_compact():
    # header 20 bytes + kind, tick, 6 + 2 + 1 + 6 doubles, release flag, mode mask
    assert len(m.encode(SAMPLES[0])) == 20 + 1 + 4 + 15 * 8 + 1 + 1


def test_nan_in_slave_state_optional_fields_survives():
    s = m.SlaveState(h_r=(math.nan,) * 6)
    back, _ = m.decode(m.encode(s))
    assert back is not None and all(math.isnan(x) for x in back.h_r)


@pytest.mark.parametrize("data, reason", [
    (b"", "too short"),
    (b"XX" + bytes(30), "bad magic"),
    (struct.pack("<2sBBIId", b"QP", 99, 1, 7, 0, 0.0) + bytes(80), "version 99"),
    (struct.pack("<2sBBIId", b"QP", m.VERSION, 42, 7, 0, 0.0), "unknown message kind 42"),
    (struct.pack("<2sBBIId", b"QP", 1, 3, 7, 0, 0.0) + bytes(20),
     f"version 1, this station speaks {m.VERSION}"),
    (m.encode(m.PhaseChange(phase="HOLD", redundant_joints=(m.MAX_ARM_JOINTS, 2))), "bad redundant joints"),
    (m.encode(m.ExecutePath(times=(0.0,), joints=((0.0, 0.0),), redundant_joints=(2, -3))),
     "bad redundant joints"),
    (m.encode(SAMPLES[0])[:-3], "body bytes"),
    (m.encode(SAMPLES[0]) + b"\0", "body bytes"),
    (m.encode(m.StreamCommand(twist=(math.nan,) + (0.0,) * 5)), "non-finite"),
    (m.encode(SAMPLES[2])[:-8], "samples do not match"),
    (m.encode(m.PhaseChange(phase="DANCING")), "unknown phase"),
    (m.encode(m.SlaveState(q=(math.inf,) + (0.0,) * 13)), "non-finite joints"),
    (m.encode(SAMPLES[-1])[:-8], "expected"),  # a joint count that does not match the bytes
    (m.encode(SAMPLES[-1])[:20] + bytes([0] * 8 + [40]) + m.encode(SAMPLES[-1])[29:], "40 joints"),
])
def test_malformed_is_dropped_with_a_reason(data, reason):
    msg, why = m.decode(data)
    assert msg is None and reason in why


def test_random_garbage_never_raises():
    rng = np.random.default_rng(0)
    for n in range(0, 600, 7):
        msg, why = m.decode(rng.bytes(n))
        assert msg is None and why
    # a valid header in front of garbage
    good = m.encode(SAMPLES[-1])
    for cut in range(0, len(good), 13):
        msg, _ = m.decode(good[:cut] + rng.bytes(len(good) - cut))
        assert msg is None or isinstance(msg, m.Message)


def pair(delay=0.0, **kw):
    a, b = in_process_pair(delay, **kw)
    return Link(a, resend_after=0.1), Link(b, resend_after=0.1)


def test_link_stamps_sequence_and_time_and_counts_garbage():
    master, slave = pair(0.02)
    master.send(0.0, m.StreamCommand(tick=0))
    master.transport.send(0.0, b"\x00garbage")
    master.send(0.01, m.StreamCommand(tick=1))
    got = slave.receive(0.05)
    assert [(x.seq, x.t_sent, x.tick) for x in got] == [(0, 0.0, 0), (1, 0.01, 1)]
    assert slave.stats.malformed == 1 and slave.stats.received == 2 and slave.last_valid == 0.05


def test_stale_and_reordered_messages_are_dropped():
    master, slave = pair()
    first = m.encode(m.StreamCommand(seq=2, tick=2))
    new = m.encode(m.StreamCommand(seq=5, tick=5))
    old = m.encode(m.StreamCommand(seq=4, tick=4))
    for data in (first, new, old, new):  # old arrives after new; new twice
        master.transport.send(0.0, data)
    got = slave.receive(0.0)
    assert [x.tick for x in got] == [2, 5]
    # 3 and 4 skipped (before the first message nothing counts: the sender may have started first)
    assert slave.stats.stale == 2 and slave.stats.lost == 2


def test_must_arrive_is_resent_until_acknowledged_and_acted_on_once():
    master, slave = pair(0.05, loss=0.0)
    mid = master.send_reliable(0.0, m.PhaseChange(phase="HOLD"))
    assert master.unacknowledged == (mid,)
    # the first copy is lost: block the slave's reception once
    slave.blocked = lambda t: t <= 0.06
    assert slave.receive(0.06) == [] and slave.stats.blocked == 1
    slave.blocked = None
    master.service(0.05)  # not yet due
    assert master.stats.resent == 0
    master.service(0.1)
    got = slave.receive(0.2)
    assert [type(x) for x in got] == [m.PhaseChange] and got[0].msg_id == mid
    master.service(0.2)  # re-sent again before the ack is back: a duplicate for the slave
    assert slave.receive(0.3) == [] and slave.stats.duplicates == 1
    master.receive(0.4)
    assert master.unacknowledged == ()


def test_lossy_link_still_delivers_every_must_arrive_message():
    master, slave = pair(0.03, loss=0.5, seed=3)
    ids = [master.send_reliable(0.0, m.Resume()) for _ in range(5)]
    seen = []
    for k in range(200):
        t = k * 0.01
        master.service(t)
        seen += [x.msg_id for x in slave.receive(t)]
        master.receive(t)
    assert sorted(seen) == ids and master.unacknowledged == ()
    assert master.stats.resent > 0 and slave.stats.lost > 0


def test_a_restarted_peer_is_a_new_session_not_a_stale_stream():
    master, slave = pair()
    for k in range(5):
        master.send(k * 0.01, m.StreamCommand(tick=k))
    assert len(slave.receive(0.05)) == 5
    mid = master.send_reliable(0.05, m.Resume())
    assert [x.msg_id for x in slave.receive(0.06)] == [mid]
    # the master process restarts: a new link, seq and msg_id from 0 again
    restarted = Link(master.transport, resend_after=0.1)
    assert restarted.session != master.session
    restarted.send(0.1, m.StreamCommand(tick=0))
    restarted.send_reliable(0.1, m.Resume())
    got = slave.receive(0.1)
    assert [type(x) for x in got] == [m.StreamCommand, m.Resume]
    assert slave.stats.sessions == 1 and slave.stats.stale == 0 and slave.stats.duplicates == 0
    assert got[0].session == restarted.session
