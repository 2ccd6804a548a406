"""The report's figures (matplotlib, Agg, no pyplot): the paper's Figs. 4–9 and the consistency plots.

Every function draws from :class:`navbench.report.CellSummary` objects (already reduced over runs, so no figure
touches a run axis), shades the USBL outages and the current window on every time panel, draws one line per cell
in a colour that is the same in every figure (:func:`cell_colors`), and saves through
:func:`navbench.plotting.save_figure` (atomic; PNG, SVG or PDF from the extension). Angles are drawn in degrees,
everything else in SI.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from navbench.plotting import CURRENT_STYLE, OUTAGE_STYLE, new_figure, save_figure, shade_windows, window_handles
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


__all__ = ["BASELINE_COLOR", "ERROR_FIGURES", "cell_colors", "plot_error_rms", "plot_nees", "plot_nis"]
