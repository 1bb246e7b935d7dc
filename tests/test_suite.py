"""Scenario suites: transforms, suite files, the cache (a rerun recomputes nothing)."""

from __future__ import annotations

import numpy as np
import pytest
from test_metrics import tiny_scenario

from magshield.eval.transforms import (
    TransformError,
    apply_transforms,
    drop_frames,
    hard_iron,
    repeat_samples,
)


def test_drop_frames_keeps_truth_aligned_and_is_seeded():
    rec, *_ = tiny_scenario(T=10)
    rec.truth["true_p_W"] = np.arange(10.0)[:, None, None] + np.zeros((10, 6, 3))
    out = drop_frames(rec, fraction=0.25, rng=1)
    assert out.num_frames == 8
    assert out.t[0] == rec.t[0] and out.t[-1] == rec.t[-1]
    # the truth follows the kept timestamps frame by frame
    np.testing.assert_allclose(out.truth["true_p_W"][:, 0, 0], out.t * 10, atol=1e-9)
    assert out.truth["true_R_SB"].shape == (6, 3, 3)
    out.validate()
    again = drop_frames(rec, fraction=0.25, rng=1)
    np.testing.assert_array_equal(out.t, again.t)
    assert out.meta["transforms"][-1]["dropped"] == 2
    assert "transforms" not in rec.meta  # input untouched


def test_repeat_duplicate_and_stale():
    rec, *_ = tiny_scenario(T=10)
    rec.gyr_S = np.arange(10.0)[:, None, None] + np.zeros((10, 6, 3))
    dup = repeat_samples(rec, fraction=0.3, rng=0, mode="duplicate")
    assert dup.num_frames == 13
    assert np.sum(np.diff(dup.t) == 0) == 3  # three duplicate timestamps
    np.testing.assert_allclose(dup.gyr_S[:, 0, 0], dup.t * 10, atol=1e-9)
    stale = repeat_samples(rec, fraction=0.3, rng=0, mode="stale")
    assert stale.num_frames == 10
    g = stale.gyr_S[:, 0, 0]
    assert np.sum(g != np.arange(10)) == 3 and np.all(np.diff(g) >= 0)
    np.testing.assert_array_equal(stale.t, rec.t)
    with pytest.raises(TransformError, match="mode"):
        repeat_samples(rec, mode="twice")


def test_hard_iron_offsets_one_sensor_only():
    rec, *_ = tiny_scenario(T=10)
    out = hard_iron(rec, [0.3, 0.0, 0.0], imu="larm")
    np.testing.assert_allclose(np.linalg.norm(out.mag_S[:, 0], axis=-1), 1.3)
    np.testing.assert_allclose(out.mag_S[:, 1:], rec.mag_S[:, 1:])
    np.testing.assert_array_equal(out.truth["true_disturbed"], rec.truth["true_disturbed"])
    with pytest.raises(TransformError, match="imu"):
        hard_iron(rec, [0, 0, 1], imu="tail")


def test_apply_transforms_chain_and_errors():
    rec, *_ = tiny_scenario(T=10)
    out = apply_transforms(rec, [{"kind": "drop", "fraction": 0.2},
                                 {"kind": "hard_iron", "offset": [0, 0, 0.2]}], seed=5)
    assert [s["kind"] for s in out.meta["transforms"]] == ["drop", "hard_iron"]
    with pytest.raises(TransformError, match="kind"):
        apply_transforms(rec, [{"kind": "shake"}])
    with pytest.raises(TransformError, match="drop"):
        apply_transforms(rec, [{"kind": "drop", "fractoin": 0.1}])
