"""The self-motion map of a stopped arm: where its redundant joint can go with the hand held still.

A 7-DOF arm holding its hand pose fixed has a one-dimensional set of configurations, its
*self-motion manifold*. :func:`self_motion_map` samples it for one arm, ordered along the manifold,
and for every sample gives the redundant joint's value, the manipulability w, the distance to the
joint limits and the clearance to the other arm and the object (capsules on the arms' skeletons
that enclose the model's collision bodies: a fast, conservative stand-in for the rehearsal check's
exact geometry, :mod:`qpctrl.safety`, so that what the map calls clear the rehearsal
passes). The samples that can be reached from the current
configuration without crossing a joint limit or a collision are marked; :meth:`SelfMotionMap.best`
picks the nearest of them with a required w.

Two independent methods compute the map:

* ``closed_form`` (the fast path, used for the PA10 geometry): with a spherical shoulder and a
  spherical wrist the hand pose fixes the shoulder-wrist distance, hence the elbow angle E1, and the
  elbow swivels on a circle about the shoulder-wrist line. Every sample is solved exactly from its
  swivel angle psi (sign branches of S2, E1 and W1 kept from the current configuration), the whole
  manifold at once with numpy; the samples are spaced evenly in joint-space arc length.
* ``continuation`` (any arm; the cross-check): predictor-corrector continuation along the null
  vector of the 6 x 7 hand Jacobian, with a Gauss-Newton corrector (minimum-norm steps) back onto
  the hand pose, parametrised by arc length in joint space, so it passes through the turning points
  where the redundant joint reverses. It stops at the first blocked sample each way, or when the
  loop closes. An arm of more than 7 joints has a wider self-motion; the map follows the
  redundant joint's own self-motion ``N e_j`` (``N = I - J^+ J``), the motion the tick makes when
  the operator turns that joint.

Arc length is the Euclidean norm of joint increments over the arm's seven joints [rad]. The elbow
E1 never moves in a self-motion of this arm (it is fixed by the hand pose), so it cannot be the
redundant joint.
"""

from __future__ import annotations

import logging
import math
import time
import weakref
from dataclasses import dataclass, field
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from ._geometry import SKELETON, skeleton_clearances
from ._selfmotion_kernel import srs_manipulability, swivel_joints, swivel_turn
from ._validate import as_finite_array, check_choice, positive_float
from .cooperative import cooperative_kinematics, nominal_grasp
from .description import OBJECT
from .errors import InvalidInput
from .robot import JOINTS, DualArm, SingularFamily, joint_self_motion

if TYPE_CHECKING:
    from .safety import SafetyLimits

__all__ = ["SelfMotionMap", "JointChoice", "self_motion_map", "suggest_target", "self_motion_ends",
           "auto_redundant_joint", "plot_self_motion", "candidate_joints",
           "REDUNDANT_CANDIDATES", "METHODS"]

_log = logging.getLogger("qpctrl")

REDUNDANT_CANDIDATES = ("S1", "S2", "S3", "E2", "W1", "W2")  # E1 never moves in a self-motion
METHODS = ("auto", "closed_form", "continuation")
_TWO_PI = 2.0 * math.pi


def _safety():
    """The rehearsal check's module, :mod:`qpctrl.safety` (imported on first use: the map's
    callers that never check a path do not load its geometry)."""
    from . import safety

    return safety


def _default_limits() -> SafetyLimits:
    return _safety().SafetyLimits()


# ----------------------------------------------------------------------------------------------
# The result


@dataclass
class SelfMotionMap:
    """One arm's self-motion, sampled along the manifold (one entry per sample).

    Attributes:
        arm: 0 for arm 1 (right), 1 for arm 2 (left).
        joint: the redundant joint's name without prefix (``"S3"``).
        angle: (N,) the redundant joint's value [rad] (continuous along the samples).
        q: (N, n) the arm's joints [rad].
        w: (N,) manipulability of the arm [m, rad].
        limit_margin: (N,) smallest distance of the arm's joints to a position limit [rad];
            negative outside the limits.
        clearance: (N,) smallest gap of the two arms and of each arm to the object [m] (only this
            arm moves along the map): the skeleton capsules', which enclose the model's
            collision bodies (never more than the rehearsal check's exact gap).
        reachable: (N,) connected to the current sample without crossing a sample whose limit
            margin or clearance is below ``limits`` (the current sample itself always is).
        s: (N,) joint-space arc length from the first sample [rad].
        index: the current configuration's sample (``q[index]`` is the given configuration).
        closed: True when the samples form a closed loop (the last joins the first).
        q_full: (14,) the configuration the map was made at [rad].
        family: the singular family the arm is nearest at ``q_full`` (:meth:`DualArm.singularity`;
            the PA10's named families), or None for another robot.
        limits: the thresholds that define ``reachable`` (the rehearsal's).
        method: ``"closed_form"`` or ``"continuation"``.
        elapsed: time spent making the map [s].
        joint_limits: the redundant joint's position limits (lower, upper) [rad].
        limit_blocked: (N,) samples blocked by a joint limit, as the rehearsal check judges it
            (:attr:`blocked_by_limits`); None: by ``limit_margin`` alone.
    """

    arm: int
    joint: str
    angle: np.ndarray
    q: np.ndarray
    w: np.ndarray
    limit_margin: np.ndarray
    clearance: np.ndarray
    reachable: np.ndarray
    s: np.ndarray
    index: int
    closed: bool
    q_full: np.ndarray
    family: SingularFamily | None
    limits: SafetyLimits = field(default_factory=_default_limits)
    method: str = "closed_form"
    elapsed: float = 0.0
    joint_limits: tuple[float, float] = (-math.pi, math.pi)
    limit_blocked: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.angle)

    @property
    def length(self) -> float:
        """Total arc length of the samples [rad] (for a closed loop, including the closing step)."""
        if self.closed and len(self.s) > 1:
            return float(self.s[-1] + np.linalg.norm(self.q[0] - self.q[-1]))
        return float(self.s[-1]) if len(self.s) else 0.0

    @property
    def blocked_by_limits(self) -> np.ndarray:
        """(N,) bool: samples the rehearsal check refuses for a joint limit: closer to one than
        ``limits.joint_margin``, except a joint the stop left closer, which may keep or widen its
        margin (``limit_blocked``, as the map was made)."""
        if self.limit_blocked is not None:
            return self.limit_blocked
        return self.limit_margin < self.limits.joint_margin

    @property
    def blocked_by_collision(self) -> np.ndarray:
        """(N,) bool: samples with a clearance below ``limits.clearance``."""
        return self.clearance < self.limits.clearance

    def path_length(self) -> np.ndarray:
        """(N,) arc length from the current sample to every sample, along the manifold [rad].

        On a closed, entirely reachable loop the shorter way round counts.
        """
        d = np.abs(self.s - self.s[self.index])
        if self.closed and bool(np.all(self.reachable)):
            d = np.minimum(d, self.length - d)
        return d

    def turning_points(self) -> np.ndarray:
        """Indices where the redundant joint's value reverses along the samples."""
        da = np.diff(self.angle)
        nz = np.flatnonzero(np.abs(da) > 1e-12)
        flips = nz[1:][np.sign(da[nz[1:]]) != np.sign(da[nz[:-1]])]
        return flips

    def best(self, w_goal: float) -> int | None:
        """The reachable sample nearest the current one (in path length) with ``w >= w_goal``.

        Among samples equally near (within half a sample spacing, e.g. one each way), the one
        with the most limit margin wins. None when no reachable sample reaches ``w_goal``.

        Args:
            w_goal: the required manipulability [m, rad], > 0.
        """
        goal = positive_float(w_goal, "w_goal")
        ok = np.flatnonzero(self.reachable & (self.w >= goal))
        if len(ok) == 0:
            return None
        d = self.path_length()[ok]
        spacing = self.length / max(len(self) - 1, 1)
        near = ok[d <= d.min() + 0.5 * spacing]
        return int(near[np.argmax(self.limit_margin[near])])

    def configuration(self, i: int) -> np.ndarray:
        """The full (2n,) configuration of sample ``i`` (the other arm as at ``q_full``) [rad]."""
        if not -len(self) <= i < len(self):
            raise InvalidInput(f"sample index must be in [0, {len(self)}), got {i}")
        out = self.q_full.copy()
        out[self._arm_slice] = self.q[i]
        return out

    @property
    def _arm_slice(self) -> slice:
        n = self.q.shape[1]
        return slice(n * self.arm, n * self.arm + n)

    def path_to(self, i: int) -> np.ndarray:
        """Full configurations (k, 2n) [rad] along the self-motion from the current sample to
        sample ``i``, both included: the joint path a rehearsal should check and follow (on a
        closed, entirely reachable loop, the shorter way round)."""
        n = len(self)
        if not -n <= i < n:
            raise InvalidInput(f"sample index must be in [0, {n}), got {i}")
        i %= n
        j0 = self.index
        if self.closed and bool(np.all(self.reachable)) and abs(i - j0) > n / 2:
            step = 1 if i < j0 else -1  # across the seam
            idx = np.arange(j0, j0 + step * (n - abs(i - j0)) + step, step) % n
        else:
            idx = np.arange(j0, i + (1 if i >= j0 else -1), 1 if i >= j0 else -1)
        out = np.tile(self.q_full, (len(idx), 1))
        out[:, self._arm_slice] = self.q[idx]
        return out

    def reachable_range(self) -> tuple[float, float]:
        """(lowest, highest) value of the redundant joint over the reachable samples [rad]."""
        a = self.angle[self.reachable]
        return float(a.min()), float(a.max())


