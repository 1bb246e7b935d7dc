"""Input features of the neural yaw corrector (paper section 4.2.1), per frame.

Two feature sets (a checkpoint records which one it was trained on, ``config["feature_set"]``;
files without the key are set 1):

- **set 1** (63 numbers, the paper's; also the built-in poser's input): the table below;
- **set 2** (68 numbers, the shipped corrector since 15 Dec 2026): set 1, then one
  "heading untrusted" bit per leaf (``[63:68]``, 1.0 / 0.0, leaf order ``LEAF_INDICES``). A leaf
  whose heading the base filter never referenced to a field (a dead magnetometer: the base's
  ``heading_known`` False, :func:`untrusted_headings`) has an arbitrary yaw, so its relative
  orientation and relative acceleration (its 3 + 9 numbers of set 1) say nothing; they are set
  to 0 and its bit to 1, and the network, trained with such leaves, ignores them. The features
  of the other leaves do not depend on an untrusted leaf's readings at all.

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

from ...constants import LEAF_INDICES, NUM_IMUS, NUM_LEAVES, ROOT_INDEX

#: Number of features per frame of set 1 (the pose features; the poser's input).
NUM_FEATURES: int = 3 + 5 * 3 + 5 * 9
#: Features per frame of each feature set.
FEATURE_SET_SIZES: dict[int, int] = {1: NUM_FEATURES, 2: NUM_FEATURES + NUM_LEAVES}
#: The feature set new correctors are trained on.
CURRENT_FEATURE_SET: int = 2
#: Where set 2's "heading untrusted" bits start.
UNTRUSTED_SLICE = slice(NUM_FEATURES, NUM_FEATURES + NUM_LEAVES)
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


def heading_untrusted(mag_missing: np.ndarray) -> np.ndarray:
    """(T, 6) bool "magnetometer sample missing" -> (T, 6) bool "heading never anchored".

    True at frame t for an IMU that has had no magnetometer sample at frames 0..t: the base
    filter started its heading without a field and has never corrected it (a dead magnetometer),
    so its yaw is arbitrary. A magnetometer that drops out later leaves the heading trusted (the
    filter then runs on its gyroscope, as in a disturbance, which the corrector is for).
    """
    m = np.asarray(mag_missing, dtype=bool)
    if m.ndim != 2 or m.shape[1] != NUM_IMUS:
        raise ValueError(f"mag_missing has shape {m.shape}, expected (T, {NUM_IMUS})")
    return ~np.logical_or.accumulate(~m, axis=0)


def untrusted_headings(extras: dict, num_frames: int) -> np.ndarray:
    """(T, 6) bool heading untrusted from a Readings' extras: ``~heading_known`` (the base
    filter's own record: False from a start without a field until the first allowed one) when
    present, else :func:`heading_untrusted` of ``mag_missing``, else all trusted."""
    known = extras.get("heading_known")
    if known is not None:
        k = np.asarray(known, bool)
        if k.shape != (num_frames, NUM_IMUS):
            raise ValueError(f"heading_known has shape {k.shape}, expected "
                             f"({num_frames}, {NUM_IMUS})")
        return ~k
    missing = extras.get("mag_missing")
    if missing is not None:
        return heading_untrusted(np.asarray(missing, bool))
    return np.zeros((num_frames, NUM_IMUS), bool)


def corrector_inputs(R_GB: np.ndarray, acc_G: np.ndarray, untrusted: np.ndarray | None = None,
                     feature_set: int = CURRENT_FEATURE_SET) -> np.ndarray:
    """The corrector's input features of ``feature_set`` (see the module docstring).

    R_GB: (..., 6, 3, 3) orientation to G; acc_G: (..., 6, 3) free acceleration in G, m/s^2;
    untrusted: (..., 6) bool heading untrusted per IMU (None: all trusted; the root's entry is
    not an input: with an untrusted root no correction is applied, see
    :func:`~.inference.correct_readings`; set 1 ignores it). Returns (..., 63) or (..., 68)
    float32.
    """
    if feature_set not in FEATURE_SET_SIZES:
        raise ValueError(f"unknown corrector feature set {feature_set!r}; known: "
                         f"{sorted(FEATURE_SET_SIZES)}")
    f = corrector_features(R_GB, acc_G)
    if feature_set == 1:
        return f
    lead = f.shape[:-1]
    if untrusted is None:
        bits = np.zeros((*lead, NUM_LEAVES), dtype=np.float32)
    else:
        u = np.asarray(untrusted, dtype=bool)
        if u.shape != (*lead, NUM_IMUS):
            raise ValueError(f"untrusted has shape {u.shape}, expected {(*lead, NUM_IMUS)}")
        u_leaf = u[..., list(LEAF_INDICES)]  # (..., 5)
        bits = u_leaf.astype(np.float32)
        if u_leaf.any():
            acc = f[..., 3:18].reshape(*lead, NUM_LEAVES, 3)
            rot = f[..., 18:63].reshape(*lead, NUM_LEAVES, 9)
            acc[u_leaf] = 0.0
            rot[u_leaf] = 0.0
            f = np.concatenate([f[..., :3], acc.reshape(*lead, 15), rot.reshape(*lead, 45)],
                               axis=-1)
    return np.concatenate([f, bits], axis=-1).astype(np.float32)
