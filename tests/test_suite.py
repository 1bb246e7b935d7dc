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


# ---- suites on the real simulator and methods -------------------------------------------------

def _tiny_suite(methods, seeds=(0,)):
    from magshield.eval.suite import parse_suite
    from magshield.sim.clips import DEFAULT_CLIP

    return parse_suite({
        "name": "tiny", "methods": list(methods),
        "defaults": {"duration_s": 2.5, "sensor": "ideal",
                     "clip_params": {"still_s": 0.5, "ramp_s": 0.5}},
        "grid": {"scenes": ["clean"], "clips": [DEFAULT_CLIP], "seeds": list(seeds)},
        "scenario": [{"name": "dropped", "scene": "office", "clip": DEFAULT_CLIP,
                      "transforms": [{"kind": "drop", "fraction": 0.1}]}],
    })


def test_cached_rerun_recomputes_nothing(tmp_path):
    from magshield.eval.suite import run_suite

    suite = _tiny_suite(["baseline"])
    # A suite file naming an unknown method is refused at load (test_a_suite_is_checked_whole_
    # at_load); one built in Python still runs, the method's rows skipped.
    suite.methods = ["baseline", "no_such_method"]
    first = run_suite(suite, tmp_path, workers=1)
    assert first.stats["simulated"] == 2 and first.stats["methods_run"] == 2
    assert not first.errors
    by = {(r["scenario"], r["method"]): r for r in first.rows}
    assert len(by) == 4
    ok = [r for r in first.rows if r["method"] == "baseline"]
    assert all(r["status"] == "ok" for r in ok)
    assert all(np.isfinite(r["heading_rmse_deg"]) for r in ok)
    bad = [r for r in first.rows if r["method"] == "no_such_method"]
    assert all(r["status"].startswith("skipped") and "no_such_method" in r["status"] for r in bad)
    again = run_suite(suite, tmp_path, workers=1)
    assert again.stats["simulated"] == 0
    assert again.stats["methods_run"] == 0 and again.stats["evaluated"] == 0
    assert [r.get("heading_rmse_deg") for r in again.rows] == \
        [r.get("heading_rmse_deg") for r in first.rows]
    # a new method on the same scenarios: only that method runs, nothing is simulated again
    more = run_suite(_tiny_suite(["baseline", "madgwick"]), tmp_path, workers=1)
    assert more.stats["simulated"] == 0 and more.stats["methods_run"] == 2
    # the dropped-frames scenario really lost frames
    dropped = next(sc for sc in suite.scenarios if sc.name == "dropped")
    assert first.recording(dropped).num_frames < 0.95 * 251


def test_suite_file_errors_name_the_key(tmp_path):
    from magshield.eval.suite import SuiteError, load_suite

    p = tmp_path / "bad.toml"
    p.write_text('name = "bad"\nmethods = ["baseline"]\n[grid]\nscenes = ["clean"]\n'
                 'clipz = ["x"]\n')
    with pytest.raises(SuiteError, match=r"bad.toml.*clipz"):
        load_suite(p)
    p.write_text('name = "bad"\nmethods = ["baseline"]\n[[scenario]]\nscene = "nowhere.toml"\n'
                 'clip = "walk_turns"\n')
    with pytest.raises(SuiteError, match="nowhere.toml"):
        load_suite(p)
    with pytest.raises(SuiteError, match="no suite named"):
        load_suite("no_such_suite")
    # a renamed suite says what it is called now, and why (the old name promised the paper)
    with pytest.raises(SuiteError, match="now called 'ablation'.*does not reproduce"):
        load_suite("paper")


def test_shipped_suites_parse():
    from magshield.eval.suite import load_suite

    for name in ("ablation", "clean", "stress"):
        s = load_suite(name)
        assert s.scenarios
        # every suite has the baseline, the detector, gyro-only and the peers
        assert {"baseline", "detector", "magshield", "gyro-only", "vqf", "madgwick"} <= set(
            s.methods), (name, s.methods)
    assert {"eskf-paper", "eskf-paper-detector"} <= set(load_suite("ablation").methods)
    stress = {sc.name for sc in load_suite("stress").scenarios}
    assert {"magnet_pass", "long_60s", "startup", "magnetised_larm", "norm_preserving",
            "dropped_5pct", "repeated_5pct"} <= stress


def test_parallel_workers_give_the_same_rows(tmp_path):
    from magshield.eval.suite import run_suite

    suite = _tiny_suite(["vqf"])
    par = run_suite(suite, tmp_path / "par", workers=2)
    ser = run_suite(suite, tmp_path / "ser", workers=1)
    assert par.stats["simulated"] == 2 and not par.errors
    assert [r["heading_rmse_deg"] for r in par.rows] == [r["heading_rmse_deg"] for r in ser.rows]


def test_bench_command_writes_report_and_rrds(tmp_path, capsys):
    from magshield.interface.cli import main
    from magshield.sim.clips import DEFAULT_CLIP

    suite = tmp_path / "mini.toml"
    suite.write_text(f'''name = "mini"
methods = ["madgwick", "vqf"]
[defaults]
duration_s = 2.5
sensor = "ideal"
clip_params = {{ still_s = 0.5, ramp_s = 0.5 }}
[grid]
scenes = ["office"]
clips = ["{DEFAULT_CLIP}"]
''')
    out = tmp_path / "out"
    assert main(["bench", str(suite), "--out", str(out), "--workers", "1", "--rrd",
                 str(out / "rrd")]) == 0
    text = capsys.readouterr().out
    assert "simulated 1, method runs 2" in text and "madgwick" in text
    md = (out / "report.md").read_text()
    assert "# Suite `mini`" in md and "Disturbed time (truth)" in md
    rrds = list((out / "rrd").glob("*.rrd"))
    assert len(rrds) == 1
    assert main(["bench", str(suite), "--list"]) == 0
    assert "office__" in capsys.readouterr().out
    assert main(["bench", "no_such_suite"]) == 2


@pytest.mark.parametrize("change, needle", [
    ({"methods": ["nope"]}, "'methods'"),  # ran every scenario, then failed with exit 1
    ({"params": {"baseline": {"k": 99}}}, "[params.baseline]"),
    ({"params": {"baseline": {"eskf": 3}}}, "[params.baseline]"),
    ({"params": {"vqf": {"tauAcc": "x"}}}, "[params.vqf]"),
    ({"params": {"detector": {"k": 3}}}, "does not run"),  # a table for a method not run
    ({"scenario": [{"scene": "clean", "clip": "walk_turns", "sensor": "nope"}]}, "'sensor'"),
    ({"scenario": [{"scene": "clean", "clip": "walk_turns", "duration_s": 1e9}]},
     "'duration_s'"),
])
def test_a_suite_is_checked_whole_at_load(change, needle):
    from magshield.eval.suite import SuiteError, parse_suite

    d = {"name": "s", "methods": ["baseline", "vqf"],
         "scenario": [{"scene": "clean", "clip": "walk_turns", "duration_s": 2.0}], **change}
    with pytest.raises(SuiteError) as e:
        parse_suite(d)
    assert needle in str(e.value), str(e.value)
