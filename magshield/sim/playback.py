"""Kinematic playback of a motion clip on the MuJoCo humanoid, read out by MuJoCo's own sensors.

The clip is played at its own frame rate (:func:`magshield.sim.simulate.simulate` resamples it
to the sensor rate first). ``qpos`` comes straight from the clip; ``qvel`` and ``qacc`` come from
finite differences on the configuration manifold, exactly as ``mujoco.mj_differentiatePos``
defines them (free joint: world-frame linear velocity and body-frame angular velocity; ball
joints: body-frame angular velocity), computed for all frames at once:

* half-step velocities ``v[t + 1/2] = differentiatePos(q[t], q[t+1]) / dt``;
* central differences ``qvel[t] = (v[t-1/2] + v[t+1/2]) / 2`` and
  ``qacc[t] = (v[t+1/2] - v[t-1/2]) / dt``;
* at the two ends ``qacc`` is held from its neighbour and ``qvel`` extrapolated with it, so the
  ends stay consistent with the interior (a constant-acceleration motion is exact everywhere).

Each frame then runs only the stages the sensors need, with the accelerometer's RNE stage forced
fresh (``mj_forward`` would overwrite ``qacc`` and the accelerometer would read free fall)::

    mj_kinematics, mj_comPos, mj_sensorPos, mj_comVel, mj_sensorVel,
    flg_rnepost = 0, mj_sensorAcc          (mj_sensorAcc runs mj_rnePostConstraint)

Gyroscope and accelerometer are MuJoCo ``gyro`` / ``accelerometer`` sensors on the IMU sites;
positions and orientations are ``framepos`` / ``framequat`` sensors on the sites and bodies. The
accelerometer reads specific force ``R_WS^T (a_W - g_W)``.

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
from ..rotations import normalize, quat_conjugate, quat_multiply, quat_to_matrix, quat_to_rotvec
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
    """``mj_differentiatePos`` between consecutive frames, vectorised over time.

    qpos: (T, nq). Returns (T-1, nv) half-step velocities ``v[t + 1/2]`` in MuJoCo's tangent
    convention (free joint: world linear velocity, body angular velocity; ball: body angular).
    """
    m = humanoid.model
    a = humanoid.free_qpos_adr
    v = np.empty((qpos.shape[0] - 1, m.nv))
    dofadr = m.jnt_dofadr
    free_dof = int(dofadr[m.joint("root").id])
    v[:, free_dof:free_dof + 3] = (qpos[1:, a:a + 3] - qpos[:-1, a:a + 3]) / dt
    cols = np.concatenate([[a + 3], humanoid.ball_qpos_adr])[:, None] + np.arange(4)  # (24, 4)
    q = qpos[:, cols]  # (T, 24, 4)
    rotvec = quat_to_rotvec(quat_multiply(quat_conjugate(q[:-1]), q[1:])) / dt  # (T-1, 24, 3)
    ball_dof = np.array([dofadr[m.joint(f"{n}_ball").id] for n in SMPL_JOINT_NAMES[1:]])
    dcols = np.concatenate([[free_dof + 3], ball_dof])[:, None] + np.arange(3)  # (24, 3)
    v[:, dcols] = rotvec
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


def _sensor_slices(humanoid: Humanoid) -> dict[str, np.ndarray]:
    """Column indices into sensordata for each output, shaped like the output's trailing dims."""
    m = humanoid.model

    def cols(names: list[str], dim: int) -> np.ndarray:
        adr = np.array([m.sensor_adr[m.sensor(n).id] for n in names])
        return adr[:, None] + np.arange(dim)

    return {
        "gyr_S": cols([f"gyro_{n}" for n in IMU_NAMES], 3),
        "acc_S": cols([f"acc_{n}" for n in IMU_NAMES], 3),
        "p_W": cols([f"sitepos_{n}" for n in IMU_NAMES], 3),
        "q_WS": cols([f"sitequat_{n}" for n in IMU_NAMES], 4),
        "joint_p_W": cols([f"bodypos_{n}" for n in SMPL_JOINT_NAMES], 3),
        "joint_q_W": cols([f"bodyquat_{n}" for n in SMPL_JOINT_NAMES], 4),
    }


def run_sensors(humanoid: Humanoid, qpos: np.ndarray, qvel: np.ndarray, qacc: np.ndarray,
                progress=None) -> np.ndarray:
    """MuJoCo's sensor pipeline frame by frame. (T, nq), (T, nv), (T, nv) -> (T, nsensordata).

    progress: optional callable ``progress(n_frames_done_since_last_call)`` called every 1000
    frames (a progress bar's ``update``).
    """
    m = humanoid.model
    d = mujoco.MjData(m)
    T = qpos.shape[0]
    out = np.empty((T, m.nsensordata))
    # Views into MjData stay valid for d's lifetime; fetching them once saves per-frame overhead.
    d_qpos, d_qvel, d_qacc, d_sens = d.qpos, d.qvel, d.qacc, d.sensordata
    kin, compos, senspos = mujoco.mj_kinematics, mujoco.mj_comPos, mujoco.mj_sensorPos
    comvel, sensvel, sensacc = mujoco.mj_comVel, mujoco.mj_sensorVel, mujoco.mj_sensorAcc
    for t in range(T):
        d_qpos[:] = qpos[t]
        d_qvel[:] = qvel[t]
        d_qacc[:] = qacc[t]
        kin(m, d)
        compos(m, d)
        senspos(m, d)
        comvel(m, d)
        sensvel(m, d)
        d.flg_rnepost = 0  # else mj_sensorAcc reuses the previous frame's cacc
        sensacc(m, d)
        out[t] = d_sens
        if progress is not None and (t + 1) % 1000 == 0:
            progress(1000)
    if progress is not None and T % 1000:
        progress(T % 1000)
    return out


def play(humanoid: Humanoid, clip: MotionClip, *, smooth_s: float = 0.0,
         progress=None) -> Kinematics:
    """Play ``clip`` kinematically at its own rate and read the ideal sensors.

    smooth_s: Gaussian smoothing sigma of the motion, s (0: none; see module docstring).
    progress: optional ``update(n)`` callable for a progress bar over frames.
    """
    dt = 1.0 / clip.fps
    joint_q, trans = smooth_clip_arrays(clip.joint_q, clip.trans, clip.fps, smooth_s)
    qpos = humanoid.qpos_from_clip(joint_q, trans)
    qvel, qacc = central_qvel_qacc(differentiate_qpos(humanoid, qpos, dt), dt)
    sd = run_sensors(humanoid, qpos, qvel, qacc, progress=progress)
    s = _sensor_slices(humanoid)
    return Kinematics(
        t=clip.t,
        rate_hz=float(clip.fps),
        p_W=sd[:, s["p_W"]],
        R_WS=quat_to_matrix(sd[:, s["q_WS"]]),
        gyr_S=sd[:, s["gyr_S"]],
        acc_S=sd[:, s["acc_S"]],
        joint_R_W=quat_to_matrix(sd[:, s["joint_q_W"]]),
        joint_p_W=sd[:, s["joint_p_W"]],
    )
