"""BVH import: parsing, rest-pose-relative retargeting onto SMPL joints, and the CMU clips."""

from pathlib import Path

import numpy as np
import pytest

from magshield.rotations import exp_so3, quat_to_matrix, yaw_of
from magshield.sim.clip import ClipError
from magshield.sim.clips import load_clip, read_bvh
from magshield.sim.clips._motion import sole_points_W
from magshield.sim.clips.bvh import CMU_UNIT_M, parse_bvh
from magshield.skeleton import default_skeleton

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
CMU = SHARED / "data" / "cmu"
SK = default_skeleton()

# (name, parent, offset) in CMU-like units (~0.056 m), a T-pose when all rotations are zero
_JOINTS = [
    ("Hips", None, (0, 0, 0)),
    ("LeftUpLeg", "Hips", (1.6, -1.8, 0.6)), ("LeftLeg", "LeftUpLeg", (0, -7.4, 0)),
    ("LeftFoot", "LeftLeg", (0, -7.2, 0)), ("LeftToeBase", "LeftFoot", (0, -0.6, 2.2)),
    ("RightUpLeg", "Hips", (-1.6, -1.8, 0.6)), ("RightLeg", "RightUpLeg", (0, -7.4, 0)),
    ("RightFoot", "RightLeg", (0, -7.2, 0)), ("RightToeBase", "RightFoot", (0, -0.6, 2.2)),
    ("LowerBack", "Hips", (0, 0, 0)), ("Spine", "LowerBack", (0, 2.0, 0)),
    ("Spine1", "Spine", (0, 2.0, 0)), ("Neck", "Spine1", (0, 0, 0)), ("Neck1", "Neck", (0, 1.5, 0)),
    ("Head", "Neck1", (0, 1.5, 0)),
    ("LeftShoulder", "Spine1", (0, 0, 0)), ("LeftArm", "LeftShoulder", (3.5, 0.9, 0)),
    ("LeftForeArm", "LeftArm", (4.9, 0, 0)), ("LeftHand", "LeftForeArm", (3.4, 0, 0)),
    ("RightShoulder", "Spine1", (0, 0, 0)), ("RightArm", "RightShoulder", (-3.5, 0.9, 0)),
    ("RightForeArm", "RightArm", (-4.9, 0, 0)), ("RightHand", "RightForeArm", (-3.4, 0, 0)),
]
_NAMES = [j[0] for j in _JOINTS]


def _write_bvh(path, frames):
    """frames: list of dicts {joint: (zrot, yrot, xrot) deg, "pos": (x, y, z)}; frame 0 = rest."""
    children = {n: [c for c, p, _ in _JOINTS if p == n] for n in _NAMES}
    off = {n: o for n, _, o in _JOINTS}
    lines = ["HIERARCHY"]

    def emit(name, depth):
        ind = "\t" * depth
        lines.append(f"{ind}{'ROOT' if depth == 0 else 'JOINT'} {name}")
        lines.append(f"{ind}{{")
        lines.append(f"{ind}\tOFFSET {' '.join(f'{v:.5f}' for v in off[name])}")
        ch = "6 Xposition Yposition Zposition" if depth == 0 else "3"
        lines.append(f"{ind}\tCHANNELS {ch} Zrotation Yrotation Xrotation")
        for c in children[name]:
            emit(c, depth + 1)
        if not children[name]:
            lines.extend([f"{ind}\tEnd Site", f"{ind}\t{{", f"{ind}\t\tOFFSET 0 1 0", f"{ind}\t}}"])
        lines.append(f"{ind}}}")

    emit("Hips", 0)
    lines += ["MOTION", f"Frames: {len(frames)}", "Frame Time: .0083333"]
    for fr in frames:
        vals = list(fr.get("pos", (0.0, 17.0, 0.0)))
        for n in _NAMES:  # file order = depth-first = _JOINTS order here
            vals += list(fr.get(n, (0.0, 0.0, 0.0)))
        lines.append(" ".join(f"{v:.6f}" for v in vals))
    Path(path).write_text("\n".join(lines) + "\n")


def test_parse_synthetic_hierarchy(tmp_path):
    p = tmp_path / "s.bvh"
    _write_bvh(p, [{}, {}])
    b = parse_bvh(p)
    assert b.names == _NAMES and b.motion.shape == (2, 6 + 3 * (len(_NAMES) - 1))
    assert b.parents[_NAMES.index("LeftLeg")] == _NAMES.index("LeftUpLeg")
    np.testing.assert_allclose(b.offsets[_NAMES.index("LeftLeg")], (0, -7.4, 0))


