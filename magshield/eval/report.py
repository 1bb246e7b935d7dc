"""Suite output: results.csv / results.json (one row per scenario x method), report.md, PNG plots.

The markdown report has: a summary per method (mean over scenarios), heading RMSE per scene and
method, one table per scenario, per-IMU heading RMSE, what was skipped and why, the heading error
over time per method (one PNG per scenario, one panel per IMU, disturbed time shaded) and the
distribution of per-frame heading errors per scene (box plots).

Example::

    from magshield.eval.report import write_outputs, format_table
    paths = write_outputs(result, "out/ablation")      # result: magshield.eval.suite.SuiteResult
    print(format_table(result.rows, ["scenario", "method", "heading_rmse_deg"]))
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..constants import IMU_NAMES
from ..io import atomic_open, write_text
from .colors import method_styles

#: Summary columns and their short headers (angles in degrees, times in seconds).
COLUMNS: dict[str, str] = {
    "heading_rmse_deg": "heading RMSE",
    "heading_rmse_dist_deg": "heading RMSE dist.",
    "heading_rmse_undist_deg": "heading RMSE undist.",
    "heading_max_deg": "heading max",
    "inclination_rmse_deg": "incl. RMSE",
    "leaf_root_yaw_mae_deg": "leaf-root yaw MAE",
    "bone_total_mean_deg": "bone error",
    "detector_precision": "det. precision",
    "detector_recall": "det. recall",
    "detector_latency_s": "det. latency s",
    "recovery_mean_s": "recovery s",
    "not_recovered": "not recovered",
}
_ID_COLS = ("scenario", "name", "scene", "clip", "sensor", "seed", "duration_s", "transforms",
            "method", "status")


def _fmt(v: Any, digits: int = 2) -> str:
    if v is None:
        return "-"
    if isinstance(v, float | np.floating):
        return "-" if not math.isfinite(float(v)) else f"{float(v):.{digits}f}"
    return str(v)


def format_table(rows: Sequence[dict[str, Any]], columns: Sequence[str],
                 headers: Sequence[str] | None = None, markdown: bool = True) -> str:
    """A table of ``rows`` (dicts) over ``columns``; markdown pipes or aligned plain text."""
    headers = list(headers or [COLUMNS.get(c, c) for c in columns])
    body = [[_fmt(r.get(c)) for c in columns] for r in rows]
    if markdown:
        lines = ["| " + " | ".join(headers) + " |",
                 "|" + "|".join("---" if i == 0 else "---:" for i in range(len(headers))) + "|"]
        lines += ["| " + " | ".join(b) + " |" for b in body]
        return "\n".join(lines)
    widths = [max(len(h), *(len(b[i]) for b in body)) if body else len(h)
              for i, h in enumerate(headers)]
    fmt = lambda cells: "  ".join(  # noqa: E731
        c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths,
                                                                            strict=True)))
    return "\n".join([fmt(headers), fmt(["-" * w for w in widths]), *(fmt(b) for b in body)])


def mean_by(rows: Sequence[dict[str, Any]], keys: Sequence[str], columns: Sequence[str]
            ) -> list[dict[str, Any]]:
    """Group ok rows by ``keys``, average ``columns`` (NaNs ignored); first-seen order."""
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        if r.get("status") == "ok":
            groups.setdefault(tuple(r[k] for k in keys), []).append(r)
    out = []
    for gk, rs in groups.items():
        d: dict[str, Any] = dict(zip(keys, gk, strict=True))
        d["n"] = len(rs)
        for c in columns:
            vals = np.array([float(r.get(c, np.nan)) for r in rs], dtype=float)
            d[c] = float(np.nanmean(vals)) if np.any(np.isfinite(vals)) else float("nan")
        out.append(d)
    return out


# ---- files ------------------------------------------------------------------------------------


def write_rows(rows: Sequence[dict[str, Any]], out_dir: str | os.PathLike) -> tuple[Path, Path]:
    """results.csv and results.json: one row per (scenario, method), all metrics."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    keys: list[str] = [k for k in _ID_COLS if any(k in r for r in rows)]
    for r in rows:
        keys += [k for k in r if k not in keys]
    csv_path = out / "results.csv"
    with atomic_open(csv_path, "w") as f:  # atomic: a reader never sees half a table
        w = csv.DictWriter(f, fieldnames=keys, restval="")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if isinstance(v, float) and not math.isfinite(v) else v)
                        for k, v in r.items()})
    json_path = out / "results.json"
    clean = [{k: (None if isinstance(v, float) and not math.isfinite(v) else v)
              for k, v in r.items()} for r in rows]
    write_text(json_path, json.dumps(clean, indent=1))
    return csv_path, json_path


