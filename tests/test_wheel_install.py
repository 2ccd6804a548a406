"""navbench installed from its wheel into a fresh environment outside the repository, then used from elsewhere.

The wheel is built (offline: ``pip wheel --no-deps --no-build-isolation --no-index``) from a copy of the working
tree's files as git sees them (tracked and untracked-not-ignored, ``git ls-files -co --exclude-standard``), so
uncommitted changes are tested and no ``build/`` or ``*.egg-info`` lands in the checkout. A new venv gets the
*dependencies* from this environment, but neither navbench's editable install nor the repository's source roots:
for each site-packages directory of this environment a directory of symlinks to its entries is made, leaving out
navbench's own (``navbench*`` packages and ``navbench-*.dist-info``), the editable-install hook
(``__editable__*``) and every ``.pth`` file, and the fresh venv's site-packages gets one ``.pth`` file naming those
directories. The symlink directories are plain ``sys.path`` entries (``.pth`` files in them are not processed), so
nothing of the repository can come in through them; the tests assert it (``import navbench`` fails before the wheel is
installed, and afterwards navbench, its first-party plugins and its distribution metadata resolve to the fresh venv).

Then, in a working directory outside the repository with ``PYTHONPATH``, ``VIRTUAL_ENV`` and every ``NAVBENCH_*``
variable removed (``NAVBENCH_CACHE_DIR`` set into the test's tmp directory), the installed console script and the
conformance kit run with their defaults: the named scenario ``morgado2014`` (package data of the plugin
``navbench_morgado2014``) and the kit's default scenario must come from the installed distribution, not the source
tree.
"""

from __future__ import annotations

import fnmatch
import os
import re
import shutil
import site
import subprocess
import sys
import time
import tomllib
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # a wheel build, a cold truth and numba cache, a 5-cell matrix: minutes, not seconds

ROOT = Path(__file__).resolve().parents[1]
#: Names in this environment's site-packages that belong to navbench's own (editable) install.
_OWN = ("navbench", "navbench-*", "navbench_*", "navbench.*", "__editable__*", "*.pth", "__pycache__")
#: The named scenario of the paper (plugin navbench_morgado2014) and the runs of its matrix here.
SCENARIO_ID = "morgado2014"
RUNS = 2


@dataclass
class FreshEnv:
    venv: Path
    python: Path
    site_packages: Path
    env: dict[str, str]
    cwd: Path
    wheel: Path
    source: Path
    timings: dict[str, float] = field(default_factory=dict)

    def run(self, *args: str, step: str | None = None, timeout: float = 900) -> subprocess.CompletedProcess:
        """Run ``args`` (a program of the venv's bin/ when it names one, e.g. ``navbench``) in :attr:`cwd`."""
        program = self.venv / "bin" / args[0]
        argv = [str(program) if program.exists() else args[0], *args[1:]]
        start = time.perf_counter()
        out = subprocess.run(argv, cwd=self.cwd, env=self.env, capture_output=True, text=True, timeout=timeout)
        if step is not None:
            self.timings[step] = time.perf_counter() - start
            print(f"[wheel-install] {step}: {self.timings[step]:.1f} s, exit {out.returncode}")
        return out


def _source_files() -> list[str]:
    """The working tree's files as git sees them: tracked plus untracked-not-ignored, minus deleted ones."""
    if shutil.which("git") is None:
        pytest.skip("git is not installed")
    listed = subprocess.run(["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=ROOT, capture_output=True,
                            timeout=60)
    if listed.returncode != 0:
        pytest.skip(f"{ROOT} is not a git checkout: {listed.stderr.decode(errors='replace').strip()}")
    names = [n for n in listed.stdout.decode("utf-8", errors="surrogateescape").split("\0") if n]
    return sorted({n for n in names if (ROOT / n).is_file()})


def _copy_tree(dest: Path) -> None:
    for name in _source_files():
        target = dest / name
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / name, target)


def _dependency_dirs(base: Path) -> list[Path]:
    """One directory of symlinks per site-packages directory of this environment, without navbench's own entries."""
    dirs = []
    for i, sp in enumerate(dict.fromkeys(site.getsitepackages())):
        sp = Path(sp)
        if not sp.is_dir():
            continue
        mirror = base / f"deps-{i}"
        mirror.mkdir()
        for entry in sorted(sp.iterdir()):
            if any(fnmatch.fnmatch(entry.name.lower(), pattern) for pattern in _OWN):
                continue
            (mirror / entry.name).symlink_to(entry, target_is_directory=entry.is_dir())
        dirs.append(mirror)
    return dirs


