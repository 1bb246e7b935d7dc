"""Field and synthesis speed, plus how disturbed the default random rooms are. Prints figures.

  python bench/bench_fields.py            # all three parts, one core
  python bench/bench_fields.py --quick    # fewer repeats and rooms

1. Field: a 10-source scene (3 cuboids, 2 cylinders, a sphere, 2 dipoles, a loop, a wire) at
   6 IMUs over 10 min at 100 Hz = 360 000 positions, one ``Scene.field_W`` call. Target: < 2 s
   on one core. The peer in the same run is magpylib on every source (``far_field_ratio=inf``).
2. Synthesis: ``magshield.sim.simulate.simulate`` of a 60 s walk_turns clip through a 10-source
   random room (consumer sensor); real-time factor = clip duration / wall time. Target: >= 200x.
   Prints "n/a" while the simulator is not installed.
3. Random rooms (defaults): the share of IMU-like samples more than 5 % / 15 % off in norm,
   over 40 rooms, with the walk path given and without (the figures quoted in random_room.py).
"""

from __future__ import annotations

import os

# One core, as the target says (set before numpy loads its BLAS).
for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
from _timing import best_of  # noqa: E402  (bench/ is on sys.path when run as a script)

from magshield.sim.fields import (  # noqa: E402
    CuboidSource,
    CylinderSource,
    DipoleSource,
    LoopSource,
    SphereSource,
    WireSource,
)
from magshield.sim.random_room import RandomRoomParams, random_room  # noqa: E402
from magshield.sim.scenes import Scene  # noqa: E402


def ten_source_scene() -> Scene:
    """Ten sources of every type around a 3 m walk area (none closer than 0.35 m to it)."""
    srcs = (
        CuboidSource(label="speaker", position_m=(3.4, 0.5, 0.8), dimension_m=(0.06, 0.06, 0.03),
                     polarization_T=(0.0, 0.0, 0.4), orientation_deg=(90.0, 0.0, 20.0)),
        CuboidSource(label="laptop", position_m=(-3.5, 1.0, 0.75), dimension_m=(0.02, 0.01, 0.004),
                     polarization_T=(1.2, 0.0, 0.0)),
        CuboidSource(label="bar magnet", position_m=(1.0, 3.5, 1.2),
                     dimension_m=(0.1, 0.01, 0.01), polarization_T=(1.2, 0.0, 0.0)),
        CylinderSource(label="subwoofer", position_m=(-2.0, -3.5, 0.3), diameter_m=0.1,
                       height_m=0.02, polarization_T=(0.0, 0.0, 0.3)),
        CylinderSource(label="motor", position_m=(3.5, -2.0, 1.0), diameter_m=0.03,
                       height_m=0.02, polarization_T=(1.2, 0.0, 0.0),
                       orientation_deg=(0.0, 45.0, 0.0)),
        SphereSource(label="ball", position_m=(-1.0, 3.6, 1.5), diameter_m=0.03,
                     polarization_T=(0.0, 1.3, 0.0)),
        DipoleSource(label="fridge", position_m=(-3.8, -1.5, 0.9), moment_Am2=(8.0, 2.0, -13.0),
                     radius_m=0.3),
        DipoleSource(label="cabinet", position_m=(2.0, -3.6, 0.7), moment_Am2=(5.0, 0.0, -8.7),
                     radius_m=0.2),
        LoopSource(label="coil", position_m=(0.0, -3.7, 1.0), diameter_m=0.3, current_A=10.0,
                   orientation_deg=(90.0, 0.0, 0.0)),
        WireSource(label="cable", vertices_m=((-5.0, 4.0, -0.2), (5.0, 4.0, -0.2)),
                   current_A=50.0),
    )
    return Scene(name="bench10", room_size_m=(10.0, 9.0, 3.0), sources=srcs)


def imu_like_positions(n_frames: int, rng: np.random.Generator) -> np.ndarray:
    """(n_frames, 6, 3) positions of six IMUs walking a wiggly loop inside |x|, |y| < 3 m."""
    t = np.arange(n_frames) / 100.0
    a = 2 * math.pi * t / 20.0
    root = np.stack([2.5 * np.cos(a) + 0.2 * np.sin(7 * a), 2.5 * np.sin(a), 0.95 + 0 * a], -1)
    offsets = np.array([[0.25, 0, 0.0], [-0.25, 0, 0.0], [0.1, 0, -0.55], [-0.1, 0, -0.55],
                        [0, 0, 0.7], [0, 0, 0.0]])
    swing = 0.15 * np.sin(2 * math.pi * t)[:, None, None] * np.array([0, 1, 0])
    return root[:, None, :] + offsets[None] + swing * rng.choice([-1, 1], size=(1, 6, 1))


