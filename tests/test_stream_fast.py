"""The compiled streaming path against its references: the LSTM step against NumpyLSTM, the
corrector kernels against features.py / weight.py / the pipeline's readings, and
MagShieldStream.step (fast path) against step_general frame for frame, NaN frames included."""

from __future__ import annotations

import numpy as np
import pytest

from magshield.constants import GRAVITY_W, NUM_IMUS
from magshield.rotations import exp_so3

pytest.importorskip("numba")
torch = pytest.importorskip("torch")


def _net(hidden: int = 32, seed: int = 0, feature_set: int = 1):
    from magshield.method.corrector.model import CorrectorConfig, YawCorrectorNet

    torch.manual_seed(seed)
    # feature set 1 (63 features) or 2 (68): the compiled kernels compute both (set 2 on
    # frames where every heading is trusted)
    cfg = CorrectorConfig(hidden=hidden, feature_set=feature_set)
    net = YawCorrectorNet(cfg)
    rng = np.random.default_rng(seed)
    F = cfg.num_features
    net.set_normalisation(rng.normal(size=F) * 0.1, rng.uniform(0.5, 2.0, size=F))
    return net.eval()


def test_compiled_lstm_equals_the_numpy_reference_and_torch():
    from magshield.method.lstm_kernel import FastLSTM, available
    from magshield.method.lstm_numpy import NumpyLSTM

    assert available()
    net = _net(hidden=48, seed=3)
    ref = NumpyLSTM.from_module(net, 48, 2)
    fast = FastLSTM.from_module(net, 48, 2)
    rng = np.random.default_rng(0)
    x = np.cumsum(rng.normal(size=(120, 63)) * 0.2, axis=0).astype(np.float32)
    a = np.stack([ref.step(f) for f in x])
    b = np.stack([fast.step(f) for f in x])
    assert np.abs(a).max() > 0.05  # the outputs move, so the comparison means something
    np.testing.assert_allclose(b, a, atol=2e-6)
    with torch.inference_mode():
        c, _ = net(torch.from_numpy(x)[None])
    np.testing.assert_allclose(b, c[0].reshape(len(x), -1).numpy(), atol=2e-5)
    # The state is carried and reset: after reset the first output comes back.
    fast.reset()
    np.testing.assert_allclose(fast.step(x[0]), b[0], atol=1e-7)
    assert not np.allclose(fast.step(x[0]), b[0], atol=1e-4)  # second step: state moved on


def test_float16_weights_equal_their_numpy_reference_and_stay_near_float32():
    from magshield.method.lstm_kernel import FastLSTM, round_weights
    from magshield.method.lstm_numpy import NumpyLSTM

    net = _net(hidden=64, seed=4)
    ref = round_weights(NumpyLSTM.from_module(net, 64, 2), "float16")
    exact = NumpyLSTM.from_module(net, 64, 2)
    fast = FastLSTM.from_module(net, 64, 2, weights="float16")
    assert fast._W.dtype == np.uint16 and fast._W.nbytes * 2 == exact._layers[0][0].nbytes * 2
    rng = np.random.default_rng(2)
    x = np.cumsum(rng.normal(size=(100, 63)) * 0.2, axis=0).astype(np.float32)
    a = np.stack([ref.step(f) for f in x])
    b = np.stack([fast.step(f) for f in x])
    c = np.stack([exact.step(f) for f in x])
    np.testing.assert_allclose(b, a, atol=2e-6)
    gap = np.abs(b - c).max()
    assert 1e-6 < gap < 5e-3  # rounded weights: not the float32 numbers, but close
    with pytest.raises(ValueError, match="float16"):
        FastLSTM(exact, weights="int8")


