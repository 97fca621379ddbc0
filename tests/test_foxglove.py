"""``--foxglove``: the live Foxglove WebSocket listens on 127.0.0.1 only, and a client receives the
run's state as JSON."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("foxglove", reason="the foxglove extra (foxglove-sdk) is missing")

from qpctrl.io.foxglove_live import FoxgloveStream  # noqa: E402


def _listening(port: int) -> list[str]:
    """Local addresses (hex, /proc/net/tcp{,6}) in LISTEN state on ``port``."""
    out = []
    for name in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            rows = open(name).read().splitlines()[1:]
        except OSError:
            continue
        for row in rows:
            local, state = row.split()[1], row.split()[3]
            if state == "0A" and int(local.rsplit(":", 1)[1], 16) == port:
                out.append(local.rsplit(":", 1)[0])
    return out


def test_the_stream_listens_on_loopback_and_sends_the_state() -> None:
    websockets = pytest.importorskip("websockets.sync.client", reason="no websocket client to test with")
    stream = FoxgloveStream(port=0, joint_names=("r_S1", "l_S1"))
    try:
        assert stream.url == f"ws://127.0.0.1:{stream.port}"
        assert _listening(stream.port) == ["0100007F"]  # 127.0.0.1, nothing else
        with websockets.connect(stream.url, subprotocols=["foxglove.sdk.v1"], open_timeout=10) as ws:
            ads = []
            stream.publish(1.25, "PREVIEW", [0.14, 0.098], [0.14, 0.098], 50.01, [0.1, 0.2], [0.1, 0.2],
                           [0.3, float("nan")])
            for _ in range(10):
                msg = json.loads(ws.recv(timeout=10))
                if msg.get("op") == "advertise":
                    ads += [c["topic"] for c in msg["channels"]]
                if {"/qpctrl/state", "/qpctrl/joints"} <= set(ads):
                    break
            assert {"/qpctrl/state", "/qpctrl/joints"} <= set(ads), ads
    finally:
        stream.close()
