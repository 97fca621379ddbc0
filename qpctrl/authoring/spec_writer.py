"""``qpctrl robot new``: a robot spec (and a README) written from a URDF, every choice explained.

:func:`new_robot` finds the two arms (:mod:`qpctrl.authoring.urdf_chains`), orders them (arm 1 is
the right one, on the negative-y side), picks the redundant joint, places the box in front of the
arms where both reach it with the most manipulability, finds the grasp
(:mod:`qpctrl.authoring.grasp`) and sets the threshold at 60 % of w there. Each choice goes into
the spec with a comment saying how it was made, so a user can correct it and run it again.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InvalidInput, ModelError
from ..spec import SceneSpec, load_spec, pose_matrix, resolve_model_path
from .grasp import ROWS_MARGIN, GraspResult, find_grasp, rows_clearance
from .urdf_chains import ArmChain, UrdfTree, find_arms

__all__ = ["NewRobot", "new_robot", "THRESHOLD_RATIO", "DEFAULT_OBJECT_SIZE"]

_log = logging.getLogger("qpctrl")
THRESHOLD_RATIO = 0.6  # the PA10's 0.1 against w = 0.163 at its grasp
DEFAULT_OBJECT_SIZE = (0.40, 0.10, 0.10)  # [m] along x_a (arm 1 -> arm 2), then up
DEFAULT_SPACING = 0.70  # [m] between the bases of two copies of a single arm
PAD_SIZE = (0.02, 0.018, 0.02)  # [m] the simulator's friction pads


@dataclass
class NewRobot:
    """What :func:`new_robot` wrote and why (``choices``: one line per decision)."""

    spec_path: Path
    readme_path: Path
    choices: list[str] = field(default_factory=list)
    w: np.ndarray | None = None
    threshold: float = 0.0


def _fmt(v: float) -> str:
    return repr(round(float(v), 6))


def _list(vals: object) -> str:
    return "[" + ", ".join(_fmt(v) for v in vals) + "]"  # type: ignore[attr-defined]


def _pose(T: np.ndarray) -> str:
    import pinocchio as pin

    return f"{{ xyz = {_list(T[:3, 3])}, rpy = {_list(pin.rpy.matrixToRpy(T[:3, :3]))} }}"


@dataclass
class _Draft:
    """The choices so far, enough to write a spec's text."""

    name: str
    model: str
    arms: list[ArmChain]
    two_copies: bool
    base_poses: list[np.ndarray]
    lock: dict[str, float]
    redundant: list[str]
    notes: dict[str, list[str]]  # section -> comment lines
    threshold: float = 0.1
    scene: str = ""
    provenance: str = ""


