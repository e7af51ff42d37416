import math

import numpy as np
import pytest

from roboicl_core.geometry import (
    accumulate_pose,
    mat_to_quat,
    orientation_error,
    pose_delta,
    quat_conj,
    quat_from_rotvec,
    quat_mul,
    quat_normalize,
    quat_to_mat,
    rotvec_between,
    rotvec_from_quat,
    wrap_angle,
)

S = math.sqrt(0.5)


def rot_x(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_z(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def same_rotation(q1, q2, atol=1e-12):
    return np.allclose(quat_to_mat(q1), quat_to_mat(q2), atol=atol)


def random_quats(n, seed=0):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_hamilton_product_known_values():
    i, j, k = [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]
    assert np.allclose(quat_mul(i, j), k)
    assert np.allclose(quat_mul(j, i), [0, 0, 0, -1])
    q = quat_normalize([1, 2, 3, 4])
    assert np.allclose(quat_mul(q, quat_conj(q)), [1, 0, 0, 0])


def test_product_composes_matrices_left_to_right():
    for a, b in zip(random_quats(20, 1), random_quats(20, 2)):
        assert np.allclose(quat_to_mat(quat_mul(a, b)), quat_to_mat(a) @ quat_to_mat(b))


def test_rotvec_exponential_known_values():
    assert np.allclose(quat_from_rotvec([0, 0, math.pi / 2]), [S, 0, 0, S])
    assert np.allclose(quat_from_rotvec([math.pi, 0, 0]), [0, 1, 0, 0], atol=1e-15)
    assert np.allclose(quat_to_mat(quat_from_rotvec([0.3, 0, 0])), rot_x(0.3))


def test_small_angle_rule_is_the_reference_one():
    r = np.array([4e-11, -2e-11, 1e-11])
    expected = np.r_[1.0, 0.5 * r]
    assert np.array_equal(quat_from_rotvec(r), expected / np.linalg.norm(expected))
    assert np.array_equal(quat_from_rotvec([0, 0, 0]), [1.0, 0, 0, 0])


def test_rotvec_roundtrip_and_sign_invariance():
    rng = np.random.default_rng(3)
    for _ in range(50):
        axis = rng.normal(size=3)
        r = axis / np.linalg.norm(axis) * rng.uniform(0, math.pi - 1e-6)
        q = quat_from_rotvec(r)
        assert np.allclose(rotvec_from_quat(q), r, atol=1e-9)
        assert np.allclose(rotvec_from_quat(-q), r, atol=1e-9)
    assert np.allclose(rotvec_from_quat([1, 1e-14, 0, 0]), [2e-14, 0, 0])


def test_matrix_roundtrip_including_half_turns():
    for q in random_quats(50, 4):
        back = mat_to_quat(quat_to_mat(q))
        assert back[0] >= 0
        assert np.allclose(back, q if q[0] >= 0 else -q, atol=1e-12)
    for r in ([math.pi, 0, 0], [0, math.pi, 0], [0, 0, math.pi], [1.7, -1.7, 1.0]):
        q = quat_from_rotvec(np.asarray(r) / np.linalg.norm(r) * math.pi)
        assert same_rotation(mat_to_quat(quat_to_mat(q)), q)


def test_orientation_error():
    q = quat_from_rotvec([0.1, 0.2, -0.3])
    assert orientation_error(q, q) == pytest.approx(0, abs=1e-7)
    assert orientation_error(q, -q) == pytest.approx(0, abs=1e-7)
    assert orientation_error(q, 2 * q) == pytest.approx(0, abs=1e-7)  # scale-free
    q2 = quat_mul(quat_from_rotvec([0, 0, 0.4]), q)
    assert orientation_error(q, q2) == pytest.approx(0.4, abs=1e-12)


def test_rotvec_between_is_world_frame_difference():
    qp, qt = random_quats(2, 5)
    r = rotvec_between(qt, qp)
    R = quat_to_mat(qt) @ quat_to_mat(qp).T
    assert np.allclose(quat_to_mat(quat_from_rotvec(r)), R, atol=1e-12)


def test_accumulate_known_pose():
    out = accumulate_pose([0.1, 0.2, 0.3, 1, 0, 0, 0], [0.01, -0.02, 0.03, 0, 0, math.pi / 2])
    assert np.allclose(out, [0.11, 0.18, 0.33, S, 0, 0, S])


def test_accumulate_multiplies_on_the_left_world_frame():
    start = np.r_[0, 0, 0, quat_from_rotvec([math.pi / 2, 0, 0])]
    out = accumulate_pose(start, [0, 0, 0, 0, 0, math.pi / 2])
    # world z after body x: R = Rz Rx, not Rx Rz
    assert np.allclose(quat_to_mat(out[3:]), rot_z(math.pi / 2) @ rot_x(math.pi / 2))
    assert not np.allclose(quat_to_mat(out[3:]), rot_x(math.pi / 2) @ rot_z(math.pi / 2))


def test_accumulate_chain_of_rows():
    pose = np.array([0, 0, 0.5, 1, 0, 0, 0.0])
    for _ in range(10):
        pose = accumulate_pose(pose, [0.003, 0, 0, 0, 0, 0.015])
    assert np.allclose(pose[:3], [0.03, 0, 0.5])
    assert np.allclose(pose[3:], quat_from_rotvec([0, 0, 0.15]))
    assert np.linalg.norm(pose[3:]) == pytest.approx(1.0, abs=1e-15)


def test_accumulate_renormalises_small_drift_and_rejects_large():
    out = accumulate_pose([0, 0, 0, 1.04, 0, 0, 0], [0, 0, 0, 0, 0, 0])
    assert np.allclose(out[3:], [1, 0, 0, 0])
    with pytest.raises(ValueError, match="norm"):
        accumulate_pose([0, 0, 0, 1.06, 0, 0, 0], [0, 0, 0, 0, 0, 0])
    with pytest.raises(ValueError, match="norm"):
        accumulate_pose([0, 0, 0, 0.9, 0, 0, 0], [0, 0, 0, 0.1, 0, 0])
    with pytest.raises(ValueError, match="7 numbers"):
        accumulate_pose([0, 0, 0, 1, 0, 0], [0, 0, 0, 0, 0, 0])


def test_pose_delta_inverts_accumulate():
    rng = np.random.default_rng(6)
    for qa, qb in zip(random_quats(20, 7), random_quats(20, 8)):
        a = np.r_[rng.normal(size=3), qa]
        b = np.r_[rng.normal(size=3), qb]
        d = pose_delta(a, b)
        out = accumulate_pose(a, d)
        assert np.allclose(out[:3], b[:3])
        assert same_rotation(out[3:], b[3:], atol=1e-9)
    d = pose_delta([0, 0, 0, 1, 0, 0, 0], [0.01, 0, 0, *quat_from_rotvec([0, 0.1, 0])])
    assert np.allclose(d, [0.01, 0, 0, 0, 0.1, 0])


def test_wrap_angle():
    assert np.allclose(wrap_angle([0.1, 2 * math.pi + 0.1, -2 * math.pi - 0.1, 3.5]),
                       [0.1, 0.1, -0.1, 3.5 - 2 * math.pi])


def test_wrap_angle_sends_both_pi_and_minus_pi_to_minus_pi_and_a_scalar_to_the_scalar_formula():
    assert float(wrap_angle(math.pi)) == float(wrap_angle(-math.pi)) == -math.pi
    for a in np.random.default_rng(0).uniform(-20.0, 20.0, 1000):
        assert float(wrap_angle(float(a))) == (float(a) + math.pi) % (2 * math.pi) - math.pi


def test_bounded_delta_scales_each_part_to_its_bound_and_reports_arrival():
    from roboicl_core.geometry import bounded_delta, pose_delta

    pose = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    goal = accumulate_pose(pose, [0.3, 0.4, 0.0, 0.0, 0.0, 0.6])
    d, arrived = bounded_delta(pose, goal, 0.05, 0.1)
    assert not arrived
    assert np.isclose(np.linalg.norm(d[:3]), 0.05) and np.isclose(np.linalg.norm(d[3:]), 0.1)
    full = pose_delta(pose, goal)
    assert np.allclose(d[:3] / 0.05, full[:3] / np.linalg.norm(full[:3]))
    near = accumulate_pose(pose, [0.01, 0.0, 0.0, 0.0, 0.0, 0.05])
    d, arrived = bounded_delta(pose, near, 0.05, 0.1)
    assert arrived and np.allclose(accumulate_pose(pose, d), near)
