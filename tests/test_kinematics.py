import importlib.util
import os
import pathlib

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pinocchio as pin  # noqa: E402
import pytest  # noqa: E402

from roboicl_core.geometry import accumulate_pose, mat_to_quat, quat_to_mat  # noqa: E402
from roboicl_core.kinematics import KinematicChain  # noqa: E402
from roboicl_core.types import IKResult  # noqa: E402
from tests.support.toy_arm import HOME_Q, JOINTS, TOY_ARM_XML  # noqa: E402


def _package_dir(name: str) -> pathlib.Path:
    spec = importlib.util.find_spec(name)
    if spec is None:
        pytest.skip(f"{name} is not installed")
    return pathlib.Path(spec.submodule_search_locations[0])


ALOHA_XML = "bimanual_viperx_transfer_cube.xml"
PANDA_URDF = "models/assets/bullet_data/panda_description/urdf/panda_arm_hand.urdf"
PANDA_MJCF = "models/assets/robots/panda/robot.xml"


@pytest.fixture(scope="module")
def toy():
    m = mujoco.MjModel.from_xml_string(TOY_ARM_XML)
    return m, mujoco.MjData(m), KinematicChain.from_mujoco(m, "base", "link6", JOINTS)


@pytest.fixture(scope="module")
def aloha():
    path = _package_dir("gym_aloha") / "assets" / ALOHA_XML  # never import gym_aloha itself
    m = mujoco.MjModel.from_xml_path(str(path))
    return m, mujoco.MjData(m)


def mujoco_pose(m, d, chain, q, body):
    d.qpos[:] = m.qpos0
    for name, v in zip(chain.joint_names, q):
        d.qpos[m.jnt_qposadr[m.joint(name).id]] = v
    mujoco.mj_kinematics(m, d)
    b = m.body(body).id
    return d.xpos[b].copy(), d.xmat[b].reshape(3, 3).copy()


def assert_fk_matches(m, d, chain, body, n=30, atol=1e-9, seed=0):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        q = rng.uniform(chain.lower, chain.upper)
        pose = chain.fk(q)
        p, R = mujoco_pose(m, d, chain, q, body)
        assert np.allclose(pose[:3], p, atol=atol)
        assert np.allclose(quat_to_mat(pose[3:]), R, atol=atol)


def test_toy_arm_fk_matches_mujoco(toy):
    m, d, chain = toy
    assert chain.joint_names == JOINTS and chain.nq == 6
    assert np.allclose(chain.lower, [-3, -2, -2.5, -3, -2, -3])
    assert np.allclose(chain.upper, [3, 2, 2.5, 3, 2, 3])
    assert_fk_matches(m, d, chain, "link6")


@pytest.mark.parametrize("side", ["left", "right"])
def test_aloha_fk_matches_mujoco(aloha, side):
    m, d = aloha
    chain = KinematicChain.from_mujoco(m, f"vx300s_{side}", f"vx300s_{side}/gripper_link")
    assert chain.joint_names == tuple(
        f"vx300s_{side}/{j}"
        for j in ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate")
    )
    assert_fk_matches(m, d, chain, f"vx300s_{side}/gripper_link")


def test_joint_subset_and_order_are_honoured(toy):
    m, d, _ = toy
    names = ("j3", "j1", "j2")
    chain = KinematicChain.from_mujoco(m, "base", "link6", names)
    assert chain.joint_names == names and chain.nq == 3
    q = np.array([0.4, -0.7, 0.2])
    p, R = mujoco_pose(m, d, chain, q, "link6")  # the other joints stay at qpos0
    pose = chain.fk(q)
    assert np.allclose(pose[:3], p, atol=1e-12)
    assert np.allclose(quat_to_mat(pose[3:]), R, atol=1e-12)


