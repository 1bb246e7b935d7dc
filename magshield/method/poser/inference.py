"""The built-in poser at run time: batch (torch) and streaming (numpy, one frame)."""

from __future__ import annotations

import os
from typing import Any

import numpy as np
import torch

from ...constants import NUM_JOINTS, ROOT_INDEX
from ..corrector.features import corrector_features
from ..lstm_kernel import make_lstm
from .model import PoserNet, load_poser_checkpoint, rotation_from_6d_np
from .protocol import PoseEstimate, check_inputs


def _usable(feats: np.ndarray, valid: np.ndarray | None) -> np.ndarray:
    ok = np.isfinite(feats).all(axis=-1)
    if valid is not None:
        ok &= np.asarray(valid, bool).all(axis=-1)
    return ok


def _assemble(R_root: np.ndarray, R_rel: np.ndarray) -> np.ndarray:
    """Root global (..., 3, 3) and 23 root-relative rotations (..., 23, 3, 3) -> (..., 24, 3, 3)."""
    out = np.empty(R_rel.shape[:-3] + (NUM_JOINTS, 3, 3))
    out[..., 0, :, :] = R_root
    out[..., 1:, :, :] = R_root[..., None, :, :] @ R_rel
    return out


class BuiltinPoser:
    """The bench's own recurrent poser (see :mod:`.model`); implements :class:`~.Poser`.

    Frames that are not usable (an IMU invalid, or non-finite inputs) never enter the LSTM
    state: the previous pose is held there and marked not valid.
    """

    name = "builtin"

    def __init__(self, net: PoserNet, payload: dict[str, Any] | None = None) -> None:
        self.net = net.eval()
        self.payload = payload or {}

    @classmethod
    def load(cls, path: str | os.PathLike | None = None) -> BuiltinPoser:
        net, payload = load_poser_checkpoint(path)
        return cls(net, payload)

    def predict(self, R_GB: np.ndarray, acc_G: np.ndarray, t: np.ndarray,
                valid: np.ndarray | None = None) -> PoseEstimate:
        """R_GB (T, 6, 3, 3) bone-to-G, acc_G (T, 6, 3) m/s^2 in G, t (T,) s, valid (T, 6)."""
        T = check_inputs(R_GB, acc_G, t)
        R_GB = np.asarray(R_GB, float)
        feats = corrector_features(R_GB, acc_G)
        ok = _usable(feats, valid)
        R_rel = np.broadcast_to(np.eye(3), (T, NUM_JOINTS - 1, 3, 3)).copy()
        idx = np.flatnonzero(ok)
        if idx.size:
            with torch.inference_mode():
                out, _ = self.net(torch.from_numpy(np.ascontiguousarray(feats[idx]))[None])
            pred = out[0].double().numpy()
            last = np.maximum.accumulate(np.where(ok, np.arange(T), -1))
            pos = np.searchsorted(idx, np.maximum(last, 0))
            have = last >= 0
            R_rel[have] = pred[pos[have]]
        R_root = R_GB[:, ROOT_INDEX]
        if not ok.all():  # hold the last usable root too (a skipped root sample is not usable)
            last = np.maximum.accumulate(np.where(ok, np.arange(T), -1))
            R_root = np.where((last >= 0)[:, None, None], R_GB[np.maximum(last, 0), ROOT_INDEX],
                              np.eye(3))
        return PoseEstimate(_assemble(R_root, R_rel), np.zeros((T, 3)), ok)

    def stream(self) -> BuiltinPoserStream:
        return BuiltinPoserStream(self.net)


class BuiltinPoserStream:
    """One frame at a time; equals :meth:`BuiltinPoser.predict` to float32 round-off (the LSTM
    step compiled where numba is installed, :mod:`magshield.method.lstm_kernel`)."""

    def __init__(self, net: PoserNet) -> None:
        self._lstm = make_lstm(net, net.config.hidden, net.config.num_layers)
        self._R_rel = np.broadcast_to(np.eye(3), (NUM_JOINTS - 1, 3, 3)).copy()
        self._R_root = np.eye(3)

    def step(self, R_GB: np.ndarray, acc_G: np.ndarray, t: float,
             valid: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, bool]:
        R_GB = np.asarray(R_GB, float)
        feat = corrector_features(R_GB, acc_G)
        ok = bool(_usable(feat, valid))
        if ok:
            self._R_rel = rotation_from_6d_np(
                self._lstm.step(feat).astype(np.float64).reshape(NUM_JOINTS - 1, 6))
            self._R_root = R_GB[ROOT_INDEX]
        return _assemble(self._R_root, self._R_rel), np.zeros(3), ok
