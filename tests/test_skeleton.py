import numpy as np

from magshield.constants import IMU_JOINTS, NUM_JOINTS, SMPL_JOINT_NAMES
from magshield.rotations import exp_so3
from magshield.skeleton import default_skeleton


def test_default_skeleton_proportions():
    sk = default_skeleton()
    rj = sk.rest_joints
    floor = rj[:, 1].min() - sk.radii[10]
    # Winter (2009): knee at 0.285 H, shoulder at 0.818 H above the floor, H = 1.75 m.
    assert abs((rj[4, 1] - floor) - 0.285 * 1.75) < 0.03
    assert abs((rj[16, 1] - floor) - 0.818 * 1.75) < 0.03
    assert rj[1, 0] > 0 > rj[2, 0], "SMPL canonical: +x is the subject's left"
    assert abs(sk.height_m - 1.75) < 0.05
    tall = default_skeleton(1.90)
    np.testing.assert_allclose(tall.rest_joints, rj * 1.90 / 1.75)
    assert [SMPL_JOINT_NAMES[j] for j in IMU_JOINTS] == [
        "left_elbow", "right_elbow", "left_knee", "right_knee", "head", "pelvis"]


def test_forward_kinematics_rest_and_rotated_root():
    sk = default_skeleton()
    I = np.broadcast_to(np.eye(3), (NUM_JOINTS, 3, 3)).copy()
    R_W, p_W = sk.forward_kinematics(I, np.zeros(3))
    np.testing.assert_allclose(p_W, sk.rest_joints, atol=1e-12)
    # Root rotation y-up -> z-up (AMASS): the head ends above the pelvis along world z.
    I[0] = exp_so3(np.array([np.pi / 2, 0, 0]))
    R_W, p_W = sk.forward_kinematics(I, np.array([1.0, 2.0, 0.0]))
    assert p_W[15, 2] - p_W[0, 2] > 0.5
    np.testing.assert_allclose(p_W[0], np.array([1.0, 2.0, 0.0]) + sk.rest_joints[0])
    # bone lengths are preserved under any pose
    rng = np.random.default_rng(0)
    Rl = exp_so3(rng.normal(size=(7, NUM_JOINTS, 3)))
    _, p = sk.forward_kinematics(Rl, rng.normal(size=(7, 3)))
    par = np.array(sk.parents[1:])
    bone_len = np.linalg.norm(p[:, 1:] - p[:, par], axis=-1)
    rest_len = np.linalg.norm(sk.offsets[1:], axis=-1)
    np.testing.assert_allclose(bone_len, np.broadcast_to(rest_len, (7, 23)), atol=1e-12)
