"""Streaming speed of the whole method (6 IMUs, pose-aware detector, ESKF 'body', corrector) on
one core, beside the batch path, with where the time goes.

On one simulated recording (walk_turns in the office, consumer sensors) with the shipped
corrector, all in the same process, pinned to one CPU:

* ``MagShieldStream.step`` (the compiled fast path), ``step_general`` (the same state through
  the Python layers: FusionStream, ESKF.step, StreamingCorrector.step, with the compiled LSTM)
  and the numpy reference (``MAGSHIELD_NUMPY=1``: numpy LSTM and features through the Python
  layers, the streaming path as it was before the compiled one), frames/s;
* the batch path ``run_method(rec, "magshield")`` (compiled ESKF time loop, torch LSTM over
  the whole sequence), frames/s;
* the split of one fast frame: detector flags, ESKF step (6 IMUs), readings + features,
  LSTM, weight + correction, and the Python glue (the rest), microseconds per frame;
* the LSTM step alone in a tight loop (its weights warm in cache) for comparison;
* the same with ``stream_weights="float16"`` (the LSTM's gate matrices stored as float16: half
  the memory per frame);
* how far the streamed angles (``Delta``) are from the batch path's, float32 and float16.

Frames/s are given per second of this thread's CPU time (``time.thread_time``: what a core of
its own would give; on this shared machine another process often runs on the same core, and the
wall-clock figure, printed beside, then halves) and still move with the machine's load (the
LSTM's ~4 MB of float32 weights are read from L3 every frame, shared with the other core): the
load average is printed before and after.

  OMP_NUM_THREADS=1 python bench/bench_stream.py                  # 3000 frames, CPU 1
  OMP_NUM_THREADS=1 python bench/bench_stream.py --frames 6000 --cpu 0 --repeat 3
"""

from __future__ import annotations

import argparse
import os
import time
from types import SimpleNamespace

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def _make(rec, weights: str = "float32"):
    from magshield.method.corrector.inference import CorrectorParams
    from magshield.method.params import MagShieldParams
    from magshield.method.stream import MagShieldStream

    params = MagShieldParams(corrector=CorrectorParams(stream_weights=weights))
    return MagShieldStream(params, calib_R_SB=rec.extras["calib_R_SB"],
                           calib_p_B=rec.extras["calib_p_B"])


def _fps2(rec, frames: int, general: bool = False, weights: str = "float32",
          numpy_reference: bool = False) -> tuple[float, float]:
    """(frames per CPU second, frames per wall second) of one streaming run."""
    if numpy_reference:
        os.environ["MAGSHIELD_NUMPY"] = "1"  # read when the stream is built
        try:
            s = _make(rec, weights)
        finally:
            del os.environ["MAGSHIELD_NUMPY"]
        assert s._fast is None
    else:
        s = _make(rec, weights)
    step = s.step_general if general else s.step
    warm = 50
    for k in range(warm):
        step(rec.acc_S[k], rec.gyr_S[k], rec.mag_S[k], rec.t[k])
    c0, t0 = time.thread_time(), time.perf_counter()
    for k in range(warm, warm + frames):
        step(rec.acc_S[k], rec.gyr_S[k], rec.mag_S[k], rec.t[k])
    return frames / (time.thread_time() - c0), frames / (time.perf_counter() - t0)


def _fps(rec, frames: int, general: bool = False, weights: str = "float32") -> float:
    return _fps2(rec, frames, general, weights)[0]


def _best(runs: list[tuple[float, float]]) -> tuple[float, float]:
    return max(r[0] for r in runs), max(r[1] for r in runs)


def _timed(fn, acc: dict, key: str):
    def wrapper(*args):
        t0 = time.perf_counter()
        out = fn(*args)
        acc[key] += time.perf_counter() - t0
        return out

    return wrapper


def split(rec, frames: int, weights: str = "float32") -> dict[str, float]:
    """CPU microseconds per fast frame by stage: each stage's wall time around its call,
    scaled by the run's CPU / wall time (time slices lost to other processes spread evenly)."""
    s = _make(rec, weights)
    for k in range(50):
        s.step(rec.acc_S[k], rec.gyr_S[k], rec.mag_S[k], rec.t[k])
    f = s._fast
    if f is None:
        raise SystemExit("the fast path does not apply here (numba missing?)")
    acc = dict.fromkeys(("detector flags", "ESKF step (6 IMUs)", "readings + features", "LSTM",
                         "weight + correction"), 0.0)
    f.flags_kernel = _timed(f.flags_kernel, acc, "detector flags")
    f.filter.step_clean = _timed(f.filter.step_clean, acc, "ESKF step (6 IMUs)")
    cor = s._correct
    K = cor._K
    cor._K = SimpleNamespace(features=K.features,
                             readings_features=_timed(K.readings_features, acc,
                                                      "readings + features"),
                             correct=_timed(K.correct, acc, "weight + correction"))
    cor._lstm.step_into = _timed(cor._lstm.step_into, acc, "LSTM")
    upd = cor._update_weight
    cor._update_weight = _timed(upd, acc, "weight + correction")
    c0, t0 = time.thread_time(), time.perf_counter()
    for k in range(50, 50 + frames):
        s.step(rec.acc_S[k], rec.gyr_S[k], rec.mag_S[k], rec.t[k])
    wall, cpu = time.perf_counter() - t0, time.thread_time() - c0
    scale = 1e6 * cpu / wall / frames
    out = {k: v * scale for k, v in acc.items()}
    out["Python glue (the rest)"] = wall * scale - sum(out.values())
    out["total"] = wall * scale
    return out


