"""The report's figures (matplotlib, Agg, no pyplot): the paper's Figs. 4–9, the consistency plots and the sweeps.

Every function draws from :class:`navbench.report.CellSummary` objects (already reduced over runs, so no figure
touches a run axis), shades the USBL outages and the current window on every time panel, draws one line per cell
in a colour that is the same in every figure (:func:`cell_colors`), and saves through
:func:`navbench.report.plotting.save_figure` (atomic; PNG, SVG or PDF from the extension). Angles are drawn in degrees,
everything else in SI.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from navbench.report.plotting import CURRENT_STYLE, OUTAGE_STYLE, new_figure, save_figure, shade_windows, window_handles
from navbench.units import DEG

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.axes import Axes

    from navbench.report import CellSummary

#: What each figure shows: dataset variable → (title, unit label, scale from SI to the unit, component labels).
ERROR_FIGURES: Mapping[str, tuple[str, str, float, tuple[str, str, str]]] = {
    "pos_err": ("Position RMS estimation error (paper Fig. 4)", "m", 1.0, ("x (north)", "y (east)", "z (down)")),
    "vel_err": ("Velocity RMS estimation error (paper Fig. 5)", "m/s", 1.0, ("x (north)", "y (east)", "z (down)")),
    "euler_err": ("Attitude RMS estimation error (paper Fig. 6)", "deg", 1.0 / DEG, ("roll", "pitch", "yaw")),
    "vd_vel_err": ("VD model numerically integrated linear velocity RMS error (paper Fig. 7)", "m/s", 1.0,
                   ("u (body x)", "v (body y)", "w (body z)")),
    "vd_acc_err": ("VD model linear acceleration RMS error (paper Fig. 8)", "m/s²", 1.0,
                   ("u̇ (body x)", "v̇ (body y)", "ẇ (body z)")),
    "vd_omega_err": ("VD model angular velocity RMS error (paper Fig. 9)", "deg/s", 1.0 / DEG,
                     ("p (body x)", "q (body y)", "r (body z)")),
}

#: The baseline is drawn black; the other cells take the tab10 colours in matrix order.
BASELINE_COLOR = "black"
_CYCLE = ("tab:blue", "tab:green", "tab:red", "tab:purple", "tab:orange", "tab:brown", "tab:pink", "tab:olive",
          "tab:cyan", "tab:gray")


def cell_colors(cell_ids: Sequence[str], baseline: str | None) -> dict[str, str]:
    """A fixed colour per cell id: the baseline black, the others in order (the same in every figure)."""
    colors, k = {}, 0
    for cid in cell_ids:
        if cid == baseline:
            colors[cid] = BASELINE_COLOR
        else:
            colors[cid] = _CYCLE[k % len(_CYCLE)]
            k += 1
    return colors


def _shade(axes: Sequence[Axes], windows: Mapping[str, Any]) -> None:
    """Outage and current windows on every time panel; text labels on the top one only."""
    current = windows.get("current")
    current_windows = [[current["start_s"], current["end_s"]]] if current else []
    for i, ax in enumerate(axes):
        shade_windows(ax, windows.get("outages_s", []), OUTAGE_STYLE, "USBL outage" if i == 0 else None)
        shade_windows(ax, current_windows, CURRENT_STYLE, "current" if i == 0 else None, text_y=0.82)
        ax.grid(True, which="major", lw=0.4, alpha=0.5)
        ax.grid(True, which="minor", lw=0.25, alpha=0.25)


def _legend(fig, axes: Sequence[Axes], windows: Mapping[str, Any], ncol: int) -> None:
    """One legend below the panels (the suptitle is above): the cells' lines, then the shaded windows."""
    lines, labels = axes[0].get_legend_handles_labels()
    handles = window_handles(windows.get("outages_s", []), windows.get("current"))
    fig.legend(lines + handles, labels + [h.get_label() for h in handles], loc="outside lower center",
               ncol=min(ncol + len(handles), 7), fontsize=9, frameon=False)