# ----------------------------------------------------------------------------------------------
# Geometry shared by both methods


def _object_half_sizes(robot: DualArm) -> np.ndarray:
    """The held object box's half sizes [m] (the rehearsal check's, the model's scene)."""
    size = robot.object_size
    if size is None:
        size = np.array([OBJECT.length, OBJECT.width, OBJECT.height])
    return np.asarray(size, dtype=float) / 2


# The map's clearance: each arm's skeleton (DualArm.skeleton_points: base, shoulder,
# elbow, wrist, flange, hand) as four capsules, k joining points _SKELETON[k]; capsule k encloses
# the collision bodies of the arm joints _SEGMENT_JOINTS[k] (its radius is the largest of their
# capsules fitted to the model, qpctrl.qp.collision_limit.model_capsules). The hand capsule (3)
# is left out of the arm-object gaps and of hand-hand pairs (they hold the object).
_SKELETON = SKELETON  # the compiled clearance's own
_SEGMENT_JOINTS = ((0,), (1, 2), (3, 4), (5, 6))


def skeleton_radii(robot: DualArm) -> np.ndarray:
    """(2, 4) radius [m] of each arm's four skeleton capsules, from the model's collision bodies."""
    from .qp.collision_limit import model_capsules

    caps = model_capsules(robot)
    extra = robot.arm_dof - 7  # extra joints at the base (DualArm.skeleton_points)
    return np.array([[max((c.radius for c in caps if c.arm == a and c.joint - extra in joints),
                          default=0.0) for joints in _SEGMENT_JOINTS] for a in range(2)])


def _clearances(points: np.ndarray, world_T_object: np.ndarray | None, radii: np.ndarray,
                half: np.ndarray, moving_arm: int | None = None) -> np.ndarray:
    """The smallest skeleton-capsule gap for a batch of skeletons (the map's clearance, both
    methods: conservative against the rehearsal check's exact one, the capsules enclosing the
    model's bodies; the tests compare the two). Compiled: :func:`qpctrl._geometry.skeleton_clearances`
    (exact capsule gaps arm-arm, the box's signed distance at 12 points of each capsule arm-object).

    Args:
        points: (N, 2, 6, 3) skeleton points of both arms (:meth:`DualArm.skeleton_points`) [m].
        radii: (2, 4) the capsules' radii (:func:`skeleton_radii`) [m]; half: (3,) the object
            box's half sizes [m].
        world_T_object: (4, 4) the object's pose, or None to skip the arm-object gaps.
        moving_arm: if given, only that arm's elbow (skeleton point 2) differs between the
            samples (a self-motion): the gaps that do not involve it are computed once.

    Returns:
        (N,) gap [m].
    """
    out = np.empty(points.shape[0])
    T = _NO_OBJECT if world_T_object is None else np.ascontiguousarray(world_T_object, dtype=float)
    skeleton_clearances(np.ascontiguousarray(points, dtype=float), T, world_T_object is not None,
                        np.ascontiguousarray(radii, dtype=float),
                        np.ascontiguousarray(half, dtype=float),
                        -1 if moving_arm is None else int(moving_arm), out)
    return out


_NO_OBJECT = np.eye(4)


class _HullGaps:
    """The rehearsal's collision pairs (:func:`qpctrl.safety.collision_geometry`: arm-arm,
    arm-object, arm-body) with each mesh taken as its convex hull: coal's GJK on a hull costs
    ~10 us where the mesh's BVH costs ~2.5 ms (the xArm7's wrist), and the hull encloses the
    mesh, so its gap is never more than the rehearsal check's."""

    def __init__(self, robot: DualArm) -> None:
        import coal

        from .safety import collision_geometry

        cg = collision_geometry(robot)
        self._cg, self._coal = cg, coal
        self._names = sorted({n for pair in cg.pair_names for n in pair[:2]})
        self._index = {n: i for i, n in enumerate(self._names)}
        self._shapes: list[object] = []
        centres, radii = [], []
        for n in self._names:
            shape = cg.shape(n)
            if isinstance(shape, coal.BVHModelBase):
                shape.buildConvexRepresentation(False)  # the vertices' hull, for GJK
                shape = shape.convex
            shape.computeLocalAABB()
            self._shapes.append(shape)
            centres.append(np.array(shape.aabb_center))
            radii.append(float(shape.aabb_radius))
        self._centres, self._radii = np.array(centres), np.array(radii)
        self._pairs = cg.pair_names
        self._split: dict[tuple[int, bool], tuple[np.ndarray, np.ndarray]] = {}
        self._static: tuple[object, float] = (None, math.inf)
        self._arm_bodies = (set(cg.bodies[0]), set(cg.bodies[1]))
        self._body = robot.capabilities.body
        self._request, self._result = coal.DistanceRequest(), coal.DistanceResult()
        self._request.enable_signed_distance = True

    def _pairs_of(self, moving_arm: int, moving: bool, with_object: bool) -> np.ndarray:
        """(P, 2) body indices of the pairs that involve the moving arm (or do not)."""
        mine = self._arm_bodies[moving_arm]
        return np.array([(self._index[a], self._index[b]) for a, b, kind in self._pairs
                         if (kind != "arm-object" or with_object) and (kind != "arm-body" or self._body)
                         and (a in mine or b in mine) == moving], dtype=int).reshape(-1, 2)

    def _min_gap(self, pairs: np.ndarray, poses: np.ndarray, best: float) -> float:
        coal = self._coal
        if len(pairs) == 0:
            return best
        # broad phase: the bounding spheres' gap is a lower bound, nearest first
        c = np.einsum("bij,bj->bi", poses[:, :3, :3], self._centres) + poses[:, :3, 3]
        lower = (np.linalg.norm(c[pairs[:, 0]] - c[pairs[:, 1]], axis=1)
                 - self._radii[pairs[:, 0]] - self._radii[pairs[:, 1]])
        for k in np.argsort(lower, kind="stable"):
            if lower[k] >= best:
                break
            a, b = pairs[k]
            self._result.clear()
            d = coal.distance(self._shapes[a], coal.Transform3s(poses[a, :3, :3], poses[a, :3, 3]),
                              self._shapes[b], coal.Transform3s(poses[b, :3, :3], poses[b, :3, 3]),
                              self._request, self._result)
            best = min(best, float(d))
        return best

    def _poses(self, q: np.ndarray, world_T_object: np.ndarray | None) -> np.ndarray:
        found = self._cg.body_poses(q)
        if world_T_object is not None:
            found["object"] = world_T_object
        out = np.tile(np.eye(4), (len(self._names), 1, 1))
        for i, n in enumerate(self._names):
            if n in found:
                out[i] = found[n]
        return out

    def gaps(self, q_full: np.ndarray, arm: int, qa: np.ndarray,
             world_T_object: np.ndarray | None) -> np.ndarray:
        """(N,) smallest gap [m] with arm ``arm``'s joints at ``qa`` (N, n) [rad], the rest of the
        configuration ``q_full`` (2n,); the gaps the arm does not take part in are computed once."""
        sl = self._cg.robot.arm_slice(arm)
        with_object = world_T_object is not None and self._cg.object_size is not None
        T_obj = np.asarray(world_T_object, dtype=float) if with_object else None
        key = (arm, with_object)
        if key not in self._split:
            self._split[key] = (self._pairs_of(arm, False, with_object),
                                self._pairs_of(arm, True, with_object))
        static_pairs, moving_pairs = self._split[key]
        q = q_full.copy()
        q[sl] = qa[0]
        # the other arm and the object stay put along a self-motion: one static gap per stop
        other = np.delete(q_full, np.arange(q_full.size)[sl])
        memo = (key, other.tobytes(), None if T_obj is None else T_obj.tobytes())
        if self._static[0] != memo:
            self._static = (memo, self._min_gap(static_pairs, self._poses(q, T_obj), math.inf))
        static = self._static[1]
        out = np.empty(len(qa))
        for i in range(len(qa)):
            q[sl] = qa[i]
            out[i] = self._min_gap(moving_pairs, self._poses(q, T_obj), static)
        return out