def test_corrector_kernels_equal_the_numpy_functions():
    from magshield.method.corrector import kernels
    from magshield.method.corrector.features import corrector_features, corrector_inputs
    from magshield.method.corrector.weight import apply_yaw_correction
    from magshield.method.pipeline import _global_readings

    K = kernels.get()
    assert K is not None
    rng = np.random.default_rng(5)
    for _ in range(20):
        R_GS = exp_so3(rng.normal(size=(NUM_IMUS, 3)))
        R_SB = exp_so3(rng.normal(size=(NUM_IMUS, 3)) * 0.3)
        acc_S, gyr_S = rng.normal(size=(2, NUM_IMUS, 3)) * 5
        b_acc, b_gyr = rng.normal(size=(2, NUM_IMUS, 3)) * 0.1
        R_GB_ref, acc_ref, gyr_ref = _global_readings(R_GS, acc_S, gyr_S, b_acc, b_gyr, R_SB)
        R_GB, acc_G, gyr_G = np.empty((NUM_IMUS, 3, 3)), np.empty((NUM_IMUS, 3)), \
            np.empty((NUM_IMUS, 3))
        feat = np.zeros(63, np.float32)
        for bone in (True, False):
            ok = K.readings_features(R_GS, acc_S, gyr_S, b_acc, b_gyr, R_SB,
                                     np.array(GRAVITY_W), bone, R_GB, acc_G, gyr_G, feat)
            assert ok
            np.testing.assert_allclose(R_GB, R_GB_ref, atol=1e-14)
            np.testing.assert_allclose(acc_G, acc_ref, atol=1e-13)
            np.testing.assert_allclose(gyr_G, gyr_ref, atol=1e-13)
            want = corrector_features(R_GB_ref if bone else R_GS, acc_ref)
            np.testing.assert_allclose(feat, want, rtol=1e-6, atol=1e-6)
            feat2 = np.zeros(63, np.float32)
            assert K.features(R_GS, acc_ref, R_SB, bone, np.empty((NUM_IMUS, 3, 3)), feat2)
            np.testing.assert_allclose(feat2, want, rtol=1e-6, atol=1e-6)
            # Feature set 2 on an all-trusted frame: what features.py defines for it.
            assert kernels.supports(2, 68) and kernels.supports(1, 63)
            feat3 = np.full(68, 7.0, np.float32)  # the bits are written, not assumed
            assert K.features(R_GS, acc_ref, R_SB, bone, np.empty((NUM_IMUS, 3, 3)), feat3)
            for untrusted in (None, np.zeros(NUM_IMUS, bool)):
                want2 = corrector_inputs(R_GB_ref if bone else R_GS, acc_ref, untrusted, 2)
                assert want2.shape == (68,)
                np.testing.assert_allclose(feat3, want2, rtol=1e-6, atol=1e-6)
        cs = rng.normal(size=10).astype(np.float32)
        w = float(rng.uniform())
        delta = np.zeros(5)
        out = [np.empty((NUM_IMUS, 3, 3)), np.empty((NUM_IMUS, 3, 3)), np.empty((NUM_IMUS, 3)),
               np.empty((NUM_IMUS, 3))]
        K.correct(cs, True, w, delta, R_GS, acc_ref, gyr_ref, R_SB, *out)
        d_ref = np.arctan2(cs.reshape(5, 2)[:, 1], cs.reshape(5, 2)[:, 0]).astype(float)
        np.testing.assert_allclose(delta, d_ref, atol=1e-7)
        R_c, a_c, g_c, RB_c = apply_yaw_correction(R_GS[None], acc_ref[None], gyr_ref[None],
                                                   delta[None], np.array([w]),
                                                   R_GB=(R_GS @ R_SB)[None])
        np.testing.assert_allclose(out[0], R_c[0], atol=1e-14)
        np.testing.assert_allclose(out[1], RB_c[0], atol=1e-14)
        np.testing.assert_allclose(out[2], a_c[0], atol=1e-13)
        np.testing.assert_allclose(out[3], g_c[0], atol=1e-13)
        # Not usable: the previous delta is kept.
        K.correct(-cs, False, w, delta, R_GS, acc_ref, gyr_ref, R_SB, *out)
        np.testing.assert_allclose(delta, d_ref, atol=1e-7)
    # A non-finite input is reported.
    acc_S[2, 1] = np.nan
    assert not K.readings_features(R_GS, acc_S, gyr_S, b_acc, b_gyr, R_SB,
                                   np.array(GRAVITY_W), True, R_GB, acc_G, gyr_G, feat)


