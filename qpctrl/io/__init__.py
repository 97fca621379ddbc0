"""Task files, run telemetry and figures."""

from __future__ import annotations

from .taskfile import Segment, Task, find_task, load_task

__all__ = ["Segment", "Task", "find_task", "load_task"]
