"""The result store of one matrix: a directory with a manifest, one dataset per cell and one table of runs.

Layout (format ``navbench-store/1``, documented in ``docs/results.md``)::

    DIR/manifest.json                      resolved config + hash, seed, versions, git commit, sessions, cell status
    DIR/runs.parquet                       one row per (cell, run): the metrics of navbench.study.metrics.run_summary
    DIR/cells/<cell>.nc                    the cell's dataset, runs 0 … N-1 (netCDF3 through scipy, float32)
    DIR/cells/<cell>.runs.parquet          the cell's rows of runs.parquet (so a resume need not reread datasets)
    DIR/cells/<cell>/chunk-<a>-<b>.nc      work-unit results of a cell not yet assembled (removed when it is)
    DIR/.lock                              held (flock) by the process writing the store

Every file is written to a temporary name in its directory and renamed, so a reader (or a resumed matrix) never
sees half a file. What is on disk decides what is done, not the manifest: a chunk or cell file is reused only when
its ``cell_hash`` attribute equals the cell's current hash and its runs are the ones wanted; anything else is
deleted and recomputed, never reused. The manifest's ``checksums`` hold the sha256 of every cell file, cell table and
``runs.parquet`` as written: the readers (:func:`open_cell`, :func:`read_runs`) verify them and a resumed matrix
recomputes a file that does not match, so a changed or damaged file is never read as a result.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import shutil
import subprocess
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from navbench.atomic import write_atomically
from navbench.errors import ConfigError, NavbenchError

STORE_FORMAT = "navbench-store/1"
MANIFEST = "manifest.json"
RUNS_TABLE = "runs.parquet"
CELLS = "cells"


def utc_now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


def _atomic_bytes(path: Path, write) -> None:
    """Call ``write(tmp_path)`` then rename onto ``path`` (:func:`navbench.atomic.write_atomically`)."""
    write_atomically(path, write)


def write_atomic(ds, path: str | Path) -> Path:
    """Write a dataset to ``path`` (netCDF) through a temporary file in the same directory and an atomic rename."""
    return write_atomically(path, lambda tmp: ds.to_netcdf(tmp, engine="scipy"))


def open_dataset(path: str | Path):
    """Open a cell dataset fully into memory (the file is closed on return)."""
    import xarray as xr

    with xr.open_dataset(path, engine="scipy") as ds:
        out = ds.load()
    out["diverged"] = out["diverged"].astype(bool)
    return out


def sha256_file(path: Path) -> str:
    """Hex sha256 of a file's bytes (read in 1 MiB blocks)."""
    import hashlib

    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def write_json_atomic(data: Any, path: Path) -> None:
    _atomic_bytes(path, lambda tmp: Path(tmp).write_text(json.dumps(data, indent=1, default=str) + "\n"))


def write_parquet_atomic(table, path: Path) -> None:
    _atomic_bytes(path, lambda tmp: table.to_parquet(tmp, engine="pyarrow", index=False))


def git_commit(where: Path | None = None) -> dict[str, Any] | None:
    """``{"commit": sha, "dirty": bool}`` of the git checkout holding navbench, or None (not a checkout, no git)."""
    import navbench

    cwd = where or Path(navbench.__file__).resolve().parent
    try:
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True, text=True, timeout=5)
        if sha.returncode != 0:
            return None
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=cwd,
                               capture_output=True, text=True, timeout=5)
        return {"commit": sha.stdout.strip(), "dirty": bool(dirty.stdout.strip())}
    except (OSError, subprocess.SubprocessError):
        return None


def plugin_versions(registry) -> dict[str, dict[str, str]]:
    """Plugin module → distribution and version, for every plugin that registered a component."""
    out: dict[str, dict[str, str]] = {}
    for comp in registry:
        out.setdefault(comp.plugin, {"distribution": comp.distribution, "version": comp.version})
    return dict(sorted(out.items()))


