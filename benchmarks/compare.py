"""Side-by-side timings of two source trees (a base commit and this one) in one run.

    python benchmarks/compare.py --base /path/to/worktree-of-base [--rounds 3] [--sim]

Each round runs one worker process per tree, in turn (base, this tree, base, ...), each pinned
to one core (``--core``, default 1, with ``taskset`` when present) and importing ``qpctrl`` from
its own tree (``PYTHONPATH=<tree>``). A worker times the rows of issue 22's speed targets with the
same code for both trees (this file; it uses only the public API and
``qpctrl.qp.CollisionAvoidance``): the fast closed form with its kinematics (the reference), the
default tick, a degraded tick (level 1 out of reach), collision rows far from contact and binding
(arm-object, arm-arm), and the PA10 self-motion maps of ``bench_selfmotion.py``'s cases (CPU
time). ``--sim`` adds, once per tree per round, ``qpctrl run tasks/singularity_avoidance.toml
--no-viz --no-progress`` (wall time of the whole command, and the slave tick median of its
summary). The table gives the median of the round medians per tree and their ratio; the ratios
to the reference are within each round, so another job on the machine moves both sides alike.
The load average is printed before and after. Writes JSON (``--json``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve()
ROOT = HERE.parents[1]

REF = "closed form, fast numpy, with kinematics"
ROWS = (REF, "default tick", "default tick, level 1 out of reach (degraded)",
        "collision rows on, far from contact", "collision rows binding (arm-object)",
        "collision rows binding (arm-arm)", "collision rows out of reach (DAQP)",
        "PA10 self-motion map, CPU time")
SIM = ("singularity_avoidance run, wall [s]", "singularity_avoidance run, CPU time [s]",
       "singularity_avoidance slave tick median [us]")


# -- the worker (runs in the tree under test) -----------------------------------------------------

def _worker(ticks: int, maps: int) -> dict:

    import numpy as np
    from common import selfmotion_cases, time_calls  # this tree's benchmarks/ (sys.path[0])

    import qpctrl
    from qpctrl.closed_form import fast_dual_arm_law
    from qpctrl.cooperative import nominal_grasp, stick_tip_jacobians
    from qpctrl.description import DUAL_SCENE

    def timed(fn, n: int) -> float:
        return float(np.median(time_calls(fn, n)))  # [us]

    robot = qpctrl.load_robot("dual_pa10")
    red = qpctrl.Command(qpctrl.Mode.REDUNDANCY, None, (0.1, -0.1))
    # the trajectory of bench_tick.py: redundancy ticks from the nominal grasp, S3 back and forth
    ctrl = qpctrl.Controller(robot)
    q = np.array(DUAL_SCENE.nominal_q)
    qs = np.empty((2000, robot.nq))
    for i in range(len(qs)):
        qs[i] = q
        sign = 1.0 if (i // 500) % 2 == 0 else -1.0
        q = q + ctrl.dt * ctrl.step(q, qpctrl.Command(qpctrl.Mode.REDUNDANCY, None,
                                                      (0.1 * sign, -0.1 * sign))).qdot

    def cycle():
        state = {"i": 0}

        def nxt():
            i = state["i"]
            state["i"] = (i + 1) % len(qs)
            return qs[i]
        return nxt

    rows: dict[str, float] = {}
    grasp, kin_state, nxt = nominal_grasp(robot), robot.new_state(), cycle()
    rates, zero6 = np.array([0.1, -0.1]), np.zeros(6)

    def cf():
        k = robot.kinematics(nxt(), out=kin_state, validate=False)
        Jt = stick_tip_jacobians(k.world_T_hand, k.J_hand, grasp.sticks)
        return fast_dual_arm_law(Jt, zero6, zero6, rates, 2, True)

    rows[REF] = timed(cf, ticks)
    ctrl, nxt = qpctrl.Controller(robot), cycle()
    rows["default tick"] = timed(lambda: ctrl.step(nxt(), red), ticks)
    rush = qpctrl.Command(qpctrl.Mode.COOPERATIVE, np.array([0.0, 0.0, 2.0, 0.0, 0.0, 0.0]))
    ctrl2, nxt2 = qpctrl.Controller(robot), cycle()
    rows["default tick, level 1 out of reach (degraded)"] = timed(
        lambda: ctrl2.step(nxt2(), rush), ticks)
    ctrl3, nxt3 = qpctrl.Controller(robot, collision=True), cycle()
    rows["collision rows on, far from contact"] = timed(lambda: ctrl3.step(nxt3(), red), ticks)
    for label, kw, r in (
            ("binding (arm-object)", {}, (-1.0, 0.0)),
            ("binding (arm-arm)", {"minimum": 0.16, "detection": 0.25, "arm_object": False}, (-1.0, 1.0)),
            # the same 0.16 m for the arm-object pairs too: the forearm starts 0.12 m from the box,
            # inside its minimum, so no motion meets the rows (a tick out of reach: DAQP answers)
            ("out of reach (DAQP)", {"minimum": 0.16, "detection": 0.25}, (-1.0, 1.0))):
        # bench_tick.py's binding ticks: S3 swinging arm 1's forearm into the object (stopped
        # 2 cm off it), or both elbows together (stopped 0.16 m apart), replayed
        limit = qpctrl.qp.CollisionAvoidance(0.001, robot, **kw)
        c = qpctrl.Controller(robot, collision=limit)
        qb, cmd = np.array(DUAL_SCENE.nominal_q), qpctrl.Command(qpctrl.Mode.REDUNDANCY, None, r)
        for _ in range(3000):
            qb = qb + c.dt * c.step(qb, cmd).qdot
        rows[f"collision rows {label}"] = timed(lambda c=c, qb=qb, cmd=cmd: c.step(qb, cmd),
                                                         ticks)
    # the self-motion maps of bench_selfmotion.py's cases, CPU time of this thread
    times = []
    for _, qc, arm in selfmotion_cases(robot, DUAL_SCENE.nominal_q, 5):
        qpctrl.self_motion_map(robot, qc, arm)  # warm-up
        for _ in range(maps):
            t0 = time.thread_time()
            qpctrl.self_motion_map(robot, qc, arm)
            times.append(time.thread_time() - t0)
    rows["PA10 self-motion map, CPU time"] = float(np.median(times)) * 1e6
    return rows


def _sim(tree: Path, core: str | None) -> dict[str, float]:
    out = Path(tempfile.mkdtemp(prefix="qpctrl-compare-"))
    try:
        cmd = [sys.executable, "-m", "qpctrl.cli", "run", "tasks/singularity_avoidance.toml",
               "--no-viz", "--no-progress", "--out", str(out)]
        t0, r0 = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
        subprocess.run(_pinned(cmd, core), cwd=tree, env=_env(tree), check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        wall = time.perf_counter() - t0
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        # the CPU time of the run (user + system): steadier than the wall clock when other jobs
        # share the core
        cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
        summary = json.loads((out / "summary.json").read_text())
        return {SIM[0]: wall, SIM[1]: cpu, SIM[2]: _find_tick_median(summary)}
    finally:
        shutil.rmtree(out, ignore_errors=True)


def _find_tick_median(summary: dict) -> float:
    """The slave tick median [us] of a summary.json (NaN if it has none)."""
    try:
        return float(summary["solver_tick_us"]["median"])
    except (KeyError, TypeError, ValueError):
        return math.nan


def _env(tree: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(tree)
    return env


def _pinned(cmd: list[str], core: str | None) -> list[str]:
    return ["taskset", "-c", core, *cmd] if core is not None and shutil.which("taskset") else cmd


def _run_worker(tree: Path, core: str | None, ticks: int, maps: int) -> dict[str, float]:
    cmd = [sys.executable, str(HERE), "--worker", "--ticks", str(ticks), "--maps", str(maps)]
    res = subprocess.run(_pinned(cmd, core), cwd=tree, env=_env(tree), check=True,
                         capture_output=True, text=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def _load() -> str:
    try:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:  # pragma: no cover
        return "n/a"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--base", type=Path, help="the base tree (a git worktree of the base commit)")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--ticks", type=int, default=2000, help="timed ticks per row")
    parser.add_argument("--maps", type=int, default=10, help="maps per self-motion case")
    parser.add_argument("--core", default="1", help="the core to pin to ('none': no pinning)")
    parser.add_argument("--sim", action="store_true", help="also run tasks/singularity_avoidance.toml")
    parser.add_argument("--sim-only", action="store_true",
                        help="only the run of tasks/singularity_avoidance.toml (no tick rows)")
    parser.add_argument("--json", type=Path, default=ROOT / "out" / "bench" / "compare.json")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        import warnings

        warnings.simplefilter("ignore")
        print(json.dumps(_worker(args.ticks, args.maps)))
        return 0
    if args.base is None or not (args.base / "qpctrl" / "__init__.py").is_file():
        parser.error(f"--base must be a source tree with qpctrl/ in it, got {args.base}")
    core = None if args.core == "none" else args.core
    trees = {"base": args.base.resolve(), "this": ROOT}
    load_before = _load()
    runs: dict[str, list[dict[str, float]]] = {"base": [], "this": []}
    for r in range(args.rounds):
        for name, tree in trees.items():
            row = {} if args.sim_only else _run_worker(tree, core, args.ticks, args.maps)
            if args.sim or args.sim_only:
                row.update(_sim(tree, core))
            runs[name].append(row)
            print(f"round {r + 1}/{args.rounds} {name}: done (load {_load()})", file=sys.stderr)
    load_after = _load()

    def med(xs: list[float]) -> float:
        xs = sorted(xs)
        return xs[len(xs) // 2] if len(xs) % 2 else 0.5 * (xs[len(xs) // 2 - 1] + xs[len(xs) // 2])

    names = ([] if args.sim_only else list(ROWS)) + (list(SIM) if args.sim or args.sim_only else [])
    table = {}
    for k in names:
        b = med([run[k] for run in runs["base"]])
        t = med([run[k] for run in runs["this"]])
        ticks = k in ROWS and "map" not in k  # (the ratio to the reference: ticks only)
        rb = [run[k] / run[REF] for run in runs["base"]] if ticks else []
        rt = [run[k] / run[REF] for run in runs["this"]] if ticks else []
        table[k] = {"base": b, "this": t, "this/base": t / b if b else math.nan,
                    "base_rounds": [run[k] for run in runs["base"]],
                    "this_rounds": [run[k] for run in runs["this"]],
                    "base_over_ref": rb, "this_over_ref": rt}
    free = {n: [run.get("default tick", math.nan) for run in runs[n]] for n in runs}
    width = max(len(k) for k in names)
    print(f"base {trees['base']}  vs  this {trees['this']}; {args.rounds} rounds, core "
          f"{core or 'any'}; load average before {load_before}, after {load_after}")
    print(f"| {'row'.ljust(width)} | base | this | this/base | base / ref (rounds) | "
          f"this / ref (rounds) |")
    print(f"|{'-' * (width + 2)}|-----:|-----:|----------:|---|---|")
    for k in names:
        v = table[k]
        unit = 1e-3 if "map" in k else 1.0  # the map in ms, the ticks in us
        fmt = ", ".join
        print(f"| {k.ljust(width)} | {v['base'] * unit:.1f} | {v['this'] * unit:.1f} | "
              f"{v['this/base']:.2f} | {fmt(f'{x:.2f}' for x in v['base_over_ref'])} | "
              f"{fmt(f'{x:.2f}' for x in v['this_over_ref'])} |")
    print("(ticks [us], map [ms], run [s]; medians of the round medians)")
    for n in runs if not args.sim_only else ():
        ratios = [run["collision rows binding (arm-object)"] / f for run, f in zip(runs[n], free[n],
                                                                                    strict=True)]
        ratios2 = [run["collision rows binding (arm-arm)"] / f for run, f in zip(runs[n], free[n],
                                                                                  strict=True)]
        deg = [run["default tick, level 1 out of reach (degraded)"] / f
               for run, f in zip(runs[n], free[n], strict=True)]
        print(f"{n}: binding arm-object / free tick {', '.join(f'{x:.2f}' for x in ratios)}; "
              f"arm-arm / free {', '.join(f'{x:.2f}' for x in ratios2)}; degraded / free "
              f"{', '.join(f'{x:.2f}' for x in deg)}")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"base": str(trees["base"]), "this": str(trees["this"]),
                                     "rounds": args.rounds, "core": core,
                                     "load_before": load_before, "load_after": load_after,
                                     "table": table, "runs": runs}, indent=2) + "\n")
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
