"""Random rooms: seeded, valid scenes that round-trip through TOML and keep clear of the walker."""

from __future__ import annotations

import numpy as np
import pytest

from magshield.sim.random_room import RandomRoomParams, random_room
from magshield.sim.scenes import SceneError, scene_from_toml


def _path(rng: np.random.Generator, length_m: float = 12.0) -> np.ndarray:
    t = np.linspace(-length_m / 2, length_m / 2, 1200)
    a = rng.uniform(0, np.pi)
    wiggle = 0.8 * np.sin(t / 2.0)
    return np.stack([t * np.cos(a) - wiggle * np.sin(a), t * np.sin(a) + wiggle * np.cos(a),
                     np.full_like(t, 0.95)], -1)


def test_same_seed_same_room_different_seed_different_room():
    a, b, c = random_room(5), random_room(5), random_room(6)
    assert a == b and a.to_toml() == b.to_toml()
    assert a != c
    rng1, rng2 = np.random.default_rng(9), np.random.default_rng(9)
    assert random_room(rng1) == random_room(rng2)
    path = _path(np.random.default_rng(0))
    assert random_room(3, walk_path_W=path).to_toml() == random_room(3, walk_path_W=path).to_toml()


@pytest.mark.parametrize("seed", range(6))
def test_room_is_a_valid_scene_that_round_trips(seed):
    s = random_room(seed)
    lo, hi = RandomRoomParams().count
    assert lo <= len(s.sources) <= hi
    back = scene_from_toml(s.to_toml(), f"random_{seed}.toml")  # validates: sources in the room
    assert back == s
    p = np.random.default_rng(seed).uniform(-2, 2, (200, 3)) + np.array([0, 0, 1.0])
    np.testing.assert_array_equal(back.field_W(p), s.field_W(p))


def test_sources_keep_clear_of_the_path_and_the_walk_disc():
    rng = np.random.default_rng(1)
    for seed in range(8):
        path = _path(rng)
        s = random_room(seed, walk_path_W=path)
        for src in s.sources:
            c = src.center_W
            d = np.min(np.linalg.norm(path[:, :2] - c[:2], axis=1))
            overhead = c[2] < 0 or c[2] >= 2.5
            assert overhead or d >= RandomRoomParams().gap_m[0] - 1e-9
        # The whole path and 0.3 m around it at every body height: no position near a source.
        off = rng.uniform(-0.3, 0.3, (len(path), 3)) * np.array([1, 1, 0])
        for z in (0.1, 0.5, 1.0, 1.7):
            _, near = s.field_W_masked(path + off + np.array([0, 0, z - 0.95]))
            assert not near.any()
        assert s.contains(path).all()
    s = random_room(0)  # no path: the 3 m disc around the origin
    for src in s.sources:
        c = src.center_W
        assert c[2] < 0 or c[2] >= 2.5 or np.hypot(c[0], c[1]) >= 3.0 + 0.4 - 1e-9


def test_default_rooms_disturb_often_not_everywhere():
    rng = np.random.default_rng(0)
    frac5, frac15 = [], []
    for seed in range(12):
        path = _path(rng)
        s = random_room(seed, walk_path_W=path)
        idx = rng.integers(len(path), size=800)
        p = path[idx] + rng.uniform([-0.3, -0.3, -0.85], [0.3, 0.3, 0.8], (800, 3))
        dev = np.abs(s.disturbance(p)["true_norm_ratio"] - 1)
        frac5.append(np.mean(dev > 0.05))
        frac15.append(np.mean(dev > 0.15))
    assert 0.2 < np.median(frac5) < 0.75
    assert 0.05 < np.median(frac15) < 0.5
    assert min(frac15) < np.median(frac15) < max(frac15)  # rooms differ


def test_params_validation_and_config():
    p = RandomRoomParams.from_dict({"count": [2, 4], "moment_Am2": [1.0, 5.0]})
    assert p.count == (2, 4)
    s = random_room(0, p)
    assert 2 <= len(s.sources) <= 4
    assert random_room(0, {"count": [2, 4], "moment_Am2": [1.0, 5.0]}) == s
    with pytest.raises(SceneError, match=r"RandomRoomParams: unknown key\(s\) \[.counts.\]"):
        RandomRoomParams.from_dict({"counts": [1, 2]})
    with pytest.raises(SceneError, match="count"):
        RandomRoomParams(count=(5, 2))
    with pytest.raises(SceneError, match="moment_Am2"):
        RandomRoomParams(moment_Am2=(0.0, 1.0))
    with pytest.raises(SceneError, match="shaped_fraction"):
        RandomRoomParams(shaped_fraction=1.5)
    assert RandomRoomParams.from_dict(RandomRoomParams().to_dict()) == RandomRoomParams()


def test_shaped_magnets_have_the_drawn_moment():
    p = RandomRoomParams(count=(20, 20), shaped_fraction=1.0, floor_ceiling_fraction=0.0,
                         moment_Am2=(10.0, 10.0))
    s = random_room(2, p)
    m = np.array([np.linalg.norm(src.dipole_moment_Am2()) for src in s.sources])
    np.testing.assert_allclose(m, 10.0, rtol=1e-9)
    assert {src.type for src in s.sources} == {"cuboid", "cylinder", "sphere"}


def test_fixed_room_size_drops_sources_outside():
    p = RandomRoomParams(room_floor_m=(6.0, 5.0), count=(30, 30))
    s = random_room(4, p)
    assert s.room_size_m == (6.0, 5.0, 3.0) and len(s.sources) < 30
    assert scene_from_toml(s.to_toml()) == s  # every kept source is inside the room (+ margin)
