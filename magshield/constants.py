"""Project-wide constants: one source of truth for gravity, IMU order, skeleton, thresholds.

Every other module imports from here; never re-type these numbers.
"""

from __future__ import annotations

import numpy as np

#: Standard gravity magnitude, m/s^2.
GRAVITY_MPS2: float = 9.81
#: Gravity vector in the world frame W (z up), m/s^2. ``g_W = (0, 0, -9.81)``.
GRAVITY_W: np.ndarray = np.array([0.0, 0.0, -GRAVITY_MPS2])
GRAVITY_W.setflags(write=False)

#: Vacuum permeability, T m / A.
MU0: float = 4e-7 * np.pi

#: IMU order used in every file, array and log: root last (the paper's order).
IMU_NAMES: tuple[str, ...] = ("larm", "rarm", "lleg", "rleg", "head", "root")
NUM_IMUS: int = len(IMU_NAMES)
#: Index of the root (pelvis) IMU, and of the five leaf IMUs.
ROOT_INDEX: int = IMU_NAMES.index("root")
LEAF_INDICES: tuple[int, ...] = tuple(i for i in range(NUM_IMUS) if i != ROOT_INDEX)
NUM_LEAVES: int = len(LEAF_INDICES)

#: SMPL joint names, SMPL order (24 joints).
SMPL_JOINT_NAMES: tuple[str, ...] = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar",
    "right_collar", "head", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist", "left_hand", "right_hand",
)
NUM_JOINTS: int = len(SMPL_JOINT_NAMES)
#: Parent of each SMPL joint (-1 for the pelvis).
SMPL_PARENTS: tuple[int, ...] = (
    -1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21,
)

#: The SMPL joint whose segment (body) carries each IMU, in IMU order: the forearm hangs on the
#: elbow joint, the lower leg on the knee joint, then head and pelvis.
IMU_JOINTS: tuple[int, ...] = tuple(
    SMPL_JOINT_NAMES.index(n)
    for n in ("left_elbow", "right_elbow", "left_knee", "right_knee", "head", "pelvis")
)

#: Default sensor rate, Hz.
DEFAULT_RATE_HZ: float = 100.0
#: Highest sensor rate the simulator accepts, Hz (a typo like 1e9 would need ~180 GiB).
MAX_RATE_HZ: float = 10_000.0
#: The longest built-in clip / session, s (4 h: a session of an hour and then some; at 100 Hz a
#: Recording of 4 h is about 6 GB with its truth, and 1e9 s asked for terabytes).
MAX_CLIP_DURATION_S: float = 4 * 3600.0

# --- The paper's thresholds (defaults; every dataclass that uses them takes them from here). ---
#: Gravity observation is used when ``| |a| - GRAVITY | < EPS_ACC`` (m/s^2).
EPS_ACC_MPS2: float = 0.5
#: Magnetometer norm (normalised) must satisfy ``| |m| - 1 | < EPS_MAG``.
EPS_MAG: float = 0.15
#: Neighbourhood size of the pose-aware detector (itself included). k = 1 is the norm baseline.
DETECTOR_K: int = 3
#: The paper's weighted-correction step: w moves by 0.05 per frame (Sec. 3.3.3) ...
WEIGHT_STEP_PAPER: float = 0.05
#: ... at the rate the posers run, 60 Hz: a ramp from 0 to 1 takes 20 frames = 1/3 s.
POSER_RATE_HZ: float = 60.0
#: The official release steps w by 1/90 per 60 Hz frame (a 1.5 s ramp), on the previous
#: frame's flags.
WEIGHT_STEP_OFFICIAL: float = 1.0 / 90.0

#: Ground-truth disturbance label defaults: a sample is "disturbed" when the true field differs
#: from the Earth field by more than this norm ratio or this angle.
TRUE_DISTURBED_NORM_TOL: float = 0.05
TRUE_DISTURBED_ANGLE_DEG: float = 5.0