@pytest.fixture(scope="module")
def rec():
    from magshield.sim.clips import make_clip
    from magshield.sim.simulate import simulate

    # the car cabin disturbs most of the time: the detector flags and the weight moves
    return simulate(make_clip("walk_turns", duration_s=4.0), scene="car_cabin",
                    sensor="consumer", seed=0, grow_room=True)


@pytest.mark.parametrize(("k", "feature_set", "force"), [(3, 2, None), (1, 1, None),
                                                        (3, 2, 1.0)])
def test_fast_stream_equals_the_general_path_frame_for_frame(rec, tmp_path, k, feature_set,
                                                            force):
    from magshield.method.corrector.inference import CorrectorParams
    from magshield.method.corrector.model import save_checkpoint
    from magshield.method.detector import DetectorParams
    from magshield.method.params import MagShieldParams
    from magshield.method.pipeline import calibration_of
    from magshield.method.stream import MagShieldStream

    weights = str(save_checkpoint(tmp_path / "c.pt", _net(hidden=32, seed=1,
                                                          feature_set=feature_set)))
    params = MagShieldParams(corrector=CorrectorParams(weights=weights, schedule="official",
                                                       force_weight=force),
                             detector=DetectorParams(k=k))
    R_SB, p_B = calibration_of(rec)
    fast = MagShieldStream(params, calib_R_SB=R_SB, calib_p_B=p_B)
    ref = MagShieldStream(params, calib_R_SB=R_SB, calib_p_B=p_B)
    assert fast._fast is not None
    took = []  # frames the fast path took (the rest went to the general path)
    inner = fast._fast.step

    def counted(*args):
        out = inner(*args)
        took.append(out is not None)
        return out

    fast._fast.step = counted
    acc, gyr, mag = rec.acc_S.copy(), rec.gyr_S.copy(), rec.mag_S.copy()
    acc[100:104, 2] = np.nan  # skipped samples: the general path takes these frames
    mag[150:160, 4] = 0.0  # a missing magnetometer (finite): the fast path's own rule
    flagged = 0
    for j in range(rec.num_frames):
        a = fast.step(acc[j], gyr[j], mag[j], rec.t[j])
        b = ref.step_general(acc[j], gyr[j], mag[j], rec.t[j])
        for name in ("mag_used", "detector_flag", "valid"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
        assert a.disturbed == b.disturbed and a.weight == pytest.approx(b.weight, abs=1e-12)
        for name in ("R_GS", "R_GB", "acc_G", "gyr_G", "delta"):
            np.testing.assert_allclose(getattr(a, name), getattr(b, name), atol=1e-9,
                                       err_msg=f"{name} at frame {j}")
        flagged += a.disturbed
    assert 0 < flagged < rec.num_frames and a.weight > 0
    assert force is None or a.weight == force
    assert rec.num_frames - 10 < sum(took) < rec.num_frames  # NaN frames and frame 0 not
    assert not fast.step(acc[101], gyr[101], mag[101], rec.t[-1] + 0.01).valid[:5].any()
    from magshield.method.eskf import ESKFInputError

    with pytest.raises(ESKFInputError, match="increase strictly"):
        fast.step(acc[0], gyr[0], mag[0], rec.t[0])  # a bad timestamp still raises


def test_the_kernels_float32_exp_is_within_a_few_ulp():
    from magshield.method.lstm_kernel import _get

    x = np.concatenate([np.linspace(-87, 88, 20001), np.linspace(-1e-3, 1e-3, 101),
                        [0.0, -100.0, 100.0]]).astype(np.float32)
    out = np.empty_like(x)
    _get().exp32(x, out)
    want = np.exp(np.clip(x.astype(float), -87, 88))
    assert np.isfinite(out).all()
    np.testing.assert_allclose(out, want, rtol=3e-7)


def test_fast_stream_with_a_dead_magnetometer_takes_the_general_path(rec, tmp_path):
    """An IMU with no magnetometer sample yet has an untrusted heading: the compiled path (which
    does not know about it) leaves those frames to the general path, with the same numbers."""
    from magshield.method.corrector.inference import CorrectorParams
    from magshield.method.corrector.model import save_checkpoint
    from magshield.method.params import MagShieldParams
    from magshield.method.pipeline import calibration_of
    from magshield.method.stream import MagShieldStream

    weights = str(save_checkpoint(tmp_path / "c.pt", _net(hidden=32, seed=2)))
    params = MagShieldParams(corrector=CorrectorParams(weights=weights))
    R_SB, p_B = calibration_of(rec)
    fast = MagShieldStream(params, calib_R_SB=R_SB, calib_p_B=p_B)
    ref = MagShieldStream(params, calib_R_SB=R_SB, calib_p_B=p_B)
    assert fast._fast is not None
    mag = rec.mag_S.copy()
    mag[:, 1] = 0.0  # rarm's magnetometer is dead
    for j in range(0, rec.num_frames, 2):
        a = fast.step(rec.acc_S[j], rec.gyr_S[j], mag[j], rec.t[j])
        b = ref.step_general(rec.acc_S[j], rec.gyr_S[j], mag[j], rec.t[j])
        assert a.weight == b.weight and a.disturbed == b.disturbed
        np.testing.assert_array_equal(a.delta[1], 0.0)  # rarm is leaf 1: never corrected
        np.testing.assert_allclose(a.R_GS, b.R_GS, atol=1e-9)
    assert not fast.fusion.heading_known[1] and fast.fusion.heading_known[[0, 2, 3, 4, 5]].all()


def test_without_the_compiled_kernels_the_numpy_path_gives_the_same_numbers(rec, tmp_path,
                                                                          monkeypatch):
    """MAGSHIELD_NUMPY=1 (as without numba): NumpyLSTM and numpy features through the Python
    layers, no fast path; the same numbers as the compiled path to float32 round-off."""
    from magshield.method.corrector.inference import CorrectorParams
    from magshield.method.corrector.model import save_checkpoint
    from magshield.method.lstm_numpy import NumpyLSTM
    from magshield.method.params import MagShieldParams
    from magshield.method.pipeline import calibration_of
    from magshield.method.stream import MagShieldStream

    weights = str(save_checkpoint(tmp_path / "c.pt", _net(hidden=32, seed=5, feature_set=2)))
    params = MagShieldParams(corrector=CorrectorParams(weights=weights))
    R_SB, p_B = calibration_of(rec)
    fast = MagShieldStream(params, calib_R_SB=R_SB, calib_p_B=p_B)
    monkeypatch.setenv("MAGSHIELD_NUMPY", "1")
    slow = MagShieldStream(params, calib_R_SB=R_SB, calib_p_B=p_B)
    monkeypatch.delenv("MAGSHIELD_NUMPY")
    assert slow._fast is None and slow._correct._K is None
    assert type(slow._correct.stream._lstm) is NumpyLSTM and fast._fast is not None
    moved = 0.0
    for j in range(rec.num_frames):
        a = fast.step(rec.acc_S[j], rec.gyr_S[j], rec.mag_S[j], rec.t[j])
        b = slow.step(rec.acc_S[j], rec.gyr_S[j], rec.mag_S[j], rec.t[j])
        np.testing.assert_array_equal(a.detector_flag, b.detector_flag)
        assert a.weight == pytest.approx(b.weight, abs=1e-12)
        np.testing.assert_allclose(a.delta, b.delta, atol=1e-5)
        np.testing.assert_allclose(a.R_GS, b.R_GS, atol=1e-5)
        moved = max(moved, float(np.abs(a.delta).max()) * a.weight)
    assert moved > 1e-3  # the correction acted, so the comparison covers it
