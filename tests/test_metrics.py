"""Metrics against hand computations on tiny hand-built scenarios (no simulator needed)."""

from __future__ import annotations

import numpy as np
import pytest

from magshield.constants import IMU_JOINTS, IMU_NAMES, NUM_IMUS, NUM_JOINTS
from magshield.eval.metrics import (
    MetricsError,
    MetricsParams,
    detection_latency,
    episodes,
    evaluate,
    flatten_metrics,
    recovery_times,
)
from magshield.readings import Readings
from magshield.recording import Recording
from magshield.rotations import R_WG_from_earth_field, exp_so3, rot_z


def tiny_scenario(T: int = 10, declination_rad: float = 0.3):
    """Every IMU at identity in W; Earth field with a declination so R_WG is not the identity.

    The estimate is the truth with a known yaw error per frame on larm and root, and a known
    pitch (inclination) error on rleg. Returns (rec, readings, yaw_err_larm, yaw_err_root, pitch).
    """
    t = np.arange(T) * 0.1
    earth = 50e-6 * np.array([np.cos(declination_rad) * 0.5, np.sin(declination_rad) * 0.5, -0.8])
    R_WS = np.broadcast_to(np.eye(3), (T, NUM_IMUS, 3, 3)).copy()
    yaw_larm = np.radians(np.array([0, 0, 2, 4, 10, 10, 4, 2, 0, 0], float)[:T])
    yaw_root = np.radians(np.array([0, 1, 1, 1, -2, -2, 1, 1, 0, 0], float)[:T])
    pitch_rleg = np.radians(3.0) * np.ones(T)
    R_WS_est = R_WS.copy()
    R_WS_est[:, 0] = rot_z(yaw_larm)
    R_WS_est[:, 5] = rot_z(yaw_root)
    R_WS_est[:, 3] = exp_so3(np.stack([np.zeros(T), pitch_rleg, np.zeros(T)], -1))
    R_GW = R_WG_from_earth_field(earth).T
    R_GS = R_GW @ R_WS_est
    disturbed = np.zeros((T, NUM_IMUS), bool)
    disturbed[3:6, 0] = True  # larm disturbed on frames 3, 4, 5
    mag_used = np.ones((T, NUM_IMUS), bool)
    mag_used[4:7, 0] = False  # detector flags larm on 4, 5, 6: latency 0.1 s, one false alarm
    R_SB = np.broadcast_to(np.eye(3), (NUM_IMUS, 3, 3)).copy()
    joint_R = np.broadcast_to(np.eye(3), (T, NUM_JOINTS, 3, 3)).copy()
    rec = Recording(
        t=t, acc_S=np.zeros((T, 6, 3)) + [0, 0, 9.81], gyr_S=np.zeros((T, 6, 3)),
        mag_S=np.zeros((T, 6, 3)) + [1, 0, 0], earth_field_W=earth,
        meta={"clip": "tiny"},
        truth={"true_R_WS": R_WS, "true_p_W": np.zeros((T, 6, 3)), "true_B_W": np.zeros((T, 6, 3)),
               "true_R_SB": R_SB, "true_joint_R_W": joint_R,
               "true_joint_p_W": np.zeros((T, NUM_JOINTS, 3)), "true_disturbed": disturbed},
        extras={"calib_R_SB": R_SB},
    )
    rec.validate()
    readings = Readings(t=t, R_GS=R_GS, acc_G=np.zeros((T, 6, 3)), gyr_G=np.zeros((T, 6, 3)),
                        mag_used=mag_used, method="hand")
    return rec, readings, yaw_larm, yaw_root, pitch_rleg


