"""Ground-truth magnetic disturbance labels: how far the true field at a sensor is from the Earth's.

Per IMU and frame (any leading shape):

- ``true_norm_ratio = |B| / |B_earth|`` (1 when undisturbed; the normalised magnetometer's norm);
- ``true_field_angle``: angle between B and the Earth field, rad, in [0, pi];
- ``true_heading_dev``: signed angle (rad, in (-pi, pi], positive counter-clockwise seen from
  above, i.e. about +z of W) from the Earth field's horizontal part to B's horizontal part. A
  filter that trusts B fully as magnetic north reports a heading error (``relative_yaw`` of its
  estimate against the truth, after mapping G to W with ``R_WG_from_earth_field``) of
  ``-true_heading_dev``. Where B is vertical its horizontal part has no direction and the value is
  0 (the angle criterion flags such samples anyway);
- ``true_disturbed``: ``| ratio - 1 | > norm_tol`` or ``angle > angle_deg``. Defaults from
  :mod:`magshield.constants`: ``TRUE_DISTURBED_NORM_TOL = 0.05`` (5 % of |B_earth|, about 2.5 uT:
  well above magnetometer noise, below the paper's 15 % detector threshold, so detector recall is
  measured against disturbances the norm test alone can miss) and ``TRUE_DISTURBED_ANGLE_DEG = 5``
  (a 5 degree field turn can already cost a few degrees of heading).
"""

from __future__ import annotations

import numpy as np

from ..constants import TRUE_DISTURBED_ANGLE_DEG, TRUE_DISTURBED_NORM_TOL
from ..rotations import norm_last


def disturbance_truth(
    B_W: np.ndarray,
    earth_field_W: np.ndarray,
    norm_tol: float = TRUE_DISTURBED_NORM_TOL,
    angle_deg: float = TRUE_DISTURBED_ANGLE_DEG,
) -> dict[str, np.ndarray]:
    """Disturbance truth of the true field.

    B_W: (..., 3) true field at the sensors in W (e.g. (T, 6, 3)), any unit; earth_field_W: (3,)
    the undisturbed Earth field in W, same unit. Returns a dict of (...) arrays:
    ``true_norm_ratio`` (float), ``true_field_angle`` (rad), ``true_heading_dev`` (rad, signed),
    ``true_disturbed`` (bool). Raises ValueError for a zero / non-finite Earth field or NaN in B.
    """
    B = np.asarray(B_W, dtype=float)
    E = np.asarray(earth_field_W, dtype=float).reshape(3)
    if B.shape[-1:] != (3,):
        raise ValueError(f"B_W must have shape (..., 3), got {B.shape}")
    e_norm = float(np.linalg.norm(E))
    if not (np.all(np.isfinite(E)) and e_norm > 0):
        raise ValueError(f"earth_field_W must be a finite non-zero vector, got {E.tolist()}")
    if not np.all(np.isfinite(B)):
        raise ValueError("B_W contains NaN or inf (a position inside a source?)")
    if norm_tol < 0 or angle_deg < 0:
        raise ValueError(f"thresholds must be >= 0, got norm_tol={norm_tol}, angle_deg={angle_deg}")
    ratio = norm_last(B) / e_norm
    # atan2(|B x E|, B . E) is accurate at small and near-pi angles (arccos is not).
    angle = np.arctan2(norm_last(np.cross(B, E)), B @ E)
    cross_z = E[0] * B[..., 1] - E[1] * B[..., 0]
    dot_h = E[0] * B[..., 0] + E[1] * B[..., 1]
    heading = np.arctan2(cross_z, dot_h)
    disturbed = (np.abs(ratio - 1.0) > norm_tol) | (angle > np.radians(angle_deg))
    return {
        "true_norm_ratio": ratio,
        "true_field_angle": angle,
        "true_heading_dev": heading,
        "true_disturbed": disturbed,
    }
