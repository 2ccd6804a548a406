"""Matplotlib helpers shared by ``navbench scenario show`` and the report: the mission figure, time-window shading.

No pyplot: figures are :class:`matplotlib.figure.Figure` objects drawn by the Agg canvas, so importing this module
never changes a caller's backend or global state, and it works headless. :func:`save_figure` picks PNG, SVG or PDF
from the file's extension and writes atomically (a temporary file in the same folder, then a rename), so a failed
draw never leaves a partial figure behind.

Units on every axis label; SI inside, degrees and rpm only here at the edge.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib import rc_context
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from navbench.atomic import write_atomically
from navbench.errors import ConfigError
from navbench.estimation.so3 import euler_from_mat
from navbench.protocols import Truth
from navbench.simulation.truth import ACTUATOR_LIMITS
from navbench.units import DEG, RPM

#: File extensions :func:`save_figure` writes, with the matplotlib format of each.
FIGURE_FORMATS: Mapping[str, str] = {".png": "png", ".svg": "svg", ".pdf": "pdf"}

#: Window styles: outage windows orange and hatched, current windows blue (both readable in grey print).
OUTAGE_STYLE = {"color": "tab:orange", "alpha": 0.22, "hatch": "//"}
CURRENT_STYLE = {"color": "tab:blue", "alpha": 0.10, "hatch": None}

#: Labels of the five ``Truth.fctrl`` columns (protocols.Truth): bow planes, stern planes, differential, rudder, prop.
FIN_LABELS = ("δbc bow planes", "δsc stern planes", "δd differential", "δr rudder")


def check_figure_path(path: str | Path, key: str = "--plot") -> Path:
    """``path`` as a Path if its extension is one of :data:`FIGURE_FORMATS`, else a ConfigError naming ``key``."""
    path = Path(path)
    if path.suffix.lower() not in FIGURE_FORMATS:
        raise ConfigError(f"{key} = {str(path)!r}: unsupported figure format {path.suffix or '(no extension)'!r}; "
                          f"allowed extensions: {', '.join(FIGURE_FORMATS)}")
    if path.exists() and path.is_dir():
        raise ConfigError(f"{key} = {str(path)!r}: is a directory; give a file name ending in "
                          f"{', '.join(FIGURE_FORMATS)}")
    return path


def new_figure(width_in: float, height_in: float) -> Figure:
    """A pyplot-free figure on the Agg canvas (headless, no global backend change)."""
    fig = Figure(figsize=(width_in, height_in), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig: Figure, path: str | Path, dpi: int = 130) -> Path:
    """Write ``fig`` to ``path`` (format from the extension, parent folders created), atomically; returns the path.

    A PNG is stored with a 256-colour palette (Pillow, matplotlib's own dependency; no dithering): the figures are
    line plots on white, so it looks the same and is about a third of the size, which keeps a self-contained report
    of a 20-cell sweep, whose index.html embeds every figure, under 5 MB.
    """
    path = check_figure_path(path, "figure path")

    def write(tmp: str) -> None:
        # SVG text as <text>, not outlines: searchable, editable and smaller.
        with rc_context({"svg.fonttype": "none"}):
            fig.savefig(tmp, format=FIGURE_FORMATS[path.suffix.lower()], dpi=dpi)
        if path.suffix.lower() == ".png":
            _to_palette_png(tmp)

    return write_atomically(path, write, suffix=path.suffix)


def _to_palette_png(path: str) -> None:
    """Rewrite the PNG at ``path`` with a 256-colour palette (median cut, no dithering, optimised)."""
    from PIL import Image

    with Image.open(path) as image:
        palette = image.convert("RGB").quantize(colors=256, method=Image.Quantize.MEDIANCUT,
                                                dither=Image.Dither.NONE)
    palette.save(path, format="PNG", optimize=True)


def shade_windows(
    ax: Axes,
    windows_s: Sequence[Sequence[float]],
    style: Mapping[str, Any],
    text: str | None = None,
    text_y: float = 0.97,
) -> None:
    """Shade time windows ``[[t0, t1], ...]`` (s) on a time axis, optionally labelled inside each at the top.

    ``text_y`` is the label height in axes fraction (labels hang below it), so two overlapping kinds of window can be
    labelled at different heights.
    """
    for t0, t1 in windows_s:
        ax.axvspan(t0, t1, facecolor=style["color"], alpha=style["alpha"], hatch=style.get("hatch"),
                   edgecolor=style["color"], linewidth=0.0, zorder=0)
        if text:
            ax.text(0.5 * (t0 + t1), text_y, text, transform=ax.get_xaxis_transform(), ha="center", va="top",
                    fontsize=8, color=style["color"], fontweight="bold", clip_on=True,
                    bbox={"facecolor": "white", "edgecolor": "none", "alpha": 0.7, "pad": 1.0})


def window_handles(outages_s: Sequence[Sequence[float]], current: Mapping[str, float] | None) -> list[Patch]:
    """Legend patches for the shaded windows (only the kinds present)."""
    handles = []
    if len(outages_s):
        handles.append(Patch(facecolor=OUTAGE_STYLE["color"], alpha=OUTAGE_STYLE["alpha"] * 2,
                             hatch=OUTAGE_STYLE["hatch"], label="USBL outage"))
    if current:
        handles.append(Patch(facecolor=CURRENT_STYLE["color"], alpha=CURRENT_STYLE["alpha"] * 2,
                             label=f"current {current['speed_mps']:g} m/s from {current['from_deg']:g}°"))
    return handles


def _in_windows(time_s: np.ndarray, windows_s: Sequence[Sequence[float]]) -> np.ndarray:
    mask = np.zeros(time_s.shape, dtype=bool)
    for t0, t1 in windows_s:
        mask |= (time_s >= t0) & (time_s <= t1)
    return mask


def _masked(values: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """``values`` with NaN where ``keep`` is False (matplotlib breaks a line at NaN)."""
    out = np.array(values, dtype=float)
    out[~keep] = np.nan
    return out


def plot_mission(
    truth: Truth,
    scenario,
    path: str | Path,
    *,
    transponder_e_m: Sequence[float] | None = None,
    outages_s: Sequence[Sequence[float]] | None = None,
    usbl_time_s: np.ndarray | None = None,
    usbl_valid: np.ndarray | None = None,
    plant_label: str | None = None,
    fin_limit_deg: float | None = None,
) -> Path:
    """Draw the mission like the paper's Fig. 3 and save it to ``path`` (.png, .svg or .pdf); returns the path.

    Left: the 3-D path (north, east, depth down, m) with the transponder, start and end, USBL-outage stretches and
    the current direction. Right, over time (s): depth; heading, pitch and roll; speed over ground and through the
    water; fin angles; propeller rpm; distance to the transponder with the USBL fixes (kept / lost in outages).
    Outage and current windows are shaded and labelled on every time panel.

    truth: :class:`~navbench.protocols.Truth` · scenario: a :class:`~navbench.simulation.scenario.Scenario` (name,
    rates,
    current) · transponder_e_m (3,) m, e frame, and outages_s ``[[t0, t1], ...]`` s: default from
    ``[sensors.usbl]`` · usbl_time_s (T_s,), usbl_valid (T_s,) bool: the fix times and which survive the outages
    (omitted: no fix markers) · plant_label: the vehicle model's one-line description (the figure states it) ·
    fin_limit_deg: fin saturation, drawn as dashed lines (default from ``truth.attrs['actuators']`` when present).
    """
    path = check_figure_path(path, "figure path")
    data = scenario.data
    if transponder_e_m is None:  # the first sensor with a transponder (a USBL), else the truth's own
        transponder_e_m = next((params["transponder_e_m"] for params in data.get("sensors", {}).values()
                                if "transponder_e_m" in params), truth.attrs.get("transponder_e_m"))
    if outages_s is None:
        from navbench.simulation.scenario import outage_windows

        outages_s = outage_windows(data)
    outages_s = [list(w) for w in outages_s]
    current = dict(data["truth"]["current"])
    current = current if current["speed_mps"] > 0.0 else None
    current_windows = [[current["start_s"], current["end_s"]]] if current else []
    if fin_limit_deg is None and ACTUATOR_LIMITS in truth.attrs:
        fin_limit_deg = float(np.max(np.abs(truth.attrs[ACTUATOR_LIMITS]["upper"][:4]))) / DEG
    plant_label = plant_label or f"plant {data['truth']['plant']!r}"

    t = np.asarray(truth.time_s)
    pos = np.asarray(truth.pos_e)
    euler_deg = euler_from_mat(truth.mat_eb) / DEG
    heading_deg = np.unwrap(euler_deg[:, 2], period=360.0)
    speed_ground = np.linalg.norm(truth.vel_e, axis=1)
    speed_water = np.linalg.norm(np.asarray(truth.vel_e) - np.asarray(truth.current_e), axis=1)
    fins_deg = np.asarray(truth.fctrl)[:, :4] / DEG
    prop_rpm = np.asarray(truth.fctrl)[:, 4] / RPM
    in_outage = _in_windows(t, outages_s)

    fig = new_figure(16.0, 10.5)
    grid = fig.add_gridspec(6, 2, width_ratios=(1.2, 1.0))
    left = grid[:, 0].subgridspec(2, 1, height_ratios=(2.3, 1.0))

    # -- 3-D path ------------------------------------------------------------------------------------------------
    ax3 = fig.add_subplot(left[0], projection="3d")
    north, east, down = pos.T
    ax3.plot(north, east, down, color="tab:blue", lw=2.0, label="path (truth)")
    ax3.plot(_masked(north, in_outage), _masked(east, in_outage), _masked(down, in_outage), color="tab:orange",
             lw=4.5, alpha=0.9, label="path during USBL outage")
    floor = max(float(down.max()), 0.0) * 1.05 + 1.0
    ax3.plot(north, east, np.full_like(down, floor), color="0.6", lw=0.8, ls=":",
             label=f"ground track (projected at {floor:.0f} m)")
    ax3.scatter(*pos[0], s=70, color="tab:green", marker="o", depthshade=False, label=f"start (t = {t[0]:g} s)",
                zorder=5)
    ax3.scatter(*pos[-1], s=70, color="tab:red", marker="s", depthshade=False, label=f"end (t = {t[-1]:g} s)",
                zorder=5)
    step = max(1, int(round(50.0 / (t[1] - t[0]))))  # a time mark every 50 s
    for k in range(step, t.size - 1, step):
        ax3.scatter(*pos[k], s=14, color="black", depthshade=False)
        ax3.text(*pos[k], f"  {t[k]:.0f} s", fontsize=8, color="black")
    if transponder_e_m is not None:
        tp = np.asarray(transponder_e_m, dtype=float)
        ax3.scatter(*tp, s=260, marker="*", color="gold", edgecolor="black", depthshade=False, zorder=6,
                    label=f"transponder [{tp[0]:g}, {tp[1]:g}, {tp[2]:g}] m")
        ax3.plot([tp[0], tp[0]], [tp[1], tp[1]], [tp[2], floor], color="goldenrod", lw=0.8, ls="--")
    if current:
        # Arrows along the path where the current acts, pointing where the water goes (length is not to scale).
        to_rad = (current["from_deg"] + 180.0) * DEG
        span = float(np.ptp(north) + np.ptp(east)) * 0.06
        idx = np.flatnonzero((t >= current["start_s"]) & (t <= current["end_s"]))[::1000]
        ax3.quiver(north[idx], east[idx], down[idx], span * np.cos(to_rad), span * np.sin(to_rad), 0.0,
                   color="tab:blue", alpha=0.6, arrow_length_ratio=0.35, lw=1.2,
                   label=f"current direction (from {current['from_deg']:g}°)")
    ax3.set_xlabel("north (m)")
    ax3.set_ylabel("east (m)")
    ax3.set_zlabel("depth (m, down)")
    ax3.set_zlim(floor, 0.0)  # depth grows downwards; the surface (transponder) at the top
    # Not to scale: a 400 m run with a ±5 m weave and a 30 m dive would be a straight line at true scale.
    ax3.set_box_aspect((1.0, 0.6, 0.45))
    ax3.view_init(elev=22.0, azim=-125.0)
    ax3.legend(loc="upper left", fontsize=8, framealpha=0.85)
    ax3.set_title("3-D path (north, east, depth down; axes not to scale)", fontsize=10)

    # -- plan view: the weave, which the transponder's 200 m offset flattens in 3-D --------------------------------
    ax_plan = fig.add_subplot(left[1])
    ax_plan.plot(north, east, color="tab:blue", lw=1.6, label="path")
    ax_plan.plot(_masked(north, in_outage), _masked(east, in_outage), color="tab:orange", lw=4.0, alpha=0.9,
                 label="USBL outage")
    ax_plan.plot(north[0], east[0], "o", color="tab:green", ms=8)
    ax_plan.plot(north[-1], east[-1], "s", color="tab:red", ms=8)
    for k in range(step, t.size - 1, step):
        ax_plan.plot(north[k], east[k], ".", color="black", ms=6)
        ax_plan.annotate(f"{t[k]:.0f} s", (north[k], east[k]), textcoords="offset points", xytext=(0, 6),
                         ha="center", fontsize=7)
    if current:
        ax_plan.quiver(north[idx], east[idx], np.cos(to_rad), np.sin(to_rad), color="tab:blue", alpha=0.6,
                       angles="xy", scale=40.0, width=0.003, label="water flow (current)")
    where = ""
    if transponder_e_m is not None:
        offset = float(tp[1] - east[0])
        where = f"; transponder {abs(offset):.0f} m {'east' if offset >= 0 else 'west'} of the start"
    pad = max(2.0, 0.25 * float(np.ptp(east)))
    ax_plan.set_ylim(east.min() - pad, east.max() + 3.0 * pad)  # headroom for the legend
    ax_plan.legend(loc="upper left", fontsize=7, ncol=3, framealpha=0.85)
    ax_plan.set_xlabel("north (m)")
    ax_plan.set_ylabel("east (m)")
    ax_plan.set_title(f"plan view, east exaggerated: the snake-like weave{where}", fontsize=10)
    ax_plan.grid(True, lw=0.4, alpha=0.5)

    # -- time panels ---------------------------------------------------------------------------------------------
    axes = [fig.add_subplot(grid[i, 1]) for i in range(6)]
    for ax in axes[1:]:
        ax.sharex(axes[0])
    ax_depth, ax_att, ax_speed, ax_fins, ax_prop, ax_range = axes

    ax_depth.plot(t, down, color="tab:blue")
    ax_depth.invert_yaxis()
    ax_depth.set_ylabel("depth (m)")

    ax_att.plot(t, heading_deg, color="tab:blue", label="heading ψ")
    ax_att.plot(t, euler_deg[:, 1], color="tab:green", label="pitch θ")
    ax_att.plot(t, euler_deg[:, 0], color="tab:purple", lw=0.9, label="roll φ")
    ax_att.set_ylabel("angle (deg)")
    ax_att.legend(loc="lower left", fontsize=7, ncol=3, framealpha=0.8)

    ax_speed.plot(t, speed_ground, color="tab:blue", label="over ground |v|")
    ax_speed.plot(t, speed_water, color="tab:cyan", ls="--", label="through water")
    ax_speed.set_ylabel("speed (m/s)")
    ax_speed.legend(loc="lower left", fontsize=7, ncol=2, framealpha=0.8)

    for j, label in enumerate(FIN_LABELS):
        ax_fins.plot(t, fins_deg[:, j], lw=1.0, label=label)
    if fin_limit_deg is not None:
        for sign in (-1.0, 1.0):
            ax_fins.axhline(sign * fin_limit_deg, color="0.4", ls="--", lw=0.8)
        ax_fins.text(t[-1], fin_limit_deg, f"±{fin_limit_deg:g}° limit ", ha="right", va="bottom", fontsize=7,
                     color="0.3")
        ax_fins.set_ylim(-1.15 * fin_limit_deg, 1.3 * fin_limit_deg)
    ax_fins.set_ylabel("fins (deg)")
    ax_fins.legend(loc="lower left", fontsize=7, ncol=4, framealpha=0.8)

    ax_prop.plot(t, prop_rpm, color="tab:brown")
    ax_prop.set_ylabel("propeller (rpm)")

    if transponder_e_m is not None:
        distance = np.linalg.norm(np.asarray(transponder_e_m, dtype=float) - pos, axis=1)
        ax_range.plot(t, distance, color="0.3", lw=1.0, label="distance to transponder")
        if usbl_time_s is not None:
            fix_t = np.asarray(usbl_time_s)
            kept = np.ones(fix_t.shape, bool) if usbl_valid is None else np.asarray(usbl_valid, bool)
            fix_d = np.interp(fix_t, t, distance)
            ax_range.plot(fix_t[kept], fix_d[kept], ".", ms=3.5, color="black", label=f"USBL fix ({kept.sum()})")
            ax_range.plot(fix_t[~kept], fix_d[~kept], "x", ms=4.0, color="tab:red",
                          label=f"fix lost in outage ({(~kept).sum()})")
        ax_range.legend(loc="upper left", fontsize=7, ncol=3, framealpha=0.8)
    ax_range.set_ylabel("range (m)")
    ax_range.set_xlabel("time (s)")
    ax_range.set_xlim(t[0], t[-1])

    for i, ax in enumerate(axes):
        # Labels on the top panel only; the legend below names the windows for the others.
        shade_windows(ax, outages_s, OUTAGE_STYLE, "USBL outage" if i == 0 else None)
        shade_windows(ax, current_windows, CURRENT_STYLE, "current" if i == 0 else None, text_y=0.8)
        ax.grid(True, lw=0.4, alpha=0.5)
        if ax is not ax_range:
            ax.tick_params(labelbottom=False)
    handles = window_handles(outages_s, current)
    if handles:
        ax_depth.legend(handles=handles, loc="lower left", fontsize=7, ncol=2, framealpha=0.85)

    sc = data["scenario"]
    fig.suptitle(f"Scenario {sc['name']!r}: mission of {sc['duration_s']:g} s (truth at "
                 f"{sc['imu_rate_hz']:g} Hz)  —  vehicle model: {plant_label}", fontsize=11)
    if sc.get("description"):
        fig.text(0.5, 0.003, sc["description"], ha="center", va="bottom", fontsize=8, color="0.35")
    return save_figure(fig, path)


__all__ = [
    "CURRENT_STYLE", "FIGURE_FORMATS", "FIN_LABELS", "OUTAGE_STYLE", "check_figure_path", "new_figure",
    "plot_mission", "save_figure", "shade_windows", "window_handles",
]


def plot_summarized_mission(truth, scenario, summary: dict[str, Any], path):
    """The Fig. 3 mission figure of a scenario, annotated from its summary
    (:func:`navbench.simulation.summary.summarize`). Returns the path."""
    beacon = summary["beacon"]
    return plot_mission(
        truth, scenario, path,
        transponder_e_m=beacon["transponder_e_m"] if beacon else None,
        outages_s=beacon["outages_s"] if beacon else [],
        usbl_time_s=beacon["time_s"] if beacon else None,
        usbl_valid=beacon["valid"] if beacon else None,
        plant_label=summary["plant_description"] or summary["plant"],
        fin_limit_deg=summary["fin_limit_deg"],
    )
