"""The package installs from a wheel and works away from the source tree.

Builds the wheel (no network: ``--no-build-isolation``), installs it with ``--no-deps`` into a
fresh virtual environment that sees the system's packages (so nothing is downloaded and no
unpinned torch is ever pulled), and runs ``magshield scenes``, ``magshield bench --list`` and a
2 s demo with two methods from an empty folder with no ``PYTHONPATH``.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _copy_source(dst: Path) -> None:
    """The files a wheel is built from (so the build leaves nothing in the working tree)."""
    shutil.copy2(REPO / "pyproject.toml", dst / "pyproject.toml")
    shutil.copy2(REPO / "README.md", dst / "README.md")
    shutil.copytree(REPO / "magshield", dst / "magshield",
                    ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))


def test_shipped_files_are_found_through_the_package():
    import magshield
    from magshield.eval.suite import BENCH_DIR, resolve_suite_path
    from magshield.sim.scenes import SCENES_DIR, scene_names

    pkg = Path(magshield.__file__).resolve().parent
    assert SCENES_DIR.resolve() == pkg / "scenes" or "MAGSHIELD_SCENES" in os.environ
    assert BENCH_DIR.resolve() == pkg / "suites"
    assert {"clean", "office", "kitchen", "server_room", "car_cabin"} <= set(scene_names())
    for name in ("ablation", "clean", "stress"):
        assert resolve_suite_path(name).parent.resolve() == pkg / "suites"


@pytest.mark.slow
def test_wheel_installs_and_runs_a_demo_from_another_folder(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    _copy_source(src)
    wheels = tmp_path / "wheels"
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env.update(PIP_NO_INDEX="1", PIP_DISABLE_PIP_VERSION_CHECK="1", OMP_NUM_THREADS="1")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps",
                    "--no-build-isolation", "-w", str(wheels), str(src)],
                   check=True, env=env, cwd=tmp_path, timeout=300)
    (whl,) = wheels.glob("magshield-*.whl")
    names = set(zipfile.ZipFile(whl).namelist())
    for f in ("magshield/scenes/office.toml", "magshield/scenes/README.md",
              "magshield/suites/ablation.toml", "magshield/suites/stress.toml",
              "magshield/suites/scenes/magnet_pass.toml", "magshield/weights/yaw_corrector.pt"):
        assert f in names, f

    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(venv)],
                   check=True, env=env, timeout=120)
    py = venv / "bin" / "python"
    subprocess.run([str(py), "-m", "pip", "install", "--quiet", "--no-deps", "--no-index",
                    str(whl)], check=True, env=env, timeout=300)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    exe = venv / "bin" / "magshield"

    def sh(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
        return subprocess.run([str(exe), *args], cwd=elsewhere, env=env, capture_output=True,
                              text=True, timeout=timeout)

    where = subprocess.run([str(py), "-c", "import magshield; print(magshield.__file__)"],
                           cwd=elsewhere, env=env, capture_output=True, text=True, check=True)
    assert str(venv) in where.stdout  # the wheel's copy, not the source tree
    r = sh("scenes", "--step-m", "1.0")
    assert r.returncode == 0, r.stderr
    assert "office" in r.stdout and "car_cabin" in r.stdout
    r = sh("bench", "stress", "--list")
    assert r.returncode == 0, r.stderr
    assert "magnet_pass" in r.stdout
    r = sh("demo", "--duration", "2", "--methods", "baseline,madgwick", "--no-rrd",
           "--out", "out/demo")
    assert r.returncode == 0, r.stdout + r.stderr
    assert (elsewhere / "out" / "demo" / "table.md").is_file()
    assert "baseline" in (elsewhere / "out" / "demo" / "table.md").read_text()
