"""Readings: what a method (MagShield or a peer) makes of a Recording's raw streams.

One ``.npz`` per run, T frames, 6 IMUs in ``IMU_NAMES`` order, global frame G (z up, x along the
horizontal magnetic north the method believes in):

===============  =============  ===========================================================
key              shape          meaning
===============  =============  ===========================================================
schema           ()             :data:`SCHEMA_VERSION`
t                (T,)           s
R_GS             (T, 6, 3, 3)   sensor orientation, sensor to G
acc_G            (T, 6, 3)      free acceleration in G (gravity removed), m/s^2
gyr_G            (T, 6, 3)      angular velocity in G, rad/s
mag_used         (T, 6)         bool, the magnetometer corrected this IMU at this frame
method           ()             method name
params           ()             JSON text: the method's parameters
===============  =============  ===========================================================

Optional: ``R_GB`` (T, 6, 3, 3) bone orientation (with the calibration ``R_SB``),
``yaw_correction`` (T, 5) rad applied to the leaves, ``weight`` (T,) corrector weight,
``valid`` (T, 6) bool (False where an input sample was skipped, e.g. NaN, or the frame follows
a timestamp gap), ``heading_known`` (T, 6) bool (False while an IMU has had no magnetometer
field since its start: its orientation is valid, tilt and heading changes are estimated, but
its heading is a convention (yaw 0), not an estimate; the evaluation does not score it;
absent = all True), ``mag_missing`` (T, 6) bool (the magnetometer sample was non-finite or
zero), ``gap_before_s`` (T,) s (the hole in ``t`` before each frame).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .constants import NUM_IMUS, NUM_LEAVES
from .errors import ReadingsError, RecordingError
from .io import dumps_json
from .recording import check_shape, load_npz, save_npz_atomic

SCHEMA_VERSION = "magshield.readings/1"

_REQUIRED: dict[str, tuple] = {
    "t": ("T",),
    "R_GS": ("T", NUM_IMUS, 3, 3),
    "acc_G": ("T", NUM_IMUS, 3),
    "gyr_G": ("T", NUM_IMUS, 3),
    "mag_used": ("T", NUM_IMUS),
}
_OPTIONAL: dict[str, tuple] = {
    "R_GB": ("T", NUM_IMUS, 3, 3),
    "yaw_correction": ("T", NUM_LEAVES),
    "weight": ("T",),
    "valid": ("T", NUM_IMUS),
}


@dataclass
class Readings:
    """Output of a method on one recording. See the module docstring for keys and frames."""

    t: np.ndarray
    R_GS: np.ndarray
    acc_G: np.ndarray
    gyr_G: np.ndarray
    mag_used: np.ndarray
    method: str
    params: dict[str, Any] = field(default_factory=dict)
    extras: dict[str, np.ndarray] = field(default_factory=dict)
    schema: str = SCHEMA_VERSION

    @property
    def num_frames(self) -> int:
        return int(self.t.shape[0])

    def validate(self, where: str = "") -> None:
        loc = f"{where}: " if where else ""
        if self.schema != SCHEMA_VERSION:
            raise ReadingsError(
                f"{loc}key 'schema' is {self.schema!r}, expected {SCHEMA_VERSION!r}"
            )
        T = None
        try:
            for name, tmpl in _REQUIRED.items():
                T = check_shape(name, getattr(self, name), tmpl, T, where)
            for name, tmpl in _OPTIONAL.items():
                if name in self.extras:
                    check_shape(name, self.extras[name], tmpl, T, where)
        except RecordingError as e:
            raise ReadingsError(str(e)) from None

    def to_arrays(self) -> dict[str, np.ndarray]:
        out = {
            "schema": np.array(self.schema),
            "t": np.asarray(self.t, float),
            "R_GS": np.asarray(self.R_GS, float),
            "acc_G": np.asarray(self.acc_G, float),
            "gyr_G": np.asarray(self.gyr_G, float),
            "mag_used": np.asarray(self.mag_used, bool),
            "method": np.array(self.method),
            "params": np.array(dumps_json(self.params, loose=True, sort_keys=True)),
        }
        out.update({k: np.asarray(v) for k, v in self.extras.items()})
        return out

    def save(self, path: str | os.PathLike) -> Path:
        path = Path(path)
        self.validate(str(path))
        save_npz_atomic(path, self.to_arrays())
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> Readings:
        path = Path(path)
        a = load_npz(path, ReadingsError)
        missing = [k for k in ("schema", "method", *_REQUIRED) if k not in a]
        if missing:
            raise ReadingsError(f"{path}: missing key(s) {missing}")
        known = {"schema", "method", "params", *_REQUIRED}
        r = cls(
            t=a["t"], R_GS=a["R_GS"], acc_G=a["acc_G"], gyr_G=a["gyr_G"],
            mag_used=a["mag_used"].astype(bool), method=str(a["method"]),
            params=json.loads(str(a["params"])) if "params" in a else {},
            extras={k: v for k, v in a.items() if k not in known}, schema=str(a["schema"]),
        )
        r.validate(str(path))
        return r
