"""Make the README's self-motion figures from the two Sec. VI stop configurations.

    python docs/selfmotion_figures.py [--out docs]

writes ``selfmotion_demo.png`` (tasks/singularity_avoidance.toml: arm 2 stops near family A, the
elbow stretched) and ``selfmotion_shoulder.png`` (tasks/singularity_avoidance_shoulder.toml: arm 2
stops near family B-), each w along arm 2's S3 self-motion, goal threshold + 0.05 = 0.15.
The configurations are the HOLD entry rows of those runs' logs (see tests/test_selfmotion.py).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import qpctrl  # noqa: E402
from qpctrl.selfmotion import plot_self_motion  # noqa: E402

STOPS = {
    "demo": [-0.03418491862416802, 0.3153568193114031, 0.31031731819188973, 1.3634978267744056,
             1.501424593873764, 1.3013592392779347, -1.6677936659213661, 0.7618236132375649,
             0.8197285168446747, -0.10607817383966334, 0.594594659004471, -1.6252026258013954,
             2.261925216646242, 1.3641027024776495],
    "shoulder": [-0.49110027850464305, 0.11682338971793495, 0.10156791093645715,
                 1.5881786142374255, 1.5043901274278468, 1.9557805922015237, -1.7150177179588273,
                 1.5398295036531306, 0.522694278653962, -1.5720660923927017, 1.5881789785700156,
                 -1.0486198401948579, 1.530052439469054, 1.5852171095401577],
}
TASKS = {"demo": "singularity_avoidance.toml", "shoulder": "singularity_avoidance_shoulder.toml"}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "docs")
    args = parser.parse_args(argv)
    robot = qpctrl.load_robot("dual_pa10")
    for name, q in STOPS.items():
        m = qpctrl.self_motion_map(robot, np.array(q), 1)
        _, msg = qpctrl.suggest_target(m, 0.15)
        fam = m.family
        best = m.best(0.15)
        outcome = (f"best target S3 = {np.degrees(m.angle[best]):+.1f} deg "
                   f"({np.degrees(m.angle[best] - m.angle[m.index]):+.1f} deg), w = {m.w[best]:.3f}"
                   if best is not None else
                   f"no reachable S3 reaches w = 0.15 (best {m.w[m.reachable].max():.3f})")
        title = (f"stop of tasks/{TASKS[name]}: arm 2's S3 self-motion with the hand held\n"
                 f"nearest singular family {fam.name}: {fam.value}; {outcome}")
        path = plot_self_motion(m, 0.1, args.out / f"selfmotion_{name}.png", w_goal=0.15, title=title)
        print(f"{path}: {msg}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
