"""The navbench CLI: --version, `navbench plugins` (table and --json), one-line errors and --debug tracebacks.

Plugins come from the fake distributions of tests/fake_plugins/ (first-party entry points are blocked).
"""

from __future__ import annotations

import functools
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import fake_plugins
import pytest

import navbench
from navbench import cli
from navbench.commands import plugins as plugins_command

FIELDS = ["kind", "id", "module", "distribution", "version", "description"]
GOOD_PLANT = {"kind": "plant", "id": "fake-plant", "module": "navbench_fake_good", "distribution": "navbench-fake-good",
              "version": "1.2.3", "description": "Fake plant that does nothing (plugin-loading tests)."}
EXPLICIT_DVL = {"kind": "aiding", "id": "fake-dvl", "module": "navbench_fake_explicit", "distribution": "",
                "version": "", "description": "Fake DVL aiding source (plugin-loading tests)."}
#: The console script next to the interpreter running the tests (the venv's bin/).
CONSOLE_SCRIPT = Path(sys.executable).with_name("navbench")


@pytest.fixture
def fake_site(monkeypatch):
    """``fake_site("good", ...)`` puts those fake distributions on sys.path and blocks every other entry point."""
    yield functools.partial(fake_plugins.isolate, monkeypatch)
    fake_plugins.forget_modules()


def run_cli(capsys, *argv: str) -> tuple[int, str, str]:
    code = cli.main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def parse_table(out: str) -> list[dict[str, str]]:
    """Rows of the `navbench plugins` table; columns are separated by two spaces or more, "-" is an empty cell."""
    header, rule, *lines = out.splitlines()
    assert set(rule) <= {"-", " "}
    keys = [h.lower() for h in re.split(r"\s{2,}", header)]
    rows = [dict(zip(keys, re.split(r"\s{2,}", line), strict=True)) for line in lines]
    return [{k: "" if v == "-" else v for k, v in row.items()} for row in rows]


def test_version(capsys):
    code, out, err = run_cli(capsys, "--version")
    assert (code, out, err) == (0, f"navbench {navbench.__version__}\n", "")


def test_no_command_is_a_usage_error(capsys):
    code, out, err = run_cli(capsys)
    assert code == 2 and out == ""
    assert err.startswith("usage: navbench") and "required: COMMAND" in err


def test_plugins_table_shows_entry_point_and_explicit_plugins(fake_site, capsys):
    fake_site("good", "explicit")
    code, out, err = run_cli(capsys, "-p", "navbench_fake_explicit", "plugins")
    assert (code, err) == (0, "")
    rows = parse_table(out)
    assert list(rows[0]) == FIELDS
    # registry order: by kind (plant, sensor, ..., aiding), then id
    assert [(r["kind"], r["id"]) for r in rows] == [("plant", "fake-plant"), ("sensor", "fake-depth"),
                                                    ("aiding", "fake-dvl")]
    assert rows[0] == GOOD_PLANT
    assert rows[2] == EXPLICIT_DVL


def test_plugins_json_and_kind_filter(fake_site, capsys):
    fake_site("good", "explicit")
    code, out, err = run_cli(capsys, "--plugin", "navbench_fake_explicit", "plugins", "--json")
    assert (code, err) == (0, "")
    rows = json.loads(out)
    assert all(list(row) == FIELDS for row in rows)
    assert GOOD_PLANT in rows and EXPLICIT_DVL in rows and len(rows) == 3

    code, out, _ = run_cli(capsys, "-p", "navbench_fake_explicit", "plugins", "--json", "--kind", "aiding")
    assert code == 0 and json.loads(out) == [EXPLICIT_DVL]


@pytest.mark.parametrize(("site", "expected"), [
    ("broken_import", "navbench: error: plugin 'fake_broken' (module navbench_fake_broken, distribution "
                      "navbench-fake-broken 0.0.1) failed to import: ModuleNotFoundError: No module named "
                      "'navbench_fake_missing_dependency'"),
    ("hook_raises", "navbench: error: plugin 'fake_raises' (module navbench_fake_raises, distribution "
                    "navbench-fake-raises 0.0.2) failed in navbench_register: RuntimeError: calibration table missing"),
])
def test_broken_plugin_is_one_line_without_traceback(fake_site, capsys, site, expected):
    fake_site("good", site)
    code, out, err = run_cli(capsys, "plugins")
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and err.startswith(expected)
    assert "Traceback" not in err and "--debug" in err