_HULLS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # robot -> _HullGaps


def _exact_where_close(robot: DualArm, q_full: np.ndarray, arm: int, qa: np.ndarray,
                       clearance: np.ndarray, world_T_object: np.ndarray | None,
                       limit: float) -> np.ndarray:
    """The capsules' gaps, with the model's own gap (:class:`_HullGaps`, coal on the collision
    bodies' hulls) wherever the capsules say a sample is closer than ``limit`` [m].

    The skeleton capsules are a fast screen; near the hands they can be far too conservative
    (the xArm7's forearm capsule, 0.11 m around its skeleton: -20 mm at the grasp where coal
    measures 28 mm), so where they block a sample the bodies themselves decide. ``qa`` (N, n)
    are the moving arm's joints [rad] of the samples, ``q_full`` (2n,) the rest.
    """
    close = np.flatnonzero(clearance < limit)
    if close.size == 0:
        return clearance
    hulls = _HULLS.get(robot)
    if hulls is None:
        hulls = _HULLS[robot] = _HullGaps(robot)
    out = clearance.copy()
    out[close] = hulls.gaps(q_full, arm, qa[close], world_T_object)
    return out


def _exact_along_run(robot: DualArm, q_full: np.ndarray, arm: int, loop: np.ndarray,
                     clearance: np.ndarray, by_limit: np.ndarray, index: int, periodic: bool,
                     world_T_object: np.ndarray | None, limit: float) -> np.ndarray:
    """:func:`_exact_where_close` where it can change the reachable run, and nowhere else.

    From ``index`` each way, up to the first sample that a joint limit or the model's own gap
    blocks, every sample the capsules block gets the bodies' gap (:class:`_HullGaps`); the
    samples beyond keep the capsules' (never more than the bodies'). So the run, and where the
    loop is cut, are those of the bodies' gaps everywhere, for a few coal calls instead of one per
    close sample (35 ms against 2.4 ms per PA10 map). ``clearance`` and ``by_limit`` (N,) are the
    samples' capsule gaps [m] and joint-limit blocks; sample ``i`` is ``loop[i % len(loop)]``
    (tiled helices); ``periodic``: the samples form a closed loop. Returns the gaps (a copy).
    """
    out = clearance.copy()
    m, n = len(loop), len(out)
    seen: dict[int, float] = {}
    for step in (1, -1):
        i = index
        for _ in range(n - 1):
            i += step
            if periodic:
                i %= n
            elif not 0 <= i < n:
                break
            if by_limit[i]:
                break
            if out[i] < limit:
                k = i % m
                if k not in seen:
                    seen[k] = float(_exact_where_close(robot, q_full, arm, loop[k][None], out[i:i + 1],
                                                       world_T_object, limit)[0])
                out[i] = seen[k]
                if out[i] < limit:
                    break
    return out


