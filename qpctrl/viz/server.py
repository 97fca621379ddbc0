"""A Meshcat server that listens on 127.0.0.1 only.

meshcat-python 0.3.2's ``ZMQWebSocketBridge`` binds its ZeroMQ socket to 127.0.0.1 but starts its
web server with ``app.listen(port)`` and no address, which listens on every interface: anyone on
the network could watch (and, through the web socket, talk to) the viewer. :class:`LoopbackBridge`
keeps meshcat's bridge unchanged except for where it listens:

* the web (HTTP + web socket) server binds ``127.0.0.1`` through ``tornado.netutil.bind_sockets``,
  on a free port chosen by the kernel (no port scanning, no race with other servers);
* the ZeroMQ socket binds ``tcp://127.0.0.1:*`` (a free port, read back from ``LAST_ENDPOINT``).

:class:`MeshcatServer` runs the bridge in a child process (``python -m qpctrl.viz.server``), reads
the URLs it prints, and stops it on :meth:`MeshcatServer.close`, on garbage collection, or at exit.
"""

from __future__ import annotations

import atexit
import logging
import os
import subprocess
import sys
import threading
import weakref
from dataclasses import dataclass

from ..errors import QpctrlError

__all__ = ["HOST", "MeshcatServer", "ServerError", "main"]  # and LoopbackBridge (lazy)

HOST = "127.0.0.1"
_log = logging.getLogger("qpctrl")


class ServerError(QpctrlError):
    """The Meshcat server process could not be started."""


def _bridge_class() -> type:
    """Build :class:`LoopbackBridge` lazily (tornado and zmq are imported only when serving)."""
    import tornado.httpserver
    import tornado.netutil
    import tornado.web
    import zmq
    from meshcat.servers import zmqserver
    from meshcat.servers.zmqserver import ZMQWebSocketBridge

    class _LoopbackApplication(tornado.web.Application):
        """A tornado application whose ``listen`` binds 127.0.0.1, whatever it is asked."""

        bound: list[tuple[str, int]] = []

        def listen(self, port: int, address: str = "", **kwargs):  # type: ignore[override]
            sockets = tornado.netutil.bind_sockets(port, address=HOST)
            server = tornado.httpserver.HTTPServer(self, **kwargs)
            server.add_sockets(sockets)
            self.bound = [s.getsockname()[:2] for s in sockets]
            return server

    class LoopbackBridge(ZMQWebSocketBridge):
        """meshcat's ZMQ <-> web-socket bridge, listening on 127.0.0.1 only (free ports)."""

        def __init__(self) -> None:
            super().__init__(zmq_url=f"tcp://{HOST}:*", host=HOST, port=0)
            self.bound = list(self.app.bound)
            self.fileserver_port = int(self.bound[0][1])
            self.web_url = f"http://{HOST}:{self.fileserver_port}/static/"

        def make_app(self):  # meshcat's two routes, on the loopback application, and qpctrl's page
            bridge = self

            class Page(tornado.web.RequestHandler):
                def get(self) -> None:
                    from .page import live_page

                    self.set_header("Content-Type", "text/html; charset=utf-8")
                    self.set_header("Cache-Control", "no-store")
                    self.write(live_page())

            class Snapshot(tornado.web.RequestHandler):
                def get(self) -> None:  # the scene tree now, as u32-length-prefixed commands
                    self.set_header("Content-Type", "application/octet-stream")
                    self.set_header("Cache-Control", "no-store")
                    self.write(bridge.snapshot())

            return _LoopbackApplication([
                (r"/static/", Page),
                (r"/static/qpctrl\.html", Page),
                (r"/qpctrl/scene", Snapshot),
                (r"/static/(.*)", zmqserver.StaticFileHandlerNoCache,
                 {"path": zmqserver.VIEWER_ROOT, "default_filename": zmqserver.VIEWER_HTML}),
                (r"/", zmqserver.WebSocketHandler, {"bridge": self}),
            ])

        def snapshot(self) -> bytes:
            """Every node's object, properties (the last of each key) and transform, in tree
            order, each command as a little-endian u32 length and its msgpack bytes."""
            import struct

            import umsgpack
            from meshcat.servers.tree import walk

            out = bytearray()
            for node in walk(self.tree):
                props: dict[str, bytes] = {}
                for p in node.properties:
                    props[str(umsgpack.unpackb(p).get("property"))] = p
                for data in ([node.object] if node.object is not None else []) + list(props.values()) \
                        + ([node.transform] if node.transform is not None else []):
                    out += struct.pack("<I", len(data)) + data
            return bytes(out)

        def handle_zmq(self, frames):  # noqa: ANN001, ANN202
            super().handle_zmq(frames)
            # meshcat appends every set_property to its tree: keep the last of each key, so that
            # a long live run does not grow the tree (and what a new page is sent) without end
            if len(frames) == 3 and frames[0] == b"set_property":
                import umsgpack
                from meshcat.servers.tree import find_node

                path = [p for p in frames[1].decode("utf-8").split("/") if p]
                node = find_node(self.tree, path)
                if len(node.properties) > 4:
                    last: dict[str, bytes] = {}
                    for p in node.properties:
                        last[str(umsgpack.unpackb(p).get("property"))] = p
                    node.properties = list(last.values())

        def setup_zmq(self, url: str):
            socket, stream, _ = super().setup_zmq(url)
            endpoint = socket.getsockopt(zmq.LAST_ENDPOINT).decode("utf-8")
            return socket, stream, endpoint

    return LoopbackBridge