def test_joint_anchor_reference_angle_and_static_parents():
    # A displaced hinge anchor, a non-zero ref (MuJoCo rotates by qpos - qpos0) and a rotated,
    # displaced static parent of the root body.
    xml = """
    <mujoco><worldbody>
      <body name="stand" pos="0.5 -0.2 0.3" euler="0.3 0.2 0.1">
        <body name="root" pos="0.1 0 0" quat="0.7071068 0 0 0.7071068">
          <body name="a" pos="0 0 0.2">
            <joint name="ja" axis="0 1 0" pos="0 0 -0.05" ref="0.4" range="-2 2"/>
            <geom size="0.02"/>
            <body name="b" pos="0.2 0 0" euler="0 0.5 0">
              <joint name="jb" axis="1 1 0"/>
              <joint name="jc" type="slide" axis="0 0 1" range="-0.1 0.1"/>
              <geom size="0.02"/>
              <body name="tip" pos="0.1 0.05 0"><geom size="0.01"/></body>
            </body>
          </body>
        </body>
      </body>
    </worldbody></mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    chain = KinematicChain.from_mujoco(m, "root", "tip")
    assert chain.joint_names == ("ja", "jb", "jc")
    assert chain.periodic.tolist() == [False, True, False]  # jb has no range
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = np.array([rng.uniform(-2, 2), rng.uniform(-4, 4), rng.uniform(-0.1, 0.1)])
        p, R = mujoco_pose(m, d, chain, q, "tip")
        pose = chain.fk(q)
        assert np.allclose(pose[:3], p, atol=1e-12)
        assert np.allclose(quat_to_mat(pose[3:]), R, atol=1e-12)


def test_bad_bodies_and_joints_name_the_fix(toy):
    m, _, _ = toy
    with pytest.raises(ValueError, match="not in the MuJoCo model"):
        KinematicChain.from_mujoco(m, "base", "gripper")
    with pytest.raises(ValueError, match="not below root"):
        KinematicChain.from_mujoco(m, "link6", "link2")
    with pytest.raises(ValueError, match="not on the path"):
        KinematicChain.from_mujoco(m, "base", "link3", ("j1", "j5"))


def test_ik_reaches_a_per_step_target_in_three_iterations(toy):
    _, _, chain = toy
    start = chain.fk(HOME_Q)
    target = accumulate_pose(start, [0.02, 0, 0, 0, 0, 0.1])
    res = chain.solve(target, HOME_Q)
    assert isinstance(res, IKResult)
    assert res.success and res.iterations <= 3
    assert res.position_error_m < 1e-4 and res.rotation_error_rad < 1e-3
    reached = chain.fk(res.q)
    assert np.linalg.norm(reached[:3] - target[:3]) == pytest.approx(res.position_error_m, abs=1e-9)
    # Already at the target: no iteration is spent.
    again = chain.solve(reached, res.q)
    assert again.iterations == 0 and again.success


def test_ik_on_the_aloha_arm(aloha):
    m, d = aloha
    chain = KinematicChain.from_mujoco(m, "vx300s_left", "vx300s_left/gripper_link")
    adr = [m.jnt_qposadr[m.joint(n).id] for n in chain.joint_names]
    q0 = m.key_qpos[0][adr]
    target = accumulate_pose(chain.fk(q0), [0.02, 0, 0, 0, 0, 0.1])
    res = chain.solve(target, q0)
    assert res.success and res.position_error_m < 1e-4 and res.rotation_error_rad < 1e-3


def test_ik_stays_within_joint_limits(toy):
    _, _, chain = toy
    q = HOME_Q.copy()
    target = accumulate_pose(chain.fk(q), [0, 0, -0.5, 0, 0, 0])  # into the floor, far from reach
    for _ in range(20):
        q = chain.solve(target, q, iterations=5).q
        assert np.all(q >= chain.lower - 1e-12) and np.all(q <= chain.upper + 1e-12)


def test_ik_failure_is_reported_not_raised(toy):
    _, _, chain = toy
    far = np.array([3.0, 0, 0.2, 1, 0, 0, 0])
    res = chain.solve(far, HOME_Q)
    assert not res.success and res.position_error_m > 1.0
    assert np.all(np.isfinite(res.q))
    for bad in ([np.nan, 0, 0, 1, 0, 0, 0], [0, 0, 0, 0, 0, 0, 0], [0, 0, 0]):
        res = chain.solve(bad, HOME_Q)
        assert not res.success and res.position_error_m == float("inf")
        assert np.array_equal(res.q, HOME_Q)


def test_success_bound_is_configurable(toy):
    m, _, _ = toy
    target = accumulate_pose(
        KinematicChain.from_mujoco(m, "base", "link6").fk(HOME_Q), [0.02, 0, 0, 0, 0, 0.1]
    )
    loose = KinematicChain.from_mujoco(m, "base", "link6", success_position_m=0.05)
    strict = KinematicChain.from_mujoco(m, "base", "link6", success_position_m=1e-9,
                                        success_rotation_rad=1e-9)
    one_loose = loose.solve(target, HOME_Q, iterations=1)
    one_strict = strict.solve(target, HOME_Q, iterations=1)
    assert one_loose.position_error_m == pytest.approx(one_strict.position_error_m)
    assert one_loose.success and not one_strict.success
    # The solver tolerance is a floor for the success bound.
    assert strict.solve(target, HOME_Q, iterations=20).success


def test_panda_urdf_matches_robosuite_mjcf_and_base_pose_moves_it():
    root = _package_dir("robosuite")
    urdf = str(root / PANDA_URDF)
    chain = KinematicChain.from_urdf(urdf, "panda_link7")
    assert chain.joint_names == tuple(f"panda_joint{i}" for i in range(1, 8))  # fingers locked
    m = mujoco.MjModel.from_xml_path(str(root / PANDA_MJCF))
    mj_chain = KinematicChain.from_mujoco(m, "link0", "link7")
    rng = np.random.default_rng(2)
    base = np.array([0.1, -0.2, 0.9, np.cos(0.4), 0, 0, np.sin(0.4)])  # yaw 0.8 rad
    moved = KinematicChain.from_urdf(urdf, "panda_link7", base_pose=base)
    Rb = quat_to_mat(base[3:])
    for _ in range(10):
        q = rng.uniform(chain.lower, chain.upper)
        a, b, c = chain.fk(q), mj_chain.fk(q), moved.fk(q)
        assert np.allclose(a[:3], b[:3], atol=1e-9)
        assert np.allclose(quat_to_mat(a[3:]), quat_to_mat(b[3:]), atol=1e-9)
        assert np.allclose(c[:3], base[:3] + Rb @ a[:3], atol=1e-12)
        assert np.allclose(quat_to_mat(c[3:]), Rb @ quat_to_mat(a[3:]), atol=1e-12)
    hand = KinematicChain.from_urdf(urdf, "panda_hand", base_pose=base)
    q0 = np.array([0, -0.5, 0, -2.2, 0, 1.8, 0.78])
    target = accumulate_pose(hand.fk(q0), [0.02, 0, 0, 0, 0, 0.1])
    res = hand.solve(target, q0)
    assert res.success and res.position_error_m < 1e-4
    with pytest.raises(ValueError, match="not in"):
        KinematicChain.from_urdf(urdf, "panda_gripper_tip")


def test_wrong_vector_lengths_raise(toy):
    _, _, chain = toy
    with pytest.raises(ValueError, match="6 numbers"):
        chain.fk([0, 0, 0])
    with pytest.raises(ValueError, match="6 numbers"):
        chain.solve(chain.fk(HOME_Q), [0, 0])


def test_posture_term_keeps_a_redundant_arm_near_rest_without_losing_the_tip():
    import robosuite

    urdf = (pathlib.Path(robosuite.__file__).parent / "models/assets/bullet_data/panda_description/urdf/"
            "panda_arm_hand.urdf")
    chain = KinematicChain.from_urdf(str(urdf), "panda_hand")
    rest = np.array([0.0, 0.2, 0.0, -2.6, 0.0, 2.9, 0.78])
    q_plain = q_post = rest.copy()
    pose = chain.fk(rest)
    for _ in range(150):  # a long circular motion of the tip
        pose = pose.copy()
        pose[:3] += 0.004 * np.array([np.cos(_ / 10), np.sin(_ / 10), 0.0])
        a = chain.solve(pose, q_plain, iterations=3)
        b = chain.solve(pose, q_post, iterations=3, posture=rest)
        assert a.success and b.success
        q_plain, q_post = a.q, b.q
    assert np.linalg.norm(q_post - rest) < np.linalg.norm(q_plain - rest)
    assert np.linalg.norm(chain.fk(q_post)[:3] - pose[:3]) < 1e-3


def test_ik_converges_to_tolerance_and_reports_the_closest_pose_when_out_of_reach(toy):
    chain, q0 = toy[2], HOME_Q
    pose = chain.fk(q0)
    near = accumulate_pose(pose, [0.02, -0.01, 0.01, 0.05, 0.0, 0.1])
    res = chain.solve(near, q0)
    # Iterates until 0.1 mm / 1 mrad, not a fixed three steps.
    assert res.success and res.position_error_m < 1e-4 and res.rotation_error_rad < 1e-3
    far = np.r_[pose[:3] + [3.0, 0.0, 0.0], pose[3:]]
    miss = chain.solve(far, q0)
    assert not miss.success and miss.iterations <= 20
    # The closest pose it found is the FK of the joints it returns, and it lies towards the target.
    np.testing.assert_allclose(miss.reached_pose[:3], chain.fk(miss.q)[:3], atol=1e-9)
    assert np.linalg.norm(far[:3] - miss.reached_pose[:3]) < np.linalg.norm(far[:3] - pose[:3])


def test_building_a_chain_limits_blas_to_one_thread():
    from threadpoolctl import threadpool_info

    chain = KinematicChain.from_mujoco(mujoco.MjModel.from_xml_string(TOY_ARM_XML), "base", "link6", JOINTS)
    chain.solve(chain.fk(HOME_Q), HOME_Q)
    blas = [lib for lib in threadpool_info() if lib["user_api"] == "blas"]
    assert blas and all(lib["num_threads"] == int(os.environ.get("ROBOICL_BLAS_THREADS", "1")) for lib in blas)


# ---- tip offset, weighted and position-priority solves ----------------------------------------

#: A 5-joint arm (waist, shoulder, elbow, wrist pitch, wrist roll): it reaches any position near
#: it but not every orientation there. ``fingertip`` is a site, not a body: the controlled point.
FIVE_JOINT_XML = """
<mujoco><compiler angle="radian"/><worldbody>
  <body name="base" pos="0 0 0.05">
    <body name="l1" pos="0 0 0.1"><joint name="waist" axis="0 0 1" range="-3 3"/><geom size="0.03"/>
      <body name="l2" pos="0 0 0.05"><joint name="shoulder" axis="0 1 0" range="-1.8 1.8"/><geom size="0.03"/>
        <body name="l3" pos="0.3 0 0"><joint name="elbow" axis="0 1 0" range="-2.5 2.5"/><geom size="0.03"/>
          <body name="l4" pos="0.25 0 0"><joint name="wrist_pitch" axis="0 1 0" range="-2 2"/><geom size="0.02"/>
            <body name="l5" pos="0.05 0 0"><joint name="wrist_roll" axis="1 0 0" range="-3 3"/><geom size="0.02"/>
              <site name="fingertip" pos="0.08 0.01 0" quat="0.9238795 0 0.3826834 0"/>
            </body></body></body></body></body></body>
