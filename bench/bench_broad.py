"""BROAD benchmark: heading and total RMSE of our ESKF (k = 1 norm detector) against VQF.

Real single-IMU trials (../shared/data/broad, 285.7 Hz) with optical truth. Errors follow the
benchmark (q_e = q_est * conj(q_opt), RMSE over movement samples with truth, degrees); the
filter's frame is aligned to ENU by one constant heading per trial and method: the circular mean
of the heading of R_opt R_est^T over those samples (magshield.datasets.broad.heading_offset).
The magnetometer is normalised by its median norm over the first 5 s (undisturbed rest).

Rows: ``eskf paper`` (official noise figures, ESKFParams defaults), ``eskf robust`` (the
``robust`` preset; tuned on these undisturbed trials, so in-sample there) and ``vqf`` (vqf.VQF,
the full causal version with magnetic disturbance rejection, default parameters).
All trials run in one batch per configuration (padded with NaN rows, which the filter skips).

    python bench/bench_broad.py [--broad DIR] [--trials 02,07]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from magshield.datasets.broad import default_broad_dir, list_trials, load_trial, score
from magshield.method.eskf import eskf_batch
from magshield.method.peers import vqf_arrays


def run_eskf(trials, params):
    T = max(t.num_samples for t in trials)

    def pad(x):
        out = np.full((T, *x.shape[1:]), np.nan)
        out[: len(x)] = x
        return out

    acc = np.stack([pad(t.acc_S) for t in trials])[:, :, None]
    gyr = np.stack([pad(t.gyr_S) for t in trials])[:, :, None]
    mag = np.stack([pad(t.mag_S) for t in trials])[:, :, None]
    t = np.arange(T) / trials[0].rate_hz
    out = eskf_batch(acc, gyr, mag, t, params=params)
    return [out["R_GS"][i, : tr.num_samples, 0] for i, tr in enumerate(trials)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--broad", default=str(default_broad_dir()), help="folder with BROAD .hdf5")
    ap.add_argument("--trials", default=None, help="comma-separated trial number prefixes")
    args = ap.parse_args()
    paths = list_trials(args.broad)
    if args.trials:
        pre = tuple(args.trials.split(","))
        paths = [p for p in paths if p.stem.startswith(pre)]
    trials = [load_trial(p) for p in paths]
    rates = {round(t.rate_hz, 6) for t in trials}
    if len(rates) != 1:
        raise SystemExit(f"trials have different rates {rates}; run them separately")

    results: dict[str, list[dict]] = {}
    timing: dict[str, float] = {}
    for name, params in (("eskf paper", {}), ("eskf robust", {"preset": "robust"})):
        t0 = time.perf_counter()
        R = run_eskf(trials, params)
        timing[name] = time.perf_counter() - t0
        results[name] = [score(tr, r) for tr, r in zip(trials, R, strict=True)]
    t0 = time.perf_counter()
    results["vqf"] = [
        score(tr, vqf_arrays(tr.acc_S[:, None], tr.gyr_S[:, None], tr.mag_S[:, None], tr.t)
              ["R_GS"][:, 0]) for tr in trials]
    timing["vqf"] = time.perf_counter() - t0
    methods = list(results)

    head = f"{'trial':46s}" + "".join(f" | {m:>18s}" for m in methods)
    print("heading / total RMSE, degrees (movement samples, BROAD definitions)\n")
    print(head)
    print(f"{'':46s}" + "".join(f" | {'heading  total':>18s}" for _ in methods))
    print("-" * len(head))
    for group, dist in (("undisturbed", False), ("disturbed", True)):
        idx = [i for i, t in enumerate(trials) if t.disturbed == dist]
        if not idx:
            continue
        for i in idx:
            row = f"{trials[i].name:46s}"
            for m in methods:
                r = results[m][i]
                row += f" | {r['heading_rmse_deg']:8.2f} {r['total_rmse_deg']:8.2f}"
            print(row)
        row = f"{'mean ' + group + f' ({len(idx)} trials)':46s}"
        means = {}
        for m in methods:
            h = np.mean([results[m][i]["heading_rmse_deg"] for i in idx])
            tt = np.mean([results[m][i]["total_rmse_deg"] for i in idx])
            means[m] = (h, tt)
            row += f" | {h:8.2f} {tt:8.2f}"
        print(row)
        vh, vt = means["vqf"]
        ratios = ", ".join(f"{m}: heading {means[m][0] / vh:.2f}x, total {means[m][1] / vt:.2f}x"
                           for m in methods if m != "vqf")
        print(f"{'  ratio to vqf':46s}   {ratios}")
        print("-" * len(head))
    n = sum(t.num_samples for t in trials)
    print("run time: " + ", ".join(f"{m} {timing[m]:.1f} s" for m in methods)
          + f" for {len(trials)} trials, {n} samples (eskf: all trials batched per time step)")


if __name__ == "__main__":
    main()
