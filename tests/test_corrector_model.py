"""Corrector network: training lowers the loss, streaming equals batch, checkpoints are checked."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from magshield.method.corrector.inference import (
    CorrectorParams,
    StreamingCorrector,
    YawCorrector,
    correct_readings,
)
from magshield.method.corrector.model import (
    CHECKPOINT_SCHEMA,
    CheckpointError,
    CorrectorConfig,
    YawCorrectorNet,
    load_checkpoint,
    save_checkpoint,
)
from magshield.method.corrector.train import SequenceSet, TrainConfig, split_by_clip, train
from magshield.readings import Readings
from magshield.rotations import exp_so3

SMALL = CorrectorConfig(hidden=32)


def _toy_set(rng: np.random.Generator, n_seq: int = 12, T: int = 120) -> SequenceSet:
    """Smooth random features; label i = angle of feature pair (3 + 3i, 4 + 3i): learnable."""
    t = np.arange(T)[:, None]
    feats, labels, meta = [], [], []
    for s in range(n_seq):
        freq = rng.uniform(0.01, 0.05, size=63)
        phase = rng.uniform(0, 2 * np.pi, size=63)
        f = np.sin(2 * np.pi * freq * t + phase).astype(np.float32)
        idx = 3 + 3 * np.arange(5)
        labels.append(np.arctan2(f[:, idx + 1], f[:, idx]).astype(np.float32))
        feats.append(f)
        meta.append({"clip_key": f"clip{s // 2}"})
    off = np.arange(n_seq + 1) * T
    return SequenceSet(np.concatenate(feats), np.concatenate(labels),
                       np.ones((n_seq * T, 6), bool), off, meta)


def test_training_a_few_steps_lowers_the_loss(tmp_path):
    data = _toy_set(np.random.default_rng(0))
    cfg = TrainConfig(steps=60, seq_len=40, batch_size=32, lr=3e-3, eval_every=30,
                      val_fraction=0.2, val_window=100, bf16=False, threads=1)
    metrics = train(data, tmp_path / "c.pt", cfg, SMALL, log=lambda s: None)
    assert metrics["final_train_loss"] < 0.7 * metrics["first_loss"]
    assert metrics["val"]["mean_abs_residual_deg"] < metrics["val"]["mean_abs_delta_deg"]
    # Validation motion is never trained on.
    tr, va = split_by_clip(data, 0.2, 0)
    keys = lambda idx: {data.meta[i]["clip_key"] for i in idx}
    assert keys(tr).isdisjoint(keys(va)) and len(va) > 0
    corr = YawCorrector.load(tmp_path / "c.pt")
    assert corr.metrics["steps"] == 60
    assert corr.config.hidden == 32


def _random_net(seed: int = 0) -> YawCorrectorNet:
    torch.manual_seed(seed)
    net = YawCorrectorNet(CorrectorConfig())
    rng = np.random.default_rng(seed)
    net.set_normalisation(rng.normal(size=63) * 0.1, rng.uniform(0.5, 2.0, size=63))
    return net.eval()


def test_streaming_equals_batch_and_bf16_is_close():
    corr = YawCorrector(_random_net())
    rng = np.random.default_rng(1)
    x = np.cumsum(rng.normal(size=(150, 63)) * 0.1, axis=0).astype(np.float32)
    batch = corr.predict(x)
    stream = corr.stream()
    streamed = np.stack([stream.step(f) for f in x])
    np.testing.assert_allclose(streamed, batch, atol=2e-4)
    # Batch of sequences equals each alone; bfloat16 autocast stays close.
    xb = np.stack([x, x[::-1].copy()])
    both = corr.predict(xb)
    np.testing.assert_allclose(both[0], batch, atol=1e-5)
    np.testing.assert_allclose(both[1], corr.predict(x[::-1].copy()), atol=1e-5)
    d = np.angle(np.exp(1j * (corr.predict(x, precision="bfloat16") - batch)))
    assert np.abs(d).max() < 0.05
    stream.reset()
    np.testing.assert_allclose(stream.step(x[0]), batch[0], atol=2e-4)
    with pytest.raises(ValueError, match="features"):
        corr.predict(np.zeros((10, 62)))


def _readings(rng, T):
    R = exp_so3(rng.normal(size=(T, 6, 3)) * 0.3)
    mag_used = np.ones((T, 6), bool)
    mag_used[T // 3 : T // 2, 1] = False
    return Readings(t=np.arange(T) / 100.0, R_GS=R, acc_G=rng.normal(size=(T, 6, 3)),
                    gyr_G=rng.normal(size=(T, 6, 3)), mag_used=mag_used, method="detector")


def test_correct_readings_batch_equals_streaming_corrector():
    corr = YawCorrector(_random_net(2))
    rng = np.random.default_rng(3)
    rd = _readings(rng, 90)
    R_SB = exp_so3(rng.normal(size=(6, 3)) * 0.2)
    out = correct_readings(rd, corr, 100.0, R_SB=R_SB)
    out.validate()
    assert out.method == "magshield"
    w = out.extras["weight"]
    assert w[0] == 0 and w.max() == pytest.approx(min(1.0, 0.05 * (90 // 2 - 90 // 3)))
    sc = StreamingCorrector(corr, 100.0, R_SB=R_SB)
    for t in range(rd.num_frames):
        R, a, g, delta, wt = sc.step(rd.R_GS[t], rd.acc_G[t], rd.gyr_G[t],
                                     not rd.mag_used[t].all())
        assert wt == pytest.approx(w[t])
        np.testing.assert_allclose(delta, out.extras["delta"][t], atol=2e-4)
        np.testing.assert_allclose(R, out.R_GS[t], atol=1e-4)
        np.testing.assert_allclose(a, out.acc_G[t], atol=1e-3)
    np.testing.assert_allclose(out.extras["yaw_correction"], w[:, None] * out.extras["delta"])
    # Where the weight is zero nothing moved.
    zero = w == 0
    np.testing.assert_allclose(out.R_GS[zero], rd.R_GS[zero])
    with pytest.raises(ValueError, match="unknown corrector parameter"):
        CorrectorParams.from_dict({"stepp": 1})


def test_checkpoint_round_trip_and_refusals(tmp_path):
    net = _random_net(4)
    p = save_checkpoint(tmp_path / "ok.pt", net, metrics={"x": 1.0})
    net2, payload = load_checkpoint(p)
    assert payload["schema"] == CHECKPOINT_SCHEMA and payload["metrics"]["x"] == 1.0
    x = torch.randn(1, 20, 63)
    torch.testing.assert_close(net2(x)[0], net(x)[0])
    with pytest.raises(CheckpointError, match="make_weights"):
        load_checkpoint(tmp_path / "missing.pt")
    bad = torch.load(p, weights_only=True)
    bad["schema"] = "magshield.yaw_corrector/0"
    torch.save(bad, tmp_path / "old.pt")
    with pytest.raises(CheckpointError, match="schema"):
        load_checkpoint(tmp_path / "old.pt")
    bad = torch.load(p, weights_only=True)
    bad["config"]["hidden"] = 128
    torch.save(bad, tmp_path / "shape.pt")
    with pytest.raises(CheckpointError, match=r"shape.pt.*shape"):
        load_checkpoint(tmp_path / "shape.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="junk.pt"):
        load_checkpoint(tmp_path / "junk.pt")