def __getattr__(name: str):  # LoopbackBridge on first access
    if name == "LoopbackBridge":
        return _bridge_class()
    raise AttributeError(name)


def main() -> None:
    """Serve: print ``zmq_url=``, ``web_url=`` and ``bound=host:port`` lines, then run forever."""
    bridge = _bridge_class()()
    print(f"zmq_url={bridge.zmq_url}", flush=True)
    print(f"web_url={bridge.web_url}", flush=True)
    print("bound=" + ",".join(f"{h}:{p}" for h, p in bridge.bound), flush=True)
    try:
        bridge.run()
    except KeyboardInterrupt:
        pass


@dataclass(frozen=True)
class _Urls:
    zmq_url: str
    web_url: str
    bound: tuple[tuple[str, int], ...]


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=3.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=3.0)
    for stream in (proc.stdout, proc.stderr):
        if stream is not None:
            stream.close()


class MeshcatServer:
    """A loopback-only Meshcat server in a child process.

    Attributes:
        zmq_url: where a ``meshcat.Visualizer(zmq_url=...)`` connects (``tcp://127.0.0.1:<port>``).
        web_url: the viewer page (``http://127.0.0.1:<port>/static/``).
        bound: the web server's bound socket addresses, ``((host, port), ...)``.
        pid: the child's process id.

    Args:
        timeout: seconds to wait for the child to report its URLs.

    Raises:
        ServerError: the child exited or did not report in time (its stderr is in the message).
    """

    def __init__(self, timeout: float = 20.0) -> None:
        env = dict(os.environ)
        root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
        self._proc = subprocess.Popen(
            [sys.executable, "-u", "-m", "qpctrl.viz.server"], stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, env=env, start_new_session=True)
        self._finalizer = weakref.finalize(self, _stop, self._proc)
        atexit.register(self._finalizer)
        urls = self._read_urls(timeout)
        self.zmq_url, self.web_url, self.bound = urls.zmq_url, urls.web_url, urls.bound
        self.pid = self._proc.pid
        # Drain the child's output so it can never block on a full pipe.
        for stream in (self._proc.stdout, self._proc.stderr):
            threading.Thread(target=_drain, args=(stream,), daemon=True).start()
        _log.info("meshcat server pid %d at %s", self.pid, self.web_url)

    def _read_urls(self, timeout: float) -> _Urls:
        values: dict[str, str] = {}

        def read() -> None:
            assert self._proc.stdout is not None
            for raw in self._proc.stdout:
                key, _, value = raw.decode("utf-8", "replace").strip().partition("=")
                values[key] = value
                if key == "bound":
                    return

        reader = threading.Thread(target=read, daemon=True)
        reader.start()
        reader.join(timeout)
        if "bound" not in values:
            exited = self._proc.poll() is not None
            err = b""
            if exited and self._proc.stderr is not None:
                err = self._proc.stderr.read()
            self._finalizer()
            if not exited:
                raise ServerError(f"the meshcat server did not report its URLs in {timeout} s")
            raise ServerError("the meshcat server did not start "
                              f"(exit code {self._proc.returncode}): "
                              f"{err.decode('utf-8', 'replace').strip()[-2000:]}")
        bound = tuple((h, int(p)) for h, _, p in
                      (item.rpartition(":") for item in values["bound"].split(",")))
        return _Urls(values["zmq_url"], values["web_url"], bound)

    @property
    def running(self) -> bool:
        """True while the child process is alive."""
        return self._proc.poll() is None

    def close(self) -> None:
        """Stop the child process (idempotent)."""
        self._finalizer()

    def __enter__(self) -> MeshcatServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _drain(stream) -> None:
    try:
        for _ in stream:
            pass
    except (OSError, ValueError):
        pass


if __name__ == "__main__":
    main()
