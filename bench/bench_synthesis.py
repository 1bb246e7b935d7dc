"""Synthesis speed: six IMUs at 100 Hz with the Earth field, from clip to Recording, one core.

Target (issue 2): at least 500x real time, i.e. 10 min of motion in 1.2 s or less.

    python bench/bench_synthesis.py                  # 10 min, default clip, ideal + consumer
    python bench/bench_synthesis.py --minutes 2 --repeats 5

Prints the wall time of each stage (clip resampling is not needed: the clip is generated at the
sensor rate; generating the clip itself is reported separately) and the real-time factor of the
whole ``simulate()`` call. Thread pools are pinned to one thread before numpy is imported.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402


def _fallback_clip(duration_s: float, fps: float):
    """A smooth turning walk-like motion (used only when the built-in clips are unavailable)."""
    from magshield.constants import NUM_JOINTS
    from magshield.rotations import quat_multiply, rotvec_to_quat
    from magshield.sim.clip import MotionClip

    t = np.arange(int(duration_s * fps) + 1) / fps
    w = 2 * np.pi * 0.9
    rv = np.zeros((t.size, NUM_JOINTS, 3))
    rv[:, 1, 0], rv[:, 2, 0] = -0.4 * np.sin(w * t), 0.4 * np.sin(w * t)
    rv[:, 4, 0], rv[:, 5, 0] = 0.5 * (1 - np.cos(w * t)), 0.5 * (1 + np.cos(w * t))
    rv[:, 16, 2], rv[:, 17, 2] = -1.2 + 0.3 * np.sin(w * t), 1.2 + 0.3 * np.sin(w * t)
    rv[:, 18, 1], rv[:, 19, 1] = -0.6 - 0.3 * np.sin(w * t), 0.6 - 0.3 * np.sin(w * t)
    q = rotvec_to_quat(rv)
    yaw = 0.3 * t
    up = rotvec_to_quat(np.array([np.pi / 2, 0, 0]))
    q[:, 0] = quat_multiply(rotvec_to_quat(yaw[:, None] * np.array([0, 0, 1.0])), up)
    trans = np.stack([np.cumsum(np.sin(yaw)) / fps, -np.cumsum(np.cos(yaw)) / fps,
                      0.9 + 0.02 * np.cos(2 * w * t)], -1)
    return MotionClip("bench_walk", q, trans, fps)


def _short_clips(n: int, rate_hz: float) -> None:
    """Training-data regime: n random 20 s clips, each in a fresh random room, consumer sensor."""
    if n <= 0:
        return
    try:
        from magshield.sim.clips import random_clip
        from magshield.sim.random_room import random_room
    except ImportError as e:
        print(f"short clips: skipped ({e})")
        return
    from magshield.sim.simulate import simulate

    rng = np.random.default_rng(0)
    clips = [random_clip(rng, 20.0) for _ in range(n)]
    rooms = [random_room(i) for i in range(n)]
    simulate(clips[0], scene=rooms[0], sensor="consumer", rate_hz=rate_hz)  # warm-up
    s = time.perf_counter()
    for i, (clip, room) in enumerate(zip(clips, rooms, strict=True)):
        simulate(clip, scene=room, sensor="consumer", rate_hz=rate_hz, seed=i,
                 perturb_placement=True)
    t = time.perf_counter() - s
    motion = sum(c.duration_s for c in clips)
    print(f"short clips: {n} x 20 s, random rooms, consumer, perturbed placement: "
          f"{1e3 * t / n:.0f} ms per clip, {motion / t:.0f}x real time "
          f"(clip and room generation not counted)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--rate-hz", type=float, default=100.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--short", type=int, default=20, help="number of 20 s clips (0: skip)")
    args = ap.parse_args()

    import mujoco

    from magshield.sim.humanoid import build_humanoid
    from magshield.sim.playback import central_qvel_qacc, differentiate_qpos, play, run_sensors
    from magshield.sim.simulate import simulate

    dur = 60.0 * args.minutes
    t0 = time.perf_counter()
    try:
        from magshield.sim.clips import DEFAULT_CLIP, make_clip

        clip = make_clip(DEFAULT_CLIP, duration_s=dur, seed=0, fps=args.rate_hz)
    except ImportError:
        clip = _fallback_clip(dur, args.rate_hz)
    t_clip = time.perf_counter() - t0
    T = clip.num_frames
    motion_s = clip.duration_s
    print(f"clip {clip.name!r}: {T} frames = {motion_s:.0f} s at {args.rate_hz:g} Hz "
          f"(generated in {t_clip:.2f} s, not counted below); mujoco {mujoco.__version__}")

    hum = build_humanoid()
    dt = 1.0 / clip.fps
    s0 = time.perf_counter()
    simulate(clip, sensor="ideal", rate_hz=args.rate_hz)
    t_cold = time.perf_counter() - s0

    def best(fn):
        times = []
        for _ in range(args.repeats):
            s = time.perf_counter()
            fn()
            times.append(time.perf_counter() - s)
        return min(times)

    qpos = hum.qpos_from_clip(clip.joint_q, clip.trans)
    qvel, qacc = central_qvel_qacc(differentiate_qpos(hum, qpos, dt), dt)
    rows = [
        ("build humanoid (MjSpec compile)", best(build_humanoid)),
        ("mj_differentiatePos + central differences",
         best(lambda: central_qvel_qacc(differentiate_qpos(hum, qpos, dt), dt))),
    ]
    t_mj = best(lambda: run_sensors(hum, qpos, qvel, qacc))
    rows.append((f"MuJoCo sensor loop ({1e6 * t_mj / T:.2f} us/frame)", t_mj))
    rows.append(("play() total (blocked)", best(lambda: play(hum, clip))))
    for sensor in ("ideal", "consumer"):
        rows.append((f"simulate(sensor={sensor!r}) total",
                     best(lambda s=sensor: simulate(clip, sensor=s, rate_hz=args.rate_hz))))
    rows.append(("simulate(ideal), first call in the process", t_cold))
    width = max(len(r[0]) for r in rows)
    print(f"best of {args.repeats} unless noted, one thread:")
    for name, t in rows:
        print(f"  {name:<{width}}  {t:7.3f} s  {motion_s / t:8.0f}x real time")
    _short_clips(args.short, args.rate_hz)
    t_best = rows[-3][1]
    for label, t in (("best", t_best), ("first call", t_cold)):
        verdict = "meets" if motion_s / t >= 500 else "MISSES"
        print(f"real-time factor, simulate(ideal) {label}: {motion_s / t:.0f}x ({verdict} the 500x "
              f"target; 10 min of motion in {600.0 * t / motion_s:.2f} s)")


if __name__ == "__main__":
    main()
