"""Replay of a synthetic self-motion sweep, to check the scene independently of the controller.

    python -m qpctrl.viz.demo --out DIR [--fps 25] [--live]

The timeline follows the paper's Sec. VI: COOPERATIVE (the object is carried towards arm 2 until
arm 2's manipulability falls below the threshold; the slave 0.3 s behind), HOLD, PREVIEW (only the
wire-frame ghost moves: arm 2's S3 turns through its null space, ``qdot = n / n_S3 * omega`` with n
from :meth:`DualArm.null_vectors` integrated over time, so the hands stay put), REHEARSAL (the
virtual arm follows the ghost's path), EXECUTION (the slave follows it), COOPERATIVE. Synthetic
kinematics only: no controller, no simulator.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from ..cooperative import nominal_grasp
from ..description import DUAL_SCENE
from ..robot import DualArm

__all__ = ["sweep_log", "main"]

_S3 = 2  # index of S3 within an arm


def _self_motion(robot: DualArm, q0: np.ndarray, rates: np.ndarray, dt: float) -> np.ndarray:
    """Integrate arm 2's self-motion with S3 rate ``rates[k]`` [rad/s]; (len(rates)+1, 14)."""
    path = [q0.copy()]
    q = q0.copy()
    for omega in rates:
        n = robot.null_vectors(q)[1]
        if abs(n[_S3]) < 1e-3:  # S3 takes no part in the self-motion here: stop
            omega = 0.0
        q = q.copy()
        if omega:
            q[7:] += dt * omega * n / n[_S3]
        path.append(q)
    return np.array(path)


def _carry(robot: DualArm, q0: np.ndarray, speeds: np.ndarray, direction: np.ndarray,
           dt: float, stop_below: float) -> np.ndarray:
    """Carry the object along ``direction`` (a unit object twist) at ``speeds[k]`` by resolved
    rates on the stick tips; stop once an arm's w falls below ``stop_below``; (k+1, 14)."""
    sticks = nominal_grasp(robot).sticks
    path = [q0.copy()]
    q = q0.copy()
    for speed in speeds:
        J = robot.jacobians(q, "hand", offset=sticks)
        v = speed * direction
        q = q + dt * np.concatenate([np.linalg.pinv(J[a]) @ v for a in range(2)])
        path.append(q)
        if robot.manipulability(q).min() < stop_below:
            break
    return np.array(path)