def lstm_alone(rec, n: int = 2000, weights: str = "float32") -> float:
    s = _make(rec, weights)
    lstm = s._correct._lstm
    x = np.random.default_rng(0).normal(size=lstm.num_inputs).astype(np.float32)
    out = np.empty(lstm.num_outputs, np.float32)
    for _ in range(50):
        lstm.step_into(x, out)
    c0 = time.thread_time()
    for _ in range(n):
        lstm.step_into(x, out)
    return 1e6 * (time.thread_time() - c0) / n


def gaps_to_batch(rec, frames: int) -> dict[str, float]:
    """Largest differences of the predicted angles (rad) over the first ``frames`` frames:
    streaming (float32 and float16 weights) against the batch path, and float16 against
    float32."""
    from magshield.method.pipeline import run_method

    d_batch = run_method(rec.raw(), "magshield").extras["delta"]
    a, b = _make(rec), _make(rec, "float16")
    out = dict.fromkeys(("float32 vs batch", "float16 vs batch", "float16 vs float32"), 0.0)

    def gap(x, y):
        return float(np.abs(np.angle(np.exp(1j * (x - y)))).max())

    for k in range(frames):
        da = a.step(rec.acc_S[k], rec.gyr_S[k], rec.mag_S[k], rec.t[k]).delta
        db = b.step(rec.acc_S[k], rec.gyr_S[k], rec.mag_S[k], rec.t[k]).delta
        for key, g in (("float32 vs batch", gap(da, d_batch[k])),
                       ("float16 vs batch", gap(db, d_batch[k])),
                       ("float16 vs float32", gap(db, da))):
            out[key] = max(out[key], g)
    return out


def batch_fps(rec, repeat: int = 2) -> float:
    from magshield.method.pipeline import run_method

    run_method(rec.raw(), "magshield")  # warm (compiles, loads the weights)
    best = 0.0
    for _ in range(repeat):
        c0 = time.thread_time()
        run_method(rec.raw(), "magshield")
        best = max(best, rec.num_frames / (time.thread_time() - c0))
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=3000, help="frames timed per figure")
    ap.add_argument("--cpu", type=int, default=1, help="pin to this CPU (-1: do not pin)")
    ap.add_argument("--repeat", type=int, default=2, help="runs per figure (best is printed)")
    args = ap.parse_args()
    if args.cpu >= 0 and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {args.cpu})
    import torch

    torch.set_num_threads(1)
    from magshield.sim.clips import make_clip
    from magshield.sim.simulate import simulate

    rec = simulate(make_clip("walk_turns", duration_s=args.frames / 100.0 + 2), scene="office",
                   sensor="consumer", seed=100)
    _fps(rec, 100)  # compile / load everything once
    print(f"load average before: {_load()}  (2 cores; pinned to CPU {args.cpu})")
    fast, fast_wall = _best([_fps2(rec, args.frames) for _ in range(args.repeat)])
    general, general_wall = _best([_fps2(rec, args.frames, general=True)
                                   for _ in range(args.repeat)])
    ref, ref_wall = _best([_fps2(rec, args.frames, general=True, numpy_reference=True)
                           for _ in range(args.repeat)])
    batch = batch_fps(rec, args.repeat)
    print(f"\nwhole method, {args.frames} frames, one core (frames per CPU second, best of "
          f"{args.repeat}; wall clock in brackets):")
    print(f"  streaming, MagShieldStream.step (compiled path) {fast:8.0f}  ({fast_wall:.0f})")
    print(f"  streaming, step_general (Python layers)         {general:8.0f}  ({general_wall:.0f})"
          f"   fast / general = {fast / general:.2f}x")
    print(f"  streaming, numpy reference (MAGSHIELD_NUMPY=1)   {ref:8.0f}  ({ref_wall:.0f})"
          f"   fast / numpy = {fast / ref:.2f}x")
    print(f"  batch, run_method(rec, 'magshield')             {batch:8.0f}"
          f"   streaming / batch = {fast / batch:.2f}x")
    sp = split(rec, args.frames)
    print("\nwhere a streaming frame's time goes (CPU us per frame, stages timed around their "
          "calls):")
    for k, v in sp.items():
        print(f"  {k:28s} {v:7.1f}")
    print(f"\nLSTM step alone, tight loop (weights warm): {lstm_alone(rec):.1f} us")
    f16, f16_wall = _best([_fps2(rec, args.frames, weights="float16")
                           for _ in range(args.repeat)])
    print(f"\nstream_weights='float16': streaming {f16:.0f} frames/s ({f16_wall:.0f} wall) "
          f"({f16 / fast:.2f}x float32); LSTM alone {lstm_alone(rec, weights='float16'):.1f} us")
    sp16 = split(rec, args.frames, "float16")
    print("  split: " + ", ".join(f"{k} {v:.1f}" for k, v in sp16.items()))
    gaps = gaps_to_batch(rec, args.frames)
    print("largest difference of the predicted angles, rad: "
          + ", ".join(f"{k} {v:.1e}" for k, v in gaps.items()))
    print(f"load average after: {_load()}")
    print(f"target >= 5000 frames/s: float32 {'met' if fast >= 5000 else 'MISSED'} "
          f"({fast:.0f}), float16 weights {'met' if f16 >= 5000 else 'MISSED'} ({f16:.0f})")


if __name__ == "__main__":
    main()
