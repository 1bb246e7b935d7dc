"""AMASS .npz: SMPL / SMPL+H / SMPL-X layouts, writing, bad files, load_clip dispatch."""

import numpy as np
import pytest

from magshield.rotations import exp_so3, quat_to_matrix
from magshield.sim.clip import ClipError
from magshield.sim.clips import load_clip, make_clip, read_amass, write_amass

T = 5


def _amass(path, width=156, **over):
    rng = np.random.default_rng(0)
    arrays = {"poses": 0.3 * rng.standard_normal((T, width)), "trans": rng.standard_normal((T, 3)),
              "betas": np.zeros(16), "gender": np.array("female"),
              "mocap_framerate": np.array(60.0)}
    arrays.update(over)
    arrays = {k: v for k, v in arrays.items() if v is not None}
    np.savez(path, **arrays)
    return arrays


@pytest.mark.parametrize("width,layout", [(72, "smpl"), (156, "smplh"), (165, "smplx")])
def test_layouts_take_body_joints_and_hands_only_from_smpl(tmp_path, width, layout):
    path = tmp_path / f"{layout}.npz"
    src = _amass(path, width)
    clip = read_amass(path)
    assert clip.meta["layout"] == layout and clip.fps == 60.0 and clip.gender == "female"
    np.testing.assert_allclose(clip.trans, src["trans"])
    n = 24 if layout == "smpl" else 22
    want = exp_so3(src["poses"][:, : 3 * n].reshape(T, n, 3))
    np.testing.assert_allclose(quat_to_matrix(clip.joint_q[:, :n]), want, atol=1e-12)
    if layout != "smpl":  # SMPL+H / SMPL-X indices 22, 23 are fingers: flat hands instead
        np.testing.assert_allclose(quat_to_matrix(clip.joint_q[:, 22:]),
                                   np.broadcast_to(np.eye(3), (T, 2, 3, 3)), atol=1e-12)


def test_smplx_frame_rate_key_and_bytes_gender(tmp_path):
    path = tmp_path / "x.npz"
    _amass(path, 165, mocap_framerate=None, mocap_frame_rate=np.array(120.0),
           gender=np.array(b"male"))
    clip = read_amass(path)
    assert clip.fps == 120.0 and clip.gender == "male" and clip.betas.shape == (16,)


def test_split_root_orient_pose_body_files(tmp_path):
    rng = np.random.default_rng(3)
    ro, pb = 0.2 * rng.standard_normal((T, 3)), 0.2 * rng.standard_normal((T, 63))
    path = tmp_path / "stageii.npz"
    _amass(path, poses=None, root_orient=ro, pose_body=pb, mocap_framerate=None,
           mocap_frame_rate=np.array(30.0))
    clip = read_amass(path)
    assert clip.fps == 30.0 and clip.meta["layout"] == "smplx"
    np.testing.assert_allclose(quat_to_matrix(clip.joint_q[:, :22]),
                               exp_so3(np.concatenate([ro, pb], 1).reshape(T, 22, 3)), atol=1e-12)


def test_known_rotation_is_a_knee_flexion(tmp_path):
    poses = np.zeros((T, 156))
    poses[:, 4 * 3] = np.deg2rad(40.0)  # left knee, about its x axis
    poses[:, 0] = np.pi / 2  # root: canonical y-up to world z-up
    path = tmp_path / "knee.npz"
    _amass(path, poses=poses)
    clip = read_amass(path)
    R = clip.joint_R
    knee = exp_so3(np.array([np.deg2rad(40.0), 0, 0]))
    np.testing.assert_allclose(R[:, 4], np.broadcast_to(knee, (T, 3, 3)), atol=1e-12)
    np.testing.assert_allclose(R[:, 0] @ np.array([0, 1.0, 0]), np.tile([0, 0, 1.0], (T, 1)),
                               atol=1e-12)


def test_write_read_round_trip_of_a_builtin_clip(tmp_path):
    clip = make_clip("arm_gestures", duration_s=6.0, seed=2)
    clip.betas = np.arange(10) * 0.1
    clip.gender = "male"
    path = write_amass(clip, tmp_path / "sub" / "gestures.npz")
    with np.load(path) as z:
        assert z["poses"].shape == (clip.num_frames, 156) and float(z["mocap_framerate"]) == 100.0
    back = read_amass(path)
    assert back.name == clip.name and back.gender == "male" and back.fps == clip.fps
    np.testing.assert_allclose(back.betas[:10], clip.betas)
    np.testing.assert_allclose(np.abs(np.sum(back.joint_q * clip.joint_q, -1)), 1.0, atol=1e-12)
    np.testing.assert_allclose(back.trans, clip.trans, atol=0)
    assert back.meta["params"]["duration_s"] == 6.0


@pytest.mark.parametrize("over,key", [
    ({"poses": None}, "poses"),
    ({"trans": None}, "trans"),
    ({"mocap_framerate": None}, "mocap_framerate"),
    ({"poses": np.zeros((T, 70))}, "poses"),
    ({"trans": np.zeros((T, 2))}, "trans"),
    ({"poses": np.full((T, 156), np.nan)}, "poses"),
    ({"trans": np.full((T, 3), np.inf)}, "trans"),
    ({"mocap_framerate": np.array(0.0)}, "mocap_framerate"),
    ({"mocap_framerate": np.array(-30.0)}, "mocap_framerate"),
    ({"poses": np.zeros((1, 156)), "trans": np.zeros((1, 3))}, "poses"),
    ({"betas": np.full(16, np.nan)}, "betas"),
    ({"gender": np.array("robot")}, "gender"),
])
def test_bad_files_name_the_file_and_the_key(tmp_path, over, key):
    path = tmp_path / "bad.npz"
    _amass(path, **over)
    with pytest.raises(ClipError) as e:
        read_amass(path)
    assert "bad.npz" in str(e.value) and key in str(e.value)


def test_not_an_npz_and_missing_file(tmp_path):
    junk = tmp_path / "junk.npz"
    junk.write_text("not a zip archive")
    with pytest.raises(ClipError, match="junk.npz"):
        read_amass(junk)
    with pytest.raises(ClipError, match="nowhere.npz"):
        read_amass(tmp_path / "nowhere.npz")


def test_load_clip_dispatch(tmp_path):
    assert load_clip("idle").name == "idle"
    path = tmp_path / "a.npz"
    _amass(path)
    assert load_clip(path).fps == 60.0 and load_clip(str(path)).num_frames == T
    with pytest.raises(ClipError, match="walk_turns"):  # lists the built-in names
        load_clip("no_such_clip")
    with pytest.raises(ClipError, match="walk_turns"):
        load_clip(tmp_path / "motion.fbx")
