"""Time of one arm's self-motion map (closed form) against the continuation that cross-checks it.

Run with ``make bench`` (or ``python benchmarks/bench_selfmotion.py [--repeat R] [--json PATH]``).
Cases: arm 2 at the two Sec. VI stop configurations (the demo's, near family A, and the shoulder
task's, near B-) and both arms at random configurations (arm 1 random, arm 2 at the nominal grasp
pose, and vice versa). Each map is made R times after one warm-up call; the table gives the median
and the 90th percentile over all calls, the samples per map, and the continuation's time once per
case (it runs the rehearsal's collision check per sample, so it is slower by two orders).
Writes JSON (default ``out/bench_selfmotion.json``).
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import qpctrl  # noqa: E402
from qpctrl.description import DUAL_SCENE  # noqa: E402

# The Sec. VI stops (see tests/test_selfmotion.py for how they were obtained).
DEMO_STOP = [-0.03418491862416802, 0.3153568193114031, 0.31031731819188973, 1.3634978267744056,
             1.501424593873764, 1.3013592392779347, -1.6677936659213661, 0.7618236132375649,
             0.8197285168446747, -0.10607817383966334, 0.594594659004471, -1.6252026258013954,
             2.261925216646242, 1.3641027024776495]
SHOULDER_STOP = [-0.49110027850464305, 0.11682338971793495, 0.10156791093645715,
                 1.5881786142374255, 1.5043901274278468, 1.9557805922015237, -1.7150177179588273,
                 1.5398295036531306, 0.522694278653962, -1.5720660923927017, 1.5881789785700156,
                 -1.0486198401948579, 1.530052439469054, 1.5852171095401577]


def _cases(robot: qpctrl.DualArm, n_random: int) -> list[tuple[str, np.ndarray, int]]:
    cases = [("demo stop, arm 2 (family A)", np.array(DEMO_STOP), 1),
             ("shoulder stop, arm 2 (family B-)", np.array(SHOULDER_STOP), 1)]
    rng = np.random.default_rng(0)
    nominal = np.array(DUAL_SCENE.nominal_q)
    for arm in (0, 1):
        sl = robot.arm_slice(arm)
        k = 0
        while k < n_random:
            q = nominal.copy()
            q[sl] = rng.uniform(robot.lower[sl] + 0.1, robot.upper[sl] - 0.1)
            if robot.manipulability(q)[arm] >= 0.05:
                cases.append((f"random, arm {arm + 1}", q, arm))
                k += 1
    return cases


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=20, help="maps per case (after a warm-up)")
    parser.add_argument("--random", type=int, default=5, help="random configurations per arm")
    parser.add_argument("--step-deg", type=float, default=1.0, help="sample spacing [deg]")
    parser.add_argument("--json", type=Path, default=ROOT / "out" / "bench_selfmotion.json")
    parser.add_argument("--clock", choices=("wall", "cpu"), default="wall",
                        help="time each map by the wall clock (default) or by this thread's CPU "
                             "time (steadier on a shared machine: a map of several ms is "
                             "often preempted)")
    args = parser.parse_args(argv)
    clock = time.perf_counter if args.clock == "wall" else time.thread_time
    robot = qpctrl.load_robot("dual_pa10")
    step = math.radians(args.step_deg)
    rows = []
    all_times = []
    for name, q, arm in _cases(robot, args.random):
        qpctrl.self_motion_map(robot, q, arm, step=step)  # warm-up (model cache)
        times = []
        for _ in range(args.repeat):
            t0 = clock()
            m = qpctrl.self_motion_map(robot, q, arm, step=step)
            times.append(clock() - t0)
        t0 = time.perf_counter()
        ref = qpctrl.self_motion_map(robot, q, arm, step=step, method="continuation")
        t_cont = time.perf_counter() - t0
        all_times += times
        rows.append({"case": name, "arm": arm + 1, "samples": len(m),
                     "reachable": int(m.reachable.sum()),
                     "median_ms": 1e3 * float(np.median(times)),
                     "p90_ms": 1e3 * float(np.percentile(times, 90)),
                     "continuation_ms": 1e3 * t_cont, "continuation_samples": len(ref)})
    print(f"{'case':36s} {'samples':>7s} {'reach':>6s} {'median ms':>10s} {'p90 ms':>8s} "
          f"{'contin. ms':>11s}")
    for r in rows:
        print(f"{r['case']:36s} {r['samples']:7d} {r['reachable']:6d} {r['median_ms']:10.2f} "
              f"{r['p90_ms']:8.2f} {r['continuation_ms']:11.0f}")
    overall = {"median_ms": 1e3 * float(np.median(all_times)),
               "p90_ms": 1e3 * float(np.percentile(all_times, 90))}
    print(f"all cases: median {overall['median_ms']:.2f} ms, p90 {overall['p90_ms']:.2f} ms "
          f"per map ({args.step_deg:g} deg spacing, {args.clock} clock)")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({
        "machine": {"python": platform.python_version(), "platform": platform.platform()},
        "command": "python benchmarks/bench_selfmotion.py " + " ".join(argv or sys.argv[1:]),
        "step_deg": args.step_deg, "repeat": args.repeat, "clock": args.clock, "overall": overall,
        "cases": rows},
        indent=2) + "\n")
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
