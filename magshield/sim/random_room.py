"""Random magnet rooms: the paper's training-data synthesis ("randomly placing magnets around a
virtual room", then superimposing the Earth field).

:func:`random_room` returns an ordinary :class:`~magshield.sim.scenes.Scene` (so it simulates,
draws and writes to TOML like the curated ones). Sources are placed where the person does not
walk, so no sensor ever ends up inside a magnet:

- *beside* the walk area: at a horizontal gap (``gap_m``) outside it, at body height
  (``height_m``); these make the strong, local disturbances of furniture and appliances;
- *under the floor* or *in the ceiling* anywhere over the walk area (``floor_ceiling_fraction``
  of them): weaker, wide disturbances that reach the middle of the walk area.

The walk area is the disc of ``walk_radius_m`` around the origin (the built-in clips centre their
path's bounding box there), or, given ``walk_path_W``, the actual path: then beside-sources keep
``gap_m[0]`` from every path point (horizontally) and the room grows to contain the path.

Strengths: the dipole moment magnitude is log-uniform in ``moment_Am2`` (default 2 - 150 A m^2:
from a neodymium block or a steel chair to a bare loudspeaker magnet, a radiator or a steel
cabinet), direction isotropic. A fraction ``shaped_fraction`` become cuboid / cylinder / sphere
magnets of polarisation log-uniform in ``polarization_T`` (ferrite 0.3 T to NdFeB 1.3 T) whose
volume gives that moment (``V = |m| mu0 / J``), the rest point dipoles (steel objects).

How disturbed the defaults are (40 rooms, 3000 IMU-like samples each at 0.1 - 1.75 m height;
``python bench/bench_fields.py`` prints these figures): with ``walk_path_W`` (a 15 m path,
samples within 0.3 m of it) the median room has about 45 % of samples more than 5 % off in norm
and 20 % beyond the paper's 15 % (10th - 90th percentile of rooms: 7 - 32 %): disturbed often,
not everywhere, some rooms mild, some severe. Without a path (samples in the 3 m walk disc,
sources only beside it or in floor / ceiling) it is milder: about 18 % and 4 %. Pass the path
for training-data synthesis (``walk_path_W=clip.trans``).

Collisions: beside-sources keep ``gap_m[0]`` (0.4 m) horizontally from every path point and
overhead ones sit below the floor or above 2.5 m, so IMUs do not run into magnets; without a
path that holds only while the person stays inside the walk disc.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

from ..config import from_mapping
from ..constants import MU0
from .fields import CuboidSource, CylinderSource, DipoleSource, Source, SphereSource
from .scenes import Scene, SceneError


@dataclass
class RandomRoomParams:
    """Distributions of a random room. Ranges are (low, high); see the module docstring."""

    #: Number of sources, uniform integer in [low, high].
    count: tuple[int, int] = (10, 30)
    #: |dipole moment|, log-uniform, A m^2.
    moment_Am2: tuple[float, float] = (2.0, 150.0)
    #: Fraction of sources that are shaped magnets (cuboid / cylinder / sphere) not point dipoles.
    shaped_fraction: float = 0.5
    #: Polarisation of shaped magnets, log-uniform, T (ferrite ~0.3-0.4, NdFeB ~1.2-1.3).
    polarization_T: tuple[float, float] = (0.3, 1.3)
    #: Height of beside-the-walk sources, uniform, m.
    height_m: tuple[float, float] = (0.0, 2.0)
    #: Horizontal gap between beside-sources and the walk area (or the path), uniform, m.
    gap_m: tuple[float, float] = (0.4, 1.2)
    #: Fraction of sources under the floor or in the ceiling over the walk area.
    floor_ceiling_fraction: float = 0.4
    #: Depth of under-floor sources, uniform, m.
    floor_depth_m: tuple[float, float] = (0.05, 0.3)
    #: Height of ceiling sources, uniform, m (above the reach of a raised arm).
    ceiling_height_m: tuple[float, float] = (2.5, 3.0)
    #: Radius of the walk disc around the origin when no path is given, m.
    walk_radius_m: float = 3.0
    #: Room height, m (floor and ceiling sources sit within 0.5 m of the room box).
    room_height_m: float = 3.0
    #: Room floor size (x, y), m; None: just big enough for the walk area and every source.
    #: With a fixed size, sources that would fall outside it (plus the 0.5 m margin) are dropped.
    room_floor_m: tuple[float, float] | None = None
    #: Earth field: magnitude (uT), inclination and declination (deg), each uniform in a range.
    earth_magnitude_uT: tuple[float, float] = (50.0, 50.0)
    inclination_deg: tuple[float, float] = (60.0, 60.0)
    declination_deg: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, list | tuple):
                v = tuple(v)
                setattr(self, f.name, v)
                if f.name == "room_floor_m":  # a size, not a range
                    if len(v) != 2:
                        raise SceneError(f"RandomRoomParams.room_floor_m must be (x, y), got {v}")
                    continue
                if len(v) != 2 or v[0] > v[1]:
                    raise SceneError(f"RandomRoomParams.{f.name} must be (low, high) with "
                                     f"low <= high, got {v}")
        if self.count[0] < 0:
            raise SceneError(f"RandomRoomParams.count must be >= 0, got {self.count}")
        for name in ("moment_Am2", "polarization_T", "earth_magnitude_uT"):
            if getattr(self, name)[0] <= 0:
                raise SceneError(f"RandomRoomParams.{name} must be positive, got "
                                 f"{getattr(self, name)}")
        for name in ("shaped_fraction", "floor_ceiling_fraction"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise SceneError(f"RandomRoomParams.{name} must be in [0, 1], got "
                                 f"{getattr(self, name)}")
        if self.room_floor_m is not None and min(self.room_floor_m) <= 0:
            raise SceneError(f"RandomRoomParams.room_floor_m must be > 0, got {self.room_floor_m}")
        if self.gap_m[0] <= 0 or self.walk_radius_m <= 0 or self.room_height_m <= 0:
            raise SceneError("RandomRoomParams gap_m, walk_radius_m and room_height_m must be > 0")

    @classmethod
    def from_dict(cls, d: dict[str, Any] | None) -> RandomRoomParams:
        """From a config dict (TOML / JSON); unknown keys are an error naming them."""
        return from_mapping(cls, d, error=SceneError)

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}


def _log_uniform(rng: np.random.Generator, lo_hi: tuple[float, float]) -> float:
    lo, hi = lo_hi
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def _shaped(rng: np.random.Generator, p: RandomRoomParams, pos: np.ndarray, m_mag: float,
            label: str) -> Source:
    """A magnet of moment ``m_mag``: random shape, polarisation, aspect and orientation."""
    J = _log_uniform(rng, p.polarization_T)
    V = m_mag * MU0 / J
    orient = tuple(float(a) for a in np.round(rng.uniform(-180.0, 180.0, 3), 6))
    kind = int(rng.integers(3))
    position = tuple(map(float, pos))
    if kind == 0:
        aspect = np.exp(rng.uniform(-1.0, 1.0, 3))
        dims = aspect * (V / np.prod(aspect)) ** (1.0 / 3.0)
        return CuboidSource(label=label, position_m=position, dimension_m=tuple(map(float, dims)),
                            polarization_T=(0.0, 0.0, J), orientation_deg=orient)
    if kind == 1:
        h_over_d = math.exp(rng.uniform(-1.5, 0.5))  # discs to short rods
        d = (4.0 * V / (math.pi * h_over_d)) ** (1.0 / 3.0)
        return CylinderSource(label=label, position_m=position, diameter_m=d,
                              height_m=d * h_over_d, polarization_T=(0.0, 0.0, J),
                              orientation_deg=orient)
    d = (6.0 * V / math.pi) ** (1.0 / 3.0)
    return SphereSource(label=label, position_m=position, diameter_m=d,
                        polarization_T=(0.0, 0.0, J), orientation_deg=orient)


def random_room(
    seed_or_rng: int | np.random.Generator,
    params: RandomRoomParams | dict | None = None,
    *,
    walk_path_W: np.ndarray | None = None,
    name: str | None = None,
) -> Scene:
    """A random magnet room (seeded: the same seed gives the same scene, bit for bit).

    seed_or_rng: an int seed or a ``numpy.random.Generator``. params: distributions (defaults:
    :class:`RandomRoomParams`). walk_path_W: optional (..., 3) positions the person will occupy
    (e.g. ``clip.trans`` or IMU positions), m in W; sources then keep ``gap_m[0]`` horizontally
    from every one of them. name: the scene's name (default ``random_room_SEED``).
    """
    p = params if isinstance(params, RandomRoomParams) else RandomRoomParams.from_dict(params)
    rng = seed_or_rng if isinstance(seed_or_rng, np.random.Generator) else np.random.default_rng(
        int(seed_or_rng))
    if name is None:
        name = f"random_room_{int(seed_or_rng)}" if not isinstance(
            seed_or_rng, np.random.Generator) else "random_room"

    path_xy = None
    if walk_path_W is not None:
        path = np.asarray(walk_path_W, dtype=float).reshape(-1, 3)
        if len(path) == 0 or not np.all(np.isfinite(path)):
            raise SceneError("walk_path_W must hold finite (..., 3) positions")
        path_xy = path[:: max(1, len(path) // 2000), :2]  # a few thousand points suffice

    n = int(rng.integers(p.count[0], p.count[1] + 1))
    sources: list[Source] = []
    for k in range(n):
        m_mag = _log_uniform(rng, p.moment_Am2)
        overhead = rng.random() < p.floor_ceiling_fraction
        if overhead:
            if path_xy is None:
                r = p.walk_radius_m * math.sqrt(rng.random())
                a = rng.uniform(0, 2 * math.pi)
                xy = np.array([r * math.cos(a), r * math.sin(a)])
            else:
                xy = path_xy[int(rng.integers(len(path_xy)))] + rng.normal(size=2) * 0.5
            if rng.random() < 0.5:
                z = -rng.uniform(*p.floor_depth_m)
            else:
                z = min(rng.uniform(*p.ceiling_height_m), p.room_height_m + 0.4)
        else:
            z = rng.uniform(*p.height_m)
            if path_xy is None:
                r = p.walk_radius_m + rng.uniform(*p.gap_m)
                a = rng.uniform(0, 2 * math.pi)
                xy = np.array([r * math.cos(a), r * math.sin(a)])
            else:
                for _ in range(100):  # rejection: keep the minimum gap to the whole path
                    a = rng.uniform(0, 2 * math.pi)
                    xy = path_xy[int(rng.integers(len(path_xy)))] + rng.uniform(*p.gap_m) * \
                        np.array([math.cos(a), math.sin(a)])
                    if np.min(np.linalg.norm(path_xy - xy, axis=1)) >= p.gap_m[0]:
                        break
                else:
                    continue  # the path fills the area: drop this source
        pos = np.array([xy[0], xy[1], z])
        label = f"random {k}"
        if rng.random() < p.shaped_fraction:
            sources.append(_shaped(rng, p, pos, m_mag, label))
        else:
            m = m_mag * _unit(rng)
            sources.append(DipoleSource(label=label, position_m=tuple(map(float, pos)),
                                        moment_Am2=tuple(map(float, m)), radius_m=0.02))

    if p.room_floor_m is not None:
        from .scenes import ROOM_MARGIN_M

        half_fixed = np.asarray(p.room_floor_m, dtype=float) / 2 + ROOM_MARGIN_M
        sources = [s for s in sources if np.all(np.abs(s.center_W[:2]) <= half_fixed)]
    # Room: contains the walk area (or path) and every source, with the 0.5 m wall margin unused.
    if sources:
        xy_all = np.array([s.center_W[:2] for s in sources])
        extent = np.max(np.abs(xy_all), axis=0)
    else:
        extent = np.zeros(2)
    walk = np.full(2, p.walk_radius_m) if path_xy is None else np.max(np.abs(path_xy), axis=0)
    half = np.maximum(extent, walk) + 0.5
    # Whole decimetres: tidy files, and the room still holds every source.
    size = (math.ceil(20 * half[0]) / 10, math.ceil(20 * half[1]) / 10, float(p.room_height_m))
    if p.room_floor_m is not None:
        size = (float(p.room_floor_m[0]), float(p.room_floor_m[1]), float(p.room_height_m))
    mag_uT = rng.uniform(*p.earth_magnitude_uT)
    incl = rng.uniform(*p.inclination_deg)
    decl = rng.uniform(*p.declination_deg)
    desc = (f"Random magnet room: {len(sources)} sources, |m| log-uniform in "
            f"{list(p.moment_Am2)} A m^2, beside the walk area at a gap of {list(p.gap_m)} m "
            f"or under the floor / in the ceiling ({p.floor_ceiling_fraction:.0%}); "
            f"Earth {mag_uT:.1f} uT, inclination {incl:.1f} deg, declination {decl:.1f} deg.")
    return Scene(name=name, description=desc, room_size_m=size, earth_magnitude_T=mag_uT * 1e-6,
                 inclination_deg=float(incl), declination_deg=float(decl),
                 sources=tuple(sources))
