"""The demo runs end to end on a shortened clip: table, plot, rerun recording, report."""

from __future__ import annotations

import numpy as np
import pytest

from magshield.interface.cli import main


def test_demo_end_to_end_short(tmp_path, capsys):
    out = tmp_path / "demo"
    rc = main(["demo", "--duration", "5", "--out", str(out),
               "--methods", "eskf,detector,magshield,madgwick,no_such_method"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "simulated 1, method runs 4" in text
    assert "eskf" in text and "detector" in text and "heading RMSE" in text
    assert "no_such_method: not run" in text  # an unavailable method is skipped with a note
    for name in ("table.md", "demo.png", "demo.rrd", "report.md", "results.csv", "results.json"):
        assert (out / name).exists(), name
    assert (out / "demo.png").stat().st_size > 10_000
    from rerun.chunk import RrdReader

    paths = {c.entity_path for c in RrdReader(str(out / "demo.rrd")).store().stream()}
    assert "/plots/larm/heading_error/eskf" in paths
    assert "/world/body/skeleton" in paths
    assert "/plots/corrector/weight/magshield" in paths  # the corrector's weight ramp
    assert "/plots/larm/yaw_correction/magshield" in paths
    assert any(p.startswith("/world/room/sources/") for p in paths)  # the office's furniture
    import json

    rows = json.loads((out / "results.json").read_text())
    eskf = next(r for r in rows if r["method"] == "eskf")
    assert eskf["status"] == "ok" and np.isfinite(eskf["heading_rmse_deg"])
    ms = next(r for r in rows if r["method"] == "magshield")
    # the corrector never touches the root: same root heading error as the detector
    det = next(r for r in rows if r["method"] == "detector")
    assert ms["root.heading_rmse_deg"] == pytest.approx(det["root.heading_rmse_deg"], abs=1e-9)
    # a second run comes from the cache
    rc = main(["demo", "--duration", "5", "--out", str(out), "--methods", "eskf", "--no-rrd"])
    assert rc == 0
    assert "simulated 0, method runs 0" in capsys.readouterr().out
