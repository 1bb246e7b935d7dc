"""Resampling to the sensor rate: slerp / rotation spline for joints, cubic spline for trans."""

import numpy as np
import pytest

from magshield.rotations import exp_so3, matrix_to_quat, quat_to_matrix, rot_z
from magshield.sim.clip import ClipError, MotionClip
from magshield.sim.clips import make_clip, resample_clip
from magshield.sim.clips._motion import R_UPRIGHT


def _analytic(t):
    """Knee flexion 0.3 + 0.5 sin(2 pi 1.3 t) rad about x; the root turns at 0.7 rad/s;
    the elbow swings about a tilted axis; trans moves smoothly. Returns (R (T,24,3,3), trans)."""
    T = t.size
    R = np.broadcast_to(np.eye(3), (T, 24, 3, 3)).copy()
    R[:, 0] = rot_z(0.7 * t) @ R_UPRIGHT
    knee = 0.3 + 0.5 * np.sin(2 * np.pi * 1.3 * t)
    R[:, 4] = exp_so3(knee[:, None] * np.array([1.0, 0, 0]))
    axis = np.array([0.3, -0.8, 0.5]) / np.linalg.norm([0.3, -0.8, 0.5])
    R[:, 18] = exp_so3((1.0 + 0.8 * np.cos(2 * np.pi * 0.9 * t))[:, None] * axis)
    trans = np.stack([1.2 * t, 0.3 * np.sin(2 * np.pi * 0.5 * t), 0.02 * np.cos(4 * t)], -1)
    return R, trans


def _angle_between(Ra, Rb):
    c = (np.trace(np.swapaxes(Ra, -1, -2) @ Rb, axis1=-2, axis2=-1) - 1) / 2
    return np.degrees(np.arccos(np.clip(c, -1, 1)))


@pytest.mark.parametrize("rotation,tol_deg", [("slerp", 0.05), ("spline", 0.005)])
def test_120fps_clip_resampled_to_100hz_keeps_its_joint_angles(rotation, tol_deg):
    t120 = np.arange(0, 601) / 120.0  # 5 s
    R, trans = _analytic(t120)
    clip = MotionClip("analytic", matrix_to_quat(R), trans, 120.0)
    out = resample_clip(clip, 100.0, rotation=rotation)
    assert out.fps == 100.0 and out.num_frames == 501
    np.testing.assert_allclose(out.t, np.arange(501) / 100.0)
    R_true, trans_true = _analytic(out.t)
    err = _angle_between(quat_to_matrix(out.joint_q), R_true)
    assert err.max() < tol_deg, err.max()
    np.testing.assert_allclose(out.trans, trans_true, atol=2e-5)
    # knee flexion angle itself (about x), against the analytic curve
    knee = 2 * np.arctan2(out.joint_q[:, 4, 1], out.joint_q[:, 4, 0])
    np.testing.assert_allclose(np.degrees(knee),
                               np.degrees(0.3 + 0.5 * np.sin(2 * np.pi * 1.3 * out.t)),
                               atol=tol_deg)
    # shared instants (every 0.05 s) reproduce the original frames
    if rotation == "slerp":
        np.testing.assert_allclose(np.abs(np.sum(out.joint_q[::5] * clip.joint_q[::6], -1)), 1.0,
                                   atol=1e-12)


def test_same_rate_is_a_copy_and_bad_rates_fail():
    c = make_clip("idle", duration_s=5.0)
    same = resample_clip(c, 100.0)
    assert same is not c and same.joint_q.tobytes() == c.joint_q.tobytes()
    with pytest.raises(ClipError, match="rate_hz"):
        resample_clip(c, 0.0)
    with pytest.raises(ClipError, match="rotation"):
        resample_clip(c, 60.0, rotation="euler")


def test_downsample_then_upsample_builtin_clip():
    c = make_clip("walk_turns", duration_s=8.0)
    back = resample_clip(resample_clip(c, 60.0), 100.0, rotation="spline")
    assert back.num_frames == c.num_frames and back.meta["resampled_from_fps"] == 100.0
    err = _angle_between(quat_to_matrix(back.joint_q), quat_to_matrix(c.joint_q))
    assert np.percentile(err, 99) < 1.0  # degrees, through a 60 Hz bottleneck
    assert np.abs(back.trans - c.trans).max() < 5e-3


