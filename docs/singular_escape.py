"""How far S3 must turn along the self-motion to lift w back to 0.1 near each singular family.

Used for the table in docs/theory.md section 4. For each family it draws random postures of one
arm (inside 80 % of the joint range), puts them on the family's singular set, steps about 0.03 rad
off it at random, then follows the self-motion that keeps the flange still (midpoint steps of
0.002 rad of S3, in both directions) until w >= 0.1, a joint limit, a wrist flip (a joint step
larger than 0.2 rad) or half a turn of S3.

    python docs/singular_escape.py [--samples 8] [--seed 1]
"""

from __future__ import annotations

import argparse
import math

import numpy as np

import qpctrl

THRESHOLD = 0.1  # [m, rad]
S3 = 2  # index of S3 in one arm's joints


def _put(family: str, qa: np.ndarray) -> None:
    """Move qa onto the family's singular set in place."""
    if family == "A":
        qa[3] = 0.0
    elif family == "B+":
        qa[1], qa[2] = 0.0, math.pi / 2
    elif family == "C+":
        qa[5], qa[4] = 0.0, math.pi / 2
    elif family == "D":
        qa[1], qa[5] = 0.0, 0.0


class _Arm:
    """Arm 1 of the dual model, with arm 2 mirrored at the same joint angles (unused)."""

    def __init__(self) -> None:
        self.robot = qpctrl.load_robot("dual_pa10")
        self.lower, self.upper = self.robot.lower[:7], self.robot.upper[:7]

    def _q(self, qa: np.ndarray) -> np.ndarray:
        return np.concatenate([qa, qa])

    def w(self, qa: np.ndarray) -> float:
        return float(self.robot.manipulability(self._q(qa))[0])

    def n(self, qa: np.ndarray) -> np.ndarray:
        return self.robot.null_vectors(self._q(qa))[0]

    def escape(self, qa: np.ndarray, sign: float, step: float = 0.002) -> tuple[float | None, str]:
        """S3 turn [deg] until w >= THRESHOLD along the self-motion, or None and why not."""
        q = qa.copy()
        turned = 0.0
        while turned < math.pi:
            n = self.n(q)
            if abs(n[S3]) < 1e-6:
                return None, "no authority"
            qm = q + 0.5 * step * sign * n / n[S3]
            nm = self.n(qm)
            dq = step * sign * nm / nm[S3]
            if np.max(np.abs(dq)) > 0.2:
                return None, "wrist flip"
            q = q + dq
            turned += step
            if np.any(q < self.lower) or np.any(q > self.upper):
                return None, "joint limit"
            if self.w(q) >= THRESHOLD:
                return math.degrees(turned), "ok"
        return None, "half a turn"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=8, help="postures per family")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    arm = _Arm()
    rng = np.random.default_rng(args.seed)
    for family in ("B+", "C+", "D", "A"):
        short, long_ = [], []
        for _ in range(args.samples):
            qa = rng.uniform(0.8 * arm.lower, 0.8 * arm.upper)
            _put(family, qa)
            qa = qa + rng.normal(0.0, 0.03, 7)
            turns = [arm.escape(qa, s)[0] for s in (1.0, -1.0)]
            ok = sorted(t for t in turns if t is not None)
            if ok:
                short.append(ok[0])
            if len(ok) == 2:
                long_.append(ok[1])
        line = f"{family:3s} escaped {len(short)}/{args.samples}"
        if short:
            line += f"; shorter way {min(short):.0f}-{max(short):.0f} deg"
        if long_:
            line += f"; other way {min(long_):.0f}-{max(long_):.0f} deg"
        print(line)


if __name__ == "__main__":
    main()
