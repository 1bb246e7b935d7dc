"""Summarise one magnetic scene and draw its disturbance map (top view, PNG).

Prints the scene's description, its Earth field, every source (type, label, position, dipole
moment or current) and the strongest disturbance at ankle (0.1 m), hip (0.9 m) and head (1.7 m)
height: the largest | |m| - 1 | (|m| = |B| / |B_earth|) and the largest heading deviation of the
horizontal field, with where they occur. With --png it draws, per height, the norm ratio |m|
(top row, log colour scale around 1) and the heading deviation in degrees (bottom row), seen
from above, with the sources marked; white cells are within the clearance of a source.

  magshield scene office --png office.png --clip walk_turns   # with the walk drawn on top
  magshield scene rebar_floor --png rebar.png --heights 0.1 0.4 1.0 --step-m 0.05
  magshield scene my_rooms/lab.toml             # any scene file, not only the shipped ones
  magshield scene office --toml                 # the scene as TOML (generators kept compact)
"""

from __future__ import annotations

import argparse
from pathlib import Path

from magshield.interface import argtypes


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("name", help="scene name (see 'magshield scenes') or a .toml path")
    parser.add_argument("--png", type=Path, metavar="OUT.png", help="write the top-view map")
    parser.add_argument("--heights", type=argtypes.finite_float,
                        nargs="+", default=None, metavar="Z",
                        help="heights above the floor, m (default: 0.1 0.9 1.7)")
    parser.add_argument("--step-m", type=argtypes.positive_float, default=0.05,
                        help="grid step of the map and the search, m (default 0.05)")
    parser.add_argument("--toml", action="store_true", help="print the scene as TOML and stop")
    parser.add_argument("--max-sources", type=argtypes.nonneg_int, default=40,
                        help="list at most this many sources (default 40)")
    parser.add_argument("--full-room", action="store_true",
                        help="map the whole room (default: the part where the field departs)")
    parser.add_argument("--clip", metavar="NAME", default=None,
                        help="draw this built-in clip's root path on the map (e.g. walk_turns)")


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from magshield.constants import EPS_MAG, TRUE_DISTURBED_ANGLE_DEG
    from magshield.interface.outputs import prepare_outputs
    from magshield.sim.scenes import SUMMARY_HEIGHTS_M, SceneError, load_scene

    prepare_outputs("scene", [("--png", args.png)],
                    inputs=[args.name] if Path(args.name).is_file() else [])
    try:
        s = load_scene(args.name)
    except SceneError as e:
        print(f"error: {e}")
        return 2
    if args.toml:
        print(s.to_toml(), end="")
        return 0
    heights = tuple(args.heights) if args.heights else SUMMARY_HEIGHTS_M
    if not args.step_m > 0:
        print(f"error: --step-m must be > 0, got {args.step_m}")
        return 2
    lo, hi = s.room_bounds_m
    # Keep the map at a few hundred thousand cells: coarser steps for big rooms.
    step = max(args.step_m, float(np.sqrt((hi[0] - lo[0]) * (hi[1] - lo[1]) / 250_000)))

    e = s.earth_field_W
    print(f"scene {s.name}  ({s.path or 'built in memory'})")
    print(f"room {' x '.join(f'{v:g}' for v in s.room_size_m)} m (floor centre at the origin)")
    print(f"earth {s.earth_magnitude_T * 1e6:g} uT, inclination {s.inclination_deg:g} deg, "
          f"declination {s.declination_deg:g} deg -> B_W = {np.round(e * 1e6, 2).tolist()} uT")
    print()
    print(s.description.strip())
    print()
    print(f"{len(s.sources)} source(s)"
          + (f" ({len(s.sources) - len(s.explicit_sources)} from {len(s.generators)} "
             f"generator(s))" if s.generators else "") + ":")
    for src in s.explicit_sources[: args.max_sources]:
        print("  " + src.describe())
    if len(s.explicit_sources) > args.max_sources:
        print(f"  ... and {len(s.explicit_sources) - args.max_sources} more")
    for g in s.generators:
        made = g.expand()
        m = np.array([d.moment_Am2 for d in made])
        print(f"  {g.type:14s} {g.label or '(no label)'!s:28s} {len(made)} dipoles, mean |m| "
              f"{np.linalg.norm(m, axis=1).mean():.2f} A m^2")
    print()
    rows = s.height_summary(heights, step)
    print(f"strongest disturbance (grid step {step:.3g} m):")
    for r in rows:
        x, y = r["max_norm_dev_at_m"]
        hx, hy = r["max_heading_dev_at_m"]
        print(f"  z = {r['height_m']:.2f} m: max | |m| - 1 | = {r['max_norm_dev']:.3g} at "
              f"({x:.2f}, {y:.2f}); max |heading dev| = {r['max_heading_dev_deg']:.1f} deg at "
              f"({hx:.2f}, {hy:.2f}); | |m| - 1 | > {EPS_MAG:g} on "
              f"{100 * r['frac_norm_over_eps']:.1f} % and heading > {TRUE_DISTURBED_ANGLE_DEG:g} "
              f"deg on {100 * r['frac_heading_over_tol']:.1f} % of the floor")
    if args.png:
        path_xy = None
        if args.clip:
            from magshield.sim.clip import ClipError
            from magshield.sim.clips import load_clip

            try:
                path_xy = load_clip(args.clip, scene=s).trans[:, :2]  # session: in this room
            except (ClipError, ValueError, OSError) as e:
                print(f"error: --clip {args.clip!r}: {e}")
                return 2
        path = draw_map(s, heights, step, args.png, full_room=args.full_room, path_xy=path_xy,
                        path_label=args.clip or "")
        print(f"\nwrote {path}")
    return 0


