"""A run streamed live to Foxglove over its WebSocket protocol (``qpctrl run --foxglove``).

The ``foxglove`` extra (``pip install 'qpctrl[foxglove]'``, the ``foxglove-sdk`` package) serves
the WebSocket on 127.0.0.1 only; open Foxglove's "Foxglove WebSocket" connection at
``ws://127.0.0.1:8765`` and plot the topics while the run goes on. Messages are JSON (one schemaless
channel per topic), stamped with the run's time [s from 0]:

* ``/qpctrl/state``: ``t`` [s], ``phase``, ``w_virtual`` and ``w_slave`` [arm 1, arm 2] [m, rad],
  ``internal_force`` [N] along x_a;
* ``/qpctrl/joints``: ``virtual``, ``slave`` and (during PREVIEW) ``ghost`` joint angles [rad],
  with ``names``.

The files of the run (``session.mcap``) hold the same and more, as ROS 2 messages.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

__all__ = ["FoxgloveStream"]

_log = logging.getLogger("qpctrl")


class FoxgloveStream:
    """A loopback-only Foxglove WebSocket server that a run publishes its state to.

    Args:
        port: TCP port on 127.0.0.1 (0: a free one, see :attr:`port`).
        joint_names: the robot's joint names, sent with the joint angles.

    Raises:
        ImportError: the ``foxglove`` extra is not installed (the message names it).
    """

    def __init__(self, port: int = 8765, joint_names: tuple[str, ...] = ()) -> None:
        try:
            import foxglove
        except ImportError as err:
            raise ImportError("--foxglove needs the foxglove extra: pip install 'qpctrl[foxglove]' "
                              f"(foxglove-sdk): {err}") from err
        self._fx = foxglove
        self._server: Any = foxglove.start_server(name="qpctrl", host="127.0.0.1", port=int(port))
        self.port = int(self._server.port)
        self.url = f"ws://127.0.0.1:{self.port}"
        self.names = [str(n) for n in joint_names]
        _log.info("foxglove websocket at %s", self.url)

    def publish(self, t: float, phase: str, w_virtual: Any, w_slave: Any | None = None,
                internal_force: float | None = None, q_virtual: Any | None = None,
                q_slave: Any | None = None, q_ghost: Any | None = None) -> None:
        """Send one tick's state (arrays as lists; non-finite values as null)."""
        ns = int(round(float(t) * 1e9))

        def lst(x: Any) -> list | None:
            if x is None:
                return None
            a = np.asarray(x, dtype=float).reshape(-1)
            return [float(v) if np.isfinite(v) else None for v in a]

        f = None if internal_force is None or not np.isfinite(internal_force) else float(internal_force)
        self._fx.log("/qpctrl/state", {"t": float(t), "phase": str(phase), "w_virtual": lst(w_virtual),
                                       "w_slave": lst(w_slave), "internal_force": f}, log_time=ns)
        joints: dict[str, Any] = {"names": self.names, "virtual": lst(q_virtual), "slave": lst(q_slave)}
        if q_ghost is not None and np.all(np.isfinite(q_ghost)):
            joints["ghost"] = lst(q_ghost)
        self._fx.log("/qpctrl/joints", joints, log_time=ns)

    def close(self) -> None:
        """Stop the server (idempotent)."""
        if self._server is not None:
            self._server.stop()
            self._server = None
