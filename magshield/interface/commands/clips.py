"""List the built-in procedural motion clips, or write them as AMASS .npz files.

Every clip is seeded and parameterised (speed, turn size, duration, ...), starts still, ramps in
smoothly and keeps its feet on the floor. Use a clip by name wherever a clip is asked for:

  magshield clips                                  # this table
  magshield clips --params jog                     # one clip's parameters and defaults
  magshield clips --write-amass out/clips          # every clip as an AMASS .npz (SMPL+H layout)
  magshield simulate --clip walk_turns --scene office --out rec.npz
  magshield simulate --clip ~/cmu/02_01_walk.bvh --out cmu_walk.npz

From Python: ``magshield.sim.clips.make_clip("jog", duration_s=30, speed_mps=3.0, seed=2)``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from magshield.constants import DEFAULT_RATE_HZ
from magshield.interface import argtypes


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--write-amass", metavar="DIR", type=Path,
                        help="write every built-in clip as DIR/NAME.npz (AMASS SMPL+H layout)")
    parser.add_argument("--params", metavar="NAME", help="print one clip's parameters as JSON")
    parser.add_argument("--seed", type=argtypes.seed, default=0,
                        help="seed for --write-amass (default 0)")
    parser.add_argument("--fps", type=argtypes.rate_hz, default=DEFAULT_RATE_HZ,
                        help="frame rate for --write-amass, Hz (default 100)")
    parser.add_argument("--duration-s", type=argtypes.positive_float, default=None,
                        help="duration for --write-amass, s (default: each clip's own)")


def run(args: argparse.Namespace) -> int:
    from magshield.sim.clip import ClipError
    from magshield.sim.clips import DEFAULT_CLIP, list_clips, make_clip, write_amass

    infos = list_clips()
    if args.params:
        match = [i for i in infos if i.name == args.params]
        if not match:
            print(f"error: unknown clip {args.params!r}; built-in clips: {[i.name for i in infos]}")
            return 2
        print(json.dumps({k: list(v) if isinstance(v, tuple) else v
                          for k, v in match[0].params.items()}, indent=2))
        return 0
    if args.write_amass:
        from magshield.interface.outputs import prepare_outputs

        out: Path = args.write_amass
        prepare_outputs("clips", folders=[("--write-amass", out)])
        for info in infos:
            try:
                clip = make_clip(info.name, duration_s=args.duration_s, seed=args.seed,
                                 fps=args.fps)
            except ClipError as e:
                print(f"error: {e}")
                return 2
            path = write_amass(clip, out / f"{info.name}.npz")
            print(f"wrote {path}  ({clip.num_frames} frames, {clip.duration_s:.1f} s "
                  f"at {clip.fps:g} Hz)")
        return 0
    w = max(len(i.name) for i in infos) + (len(" (default)"))
    print(f"{'clip':<{w}}  {'s':>4}  what it is / what it exercises")
    for i in infos:
        name = i.name + (" (default)" if i.name == DEFAULT_CLIP else "")
        print(f"{name:<{w}}  {i.duration_s:4.0f}  {i.description}")
        print(f"{'':<{w}}        exercises: {i.exercises}")
    print("\nuse: magshield simulate --clip NAME [--scene SCENE] --out rec.npz")
    print("     magshield clips --params NAME   (parameters; make_clip(NAME, **params) in Python)")
    print("     files work too: --clip path/to/amass.npz | path/to/cmu.bvh")
    return 0
