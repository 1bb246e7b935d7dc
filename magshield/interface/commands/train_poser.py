"""Train the built-in inertial poser on the bench's own synthesis.

Each clip (a built-in name, an AMASS .npz or a .bvh; folders are searched for both) is played
by the simulator in the clean scene with ideal sensors; the poser's inputs come from the true
bone orientations and the ideal accelerometers (free acceleration in the world frame), with a
small per-sequence heading and tilt perturbation and white acceleration noise so the network
does not rely on perfect readings; its targets are the true joint rotations relative to the
pelvis. Validation holds out whole motions. The checkpoint holds the weights, the config, the
feature normalisation and the training metrics.

'--preset shipped' is the recipe of the shipped demo-grade weights (bench/make_poser.sh calls
it): every built-in clip at several seeds and, when ../shared/data/cmu exists beside the
repository, its BVH clips; seeded.

examples:
  magshield train-poser --clips walk_turns jog boxing --out out/poser.pt --steps 300
  magshield train-poser --clips ~/amass/CMU --out out/poser_amass.pt --max-minutes 60
  magshield train-poser --preset shipped           # remake magshield/weights/poser.pt
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from magshield.interface import argtypes

#: The shipped recipe: clips (built-in names; "cmu" = ../shared/data/cmu when present), seeds,
#: seconds per sequence and the training settings.
POSER_PRESETS: dict[str, dict] = {
    "shipped": {"builtin": "all", "seeds": [0, 1, 2, 3, 4, 5], "duration_s": 40.0,
                "folders": ["cmu"],
                "train": {"steps": 700, "seq_len": 200, "batch_size": 48, "seed": 2025,
                          "eval_every": 50, "max_minutes": 30.0}},
}

_SHARED_CMU = Path(__file__).resolve().parents[3].parent / "shared" / "data" / "cmu"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--clips", nargs="*", default=[],
                   help="built-in clip names, AMASS .npz / .bvh files, or folders of them")
    p.add_argument("--preset", choices=sorted(POSER_PRESETS), help="the shipped recipe")
    p.add_argument("--out", help="checkpoint to write (.pt); with --preset shipped default: "
                   "the package weights magshield/weights/poser.pt")
    p.add_argument("--seeds", type=argtypes.seed, nargs="*", default=[0],
                   help="one sequence per seed and built-in clip (files are used once)")
    p.add_argument("--duration", type=argtypes.positive_float, default=40.0,
                   help="seconds per built-in sequence (files: their own length)")
    p.add_argument("--steps", type=argtypes.positive_int)
    p.add_argument("--max-minutes", type=argtypes.positive_float, dest="max_minutes")
    p.add_argument("--seed", type=argtypes.seed, help="training seed")
    p.add_argument("--hidden", type=argtypes.positive_int, help="LSTM width (default 128)")


def _files(folder: Path) -> list[Path]:
    return sorted([*folder.rglob("*.bvh"), *folder.rglob("*.npz")])


def pose_training_sequence(rec, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(features (T, 63) f32, targets (T, 23, 3, 3) f32) from a simulated Recording's truth."""
    from magshield.constants import GRAVITY_W, IMU_JOINTS
    from magshield.method.corrector.features import corrector_features
    from magshield.rotations import exp_so3

    tr = rec.truth
    joint_R = np.asarray(tr["true_joint_R_W"], float)
    R_WB = joint_R[:, list(IMU_JOINTS)]
    acc_W = np.einsum("tnij,tnj->tni", np.asarray(tr["true_R_WS"], float), rec.acc_S) + GRAVITY_W
    # Readings are never perfect: a small constant orientation error per IMU (mostly heading)
    # and white acceleration noise.
    err = rng.normal(scale=np.radians([0.7, 0.7, 2.0]), size=(6, 3))
    R_in = exp_so3(err)[None] @ R_WB
    acc_in = acc_W + rng.normal(scale=0.1, size=acc_W.shape)
    feats = corrector_features(R_in, acc_in).astype(np.float32)
    R_root = joint_R[:, 0]
    targets = (np.swapaxes(R_root, -1, -2)[:, None] @ joint_R[:, 1:]).astype(np.float32)
    return feats, targets


def run(args: argparse.Namespace) -> int:
    from magshield.method.poser.model import DEFAULT_POSER_PATH, PoserConfig
    from magshield.method.poser.train import PoserTrainConfig, PoseSequences, train_poser
    from magshield.progress import progress
    from magshield.sim.clips.library import list_clips, load_clip, make_clip
    from magshield.sim.simulate import simulate

    train_over: dict = {}
    clips: list[str] = list(args.clips)
    seeds, duration = list(args.seeds), float(args.duration)
    if args.preset:
        pre = POSER_PRESETS[args.preset]
        if pre["builtin"] == "all":
            clips += [c.name for c in list_clips()]
        for f in pre["folders"]:
            if f == "cmu":
                if _SHARED_CMU.is_dir():
                    clips.append(str(_SHARED_CMU))
                else:
                    print(f"note: {_SHARED_CMU} absent; the recipe goes on with the built-in "
                          "clips alone (the shipped weights also used the CMU clips)",
                          file=sys.stderr)
        seeds, duration = pre["seeds"], pre["duration_s"]
        train_over = dict(pre["train"])
    if not clips:
        print("magshield train-poser: name --clips or --preset", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else (DEFAULT_POSER_PATH if args.preset else None)
    if out is None:
        print("magshield train-poser: --out is required without --preset", file=sys.stderr)
        return 2
    for k in ("steps", "max_minutes", "seed"):
        if getattr(args, k) is not None:
            train_over[k] = getattr(args, k)
    builtin = {c.name for c in list_clips()}
    jobs: list[tuple[str, int | None]] = []
    for c in clips:
        p = Path(c).expanduser()
        if c in builtin:
            jobs += [(c, s) for s in seeds]
        elif p.is_dir():
            jobs += [(str(f), None) for f in _files(p)]
        elif p.is_file():
            jobs.append((str(p), None))
        else:
            print(f"magshield train-poser: --clips {c!r} is neither a built-in clip nor a "
                  f"file or folder; built-in: {sorted(builtin)}", file=sys.stderr)
            return 2
    rng = np.random.default_rng(int(train_over.get("seed", 0)))
    feats, targets, keys = [], [], []
    t0 = time.perf_counter()
    for name, seed in progress(jobs, desc="synthesising", unit="clip"):
        if seed is not None:
            clip = make_clip(name, duration_s=duration, seed=seed)
            key = name
        else:
            clip = load_clip(name)
            key = Path(name).stem
        # Clean scene: no source to meet, so the room may grow to fit any path.
        rec = simulate(clip, scene="clean", sensor="ideal", seed=seed or 0, grow_room=True)
        f, y = pose_training_sequence(rec, rng)
        feats.append(f)
        targets.append(y)
        keys.append(key)
    print(f"synthesised {sum(len(f) for f in feats)} frames from {len(jobs)} sequences in "
          f"{time.perf_counter() - t0:.0f} s")
    data = PoseSequences.from_lists(feats, targets, keys)
    mcfg = PoserConfig(hidden=args.hidden) if args.hidden else PoserConfig()
    info = {"command": "magshield " + " ".join(sys.argv[1:]), "clips": clips, "seeds": seeds,
            "duration_s": duration, "preset": args.preset}
    metrics = train_poser(data, out, PoserTrainConfig.from_dict(train_over), mcfg,
                          training_info=info)
    print(json.dumps({"out": str(out), "val": metrics["val"], "kept_step": metrics["kept_step"],
                      "train_seconds": metrics["train_seconds"]}))
    return 0
