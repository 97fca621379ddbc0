"""The attacks of issue 20 against a slave station with its admission (in one process, the real
seals, the real simulator): each is refused, counted by reason, and the object is kept.

One session (module-scoped): a master binds the slave with its Hello and carries the object in
+y; during the carry a rogue publisher (no seal, and one sealed by a key of its own), a second
master, a replay of the session's own messages, and the owner's link sending absurd values
(1e300 twist, rates and setpoint; a 250 N setpoint; a path on a joint the robot refuses) all
reach the slave's link. Then the master dies and a third peer sends Acks. Separately, the whole
recorded session is replayed to a fresh slave. The two-process attacks (no certificate, a
second master process) are in tests/test_two_stations.py.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

pytest.importorskip("cryptography")

from qpctrl.robot import load_robot  # noqa: E402
from qpctrl.sim.slave import MujocoSlave  # noqa: E402
from qpctrl.teleop import messages as m  # noqa: E402
from qpctrl.teleop.admission import Gatekeeper  # noqa: E402
from qpctrl.teleop.devices.scripted import ScriptedMaster  # noqa: E402
from qpctrl.teleop.link import Link, in_process_pair  # noqa: E402
from qpctrl.teleop.master_station import MasterStation  # noqa: E402
from qpctrl.teleop.scenario import load_teleop_task  # noqa: E402
from qpctrl.teleop.security import Sealer  # noqa: E402
from qpctrl.teleop.slave_station import SlaveStation  # noqa: E402

CARRY = """
[task]
name = "carry"
[control]
dt = 0.01
[grasp]
squeeze_time = 1.0
settle_time = 0.5
after_release = 0.5
[link]
delay = 0.0
[teleop]
duration = 4.0
[[master]]
t = 0.0
until = 4.0
object_twist = [0.0, 0.01, 0.0, 0.0, 0.0, 0.0]
"""

ATTACK = (3.0, 4.5)   # [s] the attacks during the carry
MASTER_DIES = 5.5     # [s] the master stops; Acks from a third peer follow
END = 6.5


class Tap:
    """The slave's transport end: what the master sent, plus whatever a test injects."""

    def __init__(self, end) -> None:  # noqa: ANN001
        self.end, self.injected = end, []

    def send(self, t, data):  # noqa: ANN001, ANN201
        self.end.send(t, data)

    def receive(self, t):  # noqa: ANN001, ANN201
        out = self.end.receive(t) + self.injected
        self.injected = []
        return out

    def close(self) -> None:
        pass


class Recorder:
    """The master's transport end, recording every payload it sends, per tick."""

    def __init__(self, end) -> None:  # noqa: ANN001
        self.end, self.sent = end, []

    def send(self, t, data):  # noqa: ANN001, ANN201
        self.sent.append((t, data))
        self.end.send(t, data)

    def receive(self, t):  # noqa: ANN001, ANN201
        return self.end.receive(t)

    def close(self) -> None:
        pass


def make_slave(robot, task, tap):  # noqa: ANN001, ANN201
    cfg = task.config
    link = Link(tap, cfg.resend_after, gate=Gatekeeper())
    sim = MujocoSlave(task.initial_q, model=task.model, timestep=cfg.physics_dt,
                      object_mass=cfg.object_mass)
    return SlaveStation(robot, sim, cfg, link, (), cfg.sensors), sim


