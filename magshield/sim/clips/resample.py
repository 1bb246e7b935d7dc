"""Resample a clip to the sensor rate: slerp (or a C2 rotation spline), cubic translation spline."""

from __future__ import annotations

import copy

import numpy as np
from scipy.interpolate import CubicSpline

from ...rotations import quat_slerp
from .._kernels import continuous_quat, continuous_quat_into, normalize_continuous
from ..clip import ClipError, MotionClip


def resample_clip(clip: MotionClip, rate_hz: float, *, rotation: str = "slerp") -> MotionClip:
    """``clip`` resampled to ``rate_hz`` over the same time span (frames at ``k / rate_hz``).

    Rotations: ``"slerp"`` (default) interpolates each joint's quaternion along the short arc
    between the two neighbouring frames (exact at the original frames; angular velocity is
    piecewise constant); ``"spline"`` is a not-a-knot cubic spline through the sign-continuous
    quaternion components, renormalised (C2: continuous angular acceleration, better when
    up-sampling a low-rate clip that a simulator differentiates twice), one spline for all joints
    and frames (vectorised; ~25x faster than one scipy ``RotationSpline`` per joint).
    Translation: a not-a-knot cubic spline (C2) with ``"slerp"``, the same spline as the
    rotations with ``"spline"`` (:func:`spline_rows`). Returns a new clip; the input is unchanged.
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
    if rotation == "slerp":
        q = continuous_quat(clip.joint_q)
        u = t_new * clip.fps
        i0 = np.clip(np.floor(u + 1e-9).astype(int), 0, clip.num_frames - 2)
        frac = np.clip(u - i0, 0.0, 1.0)
        q_new = quat_slerp(q[i0], q[i0 + 1], frac[:, None])
        trans_new = CubicSpline(t_old, clip.trans, axis=0)(t_new)
    else:
        # One interpolating cubic spline through the hemisphere-aligned quaternion components of
        # every joint and the translation at once (C2 in time), then back onto the unit sphere.
        # Normalising a C2 curve that stays away from zero keeps it C2; the spline passes through
        # the original frames exactly.
        # (The rows are written straight into the spline's padded input, and normalising and
        # sign continuity are one pass: the same numbers as the step-by-step version.)
        T, nj = clip.joint_q.shape[:2]
        yp = np.empty((T + 2 * SPLINE_PAD, nj * 4 + 3))
        y = yp[SPLINE_PAD:SPLINE_PAD + T]
        continuous_quat_into(clip.joint_q, y)
        y[:, nj * 4:] = clip.trans
        out = _spline_padded(yp, t_new * clip.fps)
        q_new = normalize_continuous(out, nj)
        trans_new = out[:, nj * 4:]
        return MotionClip(clip.name, q_new, trans_new, float(rate_hz), clip.betas, clip.gender,
                          clip.source, meta)
    return MotionClip(clip.name, continuous_quat(q_new), trans_new, float(rate_hz), clip.betas,
                      clip.gender, clip.source, meta)


#: Samples added at each end before the spline prefilter: the prefilter's boundary transient
#: decays as |sqrt(3) - 2|^k, 2e-14 after 24 samples.
SPLINE_PAD = 24


def spline_rows(y: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Interpolating uniform cubic B-spline (C2) through the rows of ``y``, at positions ``u``.

    y: (N, C) samples on a uniform grid (row k at position k); u: (M,) positions in [0, N - 1].
    Returns (M, C); exact at integer positions. Ends: the signal is continued by the polynomial
    (cubic, or lower for clips under 4 frames) through its last four samples, the spline
    analogue of scipy's not-a-knot condition, so the spline follows the motion to the ends.
    Compiled (numba) when available, else scipy.ndimage's prefilter with the same four-tap
    evaluation (same numbers to rounding).
    """
    y = np.asarray(y, dtype=float)
    if y.ndim != 2 or y.shape[0] < 2:
        raise ValueError(f"y must be (N >= 2, C), got {y.shape}")
    yp = np.empty((y.shape[0] + 2 * SPLINE_PAD, y.shape[1]))
    yp[SPLINE_PAD:-SPLINE_PAD] = y
    return _spline_padded(yp, u)


def _spline_padded(yp: np.ndarray, u: np.ndarray) -> np.ndarray:
    """:func:`spline_rows` of the rows ``yp[SPLINE_PAD:-SPLINE_PAD]`` (N, C); ``yp``
    (N + 2 SPLINE_PAD, C) is the caller's buffer, whose pad rows are written here."""
    u = np.asarray(u, dtype=float)
    N = yp.shape[0] - 2 * SPLINE_PAD
    if N < 2:
        raise ValueError(f"y must be (N >= 2, C), got {(N, yp.shape[1])}")
    if u.size and (u.min() < -1e-9 or u.max() > N - 1 + 1e-9):
        raise ValueError(f"positions must lie in [0, {N - 1}], got [{u.min()}, {u.max()}]")
    y = yp[SPLINE_PAD:SPLINE_PAD + N]
    yp[:SPLINE_PAD] = _extrapolate(y[:4][::-1], SPLINE_PAD)[::-1]
    yp[SPLINE_PAD + N:] = _extrapolate(y[-4:], SPLINE_PAD)
    up = np.clip(u, 0.0, N - 1) + SPLINE_PAD
    out = np.empty((u.shape[0], y.shape[1]))
    from .._kernels import kernels

    k = kernels()
    if k is not None:
        k["spline"](np.ascontiguousarray(yp), np.ascontiguousarray(up), out)
        return out
    from scipy.ndimage import spline_filter1d

    c = spline_filter1d(yp, order=3, axis=0, mode="mirror")
    i = np.floor(up).astype(np.intp)
    t = (up - i)[:, None]
    t2, t3 = t * t, t * t * t
    out[:] = ((1.0 - t) ** 3 * c[i - 1] + (3.0 * t3 - 6.0 * t2 + 4.0) * c[i]
              + (-3.0 * t3 + 3.0 * t2 + 3.0 * t + 1.0) * c[i + 1] + t3 * c[i + 2]) / 6.0
    return out


def _extrapolate(y: np.ndarray, n: int) -> np.ndarray:
    """(n, C) samples continuing rows ``y`` (k <= 4, C) by the polynomial through them."""
    k = y.shape[0]
    x = np.arange(k, k + n, dtype=float)
    nodes = np.arange(k, dtype=float)
    L = np.ones((n, k))
    for i in range(k):
        for j in range(k):
            if i != j:
                L[:, i] *= (x - nodes[j]) / (nodes[i] - nodes[j])
    return L @ y