def test_heading_and_inclination_equal_hand_computation():
    rec, rd, yl, yr, pitch = tiny_scenario()
    m = evaluate(rec, rd, MetricsParams(warmup_s=0.0))
    larm, root, rleg = m["per_imu"]["larm"], m["per_imu"]["root"], m["per_imu"]["rleg"]
    deg = np.degrees
    assert larm["heading_rmse_deg"] == pytest.approx(np.sqrt(np.mean(deg(yl) ** 2)), abs=1e-6)
    assert larm["heading_max_deg"] == pytest.approx(10.0, abs=1e-6)
    # disturbed frames of larm: 3, 4, 5 -> yaw 4, 10, 10 deg
    assert larm["heading_rmse_dist_deg"] == pytest.approx(np.sqrt((16 + 100 + 100) / 3), abs=1e-6)
    und = np.array([0, 0, 2, 4, 2, 0, 0], float)
    assert larm["heading_rmse_undist_deg"] == pytest.approx(np.sqrt(np.mean(und**2)), abs=1e-6)
    assert larm["inclination_rmse_deg"] == pytest.approx(0.0, abs=1e-5)
    # rleg: pure 3 deg pitch error -> inclination 3, heading 0, total 3
    assert rleg["inclination_rmse_deg"] == pytest.approx(3.0, abs=1e-6)
    assert rleg["heading_max_deg"] == pytest.approx(0.0, abs=1e-5)
    assert rleg["total_rmse_deg"] == pytest.approx(3.0, abs=1e-6)
    # untouched IMU: zero error; undisturbed IMU: disturbed-time RMSE is NaN (no frame)
    assert m["per_imu"]["head"]["total_max_deg"] == pytest.approx(0.0, abs=1e-5)
    assert np.isnan(m["per_imu"]["head"]["heading_rmse_dist_deg"])
    # overall = pooled over all 6 IMUs and all frames
    all_sq = np.concatenate([deg(yl) ** 2, deg(yr) ** 2, np.zeros(4 * 10)])
    assert m["overall"]["heading_rmse_deg"] == pytest.approx(np.sqrt(all_sq.mean()), abs=1e-6)
    assert m["overall"]["inclination_max_deg"] == pytest.approx(3.0, abs=1e-6)
    assert root["heading_mean_deg"] == pytest.approx(np.mean(np.abs(deg(yr))), abs=1e-6)


def test_leaf_root_yaw_error_and_bone_error():
    rec, rd, yl, yr, _ = tiny_scenario()
    m = evaluate(rec, rd)
    rel_larm = np.mean(np.abs(np.degrees(yl - yr)))
    rel_other = np.mean(np.abs(np.degrees(yr)))  # leaves with zero yaw error vs the root's
    assert m["per_imu"]["larm"]["leaf_root_yaw_mae_deg"] == pytest.approx(rel_larm, abs=1e-6)
    assert m["per_imu"]["head"]["leaf_root_yaw_mae_deg"] == pytest.approx(rel_other, abs=1e-6)
    assert m["overall"]["leaf_root_yaw_mae_deg"] == pytest.approx(
        (rel_larm + 4 * rel_other) / 5, abs=1e-6)
    # identity mounting and identity segments: bone error equals sensor error
    assert m["per_imu"]["larm"]["bone_total_mean_deg"] == pytest.approx(
        np.mean(np.abs(np.degrees(yl))), abs=1e-6)
    assert m["info"]["bone_mounting"] == "calib_R_SB"
    assert len(IMU_JOINTS) == NUM_IMUS


def test_bone_error_sees_a_wrong_mounting():
    rec, rd, *_ = tiny_scenario()
    # calibration believes rarm's sensor is mounted 20 deg rotated about x: bone error 20 deg
    rec.extras["calib_R_SB"] = rec.extras["calib_R_SB"].copy()
    rec.extras["calib_R_SB"][1] = exp_so3(np.radians([20.0, 0, 0]))
    m = evaluate(rec, rd)
    assert m["per_imu"]["rarm"]["bone_total_mean_deg"] == pytest.approx(20.0, abs=1e-6)
    assert m["per_imu"]["rarm"]["total_mean_deg"] == pytest.approx(0.0, abs=1e-5)


def test_detector_precision_recall_latency():
    rec, rd, *_ = tiny_scenario()
    m = evaluate(rec, rd)
    larm = m["per_imu"]["larm"]
    # truth larm 3,4,5; flags 4,5,6 -> TP 2, FP 1, FN 1
    assert larm["detector_precision"] == pytest.approx(2 / 3)
    assert larm["detector_recall"] == pytest.approx(2 / 3)
    assert larm["detector_latency_s"] == pytest.approx(0.1)
    assert larm["detector_missed"] == 0
    assert m["overall"]["detector_precision"] == pytest.approx(2 / 3)
    assert m["overall"]["episodes"] == 1
    assert np.isnan(m["per_imu"]["head"]["detector_recall"])  # never disturbed