def _dataset_header(path: Path) -> tuple[str, tuple[int, ...]] | None:
    """``(cell_hash, runs)`` of a chunk or cell file, or None if it cannot be read (then it is recomputed)."""
    import xarray as xr

    try:
        with xr.open_dataset(path, engine="scipy") as ds:
            return str(ds.attrs.get("cell_hash", "")), tuple(int(r) for r in ds["run"].values)
    except Exception:  # a damaged or foreign file is never trusted
        return None


class ResultStore:
    """One matrix's result directory (see the module docstring). Use :meth:`open`; close with :meth:`close`."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        self.cells_dir = self.root / CELLS
        self.manifest: dict[str, Any] = {}
        self._lock_fd: int | None = None
        self._plan = None
        self._tables: dict[str, Any] = {}  # cell id → its runs table (complete cells)
        self._previous_cells: dict[str, Any] = {}  # the manifest's cells as a resumed store found them

    # -- paths -------------------------------------------------------------------------------------------------------
    def cell_path(self, cell_id: str) -> Path:
        return self.cells_dir / f"{cell_id}.nc"

    def cell_table_path(self, cell_id: str) -> Path:
        return self.cells_dir / f"{cell_id}.runs.parquet"

    def chunk_path(self, cell_id: str, runs: tuple[int, ...]) -> Path:
        return self.cells_dir / cell_id / f"chunk-{runs[0]:06d}-{runs[-1]:06d}.nc"

    # -- opening -----------------------------------------------------------------------------------------------------
    @staticmethod
    def recorded_chunk_runs(root: str | Path) -> int | None:
        """The unit size the store at ``root`` was written with (its manifest's ``chunk_runs``), or None: no store
        there, or a manifest that cannot be read (the files on disk decide what is done, not the manifest)."""
        try:
            value = json.loads((Path(root) / MANIFEST).read_text()).get("chunk_runs")
        except (OSError, ValueError, AttributeError):
            return None
        return value if isinstance(value, int) and not isinstance(value, bool) and value >= 1 else None

    @classmethod
    def open(cls, root: str | Path, plan, registry, *, resume: bool = True, overwrite: bool = False,
             session: Mapping[str, Any] | None = None) -> ResultStore:
        """Open (create, or resume) the store of ``plan`` at ``root``; takes the directory's lock.

        Refuses a non-empty directory that is not a store, a store another process is writing, and, unless
        ``overwrite``, a store whose results this plan would delete (:meth:`would_delete`: cells computed with
        another configuration, or more runs than the plan keeps). ``resume=False`` deletes the store's previous
        results first (only the files a store consists of; an explicit request, so it needs no ``overwrite``).
        """
        store = cls(root)
        root = store.root
        if root.exists() and not root.is_dir():
            raise ConfigError(f"--out {root}: exists and is not a directory")
        if root.is_dir() and not (root / MANIFEST).exists() and any(p.name != ".lock" for p in root.iterdir()):
            raise ConfigError(f"--out {root}: the directory is not empty and is not a navbench result store "
                              f"(no {MANIFEST}); choose a new or empty directory")
        root.mkdir(parents=True, exist_ok=True)
        store._lock()
        previous: dict[str, Any] = {}
        if resume and (root / MANIFEST).exists():
            try:
                previous = json.loads((root / MANIFEST).read_text())
            except (OSError, ValueError):
                previous = {}  # the manifest is a record, not the source of truth: the files on disk are
        if resume and not overwrite:
            lost = store.would_delete(plan)
            if lost:
                store._unlock()
                what = _what_differs(previous, plan)
                more = f" and {len(lost) - 4} more" if len(lost) > 4 else ""
                raise ConfigError(f"--out {root}: holds results this matrix would delete"
                                  f"{' (' + what + ')' if what else ''}: {'; '.join(lost[:4])}{more}; add "
                                  "--overwrite to replace them, or choose another --out")
        if not resume:
            for name in (MANIFEST, RUNS_TABLE):
                (root / name).unlink(missing_ok=True)
            shutil.rmtree(store.cells_dir, ignore_errors=True)
        store.cells_dir.mkdir(exist_ok=True)
        store._plan = plan
        # What the previous sessions recorded of each cell: a cell reused whole keeps its cost record.
        store._previous_cells = dict(previous.get("cells", {})) if resume else {}
        import navbench

        store.manifest = {
            "format": STORE_FORMAT,
            "matrix_file": plan.source,
            "config_hash": plan.config_hash,
            "config": plan.config,
            "seed": plan.seed,
            "runs": plan.runs,
            "chunk_runs": plan.chunk_runs,
            "output_rate_hz": plan.output_rate_hz,
            "navbench_version": navbench.__version__,
            "plugins": plugin_versions(registry),
            "git": git_commit(),
            "created_at": previous.get("created_at", utc_now()),
            "started_at": utc_now(),
            "finished_at": None,
            "status": "running",
            "sessions": list(previous.get("sessions", [])),
            "checksums": dict(previous.get("checksums", {})) if resume else {},
            "cells": {
                c.id: {"strategy": c.strategy.id, "params": dict(c.params), "hash": c.hash, "status": "pending",
                       "runs_done": 0, "compute_s": 0.0, "started_at": None, "finished_at": None, "error": None}
                for c in plan.cells
            },
        }
        if previous.get("config_hash") not in (None, plan.config_hash):
            store.manifest["previous_config_hash"] = previous["config_hash"]
        store.manifest["sessions"].append({"started_at": store.manifest["started_at"], "finished_at": None,
                                           "status": "running", **dict(session or {}), "units_computed": {}})
        store.write_manifest()
        return store

    def would_delete(self, plan) -> list[str]:
        """What resuming ``plan`` here would delete, one ``"cell (why)"`` per cell: a cell file or chunks computed
        with another configuration (scenario, strategy, seed, version: the cell hash), or a cell file with runs the
        plan does not keep (fewer ``runs``). Damaged files are not counted: they hold nothing to lose."""
        wanted = set(range(plan.runs))
        lost = []
        for cell in plan.cells:
            path = self.cell_path(cell.id)
            header = _dataset_header(path) if path.exists() else None
            if header is not None and header[0] != cell.hash:
                lost.append(f"{cell.id} (computed with another configuration)")
                continue
            if header is not None and not set(header[1]) <= wanted:
                lost.append(f"{cell.id} ({len(header[1])} runs stored, {plan.runs} asked)")
                continue
            chunk_dir = self.cells_dir / cell.id
            if chunk_dir.is_dir():
                headers = (_dataset_header(f) for f in sorted(chunk_dir.glob("chunk-*.nc")))
                if any(h is not None and h[0] != cell.hash for h in headers):
                    lost.append(f"{cell.id} (partial results of another configuration)")
        return lost

    def _unlock(self) -> None:
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None

    def _lock(self) -> None:
        import fcntl

        fd = os.open(self.root / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise ConfigError(f"--out {self.root}: another navbench matrix is writing to this store") from None
        self._lock_fd = fd

    def write_manifest(self) -> None:
        write_json_atomic(self.manifest, self.root / MANIFEST)

    # -- what is done ------------------------------------------------------------------------------------------------
    def pending(self) -> list[tuple[Any, tuple[int, ...]]]:
        """``(cell, runs)`` of every work unit still to compute, in cell-then-run order.

        Complete cells (a cell file with the current hash and exactly the wanted runs) are marked complete. A cell
        file with the current hash but other runs (``--runs`` changed) is split into the chunks it covers; files
        with another hash, damaged files and chunks of another chunking are deleted.
        """
        plan = self._plan
        wanted = tuple(range(plan.runs))
        todo = []
        for cell in plan.cells:
            path = self.cell_path(cell.id)
            header = _dataset_header(path) if path.exists() else None
            chunk_dir = self.cells_dir / cell.id
            if header is not None and not self._intact(path):
                header = None  # changed since written (its sha256 is not the manifest's): recomputed
            if header is not None and header == (cell.hash, wanted):
                shutil.rmtree(chunk_dir, ignore_errors=True)  # left over if killed between assembly and cleanup
                self._mark_complete(cell, reused=True)
                continue
            if header is not None and header[0] == cell.hash:
                self._split_cell(cell, set(header[1]))
            path.unlink(missing_ok=True)
            self.cell_table_path(cell.id).unlink(missing_ok=True)
            valid = set()
            if chunk_dir.is_dir():
                expected = {self.chunk_path(cell.id, runs).name: runs for runs in plan.chunks()}
                for file in sorted(chunk_dir.iterdir()):
                    runs = expected.get(file.name)
                    if runs is not None and _dataset_header(file) == (cell.hash, runs):
                        valid.add(runs)
                    else:
                        file.unlink()  # another chunking, another config, or a damaged file
            entry = self.manifest["cells"][cell.id]
            entry["runs_done"] = sum(len(r) for r in valid)
            todo.extend((cell, runs) for runs in plan.chunks() if runs not in valid)
        self.write_manifest()
        return todo

    def _split_cell(self, cell, have: set[int]) -> None:
        """Keep the chunks of the current plan that an existing cell file (same hash, other runs) covers."""
        ds = open_dataset(self.cell_path(cell.id))
        for runs in self._plan.chunks():
            if set(runs) <= have:
                part = ds.sel(run=list(runs))
                part["diverged"] = part["diverged"].astype("int8")
                write_atomic(part, self.chunk_path(cell.id, runs))

    def _relative(self, path: Path) -> str:
        return path.relative_to(self.root).as_posix()

    def _record(self, path: Path) -> None:
        """Remember the sha256 of a file just written (saved with the next manifest write)."""
        self.manifest["checksums"][self._relative(path)] = sha256_file(path)

    def _intact(self, path: Path) -> bool:
        """False when the manifest holds a sha256 for ``path`` and the file's is another; a file without one (a
        store written before checksums) is trusted and recorded now."""
        recorded = self.manifest["checksums"].get(self._relative(path))
        actual = sha256_file(path)
        if recorded is None:
            self.manifest["checksums"][self._relative(path)] = actual
            return True
        return recorded == actual

    def chunk_runs_present(self, cell) -> set[tuple[int, ...]]:
        return {runs for runs in self._plan.chunks() if self.chunk_path(cell.id, runs).exists()}

    def cell_ready(self, cell) -> bool:
        """True when every chunk of the cell is on disk (it can be assembled)."""
        return len(self.chunk_runs_present(cell)) == len(self._plan.chunks())

    # -- writing -----------------------------------------------------------------------------------------------------
    def write_chunk(self, cell, runs: tuple[int, ...], ds, compute_s: float, peak_rss_mb: float | None = None) -> None:
        if ds.attrs.get("cell_hash") != cell.hash or tuple(int(r) for r in ds["run"].values) != tuple(runs):
            raise NavbenchError(f"cell {cell.id!r} runs {runs[0]}-{runs[-1]}: the worker returned another unit")
        write_atomic(ds, self.chunk_path(cell.id, runs))
        entry = self.manifest["cells"][cell.id]
        entry["status"] = "running" if entry["status"] != "failed" else "failed"
        entry["started_at"] = entry["started_at"] or utc_now()
        entry["runs_done"] += len(runs)
        entry["compute_s"] = round(entry["compute_s"] + compute_s, 3)
        if peak_rss_mb is not None:  # the largest worker high-water mark seen while computing this cell
            entry["peak_rss_mb"] = round(max(entry.get("peak_rss_mb") or 0.0, peak_rss_mb), 1)
        computed = self.manifest["sessions"][-1]["units_computed"]
        computed[cell.id] = computed.get(cell.id, 0) + 1
        self.write_manifest()

    def finish_cell(self, cell):
        """Assemble the cell's chunks (in run order) into its dataset and table; returns the table."""
        import xarray as xr

        chunks = self._plan.chunks()
        parts = []
        for runs in chunks:
            with xr.open_dataset(self.chunk_path(cell.id, runs), engine="scipy") as part:
                parts.append(part.load())
        ds = parts[0] if len(parts) == 1 else xr.concat(parts, dim="run", data_vars="minimal", coords="minimal",
                                                         compat="identical", join="exact",
                                                         combine_attrs="identical")
        write_atomic(ds, self.cell_path(cell.id))
        self._record(self.cell_path(cell.id))
        ds["diverged"] = ds["diverged"].astype(bool)
        table = self._run_table(cell, ds)
        write_parquet_atomic(table, self.cell_table_path(cell.id))
        self._record(self.cell_table_path(cell.id))
        shutil.rmtree(self.cells_dir / cell.id, ignore_errors=True)
        self._mark_complete(cell, reused=False, table=table)
        return table

    def _run_table(self, cell, ds):
        """The cell's rows of ``runs.parquet``: ``metrics.run_summary`` over the scenario's windows."""
        from navbench.study.metrics import run_summary, scenario_windows

        settle_s = self._plan.settle_s
        table = run_summary(ds, cell.outages_s, settle_s, scenario_windows(cell.scenario.data, settle_s))
        table.insert(0, "strategy", cell.strategy.id)
        table.insert(0, "cell", cell.id)
        return table

    def _mark_complete(self, cell, reused: bool, table=None) -> None:
        import pandas as pd

        if table is None:
            path = self.cell_table_path(cell.id)
            from navbench.study.metrics import scenario_windows

            try:
                if not self._intact(path):
                    raise ValueError("checksum")  # changed since written: recomputed below
                table = pd.read_parquet(path)
                # A table written before the per-window columns existed is recomputed, not reused with gaps.
                windows = scenario_windows(cell.scenario.data, self._plan.settle_s)
                if any(f"pos_rms_{name}_m" not in table for name in windows):
                    raise KeyError("per-window columns")
            except Exception:  # missing, damaged or stale: recompute from the cell dataset
                ds = open_dataset(self.cell_path(cell.id))
                table = self._run_table(cell, ds)
                write_parquet_atomic(table, path)
                self._record(path)
        self._tables[cell.id] = table
        entry = self.manifest["cells"][cell.id]
        entry.update(status="complete", runs_done=self._plan.runs, error=None, reused=reused)
        before = self._previous_cells.get(cell.id) or {}
        if reused and before.get("hash") == cell.hash:
            # Its compute time, times and peak memory were measured when it was computed: carried, not zeroed.
            entry.update({key: before[key] for key in ("compute_s", "started_at", "finished_at", "peak_rss_mb")
                          if key in before})
        if not reused:
            entry["finished_at"] = utc_now()
        self.write_manifest()
        self.write_runs_table()

    def fail_cell(self, cell, message: str, details: str = "") -> None:
        entry = self.manifest["cells"][cell.id]
        entry.update(status="failed", error=message, traceback=details or None, finished_at=utc_now())
        self.write_manifest()

    def runs_table(self):
        """The rows of every complete cell in plan order, with one column per sweep (NaN/None where not swept)."""
        import numpy as np
        import pandas as pd

        plan = self._plan
        frames = []
        for cell in plan.cells:
            if cell.id not in self._tables:
                continue
            table = self._tables[cell.id].copy()
            for pos, sweep in enumerate(plan.sweeps):
                numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in sweep.values)
                if sweep.name in cell.params:
                    value = cell.params[sweep.name] if numeric else cell.labels[sweep.name]
                else:
                    value = np.nan if numeric else None
                table.insert(2 + pos, sweep.name, pd.Series([value] * len(table), dtype=float if numeric else object))
            frames.append(table)
        if not frames:
            return pd.DataFrame(columns=["cell", "strategy", *(s.name for s in plan.sweeps), "run"])
        return pd.concat(frames, ignore_index=True)

    def write_runs_table(self) -> None:
        write_parquet_atomic(self.runs_table(), self.root / RUNS_TABLE)
        self._record(self.root / RUNS_TABLE)
        self.write_manifest()

    def close(self, status: str) -> None:
        """Record the session's end (``complete``, ``failed`` or ``interrupted``) and release the lock."""
        now = utc_now()
        self.manifest.update(status=status, finished_at=now)
        self.manifest["sessions"][-1].update(status=status, finished_at=now)
        self.write_manifest()
        self._unlock()