def bench_field(repeats: int) -> None:
    scene = ten_source_scene()
    p = imu_like_positions(60_000, np.random.default_rng(0))  # 10 min at 100 Hz, 6 IMUs
    assert not scene.field_W_masked(p)[1].any()
    fast = best_of(lambda: scene.field_W(p), repeats)
    exact = best_of(lambda: scene.field_W(p, far_field_ratio=math.inf), max(1, repeats // 2))
    B_fast = scene.field_W(p)
    B_exact = scene.field_W(p, far_field_ratio=math.inf)
    err_uT = float(np.max(np.linalg.norm(B_fast - B_exact, axis=-1))) * 1e6
    print(f"field, 10 sources x {p.size // 3} positions (6 IMUs, 10 min at 100 Hz), one core:")
    print(f"  Scene.field_W (dipole far field beyond 20 radii): {fast:.3f} s   "
          f"[target < 2 s: {'PASS' if fast < 2 else 'FAIL'}]")
    print(f"  magpylib on every source (peer):                  {exact:.3f} s   "
          f"-> {exact / fast:.1f}x faster; max difference {err_uT:.4f} uT")


def bench_synthesis(duration_s: float) -> None:
    try:
        from magshield.sim.clips import make_clip
        from magshield.sim.simulate import simulate
    except ImportError as e:
        print(f"synthesis: n/a ({e})")
        return
    clip = make_clip("walk_turns", duration_s=duration_s)
    scene = random_room(1, RandomRoomParams(count=(10, 10)), walk_path_W=clip.trans)
    simulate(make_clip("walk_turns", duration_s=4.0), scene=scene, sensor="consumer")  # warm-up
    t0 = time.perf_counter()
    rec = simulate(clip, scene=scene, sensor="consumer", seed=0)
    wall = time.perf_counter() - t0
    dur = float(rec.t[-1] - rec.t[0])
    rtf = dur / wall
    print(f"synthesis, simulate() of a {dur:.0f} s walk_turns clip through a 10-source room "
          f"(consumer sensor), one core:")
    print(f"  {wall:.3f} s wall -> {rtf:.0f}x real time   [target >= 200x: "
          f"{'PASS' if rtf >= 200 else 'FAIL'}]")


def bench_rooms(n_rooms: int) -> None:
    rng = np.random.default_rng(0)
    out = {}
    for mode in ("path", "disc"):
        f5, f15 = [], []
        for seed in range(n_rooms):
            if mode == "path":
                t = np.linspace(-7.5, 7.5, 1500)
                ang = rng.uniform(0, np.pi)
                root = np.stack([t * np.cos(ang), t * np.sin(ang), np.full_like(t, 0.95)], -1)
                s = random_room(seed, walk_path_W=root)
                idx = rng.integers(len(t), size=3000)
                p = root[idx] + rng.uniform([-0.3, -0.3, -0.85], [0.3, 0.3, 0.8], (3000, 3))
            else:
                s = random_room(seed)
                r = 3.0 * np.sqrt(rng.random(3000))
                a = rng.uniform(0, 2 * np.pi, 3000)
                p = np.stack([r * np.cos(a), r * np.sin(a), rng.uniform(0.1, 1.8, 3000)], -1)
            dev = np.abs(s.disturbance(p)["true_norm_ratio"] - 1)
            f5.append(np.mean(dev > 0.05))
            f15.append(np.mean(dev > 0.15))
        out[mode] = (np.array(f5), np.array(f15))
    print(f"random rooms (defaults), {n_rooms} rooms x 3000 IMU-like samples at 0.1 - 1.75 m:")
    for mode, label in (("path", "with walk_path_W (15 m path, samples within 0.3 m)"),
                        ("disc", "without a path (samples in the 3 m walk disc)")):
        f5, f15 = out[mode]
        print(f"  {label}:")
        print(f"    share > 5 %:  median {np.median(f5):.2f} (10th-90th pct of rooms "
              f"{np.percentile(f5, 10):.2f} - {np.percentile(f5, 90):.2f})")
        print(f"    share > 15 %: median {np.median(f15):.2f} (10th-90th pct of rooms "
              f"{np.percentile(f15, 10):.2f} - {np.percentile(f15, 90):.2f})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats and rooms")
    args = ap.parse_args()
    bench_field(repeats=2 if args.quick else 5)
    print()
    bench_synthesis(duration_s=30.0 if args.quick else 60.0)
    print()
    bench_rooms(n_rooms=10 if args.quick else 40)


if __name__ == "__main__":
    main()
