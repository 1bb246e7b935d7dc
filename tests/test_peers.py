"""Peers (VQF, Madgwick) through the same interface: frames checked against the truth."""

import numpy as np
import pytest
from test_eskf import N_G, errors_deg, make_streams

from magshield import rotations as rot
from magshield.method.peers import madgwick_arrays, vqf_arrays


@pytest.mark.parametrize("fn", [vqf_arrays, madgwick_arrays], ids=["vqf", "madgwick"])
def test_static_tilted_gravity_points_down_in_G(fn):
    T = 400
    R = rot.exp_so3(np.array([[0.4, -0.3, 2.0], [-0.2, 0.1, -1.0]]))  # 2 IMUs, any heading
    rng = np.random.default_rng(0)
    acc = np.tile(np.swapaxes(R, -1, -2) @ [0, 0, 9.81], (T, 1, 1)) + rng.normal(0, 0.02, (T, 2, 3))
    mag = np.tile(np.swapaxes(R, -1, -2) @ N_G, (T, 1, 1)) + rng.normal(0, 0.003, (T, 2, 3))
    gyr = rng.normal(0, 0.002, (T, 2, 3))  # Madgwick skips samples with an exactly zero gyro
    out = fn(acc, gyr, mag, np.arange(T) * 0.01)
    R_GS = out["R_GS"]
    up_G = np.einsum("tnij,tnj->tni", R_GS, acc)
    np.testing.assert_allclose(up_G[-50:].mean(0), np.tile([0, 0, 9.81], (2, 1)), atol=0.15)
    e = errors_deg(R_GS[-50:], R)
    assert e["inclination"].max() < 1.0
    assert e["heading"].max() < 2.0  # G's x is the horizontal field, as ours


@pytest.mark.parametrize("fn", [vqf_arrays, madgwick_arrays], ids=["vqf", "madgwick"])
def test_peers_track_rotation_in_a_clean_field(fn):
    t, acc, gyr, mag, R = make_streams(T=1000, M=2, rate_std=0.6, seed=3)
    out = fn(acc, gyr, mag, t)
    e = errors_deg(out["R_GS"][200:], R[200:])
    assert e["total"].max() < 4.0, e["total"].max()
    assert out["valid"].all()


def test_vqf_flags_a_disturbed_field_and_nan_is_flagged():
    # VQF accepts a new field only after ~25 s of consistent, moving data (magNewFirstTime...).
    t, acc, gyr, mag, R = make_streams(T=5000, M=1, rate_std=0.5, seed=4)
    mag = mag.copy()
    mag[4000:4800] *= 2.0  # a strong disturbance
    acc[100] = np.nan
    out = vqf_arrays(acc, gyr, mag, t)
    assert not out["valid"][100, 0] and out["valid"][101:].all()
    assert out["mag_used"][3500:4000].mean() > 0.9  # field accepted before
    assert out["mag_used"][4100:4800].mean() < 0.1  # rejected in the disturbance
    assert np.all(np.isfinite(out["R_GS"]))
