"""Error-state Kalman filter per IMU (Sola 2017), vectorised over IMUs and a batch of recordings.

Paper section 4.1. Nominal state per IMU: orientation ``R_GS`` (sensor to the filter's global
frame G), accelerometer bias ``b_acc`` (S, m/s^2) and gyroscope bias ``b_gyr`` (S, rad/s); a
9-dimensional error state ``[dtheta_G, db_acc, db_gyr]`` with covariance ``P`` (9, 9).

Frames: G is z up with x along the horizontal magnetic field the filter believes in (fixed at
initialisation, TRIAD from the first valid sample, or given as ``R_GS0``).

Error convention: the attitude error is *global* (left), ``R_true = Exp(dtheta_G) @ R_GS``. That
makes the magnetic (yaw-only) correction an exact rotation about G's z axis, so it never changes
roll and pitch, and the gravity observation carries no yaw information.

One step (:func:`eskf_step`), for each IMU with a finite sample:

1. predict ``R <- R Exp((w - b_gyr) dt)`` (the current gyro sample over the interval since the
   previous sample); ``P <- F P F^T + Q`` with ``F_theta,bgyr = -R dt`` and Sola's discrete noise
   ``Q = diag(sigma_gyr^2 dt^2, sigma_acc_walk^2 dt, sigma_gyr_walk^2 dt)``;
2. gravity observation ``R (a - b_acc) = (0, 0, g)`` when ``| |a| - g | < eps_acc``
   (3-vector, noise ``sigma_acc``), robustly down-weighted when its innovation is implausible
   (``ESKFParams.acc_robust_chi2``);
3. magnetic observation when allowed (the detector's flag): the field in G, ``n = R m``,
   projected onto the horizontal plane (orthogonal to gravity) must point along +x; it is used
   as a scalar heading measurement ``psi = atan2(n_y, n_x)`` with noise ``sigma_mag / |n_h|``
   (the vector noise seen as an angle) and its full linearisation (a tilt error shifts the
   projected heading by about tan(inclination) times itself, so that uncertainty enters the
   innovation variance). Its gain is zeroed on roll, pitch and the accelerometer bias
   (Joseph-form covariance update, valid for any gain), so it corrects yaw and, through the
   correlations, the gyro bias only. (Letting it move the accelerometer bias through the
   tilt-bias correlation while tilt is frozen made the biases run away at rest: 3 m/s^2 on real
   BROAD data.)

Injection: the gravity correction uses the small-angle quaternion retraction, the yaw correction
an exact rotation about z. Deviations from the paper, all switchable: the robust gravity weight
(``acc_robust_chi2``, 0 = off) and the ``robust`` preset (:data:`ESKF_PRESETS`).

Bad input: a non-finite sensor sample is skipped and the frame flagged ``valid`` False; the
IMU's other sensors of that frame are still used (a NaN accelerometer still lets the gyro
integrate; a NaN gyro loses that interval's rotation), so no NaN reaches the state;
zero-norm accelerometer or magnetometer samples fail their gates instead of dividing by zero;
timestamps must increase strictly (:class:`ESKFInputError` names the index otherwise: we reject
rather than silently drop, because dropping would hide a broken recorder).

Hot loop: the step's arithmetic runs in a compiled kernel (numba, hand-written closed forms for
every 3x3 / 9x9 product, one IMU at a time, all IMUs and recordings of the frame in one call),
or, without numba or with ``MAGSHIELD_ESKF_NUMPY=1``, in numpy on (N, 9, 9) stacks (batched
``matmul`` and closed forms; no ``np.linalg``, no per-IMU Python loop). Both are the same
algorithm operation for operation (tests: equal to 1e-12). The streaming object :class:`ESKF`
and :func:`eskf_batch` call the same step, so both give identical numbers.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

from ..config import from_mapping
from ..constants import EPS_ACC_MPS2, GRAVITY_MPS2

__all__ = [
    "ESKFParams", "ESKFState", "ESKF", "ESKFInputError", "eskf_step", "eskf_batch",
    "triad_R_GS", "ESKF_PRESETS", "kernel_available",
]


class ESKFInputError(ValueError):
    """Input arrays or timestamps are unusable; the message names the array and the index."""


@dataclass
class ESKFParams:
    """ESKF parameters. Noise standard deviations default to the official MagShield release.

    acc_noise: accelerometer white noise std, m/s^2 (gravity observation noise).
    gyr_noise: gyroscope white noise std, rad/s (attitude process noise ``(gyr_noise dt)^2``).
    acc_bias_walk: accelerometer bias random walk, m/s^2 / sqrt(s).
    gyr_bias_walk: gyroscope bias random walk, rad/s / sqrt(s).
    mag_noise: magnetometer noise std in normalised units (Earth field = 1).
    eps_acc: gravity gate ``| |a| - gravity | < eps_acc``, m/s^2 (paper: 0.5).
    gravity: gravity magnitude, m/s^2.
    init_tilt_std: initial roll/pitch std, rad; init_yaw_std: initial yaw std, rad.
    init_acc_bias_std: m/s^2; init_gyr_bias_std: rad/s.
    acc_robust_chi2: robust weighting of the gravity observation (not in the paper; 0 = off):
        an innovation with Mahalanobis distance d^2 > acc_robust_chi2 gets its gain scaled by
        sqrt(acc_robust_chi2 / d^2) (Huber: its pull is bounded, never zero, so no lock-out).
        Body segments often pass the ``| |a| - g |`` gate with tens of degrees of
        linear-acceleration direction error; with the paper's confident 0.05 m/s^2 noise those
        samples otherwise corrupt tilt and gyro bias (simulated jogging: heading RMSE of tens of
        degrees without it, a few degrees with it).
    """

    acc_noise: float = 5e-2
    gyr_noise: float = 5e-3
    acc_bias_walk: float = 1e-4
    gyr_bias_walk: float = 1e-5
    mag_noise: float = 5e-3
    eps_acc: float = EPS_ACC_MPS2
    gravity: float = GRAVITY_MPS2
    init_tilt_std: float = 0.05
    init_yaw_std: float = 0.2
    init_acc_bias_std: float = 0.05
    init_gyr_bias_std: float = 0.01
    acc_robust_chi2: float = 3.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or not np.isfinite(v) or v < 0:
                raise ValueError(f"ESKFParams.{f.name} must be a finite number >= 0, got {v!r}")
        if self.gravity <= 0:
            raise ValueError(f"ESKFParams.gravity must be > 0, got {self.gravity!r}")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | None) -> ESKFParams:
        """Build from a dict (e.g. parsed TOML/JSON); unknown keys raise naming the key.

        ``{"preset": NAME, ...}`` starts from :data:`ESKF_PRESETS` [NAME], then applies the rest.
        """
        d = dict(d or {})
        preset = d.pop("preset", "paper")
        if preset not in ESKF_PRESETS:
            raise ValueError(
                f"ESKFParams: unknown preset {preset!r}; known: {sorted(ESKF_PRESETS)}")
        return from_mapping(cls, {**ESKF_PRESETS[preset], **d})

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


#: Named parameter sets. ``paper``: the official release's noise figures (the defaults).
#: ``robust``: tuned on real data (BROAD, 285 Hz, a 72-point grid on the 9 undisturbed trials: so
#: its BROAD figures are in-sample) and checked on simulated walking (office scene) / jogging /
#: gestures / squats at 100 Hz, where it also beats ``paper`` by far:
#: trust the magnetometer and accelerometer less, gate gravity tighter, no accelerometer bias
#: (it soaks up sustained linear acceleration), a nearly constant gyro bias.
ESKF_PRESETS: dict[str, dict[str, float]] = {
    "paper": {},
    "robust": {"acc_noise": 0.5, "mag_noise": 0.2, "eps_acc": 0.15, "acc_bias_walk": 0.0,
               "init_acc_bias_std": 0.0, "gyr_bias_walk": 1e-6, "init_gyr_bias_std": 1e-3},
}


# ---- closed-form helpers on (N, 3) / (N, 3, 3) stacks ------------------------------------------

# skew(v).reshape(9) == v @ _L_SKEW: builds N cross-product matrices with one matmul.
_L_SKEW = np.zeros((3, 9))
_L_SKEW[2, 1], _L_SKEW[1, 2], _L_SKEW[2, 3] = -1.0, 1.0, 1.0
_L_SKEW[0, 5], _L_SKEW[1, 6], _L_SKEW[0, 7] = -1.0, -1.0, 1.0
_EYE3 = np.eye(3)

# Adjugate of a 3x3 matrix flattened row-major: adj[i, j] = m[a]*m[b] - m[c]*m[d].
_ADJ_A, _ADJ_B, _ADJ_C, _ADJ_D = (np.empty(9, dtype=np.intp) for _ in range(4))
for _i in range(3):
    for _j in range(3):
        _k = 3 * _i + _j
        _ADJ_A[_k] = 3 * ((_j + 1) % 3) + (_i + 1) % 3
        _ADJ_B[_k] = 3 * ((_j + 2) % 3) + (_i + 2) % 3
        _ADJ_C[_k] = 3 * ((_j + 1) % 3) + (_i + 2) % 3
        _ADJ_D[_k] = 3 * ((_j + 2) % 3) + (_i + 1) % 3


# (u u^T).reshape(16) @ _Q2R = |u|^2 R(u / |u|) for quaternions u = (w, x, y, z) (R(u) for unit u).
_Q2R = np.zeros((16, 9))
for _ij, _terms in enumerate((
        ((0, 0, 1), (1, 1, 1), (2, 2, -1), (3, 3, -1)), ((1, 2, 2), (0, 3, -2)),
        ((1, 3, 2), (0, 2, 2)), ((1, 2, 2), (0, 3, 2)),
        ((0, 0, 1), (1, 1, -1), (2, 2, 1), (3, 3, -1)),
        ((2, 3, 2), (0, 1, -2)), ((1, 3, 2), (0, 2, -2)), ((2, 3, 2), (0, 1, 2)),
        ((0, 0, 1), (1, 1, -1), (2, 2, -1), (3, 3, 1)))):
    for _a, _b, _c in _terms:
        _Q2R[4 * _a + _b, _ij] += _c
# rot_z(a).reshape(9) == [cos a, sin a] @ _CS2R + _RZ1
_CS2R = np.zeros((2, 9))
_CS2R[0, 0] = _CS2R[0, 4] = 1.0
_CS2R[1, 3], _CS2R[1, 1] = 1.0, -1.0
_RZ1 = np.zeros(9)
_RZ1[8] = 1.0
_ADJ_IDX = np.stack([_ADJ_A, _ADJ_B, _ADJ_C, _ADJ_D])


def _skew(v: np.ndarray) -> np.ndarray:
    """(N, 3) -> (N, 3, 3) cross-product matrices."""
    return (v @ _L_SKEW).reshape(v.shape[0], 3, 3)


def _quat_to_R(q: np.ndarray) -> np.ndarray:
    """(N, 4) unit quaternions (w, x, y, z) -> (N, 3, 3), one product."""
    n = q.shape[0]
    return ((q[:, :, None] * q[:, None, :]).reshape(n, 16) @ _Q2R).reshape(n, 3, 3)


def _exp(phi: np.ndarray) -> np.ndarray:
    """Exp of (N, 3) rotation vectors -> (N, 3, 3), through the unit quaternion.

    ``q = (cos(th/2), sin(th/2)/th phi)``: no cancellation near zero (no 1 - cos), exact 0 -> I.
    """
    n = phi.shape[0]
    th = np.sqrt((phi * phi).sum(1))
    half = 0.5 * th
    q = np.empty((n, 4))
    q[:, 0] = np.cos(half)
    q[:, 1:] = phi * (np.sin(half) / (th + (th == 0.0)))[:, None]
    return _quat_to_R(q)


def _small_rotation(dtheta: np.ndarray) -> np.ndarray:
    """Error injection ``R(normalize(1, dtheta / 2))`` for (N, 3) corrections -> (N, 3, 3).

    The usual ESKF retraction (Sola 2017, small-angle quaternion): a rotation by
    ``2 atan(|dtheta| / 2)`` about ``dtheta``, equal to Exp to third order and cheaper.
    """
    n = dtheta.shape[0]
    u = np.empty((n, 4))
    u[:, 0] = 1.0
    u[:, 1:] = 0.5 * dtheta
    return _quat_to_R(u) / (1.0 + 0.25 * (dtheta * dtheta).sum(1))[:, None, None]


def _rot_z_stack(angle: np.ndarray) -> np.ndarray:
    """(N,) rad -> (N, 3, 3) rotations about z."""
    cs = np.empty((angle.shape[0], 2))
    np.cos(angle, out=cs[:, 0])
    np.sin(angle, out=cs[:, 1])
    return (cs @ _CS2R + _RZ1).reshape(angle.shape[0], 3, 3)


def _adj3(S: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Adjugate (N, 3, 3) and determinant (N,) of (N, 3, 3) matrices: ``inv = adj / det``."""
    s = S.reshape(S.shape[0], 9)
    g = s[:, _ADJ_IDX]  # (N, 4, 9)
    adj = g[:, 0] * g[:, 1] - g[:, 2] * g[:, 3]
    det = (s[:, 0:3] * adj[:, 0::3]).sum(1)
    return adj.reshape(S.shape), det


