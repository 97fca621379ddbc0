"""An impairment relay between the stations (a test tool): an asyncio TCP proxy that delays every
chunk by ``delay`` +/- ``jitter`` and stalls for ``stall`` seconds every ``every`` seconds.

This kernel has no ``netem``; the relay gives a link what TCP sees on a real network: latency,
jitter (kept in order: a chunk never overtakes the one before, as on one TCP stream) and bursts
of loss, which TCP turns into stalls (nothing is delivered during a stall; what was sent waits
and arrives at its end). It carries TLS unchanged (it never reads the bytes).

    python tests/relay.py --listen 127.0.0.1:7448 --upstream 127.0.0.1:7447 \\
        --delay 0.05 --jitter 0.01 --stall 0.3 --every 10 --stats relay.json

Each direction of each connection has its own clock of stalls, started at the connection.
``--stats`` is rewritten every second and at exit (SIGTERM/SIGINT): chunks and bytes each way,
the stalls applied, the delay drawn (min, mean, max).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import random
import signal
import time
from pathlib import Path


class Stats:
    def __init__(self) -> None:
        self.chunks = {"up": 0, "down": 0}
        self.bytes = {"up": 0, "down": 0}
        self.held: set = set()  # (direction, window) of every stall that held a chunk
        self.stall = 0.0
        self.delays: list[float] = []
        self.connections = 0

    def as_dict(self) -> dict:
        d = self.delays
        return {"connections": self.connections, "chunks": self.chunks, "bytes": self.bytes,
                "stalls": len(self.held), "stall_s": self.stall,
                "delay_ms": {"min": min(d) * 1e3, "mean": sum(d) / len(d) * 1e3, "max": max(d) * 1e3}
                if d else None}


class Relay:
    """The relay: ``await serve()``; every connection to ``listen`` is piped to ``upstream``."""

    def __init__(self, listen: tuple[str, int], upstream: tuple[str, int], delay: float = 0.05,
                 jitter: float = 0.0, stall: float = 0.0, every: float = 0.0, seed: int = 0) -> None:
        if delay < 0 or jitter < 0 or jitter > delay or stall < 0 or every < 0 or (stall and not every):
            raise ValueError("need delay >= jitter >= 0, stall >= 0, and every > 0 with a stall")
        self.listen, self.upstream = listen, upstream
        self.delay, self.jitter, self.stall, self.every = delay, jitter, stall, every
        self.rng = random.Random(seed)
        self.stats = Stats()
        self.stats.stall = stall
        self.server: asyncio.base_events.Server | None = None

    async def _pipe(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter, way: str) -> None:
        queue: asyncio.Queue = asyncio.Queue()
        t0 = time.monotonic()
        way_id = (way, id(queue))

        async def deliver() -> None:
            last = 0.0
            while True:
                due, data = await queue.get()
                if data is None:
                    break
                due = max(due, last)  # in order, as one TCP stream
                if self.every:  # a stall holds everything due inside it until it ends
                    n, phase = divmod(due - t0, self.every)
                    if phase >= self.every - self.stall:
                        due = t0 + (n + 1) * self.every
                        self.stats.held.add((way_id, int(n)))
                last = due
                wait = due - time.monotonic()
                if wait > 0:
                    await asyncio.sleep(wait)
                writer.write(data)
                await writer.drain()
            writer.close()

        task = asyncio.create_task(deliver())
        try:
            while True:
                data = await reader.read(65536)
                if not data:
                    break
                d = self.delay + self.rng.uniform(-self.jitter, self.jitter)
                self.stats.delays.append(d)
                self.stats.chunks[way] += 1
                self.stats.bytes[way] += len(data)
                await queue.put((time.monotonic() + d, data))
        except (ConnectionError, OSError):
            pass
        finally:
            await queue.put((0.0, None))
            await task

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.stats.connections += 1
        try:
            up_r, up_w = await asyncio.open_connection(*self.upstream)
        except OSError:
            writer.close()
            return
        await asyncio.gather(self._pipe(reader, up_w, "up"), self._pipe(up_r, writer, "down"),
                             return_exceptions=True)

    async def serve(self) -> None:
        self.server = await asyncio.start_server(self._client, *self.listen)
        async with self.server:
            await self.server.serve_forever()


def _addr(s: str) -> tuple[str, int]:
    host, _, port = s.rpartition(":")
    return host, int(port)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--listen", required=True, type=_addr, help="HOST:PORT the master connects to")
    p.add_argument("--upstream", required=True, type=_addr, help="HOST:PORT of the slave")
    p.add_argument("--delay", type=float, default=0.05, help="one-way delay [s]")
    p.add_argument("--jitter", type=float, default=0.0, help="+/- this much [s]")
    p.add_argument("--stall", type=float, default=0.0, help="stall this long [s] ...")
    p.add_argument("--every", type=float, default=0.0, help="... every this long [s]")
    p.add_argument("--stats", type=Path, default=None, help="write the figures here (JSON)")
    a = p.parse_args(argv)
    relay = Relay(a.listen, a.upstream, a.delay, a.jitter, a.stall, a.every)

    def write() -> None:
        if a.stats is not None:
            a.stats.write_text(json.dumps(relay.stats.as_dict(), indent=2))

    async def run() -> None:
        loop = asyncio.get_running_loop()
        stop = asyncio.Event()
        for s in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(s, stop.set)
        server = asyncio.create_task(relay.serve())

        async def tick() -> None:
            while True:
                await asyncio.sleep(1.0)
                write()

        ticker = asyncio.create_task(tick())
        await stop.wait()
        server.cancel()
        ticker.cancel()

    asyncio.run(run())
    write()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