def _what_differs(previous: Mapping[str, Any], plan) -> str:
    """The differences between a store's recorded matrix and ``plan`` a user recognises (seed, scenario, file)."""
    diffs = []
    if previous.get("seed") not in (None, plan.seed):
        diffs.append(f"seed {previous['seed']} stored, {plan.seed} asked")
    stored_name = previous.get("config", {}).get("scenario", {}).get("scenario", {}).get("name")
    if stored_name not in (None, plan.scenario.name):
        diffs.append(f"scenario {stored_name!r} stored, {plan.scenario.name!r} asked")
    if previous.get("matrix_file") not in (None, plan.source):
        diffs.append(f"matrix file {previous['matrix_file']} stored, {plan.source} asked")
    return "; ".join(diffs)


# -- reading ---------------------------------------------------------------------------------------------------------

def _recompute_hint(results_dir: str | Path, manifest: Mapping[str, Any] | None = None) -> str:
    recompute = (manifest or {}).get("recompute")  # the command that wrote the store, if not 'navbench matrix'
    if isinstance(recompute, str) and recompute:
        return f"rerun '{recompute}' to recompute it"
    source = (manifest or {}).get("matrix_file") or "MATRIX_FILE"
    return f"rerun 'navbench matrix {source} --out {results_dir}' to recompute it (complete cells are kept)"


