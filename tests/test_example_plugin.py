"""The worked-example plugin ``examples/navbench-depth``, installed from its own directory into a fresh environment.

A new venv gets this environment's packages through a ``.pth`` file (its site-packages for the dependencies and
navbench's distribution metadata, and the source roots of navbench and the first-party plugins, which the editable
install exposes through an import hook that plain ``.pth`` paths do not run). Then ``pip install --no-index --no-deps
--no-build-isolation`` builds and installs navbench-depth as a real wheel — from a copy of its directory, so the
build leaves no ``build/`` or ``*.egg-info`` in the source tree. Everything after that goes through the entry point
alone: no ``-p``, no ``PYTHONPATH``.
"""

from __future__ import annotations

import importlib.metadata
import importlib.util
import json
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

import navbench
from navbench.study.results import open_cell

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "navbench-depth"
GUIDE = ROOT / "docs" / "authoring.md"
DEPTH_COMPONENTS = {("sensor", "depth"), ("aiding", "depth"), ("aiding", "depth_bias"), ("strategy", "unaided+depth"),
                    ("strategy", "vd-l1+depth"), ("strategy", "unaided+depth_bias")}
#: Environment variables that would change which plugins or modules the fresh environment sees.
_ISOLATE = ("PYTHONPATH", "PYTHONHOME", "NAVBENCH_DISABLE_PLUGIN_AUTOLOAD", "NAVBENCH_BLOCK_PLUGINS", "VIRTUAL_ENV")


@dataclass(frozen=True)
class FreshEnv:
    python: Path
    site_packages: Path
    env: dict[str, str]
    cwd: Path

    def run(self, *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
        return subprocess.run([str(self.python), *args], cwd=self.cwd, env=self.env, capture_output=True, text=True,
                              timeout=timeout)


def _dev_paths() -> list[str]:
    """This environment's site-packages, then the source roots of navbench and of its own entry-point plugins."""
    paths = [sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"],
             str(Path(navbench.__file__).resolve().parents[1])]
    for ep in importlib.metadata.entry_points(group="navbench"):
        if ep.dist is not None and ep.dist.name == "navbench":
            spec = importlib.util.find_spec(ep.module)
            paths.append(str(Path(spec.origin).resolve().parents[1]))  # .../plugins for plugins/navbench_x/__init__
    return list(dict.fromkeys(paths))


@pytest.fixture(scope="module")
def fresh_env(tmp_path_factory) -> FreshEnv:
    base = tmp_path_factory.mktemp("example-plugin")
    source = base / "navbench-depth"
    shutil.copytree(EXAMPLE, source, ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__",
                                                                    ".pytest_cache"))
    venv = base / "venv"
    # --without-pip: the pip (and setuptools) of this environment come in through the .pth file below.
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    python = venv / "bin" / "python"
    site_packages = Path(subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True, capture_output=True, text=True).stdout.strip())
    (site_packages / "navbench-dev.pth").write_text("\n".join(_dev_paths()) + "\n", encoding="utf-8")
    env = {k: v for k, v in os.environ.items() if k not in _ISOLATE}
    env.update(PYTHONNOUSERSITE="1", PYTHONDONTWRITEBYTECODE="1", PIP_DISABLE_PIP_VERSION_CHECK="1")
    # NAVBENCH_CACHE_DIR comes from the session (tests/conftest.py): the truths are shared with the other tests.
    fresh = FreshEnv(python, site_packages, env, base)
    pip = fresh.run("-m", "pip", "install", "--no-index", "--no-deps", "--no-build-isolation", "--no-cache-dir",
                    str(source))
    assert pip.returncode == 0, (f"pip could not install examples/navbench-depth (this environment needs "
                                 f"setuptools >= 70.1, see the test extras of pyproject.toml):\n{pip.stdout}\n"
                                 f"{pip.stderr}")
    return fresh


def test_installed_copy_is_the_one_imported(fresh_env):
    out = fresh_env.run("-c", "import navbench_depth; print(navbench_depth.__file__)")
    assert out.returncode == 0, out.stderr
    assert Path(out.stdout.strip()).is_relative_to(fresh_env.site_packages)  # the wheel, not the source tree


def test_plugins_lists_the_depth_components(fresh_env):
    out = fresh_env.run("-m", "navbench.cli", "plugins", "--json")
    assert out.returncode == 0, out.stderr
    rows = {(r["kind"], r["id"]): r for r in json.loads(out.stdout)}
    assert {key for key, r in rows.items() if r["distribution"] == "navbench-depth"} == DEPTH_COMPONENTS
    for key in DEPTH_COMPONENTS:
        assert (rows[key]["module"], rows[key]["distribution"], rows[key]["version"]) == (
            "navbench_depth", "navbench-depth", "0.1.0"), rows[key]
    assert rows[("strategy", "unaided")]["distribution"] == "navbench"  # first-party ones still there


def test_plugin_passes_its_own_tests_and_the_conformance_kit(fresh_env):
    out = fresh_env.run("-m", "pytest", "-v", "-p", "no:cacheprovider", str(EXAMPLE / "tests"))
    assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-2000:]
    assert "test_depth.py::test_depth_aiding_conforms PASSED" in out.stdout  # the kit ran, and passed


