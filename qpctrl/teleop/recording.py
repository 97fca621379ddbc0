"""Recording a live session as a task file whose ``[[master]]`` script ``qpctrl run`` replays.

The master station keeps every tick's :class:`~qpctrl.teleop.master.MasterInput` with its master
time (from the end of the grasp). :func:`script_from_inputs` turns that into
:class:`~qpctrl.teleop.devices.ScriptedMaster` segments (a segment per change of the object
twist or the master-arm z-forces, the lever at every change, one entry per select or resume
press), and :func:`write_recorded_task` writes the source task file's tables with that script and
the session's length. Replayed, the script gives the station the same input at every tick, so the
run reaches the same phases and the same final configuration.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from .master import MasterInput

__all__ = ["script_from_inputs", "write_recorded_task", "dumps_toml"]


def script_from_inputs(inputs: list[tuple[float, MasterInput]], dt: float) -> list[dict[str, Any]]:
    """``[[master]]`` segments reproducing ``inputs`` (``(tau [s], input)`` per tick, tau >= 0).

    Only the ticks after the grasp count (during the grasp the station ignores the device): the
    entries before the last one at ``tau == 0`` are dropped.
    """
    start = 0
    for k, (tau, _) in enumerate(inputs):
        if tau <= 0.0:
            start = k
    rows = inputs[start:]
    segs: list[dict[str, Any]] = []
    if not rows:
        return segs

    def vec(inp: MasterInput, key: str) -> tuple[float, ...]:
        if key == "object_twist":
            return tuple(float(x) for x in inp.object_twist)
        return (float(inp.forces[0, 2]), float(inp.forces[1, 2]))

    for key in ("object_twist", "force_z"):
        current: tuple[float, ...] | None = None
        t0 = 0.0
        for tau, inp in rows:
            v = vec(inp, key)
            if v != current:
                if current is not None and any(current):
                    segs.append({"t": t0, "until": tau, key: list(current)})
                current, t0 = v, tau
        if current is not None and any(current):
            segs.append({"t": t0, "until": rows[-1][0] + dt, key: list(current)})
    lever: bool | None = None
    for tau, inp in rows:
        if inp.lever_up != lever:
            lever = inp.lever_up
            segs.append({"t": tau, "lever": "up" if lever else "down"})
        if inp.select:
            segs.append({"t": tau, "select": True})
        if inp.resume:
            segs.append({"t": tau, "resume": True})
        if inp.suggest:
            segs.append({"t": tau, "suggest": True})
    segs.sort(key=lambda s: s["t"])  # stable: same-time entries keep their order
    return segs


def write_recorded_task(path: Path, source: Path, script: list[dict[str, Any]], duration: float,
                        name: str | None = None) -> Path:
    """Write ``source``'s tables with ``script`` as its ``[[master]]`` and ``duration`` [s]
    (a relative ``[robot] model`` spec path made absolute: it was relative to ``source``)."""
    doc = tomllib.loads(Path(source).read_text())
    doc["master"] = script
    model = doc.get("robot", {}).get("model")
    if isinstance(model, str) and model.endswith(".toml") and not Path(model).is_absolute():
        # a spec path is relative to its task file: the recorded file (elsewhere) names it in full
        doc["robot"]["model"] = str((Path(source).resolve().parent / model).resolve())
    doc.setdefault("teleop", {})["duration"] = float(duration)
    if name is not None:
        doc.setdefault("task", {})["name"] = name
    header = (f"# Recorded by `qpctrl teleop` from {Path(source).name}: the operator's input as a\n"
              "# [[master]] script. `qpctrl run` on this file replays the session.\n\n")
    path.write_text(header + dumps_toml(doc))
    return path


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        r = repr(v)
        return r if any(c in r for c in ".en") else r + ".0"
    if isinstance(v, np.generic):
        return _value(v.item())
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def dumps_toml(doc: dict[str, Any]) -> str:
    """A task-file document (tables of scalars and lists, arrays of tables) as TOML text."""
    lines: list[str] = []
    for k, v in doc.items():
        if not isinstance(v, dict | list) or (isinstance(v, list) and not (v and isinstance(v[0], dict))):
            lines.append(f"{k} = {_value(v)}")
    for k, v in doc.items():
        if isinstance(v, dict):
            lines.append(f"\n[{k}]")
            for kk, vv in v.items():
                lines.append(f"{kk} = {_value(vv)}")
    for k, v in doc.items():
        if isinstance(v, list) and v and isinstance(v[0], dict):
            for row in v:
                lines.append(f"\n[[{k}]]")
                for kk, vv in row.items():
                    lines.append(f"{kk} = {_value(vv)}")
    return "\n".join(lines).lstrip("\n") + "\n"
