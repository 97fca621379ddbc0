"""The ``qpctrl`` command: run task files against the simulated slave.

    qpctrl run TASKFILE [--out DIR] [--solver NAME] [--viz [--fast] [--viz-close]] [--delay S] [--foxglove]
    qpctrl slave TASKFILE --listen tcp/127.0.0.1:PORT [--out DIR] [--tls KEYDIR | --insecure]
    qpctrl master TASKFILE --connect tcp/127.0.0.1:PORT [--out DIR] [--device keyboard|gamepad|spacemouse]
                  [--tls KEYDIR | --insecure]
    qpctrl keys new KEYDIR [--host NAME ...]      (a CA, and a certificate and key per station)
    qpctrl keys add KEYDIR NAME                   (one more station, e.g. master-2)
    qpctrl demo [--out DIR]
    qpctrl tasks
    qpctrl robot new NAME --urdf MODEL [--arms TIP1,TIP2] [--base FRAME]
    qpctrl robot check NAME
    qpctrl task new NAME --kind redundancy|singularity [--out FILE]
    qpctrl --version

``run`` runs both stations in one process over the simulated link; ``slave`` and ``master`` run
them as two real-time processes over Zenoh (start the slave first). Every command accepts
``--no-progress``; ``--out`` must be a folder (checked before anything runs).

``run`` shows a progress bar, prints a summary table and writes ``log.npz``, ``session.mcap``,
``summary.json``, the PNG figures and ``replay.html`` to ``DIR`` (default ``out/<task name>/``).
With ``--viz`` it runs in real time (``--fast``: as fast as it can) and keeps the viewer open
after the run until Ctrl-C (``--viz-close``: close it with the run). Exit status: 0 when every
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
    teleop.add_argument("--viz-close", action="store_true",
                        help="close the viewer when the session ends (default: keep it open "
                             "until Ctrl-C)")
    teleop.add_argument("--no-progress", action="store_true", help="no status line")
    demo = sub.add_parser("demo", help="run the paper's Sec. VI scenario headless "
                                       "(tasks/singularity_avoidance.toml)")
    demo.add_argument("--out", type=Path, default=None, help="output folder (default out/<task>/)")
    demo.add_argument("--solver", default=None, help="QP solver")
    demo.add_argument("--no-progress", action="store_true", help="no progress bar")
    tasks = sub.add_parser("tasks", help="list the shipped task files")
    tasks.add_argument("--no-progress", action="store_true", help="accepted (nothing to show)")
    _authoring_parsers(sub)
    return p


def _authoring_parsers(sub: argparse._SubParsersAction) -> None:
    """``qpctrl robot new|check`` and ``qpctrl task new`` (qpctrl.authoring)."""
    robot = sub.add_parser("robot", help="bring your own robot: write a spec from a URDF, check a spec")
    rsub = robot.add_subparsers(dest="robot_command", required=True, metavar="ACTION")
    new = rsub.add_parser("new", help="write models/NAME/NAME.toml and a README from a URDF")
    new.add_argument("name", help="the robot's name (letters, digits, _ and -)")
    new.add_argument("--urdf", required=True, help="a URDF path or a package:// URL (example-robot-data)")
    new.add_argument("--arms", default=None, help="TIP1,TIP2: the arms' tip links (default: the two "
                                                  "longest chains)")
    new.add_argument("--base", default=None, help="a link the arms hang below (joints above it are locked)")
    new.add_argument("--hand", default=None, help="HAND1,HAND2: the arms' grip links (default: a "
                                                  "tool/TCP/grasp link below each flange)")
    new.add_argument("--lock", action="append", default=[], metavar="JOINT=VALUE",
                     help="a value for a joint outside the arms [rad or m]; repeatable")
    new.add_argument("--object-size", default=None, help="LX,LY,LZ of the box [m] (default 0.4,0.1,0.1)")
    new.add_argument("--spacing", type=float, default=0.7,
                     help="a single-arm URDF: the two copies' bases this far apart along y [m]")
    new.add_argument("--models-dir", type=Path, default=None,
                     help="where to write NAME/ (default: the models folder qpctrl loads by name)")
    new.add_argument("--force", action="store_true", help="overwrite an existing spec")
    check = rsub.add_parser("check", help="what to know about a robot before a run; exit 1 if it cannot "
                                          "do the paper's tasks")
    check.add_argument("name", help="a robot name (models/NAME/NAME.toml) or a spec path")
    check.add_argument("--no-sim", action="store_true", help="skip building the simulated slave")
    task = sub.add_parser("task", help="write a task file tuned to a robot on its kinematic twin")
    tsub = task.add_subparsers(dest="task_command", required=True, metavar="ACTION")
    tnew = tsub.add_parser("new", help="write the Sec. V (redundancy) or Sec. VI (singularity) task")
    tnew.add_argument("name", help="a robot name or a spec path")
    tnew.add_argument("--kind", required=True, choices=("redundancy", "singularity"))
    tnew.add_argument("--out", type=Path, default=None,
                      help="the task file (default tasks/NAME/redundancy_experiment.toml or "
                           "singularity_avoidance.toml)")
    tnew.add_argument("--force", action="store_true", help="overwrite an existing file")


def _authoring(args: argparse.Namespace) -> int:
    from .errors import InvalidInput
    from .robot import load_robot

    if args.command == "robot" and args.robot_command == "new":
        from ._paths import models_dir
        from .authoring.spec_writer import DEFAULT_OBJECT_SIZE, new_robot

        tips = None
        if args.arms is not None:
            parts = [p.strip() for p in args.arms.split(",")]
            if len(parts) != 2 or not all(parts):
                raise InvalidInput(f"--arms takes TIP1,TIP2 (two link names), got {args.arms!r}")
            tips = (parts[0], parts[1])
        hands = None
        if args.hand is not None:
            parts = [p.strip() for p in args.hand.split(",")]
            if len(parts) != 2 or not all(parts):
                raise InvalidInput(f"--hand takes HAND1,HAND2 (two link names), got {args.hand!r}")
            hands = (parts[0], parts[1])
        lock = {}
        for item in args.lock:
            name, sep, value = item.partition("=")
            try:
                lock[name.strip()] = float(value)
            except ValueError:
                raise InvalidInput(f"--lock takes JOINT=VALUE [rad or m], got {item!r}") from None
            if not sep:
                raise InvalidInput(f"--lock takes JOINT=VALUE [rad or m], got {item!r}")
        size = DEFAULT_OBJECT_SIZE
        if args.object_size is not None:
            try:
                size = tuple(float(v) for v in args.object_size.split(","))  # type: ignore[assignment]
            except ValueError:
                size = ()  # type: ignore[assignment]
            if len(size) != 3 or min(size) <= 0:
                raise InvalidInput(f"--object-size takes LX,LY,LZ > 0 [m], got {args.object_size!r}")
        made = new_robot(args.name, args.urdf, args.models_dir or models_dir(), tips=tips, base=args.base,
                        hands=hands, lock=lock, object_size=size, spacing=args.spacing, force=args.force)
        for line in made.choices:
            print(line)
        print(f"wrote {made.spec_path} and {made.readme_path}")
        return 0
    if args.command == "robot":
        from .authoring.check import check_robot

        report = check_robot(load_robot(_robot_ref(args.name)), simulate=not args.no_sim)
        print("\n".join(report.lines))
        return 0 if report.ok else 1
    from ._paths import tasks_dir
    from .authoring.task_writer import write_redundancy_task, write_singularity_task

    robot = load_robot(_robot_ref(args.name))
    stem = "redundancy_experiment" if args.kind == "redundancy" else "singularity_avoidance"
    out = args.out if args.out is not None else tasks_dir() / robot.name / f"{stem}.toml"
    if out.exists() and not args.force:
        raise InvalidInput(f"{out} exists; pass --force to overwrite it, or --out FILE")
    writer = write_redundancy_task if args.kind == "redundancy" else write_singularity_task
    try:
        lines = writer(robot, out)
    except InvalidInput as err:
        print(f"qpctrl: no {args.kind} task written: {err}", file=sys.stderr)
        return 1
    print("\n".join(lines))
    print(f"wrote {out}; run it with: qpctrl run {out}")
    return 0


def _robot_ref(name: str) -> str:
    """A robot name, or a spec path (a folder holding NAME.toml counts too)."""
    p = Path(name)
    if p.is_dir() and (p / f"{p.name}.toml").is_file():
        return str(p / f"{p.name}.toml")
    return name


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
    from .teleop.scenario import stations_task

    return stations_task(taskfile, live=live)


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
    if hasattr(device, "key_help"):
        print("keys (this terminal must keep the focus):\n" + device.key_help(), flush=True)
    from .robot import load_robot
    from .teleop.live import status_line

    scene = None
    if args.viz:
        scene = _open_scene(load_robot(task.model), task.config.threshold,
                            force_setpoint=float(task.config.internal_force[0]),
                            force_band=task.force_band)
    view = _session_tick(scene, None, task.config.threshold)
    shown = [-1.0]

    def on_tick(s) -> None:  # noqa: ANN001
        if view is not None:
            view(s)
        if not args.no_progress and s.t - shown[0] >= 0.2:  # the status line, 5 times a second
            shown[0] = s.t
            import shutil

            width = shutil.get_terminal_size((160, 24)).columns - 1
            print("\r\x1b[2K" + status_line(s, args.device)[:width], end="", file=sys.stderr, flush=True)

    status = None
    try:
        summary = run_teleop_live(task, device, out, max_time=args.max_time, on_tick=on_tick,
                                  status=status, replay=True)
    except BaseException:
        _close(scene)
        raise
    finally:
        device.close()
    try:
        print(file=sys.stderr)
        summary.pop("_session")
        summary.pop("_log", None)
        print("\n".join(summary_lines(summary)))
        _print_outputs(summary.pop("_outputs"))
        print(f"replay the session: qpctrl run {summary['recorded_script']}", flush=True)
        if not summary.get("stopped", "").startswith("signal"):
            _keep_viewer_open(scene, args.viz_close)
    finally:
        _close(scene)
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
    from .teleop.drive import Interrupted

    interrupted = None
    try:
        s = run_master(task, args.connect, out, device=device, key=args.key, wait=args.wait,
                       progress=stepper, tls=args.tls, insecure=args.insecure, replay=True)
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
    s.pop("_log", None)
    if task.source is not None:  # a Sec. V file: its own summary
        from .io.telemetry import summary_table

        print(summary_table(s))
    else:
        print("\n".join(summary_lines(s)))
    _print_outputs(s.pop("_outputs"))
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
    p.add_argument("--fast", action="store_true",
                   help="with --viz: run as fast as possible (default: real time, to watch)")
    p.add_argument("--viz-close", action="store_true",
                   help="with --viz: close the viewer when the run ends (default: keep it open "
                        "until Ctrl-C)")
    p.add_argument("--foxglove", action="store_true",
                   help="stream the run live to Foxglove over a WebSocket on 127.0.0.1:8765 "
                        "(needs the foxglove extra)")
    p.add_argument("--delay", type=float, default=None, help="link delay [s], overriding the task file")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _open_scene(robot, threshold: float, **kwargs):  # noqa: ANN001, ANN202
    """The live viewer, or None (with a one-line message naming the extra) without meshcat."""
    try:
        from .viz import Scene
    except ImportError as err:
        print(f"qpctrl: --viz needs the viz extra (pip install 'qpctrl[viz]'): {err}; "
              "running without the viewer", file=sys.stderr)
        return None
    scene = Scene(robot, live=True, threshold=threshold, **kwargs)
    print(f"viewer: {scene.url}", flush=True)
    return scene


def _open_foxglove(robot):  # noqa: ANN001, ANN202
    from .io.foxglove_live import FoxgloveStream

    try:
        stream = FoxgloveStream(joint_names=tuple(robot.joint_names))
    except ImportError as err:
        print(f"qpctrl: {err}; running without it", file=sys.stderr)
        return None
    print(f"foxglove: {stream.url} (Foxglove WebSocket connection, 127.0.0.1 only)", flush=True)
    return stream


def _keep_viewer_open(scene, close: bool) -> None:  # noqa: ANN001
    """After a run: keep the page (showing the last frame) until Ctrl-C, unless ``close``."""
    if scene is None or close:
        return
    import time

    print(f"viewer still open at {scene.url} (the run's last frame); Ctrl-C to close it",
          file=sys.stderr, flush=True)
    try:
        while True:
            time.sleep(0.5)
    except KeyboardInterrupt:
        print(file=sys.stderr)


def _run(taskfile: str, out: Path | None, solver: str | None, viz: bool, delay: float | None,
         progress: bool = True, fast: bool = False, viz_close: bool = False,
         foxglove: bool = False) -> int:
    from .io.figures import write_figures
    from .io.outputs import Output, replay_output, write_run_outputs
    from .io.progress import sim_time_stepper
    from .io.taskfile import KNOWN_SOLVERS, TELEOP, read_task
    from .io.telemetry import summarize, summary_table

    if solver is not None and solver not in KNOWN_SOLVERS:
        print(f"qpctrl: unknown solver {solver!r}; accepted: {', '.join(KNOWN_SOLVERS)}",
              file=sys.stderr)
        return 2
    from .qp.kernel import is_cached
    from .teleop.redundancy_experiment import run_task  # needs the sim extra: named by main() if missing

    if not is_cached():
        print("qpctrl: compiling the control kernels (first run after an install, ~15 s)",
              file=sys.stderr)
    tf = read_task(taskfile)  # the one reader; the kinds of task are views of what it read
    if tf.kind == TELEOP:
        return _run_teleop(tf, out, solver, viz, delay, progress, fast, viz_close, foxglove)
    task = tf.experiment()
    if delay is not None:
        if delay < 0:
            print(f"qpctrl: --delay must be >= 0 [s], got {delay}", file=sys.stderr)
            return 2
        task = dataclasses.replace(task, delay=delay)
    if solver is not None:
        task = dataclasses.replace(task, control=dataclasses.replace(task.control, solver=solver))
    out_dir = Path(out) if out is not None else Path("out") / task.name
    check_out_dir(out_dir)
    _preflight(tf)
    out_dir.mkdir(parents=True, exist_ok=True)

    from .robot import load_robot

    robot = load_robot(task.model)
    scene = _open_scene(robot, task.thresholds.manipulability,
                        force_setpoint=float(task.control.internal_force[0]),
                        force_band=task.thresholds.force_band) if viz else None
    stream = _open_foxglove(robot) if foxglove else None
    realtime = (scene is not None or stream is not None) and not fast  # a run to watch
    on_tick = None
    if scene is not None or stream is not None:
        def on_tick(t, phase, q_v, q_s, obj, w, internal_force=None):  # noqa: ANN001
            if scene is not None:
                scene.update(t, _viz_phase(phase), q_v, q_s, object_pose=obj, manipulability=w,
                             internal_force=internal_force)
            if stream is not None:
                stream.publish(t, phase, w_virtual=None, w_slave=w, q_virtual=q_v, q_slave=q_s)

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=round(task.duration, 3), unit="sim s", desc=task.name,
                   bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} sim s "
                              "[{elapsed}<{remaining}]")
    try:
        result = run_task(task, solver=task.control.solver, faults=task.faults,
                          crash_log=out_dir / "log.npz",
                          progress=sim_time_stepper(bar) if bar is not None else None, on_tick=on_tick,
                          realtime=realtime)
    except BaseException:
        _close(scene, stream)
        raise
    finally:
        if bar is not None:
            bar.update(max(bar.total - bar.n, 0.0))
            bar.close()
    try:
        log = result.log
        log["solver"] = __import__("numpy").array(task.control.solver)
        # degraded ticks, SAFE_HOLD causes
        log.update(result.session.slave_station.explanation_columns())
        summary = summarize(log, task, result.wall_time)
        session_log = result.session.arrays() if result.session is not None else None
        written = write_run_outputs(
            out_dir, log, summary, session_log=session_log,
            figures=[Output("figures", lambda folder: write_figures(log, folder, summary))],
            replay=replay_output(log, task.model, task.thresholds.manipulability,
                                 f"qpctrl replay: {task.name}", float(task.control.internal_force[0]),
                                 float(task.thresholds.force_band)))
        print(summary_table(summary))
        _print_outputs(written)
        _keep_viewer_open(scene, viz_close)
    finally:
        _close(scene, stream)
    return 0 if summary["passed"] else 1


def _print_outputs(written) -> None:  # noqa: ANN001
    """The outputs line of a run (an :class:`~qpctrl.io.outputs.OutputResult`), and one line on
    stderr per output that could not be written."""
    for name, reason in written.failed.items():
        print(f"qpctrl: {name} not written: {reason}", file=sys.stderr)
    print(f"outputs in {written.out_dir}/: " + ", ".join(f.name for f in written.written), flush=True)


def _close(*things) -> None:  # noqa: ANN002
    for x in things:
        if x is not None:
            x.close()


def _preflight(tf) -> None:  # noqa: ANN001
    """Warn before the simulation when the planned motion reaches a joint limit or the wrong
    arm's threshold (qpctrl.authoring.preflight, on the kinematic twin). ``tf``: the
    :class:`~qpctrl.io.taskfile.TaskFile` the run read."""
    from .authoring.preflight import preflight

    try:
        warnings = preflight(tf)
    except QpctrlError:
        raise  # a bad task file: the run would refuse it too
    except Exception as err:  # noqa: BLE001 - the preflight never stops a run on its own fault
        print(f"qpctrl: warning: preflight skipped ({type(err).__name__}: {err})", file=sys.stderr)
        return
    for warning in warnings:
        print(f"qpctrl: warning: {warning}", file=sys.stderr)


def _run_teleop(tf, out: Path | None, solver: str | None, viz: bool,  # noqa: ANN001
                delay: float | None, progress: bool, fast: bool = False, viz_close: bool = False,
                foxglove: bool = False) -> int:
    """A teleoperation task file (``[teleop]``, the paper's Sec. VI): the whole phase machine."""
    from .robot import load_robot
    from .teleop.scenario import run_teleop_task, summary_lines, teleop_task

    task = teleop_task(tf)
    if delay is not None:
        if delay < 0:
            print(f"qpctrl: --delay must be >= 0 [s], got {delay}", file=sys.stderr)
            return 2
        task = dataclasses.replace(task, config=dataclasses.replace(task.config, delay=delay))
    out_dir = Path(out) if out is not None else Path("out") / task.name
    check_out_dir(out_dir)
    _preflight(tf)
    robot = load_robot(task.model)
    scene = _open_scene(robot, task.config.threshold, force_setpoint=float(task.config.internal_force[0]),
                        force_band=task.force_band) if viz else None
    stream = _open_foxglove(robot) if foxglove else None
    on_tick = _session_tick(scene, stream, task.config.threshold)
    try:
        # a run to watch is paced in real time (drive(realtime=True)); --fast: as fast as possible
        summary = run_teleop_task(task, out_dir, solver=solver, progress=progress, on_tick=on_tick,
                                  realtime=on_tick is not None and not fast, replay=True)
    except BaseException:
        _close(scene, stream)
        raise
    try:
        summary.pop("_log")
        summary.pop("_session")
        print("\n".join(summary_lines(summary)))
        _print_outputs(summary.pop("_outputs"))
        _keep_viewer_open(scene, viz_close)
    finally:
        _close(scene, stream)
    return 0 if summary["passed"] else 1


def _session_tick(scene, stream, threshold: float):  # noqa: ANN001, ANN202
    """The per-tick hook of a session (``TeleopSession.on_tick``): the viewer with its numbers,
    the self-motion dial in PREVIEW, the Foxglove stream; None if nothing to do."""
    if scene is None and stream is None:
        return None
    dial = _preview_dial(scene, threshold) if scene is not None else None

    def on_tick(s) -> None:  # noqa: ANN001
        last = s.log[-1] if len(s.log) else None
        fx = float(last.h_r[0]) if last is not None else None
        if scene is not None:
            if dial is not None:
                dial.update(s)
            scene.update(s.t, _viz_phase(s.phase.name), s.q_virtual, s.slave.read()[0], s.q_ghost,
                         s.slave.object_pose(), last.w_virtual if last is not None else None,
                         internal_force=fx,
                         redundant_joints=s._jidx)
        if stream is not None:
            stream.publish(s.t, s.phase.name, last.w_virtual if last is not None else None,
                           last.w_slave if last is not None else None, fx, s.q_virtual, None, s.q_ghost)

    return on_tick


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
    from .teleop.drive import Interrupted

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
                        progress=not args.no_progress, fast=args.fast, viz_close=args.viz_close,
                        foxglove=args.foxglove)
        if args.command == "demo":
            print("qpctrl demo: the paper's Sec. VI singularity avoidance "
                  "(tasks/singularity_avoidance.toml), headless")
            return _run("singularity_avoidance", args.out, args.solver, False, None,
                        progress=not args.no_progress)
        if args.command in ("robot", "task"):
            return _authoring(args)
        if args.command == "keys":
            return _keys(args)
        if args.command == "tasks":
            print(tasks_listing())
            return 0
    except QpctrlError as err:
        print(f"qpctrl: {err}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as err:
        extra = missing_extra(err.name or "")
        if extra is None:
            raise
        print(f"qpctrl {args.command}: needs the {extra} extra (No module named {err.name!r}): "
              f"pip install 'qpctrl[{extra}]'", file=sys.stderr)
        return 2
    return 2


#: The extra that brings each optional top-level module (pyproject.toml's optional-dependencies).
EXTRA_OF_MODULE = {
    "mujoco": "sim", "meshcat": "viz", "PIL": "viz", "umsgpack": "viz", "zmq": "viz", "tornado": "viz",
    "proxsuite": "solvers", "osqp": "solvers", "clarabel": "solvers", "piqp": "solvers",
    "mink": "bench", "pygame": "devices", "pyspacemouse": "devices", "zenoh": "net",
    "example_robot_data": "robots", "quadprog": "quadprog", "mcap": "mcap", "mcap_ros2": "mcap",
    "foxglove": "foxglove",
}


def missing_extra(module: str) -> str | None:
    """The extra to install for a missing module (``mujoco`` -> ``sim``), or None if none has it."""
    return EXTRA_OF_MODULE.get(module.split(".")[0])


def tasks_listing() -> str:
    """Every shipped task file (recursively under tasks/), relative path and its description."""
    import tomllib

    from ._paths import tasks_dir

    root = tasks_dir()
    rows = []
    for p in sorted(root.rglob("*.toml")):
        try:
            desc = str(tomllib.loads(p.read_text()).get("task", {}).get("description", ""))
        except (OSError, tomllib.TOMLDecodeError) as err:
            desc = f"(unreadable: {err})"
        rows.append((p.relative_to(root).as_posix(), desc))
    width = max((len(r) for r, _ in rows), default=0)
    lines = [f"{r:<{width}}  {d}" for r, d in rows]
    return "\n".join([f"{len(rows)} task files under {root} (qpctrl run {root}/<file>; "
                      "one at the top level also by its name):", *lines])


if __name__ == "__main__":
    sys.exit(main())
