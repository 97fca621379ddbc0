"""Screenshots of a Meshcat page in headless Chromium (for tests, docs and checks by eye).

Chromium renders WebGL in software (SwiftShader) with ``--disable-gpu``. The page is given a
virtual-time budget so that the screenshot is taken after the scene commands were applied; a
run that does not finish in ``timeout`` seconds is killed (its own process group) and retried.
"""

from __future__ import annotations

import logging
import os
import shutil
import signal
import subprocess
import tempfile
from pathlib import Path

from ..errors import QpctrlError

__all__ = ["BrowserError", "find_chromium", "screenshot", "CHROMIUM_FLAGS", "OFFLINE_FLAGS"]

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


def screenshot(url: str, png: str | os.PathLike, size: tuple[int, int] = (1024, 768),
               budget_ms: int = 2500, timeout: float = 12.0, attempts: int = 3,
               offline: bool = False) -> Path:
    """Render ``url`` in headless Chromium and save a PNG.

    Args:
        url: ``http://127.0.0.1:...`` or ``file://...``.
        png: output file.
        size: window (width, height) [px].
        budget_ms: virtual time the page runs before the screenshot [ms].
        timeout: wall-clock limit of one attempt [s].
        attempts: tries before giving up.
        offline: block all network access (see :data:`OFFLINE_FLAGS`).

    Raises:
        BrowserError: no Chromium, or no screenshot after ``attempts`` tries.
    """
    exe = find_chromium()
    if exe is None:
        raise BrowserError("chromium is not installed (Debian: apt-get install chromium; "
                           "or set QPCTRL_CHROMIUM)")
    out = Path(png).resolve()
    out.parent.mkdir(parents=True, exist_ok=True)
    last = ""
    for attempt in range(attempts):
        if out.exists():
            out.unlink()
        with tempfile.TemporaryDirectory(prefix="qpctrl-chromium-") as profile:
            args = [exe, *CHROMIUM_FLAGS, *(OFFLINE_FLAGS if offline else ()),
                    f"--user-data-dir={profile}", f"--screenshot={out}",
                    f"--window-size={size[0]},{size[1]}", f"--virtual-time-budget={budget_ms}",
                    url]
            proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                    stdin=subprocess.DEVNULL, start_new_session=True)
            try:
                _, err = proc.communicate(timeout=timeout)
                last = err.decode("utf-8", "replace")[-1500:]
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)  # the group of the chromium we started
                proc.communicate()
                last = f"timed out after {timeout} s"
        if out.exists() and out.stat().st_size > 0:
            return out
        _log.warning("chromium attempt %d for %s failed: %s", attempt + 1, url, last)
    raise BrowserError(f"chromium made no screenshot of {url}: {last}")
