"""Back-end registry: names as qpsolvers names them, computed from what is installed."""

from __future__ import annotations

import importlib.util

from ..errors import SolverNotAvailable

__all__ = ["available_solvers", "make_backend", "FAST_PATHS", "QP_PATHS"]

# Solvers with a fast path (a solver object kept alive across ticks) and its module.
FAST_PATHS = {"daqp": "daqp", "proxqp": "proxsuite", "osqp": "osqp"}
QP_PATHS = ("fast", "generic")
_EXTRAS = {"quadprog": "pip install 'qpctrl[quadprog]' (GPL)",
           **{n: "pip install 'qpctrl[solvers]'" for n in ("proxqp", "osqp", "clarabel", "piqp")}}


def _has(module: str) -> bool:
    return importlib.util.find_spec(module) is not None


def available_solvers() -> list[str]:
    """Solver names that work here, the default (``daqp``) first.

    Every qpsolvers back-end installed is usable through the generic path; ``daqp``, ``proxqp``
    and ``osqp`` also have fast paths.
    """
    try:
        import qpsolvers

        names = set(qpsolvers.available_solvers)
    except ImportError:  # pragma: no cover - qpsolvers is a core dependency
        names = set()
    names |= {n for n, mod in FAST_PATHS.items() if _has(mod)}
    return sorted(names, key=lambda n: (n != "daqp", n))


def make_backend(name: str, path: str = "fast", time_limit: float = 0.01):
    """A back-end object with ``solve(problem) -> SolveResult`` and ``reset()``.

    Args:
        name: a solver name from :func:`available_solvers`.
        path: ``fast`` (native hierarchy / warm solver object where one exists, else generic) or
            ``generic`` (qpsolvers' ``solve_qp`` and the lexicographic sequence).
        time_limit: budget of one tick's solve [s]: iteration and time limits of the external
            solvers (see :func:`qpctrl.qp.qpsolvers_backend.budget_settings`); DAQP's own
            iteration limit already bounds it.

    Raises:
        SolverNotAvailable: unknown or uninstalled solver, or unknown path (names the choices).
    """
    if path not in QP_PATHS:
        raise SolverNotAvailable(f"unknown QP path {path!r}; accepted values: {', '.join(QP_PATHS)}")
    choices = available_solvers()
    if name not in choices:
        hint = f"; install it with {_EXTRAS[name]}" if name in _EXTRAS else ""
        raise SolverNotAvailable(f"unknown or uninstalled solver {name!r}; accepted values: "
                                 f"{', '.join(choices)}{hint}")
    if path == "fast":
        if name == "daqp":
            from .daqp_backend import DaqpHierarchy

            return DaqpHierarchy()
        if name == "proxqp":
            from .proxqp_backend import ProxqpWarm

            return ProxqpWarm(time_limit=time_limit)
        if name == "osqp":
            from .osqp_backend import OsqpWarm

            return OsqpWarm(time_limit=time_limit)
    from .qpsolvers_backend import QpsolversBackend

    return QpsolversBackend(name, time_limit)