def read_manifest(results_dir: str | Path) -> dict[str, Any]:
    path = Path(results_dir) / MANIFEST
    if not path.exists():
        raise ConfigError(f"{results_dir}: not a navbench result store (no {MANIFEST})")
    try:
        manifest = json.loads(path.read_text())
        if not isinstance(manifest, dict):
            raise ValueError("not a JSON object")
    except (ValueError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: damaged ({type(exc).__name__}: {exc}); {_recompute_hint(results_dir)}") from None
    return manifest


def verify_file(results_dir: str | Path, relative: str, manifest: Mapping[str, Any] | None = None) -> Path:
    """The path of a store file, after checking its sha256 against the manifest's (a ConfigError naming the file
    and the command that recomputes it when they differ; a file the manifest has no checksum for passes)."""
    manifest = manifest if manifest is not None else read_manifest(results_dir)
    path = Path(results_dir) / relative
    recorded = manifest.get("checksums", {}).get(relative)
    if recorded is not None and path.exists() and sha256_file(path) != recorded:
        raise ConfigError(f"{path}: changed or damaged since it was written (its sha256 is not the one in "
                          f"{MANIFEST}); {_recompute_hint(results_dir, manifest)}")
    return path


def list_cells(results_dir: str | Path) -> list[str]:
    """Ids of the complete cells of a store (in the manifest's order)."""
    cells = read_manifest(results_dir)["cells"]
    return [cid for cid, entry in cells.items() if entry.get("status") == "complete"]


def open_cell(results_dir: str | Path, cell: str):
    """The dataset of one complete cell, loaded into memory: dims (run, time, axis_*), float32, ``diverged`` bool."""

    path = Path(results_dir) / CELLS / f"{cell}.nc"
    if not path.exists():
        known = list_cells(results_dir) if (Path(results_dir) / MANIFEST).exists() else []
        raise ConfigError(f"no complete cell {cell!r} in {results_dir}; complete cells: {', '.join(known) or 'none'}")
    manifest = read_manifest(results_dir) if (Path(results_dir) / MANIFEST).exists() else {}
    verify_file(results_dir, f"{CELLS}/{cell}.nc", manifest)
    try:
        return open_dataset(path)
    except Exception as exc:  # a truncated or foreign file: name it, never a bare reshape error
        raise ConfigError(f"{path}: cannot be read as a cell dataset ({type(exc).__name__}); "
                          f"{_recompute_hint(results_dir, manifest)}") from None


def read_runs(results_dir: str | Path, cells: Iterable[str] | None = None):
    """``runs.parquet`` as a DataFrame (optionally only some cells)."""
    import pandas as pd

    manifest = read_manifest(results_dir)
    path = verify_file(results_dir, RUNS_TABLE, manifest)
    try:
        table = pd.read_parquet(path)
    except Exception as exc:
        raise ConfigError(f"{path}: cannot be read as a runs table ({type(exc).__name__}); "
                          f"{_recompute_hint(results_dir, manifest)}") from None
    return table if cells is None else table[table["cell"].isin(list(cells))].reset_index(drop=True)