def test_retarget_knee_flexion_heading_and_translation(tmp_path):
    p = tmp_path / "move.bvh"
    frames = [{}]  # rest T-pose
    for k in range(4):
        frames.append({"pos": (2.0 * k, 17.0, 0.0), "Hips": (0.0, 90.0, 0.0),
                       "LeftLeg": (0.0, 0.0, 30.0), "RightArm": (0.0, 0.0, -20.0 * k)})
    _write_bvh(p, frames)
    clip = read_bvh(p)
    assert clip.fps == 120.0 and clip.num_frames == 4  # rest frame dropped
    assert clip.meta["bvh_unit_m"] == pytest.approx(CMU_UNIT_M)
    R = quat_to_matrix(clip.joint_q)
    # BVH Xrotation +30 on LeftLeg bends the shank backwards: SMPL left knee flexes 30 deg
    np.testing.assert_allclose(R[:, 4], np.broadcast_to(exp_so3(np.array([np.radians(30), 0, 0])),
                                                        (4, 3, 3)), atol=1e-9)
    # the hips turned +90 deg about BVH's up axis: heading +90 deg about W's z (a left turn)
    np.testing.assert_allclose(np.degrees(yaw_of(R[:, 0])), 90.0, atol=1e-6)
    # the other joints stay at rest, except the right shoulder, which follows its channel
    np.testing.assert_allclose(R[:, 1], np.broadcast_to(np.eye(3), (4, 3, 3)), atol=1e-9)
    assert np.degrees(np.arccos((np.trace(R[-1, 17]) - 1) / 2)) == pytest.approx(60.0, abs=1e-6)
    # BVH +x (the subject's left at rest) is W's +x; steps of 2 units, scaled to our legs
    step = np.diff(clip.trans, axis=0)
    np.testing.assert_allclose(step, np.tile([2 * CMU_UNIT_M * clip.meta["path_scale"], 0, 0],
                                             (3, 1)), atol=1e-9)


def test_bad_bvh_files_name_the_file(tmp_path):
    p = tmp_path / "broken.bvh"
    p.write_text("HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n"
                 " CHANNELS 3 Xposition Yposition Zposition\n}\n")
    with pytest.raises(ClipError, match="broken.bvh"):
        read_bvh(p)
    _write_bvh(p, [{}, {}, {}])
    text = p.read_text().rsplit("\n", 2)[0] + "\n"  # drop the last frame's values
    p.write_text(text)
    with pytest.raises(ClipError, match="broken.bvh.*values"):
        read_bvh(p)
    q = tmp_path / "nolegs.bvh"
    q.write_text("HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n"
                 " CHANNELS 3 Zrotation Yrotation Xrotation\n"
                 " End Site\n {\n OFFSET 0 1 0\n }\n}\nMOTION\nFrames: 3\nFrame Time: 0.01\n"
                 "0 0 0\n0 0 0\n0 0 0\n")
    with pytest.raises(ClipError, match="left_hip"):
        read_bvh(q)


need_cmu = pytest.mark.skipif(not CMU.is_dir(), reason=f"shared CMU BVH clips not found at {CMU}")


@need_cmu
def test_all_cmu_clips_load_at_120_fps():
    files = sorted(CMU.glob("*.bvh"))
    assert len(files) >= 10
    for f in files:
        clip = load_clip(f)
        assert clip.fps == 120.0, f.name
        frames = int(next(line for line in f.read_text().splitlines() if line.startswith("Frames:"))
                     .split()[1])
        assert clip.num_frames == frames - 1, f.name  # the converter's T-pose frame 0 dropped
        assert np.all(np.isfinite(clip.joint_q)) and np.all(np.isfinite(clip.trans))


@need_cmu
def test_cmu_walk_feet_on_floor_pelvis_advances_knee_range():
    clip = read_bvh(CMU / "02_01_walk.bvh")
    R_W, p_W = SK.forward_kinematics(clip.joint_R, clip.trans)
    z_low = sole_points_W(SK, R_W, p_W)[..., 2].reshape(clip.num_frames, -1).min(-1)
    assert abs(np.percentile(z_low, 5)) < 0.01 and np.median(z_low) < 0.06
    assert z_low.min() > -0.05
    assert 0.85 < np.median(p_W[:, 0, 2]) < 1.05  # pelvis at hip height
    advance = np.linalg.norm(p_W[-1, 0, :2] - p_W[0, 0, :2])
    assert advance > 2.0  # ~3 m in 2.9 s of walking
    for j in (4, 5):  # knees flex about their x axis, walking range
        flex = np.degrees(2 * np.arctan2(clip.joint_q[:, j, 1], clip.joint_q[:, j, 0]))
        assert flex.min() < 20 and 45 < flex.max() < 90, (j, flex.min(), flex.max())
    # the subject walks the way it faces: heading (sin psi, -cos psi) along the path
    psi = np.median(yaw_of(R_W[:, 0]))
    d = (p_W[-1, 0, :2] - p_W[0, 0, :2]) / advance
    assert d @ np.array([np.sin(psi), -np.cos(psi)]) > 0.9
