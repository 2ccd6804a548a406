"""The observability view of the paper's filters: what the aiding tells about each error direction, window by window.

Run::

    .venv/bin/python benchmarks/observability.py                 # writes reports/observability/ (≈ 30 s)
    .venv/bin/python benchmarks/observability.py --out DIR --strategies unaided vd-l1 vd-l3

For run 0 of each strategy on the paper's scenario (seed 2014, the matrix's), the filter's linearisation is recorded
as it steps (:mod:`navbench.study.observability`) and, over the mission's phases, the information its measurements
bring about the error state at each phase's start, scaled by the filter's prior 1σ. Written: ``windows.csv`` (one row
per strategy, window and error-state axis: the 1σ the prior and the window's information leave, as a fraction of
the prior), ``directions.csv`` (the three weakest directions of each window), ``sd_ratio.png`` and ``README.md``
(the tables and their reading).
"""

from __future__ import annotations

import argparse
import datetime
import platform
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
#: The paper mission's phases (s): settling, fixes, outage 1, fixes (the current from 125 s), outage 2, fixes.
WINDOWS = ((0.0, 30.0), (30.0, 90.0), (90.0, 110.0), (110.0, 160.0), (160.0, 180.0), (180.0, 200.0))
PHASES = ("settling", "fixes", "outage 1", "fixes + current", "outage 2", "fixes")
#: The axes shown in the README's tables (the gyro biases, omega are in the CSV: all are determined to < 1 %).
SHOWN = ("pos.n", "pos.e", "pos.d", "vel.n", "vel.e", "vel.d", "att.n", "att.e", "att.d", "att.field",
         "bias_acc.x", "bias_acc.y", "bias_acc.z")


def analyse(strategies, seed: int, run: int):
    from navbench.config import load_toml
    from navbench.plugins import load_registry
    from navbench.simulation.scenario import resolve_scenario, scenario_file
    from navbench.simulation.strategy import resolve_strategy
    from navbench.study.observability import phase_rows, record_linearization

    registry = load_registry()
    path = scenario_file("morgado2014", registry)
    scenario = resolve_scenario(load_toml(path), registry, source=str(path))
    field = np.asarray(scenario.data["sensors"]["magnetometer"]["field_e_nt"], float)
    rows, directions = [], []
    for sid in strategies:
        lin = record_linearization(scenario, resolve_strategy(sid, registry), registry, run=run, seed=seed)
        along = np.zeros(lin.layout.size)
        along[lin.layout.slice("att")] = field / np.linalg.norm(field)  # the rotation about the geomagnetic field
        sid_rows, sid_directions = phase_rows(lin, list(zip(PHASES, WINDOWS)), extra_axes={"att.field": along},
                                              n_directions=3)
        rows += [{"strategy": sid, **row} for row in sid_rows]
        directions += [{"strategy": sid, **row} for row in sid_directions]
    return rows, directions


def write_report(out: Path, rows, directions, command: str) -> None:
    import pandas as pd

    from navbench.report.figures import plot_observability

    out.mkdir(parents=True, exist_ok=True)
    table = pd.DataFrame(rows, columns=["strategy", "t0_s", "t1_s", "phase", "axis", "sd_ratio"])
    table.to_csv(out / "windows.csv", index=False, float_format="%.6g")
    dirs = pd.DataFrame(directions, columns=["strategy", "t0_s", "t1_s", "phase", "rank", "eigenvalue", "direction"])
    dirs.to_csv(out / "directions.csv", index=False, float_format="%.6g")

    strategies = list(dict.fromkeys(table["strategy"]))
    plot_observability(table.rename(columns={"strategy": "cell"}), out / "sd_ratio.png", SHOWN)

    lines = ["# Observability of the paper's filters, window by window", "",
             f"Made by `{command}` ({datetime.date.today().isoformat()}, Python {platform.python_version()}): run 0 "
             "of each strategy on the paper's scenario (seed 2014). Method: `navbench/study/observability.py` "
             "(the information the window's measurements bring about the error state at the window's start, "
             "through the filter's own linearisation, scaled by its prior 1σ). Each entry is the 1σ that the "
             "prior and the window's information leave, as a fraction of the prior: **1.000 = nothing learnt**, "
             "0.010 = a hundredfold reduction. `att.n`, `att.e`, `att.d` are the rotation errors about north, "
             "east and down (for a vehicle heading north ± 23°: ≈ roll, pitch, yaw); `att.field` the rotation about "
             "the geomagnetic field (0.60 n, −0.03 e, 0.80 d), which the magnetometer cannot see.", ""]
    for sid in strategies:
        sub = table[(table.strategy == sid) & table.axis.isin(SHOWN)]
        lines += [f"## `{sid}`", "", "| window (s) | phase | " + " | ".join(f"`{a}`" for a in SHOWN) + " |",
                  "|---|---|" + "---:|" * len(SHOWN)]
        for (t0, t1, phase), group in sub.groupby(["t0_s", "t1_s", "phase"], sort=False):
            value = dict(zip(group.axis, group.sd_ratio))
            lines.append(f"| {t0:g}–{t1:g} | {phase} | " + " | ".join(f"{value[a]:.3f}" for a in SHOWN) + " |")
        lines += ["", "Weakest directions (eigenvalue of the scaled information, in prior variances; the largest "
                  "components of the direction):", ""]
        for (t0, t1, phase), group in dirs[dirs.strategy == sid].groupby(["t0_s", "t1_s", "phase"], sort=False):
            first = group.iloc[0]
            lines.append(f"- {t0:g}–{t1:g} s ({phase}): λ = {first.eigenvalue:.3g}: {first.direction}")
        lines.append("")
    lines += reading(table) + ["![sd ratio](sd_ratio.png)", ""]
    (out / "README.md").write_text("\n".join(lines), encoding="utf-8")


