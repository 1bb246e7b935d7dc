"""SMPL skeleton through smplx, tested with a tiny synthetic SMPL model file made here."""

import pickle

import numpy as np
import pytest

from magshield.constants import NUM_JOINTS, SMPL_PARENTS
from magshield.skeleton import default_skeleton

pytest.importorskip("smplx")
from magshield.sim.smpl_body import SmplModelError, find_smpl_model, skeleton_from_smpl  # noqa: E402


def _write_tiny_smpl(path, rng, n_verts=300, n_betas=10):
    """A random SMPL-format model: 24 joints, a few hundred vertices near the default body."""
    rest = default_skeleton().rest_joints
    owner = rng.integers(0, NUM_JOINTS, n_verts)
    v_template = rest[owner] + rng.normal(0, 0.03, (n_verts, 3))
    J_regressor = np.zeros((NUM_JOINTS, n_verts))
    for j in range(NUM_JOINTS):
        idx = np.flatnonzero(owner == j)
        if idx.size == 0:
            idx = np.array([j])
            owner[j] = j
        J_regressor[j, idx] = rng.random(idx.size)
        J_regressor[j] /= J_regressor[j].sum()
    weights = np.zeros((n_verts, NUM_JOINTS))
    weights[np.arange(n_verts), owner] = 1.0
    kintree = np.array([[4294967295 if p < 0 else p for p in SMPL_PARENTS], range(NUM_JOINTS)])
    data = {
        "v_template": v_template,
        "shapedirs": rng.normal(0, 0.01, (n_verts, 3, n_betas)),
        "J_regressor": J_regressor,
        "weights": weights,
        "kintree_table": kintree,
        "f": rng.integers(0, n_verts, (2 * n_verts, 3)).astype(np.uint32),
        "posedirs": rng.normal(0, 1e-3, (n_verts, 3, 207)),
    }
    with open(path, "wb") as fh:
        pickle.dump(data, fh)
    return data


def test_skeleton_is_regressor_on_shaped_template(tmp_path):
    rng = np.random.default_rng(0)
    (tmp_path / "smpl").mkdir()
    data = _write_tiny_smpl(tmp_path / "smpl" / "SMPL_FEMALE.pkl", rng)
    betas = np.array([1.5, -0.7, 0.3, 0.0, 0.2])
    sk = skeleton_from_smpl(tmp_path, betas, "female")
    shaped = data["v_template"] + data["shapedirs"][:, :, :5] @ betas
    np.testing.assert_allclose(sk.rest_joints, data["J_regressor"] @ shaped, atol=1e-9)
    assert sk.source == "smpl" and sk.meta["gender"] == "female"
    assert np.all(sk.radii > 0) and sk.radii.shape == (NUM_JOINTS,)
    # betas change the skeleton; no betas give the template's joints
    sk0 = skeleton_from_smpl(tmp_path, None, "female")
    np.testing.assert_allclose(sk0.rest_joints, data["J_regressor"] @ data["v_template"],
                               atol=1e-9)
    assert not np.allclose(sk0.rest_joints, sk.rest_joints)


def test_gender_fallback_and_errors(tmp_path):
    rng = np.random.default_rng(1)
    _write_tiny_smpl(tmp_path / "SMPL_NEUTRAL.pkl", rng)
    path, used = find_smpl_model(tmp_path, "male")
    assert used == "neutral" and path.name == "SMPL_NEUTRAL.pkl"
    with pytest.raises(SmplModelError, match="does not exist"):
        find_smpl_model(tmp_path / "nope")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(SmplModelError, match="SMPL_NEUTRAL.pkl"):
        find_smpl_model(empty)
    (empty / "SMPL_NEUTRAL.pkl").write_bytes(b"not a pickle")
    with pytest.raises(SmplModelError, match="cannot load"):
        skeleton_from_smpl(empty)


def test_simulate_with_smpl_dir(tmp_path):
    from magshield.rotations import rotvec_to_quat
    from magshield.sim.clip import MotionClip
    from magshield.sim.simulate import simulate

    rng = np.random.default_rng(2)
    data = _write_tiny_smpl(tmp_path / "SMPL_NEUTRAL.pkl", rng)
    T = 20
    q = np.zeros((T, NUM_JOINTS, 4))
    q[..., 0] = 1.0
    q[:, 0] = rotvec_to_quat(np.array([np.pi / 2, 0, 0]))
    clip = MotionClip("still", q, np.zeros((T, 3)), 100.0, betas=np.full(10, 0.5))
    rec = simulate(clip, smpl_dir=str(tmp_path))
    rest = data["J_regressor"] @ (data["v_template"] + data["shapedirs"] @ np.full(10, 0.5))
    assert rec.meta["skeleton"]["source"] == "smpl"
    np.testing.assert_allclose(rec.truth["true_joint_p_W"][0, 0], rest[0], atol=1e-9)
