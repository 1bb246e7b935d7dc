"""MotionClip: the one in-memory form of a motion, whatever its source (procedural, AMASS, BVH).

Frames and conventions follow :mod:`magshield.skeleton`: ``joint_q[:, j]`` is joint j's local
rotation (SMPL pose parameter) as a (w, x, y, z) quaternion, joint 0 maps the canonical rest frame
C (y up) to the world W (z up); ``trans`` is SMPL's translation in W, so the pelvis is at
``trans + skeleton.rest_joints[0]``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..constants import NUM_JOINTS
from ..errors import ClipError
from ..rotations import norm_last, quat_to_matrix
from ._kernels import unit_quat_inplace


@dataclass
class MotionClip:
    """A motion sampled at ``fps``.

    joint_q: (T, 24, 4) local joint rotations, (w, x, y, z), unit norm.
    trans: (T, 3) SMPL translation in W, m.
    fps: frame rate, Hz.
    betas: (n_betas,) SMPL shape, or None; gender: "neutral" | "male" | "female".
    """

    name: str
    joint_q: np.ndarray
    trans: np.ndarray
    fps: float
    betas: np.ndarray | None = None
    gender: str = "neutral"
    source: str = "procedural"
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.joint_q = np.asarray(self.joint_q, dtype=float)
        self.trans = np.asarray(self.trans, dtype=float)
        where = f"clip {self.name!r}"
        if self.joint_q.ndim != 3 or self.joint_q.shape[1:] != (NUM_JOINTS, 4):
            raise ClipError(f"{where}: joint_q has shape {self.joint_q.shape}, expected (T, 24, 4)")
        T = self.joint_q.shape[0]
        if self.trans.shape != (T, 3):
            raise ClipError(f"{where}: trans has shape {self.trans.shape}, expected ({T}, 3)")
        if T < 2:
            raise ClipError(f"{where}: {T} frame(s), need at least 2")
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise ClipError(f"{where}: fps must be positive, got {self.fps}")
        if not np.all(np.isfinite(self.trans)):
            raise ClipError(f"{where}: joint_q / trans contain NaN or inf")
        done = unit_quat_inplace(self.joint_q)  # one compiled pass: check, then normalise
        if done is None:
            if not np.all(np.isfinite(self.joint_q)):
                done = False
            else:
                self.joint_q /= norm_last(self.joint_q)[..., None]  # = np.linalg.norm's bits
        if done is False:
            raise ClipError(f"{where}: joint_q / trans contain NaN or inf")

    @property
    def num_frames(self) -> int:
        return int(self.joint_q.shape[0])

    @property
    def duration_s(self) -> float:
        return (self.num_frames - 1) / self.fps

    @property
    def t(self) -> np.ndarray:
        """(T,) frame times, s."""
        return np.arange(self.num_frames) / self.fps

    @property
    def joint_R(self) -> np.ndarray:
        """(T, 24, 3, 3) local joint rotation matrices."""
        return quat_to_matrix(self.joint_q)
