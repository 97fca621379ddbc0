"""Where the shipped models and task files live (repository checkout or installed wheel)."""

from __future__ import annotations

from pathlib import Path

_PACKAGE = Path(__file__).resolve().parent


def _data_dir(name: str) -> Path:
    installed = _PACKAGE / "_data" / name  # wheel: force-included by pyproject.toml
    if installed.is_dir():
        return installed
    return _PACKAGE.parent / name  # editable install / source checkout


def models_dir() -> Path:
    """The folder holding one sub-folder per robot model."""
    return _data_dir("models")


def tasks_dir() -> Path:
    """The folder holding the shipped task files."""
    return _data_dir("tasks")