def _isolated_environ(base: Path) -> dict[str, str]:
    drop = {"PYTHONPATH", "PYTHONHOME", "PYTHONSTARTUP", "VIRTUAL_ENV", "PYTHONUSERBASE", "PIP_TARGET", "PIP_PREFIX"}
    env = {k: v for k, v in os.environ.items() if k not in drop and not k.startswith("NAVBENCH_")}
    env.update(
        NAVBENCH_CACHE_DIR=str(base / "navbench-cache"),  # not ~/.cache, not the session cache of the other tests
        MPLCONFIGDIR=str(base / "mplconfig"),
        PYTHONNOUSERSITE="1",
        PYTHONDONTWRITEBYTECODE="1",  # the dependencies are symlinks into this environment: write nothing there
        PIP_DISABLE_PIP_VERSION_CHECK="1",
        PIP_NO_INDEX="1",
        PIP_NO_CACHE_DIR="1",
    )
    return env


@pytest.fixture(scope="module")
def fresh(tmp_path_factory) -> FreshEnv:
    base = tmp_path_factory.mktemp("wheel-install")
    timings: dict[str, float] = {}

    start = time.perf_counter()
    source = base / "src"
    _copy_tree(source)
    timings["copy"] = time.perf_counter() - start

    start = time.perf_counter()
    wheels = base / "wheels"
    env = _isolated_environ(base)
    built = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index",
                            "--no-cache-dir", "-w", str(wheels), str(source)],
                           cwd=base, env=env, capture_output=True, text=True, timeout=600)
    timings["wheel"] = time.perf_counter() - start
    assert built.returncode == 0, f"pip wheel failed:\n{built.stdout[-4000:]}\n{built.stderr[-4000:]}"
    found = sorted(wheels.glob("navbench-*.whl"))
    assert len(found) == 1, f"expected one navbench wheel in {wheels}, found {[p.name for p in wheels.iterdir()]}"

    start = time.perf_counter()
    venv = base / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120, env=env)
    python = venv / "bin" / "python"
    site_packages = Path(subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True, capture_output=True, text=True, env=env).stdout.strip())
    deps = _dependency_dirs(base)
    (site_packages / "navbench-deps.pth").write_text("".join(f"{d}\n" for d in deps), encoding="utf-8")
    elsewhere = base / "elsewhere"
    elsewhere.mkdir()
    fresh = FreshEnv(venv, python, site_packages, env, elsewhere, found[0], source, timings)
    timings["venv"] = time.perf_counter() - start

    # Before the wheel: navbench must not be importable at all, or the tests below would prove nothing.
    before = fresh.run("python", "-c", "import navbench")
    assert before.returncode != 0 and "No module named 'navbench'" in before.stderr, (
        f"the fresh venv sees a navbench before the wheel is installed:\n{before.stdout}{before.stderr}")

    install = fresh.run("python", "-m", "pip", "install", "--no-index", "--no-deps", str(found[0]), step="install")
    assert install.returncode == 0, f"pip install failed:\n{install.stdout[-4000:]}\n{install.stderr[-4000:]}"
    yield fresh
    print("[wheel-install] timings (s): " + ", ".join(f"{k} {v:.1f}" for k, v in fresh.timings.items()))


def _entry_point_modules(source: Path) -> dict[str, str]:
    pyproject = tomllib.loads((source / "pyproject.toml").read_text(encoding="utf-8"))
    return dict(pyproject["project"]["entry-points"]["navbench"])


def test_wheel_ships_the_package_data(fresh):
    # Every *.toml / *.json anywhere under a top-level package (navbench/, plugins/navbench_*/), subdirectories
    # without an __init__.py included (e.g. plugins/navbench_morgado2014/scenarios/): package-data patterns and
    # setuptools' package discovery decide what ships, and a data file left behind only shows up in an installed copy.
    with zipfile.ZipFile(fresh.wheel) as whl:
        names = set(whl.namelist())
    packages = [p for p in [fresh.source / "navbench", *sorted((fresh.source / "plugins").glob("navbench*"))]
                if (p / "__init__.py").is_file()]
    expected = set()
    for package in packages:
        top = package.parent
        for path in package.rglob("*"):
            if path.suffix in {".toml", ".json"} and path.is_file():
                expected.add(path.relative_to(top).as_posix())
    assert expected <= names, f"package data missing from {fresh.wheel.name}: {sorted(expected - names)}"
    for module in _entry_point_modules(fresh.source).values():
        assert f"{module.replace('.', '/')}/__init__.py" in names, f"plugin {module} missing from the wheel"


