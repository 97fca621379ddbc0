"""DualArm: API, Jacobians and the exact manipulability gradient against finite differences,
null vectors, the singular-family classifier, and errors."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest
from conftest import worst_gradient_error

import qpctrl
from qpctrl.description import DUAL_SCENE
from qpctrl.robot import SingularFamily

H = 1e-6  # central-difference step [rad]


def test_public_api_shapes(robot) -> None:
    assert robot.nq == 14
    assert robot.joint_names == tuple(p + j for p in ("r_", "l_")
                                      for j in ("S1", "S2", "S3", "E1", "E2", "W1", "W2"))
    q = np.zeros(14)
    assert robot.lower.shape == robot.upper.shape == robot.velocity_limit.shape == (14,)
    assert robot.base_poses.shape == (2, 4, 4)
    assert robot.flange_poses(q).shape == (2, 4, 4)
    assert robot.manipulability(q).shape == (2,)
    # Arm 1 is the right arm (world -y), arm 2 the left.
    assert robot.base_poses[0, 1, 3] < 0 < robot.base_poses[1, 1, 3]


def test_straight_up_is_singular(robot) -> None:
    """q = 0 stretches the elbow (family A): w = 0, flange 1.317 m above each base."""
    q = np.zeros(14)
    np.testing.assert_allclose(robot.manipulability(q), 0.0, atol=1e-12)
    z = robot.flange_poses(q)[:, 2, 3] - robot.base_poses[:, 2, 3]
    np.testing.assert_allclose(z, 1.317, atol=1e-12)


def _log_error(T_plus: np.ndarray, T_minus: np.ndarray) -> np.ndarray:
    """World-axes twist that takes T_minus to T_plus: [dp; log(R+ R-^T)]."""
    return np.concatenate([T_plus[:3, 3] - T_minus[:3, 3],
                           pin.log3(T_plus[:3, :3] @ T_minus[:3, :3].T)])


@pytest.mark.parametrize("frame", ["flange", "ft_frame", "hand"])
def test_jacobians_match_finite_differences(robot, configs, frame) -> None:
    offset = np.array([[0.01, -0.02, 0.3], [0.0, 0.05, 0.295]])
    worst, worst_col = 0.0, None
    for q in configs[:40]:
        J = robot.jacobians(q, frame, offset=offset)
        for k in range(14):
            e = np.zeros(14)
            e[k] = H
            Tp, Tm = robot.frame_poses(q + e, frame), robot.frame_poses(q - e, frame)
            a = k // 7
            for T in (Tp, Tm):
                T[:, :3, 3] += np.einsum("aij,aj->ai", T[:, :3, :3], offset)
            fd = _log_error(Tp[a], Tm[a]) / (2 * H)
            err = np.abs(fd - J[a][:, k % 7]).max()
            if err > worst:
                worst, worst_col = err, robot.joint_names[k]
    assert worst < 1e-7, f"worst column {worst_col}: {worst:.2e}"


def test_manipulability_gradient_matches_central_differences(robot, configs) -> None:
    worst, worst_col = worst_gradient_error(robot, configs[:100], H)
    assert worst < 1e-7, f"worst column {worst_col}: {worst:.2e}"


def test_manipulability_is_point_and_frame_invariant(robot, configs) -> None:
    for q in configs[:20]:
        w = robot.manipulability(q)
        for frame in ("flange", "hand"):
            J = robot.jacobians(q, frame, offset=np.full((2, 3), 0.4))
            np.testing.assert_allclose([math.sqrt(np.linalg.det(Ja @ Ja.T)) for Ja in J], w,
                                       rtol=1e-10)


def test_null_vectors(robot, configs) -> None:
    for q in configs[:50]:
        J = robot.jacobians(q)
        n, c = robot.null_vectors(q), robot.null_vectors_cofactor(q)
        w = robot.manipulability(q)
        for a in range(2):
            assert np.abs(J[a] @ n[a]).max() < 1e-12
            assert np.linalg.norm(n[a]) == pytest.approx(1.0, abs=1e-12)
            # Cauchy-Binet: |c| = sqrt(det(J J^T)) = w
            assert np.linalg.norm(c[a]) == pytest.approx(w[a], rel=1e-9)
            # the SVD null vector spans the same line
            v = np.linalg.svd(J[a])[2][-1]
            assert abs(abs(v @ n[a]) - 1.0) < 1e-9
            # the elbow never takes part in the self-motion
            assert abs(n[a][3]) < 1e-9


def _family_configuration(family: SingularFamily, rng: np.random.Generator,
                          robot) -> np.ndarray:
    q = rng.uniform(robot.lower[:7] * 0.8, robot.upper[:7] * 0.8)
    half = math.pi / 2
    if family is SingularFamily.A:
        q[3] = 0.0
    elif family in (SingularFamily.B_PLUS, SingularFamily.B_MINUS):
        q[1], q[2] = 0.0, half if family is SingularFamily.B_PLUS else -half
    elif family in (SingularFamily.C_PLUS, SingularFamily.C_MINUS):
        q[5], q[4] = 0.0, half if family is SingularFamily.C_PLUS else -half
    else:
        q[1], q[5] = 0.0, 0.0
    return q


@pytest.mark.parametrize("family", list(SingularFamily))
def test_singular_families_are_singular_and_classified(robot, family) -> None:
    rng = np.random.default_rng(7)
    for _ in range(20):
        arm1 = _family_configuration(family, rng, robot)
        q = np.concatenate([arm1, np.array(DUAL_SCENE.nominal_q[7:])])
        w = robot.manipulability(q)
        sigma_min = np.linalg.svd(robot.jacobians(q)[0], compute_uv=False)[-1]
        assert sigma_min < 1e-12, f"{family}: smallest singular value {sigma_min:.2e}"
        assert w[0] < 1e-6, f"{family}: w = {w[0]:.2e}"  # sqrt of a rounding-level determinant
        report = robot.singularity(q)[0]
        assert report.distances[family] < 1e-12
        assert report.distance < 1e-12
        assert report.manipulability == pytest.approx(w[0])


def test_classifier_distance_grows_away_from_the_family(robot) -> None:
    q = np.array(DUAL_SCENE.nominal_q)
    q[3] = 0.2  # elbow 0.2 rad from stretched
    rep = robot.singularity(q)[0]
    assert rep.distances[SingularFamily.A] == pytest.approx(0.2)


def test_unknown_model_lists_known_names() -> None:
    with pytest.raises(qpctrl.ModelError, match="known models: dual_pa10"):
        qpctrl.load_robot("pa11")


def test_unreadable_and_malformed_model_files(tmp_path) -> None:
    with pytest.raises(qpctrl.ModelError, match="no such file"):
        qpctrl.load_robot(tmp_path / "missing.urdf")
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'></robot")
    with pytest.raises(qpctrl.ModelError, match="malformed"):
        qpctrl.load_robot(bad)
    single = qpctrl._paths.models_dir() / "pa10" / "pa10.urdf"
    with pytest.raises(qpctrl.ModelError, match="not a dual 7-DOF arm"):
        qpctrl.load_robot(single)


@pytest.mark.parametrize("q, match", [
    (np.zeros(13), r"shape \(14,\)"),
    (np.zeros((2, 7)), r"shape \(14,\)"),
    (np.full(14, np.nan), "finite"),
    ("abc", "real numbers"),
    (np.zeros(14, dtype=bool), "real numbers"),
    (np.zeros(14, dtype=complex), "real numbers"),
])
def test_bad_configuration(robot, q, match) -> None:
    with pytest.raises(qpctrl.InvalidInput, match=match) as info:
        robot.manipulability(q)
    assert isinstance(info.value, ValueError)


def test_unknown_frame(robot) -> None:
    with pytest.raises(qpctrl.InvalidInput, match="accepted values: flange, ft_frame, hand"):
        robot.jacobians(np.zeros(14), "tcp")


def test_arm_index_is_zero_based_across_the_api(robot) -> None:
    """One numbering: index 0 is arm 1 (r_), index 1 is arm 2 (l_), in every public object."""
    q = np.array(DUAL_SCENE.nominal_q)
    q[7 + 5] = 0.0  # arm 2's W1 = 0: its S3 takes no part in the self-motion
    reports = robot.singularity(q)
    assert [r.arm for r in reports] == [0, 1]
    assert robot.arm_slice(1) == slice(7, 14)
    assert robot.joint_names[robot.arm_slice(1)][0] == "l_S1"
    ctrl = qpctrl.Controller(robot)
    tick = ctrl.step(q, qpctrl.Command(qpctrl.Mode.REDUNDANCY, redundant_rates=(0.05, 0.05)))
    weak = tick.weak_authority
    assert [w.arm for w in weak] == [1]
    assert weak[0].joint == "l_S3"
    assert "arm 2" in tick.describe()


def test_copy_has_its_own_data_for_another_thread(robot):
    """A background path check uses robot.copy(): both instances compute at once and agree
    with a serial run (one instance shares one Pinocchio data and must not be used so)."""
    import threading

    rng = np.random.default_rng(11)
    qa = rng.uniform(robot.lower, robot.upper, size=(1500, 14))
    qb = rng.uniform(robot.lower, robot.upper, size=(1500, 14))
    expected = np.array([robot.flange_poses(q) for q in qb])
    other = robot.copy()
    assert other._data is not robot._data
    got = np.empty_like(expected)

    def work() -> None:
        for k, q in enumerate(qb):
            got[k] = other.flange_poses(q)

    thread = threading.Thread(target=work)
    thread.start()
    for q in qa:  # the main thread keeps computing meanwhile
        robot.kinematics(q)
    thread.join()
    np.testing.assert_array_equal(got, expected)
    np.testing.assert_allclose(other.manipulability(qa[0]), robot.manipulability(qa[0]), rtol=0, atol=0)
