"""A run's log as ``session.mcap``: ROS 2 messages that Foxglove, PlotJuggler and rosbag2 open.

Written next to every ``log.npz`` (:func:`qpctrl.io.telemetry.write_log`) when the ``mcap`` extra
is installed (``pip install 'qpctrl[mcap]'``: the ``mcap`` and ``mcap-ros2-support`` packages;
nothing of ROS is needed). One message per control tick and topic, stamped with the run's time
``t`` [s] from 0 (log time, publish time and ``header.stamp`` alike); a column the log does not
have (a slave station's log has no ghost) is a topic left out. Rows that are not finite (the
ghost outside PREVIEW, a NaN sensor fault) are left out of their topic.

==================================  ==============================  =====================================
topic                               type                            from ``log.npz``
==================================  ==============================  =====================================
``/virtual/joint_states``           ``sensor_msgs/msg/JointState``  ``q_virtual`` [rad], ``joint_names``
``/slave/joint_states``             ``sensor_msgs/msg/JointState``  ``q_slave`` [rad], ``qdot_slave`` [rad/s]
``/ghost/joint_states``             ``sensor_msgs/msg/JointState``  ``q_ghost`` [rad] (PREVIEW rows)
``/slave/wrist/arm1``, ``arm2``     ``geometry_msgs/msg/WrenchStamped``  ``wrench_sensor`` [N, N m]
``/slave/internal_force``           ``geometry_msgs/msg/WrenchStamped``  ``h_r`` in Sigma_a (frame ``object``)
``/slave/internal_force_setpoint``  ``geometry_msgs/msg/WrenchStamped``  ``h_r_des``
``/tf``                             ``tf2_msgs/msg/TFMessage``      ``flange_slave`` (``arm1_flange``,
                                                                    ``arm2_flange``), ``object_slave``
                                                                    (``object``), ``flange_virtual``
                                                                    (``virtual/arm1_flange``, ...), parent
                                                                    ``world`` [m]
``/phase``, ``/phase_slave``        ``std_msgs/msg/String``         ``phase``, ``phase_slave``
``/manipulability/virtual``         ``std_msgs/msg/Float64MultiArray``  ``w_virtual`` [arm 1, arm 2]
``/manipulability/slave``           ``std_msgs/msg/Float64MultiArray``  ``w_slave``
``/manipulability/ghost``           ``std_msgs/msg/Float64MultiArray``  ``w_ghost``
==================================  ==============================  =====================================

The message definitions are written into the file (the ``ros2msg`` schema encoding), so a
reader needs no ROS installation: ``mcap_ros2.reader.read_ros2_messages("session.mcap")``.
"""

from __future__ import annotations

import logging
import os
import struct
from pathlib import Path

import numpy as np

__all__ = ["write_session_mcap", "TOPICS", "MSGDEFS"]

_log = logging.getLogger("qpctrl")

_SEP = "\n" + "=" * 80 + "\n"
_TIME = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec"
_HEADER = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id" + _SEP + _TIME
_VECTOR3 = "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z"
_QUAT = "MSG: geometry_msgs/Quaternion\nfloat64 x\nfloat64 y\nfloat64 z\nfloat64 w"

