"""Progress bars over simulated time."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

__all__ = ["sim_time_stepper"]


def sim_time_stepper(bar: Any) -> Callable[[float], None]:
    """``dt -> bar.update(dt)`` for a tqdm bar over simulated time [s], never past its total.

    The ticks' dt add up to a hair over the run's duration (rounding), which tqdm reports with
    a warning at the end of every run.
    """
    def step(dt: float) -> None:
        bar.update(min(dt, max(bar.total - bar.n, 0.0)))
    return step
