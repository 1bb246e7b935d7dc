"""Lean Recording files: size, what reading costs per consumer, the metric change, `run` speed.

    python bench/bench_recording.py                # 10 min office walk, consumer sensor
    python bench/bench_recording.py --minutes 2 --repeats 5

Simulates the recording once, writes it lean (the default, schema 3) and full (float64, every
array as simulated), then prints, best of ``--repeats``: both file sizes (target: <= 100 MB for
10 minutes), the time to read all keys / :data:`EVAL_KEYS` / :data:`METHOD_KEYS` (what ``magshield
run`` reads) against reading the full file whole (the old path), the largest change of any
scored metric between the full and the lean truth (``detector`` readings), and the marginal
throughput of ``magshield run --method detector`` (fresh processes, 10 min minus 1 min of data;
target: >= 1.5 M IMU-samples/s; ``--methods`` picks them, default detector and baseline) against
the same command reading every key of the full file, wall and CPU time (user + system; on a
shared machine the CPU figure is what a process with its own core gets).
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import tempfile  # noqa: E402
import warnings  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from _timing import best_of, cli_best, load_line  # noqa: E402  (bench/ is on sys.path)

#: ``magshield run`` through a wrapper that reads every key first (the pre-lean behaviour).
_RUN_ALL_KEYS = (
    "import sys, magshield.recording as R\n"
    "_load = R.Recording.load.__func__\n"
    "R.Recording.load = classmethod(lambda cls, p, require_truth=False, keys=None: "
    "_load(cls, p, require_truth))\n"
    "from magshield.interface.cli import main\n"
    "sys.exit(main(sys.argv[1:]))\n")


def _cli(argv: list[str], repeats: int, all_keys: bool = False) -> tuple[float, float]:
    """Best (wall, CPU) s of ``magshield ARGV`` in fresh processes (``all_keys``: the wrapper
    that reads every key first)."""
    return cli_best(argv, repeats,
                    ("-c", _RUN_ALL_KEYS) if all_keys else ("-m", "magshield.interface.cli"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--methods", default="detector,baseline",
                    help="comma-separated methods for 'magshield run'")
    args = ap.parse_args()

    from magshield.eval.metrics import evaluate, flatten_metrics
    from magshield.method.pipeline import run_method
    from magshield.recording import EVAL_KEYS, METHOD_KEYS, Recording
    from magshield.sim.clips import make_clip
    from magshield.sim.simulate import simulate

    warnings.simplefilter("ignore")  # the long walk leaves the office: not what is measured
    with tempfile.TemporaryDirectory() as d:
        paths = {}
        for minutes in (1.0, args.minutes):
            rec = simulate(make_clip("walk_turns", duration_s=60 * minutes, fps=100.0),
                           scene="office", sensor="consumer")
            paths[minutes] = {p: Path(d) / f"rec_{minutes:g}_{p}.npz" for p in ("lean", "full")}
            for p, path in paths[minutes].items():
                rec.save(path, precision=p)
        lean, full = paths[args.minutes]["lean"], paths[args.minutes]["full"]
        T = rec.num_frames
        mb = {p: paths[args.minutes][p].stat().st_size / 1e6 for p in ("lean", "full")}
        verdict = "meets" if mb["lean"] * 10 / args.minutes <= 100 else "MISSES"
        print(f"{args.minutes:g} min, {T} frames, office, consumer: lean {mb['lean']:.1f} MB, "
              f"full {mb['full']:.1f} MB ({mb['lean'] / mb['full']:.2f}; {verdict} <= 100 MB "
              "per 10 min)")

        t_full = best_of(lambda: Recording.load(full), args.repeats)
        print(f"read, best of {args.repeats} (full file, every key: {t_full:.3f} s):")
        for name, keys in (("lean, every key", None), ("lean, EVAL_KEYS", EVAL_KEYS),
                           ("lean, METHOD_KEYS (run)", METHOD_KEYS)):
            t = best_of(lambda k=keys: Recording.load(lean, keys=k), args.repeats)
            print(f"  {name:24s} {t:6.3f} s  = {t_full / t:5.1f}x faster")

        rd = run_method(Recording.load(lean, keys=METHOD_KEYS), "detector")
        a = flatten_metrics(evaluate(Recording.load(full), rd))
        b = flatten_metrics(evaluate(Recording.load(lean, keys=EVAL_KEYS), rd))
        diffs = {k: abs(a[k] - b[k]) for k in a
                 if isinstance(a[k], float) and np.isfinite(a[k]) and np.isfinite(b[k])}
        worst = max(diffs, key=diffs.get)
        print(f"metric change full -> lean truth (detector, {len(diffs)} metrics): largest "
              f"{diffs[worst]:.2e} ({worst} = {a[worst]:.4f})")

        out = str(Path(d) / "readings.npz")
        samples = (T - 6001) * 6  # the 1-minute recording has 6001 frames
        for method in args.methods.split(","):
            rows = []
            for label, key, all_keys in (("lean file, METHOD_KEYS", "lean", False),
                                         ("full file, every key", "full", True)):
                w = [_cli(["run", str(paths[m][key]), "--method", method, "--out", out],
                          args.repeats, all_keys) for m in (1.0, args.minutes)]
                rows.append((label, w, [samples / (w[1][i] - w[0][i]) / 1e6 for i in (0, 1)]))
            print(f"magshield run --method {method}, fresh process, best of {args.repeats}, "
                  f"marginal over {samples} IMU-samples, wall and CPU ({load_line()}):")
            for label, w, rate in rows:
                verdict = "meets" if max(rate) >= 1.5 else "MISSES"
                print(f"  {label:24s} 1 min {w[0][0]:5.2f} s, {args.minutes:g} min "
                      f"{w[1][0]:5.2f} s: {rate[0]:5.2f} M IMU-samples/s wall, {rate[1]:5.2f} M "
                      f"per CPU-s ({verdict} 1.5 M)")
            print(f"  lean / full: {rows[0][2][0] / rows[1][2][0]:.2f} wall, "
                  f"{rows[0][2][1] / rows[1][2][1]:.2f} CPU")


if __name__ == "__main__":
    main()