@pytest.fixture(scope="module")
def attacked(tmp_path_factory):
    path = tmp_path_factory.mktemp("attacks") / "carry.toml"
    path.write_text(CARRY)
    task = load_teleop_task(path)
    cfg = task.config
    robot = load_robot(task.model)
    end_m, end_s = in_process_pair(0.0, 0.0, 0.0)
    rec, tap = Recorder(end_m), Tap(end_s)
    mlink = Link(rec, cfg.resend_after, sealer=Sealer())
    master = MasterStation(robot, ScriptedMaster(list(task.master)), cfg, task.initial_q, mlink)
    slave, sim = make_slave(robot, task, tap)
    # the second master: its own link (another session, its own key) on the same wire
    end2_m, _ = in_process_pair(0.0, 0.0, 0.0)
    link2 = Link(end2_m, cfg.resend_after, sealer=Sealer())
    rogue_key = Sealer()
    rogue_session = 0x5EED
    dt = cfg.dt
    slave.step(0.0)
    mlink.receive(0.0)  # the slave's first report: its challenge; the link sends the Hello
    assert isinstance(m.decode(rec.sent[-1][1][:-64])[0], m.Hello)
    y0 = sim.object_pose()[1, 3]
    replay_from = len(rec.sent)
    force, y, hold = [], [], []
    owner_before = None
    k = 1
    while k * dt <= END + 1e-9:
        t = k * dt
        if t < MASTER_DIES:
            master.step(t)
        if ATTACK[0] <= t < ATTACK[1]:
            up = m.StreamCommand(kind=m.CommandKind.COOPERATIVE, tick=k, twist=(0, 0, 0.05, 0, 0, 0),
                                 session=rogue_session, seq=k)
            tap.injected.append(m.encode(up))  # a rogue publisher: no seal
            tap.injected.append(rogue_key.seal(slave.link.gate.challenge, m.encode(up)))  # its own key
            tap.injected.append(m.encode(m.EndSession(seq=k, msg_id=k, session=rogue_session)))
            # the second master asks for the slave, and commands it
            link2.peer_challenge = slave.link.gate.challenge
            link2.send(t, m.Hello(credential=link2.sealer.credential))
            link2.send(t, replace(up, session=0))
            tap.injected.extend(x.payload for x in end2_m.out.receive(t))
            # the session's own messages of a second ago, again
            old = replay_from + (2 * k) % 50
            tap.injected.extend(d for _, d in rec.sent[old:old + 2])
            if abs(t - 3.5) < dt / 2:  # the owner's link sends absurd values (a broken master)
                owner_before = slave.link.gate.owner
                for bad in (m.StreamCommand(kind=m.CommandKind.COOPERATIVE, tick=k, twist=(1e300,) * 6),
                            m.StreamCommand(kind=m.CommandKind.RATES, tick=k, rates=(1e300, -1e300)),
                            m.StreamCommand(kind=m.CommandKind.HOLD, tick=k,
                                            internal_force=(1e300, 0, 0, 0, 0, 0)),
                            m.StreamCommand(kind=m.CommandKind.HOLD, tick=k,
                                            internal_force=(250.0, 0, 0, 0, 0, 0))):
                    mlink.send(t, bad)
                mlink.send_reliable(t, m.ExecutePath(times=(0.0, 1.0), joints=((0.0, 0.0), (0.1, 0.1)),
                                                     redundant_joints=(3, 3)))  # E1: refused
        if t >= MASTER_DIES:  # a third peer's acks, unsealed and sealed by its own key
            ack = m.encode(m.Ack(seq=k, msg_id=1, session=rogue_session))
            tap.injected += [ack, rogue_key.seal(slave.link.gate.challenge, ack)]
        slave.step(t)
        force.append(slave.log[-1].h_r_true[0])
        y.append(sim.object_pose()[1, 3])
        hold.append(slave.hold.name)
        k += 1
    return dict(slave=slave, master=master, t=np.arange(1, k) * dt, force=np.array(force),
                y=np.array(y) - y0, hold=np.array(hold), owner_before=owner_before, robot=robot,
                task=task, recorded=rec.sent, link2=link2)


def window(r, lo, hi):  # noqa: ANN001, ANN201
    return (r["t"] >= lo) & (r["t"] < hi)


def test_rogue_publishers_and_a_second_master_are_refused_and_counted(attacked):
    r = attacked
    refused = r["slave"].link.gate.refused
    n = int(round((ATTACK[1] - ATTACK[0]) / 0.01))
    # every injected message of the attack window is counted under its reason
    assert refused["not the owner"] >= 4 * n - 5  # rogue x3 (its session) + the second master's command
    assert refused["slave taken"] >= n - 2        # the second master's Hellos
    assert refused["replayed"] >= n               # the session's own old messages
    assert r["slave"].link.gate.binds == 1 and r["owner_before"] == r["master"].link.session
    # the second master hears that the slave is someone else's
    assert r["slave"].link.gate.owner in (0, r["master"].link.session)