#: The ROS 2 message definitions written into the file (each with its dependencies).
MSGDEFS: dict[str, str] = {
    "sensor_msgs/msg/JointState": "std_msgs/Header header\nstring[] name\nfloat64[] position\n"
                                  "float64[] velocity\nfloat64[] effort" + _SEP + _HEADER,
    "geometry_msgs/msg/WrenchStamped": "std_msgs/Header header\ngeometry_msgs/Wrench wrench" + _SEP
                                       + "MSG: geometry_msgs/Wrench\ngeometry_msgs/Vector3 force\n"
                                       "geometry_msgs/Vector3 torque" + _SEP + _VECTOR3 + _SEP + _HEADER,
    "tf2_msgs/msg/TFMessage": "geometry_msgs/TransformStamped[] transforms" + _SEP
                              + "MSG: geometry_msgs/TransformStamped\nstd_msgs/Header header\n"
                              "string child_frame_id\ngeometry_msgs/Transform transform" + _SEP
                              + "MSG: geometry_msgs/Transform\ngeometry_msgs/Vector3 translation\n"
                              "geometry_msgs/Quaternion rotation" + _SEP + _VECTOR3 + _SEP + _QUAT
                              + _SEP + _HEADER,
    "std_msgs/msg/String": "string data",
    "std_msgs/msg/Float64MultiArray": "std_msgs/MultiArrayLayout layout\nfloat64[] data" + _SEP
                                      + "MSG: std_msgs/MultiArrayLayout\n"
                                      "std_msgs/MultiArrayDimension[] dim\nuint32 data_offset" + _SEP
                                      + "MSG: std_msgs/MultiArrayDimension\nstring label\nuint32 size\n"
                                      "uint32 stride",
}

#: topic -> message type, in the order they are written.
TOPICS: dict[str, str] = {
    "/virtual/joint_states": "sensor_msgs/msg/JointState",
    "/slave/joint_states": "sensor_msgs/msg/JointState",
    "/ghost/joint_states": "sensor_msgs/msg/JointState",
    "/slave/wrist/arm1": "geometry_msgs/msg/WrenchStamped",
    "/slave/wrist/arm2": "geometry_msgs/msg/WrenchStamped",
    "/slave/internal_force": "geometry_msgs/msg/WrenchStamped",
    "/slave/internal_force_setpoint": "geometry_msgs/msg/WrenchStamped",
    "/tf": "tf2_msgs/msg/TFMessage",
    "/phase": "std_msgs/msg/String",
    "/phase_slave": "std_msgs/msg/String",
    "/manipulability/virtual": "std_msgs/msg/Float64MultiArray",
    "/manipulability/slave": "std_msgs/msg/Float64MultiArray",
    "/manipulability/ghost": "std_msgs/msg/Float64MultiArray",
}


