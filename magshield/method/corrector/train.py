"""Training the yaw corrector from synthesised shards (``magshield train``).

Data: the ``.npz`` shards written by ``magshield synth`` (:data:`SHARD_SCHEMA`): per frame the
corrector's features (63 of feature set 1 or 68 of set 2, :mod:`.features`; the width says
which), the labels ``Delta`` (5, rad) and the detector flags, with sequence offsets and JSON
metadata per sequence (``clip_key`` names the motion). The split is by motion: every sequence whose
``clip_key`` falls in the validation set goes there, so validation motion is never trained on.

With feature set 2 a leaf whose heading is untrusted (its bit set) does not count in the loss
or the validation figures: its label is the leaf's arbitrary yaw error.

Training: random windows of ``seq_len`` frames (sequence chunks, zero initial LSTM state), Adam,
batch 256, MSE on (cos, sin) (see :mod:`.model`), cosine learning-rate decay, gradient clipping,
bfloat16 autocast on CPU when ``bf16`` (AMX / AVX-512 BF16 CPUs train ~2.5x faster). Seeds:
numpy and torch from ``seed``; ``threads`` torch threads (default 1).

Validation figures (written into the checkpoint's ``metrics``): loss, mean |Delta| (what a zero
prediction leaves), mean |Delta - Delta_pred| (what the network leaves), in degrees, every
``eval_every`` steps; with ``keep_best`` the saved weights are those of the evaluation with the
lowest validation loss (``metrics["kept_step"]``).
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ...config import from_mapping
from ...constants import NUM_IMUS, NUM_LEAVES
from ...errors import ShardError
from ...io import read_npz
from ...recording import load_npz
from .features import FEATURE_SET_SIZES
from .model import CorrectorConfig, YawCorrectorNet, cs_loss, leaf_keep, save_checkpoint

SHARD_SCHEMA = "magshield.synth_shard/1"


@dataclass
class TrainConfig:
    """Training hyper-parameters (paper: Adam, batch 256, dropout 0.4 in the network config)."""

    seq_len: int = 300
    batch_size: int = 256
    lr: float = 1e-3
    lr_final_fraction: float = 0.05
    steps: int = 3000
    val_fraction: float = 0.15
    val_window: int = 1000
    eval_every: int = 250
    grad_clip: float = 1.0
    std_floor: float = 1e-2
    seed: int = 0
    #: torch threads. 1 by default: on a shared, oversubscribed 2-core machine two OpenMP threads
    #: ran 2-8x slower than one (barrier spinning); raise it on an idle machine.
    threads: int = 1
    bf16: bool = True
    #: Save the weights of the evaluation with the lowest validation loss (early stopping).
    keep_best: bool = True
    #: Stop early (and still save) after this many minutes; None = no limit.
    max_minutes: float | None = None
    #: Streaming (:func:`train_shards`): shards held in memory at once per loader worker (the
    #: windows of a batch mix these), DataLoader worker processes, and the most validation
    #: frames kept in memory (the first ones of the validation clips, in shard order).
    shards_in_memory: int = 4
    loader_workers: int = 0
    val_max_frames: int = 500_000

    @classmethod
    def from_dict(cls, d: dict[str, Any] | None) -> TrainConfig:
        return from_mapping(cls, d, what="train config")


@dataclass
class SequenceSet:
    """Concatenated sequences: features (N, 63) f32, labels (N, 5) f32, offsets (S+1,), meta."""

    features: np.ndarray
    labels: np.ndarray
    mag_used: np.ndarray
    offsets: np.ndarray
    meta: list[dict[str, Any]]

    @property
    def feature_set(self) -> int:
        """Which feature set the features are (from their width)."""
        return feature_set_of_width(self.features.shape[1])

    @property
    def num_sequences(self) -> int:
        return len(self.meta)

    @property
    def lengths(self) -> np.ndarray:
        return np.diff(self.offsets)

    def subset(self, idx: np.ndarray) -> SequenceSet:
        idx = np.asarray(idx, dtype=int)
        parts = [slice(self.offsets[i], self.offsets[i + 1]) for i in idx]
        lens = np.array([self.offsets[i + 1] - self.offsets[i] for i in idx], dtype=np.int64)
        cat = (lambda a: np.concatenate([a[s] for s in parts])) if len(parts) else (lambda a: a[:0])
        return SequenceSet(
            features=cat(self.features), labels=cat(self.labels), mag_used=cat(self.mag_used),
            offsets=np.concatenate([[0], np.cumsum(lens)]).astype(np.int64),
            meta=[self.meta[i] for i in idx],
        )


def feature_set_of_width(width: int, where: str = "features") -> int:
    """The feature set with ``width`` features per frame; ShardError naming ``where`` if none."""
    for fs, n in FEATURE_SET_SIZES.items():
        if n == width:
            return fs
    raise ShardError(f"{where} have {width} columns; the corrector's feature sets have "
                     f"{sorted(FEATURE_SET_SIZES.values())}")


def read_shard(path: Path) -> SequenceSet:
    """One shard file -> :class:`SequenceSet`; errors name the file and the key."""
    a = load_npz(path, ShardError)
    for key in ("schema", "features", "labels", "mag_used", "seq_offsets", "seq_meta"):
        if key not in a:
            raise ShardError(f"{path}: missing key {key!r}")
    if str(a["schema"]) != SHARD_SCHEMA:
        raise ShardError(f"{path}: key 'schema' is {str(a['schema'])!r}, expected {SHARD_SCHEMA!r}")
    f, y, m, off = a["features"], a["labels"], a["mag_used"], a["seq_offsets"].astype(np.int64)
    N = f.shape[0]
    if f.ndim != 2:
        raise ShardError(f"{path}: key 'features' has shape {f.shape}, expected (N, F)")
    feature_set_of_width(f.shape[1], f"{path}: key 'features'")
    if y.shape != (N, NUM_LEAVES):
        raise ShardError(f"{path}: key 'labels' has shape {y.shape}, expected ({N}, {NUM_LEAVES})")
    if m.shape != (N, NUM_IMUS):
        raise ShardError(f"{path}: key 'mag_used' has shape {m.shape}, expected ({N}, {NUM_IMUS})")
    if off.ndim != 1 or off[0] != 0 or off[-1] != N or np.any(np.diff(off) <= 0):
        raise ShardError(f"{path}: key 'seq_offsets' is not increasing from 0 to {N}")
    meta = json.loads(str(a["seq_meta"]))
    if len(meta) != off.size - 1:
        raise ShardError(
            f"{path}: key 'seq_meta' has {len(meta)} entries for {off.size - 1} sequences"
        )
    if not (np.all(np.isfinite(f)) and np.all(np.isfinite(y))):
        raise ShardError(f"{path}: non-finite features or labels")
    return SequenceSet(f.astype(np.float32), y.astype(np.float32), m.astype(bool), off, meta)


def shard_paths(data: str | os.PathLike) -> list[Path]:
    """Shard files of a synth output folder (sorted), or the one file given."""
    data = Path(data)
    if data.is_file():
        return [data]
    if not data.is_dir():
        raise ShardError(f"{data}: no such shard folder or file")
    paths = sorted(data.glob("shard_*.npz"))
    if not paths:
        raise ShardError(f"{data}: no shard_*.npz files (make them with 'magshield synth')")
    return paths


def load_sequences(data: str | os.PathLike | list[Path]) -> SequenceSet:
    """All shards of a folder (or a list of shard files) as one :class:`SequenceSet`."""
    paths = data if isinstance(data, list) else shard_paths(data)
    sets = [read_shard(Path(p)) for p in paths]
    offs, n = [np.zeros(1, np.int64)], 0
    for s in sets:
        offs.append(s.offsets[1:] + n)
        n += s.offsets[-1]
    return SequenceSet(
        features=np.concatenate([s.features for s in sets]),
        labels=np.concatenate([s.labels for s in sets]),
        mag_used=np.concatenate([s.mag_used for s in sets]),
        offsets=np.concatenate(offs), meta=[m for s in sets for m in s.meta],
    )


def split_by_clip(
    data: SequenceSet, val_fraction: float, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """Train / validation sequence indices such that no ``clip_key`` is on both sides."""
    keys = sorted({str(m.get("clip_key", m.get("clip", i))) for i, m in enumerate(data.meta)})
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(keys))
    n_val = int(round(val_fraction * len(keys)))
    if val_fraction > 0 and len(keys) > 1:
        n_val = min(max(n_val, 1), len(keys) - 1)
    val_keys = {keys[i] for i in order[:n_val]}
    is_val = np.array([str(m.get("clip_key", m.get("clip", i))) in val_keys
                       for i, m in enumerate(data.meta)], dtype=bool)
    return np.flatnonzero(~is_val), np.flatnonzero(is_val)


def _windows(data: SequenceSet, rng: np.random.Generator, n: int, L: int) -> np.ndarray:
    """``n`` random window start indices (into the concatenated arrays) of length ``L``."""
    lens = data.lengths
    room = np.maximum(lens - L + 1, 0)
    if room.sum() == 0:
        raise ShardError(f"every sequence is shorter than seq_len={L} frames")
    seq = rng.choice(len(lens), size=n, p=room / room.sum())
    return data.offsets[seq] + (rng.random(n) * room[seq]).astype(np.int64)


def _val_windows(data: SequenceSet, L: int) -> np.ndarray:
    starts = []
    for a, b in zip(data.offsets[:-1], data.offsets[1:], strict=True):
        starts.extend(range(int(a), int(b) - L + 1, L))
    return np.asarray(starts, dtype=np.int64)


def evaluate(net: YawCorrectorNet, data: SequenceSet, window: int, bf16: bool = False,
             batch: int = 64) -> dict[str, float]:
    """Validation figures on non-overlapping windows of ``window`` frames (deg, loss)."""
    L = int(min(window, data.lengths.min()))
    starts = _val_windows(data, L)
    net.eval()
    fs = data.feature_set
    err, base, loss, n, kept = 0.0, 0.0, 0.0, 0, 0.0
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
        for a in range(0, len(starts), batch):
            idx = starts[a : a + batch, None] + np.arange(L)
            feats = data.features[idx]
            x = torch.from_numpy(feats)
            y = torch.from_numpy(data.labels[idx])
            cs, _ = net(x)
            keep = leaf_keep(feats, fs)
            keep = np.ones(data.labels[idx].shape, np.float32) if keep is None else keep
            loss += float(cs_loss(cs, y, torch.from_numpy(keep))) * len(idx)
            cs = cs.float().numpy()
            pred = np.arctan2(cs[..., 1], cs[..., 0])
            d = np.angle(np.exp(1j * (data.labels[idx] - pred)))
            err += float((np.abs(d) * keep).sum())
            base += float((np.abs(data.labels[idx]) * keep).sum())
            kept += float(keep.sum())
            n += len(idx)
    n, kept = max(n, 1), max(kept, 1.0)
    return {"loss": loss / n, "mean_abs_delta_deg": float(np.degrees(base / kept)),
            "mean_abs_residual_deg": float(np.degrees(err / kept)), "windows": n, "window": L}


# ---- streaming from shards (memory independent of the data size) ----------------------------


def read_shard_meta(path: str | os.PathLike) -> list[dict[str, Any]]:
    """The per-sequence metadata of a shard (only its ``seq_meta`` key is read)."""
    path = Path(path)
    a = read_npz(path, ShardError, what="training shard", keys=("schema", "seq_meta"))
    if "seq_meta" not in a:
        raise ShardError(f"{path}: missing key 'seq_meta'")
    return json.loads(str(a["seq_meta"]))


def _clip_key(m: dict[str, Any], i: int) -> str:
    return str(m.get("clip_key", m.get("clip", i)))


def split_shards_by_clip(paths: list[Path], val_fraction: float, seed: int) -> set[str]:
    """The validation clip keys for the shards at ``paths``, as :func:`split_by_clip` draws
    them for the same sequences loaded whole (same seed, same keys)."""
    metas = [m for p in paths for m in read_shard_meta(p)]
    keys = sorted({_clip_key(m, i) for i, m in enumerate(metas)})
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(keys))
    n_val = int(round(val_fraction * len(keys)))
    if val_fraction > 0 and len(keys) > 1:
        n_val = min(max(n_val, 1), len(keys) - 1)
    return {keys[i] for i in order[:n_val]}


def _side(s: SequenceSet, val_keys: set[str], val: bool, base: int) -> SequenceSet:
    """The sequences of shard ``s`` on one side of the split (``base``: global index offset
    of its first sequence, for keys that fall back to the index)."""
    idx = [i for i, m in enumerate(s.meta) if (_clip_key(m, base + i) in val_keys) == val]
    return s.subset(np.asarray(idx, dtype=int))


class ShardStream(torch.utils.data.IterableDataset):
    """Random training windows streamed from shard files: an endless, seeded, shuffled stream.

    Each pass (epoch) visits the shards in a seeded random order; DataLoader worker ``k`` of
    ``K`` takes every K-th of them (:func:`torch.utils.data.get_worker_info`), so workers never
    read the same shard. A worker holds at most ``shards_in_memory`` shards (training side of
    the split only) and draws each window from a random one of them (windows mix across
    shards), about ``frames / seq_len`` windows per shard per pass, then swaps that shard for
    the next. Yields ``(features (L, 63) f32, labels (L, 5) f32)`` tensors.
    ``max_held`` records the most shards this instance held at once (in-process iteration).
    """

    def __init__(self, paths: list[Path], seq_len: int, *, seed: int = 0,
                 val_keys: set[str] | frozenset[str] = frozenset(),
                 shards_in_memory: int = 4) -> None:
        super().__init__()
        if not paths:
            raise ShardError("no shard files to stream")
        if shards_in_memory < 1:
            raise ShardError(f"shards_in_memory must be >= 1, got {shards_in_memory}")
        self.paths = [Path(p) for p in paths]
        self.seq_len = int(seq_len)
        self.seed = int(seed)
        self.val_keys = set(val_keys)
        self.shards_in_memory = int(shards_in_memory)
        self.bases = np.concatenate([[0], np.cumsum([len(read_shard_meta(p))
                                                     for p in self.paths])]).astype(int)
        self.max_held = 0

    def _load(self, i: int) -> SequenceSet | None:
        s = _side(read_shard(self.paths[i]), self.val_keys, False, int(self.bases[i]))
        if s.num_sequences == 0 or s.lengths.max() < self.seq_len:
            return None
        return s

    def _refill(self, buffer: list[list], shards) -> None:
        """Load shards from the iterator ``shards`` until ``shards_in_memory`` are held."""
        while len(buffer) < self.shards_in_memory:
            i = next(shards, None)
            if i is None:
                return
            s = self._load(i)
            if s is not None:
                buffer.append([s, max(1, int(s.offsets[-1]) // self.seq_len)])
                self.max_held = max(self.max_held, len(buffer))

    def __iter__(self):
        info = torch.utils.data.get_worker_info()
        wid, nw = (info.id, info.num_workers) if info is not None else (0, 1)
        L = self.seq_len
        epoch = 0
        while True:
            order = np.random.default_rng([self.seed, epoch]).permutation(len(self.paths))
            mine = iter(order[wid::nw].tolist())
            rng = np.random.default_rng([self.seed, epoch, wid, 1])
            buffer: list[list] = []  # [SequenceSet, windows left]
            yielded = False
            self._refill(buffer, mine)
            while buffer:
                k = int(rng.integers(len(buffer)))
                s = buffer[k][0]
                a = int(_windows(s, rng, 1, L)[0])
                yielded = True
                yield (torch.from_numpy(s.features[a:a + L]), torch.from_numpy(s.labels[a:a + L]))
                buffer[k][1] -= 1
                if buffer[k][1] <= 0:
                    buffer.pop(k)  # drop it before loading the next: the bound holds
                    self._refill(buffer, mine)
            if not yielded:
                if nw > 1 and len(self.paths) < nw:
                    raise ShardError(f"{len(self.paths)} shard(s) for {nw} loader workers: "
                                     "use fewer workers")
                raise ShardError(f"no training sequence of >= {L} frames in the shards")
            epoch += 1


def shard_feature_stats(paths: list[Path], val_keys: set[str], bases: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray, int, int, int]:
    """(mean (F,), std (F,), train frames, train sequences, longest train sequence) over the
    training side, one shard in memory at a time (float64 sums). Every shard must hold the same
    feature set (ShardError naming the first that does not)."""
    n, total, sq = 0, None, None
    seqs, longest = 0, 0
    width = None
    for i, p in enumerate(paths):
        s = _side(read_shard(p), val_keys, False, int(bases[i]))
        if width is None:
            width = s.features.shape[1]
        elif s.features.shape[1] != width:
            raise ShardError(f"{p}: {s.features.shape[1]} features per frame, the shards before "
                             f"it {width}: shards of different feature sets")
        if s.num_sequences == 0:
            continue
        f = s.features.astype(np.float64)
        if total is None:
            total, sq = np.zeros(width), np.zeros(width)
        n += f.shape[0]
        total += f.sum(0)
        sq += (f * f).sum(0)
        seqs += s.num_sequences
        longest = max(longest, int(s.lengths.max()))
    if n == 0:
        raise ShardError("no training sequences after the split (need at least two clips)")
    mean = total / n
    return mean, np.sqrt(np.maximum(sq / n - mean * mean, 0.0)), n, seqs, longest


def validation_set(paths: list[Path], val_keys: set[str], bases: np.ndarray,
                   max_frames: int) -> SequenceSet:
    """The validation sequences, in shard order, up to ``max_frames`` frames (bounded)."""
    parts: list[SequenceSet] = []
    n = 0
    for i, p in enumerate(paths):
        if n >= max_frames or not val_keys:
            break
        s = _side(read_shard(p), val_keys, True, int(bases[i]))
        keep = []
        for j, length in enumerate(s.lengths):
            if n + length > max_frames:
                break
            keep.append(j)
            n += int(length)
        if keep:
            parts.append(s.subset(np.asarray(keep)))
    if not parts:
        width = read_shard(paths[0]).features.shape[1] if paths else FEATURE_SET_SIZES[1]
        return SequenceSet(np.zeros((0, width), np.float32),
                           np.zeros((0, NUM_LEAVES), np.float32), np.zeros((0, NUM_IMUS), bool),
                           np.zeros(1, np.int64), [])
    offs, m = [np.zeros(1, np.int64)], 0
    for s in parts:
        offs.append(s.offsets[1:] + m)
        m += int(s.offsets[-1])
    return SequenceSet(np.concatenate([s.features for s in parts]),
                       np.concatenate([s.labels for s in parts]),
                       np.concatenate([s.mag_used for s in parts]), np.concatenate(offs),
                       [x for s in parts for x in s.meta])


def train_shards(
    paths: list[Path] | str | os.PathLike, out_path: str | os.PathLike,
    config: TrainConfig | None = None, model_config: CorrectorConfig | None = None,
    training_info: dict[str, Any] | None = None, log=print,
) -> dict[str, Any]:
    """:func:`train` streaming from the shard files (a folder or a list): training memory is
    bounded by ``shards_in_memory`` shards per loader worker plus ``val_max_frames`` frames of
    validation, whatever the data size. Same split rule (by clip), the same loop and checkpoint.
    """
    cfg = config or TrainConfig()
    paths = [Path(p) for p in paths] if isinstance(paths, list) else shard_paths(paths)
    val_keys = split_shards_by_clip(paths, cfg.val_fraction, cfg.seed)
    bases = np.concatenate([[0], np.cumsum([len(read_shard_meta(p)) for p in paths])])
    mean, std, n_train, n_seq, longest = shard_feature_stats(paths, val_keys, bases)
    va = validation_set(paths, val_keys, bases, cfg.val_max_frames)
    L = int(min(cfg.seq_len, longest))
    stream = ShardStream(paths, L, seed=cfg.seed, val_keys=val_keys,
                         shards_in_memory=cfg.shards_in_memory)
    loader = torch.utils.data.DataLoader(stream, batch_size=cfg.batch_size,
                                         num_workers=int(cfg.loader_workers))
    batches = iter(loader)
    log(f"streaming {n_train} training frames ({n_seq} sequences) from {len(paths)} shards, "
        f"{cfg.shards_in_memory} shard(s) in memory per loader worker; validation "
        f"{int(va.offsets[-1])} frames")
    return _fit(lambda: next(batches), mean, std, L, va, out_path, cfg, model_config,
                training_info, log, {"train_frames": n_train, "train_sequences": n_seq,
                                     "streamed": True, "shards": len(paths)})


def train(
    data: SequenceSet, out_path: str | os.PathLike, config: TrainConfig | None = None,
    model_config: CorrectorConfig | None = None, training_info: dict[str, Any] | None = None,
    log=print,
) -> dict[str, Any]:
    """Train a corrector on ``data`` (in memory) and write the checkpoint to ``out_path``.
    Returns metrics. :func:`train_shards` streams from the files instead."""
    cfg = config or TrainConfig()
    rng = np.random.default_rng(cfg.seed)
    tr_idx, va_idx = split_by_clip(data, cfg.val_fraction, cfg.seed)
    tr, va = data.subset(tr_idx), data.subset(va_idx)
    if tr.num_sequences == 0:
        raise ShardError("no training sequences after the split (need at least two clips)")
    L = int(min(cfg.seq_len, tr.lengths.max()))
    mean = tr.features.mean(0, dtype=np.float64)
    std = tr.features.std(0, dtype=np.float64)

    def next_batch():
        idx = _windows(tr, rng, cfg.batch_size, L)[:, None] + np.arange(L)
        return torch.from_numpy(tr.features[idx]), torch.from_numpy(tr.labels[idx])

    return _fit(next_batch, mean, std, L, va, out_path, cfg, model_config, training_info, log,
                {"train_frames": int(tr.offsets[-1]), "train_sequences": tr.num_sequences})


def _fit(next_batch, mean: np.ndarray, std: np.ndarray, L: int, va: SequenceSet,
         out_path: str | os.PathLike, cfg: TrainConfig, model_config: CorrectorConfig | None,
         training_info: dict[str, Any] | None, log, data_info: dict[str, Any]
         ) -> dict[str, Any]:
    """The training loop over ``next_batch() -> (x (B, L, F), y (B, L, 5))``; saves, returns
    the metrics. The feature set is that of the data (from ``mean``'s width)."""
    fs = feature_set_of_width(int(np.asarray(mean).shape[0]))
    # The network takes the data's feature set (a given config's other settings are kept).
    mcfg = replace(model_config or CorrectorConfig(), feature_set=fs, num_features=None)
    torch.set_num_threads(max(1, min(int(cfg.threads), os.cpu_count() or 1)))
    torch.manual_seed(cfg.seed)
    net = YawCorrectorNet(mcfg)
    net.set_normalisation(mean, np.maximum(std, cfg.std_floor))
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(
        opt, T_max=max(cfg.steps, 1), eta_min=cfg.lr * cfg.lr_final_fraction
    )
    t0 = time.perf_counter()
    history: list[dict[str, Any]] = []
    losses: list[float] = []
    step = 0
    best: tuple[float, int, dict | None] = (float("inf"), 0, None)
    for step in range(1, cfg.steps + 1):
        net.train()
        x, y = next_batch()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=cfg.bf16):
            cs, _ = net(x)
        loss = cs_loss(cs, y, leaf_keep(x, fs))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), cfg.grad_clip)
        opt.step()
        sched.step()
        losses.append(float(loss.detach()))
        elapsed = time.perf_counter() - t0
        over = cfg.max_minutes is not None and elapsed > 60.0 * cfg.max_minutes
        if step % cfg.eval_every == 0 or step == cfg.steps or over:
            entry = {"step": step, "train_loss": float(np.mean(losses[-cfg.eval_every:])),
                     "elapsed_s": round(elapsed, 1)}
            if va.num_sequences:
                entry["val"] = evaluate(net, va, cfg.val_window, cfg.bf16)
                if cfg.keep_best and entry["val"]["loss"] < best[0]:
                    best = (entry["val"]["loss"], step,
                            {k: v.detach().clone() for k, v in net.state_dict().items()})
            history.append(entry)
            log(json.dumps(entry))
        if over:
            log(f"time budget of {cfg.max_minutes} min reached at step {step}")
            break
    kept_step = step
    if best[2] is not None and best[1] != step:
        net.load_state_dict(best[2])  # early stopping: the evaluation with the lowest val loss
        kept_step = best[1]
    val_kept = next((h.get("val") for h in history if h["step"] == kept_step), None)
    metrics = {
        "steps": step, "kept_step": kept_step, "train_seconds": round(time.perf_counter() - t0, 1),
        **data_info, "val_frames": int(va.offsets[-1]), "val_sequences": va.num_sequences,
        "first_loss": losses[0], "final_train_loss": float(np.mean(losses[-50:])),
        "history": history,
        "val": val_kept,
        "val_clip_keys": sorted({str(m.get("clip_key", "")) for m in va.meta}),
    }
    info = dict(training_info or {})
    info["train_config"] = asdict(cfg)
    save_checkpoint(out_path, net, metrics=metrics, training=info)
    return metrics
