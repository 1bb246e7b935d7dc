"""Scenario suites: scenes x clips x sensor presets x seeds x methods, run in parallel, cached.

A suite is a TOML file (``bench/NAME.toml``, or any path)::

    name = "paper"
    description = "IMU-level ablation of the paper's table 2"
    methods = ["eskf", "detector", "magshield", "vqf", "madgwick"]

    [defaults]            # for every scenario unless it says otherwise
    duration_s = 20.0     # clip length (None: the clip's own)
    rate_hz = 100.0
    sensor = "consumer"

    [metrics]             # magshield.eval.metrics.MetricsParams
    warmup_s = 2.0

    [params.detector]     # per-method parameters handed to run_method
    k = 3

    [grid]                # the cross product: one scenario per combination
    scenes = ["office", "lab_bench"]
    clips = ["walk_turns"]
    sensors = ["consumer"]
    seeds = [0, 1]

    [[scenario]]          # explicit extra scenarios (any default may be overridden)
    name = "magnetised_larm"
    scene = "clean"
    clip = "walk_turns"
    seeds = [0]
    transforms = [{ kind = "hard_iron", imu = "larm", offset = [0.3, 0.0, 0.0] }]

A scene ending in ``.toml`` is a file path, relative to the suite file's folder. ``clip_params``
(a table) goes to the clip generator; ``transforms`` to
:func:`magshield.eval.transforms.apply_transforms`.

Caching: every simulation, method run and evaluation is stored in the cache folder under a hash
of its inputs (the scenario entry, the method and its parameters, the metrics parameters) and of
the code it depends on (the source files of the simulator, of the method side, of the metrics,
and the schema versions), so a rerun computes only what changed. ``run_suite`` returns what it
computed and what it found cached.

Example::

    from magshield.eval.suite import load_suite, run_suite
    suite = load_suite("paper")                  # bench/paper.toml
    result = run_suite(suite, out_dir="out/paper", workers=2)
    result.rows[0]["heading_rmse_deg"], result.stats
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import readings as readings_mod
from .. import recording as recording_mod
from ..config import tomllib
from ..readings import Readings
from ..recording import Recording, save_npz_atomic
from .metrics import MetricsParams, evaluate, flatten_metrics, orientation_errors, true_disturbed

#: Bump when the cache layout or what is stored changes.
CACHE_VERSION = "suite-cache/1"
#: Where shipped suites live: ``bench/`` beside the package.
BENCH_DIR = Path(__file__).resolve().parents[2] / "bench"
_PKG = Path(__file__).resolve().parents[1]


class SuiteError(ValueError):
    """A suite file or entry is invalid; the message names the file and the key."""


# ---- scenarios --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Scenario:
    """One simulation setting; every method of the suite runs on its Recording."""

    scene: str
    clip: str
    sensor: str = "consumer"
    seed: int = 0
    duration_s: float | None = 20.0
    rate_hz: float = 100.0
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
            d["scene_file_sha"] = _file_sha(Path(self.scene))
        if Path(self.clip).suffix in (".npz", ".bvh"):
            d["clip_file_sha"] = _file_sha(Path(self.clip))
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


def resolve_suite_path(name_or_path: str | os.PathLike) -> Path:
    """``paper`` -> ``bench/paper.toml``; a path is taken as it is."""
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
    """Parse a suite from a name (``bench/NAME.toml``), a TOML path, or an already-parsed dict."""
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
    try:
        return Scenario(
            scene=scene, clip=clip, sensor=str(e.get("sensor", "consumer")),
            seed=int(e.get("seed", 0)), duration_s=None if dur is None else float(dur),
            rate_hz=float(e.get("rate_hz", 100.0)), clip_params=dict(e.get("clip_params", {})),
            transforms=tuple(dict(t) for t in transforms),
            perturb_placement=bool(e.get("perturb_placement", False)), name=str(e.get("name", "")),
        )
    except (TypeError, ValueError) as err:
        raise SuiteError(f"{loc}: {err}") from None


# ---- hashing ----------------------------------------------------------------------------------


def _file_sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()[:16] if path.exists() else "missing"


def _tree_sha(paths: Iterable[Path]) -> str:
    h = hashlib.sha256()
    for p in sorted(paths):
        h.update(str(p.relative_to(_PKG.parent)).encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


def code_versions() -> dict[str, str]:
    """Hashes of the source each cached stage depends on.

    :func:`run_suite` takes them once at its start and hands them to its workers, so all keys
    of one run agree even if a source file is edited while it runs."""
    common = [_PKG / f for f in ("constants.py", "rotations.py", "skeleton.py", "recording.py")]
    sim = list((_PKG / "sim").rglob("*.py")) + list((_PKG / "sim").rglob("*.toml"))
    scenes_dir = _PKG.parent / "scenes"
    if scenes_dir.exists():
        sim += list(scenes_dir.glob("*.toml"))
    method = list((_PKG / "method").rglob("*.py")) + [_PKG / "readings.py"]
    weights = _PKG / "weights"
    if weights.exists():
        method += [p for p in weights.rglob("*") if p.is_file()]
    evald = [_PKG / "eval" / "metrics.py"]
    tr = [_PKG / "eval" / "transforms.py"]
    return {
        "cache": CACHE_VERSION,
        "recording_schema": recording_mod.SCHEMA_VERSION,
        "readings_schema": readings_mod.SCHEMA_VERSION,
        "sim": _tree_sha([p for p in common + sim + tr if p.exists()]),
        "method": _tree_sha([p for p in common + method if p.exists()]),
        "metrics": _tree_sha([p for p in common + evald if p.exists()]),
    }


def _hash(obj: Any) -> str:
    text = json.dumps(obj, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def recording_key(sc: Scenario, versions: dict[str, str] | None = None) -> str:
    v = versions or code_versions()
    return _hash({"scenario": sc.key_dict(), "sim": v["sim"], "schema": v["recording_schema"],
                  "cache": v["cache"]})


def run_key(sc: Scenario, method: str, params: dict[str, Any],
            versions: dict[str, str] | None = None) -> str:
    v = versions or code_versions()
    return _hash({"rec": recording_key(sc, v), "method": method, "params": params,
                  "code": v["method"], "schema": v["readings_schema"]})


def metrics_key(sc: Scenario, method: str, params: dict[str, Any], metrics: dict,
                versions: dict[str, str] | None = None) -> str:
    v = versions or code_versions()
    return _hash({"run": run_key(sc, method, params, v), "metrics": metrics,
                  "code": v["metrics"]})


# ---- one scenario -----------------------------------------------------------------------------


@dataclass
class Cache:
    """Cache folder layout: ``rec/KEY.npz``, ``run/KEY.npz``, ``eval/KEY.json`` + ``KEY.npz``."""

    root: Path

    def rec(self, key: str) -> Path:
        return self.root / "rec" / f"{key}.npz"

    def run(self, key: str) -> Path:
        return self.root / "run" / f"{key}.npz"

    def eval(self, key: str) -> Path:
        return self.root / "eval" / f"{key}.json"

    def series(self, key: str) -> Path:
        return self.root / "eval" / f"{key}.npz"


def make_recording(sc: Scenario) -> Recording:
    """Simulate the scenario (clip, scene, sensor, seed) and apply its transforms."""
    from ..sim.simulate import simulate  # the simulator, imported only where it is needed
    from .transforms import apply_transforms

    clip = _make_clip(sc)
    rec = simulate(clip, scene=sc.scene, sensor=sc.sensor, rate_hz=sc.rate_hz, seed=sc.seed,
                   perturb_placement=sc.perturb_placement)
    rec = apply_transforms(rec, sc.transforms, seed=sc.seed)
    rec.meta["scenario"] = sc.id
    return rec


def _make_clip(sc: Scenario):
    from ..sim import clips

    builtin = {c.name for c in clips.list_clips()}
    if sc.clip not in builtin:
        if sc.clip_params:
            raise SuiteError(f"scenario {sc.id}: 'clip_params' apply to built-in clips only, "
                             f"{sc.clip!r} is not one of {sorted(builtin)}")
        clip = clips.load_clip(sc.clip, seed=sc.seed)
        if sc.duration_s is not None:
            n = int(round(sc.duration_s * clip.fps)) + 1
            if n < clip.num_frames:
                clip = _cut_clip(clip, n)
        return clip
    kw: dict[str, Any] = dict(sc.clip_params)
    if sc.duration_s is not None:
        kw["duration_s"] = sc.duration_s
    return clips.make_clip(sc.clip, seed=sc.seed, **kw)


def _cut_clip(clip, n: int):
    from ..sim.clip import MotionClip

    return MotionClip(name=clip.name, joint_q=clip.joint_q[:n], trans=clip.trans[:n], fps=clip.fps,
                      betas=clip.betas, gender=clip.gender, source=clip.source, meta=clip.meta)


def run_one_method(rec: Recording, method: str, params: dict[str, Any] | None = None) -> Readings:
    """The method side on the raw streams only (never the truth)."""
    from ..method.pipeline import run_method

    return run_method(rec.raw(), method, params=params or None)


def _status_of(exc: BaseException, prefix: str = "skipped") -> str:
    msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    return f"{prefix}: {type(exc).__name__}: {msg}"[:300]


def process_scenario(sc: Scenario, methods: list[str], method_params: dict[str, dict],
                     metrics: dict, cache_root: str,
                     versions: dict[str, str] | None = None) -> dict[str, Any]:
    """Compute whatever of one scenario is not cached yet. Returns counts and per-method status.

    Runs in a worker process; everything it makes goes to the cache folder.
    """
    cache = Cache(Path(cache_root))
    versions = versions or code_versions()
    stats = {"simulated": 0, "methods_run": 0, "evaluated": 0, "status": {}}
    rk = recording_key(sc, versions)
    rec: Recording | None = None

    def get_rec() -> Recording:
        nonlocal rec
        if rec is None:
            p = cache.rec(rk)
            if p.exists():
                rec = Recording.load(p)
            else:
                rec = make_recording(sc)
                rec.save(p)
                stats["simulated"] += 1
        return rec

    for m in methods:
        params = method_params.get(m, {})
        ek = metrics_key(sc, m, params, metrics, versions)
        if cache.eval(ek).exists():
            stats["status"][m] = "ok"
            continue
        try:
            r_path = cache.run(run_key(sc, m, params, versions))
            if r_path.exists():
                rd = Readings.load(r_path)
            else:
                rd = run_one_method(get_rec(), m, params)
                rd.save(r_path)
                stats["methods_run"] += 1
        except Exception as e:  # noqa: BLE001 - one method failing must not stop the suite
            if rec is None and not cache.rec(rk).exists():
                raise  # the simulation itself failed: that is the scenario's error
            stats["status"][m] = _status_of(e)
            continue
        try:
            write_evaluation(cache, ek, get_rec(), rd, metrics)
        except Exception as e:  # noqa: BLE001 - e.g. readings that do not match the recording
            stats["status"][m] = _status_of(e, "not scored")
            continue
        stats["evaluated"] += 1
        stats["status"][m] = "ok"
    return stats


def write_evaluation(cache: Cache, key: str, rec: Recording, rd: Readings,
                     metrics: dict) -> None:
    """Metrics (JSON) and the per-frame series the plots need (npz) under ``key``."""
    m = evaluate(rec, rd, metrics)
    err = orientation_errors(rec, rd)
    save_npz_atomic(cache.series(key), {
        "t": np.asarray(rec.t, dtype=float),
        "heading_deg": np.degrees(err["heading"]).astype(np.float32),
        "yaw_deg": np.degrees(err["yaw"]).astype(np.float32),
        "true_disturbed": true_disturbed(rec),
        "flag": ~np.asarray(rd.mag_used, dtype=bool),
    })
    _write_json_atomic(cache.eval(key), m)


def _write_json_atomic(path: Path, obj: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".{os.getpid()}.tmp")
    tmp.write_text(json.dumps(_jsonable(obj), indent=1, sort_keys=True))
    os.replace(tmp, path)


def _jsonable(o: Any) -> Any:
    """NaN / inf become None (valid JSON); numpy scalars become Python numbers."""
    if isinstance(o, dict):
        return {str(k): _jsonable(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [_jsonable(v) for v in o]
    if isinstance(o, np.generic):
        o = o.item()
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return o


def _from_json(o: Any) -> Any:
    if isinstance(o, dict):
        return {k: _from_json(v) for k, v in o.items()}
    return float("nan") if o is None else o


# ---- the suite --------------------------------------------------------------------------------


@dataclass
class SuiteResult:
    """What a suite run produced: one row per (scenario, method), plus counts.

    rows: flat dicts (scenario fields, method, status, overall and per-IMU metrics).
    stats: ``{"simulated", "methods_run", "evaluated", "scenarios", "failed"}``.
    series: (scenario id, method) -> path of the per-frame series npz (for plots).
    """

    suite: Suite
    rows: list[dict[str, Any]]
    stats: dict[str, int]
    series: dict[tuple[str, str], Path]
    cache: Cache
    errors: dict[str, str] = field(default_factory=dict)
    versions: dict[str, str] = field(default_factory=dict)

    def recording(self, scenario: Scenario) -> Recording:
        return Recording.load(self.cache.rec(recording_key(scenario, self.versions or None)))

    def readings(self, scenario: Scenario, method: str) -> Readings | None:
        p = self.cache.run(run_key(scenario, method, self.suite.method_params.get(method, {}),
                                   self.versions or None))
        return Readings.load(p) if p.exists() else None


def _worker_init() -> None:
    # Two cores are shared by everything: one thread per worker process.
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        import torch

        torch.set_num_threads(1)
    except Exception:  # noqa: BLE001 - torch is only needed by the corrector
        pass


def run_suite(suite: Suite | str | os.PathLike, out_dir: str | os.PathLike | None = None, *,
              workers: int | None = None, cache_dir: str | os.PathLike | None = None,
              show_progress: bool | None = None,
              on_done: Callable[[str], None] | None = None) -> SuiteResult:
    """Run every scenario x method of ``suite`` that is not cached yet, then collect all rows.

    out_dir: where a report goes (the cache defaults to ``out_dir/cache``); workers: processes
    (default: min(scenarios, CPUs); 1 runs in this process). Scenarios whose simulation fails are
    reported in ``errors`` and get rows with that status; a method that fails gets a row whose
    ``status`` says why (e.g. the corrector's weights are missing).
    """
    from ..interface.progress import progress

    if not isinstance(suite, Suite):
        suite = load_suite(suite)
    out = Path(out_dir) if out_dir is not None else Path("out") / suite.name
    cache = Cache(Path(cache_dir) if cache_dir is not None else out / "cache")
    cache.root.mkdir(parents=True, exist_ok=True)
    versions = code_versions()
    todo = [sc for sc in suite.scenarios
            if not all(cache.eval(metrics_key(sc, m, suite.method_params.get(m, {}),
                                              suite.metrics, versions)).exists()
                       for m in suite.methods)]
    stats = {"scenarios": len(suite.scenarios), "simulated": 0, "methods_run": 0, "evaluated": 0,
             "failed": 0, "cached_scenarios": len(suite.scenarios) - len(todo)}
    status: dict[str, dict[str, str]] = {}
    errors: dict[str, str] = {}
    n_workers = workers if workers is not None else min(len(todo), os.cpu_count() or 1)
    n_workers = max(1, min(n_workers, max(len(todo), 1)))
    args = (suite.methods, suite.method_params, suite.metrics, str(cache.root), versions)
    bar = progress(total=len(todo), desc=f"suite {suite.name}", unit="scenario",
                   enabled=show_progress)

    def collect(sc: Scenario, res: dict[str, Any] | BaseException) -> None:
        if isinstance(res, BaseException):
            errors[sc.id] = _status_of(res, "failed")
            stats["failed"] += 1
        else:
            for k in ("simulated", "methods_run", "evaluated"):
                stats[k] += res[k]
            status[sc.id] = res["status"]
        bar.update(1)
        if on_done is not None:
            on_done(sc.id)

    if todo and n_workers == 1:
        for sc in todo:
            try:
                collect(sc, process_scenario(sc, *args))
            except Exception as e:  # noqa: BLE001
                collect(sc, e)
    elif todo:
        import multiprocessing as mp

        # spawn: a clean interpreter per worker (torch and MuJoCo do not like being forked).
        with ProcessPoolExecutor(n_workers, mp_context=mp.get_context("spawn"),
                                 initializer=_worker_init) as pool:
            futs = {pool.submit(process_scenario, sc, *args): sc for sc in todo}
            for f in as_completed(futs):
                try:
                    collect(futs[f], f.result())
                except Exception as e:  # noqa: BLE001
                    collect(futs[f], e)
    bar.close()
    rows, series = collect_rows(suite, cache, status, errors, versions)
    return SuiteResult(suite=suite, rows=rows, stats=stats, series=series, cache=cache,
                       errors=errors, versions=versions)


def scenario_fields(sc: Scenario) -> dict[str, Any]:
    scene = Path(sc.scene).stem if sc.scene.endswith(".toml") else sc.scene
    return {"scenario": sc.id, "name": sc.name, "scene": scene, "clip": Path(sc.clip).stem,
            "sensor": sc.sensor, "seed": sc.seed, "duration_s": sc.duration_s,
            "transforms": ";".join(t.get("kind", "?") for t in sc.transforms)}


def collect_rows(suite: Suite, cache: Cache, status: dict[str, dict[str, str]] | None = None,
                 errors: dict[str, str] | None = None, versions: dict[str, str] | None = None
                 ) -> tuple[list[dict[str, Any]], dict[tuple[str, str], Path]]:
    """Rows for every (scenario, method) from the cache (status for the ones not there)."""
    status = status or {}
    errors = errors or {}
    rows: list[dict[str, Any]] = []
    series: dict[tuple[str, str], Path] = {}
    for sc in suite.scenarios:
        for m in suite.methods:
            key = metrics_key(sc, m, suite.method_params.get(m, {}), suite.metrics, versions)
            row: dict[str, Any] = {**scenario_fields(sc), "method": m}
            p = cache.eval(key)
            if p.exists():
                row["status"] = "ok"
                row.update(flatten_metrics(_from_json(json.loads(p.read_text()))))
                series[(sc.id, m)] = cache.series(key)
            else:
                row["status"] = errors.get(sc.id) or status.get(sc.id, {}).get(m, "not run")
            rows.append(row)
    return rows, series