def _spec_text(d: _Draft) -> str:
    out = [f"# {d.name}: written by `qpctrl robot new` from {d.model}.",
           "# Every choice below says how it was made; correct any of them and run",
           f"# `qpctrl robot check {d.name}` again.",
           f'name = "{d.name}"',
           f'description = "{d.name}: two {len(d.arms[0].joints)}-joint arms from {Path(d.model).name}"',
           f'provenance = "{d.provenance}"']
    out += ["# " + line for line in d.notes.get("threshold", [])]
    out.append(f"manipulability_threshold = {_fmt(d.threshold)}")
    for k, arm in enumerate(d.arms):
        p = ("r_", "l_")[k]
        out.append("")
        out += ["# " + line for line in d.notes.get(f"arm{k}", [])]
        out.append("[[arms]]")
        out.append(f'name = "{("right", "left")[k]}"')
        out.append(f'model = "{d.model}"')
        if d.two_copies:
            out.append(f'prefix = "{p}"')
        out.append("joints = [" + ", ".join(f'"{j}"' for j in arm.joints) + "]")
        if d.two_copies:
            out.append(f"base_pose = {_pose(d.base_poses[k])}")
        else:
            out.append(f'base = "{arm.base}"')
        out.append(f'flange = "{arm.flange}"')
        rpy = _list(arm.hand_rpy) if arm.hand_rpy is not None else "[0.0, 0.0, 0.0]"
        tool = f"[0.0, 0.0, {_fmt(arm.tool_length)}]"  # along the hand frame's z (the approach)
        if arm.hand is not None and arm.hand_rpy is None and arm.tool_length == 0.0:
            out.append(f'hand = "{arm.hand}"')
        elif arm.hand is not None:
            out.append(f'hand = {{ parent = "{arm.hand}", xyz = {tool}, rpy = {rpy} }}')
        else:
            assert arm.hand_offset is not None
            parent = arm.hand_parent or arm.flange
            out.append(f'hand = {{ parent = "{parent}", xyz = {_list(arm.hand_offset)}, rpy = {rpy} }}')
        ft = arm.ft or arm.flange
        if ft == p + "ft_frame":  # qpctrl's own name: the frame itself (a new one would clash)
            out.append(f'ft_sensor = "{ft}"')
        else:
            out.append(f'ft_sensor = {{ parent = "{ft}", xyz = [0.0, 0.0, 0.0], rpy = [0.0, 0.0, 0.0] }}')
        out.append(f'redundant_joint = "{d.redundant[k]}"')
        out.append(f"gripper = {{ finger_length = {_fmt(arm.finger_length)}, pad_size = "
                   f"{_list(PAD_SIZE)}, opening = {_fmt(arm.opening)} }}")
    if d.lock:
        out.append("")
        out += ["# " + line for line in d.notes.get("lock", [])]
        out.append("[lock]")
        out += [f"{j} = {_fmt(v)}" for j, v in d.lock.items()]
    if d.scene:
        out.append("")
        out += ["# " + line for line in d.notes.get("scene", [])]
        out.append("[scene]")
        out.append(d.scene)
    return "\n".join(out) + "\n"


def _model_field(model: str, spec_dir: Path) -> tuple[str, Path]:
    """The spec's ``model`` value (a package:// URL as given, a path relative to the spec) and the file."""
    if model.startswith("package://"):
        return model, resolve_model_path(spec_dir / "x.toml", model, "--urdf")
    p = Path(model).resolve()
    if not p.is_file():
        raise InvalidInput(f"--urdf: {model!r} is not a file (give a URDF path or a package:// URL "
                           "of an installed package such as example-robot-data)")
    return os.path.relpath(p, spec_dir.resolve()), p


def _lock_values(tree: UrdfTree, arm_joints: set[str], given: dict[str, float], prefix_free: bool
                 ) -> tuple[dict[str, float], list[str]]:
    """Every other moving 1-DOF joint: the given value, else 0 clipped to its limits."""
    out, lines = {}, []
    unknown = sorted(set(given) - set(tree.joints))
    if unknown:
        raise InvalidInput(f"--lock {unknown[0]}: not a joint of the model; its joints include "
                           f"{', '.join(sorted(tree.joints)[:20])}")
    for name, j in tree.joints.items():
        if name in arm_joints or j.get("type") not in ("revolute", "prismatic", "continuous"):
            continue
        if j.find("mimic") is not None:
            continue
        lo, hi = tree.limits(j)
        value = given.get(name, min(max(0.0, lo), hi))
        if name in given or value != 0.0:
            out[name] = value
    lines.append("every moving joint outside the arms is locked: at 0 clipped to its limits"
                 + (", or the value given with --lock" if given else "") + "; listed here when not 0")
    return out, lines


