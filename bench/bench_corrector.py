"""Benchmark of the neural yaw corrector: accuracy on held-out scenes and clips, and speed.

Accuracy: the mean absolute leaf-minus-root yaw error (deg, mean over frames and the five leaves,
the relative heading the corrector targets; the same figure as eval.metrics'
``leaf_root_yaw_mae_deg``) of ``detector`` (k = 3 + ESKF) and of ``magshield`` (detector +
corrector) on sequences never used in training:
  * disturbed: random rooms with seeds far from the training seeds, and the curated scenes
    (office, ...), on the built-in clips (fixed, non-random parameters) at their default seeds;
  * clean: the same clips in the clean Earth field (the "always-on" check).
The target: the corrector lowers the disturbed figure by >= 30 %, raises the clean one by <= 5 %.
With ``--naive`` a second checkpoint (the naive-synthesis ablation) is scored alongside.

Speed: streaming (batch 1, hidden state carried, one core: the compiled step, the numpy
reference and torch) and batch inference (float32 and bfloat16 autocast), frames per second;
synthesis frames/s per worker from a manifest if given. The whole streaming method:
``bench/bench_stream.py``.

  python bench/bench_corrector.py                                # shipped weights, full table
  python bench/bench_corrector.py --naive naive.pt --rooms 6     # with the ablation
  python bench/bench_corrector.py --compare old=out/v2.pt         # any other checkpoint too
  python bench/bench_corrector.py --speed-only
  python bench/bench_corrector.py --synth-manifest data/synth_shipped/manifest.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from magshield.method.corrector.inference import YawCorrector, correct_readings
from magshield.method.corrector.labels import corrector_labels

HELD_OUT_ROOM_SEED0 = 900_000


def speed(corr: YawCorrector, frames_stream: int = 4000) -> dict[str, float]:
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    x = rng.normal(size=(frames_stream, corr.config.num_features)).astype(np.float32)
    from magshield.method.lstm_numpy import NumpyLSTM

    s = corr.stream()  # compiled (FastLSTM) where numba is installed
    ref = NumpyLSTM.from_module(corr.net, corr.config.hidden, corr.config.num_layers)
    fps = {}
    for name, step in (("stream_fps_1core", s.step), ("stream_numpy_fps_1core", ref.step)):
        for f in x[:100]:
            step(f)
        t = time.perf_counter()
        for f in x:
            step(f)
        fps[name] = frames_stream / (time.perf_counter() - t)
    # Torch per-frame reference (oneDNN off, as the brief suggests) for the ratio.
    net = corr.net
    xt = torch.from_numpy(x[:1000]).reshape(-1, 1, 1, x.shape[1])
    with torch.inference_mode(), torch.backends.mkldnn.flags(enabled=False):
        state = None
        t = time.perf_counter()
        for f in xt:
            _, state = net(f, state)
        torch_fps = len(xt) / (time.perf_counter() - t)
    out = {**fps, "stream_torch_fps_1core": torch_fps}
    xb = rng.normal(size=(256, 400, x.shape[1])).astype(np.float32)
    for prec in ("float32", "bfloat16"):
        corr.predict(xb[:8, :50], precision=prec)
        t = time.perf_counter()
        corr.predict(xb, precision=prec, batch_size=256)
        out[f"batch_{prec}_fps_1core"] = xb.shape[0] * xb.shape[1] / (time.perf_counter() - t)
    torch.set_num_threads(2)
    return out


def leaf_root_mae_deg(rec, readings) -> float:
    d = corrector_labels(readings.R_GS, rec.truth["true_R_WS"], rec.earth_field_W)
    return float(np.degrees(np.mean(np.abs(d))))


def accuracy(corrs: dict[str, YawCorrector], duration_s: float, rooms: int, sensor: str,
             clips: list[str] | None, scenes: list[str] | None) -> list[dict]:
    from magshield.method.pipeline import run_method
    from magshield.sim.clips import list_clips, make_clip
    from magshield.sim.random_room import random_room
    from magshield.sim.scenes import list_scenes, load_scene
    from magshield.sim.simulate import simulate

    clip_names = clips or [c.name for c in list_clips()]
    if scenes is None:
        scenes = [s.name for s in list_scenes() if s.name != "clean"]
    scene_objs = [("curated", n) for n in scenes] + [("room", k) for k in range(rooms)]
    rows = []
    # Each disturbed scene gets one clip (cycled) to bound the run time; clean gets every clip.
    cases = [(kind, sc, clip_names[i % len(clip_names)]) for i, (kind, sc) in enumerate(scene_objs)]
    cases += [("clean", "clean", cn) for cn in clip_names]
    for i, (kind, scene, cname) in enumerate(cases):
        clip = make_clip(cname, duration_s=duration_s, seed=0)
        if kind == "room":  # held-out seeds, far from any training seed's stream
            scene = random_room(HELD_OUT_ROOM_SEED0 + scene, walk_path_W=clip.trans)
        else:
            scene = load_scene(scene)
        rec = simulate(clip, scene=scene, sensor=sensor, seed=1000 + i)
        base = run_method(rec.raw(), "detector")
        row = {"kind": kind, "scene": scene.name, "clip": cname, "frames": rec.num_frames,
               "detector": leaf_root_mae_deg(rec, base),
               "flagged_frac": float(np.mean(~np.all(base.mag_used, axis=1)))}
        for name, corr in corrs.items():
            out = correct_readings(base, corr, R_SB=rec.extras.get("calib_R_SB"))
            row[name] = leaf_root_mae_deg(rec, out)
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows


def summarise(rows: list[dict], names: list[str]) -> None:
    print("\n| set | sequences | detector (deg) | " + " | ".join(
        f"{n} (deg) | change" for n in names) + " |")
    print("|---|---|---|" + "---|---|" * len(names))
    for label, sel in (("disturbed (curated + held-out rooms)", lambda r: r["kind"] != "clean"),
                       ("  curated scenes", lambda r: r["kind"] == "curated"),
                       ("  held-out random rooms", lambda r: r["kind"] == "room"),
                       ("clean", lambda r: r["kind"] == "clean")):
        rs = [r for r in rows if sel(r)]
        if not rs:
            continue
        w = np.array([r["frames"] for r in rs], float)
        det = float(np.average([r["detector"] for r in rs], weights=w))
        cells = []
        for n in names:
            v = float(np.average([r[n] for r in rs], weights=w))
            cells.append(f"{v:.2f} | {100 * (v - det) / det:+.1f} %")
        print(f"| {label} | {len(rs)} | {det:.2f} | " + " | ".join(cells) + " |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--weights", default=None, help="checkpoint (default: shipped)")
    ap.add_argument("--naive", default=None, help="checkpoint of the naive-synthesis ablation")
    ap.add_argument("--compare", action="append", default=[], metavar="NAME=PATH",
                    help="another checkpoint to score alongside (repeatable)")
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--rooms", type=int, default=6, help="held-out random rooms")
    ap.add_argument("--sensor", default="consumer")
    ap.add_argument("--clips", default=None, help="comma-separated built-in clip names")
    ap.add_argument("--scenes", default=None, help="comma-separated curated scenes")
    ap.add_argument("--speed-only", action="store_true")
    ap.add_argument("--synth-manifest", default=None)
    args = ap.parse_args()
    torch.set_num_threads(2)
    corr = YawCorrector.load(args.weights)
    corrs = {"magshield": corr}
    if args.naive:
        corrs["naive"] = YawCorrector.load(args.naive)
    for item in args.compare:
        name, _, path = item.partition("=")
        if not path:
            raise SystemExit(f"--compare wants NAME=PATH, got {item!r}")
        corrs[name] = YawCorrector.load(path)
    print("speed (frames/s):", json.dumps({k: round(v) for k, v in speed(corr).items()}))
    if args.synth_manifest:
        m = json.loads(Path(args.synth_manifest).read_text())
        fps = m.get("frames_per_s_per_worker")
        print(f"synthesis: {fps if fps is None else round(fps)} frames/s per worker "
              f"({m['frames']} frames, {len(m['shards'])} shards)")
    if args.speed_only:
        return
    rows = accuracy(corrs, args.duration, args.rooms, args.sensor,
                    args.clips.split(",") if args.clips else None,
                    args.scenes.split(",") if args.scenes else None)
    summarise(rows, list(corrs))


if __name__ == "__main__":
    main()
