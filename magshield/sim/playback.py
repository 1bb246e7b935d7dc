"""Kinematic playback of a motion clip on the MuJoCo humanoid and its ideal IMU readings.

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

Two engines give the same numbers (to 1e-12, tests/test_playback.py). ``engine="fast"`` (the
default) runs the rigid-body recursion of :class:`_TreeSensors` over all frames, compiled with
numba when available (``magshield.sim._kernels``; ``MAGSHIELD_SIM_NUMPY=1`` forces numpy), about
4x faster than the reference (bench/bench_synthesis.py --amass). ``engine="mujoco"``, the
reference, runs per frame only the stages MuJoCo's sensors need, with the accelerometer's RNE
stage forced fresh (``mj_forward`` would overwrite ``qacc`` and the accelerometer would read free
fall)::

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
from ..rotations import quat_conjugate, quat_multiply, quat_to_matrix, quat_to_rotvec
from . import _kernels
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
    if q.ndim == 3:
        return _kernels.continuous_quat(q)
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
    T, nj = joint_q.shape[:2]
    y = np.empty((T, nj * 4 + 3))
    _kernels.continuous_quat_into(joint_q, y)  # = _hemisphere_align, written in place
    y[:, nj * 4:] = trans
    y = _kernels.gaussian_rows(y, sigma_s * fps)  # scipy's gaussian_filter1d, "nearest"
    q = y[:, :nj * 4].reshape(T, nj, 4)
    return q / np.sqrt(np.einsum("...i,...i->...", q, q))[..., None], y[:, nj * 4:]


def differentiate_qpos(humanoid: Humanoid, qpos: np.ndarray, dt: float) -> np.ndarray:
    """``mujoco.mj_differentiatePos`` between consecutive frames, vectorised over frames.

    qpos: (T, nq). Returns (T-1, nv) half-step velocities ``v[t + 1/2]`` in MuJoCo's tangent
    convention (free joint: world linear velocity, body angular velocity; ball: body angular),
    i.e. ``log(q[t]^-1 q[t+1]) / dt`` on the short arc per quaternion, the same numbers as
    :func:`differentiate_qpos_mujoco` (MuJoCo's own function, frame by frame) to rounding.
    """
    m = humanoid.model
    qpos = np.ascontiguousarray(qpos, dtype=float)
    v = np.empty((qpos.shape[0] - 1, m.nv))
    k = _kernels.kernels()
    if k is not None and m.njnt == len(humanoid.body_ids):
        tree = _tree_for(humanoid)
        k["diff"](qpos, float(dt), tree.qadr, tree.dadr, v)
        return v
    for j in range(m.njnt):
        qa, da = int(m.jnt_qposadr[j]), int(m.jnt_dofadr[j])
        kind = m.jnt_type[j]
        if kind == mujoco.mjtJoint.mjJNT_FREE:
            v[:, da:da + 3] = (qpos[1:, qa:qa + 3] - qpos[:-1, qa:qa + 3]) / dt
            qa, da = qa + 3, da + 3
        elif kind != mujoco.mjtJoint.mjJNT_BALL:
            raise ValueError(f"joint {j}: only free and ball joints are supported")
        q0, q1 = qpos[:-1, qa:qa + 4], qpos[1:, qa:qa + 4]
        v[:, da:da + 3] = quat_to_rotvec(quat_multiply(quat_conjugate(q0), q1)) / dt
    return v


def differentiate_qpos_mujoco(humanoid: Humanoid, qpos: np.ndarray, dt: float) -> np.ndarray:
    """:func:`differentiate_qpos` through ``mujoco.mj_differentiatePos``, one frame at a time
    (the reference the vectorised version is tested against)."""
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


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of (..., 3) arrays (broadcasts; cheaper than np.cross on small stacks)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], -1)


def _mv(R: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``R @ v`` for (..., 3, 3) and (..., 3) (broadcasts)."""
    return np.einsum("...ij,...j->...i", R, v)


def _mtv(R: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``R^T @ v`` for (..., 3, 3) and (..., 3) (broadcasts)."""
    return np.einsum("...ji,...j->...i", R, v)


class _TreeSensors:
    """MuJoCo's kinematics and gyro / accelerometer sensors in numpy, vectorised over frames.

    Rigid-body recursion down the humanoid's tree (free root, ball joints at the body origins,
    the same model MuJoCo compiled), one tree level at a time over all frames::

        R_W[j] = R_W[p] R_body[j] R(q_j),  p_W[j] = p_W[p] + R_W[p] pos[j]
        w_W[j] = w_W[p] + R_W[j] qvel_j
        dw_W[j] = dw_W[p] + R_W[j] qacc_j + w_W[p] x R_W[j] qvel_j
        a_W[j] = a_W[p] + dw_W[p] x r + w_W[p] x (w_W[p] x r),  r = R_W[p] pos[j]

    then per IMU site ``gyr_S = R_WS^T w_W``, ``acc_S = R_WS^T (a_site - g_W)``. Gives MuJoCo's
    numbers (``engine="mujoco"``, :class:`_SensorReader`) to rounding (tested), without the
    per-frame Python loop.
    """

    def __init__(self, humanoid: Humanoid) -> None:
        m = humanoid.model
        self.h = humanoid
        bid = np.asarray(humanoid.body_ids)
        index = {int(b): j for j, b in enumerate(bid)}
        nj = len(bid)
        self.parent = np.array([index.get(int(m.body_parentid[b]), -1) for b in bid],
                               dtype=np.int64)
        if self.parent[0] != -1 or np.any(self.parent[1:] < 0):
            raise ValueError("humanoid: joint 0 must be the root and every body in the tree")
        self.pos = np.array(m.body_pos[bid], dtype=float)  # (nj, 3) in the parent body
        self.R_body = quat_to_matrix(np.array(m.body_quat[bid], dtype=float))  # (nj, 3, 3)
        self.qadr = np.empty(nj, np.int64)
        self.dadr = np.empty(nj, np.int64)
        for j, b in enumerate(bid):
            if m.body_jntnum[b] != 1:
                raise ValueError(f"body {b}: expected exactly one joint")
            jid = int(m.body_jntadr[b])
            want = mujoco.mjtJoint.mjJNT_FREE if j == 0 else mujoco.mjtJoint.mjJNT_BALL
            if m.jnt_type[jid] != want or np.any(m.jnt_pos[jid] != 0):
                raise ValueError(f"joint {jid}: expected a {want} joint at its body origin")
            self.qadr[j], self.dadr[j] = int(m.jnt_qposadr[jid]), int(m.jnt_dofadr[jid])
        depth = np.zeros(nj, int)
        for j in range(1, nj):
            depth[j] = depth[self.parent[j]] + 1
        self.levels = [np.flatnonzero(depth == d) for d in range(1, depth.max() + 1)]
        if np.any(self.parent[1:] >= np.arange(1, nj)):
            raise ValueError("humanoid: bodies must come parents first")
        sid = np.asarray(humanoid.site_ids)
        self.site_body = np.array([index[int(b)] for b in m.site_bodyid[sid]], dtype=np.int64)
        self.site_pos = np.array(m.site_pos[sid], dtype=float)
        self.R_BS = quat_to_matrix(np.array(m.site_quat[sid], dtype=float))
        self.gravity = np.array(m.opt.gravity, dtype=float)
        self.ball_q = self.qadr[1:, None] + np.arange(4)
        self.ball_d = self.dadr[1:, None] + np.arange(3)

    def __call__(self, qpos: np.ndarray, qvel: np.ndarray, qacc: np.ndarray,
                 out: dict[str, np.ndarray] | None = None) -> dict[str, np.ndarray]:
        """(n, nq), (n, nv), (n, nv) -> the :func:`run_sensors` dict for these frames
        (written into ``out``, contiguous (n, ...) arrays, when given)."""
        n, nj = qpos.shape[0], len(self.parent)
        k = _kernels.kernels()
        if k is not None:
            return self._compiled(k["tree"], qpos, qvel, qacc, out)
        a0, d0 = self.qadr[0], self.dadr[0]
        q = np.empty((n, nj, 4))
        q[:, 0] = qpos[:, a0 + 3:a0 + 7]
        q[:, 1:] = qpos[:, self.ball_q]
        R_loc = quat_to_matrix(q)  # normalised, as mj_kinematics normalises
        w = np.empty((n, nj, 3))
        dw = np.empty((n, nj, 3))
        w[:, 0], dw[:, 0] = qvel[:, d0 + 3:d0 + 6], qacc[:, d0 + 3:d0 + 6]
        w[:, 1:], dw[:, 1:] = qvel[:, self.ball_d], qacc[:, self.ball_d]

        R_W = np.empty((n, nj, 3, 3))
        p_W = np.empty((n, nj, 3))
        om = np.empty((n, nj, 3))  # angular velocity in W
        al = np.empty((n, nj, 3))  # angular acceleration in W
        acc = np.empty((n, nj, 3))  # linear acceleration of the body origin in W
        R_W[:, 0] = R_loc[:, 0]  # the free joint sets the root pose directly
        p_W[:, 0] = qpos[:, a0:a0 + 3]
        om[:, 0] = _mv(R_W[:, 0], w[:, 0])
        al[:, 0] = _mv(R_W[:, 0], dw[:, 0])
        acc[:, 0] = qacc[:, d0:d0 + 3]
        for J in self.levels:
            P = self.parent[J]
            R_p, om_p, al_p = R_W[:, P], om[:, P], al[:, P]
            R_j = R_p @ (self.R_body[J] @ R_loc[:, J])
            R_W[:, J] = R_j
            r = _mv(R_p, self.pos[J])
            p_W[:, J] = p_W[:, P] + r
            u = _mv(R_j, w[:, J])
            om[:, J] = om_p + u
            al[:, J] = al_p + _mv(R_j, dw[:, J]) + _cross(om_p, u)
            acc[:, J] = acc[:, P] + _cross(al_p, r) + _cross(om_p, _cross(om_p, r))
        b = self.site_body
        R_Wb = R_W[:, b]
        R_WS = R_Wb @ self.R_BS
        r = _mv(R_Wb, self.site_pos)
        om_b = om[:, b]
        a_site = acc[:, b] + _cross(al[:, b], r) + _cross(om_b, _cross(om_b, r))
        res = {
            "gyr_S": _mtv(R_WS, om_b), "acc_S": _mtv(R_WS, a_site - self.gravity),
            "p_W": p_W[:, b] + r, "R_WS": R_WS, "joint_p_W": p_W, "joint_R_W": R_W,
        }
        if out is not None:
            for key, arr in res.items():
                out[key][:] = arr
            return out
        return res

    def empty(self, n: int) -> dict[str, np.ndarray]:
        """Output arrays for ``n`` frames (the :func:`run_sensors` dict, uninitialised)."""
        nj, ns = len(self.parent), len(self.site_body)
        return {"gyr_S": np.empty((n, ns, 3)), "acc_S": np.empty((n, ns, 3)),
                "p_W": np.empty((n, ns, 3)), "R_WS": np.empty((n, ns, 3, 3)),
                "joint_p_W": np.empty((n, nj, 3)), "joint_R_W": np.empty((n, nj, 3, 3))}

    def _compiled(self, kernel, qpos, qvel, qacc, out=None) -> dict[str, np.ndarray]:
        if out is None:
            out = self.empty(qpos.shape[0])
        c = np.ascontiguousarray
        kernel(c(qpos, float), c(qvel, float), c(qacc, float), self.parent, self.pos,
               self.R_body, self.qadr, self.dadr, self.site_body, self.site_pos, self.R_BS,
               self.gravity, out["gyr_S"], out["acc_S"], out["p_W"], out["R_WS"],
               out["joint_p_W"], out["joint_R_W"])
        return out


def _tree_for(humanoid: Humanoid) -> _TreeSensors:
    """The humanoid's :class:`_TreeSensors`, built once per humanoid (cached on it)."""
    tree = humanoid.__dict__.get("_tree_sensors")
    if tree is None:
        tree = _TreeSensors(humanoid)
        object.__setattr__(humanoid, "_tree_sensors", tree)
    return tree


#: Sensor engines: ``"numpy"`` (vectorised over frames, the default) or ``"mujoco"`` (MuJoCo's
#: own pipeline frame by frame; the reference, same numbers to rounding).
ENGINES = ("fast", "mujoco")


def run_sensors(humanoid: Humanoid, qpos: np.ndarray, qvel: np.ndarray, qacc: np.ndarray,
                progress=None, *, engine: str = "fast") -> dict[str, np.ndarray]:
    """The kinematics and ideal sensors of each frame. (T, nq), (T, nv), (T, nv) in.

    Returns a dict of (T, ...) arrays in IMU / SMPL order: ``gyr_S`` and ``acc_S`` (T, 6, 3)
    from the gyro / accelerometer sensors, ``p_W`` (T, 6, 3) and ``R_WS`` (T, 6, 3, 3) from the
    sites, ``joint_p_W`` (T, 24, 3) and ``joint_R_W`` (T, 24, 3, 3) from the bodies.
    progress: optional callable ``progress(n_frames)`` (a progress bar's update).
    engine: ``"numpy"`` (:class:`_TreeSensors`) or ``"mujoco"`` (:class:`_SensorReader`).
    """
    if engine == "fast":
        out = _tree_for(humanoid)(np.asarray(qpos, float), np.asarray(qvel, float),
                                     np.asarray(qacc, float))
        if progress is not None:
            progress(qpos.shape[0])
        return out
    _check_engine(engine)
    reader = _SensorReader(humanoid, qpos.shape[0])
    reader.read(0, qpos, qvel, qacc, progress)
    return reader.finish()


def _check_engine(engine: str) -> None:
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {ENGINES}, got {engine!r}")


#: Frames per block in :func:`play`: keeps the qpos / qvel / qacc scratch small and cache-warm.
_BLOCK = 2048


def play(humanoid: Humanoid, clip: MotionClip, *, smooth_s: float = 0.0,
         progress=None, engine: str = "fast") -> Kinematics:
    """Play ``clip`` kinematically at its own rate and read the ideal sensors.

    smooth_s: Gaussian smoothing sigma of the motion, s (0: none; see module docstring).
    progress: optional ``update(n)`` callable for a progress bar over frames.
    engine: ``"numpy"`` (vectorised rigid-body recursion, default) or ``"mujoco"`` (MuJoCo's
    sensor pipeline frame by frame); the two agree to rounding (tests/test_playback.py).
    Works in blocks of frames with two frames of overlap on each side, so the central
    differences at block edges equal those of the whole clip.
    """
    _check_engine(engine)
    dt = 1.0 / clip.fps
    joint_q, trans = smooth_clip_arrays(clip.joint_q, clip.trans, clip.fps, smooth_s)
    T = clip.num_frames
    if engine == "mujoco":
        reader = _SensorReader(humanoid, T)
        diff = differentiate_qpos_mujoco
    else:
        tree = _tree_for(humanoid)
        outs = tree.empty(T)
        diff = differentiate_qpos
    for b0 in range(0, T, _BLOCK):
        b1 = min(b0 + _BLOCK, T)
        lo, hi = max(b0 - 2, 0), min(b1 + 2, T)  # 2 frames of overlap: even a 1-frame
        # last block sees its neighbours, so every frame gets the whole-clip differences
        qpos = humanoid.qpos_from_clip(joint_q[lo:hi], trans[lo:hi])
        qvel, qacc = central_qvel_qacc(diff(humanoid, qpos, dt), dt)
        k = b0 - lo
        sl = slice(k, k + b1 - b0)
        if engine == "mujoco":
            reader.read(b0, qpos[sl], qvel[sl], qacc[sl], progress)
            continue
        tree(qpos[sl], qvel[sl], qacc[sl], out={k: v[b0:b1] for k, v in outs.items()})
        if progress is not None:
            progress(b1 - b0)
    res = reader.finish() if engine == "mujoco" else outs
    return Kinematics(t=clip.t, rate_hz=float(clip.fps), **res)