def sweep_log(robot: DualArm, dt: float = 0.02, delay: float = 0.3,
              threshold: float = 0.1) -> dict[str, np.ndarray]:
    """A synthetic run: ``t`` (N,), ``phase`` (N,), ``q_virtual``, ``q_slave``, ``q_ghost``
    (N, 14; ghost NaN outside PREVIEW), ``manipulability`` (N, 2) of the slave [m, rad].

    COOPERATIVE: the object is carried towards arm 2 (+y) until arm 2's w drops below the
    threshold; HOLD; PREVIEW: the ghost's S3 (arm 2) scrubs -2.2 rad and back by 0.3 rad through
    the null space; REHEARSAL: the virtual arm follows that path; EXECUTION: the slave follows
    it (``delay`` [s] behind); COOPERATIVE again.
    """
    q0 = np.array(DUAL_SCENE.nominal_q)

    def ramp(duration: float, rate: float) -> np.ndarray:  # smooth rate profile
        k = max(int(round(duration / dt)), 1)
        return rate * np.sin(np.linspace(0.0, np.pi, k)) ** 2

    carry = _carry(robot, q0, np.r_[ramp(2.0, 0.12)[:50], np.full(400, 0.12)],
                   np.array([0.0, 1.0, 0.0, 0.0, 0.0, 0.0]), dt, threshold * 0.97)
    q_stop = carry[-1]
    scrub = np.concatenate([ramp(5.0, -0.88), ramp(2.0, 0.3)])
    ghost = _self_motion(robot, q_stop, scrub, dt)
    rows_v, rows_g, phases = [], [], []

    def emit(phase: str, qv: np.ndarray, qg: np.ndarray | None = None) -> None:
        phases.append(phase)
        rows_v.append(qv)
        rows_g.append(np.full(14, np.nan) if qg is None else qg)

    for _ in range(int(1.0 / dt)):
        emit("COOPERATIVE", q0)
    for q in carry:
        emit("COOPERATIVE", q)
    for _ in range(int(1.5 / dt)):
        emit("HOLD", q_stop)
    for q in ghost:
        emit("PREVIEW", q_stop, q)
    for q in ghost:  # REHEARSAL: the virtual arm along the ghost's path
        emit("REHEARSAL", q)
    for _ in range(len(ghost) + int(delay / dt)):
        emit("EXECUTION", ghost[-1])
    for _ in range(int(2.0 / dt)):
        emit("COOPERATIVE", ghost[-1])
    qv = np.array(rows_v)
    n = len(qv)
    t = dt * np.arange(n)
    phase_arr = np.array(phases)
    # The slave follows the virtual arms through the delay, except that it holds during
    # REHEARSAL and moves along the rehearsed path in EXECUTION.
    lag = int(round(delay / dt))
    qs = np.array([qv[max(i - lag, 0)] for i in range(n)])
    qs[phase_arr == "REHEARSAL"] = q_stop
    for k, i in enumerate(np.flatnonzero(phase_arr == "EXECUTION")):
        qs[i] = ghost[min(max(k - lag, 0), len(ghost) - 1)]
    w = np.array([robot.manipulability(q) for q in qs])
    return {"t": t, "phase": phase_arr, "q_virtual": qv, "q_slave": qs,
            "q_ghost": np.array(rows_g), "manipulability": w}


def main(argv: list[str] | None = None) -> int:
    from .. import load_robot
    from .replay import write_replay

    parser = argparse.ArgumentParser(prog="python -m qpctrl.viz.demo", description=__doc__.split(
        "\n")[0])
    parser.add_argument("--out", type=Path, default=Path("out/viz_demo"), help="output folder")
    parser.add_argument("--fps", type=float, default=25.0, help="replay frame rate")
    parser.add_argument("--robot", default="dual_pa10", help="model name or URDF path")
    parser.add_argument("--screenshot", type=Path, default=None, metavar="PNG",
                        help="also save a headless-Chromium screenshot of the PREVIEW moment")
    parser.add_argument("--live", action="store_true",
                        help="also play it in a live scene (prints the URL, real time)")
    args = parser.parse_args(argv)
    robot = load_robot(args.robot)
    log = sweep_log(robot)
    path = write_replay(args.out / "replay.html", robot, log["t"], log["phase"],
                        log["q_virtual"], log["q_slave"], log["q_ghost"],
                        manipulability=log["manipulability"], fps=args.fps,
                        title="qpctrl: self-motion sweep")
    print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB, {log['t'][-1]:.1f} s)")
    if args.screenshot is not None:
        from .browser import screenshot
        from .scene import Scene

        i = int(np.flatnonzero(log["phase"] == "PREVIEW")[-50])
        with Scene(robot, live=True) as scene:
            scene.update(log["t"][i], "PREVIEW", log["q_virtual"][i], log["q_slave"][i],
                         log["q_ghost"][i], manipulability=log["manipulability"][i])
            scene.flush()
            print(f"wrote {screenshot(str(scene.url), args.screenshot)}")
    if args.live:
        from .scene import Scene

        with Scene(robot, live=True) as scene:
            print(f"live scene: {scene.url}")
            start = time.monotonic()
            for i, ti in enumerate(log["t"]):
                g = log["q_ghost"][i]
                scene.update(ti, log["phase"][i], log["q_virtual"][i], log["q_slave"][i],
                             g if np.all(np.isfinite(g)) else None,
                             manipulability=log["manipulability"][i])
                time.sleep(max(0.0, ti - (time.monotonic() - start)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
