"""Find a robot's two arms in a URDF: the serial chains, the shared joints, flange, hand and sensor.

Rules (each is written into the spec as a comment by :mod:`qpctrl.authoring.spec_writer`):

* finger and gripper joints (a joint or child-link name with finger, gripper, thumb, index,
  middle, ring, little, mrl, knuckle, pinky or palm) are locked and never counted;
* every other moving joint on the path from the root to a leaf link forms that leaf's chain;
  the arms are the chains of the two given tips, or else the two longest chains that end in
  distinct last joints (ties: the one with the lower link count first, then by name);
* joints both chains share (a torso) are locked; the arm base is the last link both paths share;
* each arm needs at least 7 moving joints after the shared ones;
* a URDF with one such chain is a single arm: both arms are copies of it (``prefix`` r_ / l_).
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ModelError
from ..spec import joint_motion, origin_pose

__all__ = ["UrdfTree", "ArmChain", "find_arms", "FINGER_WORDS"]

FINGER_WORDS = ("finger", "gripper", "thumb", "index", "middle", "ring", "little", "mrl", "knuckle",
                "pinky", "palm")
_MOVING = ("revolute", "continuous", "prismatic")
_HAND_WORDS = (("tcp", "TCP"), ("grasp", "grasp"), ("tool", "tool"), ("eef", "end effector"),
               ("end_effector", "end effector"), ("gripper", "gripper"), ("hand", "hand"))
_FT_RE = re.compile(r"(^|_)(ft|fts)(_|$)|force|wrench", re.IGNORECASE)


@dataclass
class UrdfTree:
    """A URDF's link tree: joints by child link, children by parent link."""

    path: Path
    root: ET.Element
    joints: dict[str, ET.Element]  # by joint name
    by_child: dict[str, ET.Element]  # the joint whose child is the link
    children: dict[str, list[ET.Element]]  # the joints hanging from the link
    links: list[str]
    root_link: str

    @classmethod
    def read(cls, path: Path) -> UrdfTree:
        try:
            root = ET.parse(path).getroot()
        except (OSError, ET.ParseError) as err:
            raise ModelError(f"cannot read URDF {str(path)!r}: {err}") from err
        joints = {j.get("name", ""): j for j in root.findall("joint")}
        by_child: dict[str, ET.Element] = {}
        children: dict[str, list[ET.Element]] = {}
        for j in joints.values():
            par, ch = j.find("parent"), j.find("child")
            if par is None or ch is None:
                raise ModelError(f"URDF {str(path)!r}: joint {j.get('name')!r} lacks <parent> or <child>")
            by_child[ch.get("link", "")] = j
            children.setdefault(par.get("link", ""), []).append(j)
        links = [lk.get("name", "") for lk in root.findall("link")]
        roots = [lk for lk in links if lk not in by_child]
        if len(roots) != 1:
            raise ModelError(f"URDF {str(path)!r} has {len(roots)} root links ({roots}); expected one")
        return cls(path, root, joints, by_child, children, links, roots[0])

    def link_path(self, link: str) -> list[str]:
        """Links from the root to ``link``, both included."""
        out = [link]
        while out[-1] in self.by_child:
            out.append(self.by_child[out[-1]].find("parent").get("link", ""))  # type: ignore[union-attr]
        return out[::-1]

    def joint_path(self, link: str) -> list[ET.Element]:
        """Joints from the root to ``link``."""
        return [self.by_child[lk] for lk in self.link_path(link)[1:]]

    def is_moving(self, j: ET.Element) -> bool:
        return j.get("type") in _MOVING and j.find("mimic") is None

    def is_finger(self, j: ET.Element) -> bool:
        text = (j.get("name", "") + " " + j.find("child").get("link", "")).lower()  # type: ignore[union-attr]
        return any(w in text for w in FINGER_WORDS)

    def limits(self, j: ET.Element) -> tuple[float, float]:
        lim = j.find("limit")
        if j.get("type") == "continuous" or lim is None:
            return (-np.pi, np.pi)
        return float(lim.get("lower", "0")), float(lim.get("upper", "0"))

    def subtree(self, link: str, fixed_only: bool = False) -> list[tuple[str, np.ndarray]]:
        """Links below ``link`` with their pose in its frame (moving joints at 0 clipped to limits)."""
        out, stack = [], [(link, np.eye(4))]
        while stack:
            name, T = stack.pop()
            for j in self.children.get(name, []):
                if fixed_only and j.get("type") != "fixed":
                    continue
                M = T @ origin_pose(j.find("origin"))
                if j.get("type") in _MOVING:
                    lo, hi = self.limits(j)
                    M = M @ joint_motion(j, min(max(0.0, lo), hi))
                child = j.find("child").get("link", "")  # type: ignore[union-attr]
                out.append((child, M))
                stack.append((child, M))
        return out


