"""Every bad input and fault of issue #13, tried through the CLI: what the user sees, the exit code, nothing lost.

    .venv/bin/python benchmarks/reliability.py [--markdown docs/reliability-table.md]

Each case runs ``python -m navbench.cli …`` in a fresh temporary directory on an 8 s scenario (2–4 runs), and
checks its expectation: the exit code, one line on stderr without a traceback for an error, and, where an earlier
result exists, that its bytes are unchanged ("nothing lost") or, for resume and invariance cases, that the result
is bitwise equal to a clean run. It prints one Markdown table row per case and exits 1 if any expectation fails.
``docs/reliability.md`` holds the table of the last run. Takes ≈ 3 min on 2 cores.
"""

from __future__ import annotations

import argparse
import fcntl
import os
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

SCENARIO = """
[scenario]
name = "tiny"
duration_s = 8.0
imu_rate_hz = 100.0
filter_rate_hz = 50.0
[truth]
plant = "infante"
[sensors.imu]
[sensors.magnetometer]
[sensors.usbl]
transponder_e_m = [0.0, 200.0, 0.0]
outages_s = [[3.0, 5.0]]
[sensors.actuators]
"""

MATRIX = SCENARIO + """
[matrix]
strategies = ["unaided", "vd-l0"]
runs = 4
seed = 11
chunk_runs = 2
settle_s = 2.0
"""

FAKE_PLUGIN = '''
"""Deliberately faulty aiding sources for benchmarks/reliability.py."""
import numpy as np
from navbench import hookimpl
from navbench_magnetometer.aiding import MagnetometerAiding


class Raising(MagnetometerAiding):
    def residual(self, ctx):
        raise RuntimeError("a deliberate failure inside a plugin's residual")


class NanResidual(MagnetometerAiding):
    def residual(self, ctx):
        res = super().residual(ctx)
        if res is not None:
            res.z = np.full_like(res.z, np.nan)  # a NaN residual passed on as valid
        return res


@hookimpl
def navbench_register(registry):
    registry.add("aiding", "raising", Raising)
    registry.add("aiding", "nan_residual", NanResidual)
'''


@dataclass
class Case:
    label: str
    argv: list[str]
    code: int
    setup: Callable[[Path], None] | None = None
    check: Callable[[Path, subprocess.CompletedProcess], str | None] | None = None  # None = ok, else why not
    env: dict[str, str] | None = None
    run: Callable[[Path], subprocess.CompletedProcess] | None = None  # a custom way to run it (signals, locks)
    usage: bool = False  # an argparse usage error: the usage, then one "error:" line (the standard CLI form)


def cli(argv, cwd: Path, env=None, **kw) -> subprocess.CompletedProcess:
    full_env = dict(os.environ, PYTHONPATH=str(cwd), NAVBENCH_CACHE_DIR=str(cwd.parent / "cache"), **(env or {}))
    return subprocess.run([sys.executable, "-m", "navbench.cli", *argv], cwd=cwd, capture_output=True, text=True,
                          env=full_env, timeout=600, **kw)


def write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(textwrap.dedent(text))


def snapshot(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
            and p.name not in {".lock", "manifest.json"}}


def cells(root: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted((root / "cells").glob("*.nc"))}


def store(cwd: Path, name: str = "store", *extra: str) -> Path:
    """A complete matrix store of MATRIX at cwd/name (the earlier result a case must not lose)."""
    write(cwd / "m.toml", MATRIX)
    result = cli(["matrix", "m.toml", "--out", name, "--workers", "1", "--quiet", *extra], cwd)
    if result.returncode != 0:
        raise RuntimeError(f"setting up the store failed: {result.stderr}")
    (cwd / f"{name}.before").mkdir(exist_ok=True)
    for rel, data in snapshot(cwd / name).items():
        target = cwd / f"{name}.before" / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(data)
    return cwd / name


def unchanged(name: str = "store"):
    def check(cwd: Path, _result) -> str | None:
        return None if snapshot(cwd / name) == snapshot(cwd / f"{name}.before") else f"{name} changed"
    return check


def equal_to_clean(name: str = "store"):
    """The store's cell files equal those of a clean, uninterrupted run of the same matrix."""
    def check(cwd: Path, _result) -> str | None:
        clean = cli(["matrix", "m.toml", "--out", "clean", "--workers", "1", "--quiet"], cwd)
        if clean.returncode != 0:
            return "the clean run failed"
        return None if cells(cwd / name) == cells(cwd / "clean") else "cell files differ from a clean run"
    return check


