"""Input features of the neural yaw corrector (paper section 4.2.1), 63 numbers per frame.

For each frame, with the root's orientation ``R_GR`` (root bone or sensor frame to G):

==========  =====  ============================================================================
slice       size   meaning
==========  =====  ============================================================================
[0:3]       3      gravity direction in the root frame, ``R_GR^T @ (0, 0, -1)`` (unit, no unit)
[3:18]      5 x 3  each leaf's free acceleration minus the root's, in the root frame,
                   ``R_GR^T (a_G[leaf] - a_G[root])``, m/s^2 (leaf order: ``LEAF_INDICES``)
[18:63]     5 x 9  each leaf's orientation relative to the root, ``R_GR^T R_G[leaf]``, row-major
==========  =====  ============================================================================

Which orientation: the bone orientation ``R_GB = R_GS @ R_SB`` when the recording carries a
calibration ``calib_R_SB`` (simulated recordings always do), so the relative orientations
describe the body pose, not the mounting; the sensor orientation ``R_GS`` otherwise. The choice
is recorded in the checkpoint (``config["orientation_frame"]``) and the pipeline uses the same.
A yaw about the global vertical applied to all six IMUs leaves every feature unchanged (the
corrector only sees relative yaw, which is what its labels are).
"""

from __future__ import annotations

import numpy as np

from ...constants import LEAF_INDICES, NUM_IMUS, ROOT_INDEX

#: Number of features per frame.
NUM_FEATURES: int = 3 + 5 * 3 + 5 * 9
#: Unit gravity direction in G (z up).
_DOWN_G = np.array([0.0, 0.0, -1.0])


def bone_orientations(R_GS: np.ndarray, R_SB: np.ndarray | None) -> np.ndarray:
    """Bone orientations ``R_GB = R_GS @ R_SB``.

    R_GS: (..., 6, 3, 3) sensor to G; R_SB: (6, 3, 3) bone to sensor (calibration), or None to
    return ``R_GS`` unchanged (sensor frames stand in for bone frames).
    """
    R_GS = np.asarray(R_GS, dtype=float)
    if R_SB is None:
        return R_GS
    R_SB = np.asarray(R_SB, dtype=float)
    if R_SB.shape != (NUM_IMUS, 3, 3):
        raise ValueError(f"calib_R_SB has shape {R_SB.shape}, expected ({NUM_IMUS}, 3, 3)")
    return R_GS @ R_SB


def corrector_features(R_GB: np.ndarray, acc_G: np.ndarray) -> np.ndarray:
    """The 63 corrector features per frame (see module docstring for the layout).

    R_GB: (..., 6, 3, 3) orientation (bone, or sensor) to G, IMU order ``IMU_NAMES``;
    acc_G: (..., 6, 3) free acceleration in G, m/s^2. Returns (..., 63) float32.
    """
    R_GB = np.asarray(R_GB, dtype=float)
    acc_G = np.asarray(acc_G, dtype=float)
    if R_GB.shape[-3:] != (NUM_IMUS, 3, 3):
        raise ValueError(f"R_GB has shape {R_GB.shape}, expected (..., {NUM_IMUS}, 3, 3)")
    if acc_G.shape != R_GB.shape[:-1]:
        raise ValueError(f"acc_G has shape {acc_G.shape}, expected {R_GB.shape[:-1]}")
    leaves = list(LEAF_INDICES)
    R_RG = np.swapaxes(R_GB[..., ROOT_INDEX, :, :], -1, -2)  # (..., 3, 3) G -> root
    g_R = R_RG @ _DOWN_G  # (..., 3)
    a_rel_G = acc_G[..., leaves, :] - acc_G[..., ROOT_INDEX : ROOT_INDEX + 1, :]  # (..., 5, 3)
    a_RL = np.einsum("...ij,...lj->...li", R_RG, a_rel_G)  # (..., 5, 3)
    R_RL = R_RG[..., None, :, :] @ R_GB[..., leaves, :, :]  # (..., 5, 3, 3)
    lead = R_GB.shape[:-3]
    out = np.concatenate(
        [g_R, a_RL.reshape(*lead, 15), R_RL.reshape(*lead, 45)], axis=-1
    )
    return out.astype(np.float32)
