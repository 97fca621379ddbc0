"""Exceptions raised by qpctrl.

Every error qpctrl raises on purpose derives from :class:`QpctrlError`. Errors caused by the
caller's input (wrong shape, non-finite values, unknown names) also derive from ``ValueError`` so
that generic validation code can catch them.
"""

from __future__ import annotations

__all__ = [
    "QpctrlError",
    "InvalidInput",
    "ModelError",
    "SolverNotAvailable",
    "TaskFileError",
    "DeviceNotAvailable",
]


class QpctrlError(Exception):
    """Root of every error raised by qpctrl."""


class InvalidInput(QpctrlError, ValueError):
    """An argument has the wrong shape, a non-finite value, or an unknown name."""


class ModelError(QpctrlError, ValueError):
    """A robot model is unknown, unreadable, or does not describe a dual 7-DOF arm."""


class SolverNotAvailable(QpctrlError, ValueError):
    """A QP solver is unknown or not installed; the message names the choices and the extra."""


class TaskFileError(QpctrlError, ValueError):
    """A task file is malformed; the message names the file, the key and the line."""


class DeviceNotAvailable(QpctrlError):
    """A master device or its optional dependency is missing; the message says what to install."""