@dataclass
class ArmChain:
    """One arm found in the URDF (names are the URDF's, without a prefix)."""

    joints: list[str]
    base: str  # the link the first arm joint hangs from (or the root link for a single arm)
    tip: str  # the leaf the chain was found from
    flange: str  # the child link of the last arm joint
    hand: str | None  # a tool / TCP / grasp link below the flange, or None
    hand_reason: str
    hand_offset: np.ndarray | None  # (3,) offset from the flange when hand is None [m]
    ft: str | None  # a force/torque-sensor link on the way to the hand, or None
    finger_joints: list[str]
    finger_length: float  # [m] along the approach axis, flange to fingertips
    opening: float  # [m] largest finger travel
    notes: list[str] = field(default_factory=list)
    hand_rpy: np.ndarray | None = None  # (3,) a turn of the hand frame so that its z is the approach [rad]
    hand_parent: str | None = None  # the link the offset hand hangs from (default the flange)
    tool_length: float = 0.0  # [m] the hand moved out along its z (a tool on a bare flange)


def _chains(tree: UrdfTree) -> dict[str, list[str]]:
    """Each leaf's chain of moving, non-finger joints from the root."""
    parents = set(tree.children)
    out = {}
    for leaf in tree.links:
        if leaf in parents:
            continue
        out[leaf] = [j.get("name", "") for j in tree.joint_path(leaf)
                     if tree.is_moving(j) and not tree.is_finger(j)]
    return out


def _hand_below(tree: UrdfTree, flange: str) -> tuple[str | None, str]:
    below = tree.subtree(flange, fixed_only=True)
    for word, label in _HAND_WORDS:
        # "gripper" and "hand" name whole tools and their parts alike: only a link named after
        # the tool itself (right_gripper, l_hand) counts
        hits = [(lk, T) for lk, T in below if word in lk.lower() and not _FT_RE.search(lk)
                and not any(f in lk.lower() for f in FINGER_WORDS if f != "gripper")
                and (word not in ("gripper", "hand") or lk.lower().endswith(word))]
        if hits:  # the farthest from the flange: the tool point, not the tool's mount
            lk, _ = max(hits, key=lambda h: (float(np.linalg.norm(h[1][:3, 3])), h[0]))
            return lk, f"the {label} frame {lk!r} below the flange (fixed to it)"
    return None, ""


def _fingers(tree: UrdfTree, flange: str) -> tuple[list[str], np.ndarray | None, float, float]:
    """Finger joints below the flange, the approach axis (flange frame), the fingers' length and
    the largest opening [m] (from the finger links' origins and their collision/visual boxes)."""
    below = tree.subtree(flange)
    names = []
    pts = []
    travel = 0.0
    for lk, T in below:
        j = tree.by_child[lk]
        if not tree.is_finger(j) and not any(w in lk.lower() for w in FINGER_WORDS):
            continue
        if tree.is_moving(j) or j.get("type") == "fixed":
            if tree.is_moving(j):
                names.append(j.get("name", ""))
                if j.get("type") == "prismatic":
                    lo, hi = tree.limits(j)
                    travel = max(travel, hi - lo)
            pts.append(T[:3, 3])
    if not pts:
        return names, None, 0.0, 0.0
    P = np.array(pts)
    centre = P.mean(axis=0)
    if np.linalg.norm(centre) < 1e-6:
        return names, None, 0.0, 2 * travel
    axis = centre / np.linalg.norm(centre)
    # the approach axis is usually a frame axis: snap to it when within 20 deg
    k = int(np.argmax(np.abs(axis)))
    if abs(axis[k]) > np.cos(np.radians(20)):
        axis = np.sign(axis[k]) * np.eye(3)[k]
    return names, axis, float(np.max(P @ axis)), 2 * travel


