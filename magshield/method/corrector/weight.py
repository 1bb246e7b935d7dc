"""The corrector weight ``w`` and the correction itself (paper section 4.2.3).

``w`` starts at 0; each frame it rises by ``step`` when any IMU is flagged disturbed (its
magnetometer was not allowed to correct it) and falls by ``step`` otherwise; it is clamped to
[0, 1]. ``step = WEIGHT_STEP_100HZ * 100 / rate_hz`` so the ramp takes the same time (20 frames =
0.2 s at 100 Hz) at any rate. The weight is updated first, then applied to the same frame.

Correction: leaf i's orientation, free acceleration and angular velocity (all in G) are rotated
about the vertical (z of G) by ``-w * Delta_i``; the root is untouched.
"""

from __future__ import annotations

import numpy as np

from ...constants import LEAF_INDICES, NUM_IMUS, WEIGHT_STEP_100HZ
from ...rotations import rot_z


def weight_step(rate_hz: float, step_100hz: float = WEIGHT_STEP_100HZ) -> float:
    """Per-frame weight step at ``rate_hz``: ``step_100hz * 100 / rate_hz``."""
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz must be positive, got {rate_hz}")
    return float(step_100hz) * 100.0 / float(rate_hz)


def corrector_weight(disturbed: np.ndarray, step: float, w0: float = 0.0) -> np.ndarray:
    """Weight per frame from the per-frame "any IMU disturbed" signal.

    disturbed: (T,) bool, True where at least one IMU is flagged; step: per-frame change;
    w0: weight before the first frame. Returns (T,) float in [0, 1].

    The clamped walk is computed run by run (the weight moves monotonically inside a run of
    equal flags), so the Python loop is over flag changes, not over samples.
    """
    d = np.asarray(disturbed, dtype=bool).reshape(-1)
    T = d.shape[0]
    w = np.empty(T)
    if T == 0:
        return w
    change = np.flatnonzero(np.diff(d.astype(np.int8))) + 1
    starts = np.concatenate([[0], change])
    stops = np.concatenate([change, [T]])
    cur = float(np.clip(w0, 0.0, 1.0))
    for a, b in zip(starts, stops, strict=True):
        sign = 1.0 if d[a] else -1.0
        seg = np.clip(cur + sign * step * np.arange(1, b - a + 1), 0.0, 1.0)
        w[a:b] = seg
        cur = float(seg[-1])
    return w


def any_disturbed(mag_used: np.ndarray) -> np.ndarray:
    """(T, 6) bool "magnetometer used" -> (T,) bool, True where any IMU was not allowed to."""
    mag_used = np.asarray(mag_used, dtype=bool)
    if mag_used.ndim != 2 or mag_used.shape[1] != NUM_IMUS:
        raise ValueError(f"mag_used has shape {mag_used.shape}, expected (T, {NUM_IMUS})")
    return ~np.all(mag_used, axis=1)


def apply_yaw_correction(
    R_GS: np.ndarray, acc_G: np.ndarray, gyr_G: np.ndarray, delta: np.ndarray, w: np.ndarray,
    R_GB: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """Rotate the leaves' readings about the vertical by ``-w * Delta``; the root is untouched.

    R_GS: (T, 6, 3, 3) sensor to G; acc_G, gyr_G: (T, 6, 3) in G (m/s^2, rad/s);
    delta: (T, 5) predicted leaf-minus-root yaw errors, rad; w: (T,) weight in [0, 1];
    R_GB: optional (T, 6, 3, 3) bone to G, corrected the same way.
    Returns corrected copies ``(R_GS, acc_G, gyr_G, R_GB)``.
    """
    leaves = list(LEAF_INDICES)
    R_fix = rot_z(-np.asarray(w, float)[:, None] * np.asarray(delta, float))  # (T, 5, 3, 3)
    R_GS = np.array(R_GS, dtype=float)
    acc_G = np.array(acc_G, dtype=float)
    gyr_G = np.array(gyr_G, dtype=float)
    R_GS[:, leaves] = R_fix @ R_GS[:, leaves]
    acc_G[:, leaves] = np.einsum("tlij,tlj->tli", R_fix, acc_G[:, leaves])
    gyr_G[:, leaves] = np.einsum("tlij,tlj->tli", R_fix, gyr_G[:, leaves])
    if R_GB is not None:
        R_GB = np.array(R_GB, dtype=float)
        R_GB[:, leaves] = R_fix @ R_GB[:, leaves]
    return R_GS, acc_G, gyr_G, R_GB