def reading(table) -> list[str]:
    """The README's reading, every number from ``table`` (so it cannot go stale)."""
    def value(sid, t0, axis):
        row = table[(table.strategy == sid) & (table.t0_s == t0) & (table.axis == axis)]
        return float(row.sd_ratio.iloc[0]) if len(row) else float("nan")

    strategies = list(dict.fromkeys(table["strategy"]))
    outages = [w[0] for w, phase in zip(WINDOWS, PHASES) if phase.startswith("outage")]
    lines = ["## Reading", ""]
    pos = {sid: max(value(sid, t0, f"pos.{a}") for t0 in outages for a in "ned") for sid in strategies}
    vel = {sid: max(value(sid, t0, f"vel.{a}") for t0 in outages for a in "ned") for sid in strategies}
    lines.append("- **Position in the outages is not observed by any strategy** (largest position entry in the "
                 "outages: " + ", ".join(f"`{sid}` {pos[sid]:.3f}" for sid in strategies) + "): the embedded model "
                 "has no position term. What it adds is velocity (largest velocity entry in the outages: "
                 + ", ".join(f"`{sid}` {vel[sid]:.3f}" for sid in strategies) + "): in an outage its position error "
                 "integrates a velocity error it keeps observed, the baseline's one it cannot see.")
    if "unaided" in strategies:
        t0 = outages[0]
        n, e, d, f = (value("unaided", t0, f"att.{a}") for a in ("n", "e", "d", "field"))
        lines.append(f"- **The magnetometer is blind about the field.** In an outage the baseline's only attitude "
                     f"information is the magnetometer's: about the field axis `att.field` = {f:.3f}, while the "
                     f"rotation about north (≈ roll) keeps {n:.3f} (the field's north cosine, 0.60) and about down "
                     f"(≈ yaw) {d:.3f} (its down cosine, 0.80), and the rotation about east (≈ pitch), across the "
                     f"field, {e:.3f}.")
        fixes = [w for w, phase in zip(WINDOWS, PHASES) if not phase.startswith("outage")]
        ratios = [value("unaided", w[0], "att.n") / value("unaided", w[0], "att.e") for w in fixes]
        mean = float(np.mean(ratios))
        lines.append(f"- **Roll : pitch.** With fixes, the baseline's roll is {min(ratios):.1f}–{max(ratios):.1f} "
                     "times less determined than its pitch in every window (the outages' "
                     f"{n / e:.1f} is the magnetometer's geometry alone): the field's geometry sets it, not the "
                     "phase. "
                     "The filter's errors are not these numbers (the attitude error is re-driven by the gyro noise "
                     "all the time, while a window's information treats it as constant), but a scalar steady state "
                     "links them: a random walk of intensity q observed with information rate J settles at a "
                     "variance √(q/J), so a 1σ ratio r of the information gives r^½ in the filter's errors: "
                     f"{mean:.1f}^½ = {mean ** 0.5:.1f} : 1, against the 4.7 : 1 of the 300-run matrix "
                     "(`docs/results-morgado2014.md`) and the paper's 25 : 1, which would need a ratio of 625 here.")
    for sid in strategies:
        t0 = WINDOWS[1][0]
        n, e, d = (value(sid, t0, f"pos.{a}") for a in "ned")
        lines.append(f"- **One transponder, east of the start** (`{sid}`, {WINDOWS[1][0]:g}–{WINDOWS[1][1]:g} s): "
                     f"position east {e:.3f} against north {n:.3f} and down {d:.3f}: the ranges see the line of sight "
                     "directly, the tangential axes only as the geometry turns.")
    return lines + [""]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(ROOT / "reports" / "observability"))
    parser.add_argument("--strategies", nargs="+", default=["unaided", "vd-l1"])
    parser.add_argument("--seed", type=int, default=2014)
    parser.add_argument("--run", type=int, default=0)
    args = parser.parse_args(argv)
    rows, directions = analyse(args.strategies, args.seed, args.run)
    command = "python benchmarks/observability.py" + ("" if argv is None and len(sys.argv) == 1 else
                                                      " " + " ".join(sys.argv[1:] if argv is None else argv))
    try:
        commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                                text=True, check=False).stdout.strip()
    except OSError:
        commit = ""
    write_report(Path(args.out), rows, directions, command + (f"` at `{commit}" if commit else ""))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