def _pick_redundant(robot: object, arm: int, names: list[str], tree: UrdfTree) -> tuple[str, str]:
    """The third revolute joint (the upper-arm roll of an S-R-S arm, the PA10's S3) if its median
    self-motion share is >= 0.3, else the joint with the largest share."""
    shares = robot.self_motion_shares()[arm]  # type: ignore[attr-defined]
    revolute = [k for k, n in enumerate(names) if tree.joints[n].get("type") != "prismatic"]
    k3 = revolute[2] if len(revolute) >= 3 else int(np.argmax(shares))
    if shares[k3] >= 0.3:
        return names[k3], (f"the third revolute joint (the upper-arm roll, the PA10's S3): median "
                           f"self-motion share {shares[k3]:.2f} >= 0.3")
    k = int(np.argmax(shares))
    return names[k], (f"the largest median self-motion share ({shares[k]:.2f}; the third revolute "
                      f"joint {names[k3]} has {shares[k3]:.2f} < 0.3)")


def _own_frames(tree: UrdfTree, arms: list[ArmChain]) -> bool:
    """A URDF written for qpctrl (the PA10 pair's) has the frames under qpctrl's own names
    (``r_base``, ``r_flange``, ``r_hand``, ``r_ft_frame``): use them. True when one changed."""
    renamed = False
    for k, p in enumerate(("r_", "l_")):
        for role in ("base", "flange", "hand", "ft_frame"):
            if p + role not in tree.links:
                continue
            attr = "ft" if role == "ft_frame" else role
            if getattr(arms[k], attr) == p + role:
                continue
            setattr(arms[k], attr, p + role)
            renamed = True
            if role == "hand":
                arms[k].hand_reason = f"the model's own {p + role!r} (qpctrl's frame name)"
                arms[k].hand_offset, arms[k].hand_rpy = None, None
            arms[k].notes.append(f"{role}: the model's own {p + role!r} (qpctrl's frame name)")
    return renamed


def _rank(g: object) -> tuple[bool, float]:
    from .grasp import GOOD_MARGIN

    return (g.margin < GOOD_MARGIN, -float(min(g.w)))  # type: ignore[attr-defined]


TOOL_STEP = 0.005  # [m] a tool is lengthened in steps of this
ROOM = 0.3  # [rad] of redundant-joint self-motion each way a grasp should leave (Sec. V)


def _roomiest(robot: Any, g: Any, T: np.ndarray, geometry: Any) -> tuple[Any, str]:
    """Slide each arm of the grasp (and of its alternatives) along its redundant joint's
    self-motion (the map; the hands stay put) to the sample of most w that leaves ``ROOM`` rad
    of reachable travel each way (else the sample with the most room); the first candidate
    that leaves ``ROOM`` for both arms and stays clear of the robot wins, else the roomiest."""
    from ..selfmotion import self_motion_map
    from .check import reachable_interval, redundant_name

    best, best_room = g, -1.0
    for cand in [g, *g.alternatives[:3]]:  # type: ignore[attr-defined]
        q = cand.q.copy()
        room = np.inf
        for a in range(2):
            m = self_motion_map(robot, q, a, joint=redundant_name(robot, a),  # type: ignore[arg-type]
                                world_T_object=T)
            lo_i, hi_i = reachable_interval(m)
            idx = np.arange(lo_i, hi_i + 1)
            ang = m.angle[idx]
            rooms = np.minimum(ang - ang.min(), ang.max() - ang)
            ok = rooms >= ROOM
            i = int(idx[np.argmax(np.where(ok, m.w[idx], -np.inf))]) if ok.any() \
                else int(idx[np.argmax(rooms)])
            room = min(room, float(rooms[i - lo_i]))
            q[robot.arm_slice(a)] = m.q[i]  # type: ignore[attr-defined]
        c = geometry.clearance(q, T)  # type: ignore[attr-defined]
        if c.distance < 0.012:  # the grasp finder's minimum (the rehearsal's 10 mm and a little)
            continue
        rows_gap, rows_pair, rows_min = rows_clearance(robot, q, T)
        if rows_gap < rows_min + ROWS_MARGIN:  # the controller's collision rows (see find_grasp)
            continue
        moved = dataclasses.replace(cand, q=q, w=robot.manipulability(q),  # type: ignore[attr-defined]
                                    clearance=float(c.distance), pair=c.pair, alternatives=[])
        sl = [robot.arm_slice(a) for a in range(2)]  # type: ignore[attr-defined]
        moved.margin = float(min(np.min(np.minimum(q[s_] - robot.lower[s_], robot.upper[s_] - q[s_]))  # type: ignore[attr-defined]
                                 for s_ in sl))
        if room > best_room:
            best, best_room = moved, room
        if room >= ROOM:
            break
    return best, (f"then each arm slid along its self-motion to the most w with {ROOM} rad of "
                  f"redundant-joint travel each way ({best_room:.2f} rad)" if best_room >= ROOM else
                  f"WARNING: no grasp found leaves {ROOM} rad of redundant-joint self-motion each way "
                  f"(best {best_room:.2f} rad)")


