"""Task files: the shipped ones load, and every kind of mistake names the file, key and line."""

from __future__ import annotations

import re

import pytest

from qpctrl import TaskFileError
from qpctrl._paths import tasks_dir
from qpctrl.io import load_task

GOOD = """\
[task]
name = "t"

[control]
solver = "daqp"
dt = 0.01
internal_force = [50.0, 0, 0, 0, 0, 0]

[[timeline]]
phase = "hold"
duration = 1.0

[[timeline]]
phase = "redundancy"
duration = 2.0
profile = "sine"
redundant_rate = [0.1, -0.1]
"""


def _write(tmp_path, text, name="task.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_shipped_tasks_load():
    files = [f for f in sorted(tasks_dir().glob("*.toml"))
             if "[teleop]" not in f.read_text()]  # teleop files have their own loader
    assert files
    for f in files:
        task = load_task(f)
        assert task.timeline and task.duration > 0


def test_sec5_task_moves_s3_at_least_0_2_rad_each_way():
    task = load_task("redundancy_experiment")
    travel = sum((s.travel() for s in task.timeline if s.phase == "redundancy"), start=0.0)
    moves = [s.travel() for s in task.timeline if s.phase == "redundancy"]
    assert max(m[0] for m in moves) >= 0.2 and min(m[0] for m in moves) <= -0.2
    assert abs(travel).max() < 1e-9  # and comes back


def test_good_file(tmp_path):
    task = load_task(_write(tmp_path, GOOD))
    assert task.control.internal_force[0] == 50.0
    assert task.timeline[1].redundant_rate == (0.1, -0.1)
    assert task.timeline[1].line == 13


@pytest.mark.parametrize("old,new,key,line,words", [
    ('internal_force = [50.0, 0, 0, 0, 0, 0]', 'internal_force = [50.0, 0]', "control.internal_force",
     7, "list of 6 numbers"),                                                              # wrong length
    ('dt = 0.01', 'dt = "fast"', "control.dt", 6, "must be a number"),                # wrong type
    ('solver = "daqp"', 'solver = "gurobi"', "control.solver", 5, "accepted: daqp"),  # unknown solver
    ('phase = "hold"', 'phase = "dance"', "timeline[1].phase", 10, "accepted: hold"),  # bad timeline
    ('duration = 1.0', 'duration = -1.0', "timeline[1].duration", 11, "> 0"),
    ('phase = "hold"\n', 'phase = "hold"\nredundant_rate = [0.1, 0.1]\n',
     "timeline[1].redundant_rate", 11, "only a \"redundancy\" entry"),
    ('redundant_rate = [0.1, -0.1]', 'redundant_rate = [0.1]', "timeline[2].redundant_rate", 17,
     "list of 2 numbers"),
    ('profile = "sine"', 'profile = "zigzag"', "timeline[2].profile", 16, "accepted: constant"),
    ('[task]', '[tsk]', "tsk", 1, "unknown key"),
])
def test_malformed(tmp_path, old, new, key, line, words):
    assert old in GOOD
    path = _write(tmp_path, GOOD.replace(old, new, 1))
    with pytest.raises(TaskFileError) as err:
        load_task(path)
    msg = str(err.value)
    assert str(path) in msg and f"key {key!r}" in msg and words in msg, msg
    assert re.search(rf"{re.escape(str(path))}:{line}\b", msg), msg
    assert isinstance(err.value, ValueError)


def test_no_timeline_and_syntax_error(tmp_path):
    with pytest.raises(TaskFileError, match="timeline.*missing"):
        load_task(_write(tmp_path, GOOD.split("[[timeline]]")[0]))
    with pytest.raises(TaskFileError, match=r"not valid TOML.*line 2"):
        load_task(_write(tmp_path, "[task]\nname = \n"))
    with pytest.raises(TaskFileError, match="no such task file"):
        load_task(tmp_path / "absent.toml")


def test_one_set_of_defaults_for_both_formats(tmp_path):
    """A Sec. V file and a teleoperation file that leave the same keys out get the same values."""
    from qpctrl.io.taskfile import DEFAULTS
    from qpctrl.teleop.scenario import load_teleop_task

    sec5 = load_task(_write(tmp_path, '[task]\nname = "a"\n[control]\n[[timeline]]\nphase = "hold"\n'
                                      "duration = 1.0\n", "a.toml"))
    sec6 = load_teleop_task(_write(tmp_path, '[task]\nname = "b"\n[control]\n[teleop]\nduration = 1.0\n'
                                             "[[master]]\nt = 0.0\n", "b.toml"))
    c = sec6.config
    pairs = {"control.dt": (sec5.control.dt, c.dt),
             "control.physics_dt": (sec5.control.physics_dt, c.physics_dt),
             "link.delay": (sec5.delay, c.delay), "thresholds.force_band": (sec5.thresholds.force_band,
                                                                           sec6.force_band),
             "thresholds.manipulability": (sec5.thresholds.manipulability, c.threshold),
             "control.internal_force": (tuple(sec5.control.internal_force), tuple(c.internal_force)),
             "grasp.squeeze_time": (sec5.grasp.squeeze_time, c.squeeze_time),
             "object.mass": (sec5.object_mass, c.object_mass)}
    for key, (a, b) in pairs.items():
        assert a == b == DEFAULTS[key], key
    # the documented values
    assert (c.dt, c.delay, sec6.force_band, c.timeout) == (0.01, 0.5, 5.0, 0.2)


def test_sec5_file_accepts_faults(tmp_path):
    text = GOOD + '\n[[faults]]\nkind = "sensor_nan"\nt = 0.5\nduration = 0.2\narm = 2\n'
    task = load_task(_write(tmp_path, text))
    assert task.faults[0].kind == "sensor_nan" and task.faults[0].arm == 2
    with pytest.raises(TaskFileError, match="faults"):
        load_task(_write(tmp_path, text.replace("arm = 2", "arm = 7"), "bad.toml"))


def test_robot_tasks_load_with_the_robots_defaults(tmp_path):
    """[robot] model names a spec: its nominal grasp, object mass, threshold and redundant joint
    are the defaults, and redundant_joint takes the robot's own joint names only."""
    from qpctrl._paths import models_dir
    from qpctrl.spec import load_spec
    from qpctrl.teleop.scenario import load_teleop_task

    text = GOOD.replace("[control]", '[robot]\nmodel = "baxter"\n\n[control]')
    task = load_task(_write(tmp_path, text))
    spec = load_spec(models_dir() / "baxter" / "baxter.toml")  # the spec alone, no URDF needed
    assert (task.initial_q == spec.scene.nominal_q).all()
    assert task.object_mass == spec.scene.object_mass == 0.5
    assert task.thresholds.manipulability == spec.manipulability_threshold == 0.08
    assert task.control.redundant_joint == "e0"  # the spec's right_e0 / left_e0
    with pytest.raises(TaskFileError, match=r"redundant_joint.*accepted: s0, s1, e0, e1, w0, w1, w2"):
        load_task(_write(tmp_path, text.replace('dt = 0.01', 'dt = 0.01\nredundant_joint = "S3"'), "s3.toml"))
    sec6 = load_teleop_task(_write(tmp_path, '[task]\nname = "b"\n[robot]\nmodel = "dual_panda"\n[control]\n'
                                             '[teleop]\nduration = 1.0\n[[master]]\nt = 0.0\n', "b.toml"))
    assert sec6.config.threshold == 0.055 and sec6.config.redundant_joint == "panda_joint3"
    assert sec6.config.object_mass == 0.5
    with pytest.raises(TaskFileError, match=r"robot.model.*unknown robot model 'nope'.*dual_panda"):
        load_task(_write(tmp_path, text.replace('model = "baxter"', 'model = "nope"'), "nope.toml"))


def test_robot_task_files_load():
    from qpctrl.teleop.scenario import load_teleop_task

    for robot in ("dual_panda", "baxter"):
        assert load_task(tasks_dir() / robot / "redundancy_experiment.toml").model == robot
        assert load_teleop_task(tasks_dir() / robot / "singularity_avoidance.toml").model == robot


def _sec6(tmp_path, control: str, name: str = "j.toml", robot: str = "dual_panda"):
    from qpctrl.teleop.scenario import load_teleop_task

    return load_teleop_task(_write(tmp_path, f'[task]\nname = "j"\n[robot]\nmodel = "{robot}"\n'
                                             f'[control]\n{control}\n[teleop]\nduration = 1.0\n'
                                             '[[master]]\nt = 0.0\n', name))


def test_redundant_joint_per_arm_by_name_or_index(tmp_path):
    """One joint per arm, by the model's own names (with or without the arm's prefix) or by
    index; a pair naming the same joint collapses to the common name."""
    same = _sec6(tmp_path, 'redundant_joint = ["r_panda_joint3", "l_panda_joint3"]')
    assert same.config.redundant_joint == "panda_joint3"
    assert _sec6(tmp_path, "redundant_joint = 2").config.redundant_joint == 2
    mixed = _sec6(tmp_path, 'redundant_joint = ["panda_joint3", 4]').config.redundant_joint
    assert mixed == (2, 4)
    pa10 = _sec6(tmp_path, 'redundant_joint = ["r_S3", "l_S2"]', robot="dual_pa10").config
    assert pa10.redundant_joint == (2, 1)
    for bad, words in (('["l_panda_joint3", "l_panda_joint3"]', "unknown joint 'l_panda_joint3' for arm 1"),
                       ('["panda_joint3"]', "one joint per arm"), ("9", "out of range 0..6"),
                       ('["r_S3", "l_E1"]', "E1 cannot be the redundant joint"), ("true", "name or index")):
        robot = "dual_pa10" if "S3" in bad else "dual_panda"
        with pytest.raises(TaskFileError, match=r"control.redundant_joint") as err:
            _sec6(tmp_path, f"redundant_joint = {bad}", "bad.toml", robot=robot)
        assert words in str(err.value), str(err.value)
    # the controllers take the pair: arm 1 turns S3, arm 2 S2
    import qpctrl
    from qpctrl.teleop.station_common import make_controller

    ctrl = make_controller(qpctrl.load_robot("dual_pa10"), pa10, None)
    assert ctrl.redundant_joints == ("r_S3", "l_S2")
    # a Sec. V file turns one joint of both arms: a pair of different joints is refused, clearly
    text = GOOD.replace("dt = 0.01", 'dt = 0.01\nredundant_joint = ["r_S3", "l_S2"]')
    with pytest.raises(TaskFileError, match=r"control.redundant_joint.*same joint of both arms"):
        load_task(_write(tmp_path, text, "sec5.toml"))
    text = GOOD.replace("dt = 0.01", 'dt = 0.01\nredundant_joint = ["r_S3", "l_S3"]')
    assert load_task(_write(tmp_path, text, "sec5b.toml")).control.redundant_joint == "S3"


def test_model_path_is_relative_to_the_task_file(tmp_path, monkeypatch):
    """``[robot] model = "../my_robot.toml"`` is found next to the task file, whatever the
    working directory; the task carries the resolved path (what the run loads)."""
    import shutil
    from pathlib import Path

    from qpctrl._paths import models_dir
    from qpctrl.teleop.scenario import load_teleop_task

    shutil.copy(models_dir() / "baxter" / "baxter.toml", tmp_path / "my_robot.toml")
    (tmp_path / "tasks").mkdir()
    (tmp_path / "elsewhere").mkdir()
    monkeypatch.chdir(tmp_path / "elsewhere")
    text = GOOD.replace("[control]", '[robot]\nmodel = "../my_robot.toml"\n\n[control]')
    task = load_task(_write(tmp_path / "tasks", text))
    assert Path(task.model).resolve() == (tmp_path / "my_robot.toml").resolve()
    assert task.thresholds.manipulability == 0.08  # the spec's, read from the copy
    sec6 = load_teleop_task(_write(tmp_path / "tasks", '[task]\nname = "b"\n[robot]\nmodel = '
                                   '"../my_robot.toml"\n[control]\n[teleop]\nduration = 1.0\n'
                                   "[[master]]\nt = 0.0\n", "b.toml"))
    mine = (tmp_path / "my_robot.toml").resolve()
    assert Path(sec6.model).resolve() == Path(sec6.config.model).resolve() == mine


def test_default_force_band_scales_with_the_setpoint(tmp_path):
    """Without [thresholds] force_band: 10 % of the x_a setpoint (the PA10's 5 N of 50 N)."""
    assert _sec6(tmp_path, "internal_force = 20.0").force_band == pytest.approx(2.0)
    text = GOOD.replace("internal_force = [50.0, 0, 0, 0, 0, 0]", "internal_force = [30.0, 0, 0, 0, 0, 0]")
    assert load_task(_write(tmp_path, text, "f.toml")).thresholds.force_band == pytest.approx(3.0)


def test_a_recorded_session_keeps_the_model_path(tmp_path):
    """``recorded.toml`` (written into the output folder) names a relative spec path in full, so
    it loads from there as the original did."""
    import shutil
    from pathlib import Path

    from qpctrl._paths import models_dir
    from qpctrl.teleop.recording import write_recorded_task
    from qpctrl.teleop.scenario import load_teleop_task

    shutil.copy(models_dir() / "baxter" / "baxter.toml", tmp_path / "my_robot.toml")
    src = _write(tmp_path, '[task]\nname = "b"\n[robot]\nmodel = "my_robot.toml"\n[control]\n'
                           "[teleop]\nduration = 1.0\n[[master]]\nt = 0.0\n", "b.toml")
    (tmp_path / "out").mkdir()
    rec = write_recorded_task(tmp_path / "out" / "recorded.toml", src, [{"t": 0.0}], 2.0)
    task = load_teleop_task(rec)
    assert Path(task.model).resolve() == (tmp_path / "my_robot.toml").resolve()
    assert task.duration == 2.0 and task.config.threshold == 0.08


# -- the one reader and its schema ---------------------------------------------------------------

MINIMAL = {
    "timeline": '[task]\nname = "a"\n[control]\n[[timeline]]\nphase = "hold"\nduration = 1.0\n',
    "teleop": '[task]\nname = "b"\n[control]\n[teleop]\nduration = 1.0\n[[master]]\nt = 0.0\n',
}
BAD = {"number": '"x"', "string": "1", "bool": '"yes"', "vector": '"x"', "force": '"x"', "modes": "3",
       "joint": "3.5", "q": "[1.0]"}


def _schema_cases():
    from qpctrl.io.taskfile import SCHEMA

    for kind in ("timeline", "teleop"):
        for table, keys in SCHEMA.items():
            for key in keys:
                if kind in key.kinds:
                    yield pytest.param(kind, table, key, id=f"{kind}-{table}.{key.name}")


def _with(kind: str, table: str, line: str) -> str:
    """The minimal file of ``kind`` with ``line`` in ``[table]`` (the table added if absent)."""
    text = MINIMAL[kind]
    if f"[{table}]\n" in text:
        return text.replace(f"[{table}]\n", f"[{table}]\n{line}\n", 1)
    return f"[{table}]\n{line}\n" + text


@pytest.mark.parametrize("kind, table, key", list(_schema_cases()))
def test_every_schema_key_refuses_a_wrong_type_naming_key_line_and_what_it_accepts(tmp_path, kind, table,
                                                                                   key):
    """Each key of SCHEMA, given a value of the wrong type, is refused by the one reader with the
    file, its line, the dotted key, what it got and what it accepts."""
    from qpctrl.io.taskfile import read_task

    text = _with(kind, table, f"{key.name} = {BAD[key.type]}")
    if (table, key.name) in (("task", "name"), ("teleop", "duration")):  # the minimal file has it
        for old, new in {"name": [('name = "a"\n', ""), ('name = "b"\n', "")],
                         "duration": [("duration = 1.0\n[[master]]", "[[master]]")]}[key.name]:
            text = text.replace(old, new, 1)
    path = _write(tmp_path, text)
    line = text.splitlines().index(f"{key.name} = {BAD[key.type]}") + 1
    with pytest.raises(TaskFileError) as err:
        read_task(path)
    msg = str(err.value)
    assert f"{path}:{line}: key '{table}.{key.name}'" in msg, msg
    assert "accepted" in msg and ("got" in msg or BAD[key.type] in msg), msg


@pytest.mark.parametrize("kind, other", [("timeline", "teleop"), ("teleop", "timeline")])
def test_a_key_of_the_other_kind_is_refused_with_the_keys_accepted_here(tmp_path, kind, other):
    from qpctrl.io.taskfile import SCHEMA, keys_of, read_task

    refused = 0
    for table in SCHEMA:
        if table == "teleop":
            continue  # the table that makes a file a teleoperation file
        mine = list(dict.fromkeys(k.name for k in keys_of(table, kind)))
        for key in keys_of(table, other):
            if key.name in mine:
                continue
            path = _write(tmp_path, _with(kind, table, f"{key.name} = 1.0"), f"{table}-{key.name}.toml")
            with pytest.raises(TaskFileError, match=re.escape(f"key '{table}.{key.name}': unknown key; "
                                                              f"accepted keys here: {', '.join(mine)}")):
                read_task(path)
            refused += 1
    assert refused >= 4  # e.g. link.jitter in a Sec. V file, thresholds.moment in a teleoperation file


def test_the_kinds_of_task_are_views_of_one_read(tmp_path):
    from qpctrl.io.taskfile import TELEOP, TIMELINE, read_task
    from qpctrl.teleop.scenario import stations_task

    sec5 = read_task(_write(tmp_path, MINIMAL["timeline"], "a.toml"))
    sec6 = read_task(_write(tmp_path, MINIMAL["teleop"], "b.toml"))
    assert (sec5.kind, sec6.kind) == (TIMELINE, TELEOP)
    assert sec5.experiment().timeline[0].duration == 1.0
    st = stations_task(sec5)  # a Sec. V file's stations' task: its timeline plays the operator
    assert st.source is not None and st.config.ghost is False and st.duration == pytest.approx(1.5)
    st6 = stations_task(sec6)
    assert st6.source is None and st6.config.timeout == 0.2 and st6.master == ({"t": 0.0},)
    with pytest.raises(TaskFileError, match="teleoperation task file"):
        sec6.experiment()
    with pytest.raises(TaskFileError, match="teleoperation task file"):
        load_task(sec6.path)
    from qpctrl.errors import InvalidInput

    with pytest.raises(InvalidInput, match="no operator to replace"):
        stations_task(sec5, live=True)


def test_the_defaults_are_the_schemas():
    from qpctrl.io.taskfile import DEFAULTS, SCHEMA, Key

    assert DEFAULTS["control.dt"] == 0.01 and DEFAULTS["link.timeout"] == 0.2
    assert DEFAULTS["thresholds.force_band"] == 5.0 and DEFAULTS["teleop.K_a"] == 0.01
    assert all(isinstance(k, Key) and k.unit is not None for keys in SCHEMA.values() for k in keys)
    dt = next(k for k in SCHEMA["control"] if k.name == "dt")
    assert dt.accepted() == "a number > 0 [s] (default 0.01)"


def test_a_shipped_task_is_found_by_its_name_with_or_without_its_folder():
    from qpctrl.io.taskfile import find_task

    root = tasks_dir()
    assert find_task("faults/link_loss") == root / "faults" / "link_loss.toml"
    panda5 = root / "dual_panda" / "redundancy_experiment.toml"
    assert find_task("dual_panda/redundancy_experiment.toml") == panda5
    assert find_task("singularity_avoidance") == root / "singularity_avoidance.toml"
    with pytest.raises(TaskFileError, match=r"no_such_fault: no such task file; shipped tasks: .*faults/"):
        find_task("faults/no_such_fault")
