"""Run a scenario suite (magshield/suites/NAME.toml or a path) and write results and a report.

Each scenario (scene x clip x sensor preset x seed, plus any transform such as dropped samples
or a magnetised sensor) is simulated once; every method of the suite runs on it; the metrics
compare each method's readings with the truth. Work is cached under OUT/cache by a hash of its
inputs and of the code, so running the same suite again only computes what changed.

Examples:
  magshield bench clean                           # non-regression on undisturbed scenes
  magshield bench ablation --out out/ablation --workers 2
  magshield bench stress --rrd out/stress/rrd     # also one .rrd per scenario
  magshield bench my_suite.toml --list            # show the scenarios, run nothing
  magshield bench ablation --backend ray --address auto --cache /shared/cache   # on a Ray cluster

Output in OUT (default out/SUITE): results.csv and results.json (one row per scenario and
method), report.md (tables) and plots/*.png (heading error over time, error distributions).
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from magshield.interface import argtypes


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("suite", help="suite name (magshield/suites/NAME.toml: ablation, clean, "
                        "stress) or a path to a suite .toml")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default out/SUITE)")
    parser.add_argument("--workers", type=argtypes.positive_int, default=None,
                        help="parallel processes (default: one per CPU, at most one per scenario)")
    parser.add_argument("--cache", type=Path, default=None,
                        help="cache folder (default OUT/cache); share it between output folders")
    parser.add_argument("--rrd", type=Path, default=None, metavar="DIR",
                        help="also write one rerun recording per scenario into DIR")
    parser.add_argument("--list", action="store_true", help="list the scenarios and exit")
    parser.add_argument("--quiet", action="store_true", help="no progress bar, no table")
    parser.add_argument("--backend", choices=("local", "ray"), default="local",
                        help="local processes (default) or Ray tasks (pip install "
                             "'magshield[ray]'; on a cluster --cache must be a shared folder)")
    parser.add_argument("--address", default=None,
                        help="Ray cluster to join (auto, ray://HOST:10001); default: a local "
                             "instance")


def run(args: argparse.Namespace) -> int:
    from magshield.eval.report import COLUMNS, format_table, mean_by, write_outputs
    from magshield.eval.suite import SuiteError, load_suite, run_suite

    try:
        suite = load_suite(args.suite)
    except SuiteError as e:
        print(f"magshield bench: {e}", file=sys.stderr)
        return 2
    if args.list:
        print(f"suite {suite.name}: {len(suite.scenarios)} scenarios x methods "
              f"{', '.join(suite.methods)}")
        for sc in suite.scenarios:
            print(f"  {sc.id}")
        return 0
    from magshield.interface.outputs import prepare_outputs

    out = args.out or Path("out") / suite.name
    prepare_outputs("bench", folders=[("--out", out), ("--rrd", args.rrd),
                                      ("--cache", args.cache)])
    result = run_suite(suite, out, workers=args.workers, cache_dir=args.cache,
                       show_progress=None if not args.quiet else False,
                       backend=args.backend, address=args.address)
    parts = ["magshield", "bench", args.suite, "--out", str(out)]
    if args.workers is not None:
        parts += ["--workers", str(args.workers)]
    if args.cache is not None:
        parts += ["--cache", str(args.cache)]
    command = " ".join(shlex.quote(p) for p in parts)
    paths = write_outputs(result, out, command=command)
    if args.rrd is not None:
        write_rrds(result, args.rrd)
    st = result.stats
    if not args.quiet:
        ok = [r for r in result.rows if r.get("status") == "ok"]
        cols = ["heading_rmse_deg", "heading_rmse_dist_deg", "heading_rmse_undist_deg",
                "leaf_root_yaw_mae_deg", "detector_precision", "detector_recall"]
        print(format_table(mean_by(ok, ["method"], cols), ["method", "n", *cols],
                           ["method", "n", *[COLUMNS[c] for c in cols]], markdown=False))
        skipped = sorted({f"{r['method']}: {r['status']}" for r in result.rows
                          if r.get("status") != "ok"})
        for s in skipped:
            print(f"  not scored: {s}")
    print(f"{st['scenarios']} scenarios ({st['cached_scenarios']} fully cached): simulated "
          f"{st['simulated']}, method runs {st['methods_run']}, evaluated {st['evaluated']}, "
          f"failed {st['failed']}")
    print(f"report: {paths['report']}  rows: {paths['csv']}")
    for sid, msg in result.errors.items():
        print(f"  scenario {sid}: {msg}", file=sys.stderr)
    failed = sorted({r["method"] for r in result.rows if r.get("status") != "ok"})
    if result.errors or failed:
        print(f"magshield bench: failed: {len(result.errors)} of {st['scenarios']} scenario(s) "
              f"failed, method(s) not scored somewhere: {failed or 'none'}", file=sys.stderr)
        return 1
    return 0


def write_rrds(result, folder: Path) -> list[Path]:
    """One .rrd per scenario with every method that produced readings."""
    from magshield.interface.rerun_log import log_recording

    written = []
    for sc in result.suite.scenarios:
        if sc.id in result.errors:
            continue
        rec = result.recording(sc)
        rds = {m: r for m in result.suite.methods if (r := result.readings(sc, m)) is not None}
        written.append(log_recording(rec, folder / f"{sc.id}.rrd", readings=rds,
                                     scene=sc.scene, name=sc.id))
    print(f"rerun recordings: {folder} ({len(written)} files; open one with magshield view)")
    return written
