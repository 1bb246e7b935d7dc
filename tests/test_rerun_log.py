"""The .rrd a log_recording call writes, read back with rerun.chunk.RrdReader."""

from __future__ import annotations

import numpy as np
import pytest
from rerun.chunk import RrdReader
from test_metrics import tiny_scenario

from magshield.constants import IMU_NAMES, NUM_JOINTS
from magshield.eval.metrics import heading_error_deg
from magshield.interface.rerun_log import log_recording


def read_columns(path) -> dict[str, dict[str, np.ndarray]]:
    """entity path -> {component column: stacked values (rows in time order)}."""
    out: dict[str, dict[str, list]] = {}
    for chunk in RrdReader(str(path)).store().stream():
        rb = chunk.to_record_batch()
        ent = out.setdefault(chunk.entity_path, {})
        for name in rb.schema.names:
            if name.startswith("rerun.controls"):
                continue
            ent.setdefault(name, []).extend(rb.column(name).to_pylist())
    return {e: {k: v for k, v in cols.items()} for e, cols in out.items()}


@pytest.fixture(scope="module")
def logged(tmp_path_factory):
    rec, rd, yl, yr, _ = tiny_scenario()
    # a moving skeleton and IMUs so positions are distinguishable
    rec.truth["true_p_W"] = np.arange(10)[:, None, None] * 0.1 + np.zeros((10, 6, 3))
    rec.truth["true_p_W"][..., 1] = np.arange(6)
    rec.truth["true_joint_p_W"] = np.random.default_rng(0).normal(size=(10, NUM_JOINTS, 3))
    rd.extras["weight"] = np.linspace(0.0, 0.9, 10)
    rd.extras["yaw_correction"] = np.radians(np.tile(np.arange(5.0), (10, 1)))
    path = tmp_path_factory.mktemp("rrd") / "tiny.rrd"
    log_recording(rec, path, readings={"eskf": rd})
    return rec, rd, read_columns(path), path


def test_entity_paths_mirror_the_frame_tree(logged):
    _, _, cols, path = logged
    for imu in IMU_NAMES:
        for sub in ("true", "est/eskf", "heading/true", "heading/eskf", "mag"):
            assert f"/world/body/imus/{imu}/{sub}" in cols, sub
        for sub in ("mag_norm", "true_disturbed", "detector_flag/eskf", "heading_error/eskf"):
            assert f"/plots/{imu}/{sub}" in cols, sub
    assert "/world/body/skeleton" in cols
    assert "/plots/corrector/weight/eskf" in cols
    assert "/plots/larm/yaw_correction/eskf" in cols
    assert "/plots/root/yaw_correction/eskf" not in cols  # the root is never corrected
    assert RrdReader(str(path)).blueprints(), "a blueprint travels with the recording"


def test_values_read_back(logged):
    rec, rd, cols, _ = logged
    heading = np.array(cols["/plots/larm/heading_error/eskf"]["Scalars:scalars"]).reshape(-1)
    np.testing.assert_allclose(heading, heading_error_deg(rec, rd)[:, 0], atol=1e-6)
    assert heading.max() == pytest.approx(10.0, abs=1e-4)
    flags = np.array(cols["/plots/larm/detector_flag/eskf"]["Scalars:scalars"]).reshape(-1)
    np.testing.assert_array_equal(flags, [0, 0, 0, 0, 1, 1, 1, 0, 0, 0])
    truth = np.array(cols["/plots/larm/true_disturbed"]["Scalars:scalars"]).reshape(-1)
    np.testing.assert_array_equal(truth, [0, 0, 0, 1, 1, 1, 0, 0, 0, 0])
    tr = np.array(cols["/world/body/imus/rleg/true"]["Transform3D:translation"]).reshape(-1, 3)
    np.testing.assert_allclose(tr, rec.truth["true_p_W"][:, 3], atol=1e-6)
    # estimated larm frame: a rotation about z by the known yaw error (rerun's x, y, z, w)
    q = np.array(cols["/world/body/imus/larm/est/eskf"]["Transform3D:quaternion"]).reshape(-1, 4)
    yaw = 2 * np.arctan2(q[:, 2], q[:, 3])
    np.testing.assert_allclose(np.degrees(yaw), [0, 0, 2, 4, 10, 10, 4, 2, 0, 0], atol=1e-4)
    strips = cols["/world/body/skeleton"]["LineStrips3D:strips"]
    assert len(strips) == 10 and len(strips[0]) == NUM_JOINTS - 1
    # first bone of frame 0: pelvis -> left_hip
    jp = rec.truth["true_joint_p_W"]
    np.testing.assert_allclose(strips[0][0], [jp[0, 0], jp[0, 1]], atol=1e-6)
    w = np.array(cols["/plots/corrector/weight/eskf"]["Scalars:scalars"]).reshape(-1)
    np.testing.assert_allclose(w, np.linspace(0, 0.9, 10))
    mag = np.array(cols["/plots/head/mag_norm"]["Scalars:scalars"]).reshape(-1)
    np.testing.assert_allclose(mag, 1.0)


def test_frame_mismatch_is_refused(tmp_path):
    rec, rd, *_ = tiny_scenario()
    with pytest.raises(ValueError, match="frames"):
        log_recording(rec.slice(0, 5), tmp_path / "x.rrd", readings={"eskf": rd})


def test_scene_sources_and_field_grid(tmp_path):
    from magshield.sim.fields import CuboidSource
    from magshield.sim.scenes import Scene

    rec, rd, *_ = tiny_scenario()
    rec.truth["true_p_W"] = np.zeros((10, 6, 3)) + [0.0, 0.0, 1.0]
    magnet = CuboidSource(label="test block", position_m=(0.6, 0.0, 1.0),
                          dimension_m=(0.04, 0.04, 0.02), polarization_T=(0.0, 0.0, 1.2))
    scene = Scene(name="one_magnet", room_size_m=(4.0, 4.0, 3.0), sources=(magnet,))
    path = tmp_path / "scene.rrd"
    log_recording(rec, path, readings={"eskf": rd}, scene=scene)
    cols = read_columns(path)
    box = cols["/world/room/sources/test_block"]
    np.testing.assert_allclose(np.array(box["Boxes3D:half_sizes"]).reshape(-1), [0.02, 0.02, 0.01])
    np.testing.assert_allclose(np.array(box["Boxes3D:centers"]).reshape(-1), [0.6, 0, 1.0],
                               atol=1e-6)
    room = np.array(cols["/world/room"]["Boxes3D:half_sizes"]).reshape(-1)
    np.testing.assert_allclose(room, [2.0, 2.0, 1.5])
    origins = np.array(cols["/world/room/field"]["Arrows3D:origins"]).reshape(-1, 3)
    vectors = np.array(cols["/world/room/field"]["Arrows3D:vectors"]).reshape(-1, 3)
    assert len(origins) > 20
    # the longest disturbance arrow sits at the grid point nearest the magnet
    d = np.linalg.norm(origins - [0.6, 0.0, 1.0], axis=1)
    assert np.argmax(np.linalg.norm(vectors, axis=1)) == np.argmin(d)


def test_view_summary_and_no_display(logged, capsys, monkeypatch):
    from magshield.interface.cli import main

    _, _, _, path = logged
    assert main(["view", str(path), "--summary"]) == 0
    out = capsys.readouterr().out
    assert "/plots/larm/heading_error/eskf" in out and "rows" in out
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr("sys.platform", "linux")
    assert main(["view", str(path)]) == 1
    assert "--web" in capsys.readouterr().err
    assert main(["view", str(path.with_suffix(".npz"))]) == 2