class _Cdr:
    """A little-endian CDR (XCDR1) payload, as ROS 2 serialises a message: every primitive aligned
    to its size from the start of the payload (after the 4-byte encapsulation header)."""

    def __init__(self) -> None:
        self.buf = bytearray(b"\x00\x01\x00\x00")

    def _align(self, k: int) -> None:
        pad = -(len(self.buf) - 4) % k
        if pad:
            self.buf += bytes(pad)

    def u32(self, v: int) -> None:
        self._align(4)
        self.buf += struct.pack("<I", v)

    def stamp(self, ns: int) -> None:
        self._align(4)
        self.buf += struct.pack("<iI", ns // 1_000_000_000, ns % 1_000_000_000)

    def string(self, s: str) -> None:
        b = s.encode("utf-8")
        self.u32(len(b) + 1)
        self.buf += b + b"\x00"

    def f64(self, values: np.ndarray) -> None:  # a fixed run of float64 (a struct's fields)
        self._align(8)
        self.buf += np.ascontiguousarray(values, dtype="<f8").tobytes()

    def f64_seq(self, values: np.ndarray) -> None:
        self.u32(len(values))
        if len(values):
            self.f64(values)

    def header(self, ns: int, frame: str) -> None:
        self.stamp(ns)
        self.string(frame)


def _names_block(names: list[str]) -> bytes:
    """The constant middle of a JointState (empty frame_id, the names), after its stamp."""
    c = _Cdr()
    c.stamp(0)
    c.string("")
    c.u32(len(names))
    for name in names:
        c.string(name)
    return bytes(c.buf[12:])


def _joint_state(ns: int, names: bytes, q: np.ndarray, qd: np.ndarray | None) -> bytes:
    c = _Cdr()
    c.stamp(ns)
    c.buf += names  # offsets stay as computed: the stamp is always 8 bytes
    c.f64_seq(q)
    c.f64_seq(qd if qd is not None else np.zeros(0))
    c.u32(0)  # effort
    return bytes(c.buf)


def _wrench(ns: int, frame: str, h: np.ndarray) -> bytes:
    c = _Cdr()
    c.header(ns, frame)
    c.f64(h[:6])  # force x y z, torque x y z
    return bytes(c.buf)


def _quats(R: np.ndarray) -> np.ndarray:
    """Unit quaternions (k, 4) as (x, y, z, w) of rotation matrices (k, 3, 3), Shepperd's method:
    each row from the largest of the trace and the diagonal (well-conditioned at 180 degrees)."""
    R = np.asarray(R, dtype=float).reshape(-1, 3, 3)
    d0, d1, d2 = R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]
    case = np.argmax(np.stack([d0 + d1 + d2, d0, d1, d2], axis=1), axis=1)
    q = np.zeros((len(R), 4))
    for k, sign in enumerate(((1, 1, 1), (1, -1, -1), (-1, 1, -1), (-1, -1, 1))):
        m = case == k
        if not m.any():
            continue
        Rm = R[m]
        s = 2.0 * np.sqrt(np.maximum(1.0 + sign[0] * d0[m] + sign[1] * d1[m] + sign[2] * d2[m], 1e-300))
        a21, a12 = Rm[:, 2, 1], Rm[:, 1, 2]
        a02, a20 = Rm[:, 0, 2], Rm[:, 2, 0]
        a10, a01 = Rm[:, 1, 0], Rm[:, 0, 1]
        if k == 0:
            cols = ((a21 - a12) / s, (a02 - a20) / s, (a10 - a01) / s, s / 4)
        elif k == 1:
            cols = (s / 4, (a01 + a10) / s, (a02 + a20) / s, (a21 - a12) / s)
        elif k == 2:
            cols = ((a01 + a10) / s, s / 4, (a12 + a21) / s, (a02 - a20) / s)
        else:
            cols = ((a02 + a20) / s, (a12 + a21) / s, s / 4, (a10 - a01) / s)
        q[m] = np.stack(cols, axis=1)
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _tf(ns: int, frames: list[tuple[str, np.ndarray]]) -> bytes:
    """frames: (child, (7,) translation [m] and quaternion x y z w)."""
    c = _Cdr()
    c.u32(len(frames))
    for child, T in frames:
        c.header(ns, "world")
        c.string(child)
        c.f64(T)
    return bytes(c.buf)


def _string(s: str) -> bytes:
    c = _Cdr()
    c.string(s)
    return bytes(c.buf)


def _array(values: np.ndarray) -> bytes:
    c = _Cdr()
    c.u32(1)  # one dimension: the arm
    c.string("arm")
    c.u32(len(values))
    c.u32(len(values))
    c.u32(0)  # data_offset
    c.f64_seq(values)
    return bytes(c.buf)


