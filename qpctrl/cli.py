"""The ``qpctrl`` command: run task files against the simulated slave.

    qpctrl run TASKFILE [--out DIR] [--solver NAME] [--viz | --no-viz] [--delay S]
    qpctrl slave TASKFILE --listen tcp/127.0.0.1:PORT [--out DIR] [--tls KEYDIR | --insecure]
    qpctrl master TASKFILE --connect tcp/127.0.0.1:PORT [--out DIR] [--device keyboard|gamepad|spacemouse]
                  [--tls KEYDIR | --insecure]
    qpctrl keys new KEYDIR [--host NAME ...]      (a CA, and a certificate and key per station)
    qpctrl keys add KEYDIR NAME                   (one more station, e.g. master-2)
    qpctrl demo [--out DIR]
    qpctrl tasks
    qpctrl --version

``run`` runs both stations in one process over the simulated link; ``slave`` and ``master`` run
them as two real-time processes over Zenoh (start the slave first). Every command accepts
``--no-progress``; ``--out`` must be a folder (checked before anything runs).

``run`` shows a progress bar, prints a summary table and writes ``log.npz``, ``summary.json``, the
PNG figures and ``replay.html`` to ``DIR`` (default ``out/<task name>/``). Exit status: 0 when every
check of the summary passed, 1 when one failed, 2 for a bad task file or argument (or an
endpoint that cannot be opened, or unusable keys); an interrupted ``run``, ``master`` or
``teleop`` writes its outputs and exits 130 (SIGINT) or 143 (SIGTERM). ``slave`` is a service:
SIGTERM or SIGINT is its clean stop (exit 0).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from .errors import QpctrlError

__all__ = ["main"]


def _parser() -> argparse.ArgumentParser:
    from importlib.metadata import PackageNotFoundError, version

    try:
        ver = version("qpctrl")
    except PackageNotFoundError:  # pragma: no cover - running from a source tree
        ver = "unknown"
    p = argparse.ArgumentParser(prog="qpctrl", description=__doc__.split("\n\n")[0])
    p.add_argument("--version", action="version", version=f"qpctrl {ver}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    run = sub.add_parser("run", help="run a task file against the simulated slave")
    run.add_argument("taskfile", help="a task file (.toml), or the name of one shipped in tasks/")
    _common(run)
    slave = sub.add_parser("slave", help="run the slave station (the robot) in real time over Zenoh")
    slave.add_argument("taskfile", help="a task file (.toml), or the name of one shipped in tasks/")
    slave.add_argument("--listen", default="tcp/127.0.0.1:7447", help="Zenoh endpoint to listen on")
    slave.add_argument("--key", default="qpctrl", help="key-expression prefix shared with the master")
    slave.add_argument("--out", type=Path, default=None, help="output folder (default out/<task>-slave/)")
    slave.add_argument("--max-time", type=float, default=None, help="stop after this long [s]")
    slave.add_argument("--no-progress", action="store_true", help="no progress output")
    _link_options(slave)
    master = sub.add_parser("master", help="run the master station (the operator) in real time over Zenoh")
    master.add_argument("taskfile", help="a task file (.toml), or the name of one shipped in tasks/")
    master.add_argument("--connect", default="tcp/127.0.0.1:7447", help="the slave's Zenoh endpoint")
    master.add_argument("--key", default="qpctrl", help="key-expression prefix shared with the slave")
    master.add_argument("--out", type=Path, default=None, help="output folder (default out/<task>/)")
    master.add_argument("--device", default=None, choices=("keyboard", "gamepad", "spacemouse"),
                        help="a live device instead of the task's [[master]] script")
    master.add_argument("--wait", type=float, default=30.0, help="wait this long for the slave [s]")
    master.add_argument("--no-progress", action="store_true", help="no progress bar")
    _link_options(master)
    keys = sub.add_parser("keys", help="make the stations' keys for a mutual-TLS link (--tls)")
    ksub = keys.add_subparsers(dest="keys_command", required=True, metavar="ACTION")
    knew = ksub.add_parser("new", help="a new CA, and a certificate and key for the slave and the master")
    knew.add_argument("keydir", type=Path, help="the folder to write (copy it to both stations)")
    knew.add_argument("--host", action="append", default=[],
                      help="a station's host name or IP address to put in the certificates (repeatable)")
    kadd = ksub.add_parser("add", help="sign a certificate for one more station with the folder's CA")
    kadd.add_argument("keydir", type=Path)
    kadd.add_argument("name", help="the station's name, e.g. master-2 (a master's starts with master)")
    kadd.add_argument("--host", action="append", default=[])
    for k in (knew, kadd):
        k.add_argument("--no-progress", action="store_true", help="accepted (nothing to show)")
    teleop = sub.add_parser("teleop", help="a live session with a device, both stations in one process; "
                                           "records the input as a [[master]] script")
    teleop.add_argument("taskfile", help="a task file (.toml), or the name of one shipped in tasks/")
    teleop.add_argument("--device", default="keyboard", choices=("keyboard", "gamepad", "spacemouse"))
    teleop.add_argument("--out", type=Path, default=None, help="output folder (default out/<task>-live/)")
    teleop.add_argument("--viz", action=argparse.BooleanOptionalAction, default=True,
                        help="show the session in a Meshcat viewer (127.0.0.1 only)")
    teleop.add_argument("--max-time", type=float, default=None,
                        help="stop after this long after the grasp [s] (default: until the operator quits)")
    teleop.add_argument("--no-progress", action="store_true", help="no status line")
    demo = sub.add_parser("demo", help="run the paper's Sec. VI scenario headless "
                                       "(tasks/singularity_avoidance.toml)")
    demo.add_argument("--out", type=Path, default=None, help="output folder (default out/<task>/)")
    demo.add_argument("--solver", default=None, help="QP solver")
    demo.add_argument("--no-progress", action="store_true", help="no progress bar")
    tasks = sub.add_parser("tasks", help="list the shipped task files")
    tasks.add_argument("--no-progress", action="store_true", help="accepted (nothing to show)")
    return p


def _link_options(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("--tls", type=Path, default=None, metavar="KEYDIR",
                   help="mutual TLS with the keys of `qpctrl keys new KEYDIR` (endpoint tls/HOST:PORT)")
    g.add_argument("--insecure", action="store_true",
                   help="allow a cleartext tcp/ endpoint off loopback (recorded in the summary)")


def _keys(args: argparse.Namespace) -> int:
    from .teleop.security import add_station, make_keys

    if args.keys_command == "new":
        files = make_keys(args.keydir, tuple(args.host))
    else:
        files = add_station(args.keydir, args.name, tuple(args.host))
    print(f"wrote {', '.join(f.name for f in files)} in {args.keydir}/ (copy the folder to the "
          "stations; keep ca.key off them)")
    return 0


def check_out_dir(out: Path) -> None:
    """Refuse an output folder that cannot be one, before anything runs."""
    from .errors import InvalidInput

    if out.exists() and not out.is_dir():
        raise InvalidInput(f"--out {out} is a file, not a folder; give a folder for the outputs")
    parent = next((p for p in [out, *out.parents] if p.exists()), None)
    if parent is not None and not parent.is_dir():
        raise InvalidInput(f"--out {out}: {parent} is a file, not a folder")


def _two_process_task(taskfile: str, live: bool = False):  # noqa: ANN202
    """Any task file as the stations' task (a Sec. V file: its timeline plays the operator)."""
    from .errors import InvalidInput
    from .io.taskfile import load_task
    from .teleop.scenario import from_timeline_task, is_teleop_task, load_teleop_task

    if is_teleop_task(taskfile):
        return load_teleop_task(taskfile)
    if live:
        raise InvalidInput(f"{taskfile}: a [[timeline]] (Sec. V) file has no operator to replace; "
                           "qpctrl teleop takes teleoperation files ([teleop] and [[master]])")
    return from_timeline_task(load_task(taskfile))


