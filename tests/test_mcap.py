"""session.mcap: written beside log.npz as ROS 2 messages, read back with the mcap reader
(mcap_ros2's own CDR decoder, not ours) and compared with the log's arrays."""

from __future__ import annotations

from collections import defaultdict

import numpy as np
import pinocchio as pin
import pytest

from qpctrl.io.mcap_writer import TOPICS, write_session_mcap
from qpctrl.io.telemetry import write_log

reader = pytest.importorskip("mcap_ros2.reader", reason="the mcap extra (mcap, mcap-ros2-support) is missing")

N = 40
NAMES = [f"{p}{j}" for p in ("r_", "l_") for j in ("S1", "S2", "S3", "E1", "E2", "W1", "W2")]


def _log() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(7)
    t = np.arange(N) * 0.01
    q_ghost = rng.normal(size=(N, 14))
    q_ghost[:10] = np.nan  # no ghost before PREVIEW
    sensor = rng.normal(scale=20.0, size=(N, 2, 6))
    sensor[5, 1] = np.nan  # a NaN sensor fault on arm 2 for one tick
    flanges = np.tile(np.eye(4), (N, 2, 1, 1))
    obj = np.tile(np.eye(4), (N, 1, 1))
    for i in range(N):
        for a in range(2):
            flanges[i, a, :3, :3] = pin.exp3(rng.normal(size=3))
            flanges[i, a, :3, 3] = rng.normal(size=3)
        obj[i, :3, :3] = pin.exp3(np.array([np.pi, 0.0, 0.0]) if i == 3 else rng.normal(size=3))  # 180 deg
        obj[i, :3, 3] = rng.normal(size=3)
    phase = np.array(["COOPERATIVE"] * 10 + ["PREVIEW"] * (N - 10))
    return {"t": t, "phase": phase, "phase_slave": np.roll(phase, 3), "joint_names": np.array(NAMES),
            "q_virtual": rng.normal(size=(N, 14)), "q_slave": rng.normal(size=(N, 14)),
            "qdot_slave": rng.normal(size=(N, 14)), "q_ghost": q_ghost, "wrench_sensor": sensor,
            "h_r": rng.normal(size=(N, 6)) + [50, 0, 0, 0, 0, 0],
            "h_r_des": np.tile([50.0, 0, 0, 0, 0, 0], (N, 1)),
            "flange_slave": flanges, "flange_virtual": flanges[:, ::-1], "object_slave": obj,
            "w_virtual": rng.uniform(0.05, 0.2, (N, 2)), "w_slave": rng.uniform(0.05, 0.2, (N, 2)),
            "w_ghost": np.where(np.isfinite(q_ghost[:, :2]), 0.12, np.nan)}


def _read(path) -> dict[str, list]:
    out: dict[str, list] = defaultdict(list)
    for m in reader.read_ros2_messages(str(path)):
        out[m.channel.topic].append((m.log_time_ns, m.ros_msg, m.schema.name))
    return out


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    log = _log()
    path = tmp_path_factory.mktemp("mcap") / "log.npz"
    write_log(log, path)
    return log, path, _read(path.with_name("session.mcap"))


def test_every_topic_has_its_ros2_type(session) -> None:
    _, _, msgs = session
    assert set(msgs) == set(TOPICS)
    for topic, rows in msgs.items():
        assert {r[2] for r in rows} == {TOPICS[topic]}, topic


def test_joint_states_match_the_log(session) -> None:
    log, _, msgs = session
    slave = msgs["/slave/joint_states"]
    assert len(slave) == N
    for i, (ns, m, _) in enumerate(slave):
        assert ns == round(log["t"][i] * 1e9)
        assert m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == ns
        assert list(m.name) == NAMES
        np.testing.assert_array_equal(m.position, log["q_slave"][i])
        np.testing.assert_array_equal(m.velocity, log["qdot_slave"][i])
    virtual = msgs["/virtual/joint_states"]
    np.testing.assert_array_equal([m.position for _, m, _ in virtual], log["q_virtual"])
    ghost = msgs["/ghost/joint_states"]
    assert len(ghost) == N - 10  # the NaN rows are left out
    np.testing.assert_array_equal([m.position for _, m, _ in ghost], log["q_ghost"][10:])


def test_wrenches_match_the_log(session) -> None:
    log, _, msgs = session
    arm2 = msgs["/slave/wrist/arm2"]
    assert len(msgs["/slave/wrist/arm1"]) == N and len(arm2) == N - 1  # the NaN reading left out
    kept = [i for i in range(N) if i != 5]
    for i, (_, m, _) in zip(kept, arm2, strict=True):
        w = m.wrench
        np.testing.assert_array_equal([w.force.x, w.force.y, w.force.z, w.torque.x, w.torque.y, w.torque.z],
                                      log["wrench_sensor"][i, 1])
        assert m.header.frame_id == "arm2_ft_sensor"
    hr = [[m.wrench.force.x, m.wrench.force.y, m.wrench.force.z, m.wrench.torque.x, m.wrench.torque.y,
           m.wrench.torque.z] for _, m, _ in msgs["/slave/internal_force"]]
    np.testing.assert_array_equal(hr, log["h_r"])


def test_tf_poses_match_the_log(session) -> None:
    log, _, msgs = session
    tf = msgs["/tf"]
    assert len(tf) == N
    for i, (_, m, _) in enumerate(tf):
        frames = {x.child_frame_id: x for x in m.transforms}
        assert set(frames) == {"arm1_flange", "arm2_flange", "virtual/arm1_flange", "virtual/arm2_flange",
                               "object"}
        for child, T in (("arm1_flange", log["flange_slave"][i, 0]),
                         ("arm2_flange", log["flange_slave"][i, 1]), ("object", log["object_slave"][i])):
            x = frames[child]
            assert x.header.frame_id == "world"
            tr, r = x.transform.translation, x.transform.rotation
            np.testing.assert_allclose([tr.x, tr.y, tr.z], T[:3, 3], atol=0)
            R = pin.Quaternion(r.w, r.x, r.y, r.z).toRotationMatrix()
            np.testing.assert_allclose(R, T[:3, :3], atol=1e-12)


def test_phase_and_manipulability_topics(session) -> None:
    log, _, msgs = session
    assert [m.data for _, m, _ in msgs["/phase"]] == list(log["phase"])
    assert [m.data for _, m, _ in msgs["/phase_slave"]] == list(log["phase_slave"])
    np.testing.assert_array_equal([m.data for _, m, _ in msgs["/manipulability/slave"]], log["w_slave"])
    assert len(msgs["/manipulability/ghost"]) == N - 10


def test_a_log_without_optional_columns_writes_what_it_has(tmp_path) -> None:
    """A slave station's log: no phase, no ghost, no virtual arm."""
    log = {k: v for k, v in _log().items() if k in ("t", "q_slave", "joint_names", "h_r")}
    msgs = _read(write_session_mcap(log, tmp_path / "session.mcap"))
    assert set(msgs) == {"/slave/joint_states", "/slave/internal_force"}
    assert [m.velocity for _, m, _ in msgs["/slave/joint_states"]][0] == []