def write_session_mcap(log: dict[str, np.ndarray], path: str | os.PathLike) -> Path:
    """Write ``log`` (the columns of ``log.npz``) as ``session.mcap`` (see the module's table).

    Args:
        log: a run's log; needs ``t`` (N,) [s]; every other column is optional.
        path: the file to write.

    Returns:
        The path written.

    Raises:
        ImportError: the ``mcap`` extra is not installed (the message names it).
    """
    try:
        from mcap.writer import CompressionType, Writer
    except ImportError as err:
        raise ImportError("session.mcap needs the mcap extra: pip install 'qpctrl[mcap]' "
                          f"(mcap, mcap-ros2-support): {err}") from err
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    t = np.asarray(log["t"], dtype=float).reshape(-1)
    n = len(t)

    def rows(key: str, shape: tuple[int, ...]) -> np.ndarray | None:
        a = log.get(key)
        if a is None or np.shape(a) != (n, *shape):
            return None
        return np.asarray(a) if a.dtype.kind in "US" else np.asarray(a, dtype=float)

    # the joint count: a log of no tick has 1-D empty columns, so the robot's names tell it
    shape = np.shape(log["q_virtual"] if "q_virtual" in log else log.get("q_slave", np.zeros((0, 0))))
    nq = shape[1] if len(shape) == 2 else len(log.get("joint_names", ()))
    names = [str(x) for x in log["joint_names"]] if "joint_names" in log and \
        len(log["joint_names"]) == nq else [f"joint{k + 1}" for k in range(nq)]
    joints = [(topic, q) for topic, q in (("/virtual/joint_states", rows("q_virtual", (nq,))),
                                          ("/slave/joint_states", rows("q_slave", (nq,))),
                                          ("/ghost/joint_states", rows("q_ghost", (nq,))))
              if q is not None]
    qd = rows("qdot_slave", (nq,))
    sensor = rows("wrench_sensor", (2, 6))
    wrenches = [(topic, h) for topic, h in (("/slave/internal_force", rows("h_r", (6,))),
                                            ("/slave/internal_force_setpoint", rows("h_r_des", (6,))))
                if h is not None]
    poses: list[tuple[str, np.ndarray]] = []
    for key, label in (("flange_slave", "arm{}_flange"), ("flange_virtual", "virtual/arm{}_flange")):
        F = rows(key, (2, 4, 4))
        if F is not None:
            poses += [(label.format(a + 1), F[:, a]) for a in range(2)]
    obj = rows("object_slave", (4, 4))
    if obj is not None:
        poses.append(("object", obj))
    frames = []  # (child, (n, 7) translation + quaternion, (n,) finite)
    for child, T in poses:
        ok = np.isfinite(T).all(axis=(1, 2))
        pq = np.zeros((n, 7))
        pq[ok, :3] = T[ok, :3, 3]
        pq[ok, 3:] = _quats(T[ok, :3, :3])
        frames.append((child, pq, ok))
    finite = {id(a): np.isfinite(a.reshape(n, -1)).all(axis=1) for _, a in joints + wrenches}
    names_block = _names_block(names)
    strings = [(f"/{k}", col) for k in ("phase", "phase_slave") if (col := rows(k, ())) is not None]
    ws = [(f"/manipulability/{k.removeprefix('w_')}", col) for k in ("w_virtual", "w_slave", "w_ghost")
          if (col := rows(k, (2,))) is not None]
    with open(out, "wb") as f:
        writer = Writer(f, compression=CompressionType.LZ4)
        writer.start(profile="ros2", library="qpctrl")
        schema = {name: writer.register_schema(name, "ros2msg", text.encode("utf-8"))
                  for name, text in MSGDEFS.items()}
        channel: dict[str, int] = {}  # registered at a topic's first message: no empty topics
        seq = dict.fromkeys(TOPICS, 0)

        def put(topic: str, data: bytes, ns: int) -> None:
            if topic not in channel:
                channel[topic] = writer.register_channel(topic, "cdr", schema[TOPICS[topic]])
            writer.add_message(channel[topic], log_time=ns, data=data, publish_time=ns,
                               sequence=seq[topic])
            seq[topic] += 1

        for i in range(n):
            ns = int(round(t[i] * 1e9))
            for topic, q in joints:
                if finite[id(q)][i]:
                    put(topic, _joint_state(ns, names_block, q[i], qd[i] if qd is not None and
                                            topic == "/slave/joint_states" else None), ns)
            if sensor is not None:
                for a in range(2):
                    if np.all(np.isfinite(sensor[i, a])):
                        put(f"/slave/wrist/arm{a + 1}",
                            _wrench(ns, f"arm{a + 1}_ft_sensor", sensor[i, a]), ns)
            for topic, h in wrenches:
                if finite[id(h)][i]:
                    put(topic, _wrench(ns, "object", h[i]), ns)
            tfs = [(child, pq[i]) for child, pq, ok in frames if ok[i]]
            if tfs:
                put("/tf", _tf(ns, tfs), ns)
            for topic, p in strings:
                put(topic, _string(str(p[i])), ns)
            for topic, w in ws:
                if np.all(np.isfinite(w[i])):
                    put(topic, _array(w[i]), ns)
        writer.finish()
    return out