def test_recovery_time():
    rec, rd, *_ = tiny_scenario()
    # larm heading error 0 0 2 4 10 10 4 2 0 0; episode ends at frame 6 (t = 0.6 s);
    # threshold 5 deg held 0.15 s: frame 6 (4 deg) then 7, 8 stay below -> recovery 0.0 s.
    m = evaluate(rec, rd, {"recovery_threshold_deg": 5.0, "recovery_hold_s": 0.15})
    assert m["per_imu"]["larm"]["recovery_mean_s"] == pytest.approx(0.0, abs=1e-9)
    # threshold 3 deg: first settled frame is 7 (2 deg) -> 0.1 s
    m = evaluate(rec, rd, {"recovery_threshold_deg": 3.0, "recovery_hold_s": 0.15})
    assert m["per_imu"]["larm"]["recovery_mean_s"] == pytest.approx(0.1, abs=1e-9)
    # threshold 1 deg: frame 8 -> 0.2 s
    m = evaluate(rec, rd, {"recovery_threshold_deg": 1.0, "recovery_hold_s": 0.15})
    assert m["per_imu"]["larm"]["recovery_mean_s"] == pytest.approx(0.2, abs=1e-9)
    assert m["overall"]["not_recovered"] == 0


def test_recovery_never_and_hold():
    t = np.arange(8) * 1.0
    err = np.array([0, 9, 9, 1, 9, 1, 1, 9.0])
    truth = np.array([0, 1, 1, 0, 0, 0, 0, 0], bool)
    # episode ends at frame 3 (t = 3); frame 3 is ok but frame 4 is bad 1 s later (< hold 1.5);
    # frame 5 is ok with the next bad frame 2 s later (> 1.5) -> recovered at t = 5: 2.0 s.
    times, nr = recovery_times(t, err, truth, 5.0, 1.5)
    assert times == [2.0] and nr == 0
    times, nr = recovery_times(t, err, truth, 5.0, 2.5)
    assert times == [] and nr == 1


def test_episode_helpers():
    a, b = episodes(np.array([1, 1, 0, 1, 0, 0, 1], bool))
    assert a.tolist() == [0, 3, 6] and b.tolist() == [2, 4, 7]
    lat, missed = detection_latency(np.arange(7.0), np.array([0, 1, 0, 0, 0, 0, 1], bool),
                                    np.array([1, 1, 0, 1, 0, 0, 1], bool))
    assert lat == [1.0, 0.0] and missed == 1


def test_warmup_and_valid_mask_leave_frames_out():
    rec, rd, yl, *_ = tiny_scenario()
    m = evaluate(rec, rd, {"warmup_s": 0.45})  # frames 5..9 scored
    assert m["per_imu"]["larm"]["heading_max_deg"] == pytest.approx(10.0, abs=1e-6)
    assert m["per_imu"]["larm"]["heading_rmse_deg"] == pytest.approx(
        np.sqrt(np.mean(np.degrees(yl[5:]) ** 2)), abs=1e-6)
    valid = np.ones((10, 6), bool)
    valid[4:6, 0] = False
    rd.extras["valid"] = valid
    m = evaluate(rec, rd)
    assert m["per_imu"]["larm"]["heading_max_deg"] == pytest.approx(4.0, abs=1e-6)
    assert m["overall"]["scored_frames"] == 58


def test_flatten_and_bad_inputs():
    rec, rd, *_ = tiny_scenario()
    row = flatten_metrics(evaluate(rec, rd))
    assert "heading_rmse_deg" in row and f"{IMU_NAMES[0]}.heading_rmse_deg" in row
    with pytest.raises(MetricsError, match="frames"):
        evaluate(rec.slice(0, 5), rd)
    with pytest.raises(MetricsError, match="true_R_WS"):
        evaluate(rec.raw(), rd)
    with pytest.raises(ValueError, match=r"metrics parameters: unknown key.*warmup"):
        MetricsParams.from_dict({"warmup": 1})