def find_arms(path: Path, tips: tuple[str, str] | None = None, hands: tuple[str, str] | None = None
              ) -> tuple[list[ArmChain], list[str], str]:
    """The arms of the URDF at ``path``.

    Returns:
        (arms, shared, how): one or two :class:`ArmChain` (one: a single-arm URDF), the shared
        joints that are locked, and a sentence saying how the chains were chosen.

    Raises:
        ModelError: no chain of 7 moving joints, a tip that is not a link, or chains that share
            everything (the message says what to pass: ``--arms TIP1,TIP2``).
    """
    tree = UrdfTree.read(path)
    chains = _chains(tree)
    if tips is not None:
        for t in tips:
            if t not in tree.links:
                raise ModelError(f"--arms: {t!r} is not a link of {str(path)!r}; its leaf links: "
                                 f"{', '.join(sorted(chains)[:30])}")
        picked = [t for t in tips]
        for t in picked:
            chains[t] = [j.get("name", "") for j in tree.joint_path(t)
                         if tree.is_moving(j) and not tree.is_finger(j)]
        how = f"the chains to the tips given with --arms ({tips[0]}, {tips[1]})"
    else:
        long = [lf for lf in chains if len(chains[lf]) >= 7]
        if not long:
            best = max(chains.values(), key=len, default=[])
            raise ModelError(f"{str(path)!r} has no serial chain of 7 moving joints (fingers and "
                             f"grippers not counted); the longest has {len(best)}: {', '.join(best)}. "
                             "A redundant arm needs 7; pass --arms TIP1,TIP2 to name the tips")
        # one leaf per distinct last joint, the longest chain first (shorter link path on ties)
        by_end: dict[str, str] = {}
        for lf in sorted(long, key=lambda lf: (-len(chains[lf]), len(tree.link_path(lf)), lf)):
            by_end.setdefault(chains[lf][-1], lf)
        ends = list(by_end.values())
        if len(ends) == 1:
            arm = _arm(tree, ends[0], chains[ends[0]], tree.root_link, None if hands is None else hands[0])
            return [arm], [], (f"one chain of {len(arm.joints)} moving joints (to {ends[0]!r}): a "
                               "single arm, used as two copies")
        picked = ends[:2]
        how = (f"the two longest chains ending in distinct leaves ({picked[0]}: "
               f"{len(chains[picked[0]])} joints, {picked[1]}: {len(chains[picked[1]])} joints"
               + (f"; next {ends[2]}: {len(chains[ends[2]])}" if len(ends) > 2 else "") + ")")
    a, b = (chains[t] for t in picked)
    shared = []
    for x, y in zip(a, b, strict=False):
        if x != y:
            break
        shared.append(x)
    pa, pb = tree.link_path(picked[0]), tree.link_path(picked[1])
    common = [x for x, y in zip(pa, pb, strict=False) if x == y]
    base = common[-1]
    arms = []
    for t, ch in zip(picked, (a, b), strict=True):
        own = ch[len(shared):]
        if len(own) < 7:
            raise ModelError(f"the chain to {t!r} has {len(own)} moving joints of its own after the "
                             f"shared {shared} ({', '.join(own)}); a redundant arm needs 7. Pass "
                             "--arms TIP1,TIP2 to name other tips")
        # the arm's base: the link its first own joint hangs from, where the two paths part
        first = tree.joints[own[0]]
        parent = first.find("parent").get("link", "")  # type: ignore[union-attr]
        arm = _arm(tree, t, own, parent, None if hands is None else _hand_for(tree, hands, t))
        if parent != base:
            arm.notes.append(f"its first joint hangs from {parent!r}, below {base!r} where the "
                             "chains part")
        arms.append(arm)
    return arms, shared, how