def test_fresh_env_imports_the_installed_wheel(fresh):
    modules = ["navbench", *_entry_point_modules(fresh.source).values()]
    script = (
        "import importlib, importlib.metadata as md, sys\n"
        f"for name in {modules!r}:\n"
        "    print('module', name, importlib.import_module(name).__file__)\n"
        "dists = [d for d in md.distributions() if d.metadata['Name'] == 'navbench']\n"
        "for d in dists:\n"
        "    print('dist', d.locate_file(''))\n"
        "print('finders', [type(f).__module__ for f in sys.meta_path])\n"
        "for p in sys.path:\n"
        "    print('path', p)\n"
    )
    out = fresh.run("python", "-c", script)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    files = {line.split()[1]: Path(line.split(maxsplit=2)[2]) for line in lines if line.startswith("module ")}
    assert set(files) == set(modules)
    for name, path in files.items():
        assert path.is_relative_to(fresh.site_packages), f"{name} imported from {path}, not the fresh venv"
    dists = [Path(line.split(maxsplit=1)[1]) for line in lines if line.startswith("dist ")]
    assert dists == [fresh.site_packages], f"navbench distributions seen: {dists}"
    assert "__editable__" not in out.stdout, out.stdout
    paths = [Path(line.split(maxsplit=1)[1]) for line in lines if line.startswith("path ") and len(line) > 5]
    assert not [p for p in paths if p.is_relative_to(ROOT)], f"repository on sys.path: {paths}"


def test_plugins_lists_the_first_party_plugins(fresh):
    out = fresh.run("navbench", "plugins", step="navbench plugins")
    assert out.returncode == 0, out.stderr
    listed = {line.split()[2] for line in out.stdout.splitlines()[2:] if len(line.split()) >= 3}
    missing = set(_entry_point_modules(fresh.source).values()) - listed
    assert not missing, f"'navbench plugins' does not list {sorted(missing)}:\n{out.stdout}"
    assert "usbl_tight" in out.stdout


def test_scenario_list_has_the_named_paper_scenario(fresh):
    # Coming with the plugin navbench_morgado2014 (the paper's matrix file as package data, scenario id morgado2014).
    out = fresh.run("navbench", "scenario", "list", step="navbench scenario list")
    assert out.returncode == 0, out.stdout + out.stderr
    # the id itself, not only morgado2014-calibrated / -nocurrent
    assert re.search(rf"(?<![\w.-]){re.escape(SCENARIO_ID)}(?![\w.-])", out.stdout), out.stdout


def test_named_matrix_and_report(fresh):
    store = fresh.cwd / "store"
    out = fresh.run("navbench", "matrix", SCENARIO_ID, "--runs", str(RUNS), "--out", "store",
                    step=f"navbench matrix {SCENARIO_ID} --runs {RUNS}")
    assert out.returncode == 0, out.stdout + out.stderr
    assert (store / "manifest.json").is_file() and (store / "runs.parquet").is_file()
    rep = fresh.run("navbench", "report", "store", "--out", "rep", step="navbench report")
    assert rep.returncode == 0, rep.stdout + rep.stderr
    assert (fresh.cwd / "rep" / "index.html").is_file(), sorted(p.name for p in (fresh.cwd / "rep").iterdir())


def test_conformance_kit_with_its_defaults(fresh):
    # The kit's default scenario (the paper's) must come with the installed distribution, not the source tree.
    script = ("from navbench.testing import check_aiding_source\n"
              "from navbench_usbl.aiding import UsblTightAiding\n"
              "check_aiding_source(UsblTightAiding)\n"
              "print('conformance ok')\n")
    out = fresh.run("python", "-c", script, step="conformance kit (usbl_tight, defaults)")
    assert out.returncode == 0, out.stdout + out.stderr[-4000:]
    assert "conformance ok" in out.stdout