def _plain_log_ticks(ax: Axes) -> None:
    """Log-axis tick labels as plain numbers (0.01, 0.1, 1) instead of 10^k, minor labels only within a decade.

    Call after the data is drawn: whether minor ticks are labelled depends on the span of the axis.
    """
    from matplotlib.ticker import FuncFormatter, NullFormatter

    def minor(v: float, _pos) -> str:  # only the 2s and 5s of a decade: 1 2 5 10 20 50 reads at a glance
        mantissa = v / 10.0 ** np.floor(np.log10(v))
        return f"{v:g}" if round(mantissa) in (2, 5) and abs(mantissa - round(mantissa)) < 1e-6 else ""

    ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _pos: f"{v:g}"))
    lo, hi = ax.get_ylim()
    few_decades = lo > 0 and np.log10(hi / lo) < 1.5
    ax.yaxis.set_minor_formatter(FuncFormatter(minor) if few_decades else NullFormatter())
    ax.tick_params(axis="y", which="minor", labelsize=7)


def _break_gaps(time_s: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The finite samples of ``values`` with a NaN inserted where consecutive ones are more than twice the usual
    spacing apart, so a line is not drawn across an outage (where a source had no update)."""
    ok = np.isfinite(values)
    t, v = time_s[ok], np.asarray(values, dtype=float)[ok]
    if t.size < 3:
        return t, v
    gap = np.diff(t) > 2.0 * np.median(np.diff(t))
    at = np.flatnonzero(gap) + 1
    return np.insert(t, at, np.nan), np.insert(v, at, np.nan)


def _positive(values: np.ndarray) -> np.ndarray:
    """``values`` with non-positive samples as NaN (a log axis cannot draw them; an exact zero is a gap)."""
    out = np.array(values, dtype=float)
    out[~(out > 0)] = np.nan
    return out


def plot_error_rms(cells: Sequence[CellSummary], variable: str, path: str | Path, windows: Mapping[str, Any],
                   colors: Mapping[str, str], *, log: bool = True, settle_s: float | None = None) -> Path:
    """RMS over runs versus time of one error variable, one panel per component, one line per cell.

    cells: the cells that have ``variable`` (RMS (T, 3) in SI, see :class:`~navbench.report.CellSummary`) ·
    windows: ``{"outages_s": [[t0, t1], ...], "current": {speed_mps, from_deg, start_s, end_s} or None}`` ·
    settle_s: drawn as a dotted line (the RMS metrics start there). Log y axis by default: the errors fall by two
    decades from the initial errors of Table III, and a linear axis hides the steady state the paper discusses.
    """
    title, unit, scale, components = ERROR_FIGURES[variable]
    fig = new_figure(11.0, 7.2)
    axes = fig.subplots(3, 1, sharex=True)
    for cell in cells:
        rms = cell.rms[variable] * scale
        for k, ax in enumerate(axes):
            ax.plot(cell.time_s, _positive(rms[:, k]) if log else rms[:, k], color=colors[cell.id],
                    lw=1.5 if cell.id in colors and colors[cell.id] == BASELINE_COLOR else 1.1, label=cell.label)
    for k, ax in enumerate(axes):
        if log:
            ax.set_yscale("log")
            _plain_log_ticks(ax)
        ax.set_ylabel(f"{components[k]} ({unit})")
        if settle_s:
            ax.axvline(settle_s, color="0.5", lw=0.8, ls=":")
    _shade(axes, windows)
    if settle_s:
        axes[-1].text(settle_s, 0.02, f" settle_s = {settle_s:g} s", transform=axes[-1].get_xaxis_transform(),
                      fontsize=7, color="0.4", va="bottom")
    axes[-1].set_xlabel("time (s)")
    axes[-1].set_xlim(cells[0].time_s[0], cells[0].time_s[-1])
    n_runs = sorted({c.n_used for c in cells})
    fig.suptitle(f"{title}: RMS over {'/'.join(map(str, n_runs))} Monte Carlo runs (diverged runs left out)",
                 fontsize=11)
    _legend(fig, axes, windows, len(cells))
    return save_figure(fig, path)


def plot_nees(cells: Sequence[CellSummary], path: str | Path, windows: Mapping[str, Any],
              colors: Mapping[str, str], probability: float = 0.95) -> Path:
    """Run-averaged NEES of each cell against its chi-square band (one panel per cell: the dof differ)."""
    n = len(cells)
    ncol = 1 if n == 1 else 2
    nrow = int(np.ceil(n / ncol))
    fig = new_figure(11.0, 1.0 + 2.3 * nrow)
    axes = np.atleast_1d(fig.subplots(nrow, ncol, sharex=True, sharey=True, squeeze=False)).ravel()
    for ax, cell in zip(axes, cells):
        lo, hi = cell.nees_band
        ax.axhspan(lo, hi, color="0.75", alpha=0.6, lw=0, label=f"{probability:.0%} band [{lo:.2f}, {hi:.2f}]")
        ax.axhline(cell.nees_dof, color="0.3", lw=0.8, ls="--", label=f"expected = dof = {cell.nees_dof}")
        ax.plot(cell.time_s, _positive(cell.nees), color=colors[cell.id], lw=1.0, label="run-averaged NEES")
        ax.set_yscale("log")
        _plain_log_ticks(ax)
        inside = cell.consistency.get("nees", {}).get("after_settle", float("nan"))
        ax.set_title(f"{cell.label}: {cell.nees_dof} states, {cell.n_used} runs; in band after settle: "
                     f"{inside:.0%}", fontsize=9)
        ax.legend(loc="best", fontsize=7, framealpha=0.85)
    for ax in axes[n:]:
        ax.set_visible(False)
    _shade(axes[:n], windows)
    for ax in axes[:n]:
        ax.tick_params(labelbottom=True)
    for ax in axes[max(0, n - ncol):n]:
        ax.set_xlabel("time (s)")
    for ax in axes[::ncol]:
        ax.set_ylabel("NEES (1)")
    fig.suptitle("Run-averaged normalised estimation error squared (full error state) with its chi-square band",
                 fontsize=11)
    handles = window_handles(windows.get("outages_s", []), windows.get("current"))
    if handles:
        fig.legend(handles=handles, loc="outside lower center", ncol=len(handles), fontsize=8, frameon=False)
    return save_figure(fig, path)


def plot_nis(cells: Sequence[CellSummary], path: str | Path, windows: Mapping[str, Any],
             colors: Mapping[str, str], probability: float = 0.95) -> Path:
    """Run-averaged NIS per aiding source (one panel each), one line per cell that has the source, with the band.

    The band is each cell's own (it depends on the residual dimension and the runs that updated); where all cells
    share it, one grey band is drawn, else each cell's bounds as thin lines in its colour.
    """
    sources = sorted({s for c in cells for s in c.nis})
    fig = new_figure(11.0, 1.2 + 2.4 * len(sources))
    axes = np.atleast_1d(fig.subplots(len(sources), 1, sharex=True, squeeze=False)).ravel()
    for ax, source in zip(axes, sources):
        having = [c for c in cells if source in c.nis]
        bands = [c.nis[source] for c in having]
        shared = all(np.allclose(b[1], bands[0][1], equal_nan=True) and np.allclose(b[2], bands[0][2], equal_nan=True)
                     for b in bands)
        dof = sorted({c.nis_dof[source] for c in having})
        for cell in having:
            avg, lo, hi = cell.nis[source]
            t_line, avg_line = _break_gaps(cell.time_s, avg)
            ax.plot(t_line, _positive(avg_line), color=colors[cell.id], lw=0.9, label=cell.label)
            if not shared:
                for bound in (lo, hi):
                    ax.plot(*_break_gaps(cell.time_s, bound), color=colors[cell.id], lw=0.5, ls=":")
        if shared:
            _avg, lo, hi = bands[0]
            t_band, lo_band = _break_gaps(having[0].time_s, lo)
            _t, hi_band = _break_gaps(having[0].time_s, hi)
            ax.fill_between(t_band, lo_band, hi_band, color="0.75", alpha=0.6, lw=0, step="mid",
                            label=f"{probability:.0%} band")
        for d in dof:
            ax.axhline(d, color="0.3", lw=0.8, ls="--")
        ax.set_yscale("log")
        _plain_log_ticks(ax)
        ax.set_ylabel("NIS (1)")
        ax.set_title(f"{source}: residual dimension {', '.join(map(str, dof))} (dashed: expected value)",
                     fontsize=9)
        ax.legend(loc="best", fontsize=7, ncol=min(len(having) + 1, 5), framealpha=0.85)
    _shade(axes, windows)
    axes[-1].set_xlabel("time (s)")
    fig.suptitle("Run-averaged normalised innovation squared per aiding source (samples with an update)",
                 fontsize=11)
    handles = window_handles(windows.get("outages_s", []), windows.get("current"))
    if handles:
        fig.legend(handles=handles, loc="outside lower center", ncol=len(handles), fontsize=8, frameon=False)
    return save_figure(fig, path)


# -- sweeps ----------------------------------------------------------------------------------------------------------

_GROUP_STYLES = ("-", "--", "-.", ":")


def _sweep_lines(rows) -> list[tuple[tuple[str, str, bool], Any]]:
    """The sweep-table rows of one (sweep, metric) grouped into lines: ((strategy, group, applies), rows by x)."""
    out = []
    for key, part in rows.groupby(["strategy", "group", "applies"], sort=False):
        out.append((key, part.sort_values("x") if key[2] else part))
    return out


def plot_sweep(rows, axis, path: str | Path, colors: Mapping[str, str], baseline: str | None,
               probability: float = 0.95) -> Path:
    """One metric against one swept parameter: the mean over runs with its t-interval band, one line per strategy.

    rows: the :func:`navbench.report.sweep_table` rows of one (sweep, metric) · axis: its
    :class:`~navbench.report.SweepAxis` · colors: strategy → colour. A strategy the sweep does not apply to is a
    horizontal line with its band (dashed). The lower panel, where a baseline exists, is the paired difference
    strategy − baseline on the same draws (run by run, so its band is much narrower than the means' bands) with its
    t-interval; 0 means no difference.
    """
    metric, unit = rows["metric"].iloc[0], rows["unit"].iloc[0]
    has_diff = bool(np.isfinite(rows["diff_mean"].to_numpy(dtype=float)).any())
    fig = new_figure(9.0, 7.0 if has_diff else 4.6)
    axes = list(np.atleast_1d(fig.subplots(2 if has_diff else 1, 1, sharex=True)))
    lines = _sweep_lines(rows)
    groups = list(dict.fromkeys(g for (_s, g, _a), _p in lines))
    x_all = np.asarray(axis.x, dtype=float)
    for (strategy, group, applies), part in lines:
        color = colors.get(strategy, "0.4")
        style = _GROUP_STYLES[groups.index(group) % len(_GROUP_STYLES)]
        label = strategy + (f" [{group}]" if group else "")
        for ax, (mid, lo, hi) in zip(axes, (("mean", "ci_low", "ci_high"),
                                            ("diff_mean", "diff_ci_low", "diff_ci_high"))):
            m, lo_v, hi_v = (part[c].to_numpy(dtype=float) for c in (mid, lo, hi))
            if not np.isfinite(m).any():
                continue
            if applies:
                x = part["x"].to_numpy(dtype=float)
                ax.plot(x, m, color=color, ls=style, marker="o", ms=4, lw=1.4, label=label)
                ax.fill_between(x, lo_v, hi_v, color=color, alpha=0.18, lw=0)
            else:  # the sweep does not apply: one value, drawn across the axis
                ax.axhline(m[0], color=color, ls="--", lw=1.2, label=f"{label} (not swept)")
                if np.isfinite(lo_v[0]):
                    ax.axhspan(lo_v[0], hi_v[0], color=color, alpha=0.10, lw=0)
    n_runs = sorted({int(n) for n in rows["runs"] if n > 0})
    axes[0].set_ylabel(f"{metric} ({unit})")
    axes[0].set_title(f"{metric}: mean over {'/'.join(map(str, n_runs))} runs, band: {probability:.0%} t-interval "
                      "of the mean", fontsize=9)
    if has_diff:
        axes[1].axhline(0.0, color="0.3", lw=0.8)
        axes[1].set_ylabel(f"Δ vs {baseline} ({unit})")
        axes[1].set_title(f"paired difference strategy − {baseline} (same runs), {probability:.0%} t-interval",
                          fontsize=9)
    for ax in axes:
        for x_mark, text in axis.marks:
            ax.axvline(x_mark, color="0.55", lw=0.8, ls=":")
            if ax is axes[0]:
                ax.text(x_mark, 0.98, f" {text}", transform=ax.get_xaxis_transform(), fontsize=7, color="0.35",
                        va="top", rotation=90)
        ax.grid(True, lw=0.4, alpha=0.5)
    if len(x_all) <= 16:
        axes[-1].set_xticks(x_all, list(axis.labels) if not axis.numeric else [f"{v:g}" for v in x_all])
        gaps = np.diff(np.sort(x_all))
        if gaps.size and gaps.min() < 0.06 * (np.ptp(x_all) or 1.0):  # crowded ticks (0.03, 0.05) would overlap
            axes[-1].tick_params(axis="x", labelrotation=60, labelsize=8)
    axes[-1].set_xlabel(axis.title)
    fig.suptitle(f"{metric} against the swept {axis.name}", fontsize=11)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=min(len(labels), 5), fontsize=8, frameon=False)
    return save_figure(fig, path)


def plot_sweep_time(cells: Sequence[CellSummary], entries: Mapping[str, Mapping[str, Any]], axis,
                    path: str | Path, windows: Mapping[str, Any], baseline: str | None) -> Path:
    """Horizontal position RMS over runs against time, one panel per strategy the sweep applies to, one line per
    swept value (colour from the value's position on the sweep axis). The baseline, where the sweep does not apply
    to it, is drawn in every panel as a thin black reference. Under an outage sweep the outages every value shares
    are shaded and each value's swept outage is marked by dashed lines at its ends, in the value's colour.

    cells: every cell's :class:`~navbench.report.CellSummary` · entries: the manifest's cells (their ``params``).
    """
    from matplotlib import colormaps

    swept = [c for c in cells if axis.name in entries[c.id].get("params", {})]
    strategies = list(dict.fromkeys(c.strategy for c in swept))
    references = [c for c in cells if c.strategy == baseline and axis.name not in entries[c.id].get("params", {})]
    fig = new_figure(11.0, 1.4 + 2.6 * len(strategies))
    axes = list(np.atleast_1d(fig.subplots(len(strategies), 1, sharex=True, sharey=True, squeeze=False).ravel()))
    x = np.asarray(axis.x, dtype=float)
    span = float(np.ptp(x)) or 1.0
    cmap = colormaps["viridis"]
    shade = dict(windows)
    if axis.windows:  # shade only what every value shares; the swept outage differs per line
        shared = [w for w in windows.get("outages_s", []) if all(
            any(np.allclose(w, v) for v in value) for value in axis.values)]
        shade = {**windows, "outages_s": shared}
    for ax, strategy in zip(axes, strategies):
        for ref in references:
            h = np.sqrt(np.sum(ref.rms["pos_err"][:, :2] ** 2, axis=1))
            ax.plot(ref.time_s, _positive(h), color=BASELINE_COLOR, lw=0.9, label=f"{ref.label} (not swept)")
        for cell in (c for c in swept if c.strategy == strategy):
            j = axis.index(entries[cell.id]["params"][axis.name])
            color = cmap(0.9 * (x[j] - x.min()) / span)
            h = np.sqrt(np.sum(cell.rms["pos_err"][:, :2] ** 2, axis=1))
            ax.plot(cell.time_s, _positive(h), color=color, lw=1.1, label=f"{axis.name} = {axis.labels[j]}")
            if axis.windows and axis.windows[j][1] > axis.windows[j][0]:
                for t in axis.windows[j]:
                    ax.axvline(t, color=color, lw=0.8, ls="--")
        ax.set_yscale("log")
        _plain_log_ticks(ax)
        ax.set_ylabel("horizontal RMS (m)")
        ax.set_title(strategy, fontsize=9)
    _shade(axes, shade)
    axes[-1].set_xlabel("time (s)")
    axes[-1].set_xlim(cells[0].time_s[0], cells[0].time_s[-1])
    fig.suptitle(f"Horizontal position error |δp_NE|, RMS over runs, for each value of the swept {axis.name}"
                 + (" (dashed: each value's swept outage)" if axis.windows else ""), fontsize=11)
    # One legend below the panels: every panel has the same values (and the reference), in the same colours.
    lines, labels = axes[0].get_legend_handles_labels()
    handles = window_handles(shade.get("outages_s", []), shade.get("current"))
    fig.legend(lines + handles, labels + [h.get_label() for h in handles], loc="outside lower center",
               ncol=min(len(labels) + len(handles), 6), fontsize=8, frameon=False)
    return save_figure(fig, path)


__all__ = ["BASELINE_COLOR", "ERROR_FIGURES", "cell_colors", "plot_error_rms", "plot_nees", "plot_nis", "plot_sweep",
           "plot_sweep_time"]


def plot_forest(headline, path: str | Path, threshold: float = 0.30, probability: float = 0.95) -> Path:
    """The headline at a glance: each numeric paper result as navbench/paper on a log axis, one row per result.

    headline: :func:`navbench.report.headline_table` rows; the rows with a finite, non-zero paper number are drawn
    (the zero-divergence checks are counted apart, not drawn). The point is navbench's value over the paper's, the bar
    its 95 % interval over the paper's value where it has one (ratios), the grey band ±``threshold``. One colour per
    baseline the row's ratio is taken against (black: a cell's own number, not a ratio).
    """
    rows = headline[np.isfinite(headline["paper"].astype(float)) & (headline["paper"].astype(float) != 0.0)]
    n = max(len(rows), 1)
    fig = new_figure(9.0, 1.2 + 0.24 * n)
    ax = fig.subplots()
    ax.axvspan(1.0 - threshold, 1.0 + threshold, color="0.88", lw=0, label=f"±{threshold:.0%} of the paper")
    ax.axvline(1.0, color="0.45", lw=0.8)
    baselines = [b for b in dict.fromkeys(rows["baseline"]) if b]
    palette = {b: _CYCLE[k % len(_CYCLE)] for k, b in enumerate(baselines)}
    seen: set[str] = set()
    labels = []
    for y, row in enumerate(rows.to_dict("records")):
        paper = float(row["paper"])
        value = float(row["navbench"]) / paper
        color = palette.get(row["baseline"], BASELINE_COLOR)
        legend = f"ratio against {row['baseline']}" if row["baseline"] else "a cell's own number"
        lo, hi = float(row["ci_low"]) / paper, float(row["ci_high"]) / paper
        err = None
        if np.isfinite(lo) and np.isfinite(hi) and lo > 0:
            err = [[max(value - lo, 0.0)], [max(hi - value, 0.0)]]
        ax.errorbar([value], [y], xerr=err, fmt="o", ms=4, color=color, ecolor=color, elinewidth=1.2, capsize=2,
                    label=legend if legend not in seen else None)
        seen.add(legend)
        against = f" vs {row['baseline']}" if row["baseline"] else ""
        labels.append(f"{row['metric']} — {row['cell']}{against}")
    ax.set_yticks(range(len(labels)), labels, fontsize=7)
    ax.set_ylim(len(labels) - 0.5, -0.5)
    ax.set_xscale("log")
    from matplotlib.ticker import FixedLocator, FuncFormatter, NullFormatter

    lo_x, hi_x = ax.get_xlim()
    ticks = [t for t in (0.02, 0.05, 0.1, 0.2, 0.5, 0.7, 1.0, 1.3, 2.0, 5.0, 10.0, 20.0, 50.0) if lo_x <= t <= hi_x]
    ax.xaxis.set_major_locator(FixedLocator(ticks))
    ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _pos: f"{v:g}"))
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_xlabel(f"navbench / paper (log scale); bars: {probability:.0%} interval")
    ax.grid(True, axis="x", lw=0.4, alpha=0.5)
    ax.set_title("The paper's numeric results, navbench's value relative to the paper's", fontsize=10)
    fig.legend(loc="outside lower center", ncol=3, fontsize=8, frameon=False)
    return save_figure(fig, path)


def plot_observability(table, path: str | Path, axes: Sequence[str]) -> Path:
    """One heat map per cell: the 1σ each mission phase's measurements leave per error-state axis, as a fraction of
    the prior (log scale, 1e-4 … 1; ``table`` from :func:`navbench.report.observability_table`)."""
    cells = list(dict.fromkeys(table["cell"]))
    fig = new_figure(1.2 + 2.6 * len(cells), 4.4)
    grid_axes = fig.subplots(1, len(cells), sharey=True, squeeze=False)[0]
    image = None
    for ax, cid in zip(grid_axes, cells):
        sub = table[table["cell"] == cid]
        shown = [a for a in axes if a in set(sub["axis"])]
        windows = list(dict.fromkeys(zip(sub["t0_s"], sub["t1_s"])))
        values = np.array([[float(sub[(sub["axis"] == a) & (sub["t0_s"] == t0)]["sd_ratio"].iloc[0])
                            for t0, _ in windows] for a in shown])
        image = ax.imshow(np.log10(np.clip(values, 1e-4, 1.0)), vmin=-4, vmax=0, cmap="viridis", aspect="auto")
        ax.set_xticks(range(len(windows)), [f"{a:g}-{b:g}" for a, b in windows], rotation=45, fontsize=7)
        ax.set_yticks(range(len(shown)), shown, fontsize=7)
        ax.set_title(cid, fontsize=9)
        ax.set_xlabel("phase (s)", fontsize=8)
    if image is not None:
        fig.colorbar(image, ax=list(grid_axes), label="log10 (1σ left / prior 1σ)")
    return save_figure(fig, path)
