"""Per-tick cost of the QP controller against the closed form and mink, in one run.

Run with ``make bench`` (or ``python benchmarks/bench_tick.py [--ticks N] [--repeat R] [--json PATH]``).
Every row times the same two-arm problem near the nominal grasp: both arms, redundancy mode
(S3 rates +-0.1 rad/s) unless the row says otherwise, consecutive ticks along the resulting
trajectory so that warm starts are what a real loop sees. Prints a table and writes JSON to
``out/bench/results.json`` (untracked; ``--json`` to change). The mink row needs the ``bench``
extra (``pip install -e '.[bench]'``); without it the row is NaN.
With ``--repeat R`` the whole set of rows runs R times in turn and each row's median and p99 are
taken over all R x N samples (robust against other jobs on a shared machine); pin the process
to one core with ``taskset -c <core>`` for steadier numbers.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from common import time_calls  # noqa: E402

import qpctrl  # noqa: E402
from qpctrl.closed_form import dual_arm_law, fast_dual_arm_law  # noqa: E402
from qpctrl.cooperative import nominal_grasp, stick_tip_jacobians  # noqa: E402
from qpctrl.description import DUAL_SCENE  # noqa: E402

DEFAULT = "Controller.step, default (direct solve)"


def _trajectory(robot, n: int) -> np.ndarray:
    """Configurations visited by n redundancy ticks from the nominal grasp (a real loop's input)."""
    ctrl = qpctrl.Controller(robot)
    q = np.array(robot.nominal_q if robot.nominal_q is not None else DUAL_SCENE.nominal_q)
    qs = np.empty((n, robot.nq))
    for i in range(n):
        qs[i] = q
        sign = 1.0 if (i // 500) % 2 == 0 else -1.0
        q = q + ctrl.dt * ctrl.step(q, qpctrl.Command(qpctrl.Mode.REDUNDANCY, None,
                                                      (0.1 * sign, -0.1 * sign))).qdot
    return qs


def _cycle(qs: np.ndarray):
    state = {"i": 0}
    n = len(qs)

    def nxt() -> np.ndarray:
        i = state["i"]
        state["i"] = (i + 1) % n
        return qs[i]
    return nxt


# the shipped specs beside the PA10 pair (robots extra); dual_panda_rail has 8 joints per arm
ROBOT_ROWS = ("dual_panda", "baxter", "dual_panda_rail")


def _robot_rows(name: str, ticks: int) -> dict[str, np.ndarray]:
    """The default tick and the fast closed form for one robot spec, near its nominal grasp."""
    try:
        robot = qpctrl.load_robot(name)
    except qpctrl.ModelError:  # the robots extra is not installed: NaN rows
        nan = np.full(ticks, np.nan)
        return {f"robot {name}: {DEFAULT}, full tick": nan,
                f"robot {name}: closed form, fast numpy, with kinematics": nan}
    ctrl = qpctrl.Controller(robot)
    grasp, kin_state, j = ctrl.grasp, robot.new_state(), ctrl.joint_index[0]
    nxt = _cycle(_trajectory(robot, 2000))
    rates, zero6 = np.array([0.1, -0.1]), np.zeros(6)
    cmd = qpctrl.Command(qpctrl.Mode.REDUNDANCY, None, (0.1, -0.1))

    def cf():
        k = robot.kinematics(nxt(), out=kin_state, validate=False)
        Jt = stick_tip_jacobians(k.world_T_hand, k.J_hand, grasp.sticks)
        return fast_dual_arm_law(Jt, zero6, zero6, rates, j, True)

    return {f"robot {name}: {DEFAULT}, full tick": time_calls(lambda: ctrl.step(nxt(), cmd), ticks),
            f"robot {name}: closed form, fast numpy, with kinematics": time_calls(cf, ticks)}


def bench(ticks: int, repeat: int = 1, robots: tuple[str, ...] = ROBOT_ROWS) -> dict:
    runs = [_bench_rows(ticks) for _ in range(max(repeat, 1))]
    for run in runs:
        for name in robots:
            run.update(_robot_rows(name, ticks))
    rows = {k: np.concatenate([r[k] for r in runs]) for k in runs[0]}
    ref = "closed form, fast numpy, with kinematics"
    default = f"{DEFAULT}, full tick"
    mink = "mink 1.3 solve_ik, two frame tasks, daqp"
    table = {k: {"median_us": float(np.median(v)), "p99_us": float(np.percentile(v, 99)),
                 "n": int(len(v))} for k, v in rows.items()}
    for k, v in table.items():
        v["ratio_to_fast_closed_form"] = v["median_us"] / table[ref]["median_us"]
        v["run_medians_us"] = [float(np.median(r[k])) for r in runs]
    return {
        "machine": {"python": platform.python_version(), "platform": platform.platform(),
                    "processor": platform.processor(), "cpu_affinity": sorted(_affinity())},
        "command": " ".join(["python", *sys.argv]) if sys.argv else "",
        "repeat": len(runs),
        "reference": ref,
        "results": table,
        "targets": {
            "default_tick_over_fast_closed_form": table[default]["median_us"] / table[ref]["median_us"],
            "default_tick_over_mink": table[default]["median_us"] / table[mink]["median_us"],
            "default_tick_p99_us": table[default]["p99_us"],
            "degraded_tick_over_free_tick": table[
                f"{DEFAULT}, level 1 out of reach (two stages, bounded least squares)"]["median_us"]
            / table[default]["median_us"],
        },
    }


def _affinity() -> set[int]:
    try:
        import os

        return os.sched_getaffinity(0)
    except (AttributeError, OSError):  # pragma: no cover
        return set()


def _bench_rows(ticks: int) -> dict[str, np.ndarray]:
    robot = qpctrl.load_robot("dual_pa10")
    grasp = nominal_grasp(robot)
    qs = _trajectory(robot, 2000)
    rates = np.array([0.1, -0.1])
    zero6 = np.zeros(6)
    kin_state = robot.new_state()
    rows: dict[str, np.ndarray] = {}

    nxt = _cycle(qs)
    rows["kinematics only (Pinocchio pass + stick-tip Jacobians)"] = time_calls(
        lambda: stick_tip_jacobians(*(lambda k: (k.world_T_hand, k.J_hand))(
            robot.kinematics(nxt(), out=kin_state, validate=False)), grasp.sticks), ticks)

    kin = robot.kinematics(qs[0], out=kin_state, validate=False)
    J_tip = stick_tip_jacobians(kin.world_T_hand, kin.J_hand, grasp.sticks)
    S1, S2 = np.zeros((6, 6)), np.eye(14)

    def cf_fast_kin():
        k = robot.kinematics(nxt(), out=kin_state, validate=False)
        Jt = stick_tip_jacobians(k.world_T_hand, k.J_hand, grasp.sticks)
        return fast_dual_arm_law(Jt, zero6, zero6, rates, 2, True)

    def cf_pinv_kin():
        k = robot.kinematics(nxt(), out=kin_state, validate=False)
        Jt = stick_tip_jacobians(k.world_T_hand, k.J_hand, grasp.sticks)
        return dual_arm_law(Jt, zero6, zero6, S1, S2, rates, robust=True)

    rows["closed form, fast numpy, with kinematics"] = time_calls(cf_fast_kin, ticks)
    rows["closed form, fast numpy, with the tick's kinematics pass"] = time_calls(
        _lean_closed_form(robot, grasp, nxt, rates), ticks)
    rows["closed form, fast numpy, without kinematics"] = time_calls(
        lambda: fast_dual_arm_law(J_tip, zero6, zero6, rates, 2, True), ticks)
    rows["closed form, np.linalg.pinv, with kinematics"] = time_calls(cf_pinv_kin, ticks)
    rows["closed form, np.linalg.pinv, without kinematics"] = time_calls(
        lambda: dual_arm_law(J_tip, zero6, zero6, S1, S2, rates, robust=True), ticks)

    red = qpctrl.Command(qpctrl.Mode.REDUNDANCY, None, (0.1, -0.1))
    coop = qpctrl.Command(qpctrl.Mode.COOPERATIVE, np.array([0.0, 0.0, 0.01, 0.0, 0.0, 0.0]))
    solve_only: dict[str, np.ndarray] = {}

    def parts(ctrl, cmd, n):
        """Tick.timings along the trajectory (n,) x 4 [us]: kinematics, assembly, solve, total."""
        nxt_s, out = _cycle(qs), []
        time_calls(lambda: out.append(tuple(ctrl.step(nxt_s(), cmd).timings)), n)
        return np.array(out[-n:]).T * 1e6

    # the default controller: the direct solve, DAQP's hierarchy when level 1 is out of reach
    ctrl = qpctrl.Controller(robot)
    for label, cmd, wr in (("full tick", red, None), ("cooperative mode", coop, None),
                           ("with wrenches", red, np.zeros((2, 6)))):
        nxt_d = _cycle(qs)
        rows[f"{DEFAULT}, {label}"] = time_calls(
            lambda ctrl=ctrl, nxt_d=nxt_d, cmd=cmd, wr=wr: ctrl.step(nxt_d(), cmd, wr), ticks)
    kin_t, asm_t, sol_t, total_t = parts(qpctrl.Controller(robot), red, ticks)
    # (the common tick is one compiled call, qpctrl.qp.tick_kernel: Tick.timings counts it as
    # the assembly)
    solve_only["default tick, part: validation"] = kin_t
    solve_only["default tick, part: the one compiled call (pass, rows, bounds, direct solve)"] = asm_t
    solve_only["default tick, part: after the call (0 when the direct solve answered)"] = sol_t
    solve_only["default tick, part: residual check and the Tick"] = total_t - kin_t - asm_t - sol_t
    # a bound binds every tick: S3 asked for 5 rad/s (limit 2), saturated along the self-motion
    sat = qpctrl.Command(qpctrl.Mode.REDUNDANCY, None, (5.0, -5.0))
    # level 1 cannot be met within the bounds (an object twist of 2 m/s): the back-end answers
    rush = qpctrl.Command(qpctrl.Mode.COOPERATIVE, np.array([0.0, 0.0, 2.0, 0.0, 0.0, 0.0]))
    for label, cmd in (("S3 rate saturated", sat),
                       ("level 1 out of reach (two stages, bounded least squares)", rush)):
        ctrl, nxt_b = qpctrl.Controller(robot), _cycle(qs)
        rows[f"{DEFAULT}, {label}"] = time_calls(
            lambda ctrl=ctrl, nxt_b=nxt_b, cmd=cmd: ctrl.step(nxt_b(), cmd), ticks)
    # collision rows on (arm-arm and arm-object, capsules fitted to the model's collision
    # bodies): far from contact (no rows), and with rows binding (the elbows held 0.16 m apart
    # while S3 swings them together; arm 1's forearm held 2 cm off the object; DAQP's hierarchy
    # with the rows)
    ctrl, nxt_b = qpctrl.Controller(robot, collision=True), _cycle(qs)
    rows[f"{DEFAULT}, collision rows on, far from contact"] = time_calls(
        lambda ctrl=ctrl, nxt_b=nxt_b: ctrl.step(nxt_b(), red), ticks)
    rows[f"{DEFAULT}, collision rows binding (arm-arm)"] = time_calls(_binding_collision(robot), ticks)
    rows[f"{DEFAULT}, collision rows binding (arm-object)"] = time_calls(
        _binding_collision(robot, object_rows=True), ticks)
    ctrl, nxt_b = qpctrl.Controller(robot, direct_solve=False), _cycle(qs)
    rows["Controller.step, daqp (native-hierarchy), S3 rate saturated"] = time_calls(
        lambda ctrl=ctrl, nxt_b=nxt_b: ctrl.step(nxt_b(), sat), ticks)

    # every back-end and path on its own (direct_solve=False)
    cases = [(s, "fast") for s in qpctrl.available_solvers()]
    cases += [(s, "generic") for s in ("daqp", "proxqp", "osqp") if s in qpctrl.available_solvers()]
    for solver, path in cases:
        ctrl = qpctrl.Controller(robot, solver=solver, qp_path=path, direct_solve=False)
        n = ticks if solver in ("daqp", "proxqp", "quadprog", "piqp") else max(ticks // 5, 200)
        nxt = _cycle(qs)
        label = ctrl.backend.path if path == "fast" else "generic"
        rows[f"Controller.step, {solver} ({label}), full tick"] = time_calls(
            lambda ctrl=ctrl, nxt=nxt: ctrl.step(nxt(), red), n)
        if solver == "daqp" and path == "fast":
            solve_only["daqp solve only (inside the tick)"] = parts(
                qpctrl.Controller(robot, direct_solve=False), red, n)[2]

    rows.update(solve_only)
    rows["mink 1.3 solve_ik, two frame tasks, daqp"] = _bench_mink(robot, qs, ticks)
    return rows


def _binding_collision(robot, object_rows: bool = False):
    """A tick whose collision rows bind: S3 of both arms swinging the elbows together, stopped
    0.16 m apart, or (``object_rows``) arm 1's S3 swinging its forearm into the object, stopped
    2 cm off it (the configuration where they stop, replayed)."""
    if object_rows:
        limit = qpctrl.qp.CollisionAvoidance(0.001, robot)
        rates = (-1.0, 0.0)
    else:  # the arm-arm pairs only: with 0.16 m for the arm-object pairs too, the forearm would
        # start 0.12 m from the box, inside its minimum, and no motion would meet the rows
        limit = qpctrl.qp.CollisionAvoidance(0.001, robot, minimum=0.16, detection=0.25, arm_object=False)
        rates = (-1.0, 1.0)
    ctrl = qpctrl.Controller(robot, collision=limit)
    q, cmd = np.array(DUAL_SCENE.nominal_q), qpctrl.Command(qpctrl.Mode.REDUNDANCY, None, rates)
    for _ in range(3000):  # drive there
        q = q + ctrl.dt * ctrl.step(q, cmd).qdot
    assert ctrl.step(q, cmd).solver.path == "inequality-rows", "the rows do not bind"
    return lambda: ctrl.step(q, cmd)


def _lean_closed_form(robot, grasp, nxt, rates):
    """The fast closed form fed by the controller's own kinematics pass (TickState): the
    stick-tip Jacobians ``W(p_i) J_si`` from the spatial Jacobians with one skew product."""
    tk = qpctrl.Controller(robot, grasp=grasp).state
    zero6 = np.zeros(6)
    skew = np.zeros((2, 3, 3))
    J_tip = np.empty((2, 6, 7))

    def at(q):
        tk.update(q)
        J, p = tk.J, tk.tips[:, :, 3]
        # -[p]x, so that the linear rows become v + w x p
        skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = p[:, 2], -p[:, 1], p[:, 0]
        skew[:, 1, 0], skew[:, 2, 0], skew[:, 2, 1] = -p[:, 2], p[:, 1], -p[:, 0]
        np.matmul(skew, J[:, 3:], out=J_tip[:, :3])
        J_tip[:, :3] += J[:, :3]
        J_tip[:, 3:] = J[:, 3:]
        return fast_dual_arm_law(J_tip, zero6, zero6, rates, 2, True)

    q = np.array(DUAL_SCENE.nominal_q)
    kin = robot.kinematics(q)
    ref = fast_dual_arm_law(stick_tip_jacobians(kin.world_T_hand, kin.J_hand, grasp.sticks),
                            zero6, zero6, rates, 2, True)
    assert np.allclose(at(q), ref, atol=1e-12), "the lean closed form differs from the reference"
    return lambda: at(nxt())


def _bench_mink(robot, qs, ticks) -> np.ndarray:
    """mink's solve_ik on the same two arms: a FrameTask on each hand site, daqp."""
    try:
        import mink
        import mujoco
    except ImportError:  # pragma: no cover
        print("mink is not installed: its row is NaN (pip install -e '.[bench]')", file=sys.stderr)
        return np.array([np.nan])
    model = mujoco.MjModel.from_xml_path(str(ROOT / "models" / "dual_pa10" / "dual_pa10.xml"))
    cfg = mink.Configuration(model)
    # our joint order -> MuJoCo qpos addresses
    adr = np.array([model.jnt_qposadr[model.joint(n).id] for n in robot.joint_names])
    tasks = [mink.FrameTask(f"{p}hand", "site", position_cost=1.0, orientation_cost=1.0)
             for p in ("r_", "l_")]
    qpos = np.zeros(model.nq)
    qpos[adr] = qs[0]
    cfg.update(qpos)
    for t in tasks:
        t.set_target_from_configuration(cfg)
    nxt = _cycle(qs)
    dt = 0.001

    def step():
        qpos[adr] = nxt()
        cfg.update(qpos)
        mink.solve_ik(cfg, tasks, dt, solver="daqp", damping=1e-12)
    return time_calls(step, max(ticks // 2, 200))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=5000, help="timed ticks per row")
    parser.add_argument("--repeat", type=int, default=1,
                        help="run all rows this many times; statistics over all samples")
    parser.add_argument("--json", type=Path, default=ROOT / "out" / "bench" / "results.json",
                        help="where to write the results (default out/bench/results.json)")
    parser.add_argument("--robot", action="append", default=None, metavar="NAME",
                        help="add the per-robot rows of this spec (repeatable; default: "
                             f"{', '.join(ROBOT_ROWS)}; 'none' for the PA10 rows only)")
    args = parser.parse_args(argv)
    warnings.simplefilter("ignore")
    robots = ROBOT_ROWS if args.robot is None else tuple(r for r in args.robot if r != "none")
    res = bench(args.ticks, args.repeat, robots)
    ref = res["results"][res["reference"]]["median_us"]
    width = max(len(k) for k in res["results"])
    print(f"| {'path'.ljust(width)} | median [us] | p99 [us] | / fast closed form |")
    print(f"|{'-' * (width + 2)}|------------:|---------:|-------------------:|")
    for k, v in res["results"].items():
        print(f"| {k.ljust(width)} | {v['median_us']:11.1f} | {v['p99_us']:8.1f} | "
              f"{v['median_us'] / ref:18.2f} |")
    t = res["targets"]
    print(f"\ndefault tick / fast closed form (with kinematics): "
          f"{t['default_tick_over_fast_closed_form']:.2f} (target <= 1)")
    print(f"default tick / mink solve_ik: {t['default_tick_over_mink']:.2f} (target <= 0.33)")
    print(f"default tick p99: {t['default_tick_p99_us']:.1f} us (target < 100)")
    print(f"degraded tick / free tick: {t['degraded_tick_over_free_tick']:.2f} (target <= 2)")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(res, indent=2))
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
