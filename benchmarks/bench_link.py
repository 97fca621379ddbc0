"""The Zenoh link on loopback: round trip at 100 Hz and 1 kHz, and the slave loop's period jitter.

Run with ``python benchmarks/bench_link.py [--seconds S] [--out DIR]``. Results go to
``DIR/bench_link.json`` (default ``out/``, not a tracked file).

- Round trip: an echo peer runs in a second process (``--echo ENDPOINT``), listening on a free
  127.0.0.1 port; this process connects and publishes one encoded
  :class:`~qpctrl.teleop.messages.StreamCommand` (the master's per-tick message, 147 bytes; 211 sealed) per
  period; the echo publishes the same bytes back. The round trip is measured on the monotonic
  clock from just before ``put`` to the arrival callback, so it contains both Zenoh stacks, the
  loopback TCP link and the two processes' scheduling, but no station tick.
- Slave loop: the real-time slave station (``qpctrl slave``'s loop: controller, MuJoCo, safety
  monitor, report) runs for S seconds holding the grasped object with no master; the period of
  every tick on the wall clock gives its jitter.
"""

from __future__ import annotations

import argparse
import json
import platform
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from qpctrl.teleop import messages  # noqa: E402
from qpctrl.teleop.link import zenoh_config  # noqa: E402


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def echo(endpoint: str) -> None:
    """The echo peer: every sample on bench/ping goes back on bench/pong, until stdin closes."""
    import zenoh

    session = zenoh.open(zenoh_config(listen=endpoint))
    pub = session.declare_publisher("bench/pong", express=True)
    sub = session.declare_subscriber("bench/ping", lambda s: pub.put(s.payload.to_bytes()))
    print("ready", flush=True)
    sys.stdin.read()
    sub.undeclare()
    session.close()


def round_trip(endpoint: str, rate: float, seconds: float) -> dict[str, float]:
    import zenoh

    session = zenoh.open(zenoh_config(connect=endpoint))
    got: dict[int, float] = {}
    done = threading.Event()
    n = int(rate * seconds)

    def on_pong(sample) -> None:  # noqa: ANN001
        t = time.monotonic()
        seq = int.from_bytes(sample.payload.to_bytes()[4:8], "little")
        got[seq] = t
        if len(got) >= n:
            done.set()

    sub = session.declare_subscriber("bench/pong", on_pong)
    pub = session.declare_publisher("bench/ping", express=True)
    time.sleep(0.5)  # let the routes settle
    payload = bytearray(messages.encode(messages.StreamCommand(kind=messages.CommandKind.COOPERATIVE)))
    sent: dict[int, float] = {}
    period = 1.0 / rate
    t0 = time.monotonic()
    for k in range(n):
        target = t0 + k * period
        now = time.monotonic()
        if target > now:  # sleep, never spin: a spinning sender would hold the GIL that the
            time.sleep(target - now)  # arrival callback needs, and measure itself
        payload[4:8] = k.to_bytes(4, "little")  # the header's seq field
        sent[k] = time.monotonic()
        pub.put(bytes(payload))
    done.wait(2.0)
    sub.undeclare()
    session.close()
    rtt = np.array([got[k] - sent[k] for k in sent if k in got]) * 1e3
    return {"rate_hz": rate, "messages": n, "received": int(rtt.size),
            "loss": 1.0 - rtt.size / n, "median_ms": float(np.median(rtt)),
            "p99_ms": float(np.percentile(rtt, 99)), "max_ms": float(rtt.max())}


def slave_jitter(seconds: float) -> dict[str, float]:
    from qpctrl.teleop.runtime import run_slave
    from qpctrl.teleop.scenario import load_teleop_task

    task = load_teleop_task("singularity_avoidance")
    with tempfile.TemporaryDirectory() as tmp:
        s = run_slave(task, f"tcp/127.0.0.1:{free_port()}", Path(tmp), max_time=seconds)
        with np.load(Path(tmp) / "log.npz") as z:
            period = np.diff(z["wall"]) * 1e3
    dt_ms = task.config.dt * 1e3
    return {"dt_ms": dt_ms, "ticks": s["ticks"], "median_ms": float(np.median(period)),
            "p99_ms": float(np.percentile(period, 99)), "max_ms": float(period.max()),
            "std_ms": float(period.std()),
            "p99_abs_error_ms": float(np.percentile(np.abs(period - dt_ms), 99))}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=5.0, help="length of each measurement [s]")
    p.add_argument("--out", type=Path, default=ROOT / "out", help="folder for bench_link.json")
    p.add_argument("--echo", default=None, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.echo:
        echo(args.echo)
        return
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    peer = subprocess.Popen([sys.executable, __file__, "--echo", endpoint], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    try:
        assert peer.stdout is not None and peer.stdout.readline().strip() == "ready"
        rows = [round_trip(endpoint, rate, args.seconds) for rate in (100.0, 1000.0)]
    finally:
        if peer.stdin is not None:
            peer.stdin.close()
        peer.wait(10)
    jitter = slave_jitter(args.seconds)
    result = {"machine": platform.platform(), "python": platform.python_version(),
              "round_trip": rows, "slave_loop": jitter}
    print(f"{'rate':>8} {'median':>9} {'p99':>9} {'max':>9} {'loss':>6}")
    for r in rows:
        print(f"{r['rate_hz']:>6.0f}Hz {r['median_ms']:>7.3f}ms {r['p99_ms']:>7.3f}ms {r['max_ms']:>7.3f}ms "
              f"{100 * r['loss']:>5.1f}%")
    print(f"slave loop (dt {jitter['dt_ms']:g} ms): period median {jitter['median_ms']:.3f} ms, "
          f"p99 {jitter['p99_ms']:.3f} ms, max {jitter['max_ms']:.3f} ms, std {jitter['std_ms']:.3f} ms")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench_link.json").write_text(json.dumps(result, indent=2))
    print(f"written: {args.out / 'bench_link.json'}")


if __name__ == "__main__":
    main()
