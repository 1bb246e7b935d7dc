"""Scenario suites: scenes x clips x sensor presets x seeds x methods, run in parallel, cached.

A suite is a TOML file (``magshield/suites/NAME.toml``, or any path)::

    name = "ablation"
    description = "the ablation design of the paper's Table 2"
    methods = ["baseline", "detector", "magshield", "gyro-only", "vqf", "madgwick"]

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

The package is split by job: :mod:`.spec` (suite files -> :class:`Suite`), :mod:`.cache`
(code hashes, stage keys, the cache folder layout), :mod:`.runner` (worker processes, rows).

Caching: every simulation, method run and evaluation is stored in the cache folder under a hash
of its inputs (the scenario entry, the method and its parameters, the metrics parameters) and of
the code it depends on (the source files of the simulator, of the method side, of the metrics,
and the schema versions), so a rerun computes only what changed. ``run_suite`` returns what it
computed and what it found cached.

Example::

    from magshield.eval.suite import load_suite, run_suite
    suite = load_suite("ablation")               # magshield/suites/ablation.toml
    result = run_suite(suite, out_dir="out/ablation", workers=2)
    result.rows[0]["heading_rmse_deg"], result.stats
"""

from .cache import (
    CACHE_VERSION,
    Cache,
    code_versions,
    metrics_key,
    read_evaluation,
    recording_key,
    run_key,
    write_evaluation,
)
from .runner import (
    SuiteResult,
    collect_rows,
    make_recording,
    process_scenario,
    run_one_method,
    run_suite,
    scenario_fields,
)
from .spec import (
    BENCH_DIR,
    Scenario,
    Suite,
    SuiteError,
    load_suite,
    parse_suite,
    resolve_suite_path,
)

__all__ = [
    "BENCH_DIR", "CACHE_VERSION", "Cache", "Scenario", "Suite", "SuiteError", "SuiteResult",
    "code_versions", "collect_rows", "load_suite", "make_recording", "metrics_key", "parse_suite",
    "process_scenario", "read_evaluation", "recording_key", "resolve_suite_path", "run_key",
    "run_one_method", "run_suite", "scenario_fields", "write_evaluation",
]
