"""SMPL-topology skeleton: rest joint positions, segment radii and forward kinematics (numpy).

Frames: the rest pose is SMPL's canonical T-pose frame C (y up, x towards the subject's left,
z forwards). Each joint's segment frame equals C at rest, so a joint's local rotation is
SMPL's pose parameter for it, and joint 0's rotation maps C to the world W (z up), as AMASS's
``root_orient`` does. Translation follows SMPL: ``p_W[pelvis] = trans + rest_joints[pelvis]``
(the rest offset is added unrotated, exactly as SMPL's linear blend skinning does).

Used by the simulator (to build the MuJoCo humanoid and label the truth) and by the method's
``imu`` pose source (forward kinematics from IMU readings). It imports nothing from ``sim``.

Default adult skeleton (:func:`default_skeleton`): joint heights and segment lengths are the
fractions of stature H from D. A. Winter, *Biomechanics and Motor Control of Human Movement*,
4th ed. (2009), Fig. 4.1 (shoulder 0.818 H, hip 0.530 H, knee 0.285 H, ankle 0.039 H, upper arm
0.186 H, forearm 0.146 H, shoulder width 0.259 H, hip width 0.191 H), at H = 1.75 m, with the
pelvis placed like SMPL's mean body (0.22 m below the canonical origin) so AMASS ``trans``
values put the feet on the floor.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .constants import NUM_JOINTS, SMPL_JOINT_NAMES, SMPL_PARENTS

#: Stature of the default skeleton, m.
DEFAULT_HEIGHT_M: float = 1.75
#: Canonical y of the floor under the default skeleton's rest pose, m.
_FLOOR_Y: float = -1.20

# Rest joint positions in the canonical frame C at H = 1.75 m: (x left, y up, z forward), metres.
# Heights above the floor are Winter's fractions of H (see module docstring); y = height + floor.
_H = DEFAULT_HEIGHT_M
_rest = {
    "pelvis": (0.0, 0.560 * _H, 0.03),
    "left_hip": (0.085, 0.520 * _H, 0.01),
    "right_hip": (-0.085, 0.520 * _H, 0.01),
    "spine1": (0.0, 0.620 * _H, 0.0),
    "left_knee": (0.095, 0.285 * _H, 0.015),
    "right_knee": (-0.095, 0.285 * _H, 0.015),
    "spine2": (0.0, 0.690 * _H, 0.01),
    "left_ankle": (0.095, 0.039 * _H, -0.02),
    "right_ankle": (-0.095, 0.039 * _H, -0.02),
    "spine3": (0.0, 0.720 * _H, 0.02),
    "left_foot": (0.105, 0.012 * _H, 0.12),
    "right_foot": (-0.105, 0.012 * _H, 0.12),
    "neck": (0.0, 0.850 * _H, 0.0),
    "left_collar": (0.075, 0.800 * _H, 0.01),
    "right_collar": (-0.075, 0.800 * _H, 0.01),
    "head": (0.0, 0.885 * _H, 0.04),
    "left_shoulder": (0.1295 * _H * 0.82, 0.818 * _H, 0.0),
    "right_shoulder": (-0.1295 * _H * 0.82, 0.818 * _H, 0.0),
    "left_elbow": (0.1295 * _H * 0.82 + 0.186 * _H, 0.812 * _H, -0.01),
    "right_elbow": (-(0.1295 * _H * 0.82 + 0.186 * _H), 0.812 * _H, -0.01),
    "left_wrist": (0.1295 * _H * 0.82 + 0.332 * _H, 0.812 * _H, 0.0),
    "right_wrist": (-(0.1295 * _H * 0.82 + 0.332 * _H), 0.812 * _H, 0.0),
    "left_hand": (0.1295 * _H * 0.82 + 0.382 * _H, 0.809 * _H, 0.0),
    "right_hand": (-(0.1295 * _H * 0.82 + 0.382 * _H), 0.809 * _H, 0.0),
}
_DEFAULT_REST = np.array([_rest[n] for n in SMPL_JOINT_NAMES]) + np.array([0.0, _FLOOR_Y, 0.0])

# Capsule radius of the segment that hangs on each joint, m, at H = 1.75 m (adult mid-segment
# girths / 2 pi, rounded): thigh 0.55 m girth, calf 0.37 m, upper arm 0.30 m, forearm 0.25 m.
_DEFAULT_RADIUS = {
    "pelvis": 0.11, "left_hip": 0.075, "right_hip": 0.075, "spine1": 0.11,
    "left_knee": 0.055, "right_knee": 0.055, "spine2": 0.12, "left_ankle": 0.04,
    "right_ankle": 0.04, "spine3": 0.12, "left_foot": 0.03, "right_foot": 0.03, "neck": 0.05,
    "left_collar": 0.05, "right_collar": 0.05, "head": 0.095, "left_shoulder": 0.048,
    "right_shoulder": 0.048, "left_elbow": 0.038, "right_elbow": 0.038, "left_wrist": 0.03,
    "right_wrist": 0.03, "left_hand": 0.025, "right_hand": 0.025,
}


@dataclass(frozen=True)
class Skeleton:
    """Rest geometry of an SMPL-topology skeleton.

    rest_joints: (24, 3) joint positions in the canonical rest frame C, m.
    radii: (24,) capsule radius of the segment hanging on each joint, m.
    parents: (24,) parent index (-1 for the pelvis).
    """

    rest_joints: np.ndarray
    radii: np.ndarray
    parents: tuple[int, ...] = SMPL_PARENTS
    names: tuple[str, ...] = SMPL_JOINT_NAMES
    source: str = "default"
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        rj = np.asarray(self.rest_joints, dtype=float)
        if rj.shape != (NUM_JOINTS, 3) or not np.all(np.isfinite(rj)):
            raise ValueError(f"rest_joints must be finite (24, 3), got shape {rj.shape}")
        object.__setattr__(self, "rest_joints", rj)
        object.__setattr__(self, "radii", np.asarray(self.radii, dtype=float))

    @property
    def offsets(self) -> np.ndarray:
        """(24, 3) rest offset of each joint from its parent in C, m (row 0: the pelvis itself)."""
        off = self.rest_joints.copy()
        off[1:] -= self.rest_joints[np.asarray(self.parents[1:])]  # same numbers, no loop
        return off

    @property
    def height_m(self) -> float:
        """Rest stature from the head-to-foot joint height (Winter: 0.885 H - 0.012 H), m."""
        head_y = self.rest_joints[15, 1]
        foot_y = self.rest_joints[10:12, 1].mean()
        return float((head_y - foot_y) / (0.885 - 0.012))

    def to_dict(self) -> dict:
        return {
            "source": self.source,
            "rest_joints": self.rest_joints.round(6).tolist(),
            "radii": self.radii.round(6).tolist(),
            **self.meta,
        }

    def forward_kinematics(
        self, joint_R_local: np.ndarray, trans: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Global joint orientations and positions.

        joint_R_local: (..., 24, 3, 3) local joint rotations (joint 0: canonical to world W).
        trans: (..., 3) SMPL translation in W, m.
        Returns ``joint_R_W`` (..., 24, 3, 3) segment-to-W and ``joint_p_W`` (..., 24, 3) m.
        """
        joint_R_local = np.asarray(joint_R_local, dtype=float)
        trans = np.asarray(trans, dtype=float)
        off = self.offsets
        R_W = np.empty_like(joint_R_local)
        p_W = np.empty(joint_R_local.shape[:-1])
        R_W[..., 0, :, :] = joint_R_local[..., 0, :, :]
        p_W[..., 0, :] = trans + off[0]
        for j in range(1, NUM_JOINTS):
            p = self.parents[j]
            R_W[..., j, :, :] = R_W[..., p, :, :] @ joint_R_local[..., j, :, :]
            p_W[..., j, :] = p_W[..., p, :] + R_W[..., p, :, :] @ off[j]
        return R_W, p_W

    def positions_from_global(self, joint_R_W: np.ndarray, root_p_W: np.ndarray) -> np.ndarray:
        """Joint positions (..., 24, 3), m, from global segment rotations (..., 24, 3, 3) and the
        pelvis joint's position (..., 3): ``p_j = p_parent + R_parent @ offset_j``."""
        joint_R_W = np.asarray(joint_R_W, dtype=float)
        off = self.offsets
        p_W = np.empty(joint_R_W.shape[:-1])
        p_W[..., 0, :] = root_p_W
        for j in range(1, NUM_JOINTS):
            p = self.parents[j]
            p_W[..., j, :] = p_W[..., p, :] + joint_R_W[..., p, :, :] @ off[j]
        return p_W


def default_skeleton(height_m: float = DEFAULT_HEIGHT_M) -> Skeleton:
    """The project's default adult skeleton, uniformly scaled to stature ``height_m`` (m)."""
    if not (0.5 <= height_m <= 2.5):
        raise ValueError(f"height_m must be within [0.5, 2.5] m, got {height_m}")
    s = height_m / DEFAULT_HEIGHT_M
    radii = np.array([_DEFAULT_RADIUS[n] for n in SMPL_JOINT_NAMES]) * s
    return Skeleton(
        rest_joints=_DEFAULT_REST * s, radii=radii, source="default",
        meta={"height_m": float(height_m), "proportions": "Winter 2009, Fig. 4.1"},
    )
