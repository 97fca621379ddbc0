"""The one output writer of every run: log.npz, summary.json, session.mcap, the figures, replay.html.

Every command that runs a session (``qpctrl run`` of either kind of task file, ``qpctrl master``,
``qpctrl slave``, ``qpctrl teleop``) hands its outputs to :func:`write_run_outputs`, which writes
them into the output folder in this order:

1. ``log.npz`` (the run's columns) and 2. ``summary.json`` (its figures and checks): first, so a
   failure of anything after them never costs them;
3. ``session.mcap`` (the ``mcap`` extra), then any extra files of the run (``recorded.toml``),
   the PNG figures (matplotlib) and ``replay.html`` (the ``viz`` extra);
4. ``summary.json`` again, now naming the figures and every output written or failed
   (``"outputs": {"written": [...], "failed": {name: reason}}``).

Each output is written **atomically**: into a staging folder inside the output folder, then
renamed over its final name (``os.replace``, one file system), so a reader never sees half a
file and a failed rewrite leaves the previous file whole. A failure of one output (a full disk,
a file-size limit, a missing optional extra, a figure that cannot be drawn) is logged on the
``qpctrl`` logger and named in the result, never raised: the others are still written.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import tempfile
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["Output", "OutputResult", "write_outputs", "write_run_outputs", "npz_output", "json_output",
           "mcap_output", "replay_output", "public_summary"]

_log = logging.getLogger("qpctrl")


@dataclass(frozen=True)
class Output:
    """One output of a run.

    Attributes:
        name: what the result calls it: the file's name (``"log.npz"``), or a set's
            (``"figures"``).
        write: ``write(folder)`` writes the output's file(s) into ``folder`` (a staging folder)
            and returns the path, a list of paths or None (nothing to write: not a failure).
    """

    name: str
    write: Callable[[Path], Path | Sequence[Path] | None]


@dataclass
class OutputResult:
    """What :func:`write_outputs` wrote.

    Attributes:
        out_dir: the output folder.
        written: the files written, in order, at their final place.
        failed: output name -> the reason (the exception's type and message).
    """

    out_dir: Path
    written: list[Path] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)

    def path(self, name: str) -> Path | None:
        """The written file called ``name`` (None: not written)."""
        return next((p for p in self.written if p.name == name), None)

    def as_dict(self) -> dict[str, Any]:
        """The summary's ``"outputs"`` entry: file names written and the failures."""
        return {"written": [p.name for p in self.written], "failed": dict(self.failed)}

    def extend(self, other: OutputResult) -> None:
        self.written += other.written
        self.failed.update(other.failed)


def _write_one(out_dir: Path, output: Output) -> list[Path]:
    """Write ``output`` into a staging folder of ``out_dir`` and rename its files into place."""
    stage = Path(tempfile.mkdtemp(prefix=f".{output.name}.", suffix=".partial", dir=out_dir))
    try:
        made = output.write(stage)
        paths = [] if made is None else [Path(made)] if isinstance(made, str | os.PathLike) else \
            [Path(p) for p in made]
        final = []
        for p in paths:
            if p.parent.resolve() != stage.resolve():
                raise RuntimeError(f"{output.name} wrote {p} outside its staging folder")
            target = out_dir / p.name
            os.replace(p, target)
            final.append(target)
        return final
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def write_outputs(out_dir: Path, outputs: Iterable[Output]) -> OutputResult:
    """Write each output atomically into ``out_dir``, in order; a failure is logged and named in
    the result, and the next outputs are still written. Never raises for an output's fault."""
    out_dir = Path(out_dir)
    result = OutputResult(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        reason = f"{type(err).__name__}: {err}"
        _log.error("no outputs written: cannot make %s (%s)", out_dir, reason)
        result.failed.update({o.name: reason for o in outputs})
        return result
    for output in outputs:
        try:
            result.written += _write_one(out_dir, output)
        except Exception as err:  # noqa: BLE001 - one output never costs the others
            reason = f"{type(err).__name__}: {err}"
            result.failed[output.name] = reason
            level = logging.INFO if isinstance(err, ImportError) else logging.WARNING
            _log.log(level, "%s not written in %s: %s", output.name, out_dir, reason)
    return result


# ------------------------------------------------------------------------------------------------
# the outputs of a run


def npz_output(log: dict[str, np.ndarray], name: str = "log.npz") -> Output:
    """``log.npz``: the run's columns (:mod:`qpctrl.io.telemetry`), compressed."""
    def write(folder: Path) -> Path:
        path = folder / name
        with open(path, "wb") as f:  # a file object: numpy adds no ".npz" of its own
            np.savez_compressed(f, **log)  # type: ignore[arg-type]
        return path

    return Output(name, write)


def _json_default(x: Any) -> Any:
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)  # a path, an enum: its text (the summary is for reading)


def public_summary(summary: dict[str, Any]) -> dict[str, Any]:
    """The summary as written: without the in-memory entries (``_log``, ``_session``, ...)."""
    return {k: v for k, v in summary.items() if not str(k).startswith("_")}


def json_output(summary: dict[str, Any], name: str = "summary.json") -> Output:
    """``summary.json``: the summary (its ``_``-prefixed in-memory entries left out)."""
    def write(folder: Path) -> Path:
        path = folder / name
        path.write_text(json.dumps(public_summary(summary), indent=2, default=_json_default) + "\n")
        return path

    return Output(name, write)


def mcap_output(log: dict[str, np.ndarray], session_log: dict[str, np.ndarray] | None = None) -> Output:
    """``session.mcap`` (ROS 2 messages, :mod:`qpctrl.io.mcap_writer`; the ``mcap`` extra):
    ``log``'s columns over ``session_log``'s (a Sec. V run's station log: wrist sensors, ghost)."""
    def write(folder: Path) -> Path:
        from .mcap_writer import write_session_mcap

        return write_session_mcap({**(session_log or {}), **log}, folder / "session.mcap")

    return Output("session.mcap", write)


def replay_output(log: dict[str, np.ndarray], model: str, threshold: float, title: str,
                  force_setpoint: float = 50.0, force_band: float = 5.0) -> Output:
    """``replay.html``: a self-contained replay of any run's log (the ``viz`` extra).

    Args:
        log: a run's columns (a Sec. V log or a station log); model: the robot model;
        threshold: the manipulability threshold [m, rad]; force_setpoint, force_band: the
        internal-force panel's setpoint and band [N].
    """
    def write(folder: Path) -> Path:
        try:
            from ..viz import write_replay
        except ImportError as err:
            raise ImportError(f"replay.html needs the Meshcat viewer, the viz extra "
                              f"(pip install 'qpctrl[viz]'): {err}") from err
        from ..robot import load_robot

        obj = log["object_slave"]
        rj = log.get("redundant_joints")
        if rj is None and "redundant_index" in log:  # a Sec. V log: one joint per arm for the run
            rj = np.tile(np.asarray(log["redundant_index"]), (len(log["t"]), 1))
        phases = ["HOLD" if str(p) == "grasp" else str(p).upper() for p in log["phase"]]
        return write_replay(folder / "replay.html", load_robot(model), log["t"], phases, log["q_virtual"],
                            q_slave=log["q_slave"], q_ghost=log.get("q_ghost"),
                            object_pose=obj if np.all(np.isfinite(obj)) else None,
                            manipulability=log["w_virtual"], title=title, threshold=threshold,
                            internal_force=log["h_r"][:, 0] if "h_r" in log else None,
                            redundant_joints=rj, force_setpoint=force_setpoint, force_band=force_band)

    return Output("replay.html", write)


def write_run_outputs(out_dir: Path, log: dict[str, np.ndarray], summary: dict[str, Any], *,
                      session_log: dict[str, np.ndarray] | None = None, mcap: bool = True,
                      figures: Sequence[Output] = (), extra: Sequence[Output] = (),
                      replay: Output | None = None) -> OutputResult:
    """Write a run's outputs into ``out_dir`` (the module's order; each atomically).

    ``summary`` gets ``"figures"`` (the figure files written, as paths) and ``"outputs"``
    (:meth:`OutputResult.as_dict`), in memory and in the final ``summary.json``; ``figures`` are
    the figure writers (each may write several PNGs), ``extra`` the run's other files
    (``recorded.toml``). Returns what was written and what failed; never raises for an output.
    """
    out_dir = Path(out_dir)
    first = [npz_output(log), json_output(summary)] + ([mcap_output(log, session_log)] if mcap else [])
    result = write_outputs(out_dir, first + list(extra))
    pictures = write_outputs(out_dir, figures)
    result.extend(pictures)
    if replay is not None:
        result.extend(write_outputs(out_dir, [replay]))
    summary["figures"] = [str(p) for p in pictures.written]
    summary["outputs"] = result.as_dict()
    # the summary again, naming what was written; the first one stands if this one fails
    last = write_outputs(out_dir, [json_output(summary)])
    if last.failed:
        result.failed["summary.json (final)"] = last.failed["summary.json"]
        summary["outputs"] = result.as_dict()
    return result