def _rpy_z_to(a: np.ndarray) -> np.ndarray:
    """URDF roll-pitch-yaw of a rotation whose z axis is the unit vector ``a`` (x kept as near
    the frame's x as it can be)."""
    import pinocchio as pin

    z = a / np.linalg.norm(a)
    x0 = np.eye(3)[0] if abs(z[0]) < 0.9 else np.eye(3)[1]
    x = x0 - (x0 @ z) * z
    x /= np.linalg.norm(x)
    return np.asarray(pin.rpy.matrixToRpy(np.column_stack([x, np.cross(z, x), z])))


def _hand_for(tree: UrdfTree, hands: tuple[str, str], tip: str) -> str:
    """Of the two --hand links, the one whose path from the root shares most with this tip's."""
    path = set(tree.link_path(tip))
    return max(hands, key=lambda h: len(set(tree.link_path(h)) & path))


def _arm(tree: UrdfTree, tip: str, joints: list[str], base: str, hand_given: str | None = None
         ) -> ArmChain:
    last = tree.joints[joints[-1]]
    flange = last.find("child").get("link", "")  # type: ignore[union-attr]
    if hand_given is not None:
        if hand_given not in {lk for lk, _ in tree.subtree(flange, fixed_only=True)} | {flange}:
            raise ModelError(f"--hand {hand_given!r} is not a link fixed below the flange {flange!r} of "
                             f"the arm to {tip!r}")
        hand: str | None = hand_given
        hand_reason = f"{hand_given!r}, given with --hand"
    else:
        hand, hand_reason = _hand_below(tree, flange)
    fingers, axis, length, opening = _fingers(tree, flange)
    offset = None
    if hand is None:
        if axis is None:
            raise ModelError(f"arm to {tip!r}: no tool, TCP or grasp frame below the flange "
                             f"{flange!r} and no finger links to find the approach axis from; pass "
                             "--hand FRAME (a link below the flange)")
        offset = axis * length
        hand_reason = (f"no tool/TCP/grasp frame below the flange: the flange plus the fingers' "
                       f"length {length:.4f} m along the approach axis {np.round(axis, 3).tolist()} "
                       "(flange frame; from the finger links)")
    rpy = None
    if axis is not None:  # the grasp finder puts the hand's z into the box: make z the approach
        R = np.eye(3)
        if hand is not None:
            R = dict(tree.subtree(flange, fixed_only=True)).get(hand, np.eye(4))[:3, :3]
        a_h = R.T @ axis
        if a_h[2] < np.cos(np.radians(30)):
            rpy = _rpy_z_to(a_h)
            hand_reason += (f"; turned (rpy {np.round(rpy, 4).tolist()}) so that its z is the approach "
                            "axis found from the finger links")
    ft = None
    for lk, _ in [(flange, None)] + [(lk, T) for lk, T in tree.subtree(flange, fixed_only=True)]:
        if _FT_RE.search(lk):
            ft = lk
            break
    hand_parent = None
    if hand is None and ft is not None:
        # the simulated sensor must carry the hand: hang the new frame from a link beyond it
        fixed = dict(tree.subtree(flange, fixed_only=True))
        beyond = [lk for lk, _ in tree.subtree(ft, fixed_only=True)]
        if beyond:
            hand_parent = beyond[0]
            T_fc = fixed[hand_parent]
            H = np.eye(4)
            H[:3, 3] = offset if offset is not None else 0.0
            if rpy is not None:
                import pinocchio as pin

                H[:3, :3] = pin.rpy.rpyToMatrix(rpy)
            C = np.linalg.inv(T_fc) @ H
            import pinocchio as pin

            offset, rpy = C[:3, 3], np.asarray(pin.rpy.matrixToRpy(C[:3, :3]))
            hand_reason += f"; hung from {hand_parent!r}, beyond the wrist sensor"
    return ArmChain(joints=joints, base=base, tip=tip, flange=flange, hand=hand,
                    hand_reason=hand_reason, hand_offset=offset, hand_rpy=rpy,
                    hand_parent=hand_parent, ft=ft, finger_joints=fingers,
                    finger_length=length, opening=opening)
