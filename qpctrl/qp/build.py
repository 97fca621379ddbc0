"""``build_problem(state, tasks, limits)``: one tick's strict-priority problem from its parts.

As in Pink's ``build_ik``: the tasks write their rows at their levels and the limits their bounds,
all from one :class:`~qpctrl.qp.state.TickState`; :func:`qpctrl.qp.solving.solve` solves the result.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Protocol

import numpy as np

from ..errors import InvalidInput
from .problem import HierarchyProblem

if TYPE_CHECKING:  # (the state imports qpctrl.robot)
    from .state import TickState

__all__ = ["Task", "Limit", "build_problem", "problem_for"]


class Task(Protocol):
    """Rows ``A x = b`` at one priority level (1 = just below the bounds).

    A task may split its rows into strict sub-levels with a ``sublevels`` attribute, e.g.
    :class:`~qpctrl.qp.tasks.CooperativeTask`'s ``(("1a", 6), ("1b", 6))``: each one its own
    priority level of the problem (names and sizes, in order, summing to ``size``).
    """

    level: int
    size: int

    def write(self, state: TickState, problem: HierarchyProblem, row: int) -> None: ...


class Limit(Protocol):
    """Level 0 (hard): box bounds on x (``kind = "box"``, the default) or inequality rows
    ``G x <= h`` (``kind = "rows"``: the limit sets ``problem.G``, ``problem.h``)."""

    def write(self, state: TickState, problem: HierarchyProblem) -> None: ...


def problem_for(tasks: Sequence[Task], n: int = 14) -> HierarchyProblem:
    """A problem with one level per distinct task level (or per sub-level of a task that has
    ``sublevels``), in order, and the tasks' constant rows."""
    levels: dict[str, list[int]] = {}  # name -> [level id, rows]
    last = 0
    for task in tasks:
        if task.level < last:
            raise InvalidInput(f"tasks must be given in priority order (level 1 first), got "
                               f"levels {[t.level for t in tasks]}")
        last = task.level
        subs = getattr(task, "sublevels", None) or ((str(task.level), task.size),)
        if sum(size for _, size in subs) != task.size:
            raise InvalidInput(f"the sublevels {subs} of a task of {task.size} rows do not add up")
        for name, size in subs:
            entry = levels.setdefault(name, [task.level, 0])
            entry[1] += size
    problem = HierarchyProblem(tuple(v[1] for v in levels.values()),
                               tuple(v[0] for v in levels.values()), n, tuple(levels))
    row = 0
    for task in tasks:  # rows that never change, written once
        init = getattr(task, "init_rows", None)
        if init is not None:
            init(problem, row)
        row += task.size
    return problem


def build_problem(state: TickState, tasks: Sequence[Task], limits: Sequence[Limit],
                  problem: HierarchyProblem | None = None) -> HierarchyProblem:
    """The problem of this tick: every task's rows at its level, the limits' bounds intersected.

    Args:
        state: the tick's kinematics, updated at this tick's q.
        tasks: in priority order (their ``level``), e.g. ``(cooperative, rates)``.
        limits: e.g. ``(joint_limits,)`` or ``(joint_limits, collision)``; several box limits
            are intersected, inequality-row limits set ``G``, ``h``.
        problem: a problem of this structure to write into (no allocation), e.g. the previous
            tick's; by default a new one (:func:`problem_for`).

    Returns:
        ``problem``, with ``A``, ``b`` (both rows of ``packed``), ``lb`` and ``ub`` written.
    """
    if problem is None:
        problem = problem_for(tasks, state.q.shape[0])
    row = 0
    for task in tasks:
        task.write(state, problem, row)
        row += task.size
    if row != problem.m:
        raise InvalidInput(f"the tasks have {row} rows; the problem has {problem.m}")
    if len(limits) == 1 and getattr(limits[0], "kind", "box") == "box":
        limits[0].write(state, problem)  # the common tick: one box limit
    else:
        boxes = 0
        for limit in limits:
            if getattr(limit, "kind", "box") == "rows":  # inequality rows: G, h
                limit.write(state, problem)
                continue
            if boxes == 0:
                limit.write(state, problem)
            else:  # several box limits: their intersection
                lb, ub = problem.lb.copy(), problem.ub.copy()
                limit.write(state, problem)
                np.maximum(problem.lb, lb, out=problem.lb)
                np.minimum(problem.ub, ub, out=problem.ub)
            boxes += 1
        if boxes == 0:
            problem.lb[:], problem.ub[:] = -np.inf, np.inf
    problem.synced = True
    return problem