def _view_box(scene, maps: list[dict], margin_m: float = 0.6) -> tuple[float, float, float, float]:
    """The part of the room where the field departs visibly from the Earth's (plus a margin)."""
    import numpy as np

    lo, hi = scene.room_bounds_m
    mask = np.zeros_like(maps[0]["near"])
    for d in maps:
        mask |= d["near"] | (np.abs(d["norm_ratio"] - 1.0) > 0.02)
        mask |= np.abs(np.degrees(d["heading_dev"])) > 2.0
    if not mask.any() or mask.mean() > 0.5:
        return lo[0], hi[0], lo[1], hi[1]
    X, Y = np.meshgrid(maps[0]["x"], maps[0]["y"])
    return (max(lo[0], X[mask].min() - margin_m), min(hi[0], X[mask].max() + margin_m),
            max(lo[1], Y[mask].min() - margin_m), min(hi[1], Y[mask].max() + margin_m))


def draw_map(scene, heights, step_m: float, out: Path, *, full_room: bool = False,
             path_xy=None, path_label: str = "") -> Path:
    """Top-view PNG: |m| (log colour) and heading deviation (deg) per height, sources marked.

    Shows the part of the room where the field departs from the Earth's (``full_room``: all of
    it); ``path_xy`` (N, 2) m, e.g. a clip's root path, is drawn on top.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.colors import LogNorm, TwoSlopeNorm

    lo, hi = scene.room_bounds_m
    maps = [scene.deviation_map(float(z), step_m) for z in heights]
    x0, x1, y0, y1 = (lo[0], hi[0], lo[1], hi[1]) if full_room else _view_box(scene, maps)
    if path_xy is not None:
        pxy = np.asarray(path_xy, dtype=float).reshape(-1, 2)
        pmin, pmax = pxy.min(0) - 0.3, pxy.max(0) + 0.3
        x0, x1 = max(lo[0], min(x0, pmin[0])), min(hi[0], max(x1, pmax[0]))
        y0, y1 = max(lo[1], min(y0, pmin[1])), min(hi[1], max(y1, pmax[1]))
    n = len(heights)
    aspect = (y1 - y0) / max(x1 - x0, 1e-9)
    panel_w = 4.0
    panel_h = float(np.clip(panel_w * aspect, 2.0, 9.0))
    fig, axes = plt.subplots(2, n, figsize=(panel_w * n + 1.6, 2 * panel_h + 1.2), squeeze=False,
                             constrained_layout=True)
    extent = (lo[0], hi[0], lo[1], hi[1])
    # Wires are drawn as lines; everything else as a marker at its centre.
    centers = np.array([src.center_W for src in scene.sources
                        if getattr(src, "vertices_m", None) is None]).reshape(-1, 3)
    im0 = im1 = None
    for j, (z, d) in enumerate(zip(heights, maps, strict=True)):
        ratio = np.clip(d["norm_ratio"], 0.25, 4.0)
        head = np.degrees(d["heading_dev"])
        im0 = axes[0, j].imshow(ratio, origin="lower", extent=extent, cmap="RdBu_r",
                                norm=LogNorm(vmin=0.5, vmax=2.0), interpolation="nearest")
        im1 = axes[1, j].imshow(head, origin="lower", extent=extent, cmap="PuOr_r",
                                norm=TwoSlopeNorm(vcenter=0.0, vmin=-45.0, vmax=45.0),
                                interpolation="nearest")
        axes[0, j].set_title(f"|m| at z = {z:g} m", fontsize=10)
        axes[1, j].set_title(f"heading deviation at z = {z:g} m", fontsize=10)
        for ax in axes[:, j]:
            for src in scene.sources:
                if getattr(src, "vertices_m", None) is not None:
                    v = np.asarray(src.vertices_m)
                    ax.plot(v[:, 0], v[:, 1], "-", color="k", lw=0.8)
            if len(centers):
                many = len(scene.sources) > 60
                ax.scatter(centers[:, 0], centers[:, 1], s=3 if many else 16, c="k",
                           marker="o" if many else "x", linewidths=0.8)
            if path_xy is not None:
                ax.plot(pxy[:, 0], pxy[:, 1], "-", color="tab:green", lw=0.8, alpha=0.8,
                        label=path_label or "path")
            ax.set_xlim(x0, x1)
            ax.set_ylim(y0, y1)
            ax.set_aspect("equal")
            ax.set_xlabel("x (m)")
            ax.set_ylabel("y (m)")
        if j == 0 and path_xy is not None:
            axes[0, 0].legend(loc="upper right", fontsize=7)
    if len(scene.explicit_sources) <= 24:  # name the sources once, where they do not crowd
        for src in scene.explicit_sources:
            c = src.center_W
            wire = getattr(src, "vertices_m", None) is not None
            if src.label and not wire and x0 <= c[0] <= x1 and y0 <= c[1] <= y1:
                axes[0, 0].annotate(src.label, (c[0], c[1]), fontsize=5, xytext=(2, 2),
                                    textcoords="offset points")
    fig.colorbar(im0, ax=axes[0, :].tolist(), shrink=0.9,
                 label="|m| = |B| / |B_earth| (log scale; 1 = Earth)")
    fig.colorbar(im1, ax=axes[1, :].tolist(), shrink=0.9,
                 label="heading deviation, deg (+ = counter-clockwise)")
    fig.suptitle(f"scene {scene.name}: deviation from the Earth field, seen from above "
                 f"(x = sources; white = at a source)", fontsize=11)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out
