"""Screenshots of a Meshcat page in headless Chromium (for tests, docs and checks by eye).

Chromium renders WebGL in software (SwiftShader) with ``--disable-gpu``. It is driven through the
DevTools protocol on a pipe, waiting in real time until the page reports that the scene is
loaded. (``--screenshot`` with ``--virtual-time-budget`` hangs now and then on a page with an
open web socket, which is what a live Meshcat page has.)
"""

from __future__ import annotations

import base64
import contextlib
import fcntl
import json
import logging
import os
import select
import shutil
import signal
import subprocess
import tempfile
import time
from pathlib import Path

from ..errors import QpctrlError

__all__ = ["BrowserError", "find_chromium", "screenshot", "evaluate", "CHROMIUM_FLAGS", "OFFLINE_FLAGS",
           "READY_MESHCAT"]

_log = logging.getLogger("qpctrl")

CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--no-first-run",
                  "--hide-scrollbars", "--mute-audio")
# No network at all: every host name fails to resolve and every request goes to a dead proxy.
OFFLINE_FLAGS = ("--host-resolver-rules=MAP * ~NOTFOUND", "--proxy-server=127.0.0.1:9",
                 "--proxy-bypass-list=<-loopback>")


class BrowserError(QpctrlError):
    """Chromium is missing, or did not produce a screenshot."""


def find_chromium() -> str | None:
    """Path of a Chromium executable (``$QPCTRL_CHROMIUM``, chromium, chromium-browser), or None."""
    env = os.environ.get("QPCTRL_CHROMIUM")
    if env:
        return env if shutil.which(env) else None
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


# A Meshcat page is ready when the viewer exists and either qpctrl's page says so
# (window.qpctrl_ready: a replay has applied its inline commands, a live page has drawn the
# server's scene), or, for meshcat's own page, the web socket is open and messages have come and
# either paused for 0.5 s or kept coming for 2 s (a live run never pauses: waiting for a pause
# never ended).
READY_MESHCAT = """(() => {
  if (typeof viewer === "undefined") return false;
  if (window.qpctrl_ready === true) return true;
  if (!viewer.connection || viewer.connection.readyState !== 1) return false;
  const n = viewer.num_messages_received || 0, now = performance.now();
  if (n === 0) return false;
  if (window.__qpctrl_t0 === undefined) window.__qpctrl_t0 = now;
  if (window.__qpctrl_n !== n) { window.__qpctrl_n = n; window.__qpctrl_t = now; }
  return now - window.__qpctrl_t > 500 || now - window.__qpctrl_t0 > 2000;
})()"""


def screenshot(url: str, png: str | os.PathLike, size: tuple[int, int] = (1024, 768),
               ready: str = READY_MESHCAT, settle: float = 1.0, timeout: float = 60.0,
               offline: bool = False, before: str | None = None) -> Path:
    """Render ``url`` in headless Chromium and save a PNG.

    Chromium is driven through the DevTools protocol on a pipe (no port is opened): the page is
    loaded, ``ready`` (a JavaScript expression) is polled until true, ``settle`` seconds pass in
    real time, and the screenshot is taken.

    Args:
        url: ``http://127.0.0.1:...`` or ``file://...``.
        png: output file.
        size: viewport (width, height) [px].
        ready: JavaScript expression that is true once the page shows what should be captured;
            the default waits until a Meshcat viewer has applied its commands and received
            no new message for half a second.
        settle: extra wait after ``ready`` [s] (lets an animation play, or the renderer catch up).
        timeout: wall-clock limit [s] (chromium alone can take half a minute to start on a
            loaded machine).
        offline: block all network access (see :data:`OFFLINE_FLAGS`).
        before: JavaScript run once the page is ready, before the settle wait (e.g. seek a
            replay: ``qpctrl_seek(28.0)``).

    Raises:
        BrowserError: no Chromium, or no screenshot within ``timeout``.
    """
    out, _ = _drive(url, Path(png), size, ready, settle, timeout, offline, before, None)
    assert out is not None
    return out


def evaluate(url: str, expression: str, png: str | os.PathLike | None = None,
             size: tuple[int, int] = (1024, 768), ready: str = READY_MESHCAT, settle: float = 1.0,
             timeout: float = 60.0, offline: bool = False, before: str | None = None) -> object:
    """Load ``url`` as :func:`screenshot` does and return the value of the JavaScript
    ``expression`` (JSON-like) after the settle wait, with a screenshot to ``png`` if given, taken
    at the same moment (what the page shows and what it reports agree)."""
    _, value = _drive(url, None if png is None else Path(png), size, ready, settle, timeout, offline,
                      before, expression)
    return value