def _slave(args: argparse.Namespace) -> int:
    from .teleop.runtime import run_slave

    task = _two_process_task(args.taskfile)
    out = args.out if args.out is not None else Path("out") / f"{task.name}-slave"
    check_out_dir(out)
    if not args.no_progress:
        print(f"qpctrl slave: {task.name}, listening on {args.listen}; Ctrl-C to stop", file=sys.stderr)
    s = run_slave(task, args.listen, out, key=args.key, max_time=args.max_time, tls=args.tls,
                  insecure=args.insecure)
    print(f"slave stopped ({s['stopped']}) after {s['ticks']} ticks; SAFE_HOLD spans: "
          f"{len(s['safe_hold'])}; refused messages: {s['refused']['total']}; outputs in {out}/: "
          "log.npz, summary.json")
    return 0


def _teleop(args: argparse.Namespace) -> int:
    from .teleop.devices import open_device
    from .teleop.runtime import run_teleop_live
    from .teleop.scenario import summary_lines

    task = _two_process_task(args.taskfile, live=True)
    out = args.out if args.out is not None else Path("out") / f"{task.name}-live"
    check_out_dir(out)
    device = open_device(args.device)
    if args.device == "keyboard":
        from .teleop.devices.keyboard import KeyboardMaster

        print("keys:\n" + (KeyboardMaster.__doc__ or "").split("=========  ", 1)[1].split("\n\n")[0]
              .split("\n", 1)[1].rsplit("\n", 1)[0], flush=True)
    scene, on_tick = None, None
    if args.viz:
        try:
            from .viz import Scene
        except ImportError as err:
            print(f"qpctrl: no viewer ({err}); running without it", file=sys.stderr)
        else:
            from .robot import load_robot

            scene = Scene(load_robot(task.model), live=True, threshold=task.config.threshold)
            print(f"viewer: {scene.url}", flush=True)
            dial = _preview_dial(scene, task.config.threshold)

            def on_tick(s) -> None:  # noqa: ANN001
                scene.update(s.t, _viz_phase(s.phase.name), s.q_virtual, s.slave.read()[0], s.q_ghost,
                             s.slave.object_pose(), s.log["w_virtual"][-1])
                if dial is not None:
                    dial.update(s)

    def status(s) -> None:  # noqa: ANN001
        if not args.no_progress:
            w = s.log["w_virtual"][-1]
            print(f"\rt = {s.t:6.1f} s  {s.phase.name:<12} w = {w[0]:.3f} / {w[1]:.3f}", end="",
                  file=sys.stderr, flush=True)

    try:
        summary = run_teleop_live(task, device, out, max_time=args.max_time, on_tick=on_tick,
                                  status=status)
    finally:
        device.close()
        if scene is not None:
            scene.close()
    print(file=sys.stderr)
    summary.pop("_session")
    _replay_teleop(summary, task, out)
    print("\n".join(summary_lines(summary)))
    print(f"outputs in {out}/ (replay the session: qpctrl run {summary['recorded_script']})")
    return _signal_exit(summary.get("stopped", ""), 0)