def _limit_margins(qa: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    return np.min(np.minimum(qa - lower, upper - qa), axis=-1)


def _limit_blocked(qa: np.ndarray, lower: np.ndarray, upper: np.ndarray, q0: np.ndarray,
                   joint_margin: float) -> np.ndarray:
    """(N,) bool: samples ``qa`` (N, n) [rad] that the rehearsal check refuses for a joint limit.

    As :func:`qpctrl.safety.check_path`: every joint needs ``joint_margin`` [rad], except
    one that starts closer (``q0``, a stop next to a limit), which may keep or widen its margin
    but not narrow it; so the self-motion away from a limit the stop left a joint at is open.
    """
    from .safety import LIMIT_TOLERANCE

    m = np.minimum(qa - lower, upper - qa)
    m0 = np.minimum(q0 - lower, upper - q0)
    return np.any(m < np.minimum(joint_margin, m0) - LIMIT_TOLERANCE, axis=-1)


def _reachable(blocked: np.ndarray, index: int) -> np.ndarray:
    """The run of unblocked samples around ``index`` (which always counts as reachable)."""
    n = len(blocked)
    out = np.zeros(n, dtype=bool)
    # the first blocked sample each way ends the run (argmax: the first True)
    ahead, behind = blocked[index + 1:], blocked[:index][::-1]
    hi = index + 1 + (int(np.argmax(ahead)) if ahead.any() else len(ahead))
    lo = index - (int(np.argmax(behind)) if behind.any() else len(behind))
    out[lo:hi] = True
    return out


# ----------------------------------------------------------------------------------------------
# The closed form for an offset-free S-R-S arm (the PA10's DH table)


@dataclass(frozen=True)
class _SRSArm:
    """One arm as an offset-free S-R-S chain in its base frame.

    Orientation chain ``Rz(S1) Ry(S2) Rz(S3) Ry(E1) Rz(E2) Ry(W1) Rz(W2)``; the shoulder centre at
    ``(0, 0, d_shoulder)``, the elbow ``upper`` further along the upper arm, the wrist centre
    ``fore`` along the forearm (the hand is fixed to W2, so a fixed hand fixes the W2 frame).
    """

    world_T_base: np.ndarray
    d_shoulder: float
    upper: float
    fore: float


@lru_cache(maxsize=8)
def _srs_arms(urdf: str) -> tuple[_SRSArm, _SRSArm] | None:
    """Read both arms' S-R-S parameters from the model, or None if it is not such a chain."""
    model = pin.buildModelFromUrdf(urdf)
    rx = {s: pin.utils.rotate("x", s * math.pi / 2) for s in (-1, 1)}
    arms = []
    for p in ("r_", "l_"):
        ids = [model.getJointId(p + j) for j in JOINTS]
        if any(model.joints[i].shortname() != "JointModelRZ" for i in ids):
            return None
        if any(model.parents[ids[k]] != ids[k - 1] for k in range(1, 7)):
            return None
        lengths = []
        for k in range(1, 7):
            M = model.jointPlacements[ids[k]]
            if not np.allclose(M.rotation, rx[-1 if k % 2 == 1 else 1], atol=1e-12):
                return None
            if not np.allclose(M.translation[:2], 0.0, atol=1e-12):
                return None
            lengths.append(float(M.translation[2]))
        if not (abs(lengths[1]) < 1e-12 and abs(lengths[3]) < 1e-12 and abs(lengths[5]) < 1e-12):
            return None
        data = model.createData()
        pin.forwardKinematics(model, data, pin.neutral(model))
        world_T_base = (data.oMi[model.parents[ids[0]]] * model.jointPlacements[ids[0]]).homogeneous
        arms.append(_SRSArm(world_T_base, lengths[0], lengths[2], lengths[4]))
    return arms[0], arms[1]


def _rz(c: np.ndarray, s: np.ndarray) -> np.ndarray:
    n = c.shape[0]
    R = np.zeros((n, 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = c, -s, s, c, 1.0
    return R


def _ry(c: np.ndarray, s: np.ndarray) -> np.ndarray:
    n = c.shape[0]
    R = np.zeros((n, 3, 3))
    R[:, 0, 0], R[:, 0, 2], R[:, 2, 0], R[:, 2, 2], R[:, 1, 1] = c, s, -s, c, 1.0
    return R


def _srs_fk(arm: _SRSArm, qa: np.ndarray):
    """Batched FK in the base frame: rotations of frames 1..7, elbow and wrist centre."""
    c, s = np.cos(qa), np.sin(qa)
    R = np.empty((qa.shape[0], 7, 3, 3))
    cur = _rz(c[:, 0], s[:, 0])
    R[:, 0] = cur
    for k in range(1, 7):
        step = _ry(c[:, k], s[:, k]) if k % 2 == 1 else _rz(c[:, k], s[:, k])
        cur = cur @ step
        R[:, k] = cur
    sh = np.array([0.0, 0.0, arm.d_shoulder])
    elbow = sh + arm.upper * R[:, 1, :, 2]
    wrist = elbow + arm.fore * R[:, 3, :, 2]
    return R, sh, elbow, wrist


def _srs_manipulability(arm: _SRSArm, qa: np.ndarray) -> np.ndarray:
    """w of a batch of arm configurations (N, 7) [m, rad], from the Jacobian's block structure.

    At the wrist centre the Jacobian is ``[[A, 0], [B, C]]``: A (3 x 4) the linear velocities of
    S1..E1, B (3 x 4) their axes, C (3 x 3) the wrist axes. The Schur complement of ``A A^T`` in
    ``J J^T`` is ``C C^T + (B n)(B n)^T`` with n the unit null vector of A, so with A's cofactor
    vector c (``|c|^2 = det(A A^T)``, Cauchy-Binet):
    ``w^2 = |c|^2 det(C)^2 + |adj(C) B c|^2``.
    """
    out = np.empty(qa.shape[0])
    srs_manipulability(np.ascontiguousarray(qa, dtype=float), arm.d_shoulder, arm.upper, arm.fore,
                       out)  # compiled (qpctrl._selfmotion_kernel), per sample
    return out


# ----------------------------------------------------------------------------------------------
# Continuation (any arm of 7 joints or more)


def _null_vector(J: np.ndarray, joint: int) -> np.ndarray:
    """The self-motion direction: the null vector of a 6 x 7 Jacobian; for more joints the
    redundant joint's own self-motion ``N e_j / |N e_j|`` (what the tick does when the operator
    turns joint j), so the map traces the curve the operator's dial drives."""
    if J.shape[1] == 7:
        return np.linalg.svd(J)[2][-1]  # (its sign is kept by the caller's continuity check)
    return joint_self_motion(J, joint)


def _continuation_side(robot: DualArm, q_full: np.ndarray, arm: int, joint: int, direction: float,
                       step: float, max_length: float, blocked_at, tol: float = 1e-12):
    """Trace one way from q_full; returns the arm samples (excluding the start) and whether the
    loop closed. Stops after the first blocked sample, at a closed loop, or at ``max_length``."""
    sl = robot.arm_slice(arm)
    kin = robot.kinematics(q_full)
    target = kin.world_T_hand[arm].copy()
    q = q_full.copy()
    tangent = _null_vector(kin.J_hand[arm], joint) * direction
    out: list[np.ndarray] = []
    travelled, h = 0.0, step
    closed = False
    while travelled < max_length:
        pred = q.copy()
        pred[sl] += h * tangent
        ok = False
        for _ in range(30):
            k = robot.kinematics(pred)
            T = k.world_T_hand[arm]
            err = np.concatenate([T[:3, 3] - target[:3, 3], pin.log3(T[:3, :3] @ target[:3, :3].T)])
            if np.linalg.norm(err) < tol:
                ok = True
                break
            J = k.J_hand[arm]
            pred[sl] -= J.T @ np.linalg.solve(J @ J.T, err)  # Gauss-Newton, minimum norm
        if not ok or np.linalg.norm(pred[sl] - q[sl]) > 1.5 * h:
            h *= 0.5
            if h < 1e-6 * step:
                _log.warning("self-motion continuation stalled after %.3f rad", travelled)
                break
            continue
        travelled += float(np.linalg.norm(pred[sl] - q[sl]))
        new_t = _null_vector(robot.kinematics(pred).J_hand[arm], joint)
        tangent = new_t if new_t @ tangent >= 0 else -new_t
        q = pred
        out.append(q[sl].copy())
        h = step
        if blocked_at(q):
            break
        if travelled > 4 * step and np.linalg.norm(q[sl] - q_full[sl]) < 1.01 * step:
            closed = True  # the next step would pass the start again
            break
    return out, closed


# ----------------------------------------------------------------------------------------------
# Public API


def _check_arm(arm: object) -> int:
    if arm not in (0, 1) or isinstance(arm, bool):
        raise InvalidInput(f"arm must be 0 (arm 1, right) or 1 (arm 2, left), got {arm!r}")
    return int(arm)  # type: ignore[call-overload]


def _check_joint(joint: object) -> str:
    if joint == "E1":
        raise InvalidInput("joint 'E1' cannot be the redundant joint: the elbow does not move in a "
                           f"self-motion; accepted values: {', '.join(REDUNDANT_CANDIDATES)}")
    return check_choice(joint, REDUNDANT_CANDIDATES, "joint")


def _joint_of(robot: DualArm, arm: int, joint: object) -> int:
    """The index (0..6) of the map's redundant joint ``joint`` in arm ``arm``."""
    if robot.capabilities.closed_form_self_motion:  # the S-R-S arm's named joints
        return JOINTS.index(_check_joint(joint))
    if joint in ("auto", "default"):
        raise InvalidInput(f"joint must name one joint of arm {arm + 1}, got {joint!r}; accepted "
                           f"values: {', '.join(candidate_joints(robot, arm))}")
    return robot.redundant_joint_index(joint, arm)


def candidate_joints(robot: DualArm, arm: int) -> tuple[str, ...]:
    """The joints of arm ``arm`` that take part in its self-motion (the PA10: all but E1)."""
    if robot.capabilities.closed_form_self_motion:
        return REDUNDANT_CANDIDATES
    shares = robot.self_motion_shares()[arm]
    return tuple(n for n, sh in zip(robot.short_joint_names(arm), shares, strict=True) if sh >= 1e-6)


def self_motion_map(robot: DualArm, q: object, arm: int, joint: str = "S3",
                    step: float = math.radians(1.0), *, world_T_object: object | None = None,
                    check_object: bool = True, limits: SafetyLimits | None = None,
                    method: str = "auto", max_length: float = 40.0) -> SelfMotionMap:
    """The self-motion of arm ``arm`` at ``q`` with its hand pose held fixed.

    Args:
        robot: the dual-arm model.
        q: (2n,) configuration [rad].
        arm: 0 (arm 1, right) or 1 (arm 2, left).
        joint: the redundant joint (S1, S2, S3, E2, W1 or W2; E1 never moves in a self-motion).
        step: largest joint-space arc length between samples [rad] (default 1 deg).
        world_T_object: (4, 4) the held object's pose [m]; by default the object of the nominal
            grasp as carried at ``q`` (what the rehearsal check uses).
        check_object: include the arm-object gaps in ``clearance``.
        limits: thresholds that block a sample (default: the rehearsal's
            :class:`~qpctrl.safety.SafetyLimits`: 2 deg of joint margin, 10 mm clearance).
        method: ``"auto"`` (closed form where the arm is an offset-free S-R-S chain, such as the
            PA10, else continuation), ``"closed_form"`` or ``"continuation"``.
        max_length: continuation only: longest arc traced each way [rad].

    Returns:
        The :class:`SelfMotionMap`.

    Raises:
        InvalidInput: bad ``q``, ``arm``, ``joint``, ``step`` or ``method``; ``closed_form`` asked
            for an arm that is not an S-R-S chain; the arm exactly at family A (E1 = 0).

    An arm of more than 7 joints has a wider self-motion; the map traces the redundant joint's
    own (``N e_j``, the motion the tick makes when the operator turns that joint).
    """
    t0 = time.perf_counter()
    qv = robot.check_q(q)
    a = _check_arm(arm)
    j = _joint_of(robot, a, joint)
    h = positive_float(step, "step")
    if h > 0.2:
        raise InvalidInput(f"step must be at most 0.2 rad (about 11 deg), got {h}")
    method = check_choice(method, METHODS, "method")
    lim = limits or _default_limits()
    if world_T_object is None and check_object:
        grasp = _nominal_grasp(robot)  # before robot.kinematics(qv): both use the robot's state
        T_obj: np.ndarray | None = cooperative_kinematics(robot.kinematics(qv),
                                                          grasp).world_T_object.copy()
    elif check_object:
        T_obj = as_finite_array(world_T_object, (4, 4), "world_T_object")
    else:
        T_obj = None
    family = robot.singularity(qv)[a].family if robot.capabilities.singular_families else None

    closed_form = method != "continuation" and robot.capabilities.closed_form_self_motion
    srs = _srs_arms(str(robot.path)) if closed_form else None
    result = None
    if srs is not None:
        result = _closed_form_map(robot, qv, a, j, h, lim, T_obj, srs[a], family)
    if result is None:
        if method == "closed_form":
            raise InvalidInput("method 'closed_form' needs an offset-free S-R-S arm (spherical "
                               "shoulder and wrist, the PA10's DH table); accepted values: "
                               f"{', '.join(METHODS)}")
        result = _continuation_map(robot, qv, a, j, h, lim, T_obj, family, max_length)
    k = robot.arm_dof * a + j
    result.joint_limits = (float(robot.lower[k]), float(robot.upper[k]))
    result.elapsed = time.perf_counter() - t0
    _log.debug("self-motion map of arm %d (%s): %d samples, %s, %.2f ms", a + 1, joint,
               len(result), result.method, 1e3 * result.elapsed)
    return result


_GRASPS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _nominal_grasp(robot: DualArm):
    """:func:`qpctrl.cooperative.nominal_grasp` of ``robot``, kept while the robot's scene (its
    nominal configuration, object pose and mass) is the same: a map asks for it every time."""
    key = (None if robot.nominal_q is None else np.asarray(robot.nominal_q).tobytes(),
           None if robot.world_T_object is None else np.asarray(robot.world_T_object).tobytes(),
           robot.object_mass)
    hit = _GRASPS.get(robot)
    if hit is None or hit[0] != key:
        hit = _GRASPS[robot] = (key, nominal_grasp(robot))
    return hit[1]


def _skeletons(robot: DualArm, q_full: np.ndarray, arm: int, elbows: np.ndarray) -> np.ndarray:
    """(N, 2, 6, 3) skeleton points: only the moving arm's elbow changes in a self-motion."""
    pts = robot.skeleton_points(q_full)
    out = np.broadcast_to(pts, (len(elbows),) + pts.shape).copy()
    out[:, arm, 2] = elbows
    return out


class _SwivelSolver:
    """Closed-form self-motion of an S-R-S arm at one hand pose: q as a function of the swivel psi.

    The wrist centre ``wc`` and the shoulder centre ``sh`` are fixed by the hand pose, so the
    elbow lies on a circle about the line ``sh -> wc``; psi is its angle from the current elbow.
    S2, S1 follow from the upper arm's direction, S3 from the forearm's direction in the frame
    after S2, E1 is constant, and E2, W1, W2 are the ZYZ angles of the rest of the hand rotation.
    """

    def __init__(self, arm: _SRSArm, qa: np.ndarray) -> None:
        self.arm = arm
        R, sh, elbow, wrist = _srs_fk(arm, qa[None])
        self.R_wrist = R[0, 6]
        self.sh, self.wc = sh, wrist[0]
        D = self.wc - sh
        dist = float(np.linalg.norm(D))
        self.u = D / dist
        L1, L2 = arm.upper, arm.fore
        a = (L1 * L1 - L2 * L2 + dist * dist) / (2 * dist)
        self.centre = sh + a * self.u
        self.radius = math.sqrt(max(L1 * L1 - a * a, 0.0))
        if self.radius < 1e-9 or abs(math.sin(qa[3])) < 1e-9:
            raise InvalidInput("the arm is exactly at family A (E1 = 0, elbow stretched): its "
                               "self-motion is not one-dimensional there; move E1 off 0 first")
        v1 = elbow[0] - self.centre
        v1 -= (v1 @ self.u) * self.u
        self.v1 = v1 / np.linalg.norm(v1)
        self.v2 = np.cross(self.u, self.v1)
        self.e1 = float(qa[3])
        self.sgn_s2 = 1.0 if qa[1] >= 0 else -1.0
        self.sgn_e1 = 1.0 if math.sin(qa[3]) >= 0 else -1.0
        self.sgn_w1 = 1.0 if qa[5] >= 0 else -1.0
        self.q0 = qa.copy()
        self._params = np.concatenate([self.centre, [self.radius], self.v1, self.v2, self.sh,
                                       self.wc, [arm.upper, arm.fore, self.sgn_s2, self.sgn_e1,
                                                 self.sgn_w1, self.e1], self.R_wrist.reshape(9)])
        q_psi0, _ = self.wrapped(np.zeros(1))
        self.offset = self.q0 - q_psi0[0]  # 2 pi k per joint when the closed form reproduces q

    def wrapped(self, psi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Joint values (N, 7) in (-pi, pi] and elbow positions (N, 3) at swivel angles psi [rad]
        (compiled: :func:`qpctrl._selfmotion_kernel.swivel_joints`). The elbow lies on the circle;
        S1, S2 point the upper arm at it, S3 turns the forearm to the wrist centre (in the frame
        after S2), E1 is constant and E2, W1, W2 are the ZYZ angles of the rest of the hand
        rotation, each on the branch of the configuration the solver was built at."""
        psi = np.ascontiguousarray(psi, dtype=float)
        q, e = np.empty((psi.shape[0], 7)), np.empty((psi.shape[0], 3))
        swivel_joints(psi, self._params, q, e)
        return q, e

    def turn(self, step: float) -> tuple[np.ndarray, np.ndarray]:
        """One full turn of psi from the current configuration, unwrapped (continuous from q),
        spaced evenly by at most ``step`` of joint-space arc length [rad].

        Returns:
            (q (n + 1, 7), elbow (n + 1, 3)); the last sample is psi = 2 pi (the first again, up
            to the joints' winding by multiples of 2 pi).
        """
        # compiled (qpctrl._selfmotion_kernel.swivel_turn): 257 angles, the intervals coarse in
        # joint space subdivided, the samples placed evenly along the joint-space arc length
        return swivel_turn(self._params, np.ascontiguousarray(self.q0, dtype=float), float(step))


def _closed_form_map(robot, qv, a, j, h, lim, T_obj, srs_arm, family) -> SelfMotionMap | None:
    qa = qv[7 * a: 7 * a + 7].copy()
    solver = _SwivelSolver(srs_arm, qa)
    if np.max(np.abs(solver.offset - np.round(solver.offset / _TWO_PI) * _TWO_PI)) > 1e-7:
        _log.info("self-motion map: the closed form does not reproduce arm %d's configuration; "
                  "using continuation", a + 1)
        return None
    q_turn, elbows = solver.turn(h)
    n = len(q_turn) - 1
    winding = q_turn[-1] - q_turn[0]
    loop = q_turn[:n]
    # Everything but the joint values is periodic in psi: one turn of clearance and w serves all.
    world_elbows = elbows[:n] @ srs_arm.world_T_base[:3, :3].T + srs_arm.world_T_base[:3, 3]
    clear_loop = _clearances(_skeletons(robot, qv, a, world_elbows), T_obj, skeleton_radii(robot),
                             _object_half_sizes(robot), moving_arm=a)
    w_loop = _srs_manipulability(srs_arm, loop)
    lower, upper = robot.lower[7 * a: 7 * a + 7], robot.upper[7 * a: 7 * a + 7]
    closed = bool(np.max(np.abs(winding)) < 1e-6)
    if closed:
        qs, w, index = loop, w_loop, 0
        margin = _limit_margins(qs, lower, upper)
        by_limit = _limit_blocked(qs, lower, upper, qa, lim.joint_margin)
        clearance = _exact_along_run(robot, qv, a, loop, clear_loop, by_limit, 0, True, T_obj,
                                     lim.clearance)
        blocked = by_limit | (clearance < lim.clearance)
        others = blocked.copy()
        others[0] = False  # the current sample (index 0) always counts as reachable
        if np.any(others):
            # cut the loop in the middle of the part beyond the first blocked sample each way
            fwd = int(np.argmax(others))
            back = n - 1 - int(np.argmax(others[::-1]))
            start = ((fwd + back) // 2 + 1) % n
            closed = False  # the samples now run from one blocked part to the other
        else:
            start = n - n // 2  # the current sample in the middle
        order = np.roll(np.arange(n), -start)
        qs, w, clearance, margin, blocked, by_limit = (x[order] for x in (qs, w, clearance, margin,
                                                                          blocked, by_limit))
        index = int(np.flatnonzero(order == 0)[0])
    else:
        # A helix: some joints gain 2 pi per turn (typically S3 and E2), so the manifold in joint
        # space goes on; the joint limits end it. Tile five turns, find the reachable run, keep
        # one turn around it (or the run, if longer).
        tiles = range(-2, 3)
        allq = np.concatenate([loop + k * winding for k in tiles])
        allw, allc = np.tile(w_loop, 5), np.tile(clear_loop, 5)
        all_lim = _limit_blocked(allq, lower, upper, qa, lim.joint_margin)
        i0 = 2 * n
        allc = _exact_along_run(robot, qv, a, loop, allc, all_lim, i0, False, T_obj, lim.clearance)
        allb = all_lim | (allc < lim.clearance)
        run = np.flatnonzero(_reachable(allb, i0))
        lo, hi = int(run[0]), int(run[-1])
        if hi - lo + 1 < n:
            start = min(max((lo + hi + 1) // 2 - n // 2, 0), 4 * n)
            stop = start + n
        else:
            start, stop = max(lo - 1, 0), min(hi + 2, 5 * n)
        sel = slice(start, stop)
        qs, w, clearance, blocked = allq[sel], allw[sel], allc[sel], allb[sel]
        margin = _limit_margins(qs, lower, upper)  # (row by row: of the kept samples only)
        by_limit = all_lim[sel]
        index = i0 - start
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(qs, axis=0), axis=1))])
    return SelfMotionMap(arm=a, joint=robot.short_joint_names(a)[j], angle=qs[:, j].copy(), q=qs, w=w,
                         limit_margin=margin, clearance=clearance,
                         reachable=_reachable(blocked, index), s=s, index=index, closed=closed,
                         q_full=qv.copy(), family=family, limits=lim, method="closed_form",
                         limit_blocked=by_limit)


def _continuation_map(robot, qv, a, j, h, lim, T_obj, family, max_length) -> SelfMotionMap:
    sl = robot.arm_slice(a)
    lower, upper = robot.lower[sl], robot.upper[sl]

    radii, half = skeleton_radii(robot), _object_half_sizes(robot)

    seen: dict[bytes, float] = {}

    def clearance_of(q: np.ndarray) -> float:  # the closed form's skeleton capsules, one sample,
        # the bodies' own gap where they say it is too close (as the closed form's)
        key = q.tobytes()
        if key not in seen:
            gap = _clearances(robot.skeleton_points(q)[None], T_obj, radii, half)
            seen[key] = float(_exact_where_close(robot, q, a, q[sl][None], gap, T_obj,
                                                 lim.clearance)[0])
        return seen[key]

    q0 = qv[sl].copy()

    def blocked_at(q: np.ndarray) -> bool:
        return bool(_limit_blocked(q[sl], lower, upper, q0, lim.joint_margin)
                    or clearance_of(q) < lim.clearance)

    fwd, closed = _continuation_side(robot, qv, a, j, +1.0, h, max_length, blocked_at)
    back: list[np.ndarray] = []
    if not closed:
        back, _ = _continuation_side(robot, qv, a, j, -1.0, h, max_length, blocked_at)
    qs = np.array(back[::-1] + [qv[sl].copy()] + fwd)
    index = len(back)
    full = np.tile(qv, (len(qs), 1))
    full[:, sl] = qs
    w = np.array([robot.manipulability(x)[a] for x in full])
    clearance = np.array([clearance_of(x) for x in full])
    margin = _limit_margins(qs, lower, upper)
    by_limit = _limit_blocked(qs, lower, upper, q0, lim.joint_margin)
    blocked = by_limit | (clearance < lim.clearance)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(qs, axis=0), axis=1))])
    return SelfMotionMap(arm=a, joint=robot.short_joint_names(a)[j], angle=qs[:, j].copy(), q=qs, w=w,
                         limit_margin=margin, clearance=clearance,
                         reachable=_reachable(blocked, index), s=s, index=index, closed=closed,
                         q_full=qv.copy(), family=family, limits=lim, method="continuation",
                         limit_blocked=by_limit)


def self_motion_ends(robot: DualArm, smap: SelfMotionMap) -> list[str]:
    """Why the reachable self-motion ends, each way: the joint and the limit, or the two bodies
    (the rehearsal's exact geometry), that block the first sample beyond it; or that the map
    itself ends there (a continuation's length) or is a closed loop (no end).

    Args:
        robot: the dual-arm model the map was made with.
        smap: a map from :func:`self_motion_map`.
    """
    reach = np.flatnonzero(smap.reachable)
    if smap.closed and len(reach) == len(smap):
        return ["the self-motion is a closed loop, free all the way round"]
    sl = smap._arm_slice
    lower, upper = robot.lower[sl], robot.upper[sl]
    q0 = smap.q[smap.index]
    out = []
    for step, word in ((+1, "forwards"), (-1, "backwards")):
        k = int(reach[-1] + 1) if step > 0 else int(reach[0] - 1)
        name = f"{smap.joint} {word}"
        if not 0 <= k < len(smap):
            out.append(f"{name}: the traced self-motion ends at {smap.joint} = "
                       f"{smap.angle[reach[-1] if step > 0 else reach[0]]:+.3f} rad")
            continue
        if smap.blocked_by_limits[k]:
            m = np.minimum(smap.q[k] - lower, upper - smap.q[k])
            need = np.minimum(smap.limits.joint_margin, np.minimum(q0 - lower, upper - q0))
            j = int(np.argmax(need - m))
            side = "lower" if smap.q[k, j] - lower[j] < upper[j] - smap.q[k, j] else "upper"
            lim = lower[j] if side == "lower" else upper[j]
            out.append(f"{name}: joint {robot.arm_joints[smap.arm][j]} reaches its {side} limit "
                       f"({lim:+.3f} rad, margin {math.degrees(smap.limits.joint_margin):.0f} deg) at "
                       f"{smap.joint} = {smap.angle[k]:+.3f} rad")
        else:
            where = ""
            try:
                from .safety import _clearance

                cfg = smap.configuration(k)
                T_obj = cooperative_kinematics(robot.kinematics(cfg), nominal_grasp(robot)).world_T_object
                gap, bodies = _clearance(robot, cfg, T_obj)
                where = f" between {bodies} (gap {1e3 * gap:.0f} mm)"
            except Exception:  # noqa: BLE001 - the bodies are a detail of the message
                pass
            out.append(f"{name}: a collision{where} at {smap.joint} = {smap.angle[k]:+.3f} rad "
                       f"(clearance {1e3 * smap.limits.clearance:.0f} mm required)")
    return out


def suggest_target(smap: SelfMotionMap, w_goal: float,
                   robot: DualArm | None = None) -> tuple[np.ndarray | None, str]:
    """The configuration the ghost should move to, or None and why not.

    Args:
        smap: a map from :func:`self_motion_map`.
        w_goal: the manipulability to reach, usually the threshold plus a margin [m, rad].
        robot: the model the map was made with; with it, a "no" names what ends the self-motion
            each way (:func:`self_motion_ends`).

    Returns:
        ``(q, message)``: q (14,) [rad] of :meth:`SelfMotionMap.best`, or None when no reachable
        sample reaches ``w_goal``; the message says where the target is, or (when None) the best
        w the arm can reach, the nearest singular family and what to try instead.
    """
    i = smap.best(w_goal)
    name = f"arm {smap.arm + 1} {smap.joint}"
    if i is not None:
        a0, a1 = smap.angle[smap.index], smap.angle[i]
        return smap.configuration(i), (
            f"{name}: move from {a0:+.3f} to {a1:+.3f} rad ({math.degrees(a1 - a0):+.1f} deg, "
            f"{smap.path_length()[i]:.2f} rad of self-motion) for w = {smap.w[i]:.3f} "
            f">= {w_goal:.3f}")
    reach = np.flatnonzero(smap.reachable)
    k = reach[np.argmax(smap.w[reach])]
    fam = smap.family
    blocked = []
    if np.any(smap.blocked_by_limits & ~smap.reachable):
        blocked.append("joint limits")
    if np.any(smap.blocked_by_collision & ~smap.reachable):
        blocked.append("collisions")
    why = f"; the self-motion is cut by {' and '.join(blocked)}" if blocked else ""
    if robot is not None:
        why += "; " + "; ".join(self_motion_ends(robot, smap))
    i0 = smap.index
    if smap.blocked_by_limits[i0] or smap.blocked_by_collision[i0]:
        why += (f"; the current configuration itself is within the margins (joint margin "
                f"{math.degrees(smap.limit_margin[i0]):.1f} deg, clearance "
                f"{1e3 * smap.clearance[i0]:.0f} mm), so the rehearsal check refuses any path from it")
    return None, (
        f"{name}: no reachable self-motion reaches w = {w_goal:.3f} (best {smap.w[k]:.3f} at "
        f"{smap.joint} = {smap.angle[k]:+.3f} rad){why}." + (
            f" Nearest singular family {fam.name} ({fam.value}); S3 self-motion escapes it: "
            f"{fam.s3_escape}." if fam is not None else "") +
        " Try the other arm's redundant joint, or lower the object.")


@dataclass(frozen=True)
class JointChoice:
    """Outcome of :func:`auto_redundant_joint`.

    Attributes:
        joint: the chosen redundant joint (``"S3"``...).
        reason: one sentence saying why.
        best_w: per candidate, the highest w reachable by driving that joint [m, rad].
        reaches_goal: per candidate, whether that w is at least ``w_goal``.
        travel: per candidate, how far that joint turns on the way to its target (the nearest
            sample with w >= ``w_goal``, else its highest w) [rad]; per radian of self-motion,
            the joint's authority over it.
    """

    joint: str
    reason: str
    best_w: dict[str, float]
    reaches_goal: dict[str, bool]
    travel: dict[str, float] = field(default_factory=dict)


def _driven_run(smap: SelfMotionMap) -> np.ndarray:
    """Reachable samples that driving the map's joint can pass: between its turning points."""
    run = smap.reachable.copy()
    turns = smap.turning_points()
    i0 = smap.index
    for t in turns:
        if t > i0:
            run[t + 1:] = False
        elif t < i0:
            run[:t] = False
    return run


def auto_redundant_joint(robot: DualArm, q: object, arm: int, w_goal: float,
                         candidates: tuple[str, ...] | None = None,
                         step: float = math.radians(1.0), prefer: str | None = None,
                         **kwargs) -> JointChoice:
    """Pick the redundant joint for arm ``arm`` at ``q`` that leads to the best w.

    The self-motion itself is the same whichever joint drives it; what differs is how far a rate
    command on joint j can drive it: only until j reverses (a turning point, where the null
    vector's j-th component vanishes and the other joints' rates grow without bound). So for each
    candidate the highest w over the reachable samples between its turning points counts. The
    order: reaching ``w_goal`` first; then the shorter self-motion to it (or, when none reaches
    it, the higher w). Among the joints equal on those, ``prefer`` (the operator's usual joint)
    unless it turns less than half as far on the way as the one that turns the most; else that
    one (the most authority over the self-motion: the gentlest motion for a given rate of it; a
    joint that barely turns would race the rest of the arm).

    Args:
        robot, q, arm: as for :func:`self_motion_map`.
        w_goal: the manipulability wanted [m, rad].
        candidates: joints to consider (names as :meth:`DualArm.short_joint_names`; E1 is refused); default
            every joint that takes part in the self-motion (:func:`candidate_joints`).
        step, kwargs: passed to :func:`self_motion_map`.
        prefer: the joint kept on a tie (see above); default the robot's default redundant
            joint (the PA10's S3).

    Returns:
        A :class:`JointChoice`.
    """
    goal = positive_float(w_goal, "w_goal")
    a = _check_arm(arm)
    short = robot.short_joint_names(a)
    if candidates is None:
        candidates = candidate_joints(robot, a)
    if not candidates:
        raise InvalidInput(f"candidates must name at least one of "
                           f"{', '.join(candidate_joints(robot, a))}")
    names = [short[_joint_of(robot, a, c)] for c in candidates]
    if prefer is None:
        prefer = short[robot.redundant_joint_index("default", a)]
    base = self_motion_map(robot, q, arm, names[0], step, **kwargs)
    best_w: dict[str, float] = {}
    reach: dict[str, bool] = {}
    dist: dict[str, float] = {}
    travel: dict[str, float] = {}
    for name in names:
        jj = short.index(name)
        k = robot.arm_slice(base.arm).start + jj
        m = SelfMotionMap(**{**base.__dict__, "joint": name, "angle": base.q[:, jj].copy(),
                             "joint_limits": (float(robot.lower[k]), float(robot.upper[k]))})
        run = _driven_run(m)
        w = np.where(run, m.w, -np.inf)
        best_w[name] = float(w.max())
        ok = run & (m.w >= goal)
        reach[name] = bool(ok.any())
        length = m.path_length()
        if ok.any():
            dist[name] = float(length[ok].min())
            target = int(np.flatnonzero(ok)[np.argmin(length[ok])])
        else:
            dist[name] = math.inf
            target = int(np.argmax(w))
        # no turning point of this joint lies on its driven run: its travel is the difference
        travel[name] = abs(float(m.angle[target] - m.angle[m.index]))

    def rank(n: str) -> tuple:
        return (not reach[n], round(dist[n], 6) if reach[n] else -round(best_w[n], 6))

    first = min(rank(n) for n in names)
    tied = [n for n in names if rank(n) == first]
    most = max(travel[n] for n in tied)
    # keep the preferred joint (the operator's usual one) unless it has under half the authority
    if prefer in tied and travel[prefer] >= 0.5 * most:
        choice = prefer
    else:
        choice = max(tied, key=lambda n: travel[n])
    tied.remove(choice)
    if reach[choice]:
        reason = (f"arm {arm + 1}: {choice} reaches w >= {goal:.3f} after {dist[choice]:.2f} rad of "
                  f"self-motion (highest w {best_w[choice]:.3f} before {choice} turns back or is blocked)")
    else:
        reason = (f"arm {arm + 1}: no joint reaches w = {goal:.3f}; {choice} gets highest, "
                  f"w = {best_w[choice]:.3f}" + (f" (nearest singular family {base.family.name})"
                                                 if base.family is not None else ""))
    if tied:
        reason += (f", turning {travel[choice]:.2f} rad on the way (as far as {', '.join(tied)} "
                   f"get, turning {', '.join(f'{travel[n]:.2f}' for n in tied)} rad)")
    others = ", ".join(f"{n} {best_w[n]:.3f}" for n in names if n != choice)
    if others:
        reason += f"; others: {others}"
    return JointChoice(choice, reason, best_w, reach, travel)


# ----------------------------------------------------------------------------------------------
# Figure


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) index of every run of True in ``mask``."""
    if not mask.any():
        return []
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    return [(int(a), int(b) - 1) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def plot_self_motion(smap: SelfMotionMap, threshold: float, path, w_goal: float | None = None,
                     title: str | None = None):
    """Write a figure of w along the self-motion, against the redundant joint and the arc length.

    Top: w against the redundant joint's value [deg] (the curve folds back at turning points):
    reachable samples solid, the rest dashed grey; the joint values where the self-motion is
    blocked by a joint limit (red) or a collision (orange) shaded; the redundant joint's own limits
    as vertical lines. Bottom: the same w against the signed arc length from the current sample
    [rad] (single-valued, so the blocked intervals are exact), with the redundant joint's value on
    the right axis. Both: the threshold, the current sample (black dot) and the best target for
    ``w_goal`` (magenta star; default goal: the threshold).

    Args:
        smap: the map.
        threshold: the HOLD threshold on w [m, rad].
        path: the PNG to write.
        w_goal: the w the target must reach (default ``threshold``).
        title: the figure title (default: arm, joint, family, outcome).

    Returns:
        The path written, as a :class:`pathlib.Path`.
    """
    from pathlib import Path

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    thr = positive_float(threshold, "threshold")
    goal = thr if w_goal is None else positive_float(w_goal, "w_goal")
    best = smap.best(goal)
    deg = np.degrees(smap.angle)
    s = smap.s - smap.s[smap.index]
    fig = Figure(figsize=(9.0, 6.6), constrained_layout=True)
    FigureCanvasAgg(fig)
    top, bottom = fig.subplots(2, 1)
    lim_runs = _runs(smap.blocked_by_limits)
    col_runs = _runs(smap.blocked_by_collision & ~smap.blocked_by_limits)
    shade = {"limits": ((0.85, 0.15, 0.12), lim_runs), "collision": ((1.0, 0.55, 0.0), col_runs)}
    for label, (color, runs) in shade.items():
        for k, (a, b) in enumerate(runs):
            lo, hi = deg[a: b + 1].min(), deg[a: b + 1].max()
            kw = {"label": f"blocked by {label}" if k == 0 else None}
            top.axvspan(lo - 0.25, hi + 0.25, color=color, alpha=0.16, lw=0, **kw)
            bottom.axvspan(s[a], s[b], color=color, alpha=0.16, lw=0, **kw)
    for ax, x in ((top, deg), (bottom, s)):
        reach = np.where(smap.reachable, smap.w, np.nan)
        other = np.where(~smap.reachable, smap.w, np.nan)
        ax.plot(x, other, color="0.55", lw=1.2, ls="--", label="not reachable")
        ax.plot(x, reach, color=(0.10, 0.30, 0.65), lw=2.0, label="reachable")
        ax.axhline(thr, color=(0.85, 0.1, 0.1), lw=1.0, ls=":", label=f"threshold {thr:g}")
        if goal != thr:
            ax.axhline(goal, color=(0.78, 0.16, 0.62), lw=0.8, ls=":", label=f"goal {goal:g}")
        ax.plot(x[smap.index], smap.w[smap.index], "o", color="black", ms=7, label="current", zorder=5)
        if best is not None:
            ax.plot(x[best], smap.w[best], "*", color=(1.0, 0.25, 0.85), mec="black", ms=15,
                    label="best target", zorder=6)
        ax.set_ylabel("manipulability w [m, rad]")
        ax.grid(alpha=0.3)
        ax.set_ylim(0.0, max(0.3, float(np.nanmax(smap.w)) * 1.3))
    # the redundant joint's own limits (the model's, not shrunk by the margin)
    for v in smap.joint_limits:
        top.axvline(np.degrees(v), color=(0.85, 0.15, 0.12), lw=1.2)
    top.set_xlabel(f"{smap.joint} [deg]")
    bottom.set_xlabel("arc length along the self-motion from the current configuration [rad]")
    twin = bottom.twinx()
    twin.plot(s, deg, color="0.35", lw=0.8, alpha=0.7)
    twin.set_ylabel(f"{smap.joint} [deg] (thin line)")
    for t in smap.turning_points():
        twin.plot(s[t], deg[t], "v", color="0.35", ms=5)
    top.legend(loc="upper left", fontsize=8, ncol=4)
    if title is None:
        fam = smap.family
        outcome = (f"best target {smap.joint} = {deg[best]:+.1f} deg, w = {smap.w[best]:.3f}"
                   if best is not None else
                   f"no reachable sample reaches w = {goal:g} (best {smap.w[smap.reachable].max():.3f})")
        title = (f"arm {smap.arm + 1}, {smap.joint} self-motion with the hand held; nearest singular "
                 f"family {fam.name}\n{outcome}") if fam is not None else \
            f"arm {smap.arm + 1}, {smap.joint} self-motion with the hand held\n{outcome}"
    fig.suptitle(title, fontsize=9.5)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    return out