def _drive(url: str, png: Path | None, size: tuple[int, int], ready: str, settle: float,
           timeout: float, offline: bool, before: str | None,
           read: str | None) -> tuple[Path | None, object]:
    exe = find_chromium()
    if exe is None:
        raise BrowserError("chromium is not installed (Debian: apt-get install chromium; "
                           "or set QPCTRL_CHROMIUM)")
    out = None if png is None else png.resolve()
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
    value: object = None
    deadline = time.monotonic() + timeout
    with tempfile.TemporaryDirectory(prefix="qpctrl-chromium-") as profile:
        to_child_r, to_child_w = os.pipe()
        from_child_r, from_child_w = os.pipe()

        # The DevTools pipe is fd 3 (commands in) and fd 4 (replies out) of the browser: a shell
        # moves our pipe ends there and execs chromium.
        args = [exe, *CHROMIUM_FLAGS, *(OFFLINE_FLAGS if offline else ()),
                f"--user-data-dir={profile}", "--remote-debugging-pipe",
                f"--window-size={size[0]},{size[1]}", "about:blank"]
        # Child ends first moved to fds >= 10, so that they cannot collide with 3 and 4.
        a = fcntl.fcntl(to_child_r, fcntl.F_DUPFD_CLOEXEC, 10)
        b = fcntl.fcntl(from_child_w, fcntl.F_DUPFD_CLOEXEC, 10)
        os.close(to_child_r)
        os.close(from_child_w)
        # bash, not sh: dash cannot redirect fds above 9.
        shell = f'exec "$@" 3<&{a} 4>&{b} {a}<&- {b}>&-'
        bash = shutil.which("bash")
        if bash is None:
            raise BrowserError("bash is needed to hand chromium its DevTools pipe")
        try:
            proc = subprocess.Popen([bash, "-c", shell, "bash", *args],
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                    stdin=subprocess.DEVNULL, pass_fds=(a, b),
                                    start_new_session=True)
        finally:
            os.close(a)
            os.close(b)
        cdp = _Cdp(to_child_w, from_child_r, deadline)
        try:
            target = cdp.call("Target.createTarget", {"url": "about:blank"})["targetId"]
            sid = cdp.call("Target.attachToTarget", {"targetId": target, "flatten": True})[
                "sessionId"]
            cdp.call("Emulation.setDeviceMetricsOverride", {
                "width": size[0], "height": size[1], "deviceScaleFactor": 1, "mobile": False},
                sid)
            cdp.call("Page.navigate", {"url": url}, sid)
            while True:
                value = cdp.call("Runtime.evaluate", {"expression": ready, "returnByValue": True},
                                 sid).get("result", {}).get("value")
                if value is True:
                    break
                if time.monotonic() > deadline - settle:
                    raise BrowserError(f"{url} was not ready ({ready!r}) within {timeout} s")
                time.sleep(0.1)
            if before is not None:
                cdp.call("Runtime.evaluate", {"expression": before}, sid)
            time.sleep(settle)
            if read is not None:
                value = cdp.call("Runtime.evaluate", {"expression": read, "returnByValue": True},
                                 sid).get("result", {}).get("value")
            if out is not None:
                data = cdp.call("Page.captureScreenshot", {"format": "png"}, sid)["data"]
                out.write_bytes(base64.b64decode(data))
            with contextlib.suppress(BrowserError, OSError):
                cdp.send("Browser.close", {})
        finally:
            cdp.close()
            try:
                proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)  # the group of the chromium we started
                proc.wait()
    return out, value


class _Cdp:
    """Minimal DevTools-protocol client on a pipe: NUL-terminated JSON messages."""

    def __init__(self, write_fd: int, read_fd: int, deadline: float) -> None:
        self._w, self._r, self._deadline = write_fd, read_fd, deadline
        self._buf = b""
        self._id = 0

    def send(self, method: str, params: dict, session: str | None = None) -> int:
        self._id += 1
        msg = {"id": self._id, "method": method, "params": params}
        if session:
            msg["sessionId"] = session
        os.write(self._w, json.dumps(msg).encode("utf-8") + b"\0")
        return self._id

    def call(self, method: str, params: dict, session: str | None = None) -> dict:
        want = self.send(method, params, session)
        while True:
            msg = self._read()
            if msg.get("id") == want:
                if "error" in msg:
                    raise BrowserError(f"DevTools {method}: {msg['error']}")
                return msg.get("result", {})

    def _read(self) -> dict:
        while b"\0" not in self._buf:
            left = self._deadline - time.monotonic()
            if left <= 0:
                raise BrowserError("chromium did not answer in time")
            ready, _, _ = select.select([self._r], [], [], left)
            if not ready:
                continue
            chunk = os.read(self._r, 1 << 20)
            if not chunk:
                raise BrowserError("chromium closed the DevTools pipe")
            self._buf += chunk
        raw, self._buf = self._buf.split(b"\0", 1)
        return json.loads(raw)

    def close(self) -> None:
        for fd in (self._w, self._r):
            with contextlib.suppress(OSError):
                os.close(fd)
