"""The per-tick strict-priority problem: box bounds on top, then equality levels, then min-norm.

One tick solves, lexicographically over the decision variable ``x = qdot`` (14,) [rad/s]:

    level 0 (hard)   lb <= x <= ub,  G x <= h (inequality rows, usually none)
    level k = 1..L   minimise ||A_k x - b_k||^2 over the optimal set of the levels above
    last             minimise ||x||^2 over the optimal set of every level

The tick's levels (docs/theory.md section 7): 1a the relative rows (the grasp: internal force
and relative pose), 1b the absolute rows (the object's motion), 2 the redundant-joint rates;
``level_names`` names them ("1a", "1b", "2") and ``level_ids`` gives their level number (1, 1, 2).

The rows of all levels are stacked into one preallocated ``A`` (m, 14) and ``b`` (m,);
``level_ends`` holds the end row of each level, so level k is ``A[level_ends[k-1]:level_ends[k]]``.
The controller fills these buffers in place every tick; back-ends read them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._validate import as_finite_array
from ..errors import InvalidInput

__all__ = ["HierarchyProblem", "SolveResult", "level_residuals", "save_problem", "load_problem"]


class HierarchyProblem:
    """Preallocated buffers of one strict-priority problem (one structure, reused every tick).

    Args:
        level_sizes: number of equality rows of each level below the bounds, e.g. (12,) or (12, 2).
        level_ids: the level number (docs/theory.md section 7) of each entry (default 1, 2, ...).
        n: number of variables (14).
        level_names: each level's name, e.g. ("1a", "1b", "2") (default: its level id as text).

    Attributes:
        lb, ub: (n,) bounds [rad/s]; A: (m, n); b: (m,); level_ends: end row of each level.
        key: a hashable structure key; back-ends cache solver objects per key.
    """

    __slots__ = ("n", "m", "lb", "ub", "A", "b", "level_ends", "level_ids", "level_names", "key",
                 "packed", "bounds", "synced", "G", "h")

    def __init__(self, level_sizes: tuple[int, ...], level_ids: tuple[int, ...] | None = None,
                 n: int = 14, level_names: tuple[str, ...] | None = None) -> None:
        self.n = n
        ends = tuple(int(e) for e in np.cumsum(level_sizes))
        self.level_ends = ends
        self.level_ids = tuple(level_ids) if level_ids is not None else tuple(range(1, len(ends) + 1))
        self.level_names = tuple(level_names) if level_names is not None else \
            tuple(str(i) for i in self.level_ids)
        m = ends[-1] if ends else 0
        self.m = m  # rows of all levels
        # packed[0] = [lb; b], packed[1] = [ub; b]: DAQP's blower / bupper without copies
        self.packed = np.zeros((2, n + m))
        self.bounds = self.packed[:, :n]
        self.lb = self.packed[0, :n]
        self.ub = self.packed[1, :n]
        self.b = self.packed[1, n:]
        self.A = np.zeros((m, n))
        self.key = (n, ends)
        self.synced = False  # packed[0, n:] == b is known (the tasks write both rows)
        # level 0's inequality rows G x <= h (collision avoidance); usually none
        self.G, self.h = np.zeros((0, n)), np.zeros(0)

    def sync_packed(self) -> None:
        """Copy ``b`` into the lower row of ``packed`` (call after writing ``b``)."""
        self.packed[0, self.n:] = self.b
        self.synced = True


    def level(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Rows ``(A_k, b_k)`` of the k-th level below the bounds (0-based), views."""
        start = 0 if k == 0 else self.level_ends[k - 1]
        end = self.level_ends[k]
        return self.A[start:end], self.b[start:end]

    def copy(self) -> HierarchyProblem:
        sizes = np.diff((0, *self.level_ends))
        out = HierarchyProblem(tuple(int(s) for s in sizes), self.level_ids, self.n, self.level_names)
        out.lb[:], out.ub[:], out.A[:], out.b[:] = self.lb, self.ub, self.A, self.b
        out.sync_packed()
        out.G, out.h = self.G.copy(), self.h.copy()
        return out


@dataclass(frozen=True, slots=True)
class SolveResult:
    """What a back-end returns.

    Attributes:
        x: (n,) solution, or None when the solver failed.
        status: the solver's own status (exit flag or name), as text.
        iterations: iterations of the solver (summed over a lexicographic sequence).
        path: ``native-hierarchy``, ``warm`` (solver object kept alive), ``generic`` (qpsolvers),
            with ``+lexicographic`` when the sequence of QPs ran.
    """

    x: np.ndarray | None
    status: str
    iterations: int
    path: str


def level_residuals(problem: HierarchyProblem, x: np.ndarray) -> np.ndarray:
    """Euclidean residual ``||A_k x - b_k||`` of each level, (L,) [same units as b]."""
    r = problem.A @ x - problem.b
    out = np.empty(len(problem.level_ends))
    start = 0
    for k, end in enumerate(problem.level_ends):
        seg = r[start:end]
        out[k] = np.sqrt(seg @ seg)
        start = end
    return out


def save_problem(path: str | Path, problem: HierarchyProblem, **extra: object) -> Path:
    """Write a problem (and any extra arrays or strings) to ``path`` (.npz) for replay."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    np.savez(p, lb=problem.lb, ub=problem.ub, A=problem.A, b=problem.b,
             level_ends=np.array(problem.level_ends), level_ids=np.array(problem.level_ids),
             level_names=np.array(problem.level_names),
             **{k: np.asarray(v) for k, v in extra.items()})  # type: ignore[arg-type]
    return p


def load_problem(path: str | Path) -> HierarchyProblem:
    """Read a problem written by :func:`save_problem` (extra fields are ignored here)."""
    try:
        data = np.load(Path(path))
    except (OSError, ValueError) as err:
        raise InvalidInput(f"cannot read problem file {str(path)!r}: {err}") from err
    ends = [int(e) for e in data["level_ends"]]
    sizes = tuple(int(s) for s in np.diff([0, *ends]))
    names = tuple(str(v) for v in data["level_names"]) if "level_names" in data else None
    prob = HierarchyProblem(sizes, tuple(int(i) for i in data["level_ids"]), int(data["A"].shape[1]),
                            names)
    prob.lb[:] = as_finite_array(data["lb"], prob.lb.shape, "lb")
    prob.ub[:] = as_finite_array(data["ub"], prob.ub.shape, "ub")
    prob.A[:] = data["A"]
    prob.b[:] = data["b"]
    return prob