def _master(args: argparse.Namespace) -> int:
    from .teleop.runtime import run_master
    from .teleop.scenario import summary_lines

    task = _two_process_task(args.taskfile)
    out = args.out if args.out is not None else Path("out") / task.name
    check_out_dir(out)
    device = None
    if args.device is not None:
        from .teleop.devices import open_device

        device = open_device(args.device)
    bar, stepper = None, None
    if not args.no_progress:
        from tqdm import tqdm

        from .io.progress import sim_time_stepper

        bar = tqdm(total=round(task.config.grasp_duration + task.duration, 2), unit="s",
                   bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} s [{elapsed}<{remaining}]")
        stepper = sim_time_stepper(bar)
    from .teleop.runtime import Interrupted

    interrupted = None
    try:
        s = run_master(task, args.connect, out, device=device, key=args.key, wait=args.wait,
                       progress=stepper, tls=args.tls, insecure=args.insecure)
    except Interrupted as err:
        if err.summary is None:
            raise
        s, interrupted = err.summary, err
    finally:
        if bar is not None:
            bar.close()
        if device is not None:
            device.close()
    s.pop("_session")
    _replay_teleop(s, task, out)
    if task.source is not None:  # a Sec. V file: its own summary
        from .io.telemetry import summary_table

        print(summary_table(s))
    else:
        print("\n".join(summary_lines(s)))
    print(f"outputs in {out}/")
    if interrupted is not None:
        return 128 + interrupted.signum  # interrupted, outputs written
    return 0 if s["passed"] else 1


