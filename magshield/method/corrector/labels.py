"""Labels of the yaw corrector: leaf-minus-root yaw errors ``Delta`` (paper section 4.2.2).

``theta_i`` is the yaw error (twist about the vertical) of the filter's orientation of IMU i
against the truth, both in G: ``theta_i = yaw(R_GS_est @ R_GS_true^T)`` with the truth mapped into G
by ``R_GS_true = R_WG^T @ R_WS_true`` and ``R_WG = R_WG_from_earth_field(earth_field_W)``.
``Delta_i = wrap(theta_i - theta_root)`` for the five leaves in ``LEAF_INDICES`` order.
A constant heading offset of the filter's G (e.g. it initialised in a disturbed field) shifts every
``theta`` equally and cancels in ``Delta``.

Rotating leaf i's readings about the vertical by ``-Delta_i`` makes its yaw error equal the root's.
"""

from __future__ import annotations

import numpy as np

from ...constants import LEAF_INDICES, ROOT_INDEX
from ...rotations import R_WG_from_earth_field, relative_yaw, wrap_angle


def yaw_errors(
    R_GS_est: np.ndarray, R_WS_true: np.ndarray, earth_field_W: np.ndarray
) -> np.ndarray:
    """Signed yaw error of each IMU, rad in [-pi, pi).

    R_GS_est: (..., 6, 3, 3) estimated sensor to G; R_WS_true: (..., 6, 3, 3) true sensor to W;
    earth_field_W: (3,) Earth field in W (any unit; defines G). Returns (..., 6).
    """
    R_WG = R_WG_from_earth_field(earth_field_W)
    R_GS_true = R_WG.T @ np.asarray(R_WS_true, dtype=float)
    return relative_yaw(np.asarray(R_GS_est, dtype=float), R_GS_true)


def relative_yaw_labels(theta: np.ndarray) -> np.ndarray:
    """``Delta = wrap(theta_leaf - theta_root)``: (..., 6) yaw errors -> (..., 5) rad."""
    theta = np.asarray(theta, dtype=float)
    return wrap_angle(theta[..., list(LEAF_INDICES)] - theta[..., ROOT_INDEX : ROOT_INDEX + 1])


def corrector_labels(
    R_GS_est: np.ndarray, R_WS_true: np.ndarray, earth_field_W: np.ndarray
) -> np.ndarray:
    """Leaf-minus-root yaw errors (..., 5) rad of estimated orientations against the truth."""
    return relative_yaw_labels(yaw_errors(R_GS_est, R_WS_true, earth_field_W))
