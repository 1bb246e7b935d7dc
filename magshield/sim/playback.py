"""Kinematic playback of a motion clip on the MuJoCo humanoid, read out by MuJoCo's own sensors.

The clip is played at its own frame rate (:func:`magshield.sim.simulate.simulate` resamples it
to the sensor rate first). ``qpos`` comes straight from the clip; ``qvel`` and ``qacc`` come from
finite differences on the configuration manifold, exactly as ``mujoco.mj_differentiatePos``
defines them (free joint: world-frame linear velocity and body-frame angular velocity; ball
joints: body-frame angular velocity):

* half-step velocities ``v[t + 1/2] = differentiatePos(q[t], q[t+1]) / dt``;
* central differences ``qvel[t] = (v[t-1/2] + v[t+1/2]) / 2`` and
  ``qacc[t] = (v[t+1/2] - v[t-1/2]) / dt``;
* at the two ends ``qacc`` is held from its neighbour and ``qvel`` extrapolated with it, so the
  ends stay consistent with the interior (a constant-acceleration motion is exact everywhere).

Each frame then runs only the stages the sensors need, with the accelerometer's RNE stage forced
fresh (``mj_forward`` would overwrite ``qacc`` and the accelerometer would read free fall)::

    mj_kinematics, mj_comPos, mj_comVel, mj_sensorVel,
    flg_rnepost = 0, mj_sensorAcc          (mj_sensorAcc runs mj_rnePostConstraint)

Gyroscope and accelerometer are MuJoCo ``gyro`` / ``accelerometer`` sensors on the IMU sites;
positions and orientations are MuJoCo's site and body poses (``site_xpos`` / ``site_xmat``,
``xpos`` / ``xmat``). The accelerometer reads specific force ``R_WS^T (a_W - g_W)``.

Smoothing: finite differences amplify jitter (a 1 mm position jitter at 100 Hz is ~40 m/s^2 of
acceleration). Procedural clips are smooth; for captured clips ``smooth_s`` low-passes the motion
itself (Gaussian, sigma in seconds, on translation and on hemisphere-aligned quaternions) before
playback, so the truth and the sensors describe the same smoothed motion.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from ..constants import IMU_NAMES, SMPL_JOINT_NAMES
from ..rotations import normalize
from .clip import MotionClip
from .humanoid import Humanoid


@dataclass
class Kinematics:
    """What playback measured, ideal (no sensor errors). T frames at ``rate_hz``.

    t: (T,) s. p_W: (T, 6, 3) IMU site positions in W, m. R_WS: (T, 6, 3, 3) sensor -> world.
    gyr_S: (T, 6, 3) angular velocity in S, rad/s. acc_S: (T, 6, 3) specific force in S, m/s^2.
    joint_R_W: (T, 24, 3, 3) segment (SMPL joint frame) -> world. joint_p_W: (T, 24, 3) m.
    """

    t: np.ndarray
    rate_hz: float
    p_W: np.ndarray
    R_WS: np.ndarray
    gyr_S: np.ndarray
    acc_S: np.ndarray
    joint_R_W: np.ndarray
    joint_p_W: np.ndarray

    @property
    def num_frames(self) -> int:
        return int(self.t.shape[0])


def _hemisphere_align(q: np.ndarray) -> np.ndarray:
    """(T, ..., 4) quaternions with signs flipped so consecutive frames have dot >= 0."""
    dots = np.sum(q[1:] * q[:-1], axis=-1)
    flips = np.concatenate([np.ones((1, *dots.shape[1:])), np.where(dots < 0, -1.0, 1.0)])
    return q * np.cumprod(flips, axis=0)[..., None]


def smooth_clip_arrays(joint_q: np.ndarray, trans: np.ndarray, fps: float,
                       sigma_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Gaussian low-pass of a motion (sigma in s).

    joint_q: (T, 24, 4) (w, x, y, z); trans: (T, 3) m. Returns smoothed copies.
    """
    if sigma_s <= 0:
        return joint_q, trans
    from scipy.ndimage import gaussian_filter1d

    sigma = sigma_s * fps
    q = gaussian_filter1d(_hemisphere_align(joint_q), sigma, axis=0, mode="nearest")
    tr = gaussian_filter1d(trans, sigma, axis=0, mode="nearest")
    return normalize(q), tr


