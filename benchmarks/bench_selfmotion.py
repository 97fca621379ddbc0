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

from common import selfmotion_cases  # noqa: E402

import qpctrl  # noqa: E402
from qpctrl.description import DUAL_SCENE  # noqa: E402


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
    for name, q, arm in selfmotion_cases(robot, DUAL_SCENE.nominal_q, args.random):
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