def _signal_exit(stopped: str, code: int) -> int:
    """128 + the signal's number when ``stopped`` names one ("signal SIGTERM"), else ``code``."""
    import signal

    if str(stopped).startswith("signal "):
        return 128 + int(getattr(signal, str(stopped).split()[1], signal.SIGINT))
    return code


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, default=None, help="output folder (default out/<task>/)")
    p.add_argument("--solver", default=None,
                   help="QP solver, overriding the task file (daqp, proxqp, osqp, quadprog, "
                        "clarabel, piqp)")
    p.add_argument("--viz", action=argparse.BooleanOptionalAction, default=False,
                   help="show the run live in a Meshcat viewer (127.0.0.1 only)")
    p.add_argument("--delay", type=float, default=None, help="link delay [s], overriding the task file")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _run(taskfile: str, out: Path | None, solver: str | None, viz: bool, delay: float | None,
         progress: bool = True) -> int:
    from .io.figures import write_figures
    from .io.progress import sim_time_stepper
    from .io.taskfile import KNOWN_SOLVERS, load_task
    from .io.telemetry import summarize, summary_table, write_log, write_summary
    from .sim.experiment import run_task
    from .teleop.scenario import is_teleop_task

    if solver is not None and solver not in KNOWN_SOLVERS:
        print(f"qpctrl: unknown solver {solver!r}; accepted: {', '.join(KNOWN_SOLVERS)}",
              file=sys.stderr)
        return 2
    from .qp.kernel import is_cached

    if not is_cached():
        print("qpctrl: compiling the control kernels (first run after an install, ~15 s)",
              file=sys.stderr)
    if is_teleop_task(taskfile):
        return _run_teleop(taskfile, out, solver, viz, delay, progress)
    task = load_task(taskfile)
    if delay is not None:
        if delay < 0:
            print(f"qpctrl: --delay must be >= 0 [s], got {delay}", file=sys.stderr)
            return 2
        task = dataclasses.replace(task, delay=delay)
    if solver is not None:
        task = dataclasses.replace(task, control=dataclasses.replace(task.control, solver=solver))
    out_dir = Path(out) if out is not None else Path("out") / task.name
    check_out_dir(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)

    scene = None
    on_tick = None
    if viz:
        try:
            from .viz import Scene
        except ImportError as err:
            print(f"qpctrl: --viz needs the Meshcat viewer (qpctrl.viz), which cannot be imported "
                  f"here ({err}); running without it. Install meshcat, or run with --no-viz.",
                  file=sys.stderr)
        else:
            from .robot import load_robot

            scene = Scene(load_robot(task.model), live=True,
                          threshold=task.thresholds.manipulability)
            print(f"viewer: {scene.url}")

            def on_tick(t, phase, q_v, q_s, obj, w):  # noqa: ANN001
                scene.update(t, _viz_phase(phase), q_v, q_s, object_pose=obj, manipulability=w)

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=round(task.duration, 3), unit="sim s", desc=task.name,
                   bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} sim s "
                              "[{elapsed}<{remaining}]")
    try:
        result = run_task(task, solver=task.control.solver, faults=task.faults,
                          crash_log=out_dir / "log.npz",
                          progress=sim_time_stepper(bar) if bar is not None else None, on_tick=on_tick)
    finally:
        if bar is not None:
            bar.update(max(bar.total - bar.n, 0.0))
            bar.close()
        if scene is not None:
            scene.close()
    log = result.log
    log["solver"] = __import__("numpy").array(task.control.solver)
    summary = summarize(log, task, result.wall_time)
    files = [write_log(log, out_dir / "log.npz"), write_summary(summary, out_dir / "summary.json")]
    files += write_figures(log, out_dir, summary)
    replay = _replay(log, task, out_dir)
    if replay is not None:
        files.append(replay)
    print(summary_table(summary))
    print(f"outputs in {out_dir}/: " + ", ".join(f.name for f in files))
    return 0 if summary["passed"] else 1


def _run_teleop(taskfile: str, out: Path | None, solver: str | None, viz: bool,
                delay: float | None, progress: bool) -> int:
    """A teleoperation task file (``[teleop]``, the paper's Sec. VI): the whole phase machine."""
    from .robot import load_robot
    from .teleop.scenario import load_teleop_task, run_teleop_task, summary_lines

    task = load_teleop_task(taskfile)
    if delay is not None:
        if delay < 0:
            print(f"qpctrl: --delay must be >= 0 [s], got {delay}", file=sys.stderr)
            return 2
        task = dataclasses.replace(task, config=dataclasses.replace(task.config, delay=delay))
    out_dir = Path(out) if out is not None else Path("out") / task.name
    check_out_dir(out_dir)
    robot = load_robot(task.model)
    scene, on_tick = None, None
    if viz:
        try:
            from .viz import Scene
        except ImportError as err:
            print(f"qpctrl: --viz needs qpctrl.viz ({err}); running without it.", file=sys.stderr)
        else:
            scene = Scene(robot, live=True, threshold=task.config.threshold)
            print(f"viewer: {scene.url}")
            dial = _preview_dial(scene, task.config.threshold)

            def on_tick(s) -> None:  # noqa: ANN001
                if dial is not None:
                    dial.update(s)
                scene.update(s.t, _viz_phase(s.phase.name), s.q_virtual, s.slave.read()[0], s.q_ghost,
                             s.slave.object_pose(), s.log["w_virtual"][-1])
    try:
        summary = run_teleop_task(task, out_dir, solver=solver, progress=progress, on_tick=on_tick)
    finally:
        if scene is not None:
            scene.close()
    log = summary.pop("_log")
    summary.pop("_session")
    files = [out_dir / "log.npz", out_dir / "summary.json"] + [Path(f) for f in summary["figures"]]
    summary["_log"] = log
    replay = _replay_teleop(summary, task, out_dir)
    if replay is not None:
        files.append(replay)
    print("\n".join(summary_lines(summary)))
    print(f"outputs in {out_dir}/: " + ", ".join(f.name for f in files))
    return 0 if summary["passed"] else 1


