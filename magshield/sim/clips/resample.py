"""Resample a clip to the sensor rate: slerp (or a C2 rotation spline), cubic translation spline."""

from __future__ import annotations

import copy

import numpy as np
from scipy.interpolate import CubicSpline

from ...rotations import quat_slerp, quat_wxyz_to_xyzw, quat_xyzw_to_wxyz
from ..clip import ClipError, MotionClip
from ._motion import continuous_quat


def resample_clip(clip: MotionClip, rate_hz: float, *, rotation: str = "slerp") -> MotionClip:
    """``clip`` resampled to ``rate_hz`` over the same time span (frames at ``k / rate_hz``).

    Rotations: ``"slerp"`` (default) interpolates each joint's quaternion along the short arc
    between the two neighbouring frames (exact at the original frames; angular velocity is
    piecewise constant); ``"spline"`` uses scipy's ``RotationSpline`` (C2: continuous angular
    acceleration, better when up-sampling a low-rate clip that a simulator differentiates twice).
    Translation: a not-a-knot cubic spline (C2). Returns a new clip; the input is unchanged.
    """
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise ClipError(f"clip {clip.name!r}: rate_hz must be positive, got {rate_hz}")
    if rotation not in ("slerp", "spline"):
        raise ClipError(f"rotation must be 'slerp' or 'spline', got {rotation!r}")
    meta = {**clip.meta, "resampled_from_fps": clip.meta.get("resampled_from_fps", clip.fps)}
    if abs(rate_hz - clip.fps) < 1e-9 * rate_hz:
        out = copy.copy(clip)  # bit-identical (no re-normalisation through __post_init__)
        out.joint_q, out.trans, out.meta = clip.joint_q.copy(), clip.trans.copy(), dict(clip.meta)
        return out
    t_old = clip.t
    n_new = int(np.floor(clip.duration_s * rate_hz + 1e-9)) + 1
    if n_new < 2:
        raise ClipError(f"clip {clip.name!r}: {clip.duration_s:.4f} s is too short for "
                        f"{rate_hz} Hz")
    t_new = np.arange(n_new) / rate_hz
    q = continuous_quat(clip.joint_q)
    if rotation == "slerp":
        u = t_new * clip.fps
        i0 = np.clip(np.floor(u + 1e-9).astype(int), 0, clip.num_frames - 2)
        frac = np.clip(u - i0, 0.0, 1.0)
        q_new = quat_slerp(q[i0], q[i0 + 1], frac[:, None])
    else:
        from scipy.spatial.transform import Rotation, RotationSpline

        q_new = np.empty((n_new, q.shape[1], 4))
        for j in range(q.shape[1]):  # one spline per joint (24), vectorised over time
            spl = RotationSpline(t_old, Rotation.from_quat(quat_wxyz_to_xyzw(q[:, j])))
            q_new[:, j] = quat_xyzw_to_wxyz(spl(t_new).as_quat())
    trans_new = CubicSpline(t_old, clip.trans, axis=0)(t_new)
    return MotionClip(clip.name, continuous_quat(q_new), trans_new, float(rate_hz), clip.betas,
                      clip.gender, clip.source, meta)
