"""Suite files: parse a TOML suite into :class:`Suite` and its :class:`Scenario` list.

The format is described in :mod:`magshield.eval.suite`.
"""

from __future__ import annotations

import hashlib
import itertools
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from ...config import tomllib
from ...constants import DEFAULT_RATE_HZ, MAX_CLIP_DURATION_S, MAX_RATE_HZ
from ...errors import SuiteError
from ...resources import SUITES_SUBDIR, shipped_dir
from ..metrics import MetricsParams

_PKG = Path(__file__).resolve().parents[2]
#: Where shipped suites live: ``magshield/suites/`` inside the package (importlib.resources).
BENCH_DIR = shipped_dir(SUITES_SUBDIR)


@dataclass(frozen=True)
class Scenario:
    """One simulation setting; every method of the suite runs on its Recording."""

    scene: str
    clip: str
    sensor: str = "consumer"
    seed: int = 0
    duration_s: float | None = 20.0
    rate_hz: float = DEFAULT_RATE_HZ
    clip_params: dict[str, Any] = field(default_factory=dict)
    transforms: tuple[dict[str, Any], ...] = ()
    perturb_placement: bool = False
    name: str = ""

    @property
    def id(self) -> str:
        """A readable unique id: ``[name__]scene__clip__sensor__sSEED``."""
        scene = Path(self.scene).stem if self.scene.endswith(".toml") else self.scene
        parts = [self.name] if self.name else []
        parts += [scene, Path(self.clip).stem, self.sensor, f"s{self.seed}"]
        return "__".join(_safe(p) for p in parts)

    def key_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["transforms"] = [dict(t) for t in self.transforms]
        if self.scene.endswith(".toml"):  # a scene file: its content is part of the input
            d["scene_file_sha"] = file_sha(Path(self.scene))
        if Path(self.clip).suffix in (".npz", ".bvh"):
            d["clip_file_sha"] = file_sha(Path(self.clip))
        return d


def _safe(s: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in str(s))


@dataclass
class Suite:
    """A parsed suite: its scenarios, methods and settings (see the module docstring)."""

    name: str
    scenarios: list[Scenario]
    methods: list[str]
    description: str = ""
    method_params: dict[str, dict[str, Any]] = field(default_factory=dict)
    metrics: dict[str, Any] = field(default_factory=dict)
    path: Path | None = None


_SCENARIO_KEYS = {"scene", "clip", "sensor", "seed", "seeds", "duration_s", "rate_hz",
                  "clip_params", "transforms", "perturb_placement", "name", "scenes", "clips",
                  "sensors"}
_TOP_KEYS = {"name", "description", "methods", "defaults", "metrics", "params", "grid",
             "scenario"}


#: Suites renamed, old name -> (new name, why): the error for an old name says both.
RENAMED_SUITES: dict[str, tuple[str, str]] = {
    "paper": ("ablation", "it runs the ablation design of the paper's Table 2 on simulated "
                          "sessions; it does not reproduce the paper's data or figures"),
}


def resolve_suite_path(name_or_path: str | os.PathLike) -> Path:
    """``ablation`` -> ``magshield/suites/ablation.toml``; a path is taken as it is."""
    if isinstance(name_or_path, str) and name_or_path in RENAMED_SUITES:
        new, why = RENAMED_SUITES[name_or_path]
        raise SuiteError(f"the suite {name_or_path!r} is now called {new!r} ({why}): "
                         f"run 'magshield bench {new}'")
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        if not p.exists():
            raise SuiteError(f"{p}: no such suite file")
        return p
    cand = BENCH_DIR / f"{name_or_path}.toml"
    if not cand.exists():
        shipped = sorted(f.stem for f in BENCH_DIR.glob("*.toml")) if BENCH_DIR.exists() else []
        raise SuiteError(f"no suite named {str(name_or_path)!r}: {cand} does not exist; "
                         f"shipped suites: {shipped}")
    return cand


def load_suite(name_or_path: str | os.PathLike | dict[str, Any]) -> Suite:
    """Parse a suite from a name (``magshield/suites/NAME.toml``), a TOML path, or a parsed dict."""
    if isinstance(name_or_path, dict):
        return parse_suite(name_or_path, where="suite dict", base=Path.cwd())
    path = resolve_suite_path(name_or_path)
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise SuiteError(f"{path}: not valid TOML ({e})") from None
    suite = parse_suite(data, where=str(path), base=path.parent)
    suite.path = path
    return suite