def load_series(path: Path) -> dict[str, np.ndarray]:
    """The per-frame series a suite stored for one (scenario, method): t, heading_deg, ..."""
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def plot_heading_over_time(series: dict[str, dict[str, np.ndarray]], title: str,
                           path: str | os.PathLike, colors: dict[str, Any] | None = None) -> Path:
    """One panel per IMU: each method's heading error (deg) over time, disturbed time shaded.

    series: method -> {"t": (T,), "heading_deg": (T, 6), "true_disturbed": (T, 6)}, in drawing
    order (the first is drawn widest, at the bottom; see :func:`..colors.method_styles`).
    colors: optional method -> matplotlib colour overrides.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    styles = method_styles(list(series))
    fig, axes = plt.subplots(len(IMU_NAMES), 1, figsize=(10, 1.55 * len(IMU_NAMES) + 1.1),
                             sharex=True)
    first = next(iter(series.values()))
    t = first["t"]
    for i, (ax, imu) in enumerate(zip(axes, IMU_NAMES, strict=True)):
        d = first["true_disturbed"][:, i]
        if d.any():
            ax.fill_between(t, 0, 1, where=d, transform=ax.get_xaxis_transform(),
                            color="0.86", step="mid", label="disturbed (truth)", zorder=1)
        for m, s in series.items():
            st = styles[m]
            c = (colors or {}).get(m) or st.mpl_color
            ax.plot(s["t"], s["heading_deg"][:, i], color=c, ls=st.dash, lw=st.width,
                    label=m, zorder=2 + st.order, solid_capstyle="butt")
        ax.set_ylabel(imu, rotation=0, ha="right", va="center", fontsize=11)
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=9)
    # One legend above the panels (inside a panel it hides the curves), disturbance entry first.
    handles, labels = [], []
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    fig.suptitle(title, fontsize=12)
    rows = -(-len(labels) // 6)  # at most 6 entries a row, the rows filled evenly
    fig.legend(handles, labels, loc="upper center", ncol=-(-len(labels) // rows), fontsize=10,
               bbox_to_anchor=(0.5, 0.965), frameon=False, handlelength=3.2)
    fig.supylabel("heading error |estimate - truth| per IMU (deg)", fontsize=11)
    axes[-1].set_xlabel("time (s)", fontsize=11)
    fig.tight_layout(rect=(0, 0, 1, 0.95 - 0.025 * rows))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(path, "wb") as f:
        fig.savefig(f, dpi=90, format=path.suffix.lstrip(".") or "png")
    plt.close(fig)
    return path


def plot_distributions(per_scene: dict[str, dict[str, np.ndarray]], path: str | os.PathLike
                       ) -> Path:
    """Box plots of per-frame heading error (deg, all IMUs pooled) per scene and method.

    per_scene: scene -> method -> 1-D array of errors.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenes = list(per_scene)
    styles = method_styles(list(dict.fromkeys(m for d in per_scene.values() for m in d)))
    ncols = min(4, len(scenes))
    nrows = -(-len(scenes) // ncols)
    n_methods = max(len(d) for d in per_scene.values())
    width = max(5.0, 0.55 * n_methods + 1.2)
    fig, axes = plt.subplots(nrows, ncols, figsize=(width * ncols, 3.8 * nrows + 0.4),
                             squeeze=False, sharey=True)
    for ax in axes.reshape(-1)[len(scenes):]:
        ax.set_visible(False)
    for ax, scene in zip(axes.reshape(-1), scenes, strict=False):
        methods = list(per_scene[scene])
        data = [per_scene[scene][m] for m in methods]
        bp = ax.boxplot(data, whis=(5, 95), showfliers=False, patch_artist=True,
                        medianprops={"color": "black", "lw": 1.8})
        for patch, m in zip(bp["boxes"], methods, strict=True):
            patch.set_facecolor(styles[m].mpl_color)
            patch.set_alpha(0.8)
        ax.set_xticks(range(1, len(methods) + 1), methods, rotation=30, ha="right",
                      fontsize=10)
        ax.set_title(f"scene {scene}", fontsize=11)
        ax.grid(alpha=0.3, axis="y")
        ax.tick_params(axis="y", labelsize=10)
    for row in axes:
        row[0].set_ylabel("heading error per frame (deg)", fontsize=11)
    fig.suptitle("box: quartiles, black line: median, whiskers: 5 and 95 % (all IMUs pooled)",
                 fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(path, "wb") as f:
        fig.savefig(f, dpi=90, format=path.suffix.lstrip(".") or "png")
    plt.close(fig)
    return path


#: The paper's ablation (table 2) on each base filter: baseline, + pose-aware detector,
#: + detector and corrector. The first entry of each chain is its baseline.
ABLATIONS: tuple[tuple[str, tuple[tuple[str, str], ...]], ...] = (
    ("default base", (("baseline", "baseline (k = 1)"), ("detector", "+ detector (k = 3)"),
                      ("magshield", "+ detector + corrector"))),
    ("paper's ESKF", (("eskf-paper", "baseline (k = 1)"),
                      ("eskf-paper-detector", "+ detector (k = 3)"))),
)
ABLATION = ABLATIONS[0][1]
_ABLATION_COLS = ("heading_rmse_deg", "heading_rmse_dist_deg", "leaf_root_yaw_mae_deg",
                  "bone_total_mean_deg")


def ablation_lines(summary: Sequence[dict[str, Any]]) -> list[str]:
    """The paper-style ablation on each base: each stage's mean errors and their change against
    that base's baseline (negative = better). A base whose baseline (or every other stage) did
    not run is left out; empty when none ran."""
    by = {r["method"]: r for r in summary}
    rows = []
    for base_name, chain in ABLATIONS:
        first = chain[0][0]
        if first not in by or not any(m in by for m, _ in chain[1:]):
            continue
        base = by[first]
        for m, label in chain:
            if m not in by:
                rows.append({"base": base_name, "stage": label, "method": m,
                             **{c: None for c in _ABLATION_COLS}})
                continue
            row: dict[str, Any] = {"base": base_name, "stage": label, "method": m}
            for c in _ABLATION_COLS:
                v, b = by[m].get(c), base.get(c)
                ok = v is not None and b is not None and math.isfinite(v) and math.isfinite(b) \
                    and b
                change = f" ({100 * (v - b) / b:+.0f} %)" if ok and m != first else ""
                row[c] = "-" if v is None or not math.isfinite(v) else f"{v:.2f}{change}"
            rows.append(row)
    if not rows:
        return []
    return ["### The paper's ablation at IMU level (change against each base's baseline)", "",
            format_table(rows, ["base", "stage", "method", *_ABLATION_COLS],
                         ["base", "stage", "method", *[COLUMNS[c] for c in _ABLATION_COLS]]), ""]


#: Pose-level columns and their headers (the paper's Table 2 metrics).
POSE_HEADERS: dict[str, str] = {
    "pose_sip_error_deg": "SIP error", "pose_angular_error_deg": "angular error",
    "pose_positional_error_cm": "positional error cm", "pose_jitter_km_s3": "jitter km/s^3",
}


def pose_lines(rows: Sequence[dict[str, Any]], poser: str | None) -> list[str]:
    """The pose-level table (means over scenarios) when the suite scored poses, else []."""
    cols = [c for c in POSE_HEADERS if any(c in r for r in rows)]
    if not cols:
        return []
    summary = mean_by(rows, ["method"], cols)
    return [f"## Pose level, through the poser `{poser}` (the paper's Table 2 metrics)", "",
            "Each method's readings are fed to the poser; its pose is scored against the joint "
            "truth after aligning the root (SIP error: hips and shoulders; angular and "
            "positional error: all 24 joints). The built-in poser is demo-grade "
            "(`docs/posers.md`): compare methods with it, not its figures with the paper's.",
            "", format_table(summary, ["method", "n", *cols],
                             ["method", "n", *[POSE_HEADERS[c] for c in cols]]), ""]


def write_report(result, out_dir: str | os.PathLike, max_time_plots: int = 12,
                 command: str | None = None) -> Path:
    """report.md with tables and PNG plots for a :class:`magshield.eval.suite.SuiteResult`."""
    out = Path(out_dir)
    plots = out / "plots"
    suite = result.suite
    rows = result.rows
    ok = [r for r in rows if r.get("status") == "ok"]
    cols = list(COLUMNS)
    lines = [f"# Suite `{suite.name}`", ""]
    if suite.description:
        lines += [suite.description, ""]
    st = result.stats
    lines += [
        f"{st['scenarios']} scenarios x {len(suite.methods)} methods "
        f"({', '.join(suite.methods)}); this run simulated {st['simulated']}, ran "
        f"{st['methods_run']} method runs and evaluated {st['evaluated']} (the rest came from "
        f"the cache).",
        "",
        "Angles in degrees, times in seconds. Heading / inclination errors are BROAD's "
        "(Laidig et al.) of each IMU's estimate mapped to W by the nominal `R_WG`, pooled over "
        "the six IMUs; `dist.` / `undist.` split frames by the truth's `true_disturbed`; "
        "`leaf-root yaw MAE` is the mean |leaf yaw error - root yaw error| the corrector targets; "
        "`bone error` is the total angle of the six instrumented segments; detector precision / "
        "recall count a frame as flagged when the method kept the magnetometer out.",
        "",
    ]
    if command:
        lines += ["Reproduce with:", "", "```bash", command, "```", ""]
    # Compare methods on the same scenarios: those every method completed.
    ran = {r["method"] for r in ok}
    complete = [sc.id for sc in suite.scenarios
                if {r["method"] for r in ok if r["scenario"] == sc.id} >= ran]
    common = [r for r in ok if r["scenario"] in set(complete)] if complete else ok
    lines += ["## Summary per method (mean over scenarios)", ""]
    left_out = [sc.id for sc in suite.scenarios if sc.id not in set(complete)]
    if complete and left_out:
        lines += [f"Over the {len(complete)} scenarios every method completed; left out "
                  f"(some method did not run, see below): {', '.join(left_out)}.", ""]
    summary = mean_by(common, ["method"], cols)
    lines += [format_table(summary, ["method", "n", *cols],
                           ["method", "n", *[COLUMNS[c] for c in cols]]), ""]
    lines += ablation_lines(summary)
    lines += pose_lines(common, getattr(suite, "metrics", {}).get("poser"))
    scenes = list(dict.fromkeys(r["scene"] for r in ok))
    if len(scenes) > 1 or len(suite.scenarios) > 1:
        lines += ["## Heading RMSE per scene", ""]
        by = {(r["scene"], r["method"]): r["heading_rmse_deg"]
              for r in mean_by(ok, ["scene", "method"], ["heading_rmse_deg"])}
        table = [{"scene": s, **{m: by.get((s, m)) for m in suite.methods}} for s in scenes]
        lines += [format_table(table, ["scene", *suite.methods]), ""]
    lines += ["## Per scenario", ""]
    short = ["method", "heading_rmse_deg", "heading_rmse_dist_deg", "heading_rmse_undist_deg",
             "heading_max_deg", "leaf_root_yaw_mae_deg", "detector_precision",
             "detector_recall", "recovery_mean_s", "not_recovered"]
    series_all: dict[str, dict[str, list[np.ndarray]]] = {}
    for k, sc in enumerate(suite.scenarios):
        srows = [r for r in rows if r["scenario"] == sc.id]
        tf = ", ".join(json.dumps(t, sort_keys=True) for t in sc.transforms)
        lines += [f"### {sc.id}", "",
                  f"scene `{srows[0]['scene']}`, clip `{srows[0]['clip']}`, sensor "
                  f"`{sc.sensor}`, seed {sc.seed}, "
                  + (f"{sc.duration_s:g} s" if sc.duration_s else "the clip's own length")
                  + (f", transforms: {tf}" if tf else ""), ""]
        okr = [r for r in srows if r["status"] == "ok"]
        if okr:
            frac = [f"{imu} {100 * okr[0].get(f'{imu}.disturbed_fraction', np.nan):.0f} %"
                    for imu in IMU_NAMES]
            lines += ["Disturbed time (truth): " + ", ".join(frac) + ".", ""]
            lines += [format_table(okr, short, ["method", *[COLUMNS[c] for c in short[1:]]]), ""]
            per_imu = [{"method": r["method"],
                        **{imu: r.get(f"{imu}.heading_rmse_deg") for imu in IMU_NAMES}}
                       for r in okr]
            lines += ["Heading RMSE per IMU:", "", format_table(per_imu, ["method", *IMU_NAMES]),
                      ""]
        for r in srows:
            if r["status"] != "ok":
                lines += [f"- `{r['method']}`: {r['status']}"]
        if any(r["status"] != "ok" for r in srows):
            lines += [""]
        ser = {m: load_series(result.series[(sc.id, m)]) for m in suite.methods
               if (sc.id, m) in result.series}
        for m, s in ser.items():
            series_all.setdefault(srows[0]["scene"], {}).setdefault(m, []).append(
                s["heading_deg"].reshape(-1))
        if ser and k < max_time_plots:
            png = plot_heading_over_time(ser, sc.id, plots / f"heading_{sc.id}.png")
            lines += [f"![heading error over time, {sc.id}](plots/{png.name})", ""]
    if series_all:
        png = plot_distributions(
            {s: {m: np.concatenate(v) for m, v in d.items()} for s, d in series_all.items()},
            plots / "distributions.png")
        lines += ["## Heading error distributions per scene", "",
                  f"![heading error distributions](plots/{png.name})", ""]
    if result.errors:
        lines += ["## Failed scenarios", ""]
        lines += [f"- `{sid}`: {msg}" for sid, msg in result.errors.items()] + [""]
    v = result.versions
    lines += ["## Versions", "", ", ".join(f"{k} `{v[k]}`" for k in sorted(v)), ""]
    path = out / "report.md"
    write_text(path, "\n".join(lines))
    return path


def write_outputs(result, out_dir: str | os.PathLike, command: str | None = None
                  ) -> dict[str, Path]:
    """results.csv, results.json, report.md (+ plots/) in ``out_dir``."""
    csv_path, json_path = write_rows(result.rows, out_dir)
    md = write_report(result, out_dir, command=command)
    return {"csv": csv_path, "json": json_path, "report": md}
