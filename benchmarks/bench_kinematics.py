"""The compiled kinematics pass (qpctrl._kinematics) against Pinocchio's: deviation and time.

Run with ``python benchmarks/bench_kinematics.py [--samples N] [--json PATH]``. For every shipped
robot (the ones whose models are installed), at N random configurations inside the limits, the
largest deviation of the compiled pass from Pinocchio's (``computeJointJacobians`` +
``updateFramePlacements`` + ``getFrameJacobian``): the hands' poses, their Jacobians in world
axes, the spatial Jacobians, w and its exact gradient (``DualArm.manipulability`` and
``manipulability_gradient`` fed by each pass), the tick state's frames and Jacobian; then the
median time of one pass each way (the robot's own:
``DualArm.kinematics``; the tick's: ``TickState.update``). Writes JSON (default
``out/bench_kinematics.json``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import pinocchio as pin

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import qpctrl  # noqa: E402
from qpctrl.qp import CollisionAvoidance, TickState  # noqa: E402

ROBOTS = ("dual_pa10", "dual_panda", "baxter", "dual_panda_rail")


def _median_us(fn, n: int = 5000) -> float:
    for _ in range(200):
        fn()
    t = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter()
        fn()
        t[i] = time.perf_counter() - t0
    return float(np.median(t)) * 1e6


def _robot(name: str, samples: int) -> dict | None:
    try:
        robot = qpctrl.load_robot(name)
    except qpctrl.ModelError:
        return None
    model, data = robot._model, robot._model.createData()
    ref = robot.copy()
    ref._kin = None  # Pinocchio's pass (the fall-back)
    rng = np.random.default_rng(0)
    dev = {k: 0.0 for k in ("hand poses", "hand Jacobians", "spatial Jacobians", "w",
                            "w gradient", "tick state frames", "tick state Jacobian")}
    grad_dev: list[float] = []
    ctrl = qpctrl.Controller(robot)
    limit = CollisionAvoidance(0.001, robot)
    state = TickState(robot, ctrl.cooperative_task.hand_T_tip, limit.point_names)
    smodel, sdata = state._model, state._model.createData()
    for _ in range(samples):
        q = rng.uniform(robot.lower, robot.upper)
        qp = np.empty(model.nq)
        qp[robot._to_pin] = q
        pin.computeJointJacobians(model, data, qp)
        pin.updateFramePlacements(model, data)
        k = robot.kinematics(q)
        for a, fid in enumerate(robot._hand_ids):
            cols = robot._to_pin[robot.arm_slice(a)]
            J_s = data.J[:, cols]
            J_h = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)[:, cols]
            for key, got, want in (
                    ("hand poses", k.world_T_hand[a], data.oMf[fid].homogeneous),
                    ("hand Jacobians", k.J_hand[a], J_h), ("spatial Jacobians", k.J_spatial[a], J_s)):
                dev[key] = max(dev[key], float(np.max(np.abs(np.asarray(got) - want))))
        # w and its gradient: the robot's own formulas fed by each pass (Pinocchio's: the copy)
        # (near a singularity their conditioning amplifies the passes' last-bit differences)
        w, w_ref = robot.manipulability(q), ref.manipulability(q)
        g, g_ref = robot.manipulability_gradient(q), ref.manipulability_gradient(q)
        dev["w"] = max(dev["w"], float(np.abs(w - w_ref).max()))
        dev["w gradient"] = max(dev["w gradient"], float(np.abs(g - g_ref).max()))
        grad_dev.append(float(np.abs(g - g_ref).max()))
        state.update(q)
        pin.computeJointJacobians(smodel, sdata, qp)
        pin.updateFramePlacements(smodel, sdata)
        dev["tick state Jacobian"] = max(dev["tick state Jacobian"],
                                         float(np.abs(state.J_full - sdata.J).max()))
        views = [state.tips, state.ft, state.flanges] + [state.points_view[i]
                                                         for i in range(len(limit.point_names))]
        for v, view in enumerate(views):
            for a in range(2):
                got = view[a]
                want = sdata.oMf[1 + 2 * v + a].homogeneous[:3]
                dev["tick state frames"] = max(dev["tick state frames"],
                                               float(np.abs(got - want).max()))
    q = rng.uniform(robot.lower, robot.upper)
    times = {"DualArm.kinematics, compiled": _median_us(lambda: robot.kinematics(q, validate=False)),
             "DualArm.kinematics, Pinocchio": _median_us(lambda: ref.kinematics(q, validate=False)),
             "TickState.update, compiled": _median_us(lambda: state.update(q))}
    kin, state._kin = state._kin, None
    times["TickState.update, Pinocchio"] = _median_us(lambda: state.update(q))
    state._kin = kin
    dev["w gradient, median over the samples"] = float(np.median(grad_dev))
    return {"samples": samples, "max_abs_deviation": dev, "median_us": times,
            "compiled": robot._kin is not None}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=200, help="random configurations per robot")
    parser.add_argument("--json", type=Path, default=ROOT / "out" / "bench_kinematics.json")
    args = parser.parse_args(argv)
    out = {}
    for name in ROBOTS:
        res = _robot(name, args.samples)
        if res is None:
            print(f"{name}: not installed (the robots extra)")
            continue
        out[name] = res
        dev = ", ".join(f"{k} {v:.1e}" for k, v in res["max_abs_deviation"].items())
        t = ", ".join(f"{k} {v:.2f}" for k, v in res["median_us"].items())
        print(f"{name}: max |compiled - Pinocchio| over {args.samples} configurations: {dev}")
        print(f"{name}: median [us]: {t}")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