def new_robot(name: str, model: str, out_dir: Path, *, tips: tuple[str, str] | None = None,
              base: str | None = None, hands: tuple[str, str] | None = None,
              lock: dict[str, float] | None = None,
              object_size: tuple[float, float, float] = DEFAULT_OBJECT_SIZE, object_mass: float = 0.5,
              spacing: float = DEFAULT_SPACING, force: bool = False, starts: int = 16,
              seed: int = 0) -> NewRobot:
    """Write ``out_dir/name/name.toml`` and ``README.md`` for the URDF ``model`` (see the module doc).

    Args:
        name: the robot's name (a folder name: letters, digits, ``_``, ``-``).
        model: a URDF path or a ``package://`` URL of an installed package.
        out_dir: the models folder to write into.
        tips: the two arms' tip links, else found (:func:`~qpctrl.authoring.urdf_chains.find_arms`).
        base: a link the arms must hang below; the joints above it are locked.
        hands: the two arms' hand (grip) links, else found below each flange.
        lock: values of joints outside the arms [rad or m].
        object_size: the box [m]; object_mass [kg]; spacing: bases of two copies apart [m].
        force: overwrite an existing spec.

    Raises:
        InvalidInput / ModelError: a choice that cannot be made, naming what to pass.
    """
    from ..collision import CollisionGeometry
    from ..qp.collision_limit import CollisionAvoidance
    from ..robot import DualArm

    if not name or not all(c.isalnum() or c in "_-" for c in name):
        raise InvalidInput(f"robot name {name!r}: use letters, digits, '_' and '-' only")
    folder = Path(out_dir) / name
    spec_path = folder / f"{name}.toml"
    if spec_path.exists() and not force:
        raise InvalidInput(f"{spec_path} exists; pass --force to overwrite it")
    folder.mkdir(parents=True, exist_ok=True)
    model_field, file = _model_field(model, folder)
    tree = UrdfTree.read(file)
    arms, shared, how = find_arms(file, tips, hands)
    if base is not None:
        if base not in tree.links:
            raise InvalidInput(f"--base {base!r} is not a link of {str(file)!r}")
        above = {j.get("name") for j in tree.joint_path(base)}
        for a in arms:
            if base not in tree.link_path(a.flange):
                raise InvalidInput(f"--base {base!r}: the arm to {a.tip!r} does not hang below it")
            cut = [j for j in a.joints if j in above]
            a.joints = [j for j in a.joints if j not in above]
            shared = shared + [j for j in cut if j not in shared]
            if len(a.joints) < 7:
                raise InvalidInput(f"--base {base!r} leaves the arm to {a.tip!r} {len(a.joints)} "
                                   "joints; a redundant arm needs 7")
    two = len(arms) == 1
    if not two:  # a first guess from the names (checked below by where the hands are)
        arms.sort(key=lambda a: 0 if re.search(r"(^|_)(r|right)(_|$)|right|^R[A-Z]", a.joints[0]) else 1)
        _own_frames(tree, arms)
    notes: dict[str, list[str]] = {}
    choices = [f"arms: {how}"]
    for j in (tree.joints[n] for a in arms for n in a.joints):
        if j.get("type") == "continuous":
            raise ModelError(f"arm joint {j.get('name')!r} is continuous (2 coordinates in Pinocchio); "
                             "qpctrl needs 1-DOF revolute or prismatic joints: give it <limit "
                             "lower upper> in a copy of the URDF and pass that file")
    if two:
        arms = [arms[0], dataclasses.replace(arms[0], notes=list(arms[0].notes))]
        base_poses = [pose_matrix([0.0, -spacing / 2, 0.0], [0, 0, 0]),
                      pose_matrix([0.0, spacing / 2, 0.0], [0, 0, 0])]
        choices.append(f"two copies of the single arm, bases {spacing} m apart along y (--spacing)")
    else:
        base_poses = [np.eye(4), np.eye(4)]
        if shared:
            choices.append(f"shared joints locked: {', '.join(shared)} (both chains run through them)")
    arm_joints = {n for a in arms for n in a.joints}
    locks, lock_lines = _lock_values(tree, arm_joints, lock or {}, two)
    notes["lock"] = lock_lines + ([f"shared by both arms (locked): {', '.join(shared)}"] if shared else [])
    provenance = f"{model} (arms found by qpctrl robot new)"
    draft = _Draft(name, model_field, arms, two, base_poses, locks, [a.joints[2] for a in arms], notes,
                   provenance=provenance)
    spec_path.write_text(_spec_text(draft))
    robot = DualArm(spec=load_spec(spec_path))
    q0 = np.clip(np.zeros(robot.nq), robot.lower, robot.upper)
    if not two:  # arm 1 is the right arm: its hand on the negative-y side
        y = robot.frame_poses(q0, "hand")[:, 1, 3]
        if y[0] > y[1]:
            draft.arms = arms = [arms[1], arms[0]]
            draft.redundant = [a.joints[2] for a in arms]
            spec_path.write_text(_spec_text(draft))
            robot = DualArm(spec=load_spec(spec_path))
        choices.append(f"arm 1 (right) = the chain to {arms[0].tip!r}: its hand is on the negative-y "
                       "side at the zero posture")
        if _own_frames(tree, arms):
            spec_path.write_text(_spec_text(draft))
            robot = DualArm(spec=load_spec(spec_path))
    for k in range(2):
        joint, why = _pick_redundant(robot, k, arms[k].joints, tree)
        draft.redundant[k] = joint
        side = ("arm 1 (right)", "arm 2 (left)")[k]
        notes[f"arm{k}"] = [
            f"{side}: joints {arms[k].joints[0]} .. {arms[k].joints[-1]} ({len(arms[k].joints)})",
            "base: " + ("the root link, placed at base_pose" if two else
                        repr(arms[k].base) + " (the link its first joint hangs from)"),
            f"flange: {arms[k].flange!r}, the child link of the last arm joint",
            f"hand: {arms[k].hand_reason}",
            "ft_sensor: " + (f"the link {arms[k].ft!r} (its name says force/torque)" if arms[k].ft else
                             "the flange (no frame named ft/force/wrench below it)"),
            f"redundant_joint: {why}",
            f"gripper: finger joints {', '.join(arms[k].finger_joints) or 'none'} locked; finger "
            f"length {arms[k].finger_length:.3f} m from the flange, pads {PAD_SIZE} m (a guess)",
        ] + arms[k].notes
    choices += [f"arm {k + 1}: flange {a.flange}, hand {a.hand or 'flange + offset'}, ft "
                f"{a.ft or a.flange}, redundant joint {draft.redundant[k]}" for k, a in enumerate(arms)]
    spec_path.write_text(_spec_text(draft))
    robot = DualArm(spec=load_spec(spec_path))
    # the box: in front of the arms (world +x), between them in y, x_a = world +y, z up
    import pinocchio as pin

    red: pin.Model = robot._model  # the reduced model (read only)
    data = red.createData()
    pin.framesForwardKinematics(red, data, pin.neutral(red))
    # the shoulders (each arm's second joint) and the arms' reach from them: the 95th percentile
    # of the shoulder-hand distance over random postures
    shoulders = np.array([data.oMi[red.getJointId(robot.arm_joints[a][1])].translation
                          for a in range(2)])
    rng = np.random.default_rng(seed)
    dist = [np.linalg.norm(robot.frame_poses(rng.uniform(robot.lower, robot.upper), "hand")[:, :3, 3]
                           - shoulders, axis=1).max() for _ in range(200)]
    reach = float(np.percentile(dist, 95))
    centre0 = shoulders.mean(axis=0)
    rows_need = CollisionAvoidance(0.01, robot).minimum + ROWS_MARGIN
    for attempt in range(3):  # a third time only after two tool lengthenings
        robot.object_size = np.array(object_size, dtype=float)  # the maps' object, before [scene]
        robot.object_mass = object_mass
        geometry = CollisionGeometry(robot, object_size=np.array(object_size))
        best = None
        scored = []
        for fx in (0.35, 0.5, 0.65):
            for fz in (-0.3, -0.1, 0.1):
                T = pose_matrix([centre0[0] + fx * reach, centre0[1], centre0[2] + fz * reach],
                                [0.0, 0.0, math.pi / 2])
                g = find_grasp(robot, T, object_size[0], starts=12, rolls=4, keep=3, seed=seed,
                               geometry=geometry, rows_min=rows_need)
                scored.append((fx, fz, None if g.q is None else float(min(g.w)), g.reason, g))
                if g.q is not None and (best is None or _rank(g) < _rank(best[1])):
                    best = (T, g)
        # the controller's collision rows (capsules on the bodies) must start clear of their
        # minimum, or the first tick asks a pair to open faster than the joints can: a hand on
        # a bare flange (no gripper in the URDF) may hold the box on the wrist's housings
        bare = [k for k in range(2) if arms[k].hand is not None and arms[k].hand_rpy is None
                and not arms[k].finger_joints and arms[k].finger_length == 0.0]
        rows_only = [c[4] for c in scored if c[4].q is None and np.isfinite(c[4].rows_gap)]
        if best is None and rows_only and len(bare) == 2 and attempt < 2:
            # long enough for every box cell's best grasp (the nearest cell alone gives the arms
            # the least w)
            near = min(rows_only, key=lambda r: r.rows_gap)
            extra = math.ceil((rows_need - near.rows_gap) / TOOL_STEP) * TOOL_STEP
            for k in bare:
                arms[k].tool_length = round(arms[k].tool_length + extra, 4)
                notes[f"arm{k}"] = [n for n in notes[f"arm{k}"] if not n.startswith("tool:")] + [
                    f"tool: the hand {arms[k].hand!r} has no gripper below it; the box held on a "
                    f"tool {arms[k].tool_length:.3f} m long along its z (the controller's collision "
                    f"rows keep {1e3 * (rows_need - ROWS_MARGIN):.0f} mm + {1e3 * ROWS_MARGIN:.0f} "
                    f"mm between the capsules and the box; without it the box positions' best grasps "
                    f"had {near.rows_pair} down to {1e3 * near.rows_gap:.1f} mm); mount one that long "
                    "or correct it"]
            choices.append(f"tool {arms[0].tool_length:.3f} m along the hand's z on both arms: "
                           f"without it the box positions' best grasps had {near.rows_pair} down "
                           f"to {1e3 * near.rows_gap:.1f} mm from the box (the collision rows' "
                           f"minimum {1e3 * (rows_need - ROWS_MARGIN):.0f} mm + "
                           f"{1e3 * ROWS_MARGIN:.0f} mm)")
            spec_path.write_text(_spec_text(draft))
            robot = DualArm(spec=load_spec(spec_path))
            continue
        if best is None:
            why = "; ".join(sorted({c[3] for c in scored if c[3]}))
            raise ModelError(f"no box position in front of the arms (x {centre0[0]:.2f} + 0.35..0.65 x "
                             f"{reach:.2f} m, z {centre0[2]:.2f} - 0.3 .. + 0.1 x {reach:.2f} m) lets both "
                             f"hands reach the box's end faces clear of the robot ({why}); check the "
                             "hand frames, or pass --object-size")
        T, _ = best
        g = find_grasp(robot, T, object_size[0], starts=starts, rolls=8, keep=6, seed=seed + 1,
                       geometry=geometry, rows_min=rows_need)
        if g.q is None:
            g = best[1]
        moved, room_note = _roomiest(robot, g, T, geometry)
        assert isinstance(moved, GraspResult) and moved.q is not None
        g = moved
        break
    assert g.q is not None
    rows_gap, rows_pair, rows_min = rows_clearance(robot, g.q, T)
    short = rows_need - rows_gap
    w_min = float(min(g.w))
    thr = float(f"{THRESHOLD_RATIO * w_min:.3g}")
    draft.threshold = thr
    notes["threshold"] = [f"{int(THRESHOLD_RATIO * 100)} % of the smaller w at the grasp "
                          f"({g.w[0]:.4f} / {g.w[1]:.4f}), the PA10's ratio (0.1 of 0.163)"]
    cells = ", ".join(f"({fx:+.2f}, {fz:+.2f}): {'-' if w is None else f'{w:.3f}'}"
                      for fx, fz, w, *_ in scored)
    notes["scene"] = [
        f"the box {object_size} m, {object_mass} kg, x_a (its x) along world +y from arm 1 to arm 2;",
        "placed in front of the arms where both reach it with the most manipulability: centre",
        f"x = shoulder x + fx * {reach:.3f} m (the arms' reach), z = shoulder z + fz * reach;",
        f"min(w) per (fx, fz): {cells}",
        f"nominal_q: the grasp finder (qpctrl.authoring.grasp, {starts} starts per arm): hands on the end",
        f"faces, z into the box, the most w; clearance {1e3 * g.clearance:.0f} mm "
        f"({g.pair[0]} - {g.pair[1]}),",
        f"least joint margin {math.degrees(g.margin):.0f} deg; {room_note};",
        f"the collision rows' capsules {1e3 * rows_gap:.1f} mm apart at the grasp ({rows_pair}, "
        f"minimum {1e3 * rows_min:.0f} mm)" + ("" if short <= 0 else
                                              " WARNING: below it + "
                                              f"{1e3 * ROWS_MARGIN:.0f} mm, the ticks may fail"),
    ]
    draft.scene = (f"object_size = {_list(object_size)}\nobject_mass = {_fmt(object_mass)}\n"
                   f"object_pose = {_pose(T)}\n"
                   f"nominal_q = [{', '.join(repr(round(float(v), 10)) for v in np.asarray(g.q))}]")
    spec_path.write_text(_spec_text(draft))
    robot = DualArm(spec=load_spec(spec_path))  # the final spec loads
    assert isinstance(robot.spec.scene, SceneSpec)  # type: ignore[union-attr]
    choices.append(f"box at {np.round(T[:3, 3], 3).tolist()} m; grasp w {g.w[0]:.4f} / {g.w[1]:.4f}, "
                   f"clearance {1e3 * g.clearance:.0f} mm; threshold {thr}")
    readme = folder / "README.md"
    readme.write_text(_readme(name, model, spec_path, choices))
    return NewRobot(spec_path, readme, choices, g.w, thr)


def _readme(name: str, model: str, spec_path: Path, choices: list[str]) -> str:
    lines = [f"# {name}", "",
             f"Written by `qpctrl robot new {name} --urdf {model}`. Spec: `{spec_path.name}`; every choice "
             "is also a comment in it.", "", "## Choices", ""]
    lines += [f"- {c}" for c in choices]
    lines += ["", "## Next", "",
              f"    qpctrl robot check {spec_path}",
              f"    qpctrl task new {spec_path} --kind redundancy",
              f"    qpctrl task new {spec_path} --kind singularity", ""]
    return "\n".join(lines)
