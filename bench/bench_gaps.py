"""Holes in the input: a 2 s timestamp gap and a dead magnetometer, every method.

Simulates the default walk (walk_turns, 24 s) with consumer sensors per scene and seed, then
- removes 200 samples (2 s) at t = 10 s and runs each method through ``run_method``: the fusion
  methods (ESKF / VQF bases) carry their state across the hole (magshield.method.eskf
  ``bridge_gap``: biases and covariance kept, orientation re-estimated from the 1 s after it),
  the others restart at it (magshield.method.gaps); for comparison every method is also run
  restarted per segment (what the fusion methods did before);
  the row "window 0 (= stream)" is ``run_method`` with ``gap_window_s = 0`` (no bridge: the
  method restarted per segment, what the causal streaming path, FusionStream /
  MagShieldStream, does);
- sets the right forearm's magnetometer to zeros and runs each method.
Prints the overall heading RMSE (deg, all IMUs pooled, after 2 s warm-up) per seed and their
mean, and the fraction of frames with the magnetometer "used" on the dead IMU. Tuning set:
``--scene office --seeds 0,1,2``; held-out: ``--scene kitchen --seeds 100,101,102``
(docs/tuning.md).

    OMP_NUM_THREADS=1 python bench/bench_gaps.py [--methods baseline,detector,vqf,madgwick]
        [--scene office] [--seeds 0,1,2]
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np

from magshield.constants import IMU_NAMES
from magshield.eval.metrics import evaluate
from magshield.method.gaps import run_across_gaps
from magshield.method.pipeline import BRIDGES_GAPS, METHODS, _resolved_pose_source, run_method
from magshield.sim.clips import DEFAULT_CLIP, make_clip
from magshield.sim.simulate import simulate


def _heading(rec, rd) -> float:
    return evaluate(rec, rd, {"warmup_s": 2.0})["overall"]["heading_rmse_deg"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--methods", default="baseline,detector,vqf,madgwick")
    ap.add_argument("--scene", default="office")
    ap.add_argument("--seeds", default="0,1,2")
    args = ap.parse_args()
    warnings.simplefilter("ignore")  # the simulator's room-exit / near-source notes
    seeds = [int(s) for s in args.seeds.split(",")]
    rarm = IMU_NAMES.index("rarm")
    rows: dict[tuple[str, str], list[float]] = {}
    used: dict[str, list[float]] = {}
    for seed in seeds:
        rec = simulate(make_clip(DEFAULT_CLIP, seed=seed), scene=args.scene, sensor="consumer",
                       seed=seed)
        T = rec.num_frames
        gap = rec.take(np.r_[0:1000, 1200:T])
        dead = rec.take(np.arange(T))
        dead.mag_S = np.array(dead.mag_S, copy=True)
        dead.mag_S[:, rarm] = 0.0
        for m in args.methods.split(","):
            rows.setdefault((m, "full"), []).append(_heading(rec, run_method(rec, m)))
            seg = run_across_gaps(METHODS[m], gap.raw(), resolve=_resolved_pose_source,
                                  segments=True, params=None)
            rows.setdefault((m, "gap 2 s, restarted"), []).append(_heading(gap, seg))
            if m in BRIDGES_GAPS:
                rows.setdefault((m, "gap 2 s, carried"), []).append(
                    _heading(gap, run_method(gap, m)))
                # What the streaming path (FusionStream, MagShieldStream) does: causal, a
                # restart at the hole = the batch path with gap_window_s = 0.
                rows.setdefault((m, "gap 2 s, window 0 (= stream)"), []).append(
                    _heading(gap, run_method(gap, m, params={"eskf": {"gap_window_s": 0.0}})))
            rd = run_method(dead, m)
            rows.setdefault((m, "rarm magnetometer 0"), []).append(_heading(dead, rd))
            used.setdefault(m, []).append(float(np.asarray(rd.mag_used)[:, rarm].mean()))
    print(f"scene {args.scene}, seeds {seeds}; overall heading RMSE (deg)")
    print(f"{'method':10s} {'case':28s} " + " ".join(f"{'s' + str(s):>6s}" for s in seeds)
          + "    mean")
    for (m, case), v in rows.items():
        extra = f"   rarm mag used {np.mean(used[m]):.2f}" if case.startswith("rarm") else ""
        print(f"{m:10s} {case:28s} " + " ".join(f"{x:6.2f}" for x in v)
              + f"  {np.mean(v):6.2f}{extra}")


if __name__ == "__main__":
    main()