def test_spline_through_a_30fps_clip_beats_scipy_rotation_spline():
    """Up-sampling 30 -> 100 Hz: the quaternion spline stays within 0.01 deg of the analytic
    motion everywhere, ends included (scipy's RotationSpline per joint: 0.13 deg, measured)."""
    t30 = np.arange(0, 151) / 30.0
    R, trans = _analytic(t30)
    out = resample_clip(MotionClip("analytic30", matrix_to_quat(R), trans, 30.0), 100.0,
                        rotation="spline")
    R_true, trans_true = _analytic(out.t)
    assert _angle_between(quat_to_matrix(out.joint_q), R_true).max() < 0.01
    np.testing.assert_allclose(out.trans, trans_true, atol=1e-4)


@pytest.mark.parametrize("compiled", [True, False])
def test_spline_rows_interpolates_and_matches_its_fallback(compiled, monkeypatch):
    from magshield.sim.clips.resample import spline_rows

    rng = np.random.default_rng(2)
    y = np.cumsum(rng.normal(size=(200, 7)), axis=0)
    u = np.sort(rng.uniform(0, 199, 500))
    ref = spline_rows(y, u)  # whichever path is the default here
    if not compiled:
        monkeypatch.setenv("MAGSHIELD_SIM_NUMPY", "1")
    np.testing.assert_allclose(spline_rows(y, np.arange(200.0)), y, atol=1e-12)
    np.testing.assert_allclose(spline_rows(y, u), ref, atol=1e-10)
    # a cubic is reproduced exactly, ends included (the not-a-knot-like end continuation)
    x = np.arange(12.0)
    cub = np.stack([x**3 - 2 * x, 0.5 * x**2], -1)
    uu = np.linspace(0, 11, 57)
    np.testing.assert_allclose(spline_rows(cub, uu), np.stack([uu**3 - 2 * uu, 0.5 * uu**2], -1),
                               atol=1e-9)
    for n in (2, 3):  # short clips: still through the samples
        yy = rng.normal(size=(n, 2))
        np.testing.assert_allclose(spline_rows(yy, np.arange(float(n))), yy, atol=1e-12)
    with pytest.raises(ValueError, match="positions"):
        spline_rows(y, np.array([250.0]))


@pytest.mark.parametrize("compiled", [True, False])
def test_fused_quaternion_passes_equal_the_step_by_step_ones(compiled, monkeypatch):
    """normalize + continuous_quat in one pass, continuity written into wider rows, and the
    spline resampler built on them give exactly the numbers of the separate steps."""
    from magshield.rotations import normalize
    from magshield.sim import _kernels
    from magshield.sim.clips.resample import spline_rows

    if not compiled:
        monkeypatch.setenv("MAGSHIELD_SIM_NUMPY", "1")
    rng = np.random.default_rng(5)
    q = rng.normal(size=(400, 24, 4)) * rng.lognormal(size=(400, 24, 1))
    y = np.concatenate([q.reshape(400, 96), rng.normal(size=(400, 3))], axis=1)
    ref = _kernels.continuous_quat(normalize(y[:, :96].reshape(400, 24, 4)))
    assert np.array_equal(_kernels.normalize_continuous(y, 24), ref)
    rows = np.full((400, 99), 7.0)
    _kernels.continuous_quat_into(q, rows)
    assert np.array_equal(rows[:, :96], _kernels.continuous_quat(q).reshape(400, 96))
    assert np.all(rows[:, 96:] == 7.0)

    clip = make_clip("walk_turns", duration_s=3.0, fps=120.0, seed=1)
    out = resample_clip(clip, 100.0, rotation="spline")
    T = clip.num_frames
    yy = np.concatenate([_kernels.continuous_quat(clip.joint_q).reshape(T, 96), clip.trans], 1)
    s = spline_rows(yy, np.arange(out.num_frames) / 100.0 * 120.0)
    q_ref = _kernels.continuous_quat(normalize(s[:, :96].reshape(-1, 24, 4)))
    q_ref = q_ref / np.linalg.norm(q_ref, axis=-1, keepdims=True)  # MotionClip's normalisation
    assert np.array_equal(out.joint_q, q_ref) and np.array_equal(out.trans, s[:, 96:])