def _preview_dial(scene, threshold: float):  # noqa: ANN001, ANN202
    """The self-motion dial shown in PREVIEW, or None where it cannot be drawn (another robot)."""
    try:
        from .viz.dial import PreviewDial

        return PreviewDial(scene, threshold)
    except Exception as err:  # noqa: BLE001 - the viewer runs without the dial
        print(f"qpctrl: no self-motion dial in the viewer ({err})", file=sys.stderr)
        return None


def _viz_phase(phase: str) -> str:
    """The viewer's phase for a runner phase (the grasp shows as HOLD: nothing moves)."""
    return "HOLD" if phase == "grasp" else phase.upper()


def _replay_teleop(summary: dict, task, out_dir: Path) -> Path | None:  # noqa: ANN001
    """replay.html of a teleoperation log (``summary["_log"]``, popped here)."""
    log = summary.pop("_log", None)
    if log is None:
        import numpy as np

        with np.load(out_dir / "log.npz") as z:
            log = {k: z[k] for k in z.files}
    return _write_replay(log, task.model, task.config.threshold, f"qpctrl replay: {task.name}", out_dir)


def _replay(log: dict, task, out_dir: Path) -> Path | None:  # noqa: ANN001
    """replay.html of a Sec. V run."""
    return _write_replay(log, task.model, task.thresholds.manipulability, f"qpctrl replay: {task.name}",
                         out_dir)


def _write_replay(log: dict, model: str, threshold: float, title: str, out_dir: Path) -> Path | None:
    """The one replay writer: a self-contained replay.html of any run's log."""
    import numpy as np

    try:
        from .viz import write_replay
    except ImportError as err:
        print(f"qpctrl: replay.html skipped: the Meshcat viewer (qpctrl.viz) cannot be imported "
              f"({err})", file=sys.stderr)
        return None
    from .robot import load_robot

    obj = log["object_slave"]
    return write_replay(out_dir / "replay.html", load_robot(model), log["t"],
                        [_viz_phase(str(p)) for p in log["phase"]], log["q_virtual"],
                        q_slave=log["q_slave"], q_ghost=log.get("q_ghost"),
                        object_pose=obj if np.all(np.isfinite(obj)) else None,
                        manipulability=log["w_virtual"], title=title, threshold=threshold)


_SIGNAL: list[int] = []  # the signal that interrupted a one-process run


def _sigterm_as_interrupt(signum: int, frame: object) -> None:
    _SIGNAL.append(signum)
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    import signal

    args = _parser().parse_args(argv)
    # SIGTERM ends a run like Ctrl-C; the stations' loops take it over with their own handler
    # (outputs written), this one covers their start-up (loading, opening the link)
    if args.command in ("run", "demo", "slave", "master", "teleop"):
        signal.signal(signal.SIGTERM, _sigterm_as_interrupt)
    from .teleop.runtime import Interrupted

    try:
        return _main(args)
    except KeyboardInterrupt:
        if args.command == "slave":  # a service: stopped before its loop began, a clean stop
            print("qpctrl slave: stopped while starting", file=sys.stderr)
            return 0
        print("qpctrl: interrupted (the ticks run so far are in log.npz)", file=sys.stderr)
        return 128 + (_SIGNAL[-1] if _SIGNAL else signal.SIGINT)
    except Interrupted as err:  # before the session began: nothing but the log to write
        print(f"qpctrl: interrupted by {err} (the ticks run so far are in log.npz)", file=sys.stderr)
        return 128 + err.signum


def _main(args: argparse.Namespace) -> int:
    try:
        if args.command == "slave":
            return _slave(args)
        if args.command == "master":
            return _master(args)
        if args.command == "teleop":
            return _teleop(args)
        if args.command == "run":
            return _run(args.taskfile, args.out, args.solver, args.viz, args.delay,
                        progress=not args.no_progress)
        if args.command == "demo":
            print("qpctrl demo: the paper's Sec. VI singularity avoidance "
                  "(tasks/singularity_avoidance.toml), headless")
            return _run("singularity_avoidance", args.out, args.solver, False, None,
                        progress=not args.no_progress)
        if args.command == "keys":
            return _keys(args)
        if args.command == "tasks":
            from ._paths import tasks_dir

            for p in sorted(tasks_dir().glob("*.toml")):
                print(p)
            return 0
    except QpctrlError as err:
        print(f"qpctrl: {err}", file=sys.stderr)
        return 2
    return 2


if __name__ == "__main__":
    sys.exit(main())
