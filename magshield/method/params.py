"""Typed parameters per method and :func:`run`, the typed way into :func:`run_method`.

A method is a name in :data:`magshield.method.pipeline.METHODS`; its parameters there are a
nested dict (from TOML / JSON). Here each shipped method has a dataclass that knows its name and
turns into that dict, so a script gets names checked and completed by its editor::

    from magshield.method.params import DetectorMethodParams, run
    from magshield.method.detector import DetectorParams
    readings = run(rec, DetectorMethodParams(detector=DetectorParams(eps_m=0.1)))
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import Any, ClassVar

from ..readings import Readings
from ..recording import Recording
from .base import DEFAULT_BASE, BaseParams, base_kind, base_params_from
from .corrector.params import CorrectorParams
from .detector import DetectorParams
from .eskf import ESKFParams

__all__ = [
    "BaselineMethodParams", "DetectorMethodParams", "EskfMethodParams", "GyroOnlyMethodParams",
    "MadgwickParams", "MagShieldParams", "MethodParams", "VQFParams", "run",
]


class MethodParams:
    """Base of the typed parameter classes: ``method`` names the method, :meth:`to_dict` gives
    the ``params`` dict :func:`~magshield.method.pipeline.run_method` takes."""

    method: ClassVar[str]

    def to_dict(self) -> dict[str, Any]:
        raise NotImplementedError


def _default_base() -> BaseParams:
    return base_params_from(*DEFAULT_BASE)


def _base_dict(base: BaseParams) -> dict[str, Any]:
    kind = base_kind(base)
    return {"base": kind, kind: base.to_dict()}


@dataclass
class BaselineMethodParams(MethodParams):
    """``baseline``: the norm detector only (k = 1, the paper's baseline) on a base filter
    (:class:`~magshield.method.base.VQFBaseParams` or :class:`ESKFParams`; default: the default
    base, :data:`magshield.method.base.DEFAULT_BASE`)."""

    method: ClassVar[str] = "baseline"
    base: BaseParams = field(default_factory=_default_base)
    eps_m: float = DetectorParams().eps_m  #: the norm test ``| |m| - 1 | < eps_m`` (normalised)

    def to_dict(self) -> dict[str, Any]:
        return {**_base_dict(self.base), "detector": {"k": 1, "eps_m": self.eps_m}}


@dataclass
class GyroOnlyMethodParams(BaselineMethodParams):
    """``gyro-only``: the base filter with the magnetometer only in the first ``init_s``
    seconds (where the norm test accepts it), never after."""

    method: ClassVar[str] = "gyro-only"
    init_s: float = 1.0

    def to_dict(self) -> dict[str, Any]:
        return {**super().to_dict(), "init_s": self.init_s}


@dataclass
class EskfMethodParams(MethodParams):
    """``eskf-PRESET`` (k = 1) / ``eskf-PRESET-detector`` (k > 1): an ESKF preset under the
    norm or the pose-aware detector. ``eskf``: the filter's values (None: the preset's)."""

    preset: str = "paper"
    eskf: ESKFParams | None = None
    detector: DetectorParams = field(default_factory=lambda: DetectorParams(k=1))

    @property
    def method(self) -> str:  # type: ignore[override]
        return f"eskf-{self.preset}" + ("" if self.detector.k == 1 else "-detector")

    def to_dict(self) -> dict[str, Any]:
        e = {"preset": self.preset} if self.eskf is None else self.eskf.to_dict()
        return {"base": "eskf", "eskf": e, "detector": self.detector.to_dict()}


@dataclass
class DetectorMethodParams(MethodParams):
    """``detector``: the pose-aware detector (k = 3 by default) gating a base filter (default:
    the default base)."""

    method: ClassVar[str] = "detector"
    base: BaseParams = field(default_factory=_default_base)
    detector: DetectorParams = field(default_factory=lambda: DetectorParams(k=3))

    def to_dict(self) -> dict[str, Any]:
        return {**_base_dict(self.base), "detector": self.detector.to_dict()}


@dataclass
class MagShieldParams(DetectorMethodParams):
    """``magshield``: the detector stage, then the weighted neural yaw correction."""

    method: ClassVar[str] = "magshield"
    corrector: CorrectorParams = field(default_factory=CorrectorParams)

    def to_dict(self) -> dict[str, Any]:
        return {**super().to_dict(), "corrector": asdict(self.corrector)}


@dataclass
class VQFParams(MethodParams):
    """``vqf``: the VQF peer; ``options`` are keyword arguments of ``vqf.VQF`` (e.g. ``tauAcc``,
    ``magDistRejectionEnabled``), empty = VQF's defaults."""

    method: ClassVar[str] = "vqf"
    options: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return dict(self.options)


@dataclass
class MadgwickParams(MethodParams):
    """``madgwick``: the Madgwick MARG peer; ``gain`` is its beta (ahrs's default 0.041)."""

    method: ClassVar[str] = "madgwick"
    gain: float = 0.041

    def to_dict(self) -> dict[str, Any]:
        return {"gain": self.gain}


def run(rec: Recording, method: str | MethodParams = "magshield", *,
        params: Mapping[str, Any] | None = None, pose_source: Any = None) -> Readings:
    """Run a method on the raw part of ``rec``.

    method: a name in ``METHODS`` (then ``params`` is its dict, as in a suite file) or a typed
    :class:`MethodParams` (which carries its name; then ``params`` must be None).
    pose_source: for the pose-aware detector (see :mod:`magshield.method.pose_source`).
    """
    from .pipeline import run_method

    if isinstance(method, MethodParams):
        if params is not None:
            raise ValueError(f"run: give parameters either typed ({type(method).__name__}) or "
                             f"as params=, not both")
        method, params = method.method, method.to_dict()
    return run_method(rec, method, params=params, pose_source=pose_source)
