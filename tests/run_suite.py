"""The whole test suite (``make test``) in two lanes that run at the same time.

Run from the repository root: ``python tests/run_suite.py [--workers N] [PYTEST ARGS]``.

Why two lanes: a third of the suite's wall time is tests that run in real time (two stations
over Zenoh, an impaired link, live viewers, a browser). They wait on the clock, not on the CPU,
but they fail when a busy CPU makes a 10 ms tick late. So:

* the **real-time lane** (tests marked ``realtime``, see ``tests/conftest.py``) runs them one at
  a time at normal priority;
* the **CPU lane** (everything else) runs at the lowest priority (``nice 19``) on ``--workers``
  pytest-xdist workers and takes the CPU whenever the real-time lane leaves it idle.

Before both, the compiled kernels are built once into Numba's cache (two processes, half each),
so no worker compiles them again. The exit status is 0 only when both lanes pass; each lane's
whole output is kept in ``.pytest-lanes/<lane>.log``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LOGS = ROOT / ".pytest-lanes"

#: Each a short program that compiles (or loads from Numba's cache) one share of the kernels.
WARM = (
    # the tick: kinematics pass, cooperative rows, direct and degraded solves
    "import numpy as np, qpctrl\n"
    "r = qpctrl.load_robot('dual_pa10')\n"
    "qpctrl.Controller(r)\n",
    # the binding tick's collision rows, the geometry and the self-motion map
    "import numpy as np, qpctrl\n"
    "from qpctrl.qp import rows_kernel\n"
    "rows_kernel.warm_up()\n"
    "r = qpctrl.load_robot('dual_pa10')\n"
    "qpctrl.self_motion_map(r, r.nominal_q, 0)\n",
)


def _warm(env: dict[str, str]) -> float:
    t0 = time.monotonic()
    procs = [subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, env=env) for code in WARM]
    for p in procs:
        if p.wait() != 0:  # the lanes will report the real error; say that the warm-up failed
            print(f"run_suite: the kernels' warm-up exited {p.returncode}", flush=True)
    return time.monotonic() - t0


def _pump(name: str, proc: subprocess.Popen[str], log: Path) -> None:
    """Copy a lane's output to the terminal (each line prefixed with the lane) and to its log."""
    assert proc.stdout is not None
    with log.open("w") as f:
        for line in proc.stdout:
            f.write(line)
            f.flush()
            sys.stdout.write(f"[{name}] {line}")
            sys.stdout.flush()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--workers", type=int, default=max(1, min(2, os.cpu_count() or 1)),
                    help="pytest-xdist workers of the CPU lane (default: the cores, at most 2)")
    args, extra = ap.parse_known_args(argv)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]))
    LOGS.mkdir(exist_ok=True)
    t0 = time.monotonic()
    print(f"run_suite: kernels compiled or loaded in {_warm(env):.0f} s", flush=True)
    pytest = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "--durations=20"]
    lanes = {
        "realtime": ([*pytest, "-m", "realtime", *extra], None),
        "cpu": ([*pytest, "-m", "not realtime", "-n", str(args.workers), "--dist", "loadgroup",
                 *extra], lambda: os.nice(19)),
    }
    procs, pumps = {}, []
    for name, (cmd, pre) in lanes.items():
        procs[name] = p = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE,
                                           stderr=subprocess.STDOUT, text=True, bufsize=1,
                                           preexec_fn=pre)
        th = threading.Thread(target=_pump, args=(name, p, LOGS / f"{name}.log"), daemon=True)
        th.start()
        pumps.append(th)
    try:
        codes = {name: p.wait() for name, p in procs.items()}
    except KeyboardInterrupt:
        for p in procs.values():
            p.terminate()
        return 130
    for th in pumps:
        th.join()
    # exit status 5 is "no tests collected": a filter (-k) that matched nothing in one lane
    failed = [name for name, c in codes.items() if c not in (0, 5)]
    print(f"run_suite: {len(procs)} lanes in {time.monotonic() - t0:.0f} s: "
          + ", ".join(f"{name} exit {c}" for name, c in codes.items())
          + (f"; FAILED: {', '.join(failed)} (logs in {LOGS.relative_to(ROOT)}/)" if failed else ""),
          flush=True)
    if all(c == 5 for c in codes.values()):
        return 5
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