def parse_suite(data: dict[str, Any], where: str = "suite", base: Path | None = None) -> Suite:
    """Build a :class:`Suite` from parsed TOML; errors name ``where`` and the key."""
    base = base or Path.cwd()
    bad = sorted(set(data) - _TOP_KEYS)
    if bad:
        raise SuiteError(f"{where}: unknown key(s) {bad}; known: {sorted(_TOP_KEYS)}")
    methods = data.get("methods")
    if not methods or not isinstance(methods, list) or not all(isinstance(m, str) for m in methods):
        raise SuiteError(f"{where}: key 'methods' must be a non-empty list of method names")
    defaults = dict(data.get("defaults", {}))
    _check_keys(defaults, f"{where}: [defaults]")
    scenarios: list[Scenario] = []
    grid = data.get("grid")
    if grid:
        _check_keys(grid, f"{where}: [grid]")
        for k in ("scenes", "clips"):
            if not grid.get(k):
                raise SuiteError(f"{where}: [grid] needs a non-empty list '{k}'")
        sensors = grid.get("sensors", [defaults.get("sensor", "consumer")])
        seeds = grid.get("seeds", [defaults.get("seed", 0)])
        for scene, clip, sensor, seed in itertools.product(grid["scenes"], grid["clips"],
                                                           sensors, seeds):
            entry = {**defaults, **{k: v for k, v in grid.items()
                                    if k not in ("scenes", "clips", "sensors", "seeds")},
                     "scene": scene, "clip": clip, "sensor": sensor, "seed": seed}
            scenarios.append(_scenario(entry, f"{where}: [grid]", base))
    for k, entry in enumerate(data.get("scenario", [])):
        loc = f"{where}: [[scenario]] #{k} ({entry.get('name', '')})"
        _check_keys(entry, loc)
        e = {**defaults, **entry}
        seeds = e.pop("seeds", [e.get("seed", 0)])
        for seed in seeds:
            scenarios.append(_scenario({**e, "seed": seed}, loc, base))
    if not scenarios:
        raise SuiteError(f"{where}: no scenarios: give a [grid] or [[scenario]] entries")
    ids = [s.id for s in scenarios]
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup:
        raise SuiteError(f"{where}: duplicate scenario id(s) {dup}: give them distinct 'name's")
    params = data.get("params", {})
    if not isinstance(params, dict) or not all(isinstance(v, dict) for v in params.values()):
        raise SuiteError(f"{where}: [params.METHOD] must be tables")
    # Every method and its parameters checked now, not scenario by scenario at run time.
    from ...errors import InputError
    from ...method.pipeline import check_method_params

    for m in methods:
        try:
            check_method_params(m, params.get(m))
        except (InputError, ValueError) as e:
            key = f"[params.{m}]" if m in params else "'methods'"
            raise SuiteError(f"{where}: {key}: {e}") from None
    extra = sorted(set(params) - set(methods))
    if extra:
        raise SuiteError(f"{where}: [params.METHOD] for method(s) {extra} the suite does not "
                         f"run (key 'methods': {list(methods)})")
    metrics = dict(data.get("metrics", {}))
    try:
        MetricsParams.from_dict(metrics)
    except (TypeError, ValueError) as e:
        raise SuiteError(f"{where}: [metrics]: {e}") from None
    return Suite(name=str(data.get("name", Path(where).stem)), scenarios=scenarios,
                 methods=list(methods), description=str(data.get("description", "")),
                 method_params={k: dict(v) for k, v in params.items()}, metrics=metrics)


def _check_keys(d: dict[str, Any], loc: str) -> None:
    bad = sorted(set(d) - _SCENARIO_KEYS)
    if bad:
        raise SuiteError(f"{loc}: unknown key(s) {bad}; known: {sorted(_SCENARIO_KEYS)}")


def _scenario(e: dict[str, Any], loc: str, base: Path) -> Scenario:
    for k in ("scene", "clip"):
        if not isinstance(e.get(k), str) or not e[k]:
            raise SuiteError(f"{loc}: key '{k}' must be a scene / clip name, got {e.get(k)!r}")
    scene = e["scene"]
    if scene.endswith(".toml"):
        p = Path(scene) if Path(scene).is_absolute() else (base / scene)
        if not p.exists():
            raise SuiteError(f"{loc}: key 'scene' names {scene!r}, but {p} does not exist")
        scene = str(p.resolve())
    clip = e["clip"]
    if Path(clip).suffix in (".npz", ".bvh"):
        p = Path(clip) if Path(clip).is_absolute() else (base / clip)
        clip = str(p.resolve())
    transforms = e.get("transforms", [])
    if not isinstance(transforms, list) or not all(isinstance(t, dict) for t in transforms):
        raise SuiteError(f"{loc}: key 'transforms' must be a list of tables")
    dur = e.get("duration_s")
    rate, seed = e.get("rate_hz", DEFAULT_RATE_HZ), e.get("seed", 0)
    if isinstance(rate, bool) or not isinstance(rate, int | float) or not 0 < rate <= MAX_RATE_HZ:
        raise SuiteError(f"{loc}: key 'rate_hz' = {rate!r}: expected a rate in Hz, > 0 and at "
                         f"most {MAX_RATE_HZ:g}")
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**32:
        raise SuiteError(f"{loc}: key 'seed' = {seed!r}: expected an integer 0 .. {2**32 - 1}")
    if dur is not None and (isinstance(dur, bool) or not isinstance(dur, int | float)
                            or not 0 < dur <= MAX_CLIP_DURATION_S):
        raise SuiteError(f"{loc}: key 'duration_s' = {dur!r}: expected seconds > 0 and at "
                         f"most {MAX_CLIP_DURATION_S:g}")
    sensor = e.get("sensor", "consumer")
    if not isinstance(sensor, str) or not sensor:
        raise SuiteError(f"{loc}: key 'sensor' must be a sensor preset or file, got {sensor!r}")
    if Path(sensor).suffix not in (".toml", ".json"):
        from ...sim.sensors import get_sensor_model

        try:
            get_sensor_model(sensor)
        except ValueError as err:
            raise SuiteError(f"{loc}: key 'sensor': {err}") from None
    try:
        return Scenario(
            scene=scene, clip=clip, sensor=str(e.get("sensor", "consumer")),
            seed=int(e.get("seed", 0)), duration_s=None if dur is None else float(dur),
            rate_hz=float(e.get("rate_hz", DEFAULT_RATE_HZ)),
            clip_params=dict(e.get("clip_params", {})),
            transforms=tuple(dict(t) for t in transforms),
            perturb_placement=bool(e.get("perturb_placement", False)), name=str(e.get("name", "")),
        )
    except (TypeError, ValueError) as err:
        raise SuiteError(f"{loc}: {err}") from None


def file_sha(path: Path) -> str:
    """The first 16 hex digits of the file's SHA-256 (``"missing"`` if it does not exist)."""
    return hashlib.sha256(path.read_bytes()).hexdigest()[:16] if path.exists() else "missing"