def _inv3(S: np.ndarray) -> np.ndarray:
    """Inverse of (N, 3, 3) matrices by the adjugate (callers guarantee det > 0)."""
    adj, det = _adj3(S)
    return adj / det[:, None, None]


def triad_R_GS(acc_S: np.ndarray, mag_S: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Orientation from one gravity and one field sample (TRIAD-like), vectorised.

    acc_S: (N, 3) specific force in S (points up at rest); mag_S: (N, 3) or None (yaw 0).
    G's z is the measured up, x the field's component orthogonal to it. Returns ``R_GS``
    (N, 3, 3) and ``ok`` (N,) bool: False where acc (or the horizontal field) is ~zero.
    """
    an = np.linalg.norm(acc_S, axis=-1)
    ok = an > 1e-6
    z = acc_S / np.where(ok, an, 1.0)[:, None]
    if mag_S is None:
        # No field: any horizontal x; take S's x (or y) projected onto the horizontal plane.
        ref = np.where((np.abs(z[:, :1]) < 0.9), [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    else:
        ref = mag_S
    x = ref - np.sum(ref * z, axis=-1, keepdims=True) * z
    xn = np.linalg.norm(x, axis=-1)
    ok &= xn > 1e-6
    x = x / np.where(xn > 1e-6, xn, 1.0)[:, None]
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=-2), ok  # rows: G's axes in S


# ---- the state and the one step ----------------------------------------------------------------


@dataclass
class ESKFState:
    """Filter state for N = prod(batch_shape) IMUs (flattened).

    R_GS (N, 3, 3); b_acc (N, 3) m/s^2; b_gyr (N, 3) rad/s; P (N, 9, 9); initialised (N,) bool;
    t_last: time of the previous frame, s (None before the first frame).
    """

    R_GS: np.ndarray
    b_acc: np.ndarray
    b_gyr: np.ndarray
    P: np.ndarray
    initialised: np.ndarray
    t_last: float | None = None
    frames: int = 0
    all_initialised: bool = False

    @classmethod
    def empty(cls, n: int) -> ESKFState:
        return cls(
            R_GS=np.broadcast_to(_EYE3, (n, 3, 3)).copy(), b_acc=np.zeros((n, 3)),
            b_gyr=np.zeros((n, 3)), P=np.zeros((n, 9, 9)), initialised=np.zeros(n, bool),
        )

    def copy(self) -> ESKFState:
        return ESKFState(self.R_GS.copy(), self.b_acc.copy(), self.b_gyr.copy(), self.P.copy(),
                         self.initialised.copy(), self.t_last, self.frames,
                         self.all_initialised)


def _initial_P(params: ESKFParams, n: int) -> np.ndarray:
    d = np.array([params.init_tilt_std] * 2 + [params.init_yaw_std]
                 + [params.init_acc_bias_std] * 3 + [params.init_gyr_bias_std] * 3) ** 2
    return np.broadcast_to(np.diag(d), (n, 9, 9)).copy()


def _init_where(st: ESKFState, params: ESKFParams, idx: np.ndarray, R_GS: np.ndarray) -> None:
    st.R_GS[idx] = R_GS
    st.b_acc[idx] = 0.0
    st.b_gyr[idx] = 0.0
    st.P[idx] = _initial_P(params, len(idx))
    st.initialised[idx] = True
    st.all_initialised = bool(st.initialised.all())


_YAW_ONLY = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0])


def eskf_step(st: ESKFState, params: ESKFParams, acc_S: np.ndarray, gyr_S: np.ndarray,
              mag_S: np.ndarray | None, dt: float, mag_allowed: np.ndarray | None
              ) -> tuple[np.ndarray, np.ndarray]:
    """Advance every IMU by one frame, in place. THE step: streaming and batch both call it.

    acc_S, gyr_S, mag_S: (N, 3) m/s^2, rad/s, normalised field (mag_S None: no magnetometer).
    dt: s since the previous frame (0 on the first). mag_allowed: (N,) bool or None (= all).
    Returns ``valid`` (N,) (finite sample and initialised) and ``mag_used`` (N,) bools.
    """
    total = acc_S + gyr_S if mag_S is None else acc_S + gyr_S + mag_S  # NaN/inf propagate
    if st.all_initialised and np.isfinite(total).all():
        ones = np.ones(acc_S.shape[0], bool)
        return _eskf_core(st, params, acc_S, gyr_S, mag_S, dt, None, mag_allowed, ones, ones)
    fin_a = np.isfinite(acc_S).all(1)
    fin_g = np.isfinite(gyr_S).all(1)
    fin_m = np.isfinite(mag_S).all(1) if mag_S is not None else np.ones_like(fin_a)
    was_init = st.initialised.copy()
    # Each sensor's finite part is used: a NaN accelerometer still lets the gyro integrate.
    live = fin_g & was_init
    use_a = fin_a & was_init
    use_mag = fin_m & was_init
    if not (live.all() and use_a.all() and use_mag.all()):
        todo = fin_a & fin_m & ~was_init
        if todo.any():
            # First usable sample of an IMU: TRIAD initialisation, no prediction this frame.
            R0, ok = triad_R_GS(np.where(todo[:, None], acc_S, 0.0),
                                None if mag_S is None else np.where(todo[:, None], mag_S, 0.0))
            new = np.flatnonzero(todo & ok)
            if new.size:
                _init_where(st, params, new, R0[new])
        # Zero the unusable samples so no NaN reaches the state; gates then reject them.
        acc_S = np.where(use_a[:, None], acc_S, 0.0)
        gyr_S = np.where(live[:, None], gyr_S, 0.0)
        if mag_S is not None:
            mag_S = np.where(use_mag[:, None], mag_S, 0.0)
        dt_n = np.where(live, dt, 0.0)
    else:
        dt_n = None
    finite = fin_a & fin_g & fin_m
    st.all_initialised = bool(st.initialised.all())
    return _eskf_core(st, params, acc_S, gyr_S, mag_S, dt, dt_n, mag_allowed, use_mag,
                      finite & st.initialised)


def _q_rate(params: ESKFParams) -> np.ndarray:
    return np.array([params.gyr_noise**2] * 3 + [params.acc_bias_walk**2] * 3
                    + [params.gyr_bias_walk**2] * 3)


_Q_CACHE: dict[tuple, np.ndarray] = {}


def _q_shared(params: ESKFParams, dt: float) -> np.ndarray:
    """Process-noise diagonal (9,) for one dt (cached: streams have a constant rate)."""
    key = (params.gyr_noise, params.acc_bias_walk, params.gyr_bias_walk, dt)
    q = _Q_CACHE.get(key)
    if q is None:
        if len(_Q_CACHE) > 256:
            _Q_CACHE.clear()
        q = _q_rate(params) * np.array([dt] * 3 + [1.0] * 6) * dt
        q.setflags(write=False)
        _Q_CACHE[key] = q
    return q


def _eskf_core(st: ESKFState, params: ESKFParams, acc_S: np.ndarray, gyr_S: np.ndarray,
               mag_S: np.ndarray | None, dt: float, dt_n: np.ndarray | None,
               mag_allowed: np.ndarray | None, use_mag: np.ndarray, valid: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
    """Predict + gravity + magnetic update on clean inputs (unusable samples already zeroed).

    Runs the compiled kernel (:func:`_core_kernel`, numba) when available, else the numpy
    code below; tests check that both give the same numbers (1e-12).
    """
    kernel = _get_kernel() if _use_kernel() else None
    if kernel is not None:
        R, mag_used = _core_kernel_call(kernel, st, params, acc_S, gyr_S, mag_S, dt, dt_n,
                                        mag_allowed, use_mag)
    else:
        R, mag_used = _core_numpy(st, params, acc_S, gyr_S, mag_S, dt, dt_n, mag_allowed,
                                  use_mag)
    # Keep P symmetric against round-off (every 64 frames is plenty).
    st.frames += 1
    if st.frames % 64 == 0:
        P = st.P
        P += P.transpose(0, 2, 1)
        P *= 0.5
    st.R_GS = R
    return valid, mag_used


def _core_numpy(st: ESKFState, params: ESKFParams, acc_S: np.ndarray, gyr_S: np.ndarray,
                mag_S: np.ndarray | None, dt: float, dt_n: np.ndarray | None,
                mag_allowed: np.ndarray | None, use_mag: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """The step in numpy, vectorised over the N IMUs (reference and fallback)."""
    n = acc_S.shape[0]
    R, P = st.R_GS, st.P

    # 1. prediction: R <- R Exp((w - b) dt); P <- F P F^T + Q, F = I except F[theta, bgyr] = -R dt.
    if dt_n is None:
        w_dt = (gyr_S - st.b_gyr) * dt
        dtv = float(dt)
    else:
        w_dt = (gyr_S - st.b_gyr) * dt_n[:, None]
        dtv = dt_n
    R = R @ _exp(w_dt)
    # F P F^T = P + E G + G^T E^T with E = [-R dt; 0; 0] (9x3) and G = P_w + P_ww E^T / 2, so
    # only the theta rows/columns change: M = -E_theta G = Rdt P_w - Rdt P_ww Rdt^T / 2.
    Rdt = R * dtv if dt_n is None else R * dtv[:, None, None]
    M = Rdt @ P[:, 6:9, :]
    M[:, :, 0:3] -= 0.5 * (np.ascontiguousarray(M[:, :, 6:9]) @ Rdt.transpose(0, 2, 1))
    P[:, 0:3, :] -= M
    P[:, :, 0:3] -= M.transpose(0, 2, 1)
    q_rate = _q_rate(params)
    if dt_n is None:
        q = _q_shared(params, dtv)  # (9,) shared by all IMUs
    else:
        q = q_rate * dtv[:, None] * np.where(np.arange(9) < 3, dtv[:, None], 1.0)
    Pf = P.reshape(n, 81)
    Pf[:, ::10] += q

    # The covariance update of this frame (gravity, then magnetic) is one product
    # P -= Wt^T Zt with Wt, Zt (N, 5, 9): rows 0-2 gravity (K^T, H P), rows 3-4 magnetic.
    Wt = np.empty((n, 5, 9))
    Zt = np.empty((n, 5, 9))

    # 2. gravity observation R (a - b_acc) = (0, 0, g), gated on the raw magnitude.
    a_norm2 = (acc_S * acc_S).sum(1)
    gate_a = (np.abs(np.sqrt(a_norm2) - params.gravity) < params.eps_acc).astype(float)
    v = (R @ (acc_S - st.b_acc)[:, :, None])[:, :, 0]  # estimated up * g, in G
    H = np.empty((n, 3, 6))  # H = [-[v]x, -R, 0]; the zero block is left out
    H[:, :, 0:3] = _skew(-v)
    np.negative(R, out=H[:, :, 3:6])
    HP = Zt[:, 0:3, :]
    np.matmul(H, P[:, 0:6, :], out=HP)  # H P = (P H^T)^T, (N, 3, 9)
    S = HP[:, :, 0:6] @ H.transpose(0, 2, 1)
    S.reshape(n, 9)[:, ::4] += params.acc_noise**2
    r = -v
    r[:, 2] += params.gravity
    adj, det = _adj3(S)  # S^-1 = adj / det
    if params.acc_robust_chi2 > 0:
        # Robust (Huber) weighting: an innovation far outside its covariance (linear
        # acceleration that happens to keep |a| near g) gets its gain scaled by sqrt(chi2 / d2).
        d2 = (r * (adj @ r[:, :, None])[:, :, 0]).sum(1) / det
        gate_a = gate_a * np.sqrt(np.minimum(1.0, params.acc_robust_chi2 / np.maximum(d2, 1e-300)))
    Kt = Wt[:, 0:3, :]
    np.matmul(adj * (gate_a / det)[:, None, None], HP, out=Kt)  # K^T = S^-1 H P (S symmetric)
    dx = (r[:, None, :] @ Kt)[:, 0]
    R = _small_rotation(dx[:, 0:3]) @ R
    st.b_acc += dx[:, 3:6]
    st.b_gyr += dx[:, 6:9]

    # 3. magnetic observation: heading of the horizontal field in G, yaw-only gain. It acts on
    # the covariance after the gravity update, whose row 2 is c = (P - K H P)[2].
    if mag_S is not None:
        use_m = use_mag if mag_allowed is None else (use_mag & mag_allowed)
        n_G = (R @ mag_S[:, :, None])[:, :, 0]
        n_h = n_G[:, 0:2]
        nh2 = (n_h * n_h).sum(1)
        use_m = use_m & (nh2 > 1e-6)
        psi = np.arctan2(n_G[:, 1], n_G[:, 0])  # 0 when yaw is right
        # Linearised heading of the projected field: psi(Exp(dtheta) n) ~ psi - h . dtheta with
        # h = (-n_x n_z, -n_y n_z, n_h^2) / n_h^2: a tilt error leaks into the projected heading
        # (by tan(inclination)), so the innovation variance must carry it.
        inv_nh2 = 1.0 / np.maximum(nh2, 1e-6)
        h = np.empty((n, 3, 1))
        h[:, 0:2, 0] = n_h * (-n_G[:, 2] * inv_nh2)[:, None]
        h[:, 2, 0] = 1.0
        HPh = (HP[:, :, 0:3] @ h)[:, :, 0]
        c = (P[:, :, 0:3] @ h)[:, :, 0] - (HPh[:, None, :] @ Kt)[:, 0]  # (P - K H P) h
        s = (c[:, 0:3] * h[:, :, 0]).sum(1) + params.mag_noise**2 * inv_nh2
        Km = Wt[:, 3, :]
        np.multiply(c, _YAW_ONLY * (use_m / s)[:, None], out=Km)
        # Exact rotation about G's z by the yaw correction: roll and pitch are untouched.
        R = _rot_z_stack(-psi * Km[:, 2]) @ R
        st.b_gyr -= Km[:, 6:9] * psi[:, None]  # innovation 0 - psi (acc-bias gain is zero)
        # Joseph form for the yaw-only gain: P -= Km u^T + u Km^T, u = c - s Km / 2.
        u = Wt[:, 4, :]
        np.subtract(c, (0.5 * s)[:, None] * Km, out=u)
        Zt[:, 3, :] = u
        Zt[:, 4, :] = Km
        mag_used = use_m
        P -= Wt.transpose(0, 2, 1) @ Zt
    else:
        mag_used = np.zeros(n, bool)
        P -= Kt.transpose(0, 2, 1) @ HP

    return R, mag_used


# ---- compiled kernel (numba): the same step, one IMU at a time in machine code -----------------

_YAW_MASK_T = (0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0)


def _kernel_source(R_in, R_out, b_acc, b_gyr, P, acc, gyr, mag, has_mag, dt, allowed, use_mag,
                   mag_used, g, eps_acc, var_acc, var_mag, chi2, q_g, q_ba, q_bg):
    """Per-IMU ESKF step, operation for operation as :func:`_core_numpy` (see there)."""
    n = acc.shape[0]
    Rn = np.empty((3, 3))
    E = np.empty((3, 3))
    M = np.empty((3, 9))
    H = np.empty((3, 6))
    HP = np.empty((3, 9))
    S = np.empty((3, 3))
    adj = np.empty((3, 3))
    Kt = np.empty((3, 9))
    dx = np.empty(9)
    c = np.empty(9)
    Km = np.empty(9)
    u = np.empty(9)
    v = np.empty(3)
    r = np.empty(3)
    h = np.empty(3)
    for k in range(n):
        d = dt[k]
        # -- predict: R <- R Exp((w - b) dt)
        p0 = (gyr[k, 0] - b_gyr[k, 0]) * d
        p1 = (gyr[k, 1] - b_gyr[k, 1]) * d
        p2 = (gyr[k, 2] - b_gyr[k, 2]) * d
        th = np.sqrt(p0 * p0 + p1 * p1 + p2 * p2)
        sh = np.sin(0.5 * th) / (th + (1.0 if th == 0.0 else 0.0))
        qw, qx, qy, qz = np.cos(0.5 * th), p0 * sh, p1 * sh, p2 * sh
        _q2r(qw, qx, qy, qz, 1.0, E)
        for i in range(3):
            for j in range(3):
                Rn[i, j] = (R_in[k, i, 0] * E[0, j] + R_in[k, i, 1] * E[1, j]
                            + R_in[k, i, 2] * E[2, j])
        # -- covariance: M = Rdt P_w - Rdt P_ww Rdt^T / 2; P rows/cols theta -= M
        for i in range(3):
            for j in range(9):
                M[i, j] = (Rn[i, 0] * d) * P[k, 6, j] + (Rn[i, 1] * d) * P[k, 7, j] \
                    + (Rn[i, 2] * d) * P[k, 8, j]
        for i in range(3):
            for j in range(3):
                t2 = M[i, 6] * (Rn[j, 0] * d) + M[i, 7] * (Rn[j, 1] * d) + M[i, 8] * (Rn[j, 2] * d)
                E[i, j] = t2
        for i in range(3):
            for j in range(3):
                M[i, j] -= 0.5 * E[i, j]
        for i in range(3):
            for j in range(9):
                P[k, i, j] -= M[i, j]
        for i in range(9):
            for j in range(3):
                P[k, i, j] -= M[j, i]
        for i in range(3):
            P[k, i, i] += q_g * d * d
            P[k, 3 + i, 3 + i] += q_ba * d
            P[k, 6 + i, 6 + i] += q_bg * d
        # -- gravity observation
        a0, a1, a2 = acc[k, 0], acc[k, 1], acc[k, 2]
        gate = 1.0 if abs(np.sqrt(a0 * a0 + a1 * a1 + a2 * a2) - g) < eps_acc else 0.0
        e0, e1, e2 = a0 - b_acc[k, 0], a1 - b_acc[k, 1], a2 - b_acc[k, 2]
        for i in range(3):
            v[i] = Rn[i, 0] * e0 + Rn[i, 1] * e1 + Rn[i, 2] * e2
        # H = [skew(-v), -R]
        H[0, 0], H[0, 1], H[0, 2] = 0.0, v[2], -v[1]
        H[1, 0], H[1, 1], H[1, 2] = -v[2], 0.0, v[0]
        H[2, 0], H[2, 1], H[2, 2] = v[1], -v[0], 0.0
        for i in range(3):
            for j in range(3):
                H[i, 3 + j] = -Rn[i, j]
        for i in range(3):
            for j in range(9):
                acc_ = 0.0
                for m in range(6):
                    acc_ += H[i, m] * P[k, m, j]
                HP[i, j] = acc_
        for i in range(3):
            for j in range(3):
                acc_ = 0.0
                for m in range(6):
                    acc_ += HP[i, m] * H[j, m]
                S[i, j] = acc_
            S[i, i] += var_acc
        r[0], r[1], r[2] = -v[0], -v[1], g - v[2]
        for i in range(3):
            for j in range(3):
                adj[i, j] = S[(j + 1) % 3, (i + 1) % 3] * S[(j + 2) % 3, (i + 2) % 3] \
                    - S[(j + 1) % 3, (i + 2) % 3] * S[(j + 2) % 3, (i + 1) % 3]
        det = S[0, 0] * adj[0, 0] + S[0, 1] * adj[1, 0] + S[0, 2] * adj[2, 0]
        if chi2 > 0:
            d2 = 0.0
            for i in range(3):
                d2 += r[i] * (adj[i, 0] * r[0] + adj[i, 1] * r[1] + adj[i, 2] * r[2])
            d2 /= det
            gate = gate * np.sqrt(min(1.0, chi2 / max(d2, 1e-300)))
        wd = gate / det
        for i in range(3):
            for j in range(9):
                Kt[i, j] = (adj[i, 0] * wd) * HP[0, j] + (adj[i, 1] * wd) * HP[1, j] \
                    + (adj[i, 2] * wd) * HP[2, j]
        for j in range(9):
            dx[j] = r[0] * Kt[0, j] + r[1] * Kt[1, j] + r[2] * Kt[2, j]
        # small-angle quaternion retraction
        x0, x1, x2 = 0.5 * dx[0], 0.5 * dx[1], 0.5 * dx[2]
        _q2r(1.0, x0, x1, x2, 1.0 + 0.25 * (dx[0] * dx[0] + dx[1] * dx[1] + dx[2] * dx[2]), E)
        for i in range(3):
            for j in range(3):
                R_out[k, i, j] = E[i, 0] * Rn[0, j] + E[i, 1] * Rn[1, j] + E[i, 2] * Rn[2, j]
        for i in range(3):
            b_acc[k, i] += dx[3 + i]
            b_gyr[k, i] += dx[6 + i]
        # -- magnetic observation (yaw-only gain, Joseph form)
        um = False
        if has_mag:
            um = use_mag[k] and allowed[k]
            m0, m1, m2 = mag[k, 0], mag[k, 1], mag[k, 2]
            n0 = R_out[k, 0, 0] * m0 + R_out[k, 0, 1] * m1 + R_out[k, 0, 2] * m2
            n1 = R_out[k, 1, 0] * m0 + R_out[k, 1, 1] * m1 + R_out[k, 1, 2] * m2
            n2 = R_out[k, 2, 0] * m0 + R_out[k, 2, 1] * m1 + R_out[k, 2, 2] * m2
            nh2 = n0 * n0 + n1 * n1
            um = um and nh2 > 1e-6
            psi = np.arctan2(n1, n0)
            inv = 1.0 / max(nh2, 1e-6)
            h[0], h[1], h[2] = n0 * (-n2 * inv), n1 * (-n2 * inv), 1.0
            hp0 = HP[0, 0] * h[0] + HP[0, 1] * h[1] + HP[0, 2] * h[2]
            hp1 = HP[1, 0] * h[0] + HP[1, 1] * h[1] + HP[1, 2] * h[2]
            hp2 = HP[2, 0] * h[0] + HP[2, 1] * h[1] + HP[2, 2] * h[2]
            for i in range(9):
                c[i] = (P[k, i, 0] * h[0] + P[k, i, 1] * h[1] + P[k, i, 2] * h[2]) \
                    - (hp0 * Kt[0, i] + hp1 * Kt[1, i] + hp2 * Kt[2, i])
            s_ = c[0] * h[0] + c[1] * h[1] + c[2] * h[2] + var_mag * inv
            f = (1.0 if um else 0.0) / s_
            for i in range(9):
                Km[i] = c[i] * (_YAW_MASK_T[i] * f)
                u[i] = c[i] - (0.5 * s_) * Km[i]
            ang = -psi * Km[2]
            cz, sz = np.cos(ang), np.sin(ang)
            for j in range(3):
                r0, r1 = R_out[k, 0, j], R_out[k, 1, j]
                R_out[k, 0, j] = cz * r0 - sz * r1
                R_out[k, 1, j] = sz * r0 + cz * r1
            for i in range(3):
                b_gyr[k, i] -= Km[6 + i] * psi
            for i in range(9):
                for j in range(9):
                    P[k, i, j] -= (Kt[0, i] * HP[0, j] + Kt[1, i] * HP[1, j] + Kt[2, i] * HP[2, j]
                                   + Km[i] * u[j]) + u[i] * Km[j]
        else:
            for i in range(9):
                for j in range(9):
                    P[k, i, j] -= Kt[0, i] * HP[0, j] + Kt[1, i] * HP[1, j] + Kt[2, i] * HP[2, j]
        mag_used[k] = um


def _q2r_source(w, x, y, z, norm2, out):
    """out = R(q) for q = (w, x, y, z) of squared norm ``norm2`` (divides by it)."""
    out[0, 0] = (w * w + x * x - y * y - z * z) / norm2
    out[0, 1] = 2.0 * (x * y - w * z) / norm2
    out[0, 2] = 2.0 * (x * z + w * y) / norm2
    out[1, 0] = 2.0 * (x * y + w * z) / norm2
    out[1, 1] = (w * w - x * x + y * y - z * z) / norm2
    out[1, 2] = 2.0 * (y * z - w * x) / norm2
    out[2, 0] = 2.0 * (x * z - w * y) / norm2
    out[2, 1] = 2.0 * (y * z + w * x) / norm2
    out[2, 2] = (w * w - x * x - y * y + z * z) / norm2


def _loop_source(R0, b_acc, b_gyr, P, A, G, Mg, has_mag, t, gate, use_gate, out_R, out_ba,
                 out_bg, out_mu, frames, g, eps_acc, var_acc, var_mag, chi2, q_g, q_ba, q_bg):
    """Frames 1..T-1 of :func:`eskf_batch` in compiled code: exactly the Python loop's sequence
    (the same kernel per frame, the same symmetrisation every 64 frames), for clean inputs."""
    T, N = A.shape[0], A.shape[1]
    dts = np.empty(N)
    allowed = np.ones(N, np.bool_)
    use_mag = np.ones(N, np.bool_)
    used = np.empty(N, np.bool_)
    for k in range(1, T):
        dts[:] = t[k] - t[k - 1]
        if use_gate:
            allowed[:] = gate[k]
        R_in = out_R[k - 1] if k > 1 else R0
        mk = Mg[k] if has_mag else Mg[0]
        _kernel_jit(R_in, out_R[k], b_acc, b_gyr, P, A[k], G[k], mk, has_mag, dts, allowed,
                    use_mag, used, g, eps_acc, var_acc, var_mag, chi2, q_g, q_ba, q_bg)
        for i in range(N):
            out_mu[k, i] = used[i] if has_mag else False
        frames += 1
        if frames % 64 == 0:
            _symmetrise(P)
        out_ba[k] = b_acc
        out_bg[k] = b_gyr
    return frames


def _symmetrise_source(P):
    """P <- (P + P^T) / 2 for (N, 9, 9), as the numpy step does it."""
    for n in range(P.shape[0]):
        for i in range(9):
            for j in range(i + 1, 9):
                v = (P[n, i, j] + P[n, j, i]) * 0.5
                P[n, i, j] = v
                P[n, j, i] = v


def _build_kernel():
    """Compile the kernels with numba if it is installed (cached on disk); None otherwise."""
    try:
        import numba
    except ImportError:
        return None
    global _q2r, _kernel_jit, _LOOP, _symmetrise
    _q2r = numba.njit(cache=True, inline="always")(_q2r_source)
    _symmetrise = numba.njit(cache=True)(_symmetrise_source)
    _kernel_jit = numba.njit(cache=True)(_kernel_source)
    _LOOP = numba.njit(cache=True)(_loop_source)
    return _kernel_jit


_q2r = _q2r_source
_kernel_jit = _kernel_source
_symmetrise = _symmetrise_source
_LOOP: Callable | None = None
_KERNEL: Callable | None = None
_KERNEL_TRIED = False


def _get_kernel() -> Callable | None:
    """The compiled kernel, built on first use (importing numba costs ~0.3 s)."""
    global _KERNEL, _KERNEL_TRIED
    if not _KERNEL_TRIED:
        _KERNEL_TRIED = True
        _KERNEL = _build_kernel()
    return _KERNEL


def kernel_available() -> bool:
    """True when the compiled (numba) step is in use."""
    return _use_kernel() and _get_kernel() is not None


def _use_kernel() -> bool:
    """``MAGSHIELD_ESKF_NUMPY=1`` forces the numpy step (tests compare the two)."""
    return os.environ.get("MAGSHIELD_ESKF_NUMPY", "") in ("", "0")


def _core_kernel_call(kernel: Callable, st: ESKFState, params: ESKFParams, acc_S: np.ndarray,
                      gyr_S: np.ndarray, mag_S: np.ndarray | None, dt: float,
                      dt_n: np.ndarray | None, mag_allowed: np.ndarray | None, use_mag: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
    n = acc_S.shape[0]
    R_out = np.empty((n, 3, 3))
    used = np.empty(n, bool)
    dts = np.full(n, float(dt)) if dt_n is None else np.ascontiguousarray(dt_n, dtype=float)
    has_mag = mag_S is not None
    mag = np.ascontiguousarray(mag_S) if has_mag else np.zeros((n, 3))
    allowed = np.ones(n, bool) if mag_allowed is None else np.ascontiguousarray(mag_allowed)
    kernel(np.ascontiguousarray(st.R_GS), R_out, st.b_acc, st.b_gyr, st.P,
            np.ascontiguousarray(acc_S), np.ascontiguousarray(gyr_S), mag, has_mag, dts, allowed,
            np.ascontiguousarray(use_mag), used, params.gravity, params.eps_acc,
            params.acc_noise**2, params.mag_noise**2, params.acc_robust_chi2,
            params.gyr_noise**2, params.acc_bias_walk**2, params.gyr_bias_walk**2)
    return R_out, used if has_mag else np.zeros(n, bool)


class ESKF:
    """Streaming ESKF over IMUs with leading shape ``batch_shape`` (default one body: (6,)).

    ``step(acc_S, gyr_S, mag_S, t)`` per frame, arrays (*batch_shape, 3); returns R_GS
    (*batch_shape, 3, 3). ``R_GS0`` (*batch_shape, 3, 3) starts from given orientations
    instead of the first samples (TRIAD).
    """

    def __init__(self, params: ESKFParams | Mapping[str, Any] | None = None,
                 batch_shape: tuple[int, ...] = (6,), R_GS0: np.ndarray | None = None) -> None:
        self.params = params if isinstance(params, ESKFParams) else ESKFParams.from_dict(params)
        self.batch_shape = tuple(batch_shape)
        self.n = int(np.prod(self.batch_shape))
        self.state = ESKFState.empty(self.n)
        self.last_valid = np.zeros(self.n, bool)
        self.last_mag_used = np.zeros(self.n, bool)
        if R_GS0 is not None:
            R0 = np.asarray(R_GS0, float)
            if R0.shape != (*self.batch_shape, 3, 3):
                raise ESKFInputError(
                    f"R_GS0 has shape {R0.shape}, expected {(*self.batch_shape, 3, 3)}")
            _init_where(self.state, self.params, np.arange(self.n), R0.reshape(self.n, 3, 3))

    def _flat(self, name: str, x: np.ndarray | None, optional: bool = False) -> np.ndarray | None:
        if x is None:
            if optional:
                return None
            raise ESKFInputError(f"{name} is required")
        x = np.asarray(x, dtype=float)
        if x.shape != (*self.batch_shape, 3):
            raise ESKFInputError(f"{name} has shape {x.shape}, expected {(*self.batch_shape, 3)}")
        return x.reshape(self.n, 3)

    def step(self, acc_S: np.ndarray, gyr_S: np.ndarray, mag_S: np.ndarray | None,
             t: float | None = None, *, dt: float | None = None,
             mag_allowed: np.ndarray | None = None) -> np.ndarray:
        """One frame. t: timestamp, s (strictly increasing), or dt: s since the last frame.

        mag_allowed: (*batch_shape,) bool, the detector's flags (None: allowed everywhere).
        Returns R_GS (*batch_shape, 3, 3); ``last_valid`` / ``last_mag_used`` hold the flags.
        """
        a = self._flat("acc_S", acc_S)
        g = self._flat("gyr_S", gyr_S)
        m = self._flat("mag_S", mag_S, optional=True)
        st = self.state
        if dt is None:
            if t is None:
                raise ESKFInputError("step needs t (timestamp) or dt")
            t = float(t)
            if not math.isfinite(t):
                raise ESKFInputError(f"timestamp t = {t} is not finite")
            if st.t_last is None:
                dt = 0.0
            else:
                dt = t - st.t_last
                if dt <= 0:
                    raise ESKFInputError(
                        f"timestamp t = {t!r} is not after the previous one ({st.t_last!r}): "
                        "timestamps must increase strictly")
            st.t_last = t
        elif not (np.isfinite(dt) and dt >= 0):
            raise ESKFInputError(f"dt = {dt!r} must be finite and >= 0")
        if mag_allowed is not None:
            mag_allowed = np.asarray(mag_allowed, bool)
            if mag_allowed.shape != self.batch_shape:
                raise ESKFInputError(
                    f"mag_allowed has shape {mag_allowed.shape}, expected {self.batch_shape}")
            mag_allowed = mag_allowed.reshape(self.n)
        self.last_valid, self.last_mag_used = eskf_step(st, self.params, a, g, m, dt, mag_allowed)
        return st.R_GS.reshape(*self.batch_shape, 3, 3)

    @property
    def R_GS(self) -> np.ndarray:
        return self.state.R_GS.reshape(*self.batch_shape, 3, 3)

    @property
    def b_acc(self) -> np.ndarray:
        return self.state.b_acc.reshape(*self.batch_shape, 3)

    @property
    def b_gyr(self) -> np.ndarray:
        return self.state.b_gyr.reshape(*self.batch_shape, 3)


def check_stream(acc_S: np.ndarray, gyr_S: np.ndarray, mag_S: np.ndarray | None,
                 t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]:
    """Validate batch inputs: acc/gyr/mag (..., T, M, 3), t (T,). Errors name the array."""
    acc_S = np.asarray(acc_S, float)
    gyr_S = np.asarray(gyr_S, float)
    if acc_S.ndim < 3 or acc_S.shape[-1] != 3:
        raise ESKFInputError(f"acc_S has shape {acc_S.shape}, expected (..., T, M, 3)")
    if gyr_S.shape != acc_S.shape:
        raise ESKFInputError(f"gyr_S has shape {gyr_S.shape}, expected {acc_S.shape} like acc_S")
    if mag_S is not None:
        mag_S = np.asarray(mag_S, float)
        if mag_S.shape != acc_S.shape:
            raise ESKFInputError(
                f"mag_S has shape {mag_S.shape}, expected {acc_S.shape} like acc_S")
    t = np.asarray(t, float)
    T = acc_S.shape[-3]
    if t.shape != (T,):
        raise ESKFInputError(f"t has shape {t.shape}, expected ({T},) to match acc_S")
    if not np.all(np.isfinite(t)):
        bad = np.flatnonzero(~np.isfinite(t))[:5]
        raise ESKFInputError(f"t has non-finite values at index {bad.tolist()}")
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise ESKFInputError(
            f"t is not strictly increasing: t[{i}] = {t[i]!r} after t[{i - 1}] = {t[i - 1]!r} "
            f"({bad.size} such step(s)); timestamps must increase strictly")
    return acc_S, gyr_S, mag_S, t


def eskf_batch(acc_S: np.ndarray, gyr_S: np.ndarray, mag_S: np.ndarray | None, t: np.ndarray, *,
               params: ESKFParams | Mapping[str, Any] | None = None,
               R_GS0: np.ndarray | None = None,
               mag_allowed: np.ndarray | Callable[[int, ESKF], np.ndarray] | None = None,
               ) -> dict[str, np.ndarray]:
    """Run the filter over whole streams, all IMUs and recordings at once per time step.

    acc_S: (..., T, M, 3) specific force in S, m/s^2 (M IMUs, usually 6; leading dims = batch of
    recordings sharing the time grid); gyr_S: same shape, rad/s; mag_S: same shape, normalised
    field, or None; t: (T,) s, strictly increasing.
    R_GS0: (..., M, 3, 3) initial orientations, or None (TRIAD from the first valid samples).
    mag_allowed: (..., T, M) bool detector flags, None (allowed everywhere), or a callable
    ``f(frame_index, eskf) -> (..., M) bool`` called before each frame (pose-aware detectors).
    Returns dict of arrays, time axis at -3/-2 like the inputs: ``R_GS`` (..., T, M, 3, 3),
    ``b_acc``/``b_gyr`` (..., T, M, 3), ``mag_used``/``valid`` (..., T, M) bool.
    """
    acc_S, gyr_S, mag_S, t = check_stream(acc_S, gyr_S, mag_S, t)
    lead, T, M = acc_S.shape[:-3], acc_S.shape[-3], acc_S.shape[-2]
    bshape = (*lead, M)
    filt = ESKF(params, bshape, R_GS0)
    N = filt.n

    def time_major(x: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(np.moveaxis(x, -3, 0)).reshape(T, N, 3)

    A, G = time_major(acc_S), time_major(gyr_S)
    Mg = None if mag_S is None else time_major(mag_S)
    gate = None
    if mag_allowed is not None and not callable(mag_allowed):
        gate = np.asarray(mag_allowed, bool)
        if gate.shape != (*lead, T, M):
            raise ESKFInputError(f"mag_allowed has shape {gate.shape}, expected {(*lead, T, M)}")
        gate = np.ascontiguousarray(np.moveaxis(gate, -2, 0)).reshape(T, *bshape)
    out_R = np.empty((T, N, 3, 3))
    out_ba = np.empty((T, N, 3))
    out_bg = np.empty((T, N, 3))
    out_mu = np.empty((T, N), bool)
    out_v = np.empty((T, N), bool)
    # With the compiled kernel, clean inputs and precomputed flags, frames 1.. run in one
    # compiled loop: the same kernel and sequence as the Python loop below, without its overhead.
    fast = (not callable(mag_allowed) and T > 1 and _use_kernel() and _get_kernel() is not None
            and _LOOP is not None and bool(np.isfinite(A[1:]).all() and np.isfinite(G[1:]).all()
                                           and (Mg is None or np.isfinite(Mg[1:]).all())))

    def python_frames(frames: range) -> None:
        for k in frames:
            allowed = gate[k] if gate is not None else (
                mag_allowed(k, filt) if mag_allowed is not None else None)
            out_R[k] = filt.step(A[k].reshape(*bshape, 3), G[k].reshape(*bshape, 3),
                                 None if Mg is None else Mg[k].reshape(*bshape, 3), float(t[k]),
                                 mag_allowed=allowed).reshape(N, 3, 3)
            st = filt.state
            out_ba[k] = st.b_acc
            out_bg[k] = st.b_gyr
            out_mu[k] = filt.last_mag_used
            out_v[k] = filt.last_valid

    python_frames(range(1 if fast else T))

    if fast and filt.state.all_initialised:
        st, p = filt.state, filt.params
        st.frames = _LOOP(
            np.ascontiguousarray(st.R_GS), st.b_acc, st.b_gyr, st.P, A, G,
            Mg if Mg is not None else np.zeros((1, N, 3)), Mg is not None, t,
            gate.reshape(T, N) if gate is not None else np.ones((1, N), bool), gate is not None,
            out_R, out_ba, out_bg, out_mu, st.frames, p.gravity, p.eps_acc, p.acc_noise**2,
            p.mag_noise**2, p.acc_robust_chi2, p.gyr_noise**2, p.acc_bias_walk**2,
            p.gyr_bias_walk**2)
        out_v[1:] = True
        st.R_GS = out_R[-1].copy()
        st.t_last = float(t[-1])
        filt.last_valid, filt.last_mag_used = out_v[-1].copy(), out_mu[-1].copy()
    elif fast:  # not every IMU initialised on frame 0: the per-frame loop handles it
        python_frames(range(1, T))

    def back(x: np.ndarray, tail: tuple[int, ...]) -> np.ndarray:
        return np.moveaxis(x.reshape(T, *bshape, *tail), 0, len(lead))

    return {"R_GS": back(out_R, (3, 3)), "b_acc": back(out_ba, (3,)), "b_gyr": back(out_bg, (3,)),
            "mag_used": back(out_mu, ()), "valid": back(out_v, ())}