def differentiate_qpos(humanoid: Humanoid, qpos: np.ndarray, dt: float) -> np.ndarray:
    """``mujoco.mj_differentiatePos`` between consecutive frames.

    qpos: (T, nq). Returns (T-1, nv) half-step velocities ``v[t + 1/2]`` in MuJoCo's tangent
    convention (free joint: world linear velocity, body angular velocity; ball: body angular).
    """
    m = humanoid.model
    qpos = np.ascontiguousarray(qpos, dtype=float)
    v = np.empty((qpos.shape[0] - 1, m.nv))
    diff = mujoco.mj_differentiatePos
    for t in range(qpos.shape[0] - 1):
        diff(m, v[t], dt, qpos[t], qpos[t + 1])
    return v


def central_qvel_qacc(v_half: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Central-difference ``qvel``, ``qacc`` (T, nv) from half-step velocities (T-1, nv)."""
    n = v_half.shape[0] + 1
    qvel = np.empty((n, v_half.shape[1]))
    qacc = np.empty_like(qvel)
    if n == 2:
        qvel[:] = v_half[0]
        qacc[:] = 0.0
        return qvel, qacc
    qvel[1:-1] = 0.5 * (v_half[1:] + v_half[:-1])
    qacc[1:-1] = (v_half[1:] - v_half[:-1]) / dt
    qacc[0] = qacc[1]
    qacc[-1] = qacc[-2]
    qvel[0] = v_half[0] - 0.5 * dt * qacc[0]
    qvel[-1] = v_half[-1] + 0.5 * dt * qacc[-1]
    return qvel, qacc


class _SensorReader:
    """MuJoCo's sensor pipeline frame by frame into preallocated (T, ...) outputs."""

    def __init__(self, humanoid: Humanoid, T: int) -> None:
        m = self.m = humanoid.model
        self.h = humanoid
        self.d = mujoco.MjData(m)
        self.T = T
        n = len(IMU_NAMES)
        g0, a0 = int(humanoid.sensor_adr["gyro"][0]), int(humanoid.sensor_adr["acc"][0])
        # gyro and accelerometer sensors were added in IMU order, 3 values each, back to back
        assert np.array_equal(humanoid.sensor_adr["gyro"], g0 + 3 * np.arange(n))
        assert np.array_equal(humanoid.sensor_adr["acc"], a0 + 3 * np.arange(n))
        self.gyr = np.empty((T, n, 3))
        self.acc = np.empty((T, n, 3))
        self.site_p = np.empty((T, m.nsite, 3))
        self.site_R = np.empty((T, m.nsite, 3, 3))
        self.body_p = np.empty((T, m.nbody, 3))
        self.body_R = np.empty((T, m.nbody, 3, 3))
        self._g_view = self.d.sensordata[g0:g0 + 3 * n]
        self._a_view = self.d.sensordata[a0:a0 + 3 * n]
        # MuJoCo numbers sites and bodies depth first; IMU / SMPL order first, the rest after
        self._site_perm = np.concatenate(
            [humanoid.site_ids, np.setdiff1d(np.arange(m.nsite), humanoid.site_ids)])
        self._body_perm = np.concatenate(
            [humanoid.body_ids, np.setdiff1d(np.arange(m.nbody), humanoid.body_ids)])

    def read(self, t0: int, qpos: np.ndarray, qvel: np.ndarray, qacc: np.ndarray,
             progress=None) -> None:
        """Frames ``t0 .. t0 + len(qpos)``: (n, nq), (n, nv), (n, nv)."""
        m, d = self.m, self.d
        n = qpos.shape[0]
        # Views into MjData stay valid for d's lifetime; fetching them once saves overhead.
        d_qpos, d_qvel, d_qacc = d.qpos, d.qvel, d.qacc
        d_gyr, d_acc = self._g_view, self._a_view
        d_sp, d_sR, d_bp, d_bR = d.site_xpos, d.site_xmat, d.xpos, d.xmat
        out_g = self.gyr[t0:t0 + n].reshape(n, -1)  # views: contiguous slices
        out_a = self.acc[t0:t0 + n].reshape(n, -1)
        out_sp = self.site_p[t0:t0 + n]
        out_sR = self.site_R[t0:t0 + n].reshape(n, -1, 9)
        out_bp = self.body_p[t0:t0 + n]
        out_bR = self.body_R[t0:t0 + n].reshape(n, -1, 9)
        kin, compos = mujoco.mj_kinematics, mujoco.mj_comPos
        comvel, sensvel, sensacc = mujoco.mj_comVel, mujoco.mj_sensorVel, mujoco.mj_sensorAcc
        for t in range(n):
            d_qpos[:] = qpos[t]
            d_qvel[:] = qvel[t]
            d_qacc[:] = qacc[t]
            kin(m, d)
            compos(m, d)
            comvel(m, d)
            sensvel(m, d)
            d.flg_rnepost = 0  # else mj_sensorAcc reuses the previous frame's cacc
            sensacc(m, d)  # runs mj_rnePostConstraint: cacc from qacc, gravity as base accel.
            out_g[t] = d_gyr
            out_a[t] = d_acc
            out_sp[t] = d_sp
            out_sR[t] = d_sR
            out_bp[t] = d_bp
            out_bR[t] = d_bR
        # Reorder this block in place while it is in cache (the gather copies first).
        for blk, perm in ((out_sp, self._site_perm), (out_sR, self._site_perm),
                          (out_bp, self._body_perm), (out_bR, self._body_perm)):
            blk[:] = blk[:, perm]
        if progress is not None:
            progress(n)

    def finish(self) -> dict[str, np.ndarray]:
        """Outputs in IMU / SMPL order; joint arrays are views of the (T, 25, ...) buffers."""
        nj = len(SMPL_JOINT_NAMES)
        n = len(IMU_NAMES)
        return {
            "gyr_S": self.gyr, "acc_S": self.acc,
            "p_W": self.site_p[:, :n], "R_WS": self.site_R[:, :n],
            "joint_p_W": self.body_p[:, :nj], "joint_R_W": self.body_R[:, :nj],
        }


def run_sensors(humanoid: Humanoid, qpos: np.ndarray, qvel: np.ndarray, qacc: np.ndarray,
                progress=None) -> dict[str, np.ndarray]:
    """MuJoCo's sensor pipeline frame by frame. (T, nq), (T, nv), (T, nv) in.

    Returns a dict of (T, ...) arrays in IMU / SMPL order: ``gyr_S`` and ``acc_S`` (T, 6, 3)
    from the gyro / accelerometer sensors, ``p_W`` (T, 6, 3) and ``R_WS`` (T, 6, 3, 3) from the
    sites, ``joint_p_W`` (T, 24, 3) and ``joint_R_W`` (T, 24, 3, 3) from the bodies.
    progress: optional callable ``progress(n_frames)`` (a progress bar's update).
    """
    reader = _SensorReader(humanoid, qpos.shape[0])
    reader.read(0, qpos, qvel, qacc, progress)
    return reader.finish()


#: Frames per block in :func:`play`: keeps the qpos / qvel / qacc scratch small and cache-warm.
_BLOCK = 2048


def play(humanoid: Humanoid, clip: MotionClip, *, smooth_s: float = 0.0,
         progress=None) -> Kinematics:
    """Play ``clip`` kinematically at its own rate and read the ideal sensors.

    smooth_s: Gaussian smoothing sigma of the motion, s (0: none; see module docstring).
    progress: optional ``update(n)`` callable for a progress bar over frames.
    Works in blocks of frames with two frames of overlap on each side, so the central
    differences at block edges equal those of the whole clip.
    """
    dt = 1.0 / clip.fps
    joint_q, trans = smooth_clip_arrays(clip.joint_q, clip.trans, clip.fps, smooth_s)
    T = clip.num_frames
    reader = _SensorReader(humanoid, T)
    for b0 in range(0, T, _BLOCK):
        b1 = min(b0 + _BLOCK, T)
        lo, hi = max(b0 - 2, 0), min(b1 + 2, T)  # 2 frames of overlap: even a 1-frame
        # last block sees its neighbours, so every frame gets the whole-clip differences
        qpos = humanoid.qpos_from_clip(joint_q[lo:hi], trans[lo:hi])
        qvel, qacc = central_qvel_qacc(differentiate_qpos(humanoid, qpos, dt), dt)
        k = b0 - lo
        reader.read(b0, qpos[k:k + b1 - b0], qvel[k:k + b1 - b0], qacc[k:k + b1 - b0],
                    progress)
    return Kinematics(t=clip.t, rate_hz=float(clip.fps), **reader.finish())