def test_the_object_is_kept_and_carried_only_by_its_owner(attacked):
    r = attacked
    during = window(r, ATTACK[0], ATTACK[1])
    assert np.all(np.abs(r["force"][during] - 50.0) <= 10.0), r["force"][during].min()
    # the rogue's +z never reached the robot; the owner's +y carry went on (1 cm/s)
    z = attacked["slave"].log.column("object_slave")
    dz = np.ptp(np.array([T[2, 3] for T in np.asarray(z)[1:][during]]))
    assert dz < 2e-3
    dy = r["y"][during][-1] - r["y"][during][0]
    assert 0.5 * 0.01 * (ATTACK[1] - ATTACK[0]) < dy < 1.5 * 0.01 * (ATTACK[1] - ATTACK[0])
    # the rogue's EndSession did not end the session, nor did a second master's
    assert not r["slave"].ended


def test_absurd_values_are_refused_without_a_squeeze(attacked):
    r = attacked
    vals = r["slave"].refused
    assert vals.get("StreamCommand: object twist") == 1
    assert vals.get("StreamCommand: redundant-axis rate") == 1
    assert vals.get("StreamCommand: internal-force setpoint") == 2
    assert vals.get("ExecutePath: path refused") == 1
    assert r["slave"].follow is None and tuple(r["slave"].ctrl.joint_index) == (2, 2)
    after = window(r, 3.5, MASTER_DIES)
    f = r["force"][after]
    assert np.all(np.abs(f - 50.0) <= 10.0), (f.min(), f.max())
    assert np.all(np.array(r["slave"].log.column("h_r_des"))[:, 0] <= 50.0 + 1e-9)  # never applied


def test_a_third_peers_acks_do_not_keep_the_watchdog_quiet(attacked):
    r = attacked
    assert r["slave"].link.gate.refused["not a master message"] >= 2 * int((END - MASTER_DIES) / 0.01) - 2
    late = r["t"] >= MASTER_DIES
    k = int(np.flatnonzero(r["hold"][late] == "LINK")[0])
    # SAFE_HOLD within the 0.2 s timeout (plus a tick) of the master's last message
    assert k * 0.01 <= r["task"].config.timeout + 0.02
    assert np.all(np.abs(r["force"][late] - 50.0) <= 10.0)
    assert r["slave"].link.gate.owner == 0  # released: a new master may take over


def test_a_recorded_session_replayed_to_a_fresh_slave_is_refused(attacked):
    r = attacked
    task = r["task"]
    end_m, end_s = in_process_pair(0.0, 0.0, 0.0)
    tap = Tap(end_s)
    slave, sim = make_slave(r["robot"], task, tap)
    T0 = sim.object_pose().copy()
    by_tick: dict[int, list[bytes]] = {}
    for t, data in r["recorded"]:
        by_tick.setdefault(int(round(t / 0.01)), []).append(data)
    for k in range(0, 300):  # 3 s: the grasp and the start of the carry, all of it refused
        tap.injected = by_tick.get(k, [])
        slave.step(k * 0.01)
    gate = slave.link.gate
    assert gate.binds == 0 and not slave.started
    assert sum(gate.refused.values()) == sum(len(v) for kk, v in by_tick.items() if kk < 300)
    assert set(gate.refused) <= {"unsealed", "no session"}
    # nothing moved, and the slave did not squeeze on its own (no hold raised while waiting)
    assert np.linalg.norm(sim.object_pose()[:3, 3] - T0[:3, 3]) < 1e-3  # (the fixture settles 0.4 mm)
    assert np.nanmax(np.abs(np.array(slave.log.column("h_r_true"))[:, 0])) < 1.0
    assert set(slave.log.column("safe_hold")) == {"NONE"}