def guide_matrix() -> str:
    """The one ```toml block of docs/authoring.md with a [matrix] table: the guide's example is what runs here."""
    blocks = [b for b in re.findall(r"```toml\n(.*?)```", GUIDE.read_text(encoding="utf-8"), flags=re.S)
              if "\n[matrix]" in b]
    assert len(blocks) == 1, f"docs/authoring.md must have exactly one ```toml block with [matrix], has {len(blocks)}"
    return blocks[0]


MATRIX = tomllib.loads(guide_matrix())
#: The depth source's first update (its samples are at 1/rate_hz, 2/rate_hz, …).
FIRST_DEPTH_SAMPLE_S = 1.0 / MATRIX["sensors"]["depth"]["rate_hz"]
SETTLE_S = MATRIX["matrix"]["settle_s"]
PAIRS = [("unaided", "unaided+depth"), ("vd-l1", "vd-l1+depth")]


@pytest.fixture(scope="module")
def matrix_dir(fresh_env) -> Path:
    (fresh_env.cwd / "depth.toml").write_text(guide_matrix(), encoding="utf-8")
    out = fresh_env.run("-m", "navbench.cli", "matrix", "depth.toml", "--workers", "1", "--out", "results",
                        "--quiet")
    assert out.returncode == 0, out.stdout + out.stderr
    return fresh_env.cwd / "results"


def test_matrix_runs_the_plugin_through_its_entry_point(matrix_dir):
    manifest = json.loads((matrix_dir / "manifest.json").read_text())
    assert set(manifest["cells"]) == set(MATRIX["matrix"]["strategies"]) >= {cell for pair in PAIRS for cell in pair}
    assert all(cell["status"] == "complete" for cell in manifest["cells"].values())
    assert manifest["plugins"]["navbench_depth"] == {"distribution": "navbench-depth", "version": "0.1.0"}


@pytest.mark.parametrize(("first_party", "with_depth"), PAIRS)
def test_cells_share_noise_draws(matrix_dir, first_party, with_depth):
    # Until the first depth sample both filters run the same operations on the same data, so every recorded
    # quantity must be bitwise equal: t = 0 holds the initial-error draws (stream "init"), t = 0.1 s five filter steps
    # driven by the IMU noise, the magnetometer noise and (vd-l1) the perturbed-model draws. Any draw keyed by the
    # strategy (or by the cell, or by the set of sensors) would differ here. Afterwards the depth updates must
    # change the solution, or the comparison would be vacuous.
    a, b = open_cell(matrix_dir, first_party), open_cell(matrix_dir, with_depth)
    before = a.time.values < FIRST_DEPTH_SAMPLE_S - 1e-9
    assert before.sum() >= 2  # at least t = 0 and one output step after the first filter updates
    shared = [name for name in a.data_vars if name in b.data_vars and "time" in a[name].dims]
    assert {"pos_err", "vel_err", "att_err", "nees", "nis_magnetometer"} <= set(shared)
    assert np.isfinite(a["nis_magnetometer"].values[:, 1]).all()  # the filter did update before t = 0.2 s
    for name in shared:
        np.testing.assert_array_equal(a[name].values[:, before], b[name].values[:, before], err_msg=name)
    assert not np.array_equal(a["pos_err"].values[:, -1], b["pos_err"].values[:, -1])


@pytest.mark.parametrize(("first_party", "with_depth"), PAIRS)
def test_depth_gauge_bounds_the_down_error(matrix_dir, first_party, with_depth):
    # Expectation: the transponder sits at the surface 200 m away, so the USBL constrains depth only through the
    # elevation of the line of sight (6 mm RDOA noise over a 0.3 m baseline: ~0.02 rad per fix, metres at 200 m), so the
    # unaided (and vd-l1) down error stays at metres after the 5 m initial error. The gauge observes δp_d directly with
    # σ = 0.05 m at 5 Hz, so the filter holds it at the gauge's noise level or below. Measured (seed 7, 4 runs):
    # 3.5 m (unaided) and 2.2 m (vd-l1, the paper's VD noise) without, 0.011-0.033 m per run with depth; the bounds
    # below (0.1 m = 2σ of one gauge sample, per run, and a tenfold reduction of the cell RMS) leave margins of 3x or
    # more.
    a, b = open_cell(matrix_dir, first_party), open_cell(matrix_dir, with_depth)
    settled = a.time.values >= SETTLE_S  # the initial transient is not what the gauge is for
    down_a = a["pos_err"].values[:, settled, 2].astype(float)
    down_b = b["pos_err"].values[:, settled, 2].astype(float)
    rms_b_per_run = np.sqrt(np.mean(down_b**2, axis=1))
    assert np.all(rms_b_per_run < 0.1), rms_b_per_run
    assert np.sqrt(np.mean(down_b**2)) < 0.1 * np.sqrt(np.mean(down_a**2))
    assert not b["diverged"].values.any()