def _copy(src: Path, dst: Path) -> None:
    import shutil

    shutil.copytree(src, dst)


def flip(path: Path, offset_from_end: int = 100) -> None:
    data = bytearray(path.read_bytes())
    data[-offset_from_end] ^= 0x01
    path.write_bytes(bytes(data))


def sigkill_then_resume(cwd: Path) -> subprocess.CompletedProcess:
    write(cwd / "m.toml", MATRIX.replace("runs = 4", "runs = 8"))
    env = dict(os.environ, PYTHONPATH=str(cwd), NAVBENCH_CACHE_DIR=str(cwd.parent / "cache"))
    proc = subprocess.Popen([sys.executable, "-m", "navbench.cli", "matrix", "m.toml", "--out", "store",
                             "--workers", "1", "--quiet"], cwd=cwd, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    deadline = time.time() + 120
    while time.time() < deadline and not list((cwd / "store" / "cells").rglob("chunk-*.nc")):
        time.sleep(0.2)
    proc.send_signal(signal.SIGKILL if "KILL" in os.environ.get("RELIABILITY_SIGNAL", "KILL") else signal.SIGINT)
    proc.wait()
    return cli(["matrix", "m.toml", "--out", "store", "--workers", "1", "--quiet"], cwd)


def ctrl_c(cwd: Path) -> subprocess.CompletedProcess:
    """SIGINT once the first work unit's result is on disk, to a matrix started with SIGINT's default disposition
    (what a terminal gives: a job started in the background of a non-interactive shell, as some CI runners do,
    inherits SIGINT ignored, and Python then installs no KeyboardInterrupt handler at all)."""
    write(cwd / "m.toml", MATRIX.replace("runs = 4", "runs = 8"))
    env = dict(os.environ, PYTHONPATH=str(cwd), NAVBENCH_CACHE_DIR=str(cwd.parent / "cache"))
    proc = subprocess.Popen([sys.executable, "-m", "navbench.cli", "matrix", "m.toml", "--out", "store",
                             "--workers", "1", "--quiet"], cwd=cwd, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 120
    while (proc.poll() is None and time.time() < deadline
           and not list((cwd / "store" / "cells").rglob("chunk-*.nc"))):
        time.sleep(0.05)
    if proc.poll() is None:  # a matrix that finished first keeps its exit code: the case then says so
        proc.send_signal(signal.SIGINT)
    out, err = proc.communicate()
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def resumes_after_interrupt(cwd: Path, result) -> str | None:
    again = cli(["matrix", "m.toml", "--out", "store", "--workers", "1", "--quiet"], cwd)
    if again.returncode != 0:
        return "the resumed run failed"
    return equal_to_clean()(cwd, again)


def second_writer(cwd: Path) -> subprocess.CompletedProcess:
    store(cwd)
    fd = os.open(cwd / "store" / ".lock", os.O_RDWR)
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # as a running matrix holds it
    try:
        return cli(["matrix", "m.toml", "--out", "store", "--workers", "1", "--quiet"], cwd)
    finally:
        os.close(fd)


def invariance(argv_a: list[str], argv_b: list[str]):
    def run(cwd: Path) -> subprocess.CompletedProcess:
        write(cwd / "m.toml", MATRIX)
        a = cli(["matrix", "m.toml", "--out", "a", "--quiet", *argv_a], cwd)
        if a.returncode != 0:
            return a
        return cli(["matrix", "m.toml", "--out", "b", "--quiet", *argv_b], cwd)

    def check(cwd: Path, _result) -> str | None:
        return None if cells(cwd / "a") == cells(cwd / "b") else "cell files differ"
    return run, check


def fake_plugin(cwd: Path) -> None:
    write(cwd / "navbench_reliability_fake.py", FAKE_PLUGIN)


def matrix_with(strategies: str, extra: str = ""):
    def setup(cwd: Path) -> None:
        fake_plugin(cwd)
        write(cwd / "f.toml", SCENARIO + textwrap.dedent(f"""
            [matrix]
            strategies = {strategies}
            runs = 2
            seed = 11
            settle_s = 2.0
            """) + textwrap.dedent(extra))
    return setup


FAKE_STRATEGIES = """
[strategies.raising]
aiding = [{ id = "usbl_tight" }, { id = "raising" }]
[strategies.nan]
aiding = [{ id = "usbl_tight" }, { id = "nan_residual" }]
"""


def stdout_has(text: str):
    def check(_cwd, result) -> str | None:
        return None if text in result.stdout else f"stdout lacks {text!r}"
    return check


def both(*checks):
    def check(cwd, result):
        for c in checks:
            why = c(cwd, result)
            if why:
                return why
        return None
    return check


def cases() -> list[Case]:
    inv_chunk = invariance(["--workers", "1", "--chunk-runs", "1"], ["--workers", "1", "--chunk-runs", "4"])
    inv_workers = invariance(["--workers", "1"], ["--workers", "2"])
    inv_dask = invariance(["--workers", "2"], ["--executor", "dask", "--workers", "2"])
    return [
        # -- files and configuration ------------------------------------------------------------------------
        Case("missing matrix file", ["matrix", "nope.toml"], 2),
        Case("malformed TOML", ["matrix", "bad.toml"], 2, setup=lambda d: write(d / "bad.toml", "[scenario\n")),
        Case("unknown key, with 'did you mean'", ["matrix", "m.toml"], 2,
             setup=lambda d: write(d / "m.toml", MATRIX.replace("duration_s", "duraton_s"))),
        Case("unknown strategy", ["matrix", "m.toml"], 2,
             setup=lambda d: write(d / "m.toml", MATRIX.replace('"vd-l0"', '"vd-l9"'))),
        Case("a value of the wrong type", ["matrix", "m.toml"], 2,
             setup=lambda d: write(d / "m.toml", MATRIX.replace("runs = 4", 'runs = "4"'))),
        Case("--runs 0", ["matrix", "m.toml", "--runs", "0"], 2, setup=lambda d: write(d / "m.toml", MATRIX)),
        Case("--runs 1000000000", ["matrix", "m.toml", "--runs", "1000000000"], 2,
             setup=lambda d: write(d / "m.toml", MATRIX)),
        Case("a bad flag value (--executor nope)", ["matrix", "m.toml", "--executor", "nope"], 2,
             setup=lambda d: write(d / "m.toml", MATRIX), usage=True),
        Case("--workers 0", ["matrix", "m.toml", "--workers", "0"], 2, setup=lambda d: write(d / "m.toml", MATRIX)),
        Case("an unreachable Dask scheduler (30 s timeout)", ["matrix", "m.toml", "--scheduler", "tcp://127.0.0.1:9"],
             3, setup=lambda d: write(d / "m.toml", MATRIX)),
        Case("an output rate that does not divide the filter rate (matrix)", ["matrix", "m.toml"], 2,
             setup=lambda d: write(d / "m.toml", MATRIX + "output_rate_hz = 7.0\n")),
        Case("an output rate that does not divide the filter rate (run)",
             ["run", "m.toml", "--strategy", "unaided", "--runs", "2", "--out", "o", "--output-rate", "7"], 2,
             setup=lambda d: write(d / "m.toml", MATRIX)),
        Case("settle_s at or past the mission's end (run)",
             ["run", "s.toml", "--strategy", "unaided", "--runs", "2", "--out", "o"], 2,
             setup=lambda d: write(d / "s.toml", SCENARIO)),
        Case("a component value out of range (VD level 7): refused before any cell", ["matrix", "m.toml"], 2,
             setup=lambda d: write(d / "m.toml", MATRIX.replace('"vd-l0"', '"bad"') + textwrap.dedent("""
                 [strategies.bad]
                 aiding = [{ id = "usbl_tight" }, { id = "magnetometer" }, { id = "vehicle_dynamics", level = 7 }]
                 """))),
        Case("a sensor rate that does not divide the filter rate (20 Hz at 50 Hz)", ["matrix", "m.toml"], 2,
             setup=lambda d: write(d / "m.toml", MATRIX.replace("[sensors.magnetometer]",
                                                                "[sensors.magnetometer]\nrate_hz = 20.0"))),
        Case("a strategy needs a sensor the scenario lacks", ["matrix", "m.toml"], 2,
             setup=lambda d: write(d / "m.toml", MATRIX.replace("[sensors.usbl]\ntransponder_e_m = [0.0, 200.0, 0.0]"
                                                                "\noutages_s = [[3.0, 5.0]]\n", ""))),
        Case("an unknown key in [matrix], to 'scenario show'", ["scenario", "show", "m.toml"], 2,
             setup=lambda d: write(d / "m.toml", MATRIX + "chunk = 3\n")),
        Case("an unknown strategy to 'strategy show'", ["strategy", "show", "nope"], 2),
        Case("a work unit that cannot fit in memory (100 000 runs of 200 s)",
             ["matrix", "m.toml", "--runs", "100000", "--chunk-runs", "100000", "--workers", "1"], 2,
             setup=lambda d: write(d / "m.toml", MATRIX.replace("duration_s = 8.0", "duration_s = 200.0"))),
        # -- the store --------------------------------------------------------------------------------------
        Case("--out is a non-empty directory that is not a store", ["matrix", "m.toml", "--out", "other"], 2,
             setup=lambda d: (write(d / "m.toml", MATRIX), write(d / "other" / "keep.txt", "mine")),
             check=lambda d, _r: None if (d / "other" / "keep.txt").read_text() == "mine" else "file changed"),
        Case("another scenario into an existing store", ["matrix", "o.toml", "--out", "store", "--workers", "1"], 2,
             setup=lambda d: (store(d), write(d / "o.toml", MATRIX.replace('name = "tiny"', 'name = "other"'))),
             check=unchanged()),
        Case("fewer runs into an existing store", ["matrix", "m.toml", "--out", "store", "--runs", "2"], 2,
             setup=lambda d: store(d), check=unchanged()),
        Case("the same, with --overwrite (replaced, as asked)",
             ["matrix", "o.toml", "--out", "store", "--workers", "1", "--quiet", "--overwrite"], 0,
             setup=lambda d: (store(d), write(d / "o.toml", MATRIX.replace('name = "tiny"', 'name = "other"')))),
        Case("rerunning a complete matrix (nothing recomputed)",
             ["matrix", "m.toml", "--out", "store", "--workers", "1", "--quiet"], 0, setup=lambda d: store(d),
             check=both(unchanged(), stdout_has("computed 0 unit(s)"))),
        Case("a second writer on the same store", [], 2, run=second_writer, check=unchanged()),
        Case("a report over another matrix's report", ["report", "other", "--no-mission", "--out", "r"], 2,
             setup=lambda d: (store(d), write(d / "o.toml", MATRIX.replace("settle_s = 2.0", "settle_s = 3.0")),
                              cli(["matrix", "o.toml", "--out", "other", "--workers", "1", "--quiet"], d),
                              cli(["report", "store", "--no-mission", "--out", "r"], d),
                              _copy(d / "r", d / "r.before")),
             check=lambda d, _r: None if snapshot(d / "r") == snapshot(d / "r.before") else "the report changed"),
        Case("one flipped bit in runs.parquet", ["report", "store", "--no-mission", "--out", "r"], 2,
             setup=lambda d: flip(store(d) / "runs.parquet")),
        Case("one flipped bit in a cell file, then resume",
             ["matrix", "m.toml", "--out", "store", "--workers", "1", "--quiet"], 0,
             setup=lambda d: flip(store(d) / "cells" / "unaided.nc"), check=equal_to_clean()),
        Case("a truncated cell file", ["report", "store", "--no-mission", "--out", "r"], 2,
             setup=lambda d: (lambda p: p.write_bytes(p.read_bytes()[:5000]))(store(d) / "cells" / "unaided.nc")),
        Case("a truncated manifest.json", ["report", "store", "--no-mission", "--out", "r"], 2,
             setup=lambda d: (lambda p: p.write_text(p.read_text()[:200]))(store(d) / "manifest.json")),
        Case("SIGKILL mid-matrix, then the same command", [], 0, run=sigkill_then_resume,
             check=lambda d, r: equal_to_clean()(d, r)),
        Case("Ctrl-C (SIGINT) mid-matrix, then the same command", [], 130, run=ctrl_c,
             check=resumes_after_interrupt),
        Case("chunk size 1 against 4 (bitwise)", [], 0, run=inv_chunk[0], check=inv_chunk[1]),
        Case("1 worker against 2 (bitwise)", [], 0, run=inv_workers[0], check=inv_workers[1]),
        Case("Dask against local processes (bitwise)", [], 0, run=inv_dask[0], check=inv_dask[1]),
        Case("navbench run twice into the same --out",
             ["run", "m.toml", "--strategy", "unaided", "--runs", "3", "--out", "o"], 2,
             setup=lambda d: (write(d / "m.toml", MATRIX),
                              cli(["run", "m.toml", "--strategy", "unaided", "--runs", "2", "--out", "o"], d))),
        # -- the environment --------------------------------------------------------------------------------
        Case("--out is a file (run)", ["run", "m.toml", "--strategy", "unaided", "--runs", "2", "--out", "f"], 2,
             setup=lambda d: (write(d / "m.toml", MATRIX), write(d / "f", "mine")),
             check=lambda d, _r: None if (d / "f").read_text() == "mine" else "file changed"),
        Case("--out is a file (report)", ["report", "store", "--no-mission", "--out", "f"], 2,
             setup=lambda d: (store(d), write(d / "f", "mine")),
             check=lambda d, _r: None if (d / "f").read_text() == "mine" else "file changed"),
        Case("--out where nothing may be created (/sys)",
             ["matrix", "m.toml", "--out", "/sys/navbench-reliability", "--workers", "1"], 3,
             setup=lambda d: write(d / "m.toml", MATRIX)),
        # -- plugins ----------------------------------------------------------------------------------------
        Case("-p a module that does not exist", ["-p", "navbench_no_such_module", "plugins"], 2),
        Case("a misspelt NAVBENCH_BLOCK_PLUGINS name", ["plugins"], 2, env={"NAVBENCH_BLOCK_PLUGINS": "infnate"}),
        Case("a plugin that raises inside a cell (the other cells complete)",
             ["-p", "navbench_reliability_fake", "matrix", "f.toml", "--out", "s", "--workers", "1", "--quiet"], 1,
             setup=matrix_with('["unaided", "raising"]', FAKE_STRATEGIES),
             check=lambda d, r: None if "FAILED" in r.stdout and "complete unaided" in r.stdout else "not isolated"),
        Case("NaN residuals: runs flagged diverged, no RMS shown",
             ["-p", "navbench_reliability_fake", "matrix", "f.toml", "--out", "s", "--workers", "1", "--quiet"], 0,
             setup=matrix_with('["nan"]', FAKE_STRATEGIES),
             check=both(stdout_has("diverged   2"), stdout_has("– m  yaw RMS       – deg"))),
        Case("the report of a cell whose runs all diverged (no numpy warnings)",
             ["-p", "navbench_reliability_fake", "report", "s", "--no-mission", "--out", "r"], 0,
             setup=lambda d: (matrix_with('["unaided", "nan"]', FAKE_STRATEGIES)(d),
                              cli(["-p", "navbench_reliability_fake", "matrix", "f.toml", "--out", "s", "--workers",
                                   "1", "--quiet"], d)),
             check=lambda _d, r: None if "Warning" not in r.stderr else "a warning on stderr"),
    ]


def first_line(result: subprocess.CompletedProcess, code: int) -> str:
    text = (result.stderr if result.returncode != 0 else result.stdout).strip().splitlines()
    if result.returncode == 0 or not text:  # a failed cell reports on stdout (exit 1)
        lines = result.stdout.strip().splitlines()
        failed = [line.strip() for line in lines if line.strip().startswith("FAILED")]
        return (f"exit {result.returncode}: " + (failed[0] if failed else lines[-1] if lines else "")).strip()
    return text[-1] if text[0].startswith("usage:") else text[0]


def run_case(case: Case, root: Path) -> tuple[str, int, str, bool]:
    cwd = Path(tempfile.mkdtemp(dir=root))
    if case.setup:
        case.setup(cwd)
    result = case.run(cwd) if case.run else cli(case.argv, cwd, env=case.env)
    problems = []
    if result.returncode != case.code:
        problems.append(f"exit {result.returncode}, expected {case.code}")
    if case.code in (2, 3):
        lines = result.stderr.strip().splitlines()
        usage_ok = case.usage and lines and lines[0].startswith("usage:") and "error:" in lines[-1]
        if (len(lines) != 1 and not usage_ok) or "Traceback" in result.stderr:
            problems.append(f"{len(lines)} stderr lines")
    if case.check:
        why = case.check(cwd, result)
        if why:
            problems.append(why)
    return first_line(result, case.code), result.returncode, "; ".join(problems), not problems


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("--markdown", default=None, help="also write the table to this file")
    args = parser.parse_args(argv)
    rows = ["| # | bad input or fault | command | what the user sees | exit | as expected |",
            "|---|---|---|---|---|---|"]
    failed = 0
    with tempfile.TemporaryDirectory(prefix="navbench-reliability-") as tmp:
        for i, case in enumerate(cases(), 1):
            seen, code, problems, ok = run_case(case, Path(tmp))
            failed += not ok
            command = ("`navbench " + " ".join(case.argv) + "`") if case.argv else "(see the script)"
            seen = seen.replace("|", "\\|").replace(tmp, "TMP")
            if len(seen) > 160:
                seen = seen[:157] + "…"
            rows.append(f"| {i} | {case.label} | {command} | {seen} | {code} | "
                        f"{'yes' if ok else 'NO: ' + problems} |")
            print(rows[-1], flush=True)
    if args.markdown:
        Path(args.markdown).write_text("\n".join(rows) + "\n")
    print(f"{len(rows) - 2 - failed} of {len(rows) - 2} cases as expected", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