@pytest.mark.parametrize("argv", [("--debug", "plugins"), ("plugins", "--debug")])
def test_debug_shows_the_traceback_of_the_plugin(fake_site, capsys, argv):
    fake_site("good", "hook_raises")
    code, out, err = run_cli(capsys, *argv)
    assert code == 2 and out == ""
    assert "Traceback (most recent call last)" in err
    # the chained cause: the plugin's own frame and exception, then the PluginError
    assert 'navbench_fake_raises.py", line' in err and "RuntimeError: calibration table missing" in err
    assert "navbench.errors.PluginError: plugin 'fake_raises'" in err
    assert err.splitlines()[-1].startswith("navbench: error: plugin 'fake_raises'")


def test_duplicate_id_error_names_both_plugins(fake_site, capsys):
    fake_site("good", "duplicate")
    code, out, err = run_cli(capsys, "plugins")
    assert code == 2 and out == "" and err.count("\n") == 1
    assert err.startswith("navbench: error: duplicate plant id 'fake-plant'")
    assert "navbench_fake_good" in err and "navbench_fake_twin" in err


def test_unexpected_exception_is_one_line_with_exit_code_1(fake_site, capsys, monkeypatch):
    fake_site()

    def buggy(args):
        return 1 / 0

    monkeypatch.setattr(plugins_command, "run", buggy)
    code, out, err = run_cli(capsys, "plugins")
    assert (code, out) == (1, "")
    assert err == "navbench: error: ZeroDivisionError: division by zero (run with --debug for the traceback)\n"
    code, _, err = run_cli(capsys, "--debug", "plugins")
    assert code == 1 and "Traceback (most recent call last)" in err and "in buggy" in err


def test_disable_autoload_leaves_only_explicit_plugins(fake_site, capsys, monkeypatch):
    fake_site("good", "broken_import", "explicit")
    monkeypatch.setenv("NAVBENCH_DISABLE_PLUGIN_AUTOLOAD", "1")
    assert run_cli(capsys, "plugins") == (0, "no components registered\n", "")
    code, out, _ = run_cli(capsys, "-p", "navbench_fake_explicit", "plugins")
    assert code == 0 and parse_table(out) == [EXPLICIT_DVL]


def test_block_plugins_skips_a_broken_plugin(fake_site, capsys):
    fake_site("good", "broken_import", block=("fake_broken",))
    code, out, err = run_cli(capsys, "plugins")
    assert (code, err) == (0, "")
    assert [r["id"] for r in parse_table(out)] == ["fake-plant", "fake-depth"]


def test_version_imports_nothing_heavy():
    heavy = ["numpy", "scipy", "pandas", "matplotlib", "xarray"]
    script = ("import sys; from navbench.cli import main; code = main(['--version']); "
              f"print(sorted(m for m in {heavy!r} if m in sys.modules)); sys.exit(code)")
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60, check=False)
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines() == [f"navbench {navbench.__version__}", "[]"]


def test_console_script_is_installed():
    assert CONSOLE_SCRIPT.exists(), f"{CONSOLE_SCRIPT} missing: reinstall with pip install -e ."
    done = subprocess.run([str(CONSOLE_SCRIPT), "--version"], capture_output=True, text=True, timeout=60, check=False)
    assert (done.returncode, done.stdout.strip()) == (0, f"navbench {navbench.__version__}")

    # the same end to end: an importable plugin given with -p, first-party autoload switched off
    env = {**os.environ, "NAVBENCH_DISABLE_PLUGIN_AUTOLOAD": "1",
           "PYTHONPATH": str(fake_plugins.FAKE_ROOT / "explicit")}
    done = subprocess.run([str(CONSOLE_SCRIPT), "-p", "navbench_fake_explicit", "plugins", "--json"],
                          capture_output=True, text=True, timeout=60, check=False, env=env)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout) == [EXPLICIT_DVL]