</worldbody></mujoco>"""


@pytest.fixture(scope="module")
def five():
    m = mujoco.MjModel.from_xml_string(FIVE_JOINT_XML)
    site = m.site("fingertip").id
    return m, mujoco.MjData(m), np.r_[m.site_pos[site], m.site_quat[site]]


def _rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def _rotation_error(pose, target):
    return float(np.linalg.norm(pin.log3(quat_to_mat(target[3:]) @ quat_to_mat(pose[3:]).T)))


def test_a_tip_offset_makes_a_site_that_is_no_body_the_controlled_point(five):
    m, d, offset = five
    chain = KinematicChain.from_mujoco(m, "base", "l5", tip_offset=offset)
    bare = KinematicChain.from_mujoco(m, "base", "l5")
    site = m.site("fingertip").id
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = rng.uniform(chain.lower, chain.upper)
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        pose, body = chain.fk(q), bare.fk(q)
        np.testing.assert_allclose(pose[:3], d.site_xpos[site], atol=1e-12)
        np.testing.assert_allclose(quat_to_mat(pose[3:]), d.site_xmat[site].reshape(3, 3), atol=1e-12)
        # The offset is fixed in the tip body's frame.
        np.testing.assert_allclose(pose[:3], body[:3] + quat_to_mat(body[3:]) @ offset[:3], atol=1e-12)
    # A position-only offset keeps the body's orientation.
    moved = KinematicChain.from_mujoco(m, "base", "l5", tip_offset=[0.0, 0.0, 0.1]).fk(q)
    np.testing.assert_allclose(quat_to_mat(moved[3:]), quat_to_mat(body[3:]), atol=1e-12)
    np.testing.assert_allclose(moved[:3], body[:3] + quat_to_mat(body[3:]) @ [0, 0, 0.1], atol=1e-12)
    for bad in ([0, 0], [0, 0, 0, 0, 0, 0, 0], [np.nan, 0, 0]):
        with pytest.raises(ValueError, match="tip_offset needs"):
            KinematicChain.from_mujoco(m, "base", "l5", tip_offset=bad)


def test_the_ik_moves_the_offset_point_onto_the_target(toy):
    m, _, _ = toy
    offset = [0.0, 0.0, 0.12]
    tcp = KinematicChain.from_mujoco(m, "base", "link6", JOINTS, tip_offset=offset)
    body = KinematicChain.from_mujoco(m, "base", "link6", JOINTS)
    target = accumulate_pose(tcp.fk(HOME_Q), [0.02, -0.01, 0.01, 0.0, 0.0, 0.1])
    res = tcp.solve(target, HOME_Q)
    assert res.success and res.position_error_m < 1e-4
    np.testing.assert_allclose(tcp.fk(res.q)[:3], target[:3], atol=1e-4)
    # The body itself lands 12 cm behind the target, along its own z axis.
    b = body.fk(res.q)
    np.testing.assert_allclose(b[:3] + quat_to_mat(b[3:]) @ offset, target[:3], atol=1e-4)


def test_a_urdf_tip_offset_is_a_pinocchio_frame_on_the_tip_frame():
    urdf = str(_package_dir("robosuite") / PANDA_URDF)
    full = pin.buildModelFromUrdf(urdf)
    link7, hand = (full.frames[full.getFrameId(n)].placement for n in ("panda_link7", "panda_hand"))
    rel = link7.inverse() * hand  # both frames hang on joint 7
    offset = np.r_[rel.translation, mat_to_quat(rel.rotation)]
    via_offset = KinematicChain.from_urdf(urdf, "panda_link7", tip_offset=offset)
    via_frame = KinematicChain.from_urdf(urdf, "panda_hand")
    rng = np.random.default_rng(4)
    for _ in range(10):
        q = rng.uniform(via_frame.lower, via_frame.upper)
        a, b = via_offset.fk(q), via_frame.fk(q)
        np.testing.assert_allclose(a[:3], b[:3], atol=1e-12)
        np.testing.assert_allclose(quat_to_mat(a[3:]), quat_to_mat(b[3:]), atol=1e-12)


def _unreachable_targets(chain, count, seed):
    """Poses whose position a 5-joint arm reaches but whose orientation is turned 0.3 rad off a
    reachable one about a random axis, with a seed near a configuration that reaches the position."""
    rng = np.random.default_rng(seed)
    for _ in range(count):
        q = rng.uniform(0.6 * chain.lower, 0.6 * chain.upper)
        pose = chain.fk(q)
        R = quat_to_mat(pose[3:]) @ _rotation(rng.normal(size=3), 0.3)
        yield np.r_[pose[:3], mat_to_quat(R)], q + rng.normal(scale=0.05, size=chain.nq)


def test_position_priority_reaches_the_position_exactly_and_the_best_orientation_near_it(five):
    m, _, offset = five
    chain = KinematicChain.from_mujoco(m, "base", "l5", tip_offset=offset, position_priority=True)
    plain = KinematicChain.from_mujoco(m, "base", "l5", tip_offset=offset)
    positions_only = KinematicChain.from_mujoco(m, "base", "l5", tip_offset=offset,
                                                axis_weights=[1, 1, 1, 0, 0, 0])
    rng = np.random.default_rng(7)
    worst_position, plain_misses = 0.0, 0
    for target, seed in _unreachable_targets(chain, 8, seed=5):
        res = chain.solve(target, seed)
        reached = chain.fk(res.q)
        assert res.success
        assert np.linalg.norm(reached[:3] - target[:3]) == pytest.approx(res.position_error_m, abs=1e-12)
        assert res.rotation_error_rad == pytest.approx(_rotation_error(reached, target), abs=1e-9)
        worst_position = max(worst_position, res.position_error_m)
        # Every configuration near it that reaches the same position turns the tip further off.
        for _ in range(30):
            other = positions_only.solve(target, res.q + rng.normal(scale=0.15, size=chain.nq))
            if other.success and other.position_error_m < 1e-6:
                assert _rotation_error(chain.fk(other.q), target) >= res.rotation_error_rad - 1e-4
        # The plain solve trades position for orientation and misses the position.
        plain_misses += not plain.solve(target, seed).success
    assert worst_position < 1e-6
    assert plain_misses >= 6


def test_a_zero_weight_leaves_rotation_about_the_tool_axis_free(toy):
    m, _, _ = toy
    chain = KinematicChain.from_mujoco(m, "base", "link6", JOINTS, axis_weights=[1, 1, 1, 1, 1, 0],
                                       weight_frame="tip")
    pose = chain.fk(HOME_Q)
    spun = np.r_[pose[:3], mat_to_quat(quat_to_mat(pose[3:]) @ _rotation([0, 0, 1], 0.4))]
    res = chain.solve(spun, HOME_Q)
    # Turning about the tool's own z axis is no error: the arm stays where it is.
    assert res.success and res.iterations == 0 and res.rotation_error_rad < 1e-12
    np.testing.assert_array_equal(res.q, HOME_Q)
    tilted = np.r_[pose[:3], mat_to_quat(quat_to_mat(pose[3:]) @ _rotation([1, 0, 0], 0.1))]
    res = chain.solve(tilted, HOME_Q)
    assert res.success and res.rotation_error_rad < 1e-3  # the other two axes still count
    with pytest.raises(ValueError, match="axis_weights needs 6"):
        KinematicChain.from_mujoco(m, "base", "link6", JOINTS, axis_weights=[1, 1, 1])
    with pytest.raises(ValueError, match="weight_frame"):
        KinematicChain.from_mujoco(m, "base", "link6", JOINTS, weight_frame="tool")


def test_unit_weights_solve_as_the_plain_chain_does(toy):
    m, _, plain = toy
    weighted = KinematicChain.from_mujoco(m, "base", "link6", JOINTS, axis_weights=[1] * 6)
    target = accumulate_pose(plain.fk(HOME_Q), [0.02, -0.01, 0.01, 0.05, 0.0, 0.1])
    a, b = plain.solve(target, HOME_Q), weighted.solve(target, HOME_Q)
    np.testing.assert_allclose(a.q, b.q, atol=1e-12)
    assert a.iterations == b.iterations
