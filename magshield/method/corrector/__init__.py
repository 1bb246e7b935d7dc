"""The neural yaw corrector (paper section 4.2): stage two of MagShield.

- :mod:`.features`: the 63 input numbers per frame; :mod:`.labels`: leaf-minus-root yaw errors;
- :mod:`.model`: the network (Linear + LSTM 256 x 2 + (cos, sin) head) and checkpoint file;
- :mod:`.weight`: the weight ``w`` and the rotation of the leaves about gravity;
- :mod:`.params`: :class:`~.params.CorrectorParams` (no torch);
- :mod:`.inference`: batch and streaming inference, :func:`correct_readings`;
- :mod:`.train`: training from synthesised shards (``magshield train``).

Method side: nothing here imports :mod:`magshield.sim`; everything takes arrays or Readings.
"""

from .features import NUM_FEATURES, bone_orientations, corrector_features
from .labels import corrector_labels, relative_yaw_labels, yaw_errors
from .weight import (
    WEIGHT_SCHEDULES,
    WeightSchedule,
    any_disturbed,
    apply_yaw_correction,
    corrector_weight,
)

__all__ = [
    "NUM_FEATURES", "WEIGHT_SCHEDULES", "WeightSchedule", "any_disturbed",
    "apply_yaw_correction", "bone_orientations",
    "corrector_features", "corrector_labels", "corrector_weight", "relative_yaw_labels",
    "yaw_errors",
]

