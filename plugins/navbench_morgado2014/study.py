"""The study of Morgado, Oliveira, Silvestre and Vasconcelos (IEEE TCST 2014) as navbench's report sees it.

:class:`Morgado2014` (a :class:`navbench.protocols.ReportSection`) holds the paper's headline numbers
(:data:`PAPER_CLAIMS`, each with the sentence it comes from), which strategies are the paper's filters
(:meth:`Morgado2014.is_reference_filter`), what a VD *level* is (read once from the INFANTE surrogate's parameters:
:data:`LEVEL_SIGMA`), and the sentences that explain where navbench differs. ``navbench report`` finds it through the
registry (kind ``report_section``); the core report knows no paper.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from navbench.report import PaperClaim
from navbench_infante.perturb import LEVEL_SIGMAS

#: Aiding-source id of the embedded vehicle dynamics (its ``level`` parameter picks the paper's numbers).
VD_SOURCE = "vehicle_dynamics"
#: Aiding-source ids of the paper's filters: ``unaided`` is the first two, the VD filters add :data:`VD_SOURCE`.
PAPER_SOURCES = ("usbl_tight", "magnetometer")
#: The INS of the paper's filters.
PAPER_PROPAGATOR = "strapdown"
#: The plant whose scenarios the paper's numbers are for (the INFANTE surrogate).
PAPER_PLANT = "infante"
#: VD parameters that make a strategy something other than the paper's filter: the current state (its §VI future
#: work) when true, a settling phase (navbench's) when > 0, the update without the cross-covariance M of Remark 1
#: when ``cross_covariance`` is false.
BEYOND_PAPER_VD_PARAMS = ("estimate_current", "settle_s", "cross_covariance")
#: Strapdown parameters that make the INS something other than the paper's (diagnostics: docs/decisions.md).
BEYOND_PAPER_INS_PARAMS = ("second_order", "linearize_at")
#: The strategy-sweep parameter of the VD perturbation level (an int level 0–3 or a float relative 1σ).
VD_LEVEL_PARAM = f"aiding.{VD_SOURCE}.level"
#: Relative 1σ of the VD model's hydrodynamic coefficients at the paper's levels (§V-B: 3 %, 10 %, 30 %; level 0 is
#: the nominal model), as the INFANTE surrogate's parameters define them (``relative_sigma`` of its
#: ``parameters.toml``). A float level equal to one of these is that level (the same draws, the same numbers).
LEVEL_SIGMA: Mapping[int, float] = dict(enumerate(LEVEL_SIGMAS))
#: The levels the paper reports (its headline claims are keyed by these).
PAPER_LEVELS = (1, 2, 3)


#: The paper's headline results (Morgado et al. 2014, §V-C "Results Discussion" and §VI "Conclusion").
PAPER_CLAIMS: Mapping[str, PaperClaim] = {
    "position RMS ratio unaided/VD": PaperClaim(
        {1: 2.5, 2: 2.5, 3: 1.5},
        "position estimation error is 2.5 times lower than in the VD unaided case (3 % and 10 %); around 1.5 "
        "times lower (30 %)", "§VI"),
    "roll RMS ratio unaided/VD": PaperClaim({1: 5.0, 2: 5.0, 3: 5.0}, "around 5 times smaller in yaw and roll",
                                            "§V-C, Fig. 6"),
    "pitch RMS ratio unaided/VD": PaperClaim({1: 2.0, 2: 2.0, 3: 2.0}, "a twofold reduction is obtained in pitch",
                                             "§V-C, Fig. 6"),
    "yaw RMS ratio unaided/VD": PaperClaim({1: 5.0, 2: 5.0, 3: 5.0}, "around 5 times smaller in yaw and roll",
                                           "§V-C, Fig. 6"),
    "yaw RMS": PaperClaim({1: 0.04, 2: 0.04, 3: 0.04}, "accuracies in the order of 0.04 deg (VD aiding)",
                          "§V-C, Fig. 6"),
    "roll/pitch RMS ratio": PaperClaim({None: 25.0}, "the VD unaided pitch error is approximately 25 times lower "
                                                     "than in roll", "§V-C, Fig. 6"),
    "outage 1 horizontal drift": PaperClaim(
        {}, "no number; levels 1–2: no noticeable drift, level 3: 9 times lower than unaided", "§V-C, Fig. 4"),
    "outage 1 drift ratio unaided/VD": PaperClaim(
        {3: 9.0}, "only noticeable drift for Level 3, nonetheless 9 times smaller than the VD unaided case "
                  "(levels 1–2: no noticeable drift, no ratio given)", "§V-C, §VI"),
    "outage 2 y drift": PaperClaim(
        {None: 17.62, 1: 2.0, 2: 2.0, 3: 2.0}, "all three perturbed models exhibit a similar drift in y position of "
                                               "approximately 2 m … the 17.62 m drift of the VD unaided filter",
        "§V-C, Fig. 4"),
    "outage 2 y drift ratio unaided/VD": PaperClaim(
        {1: 9.0, 2: 9.0, 3: 9.0}, "position error drift … in line with the integration of the underwater current "
                                  "but still nine times less than in the VD unaided case", "§VI"),
    "diverged runs": PaperClaim({None: 0.0, 1: 0.0, 2: 0.0, 3: 0.0},
                                "the filter did not diverge in any of the Monte Carlo runs (300 per filter)", "§V-C"),
}


def _headline_value(report, metric: str, cell: str) -> float:
    rows = report.headline[(report.headline["metric"] == metric) & (report.headline["cell"] == cell)]
    return float(rows["navbench"].iloc[0]) if len(rows) else float("nan")


def _span(values: Sequence[float]) -> str:
    """``"a–b"`` of the smallest and largest value (3 significant digits), one value if they print the same."""
    low, high = f"{min(values):.3g}", f"{max(values):.3g}"
    return low if low == high else f"{low}–{high}"


class Morgado2014:
    """The paper as a reference study of the report (:class:`navbench.protocols.ReportSection`)."""

    id = "morgado2014"
    title = "Morgado et al. 2014 (IEEE TCST), Embedded Vehicle Dynamics Aiding for USBL/INS Underwater Navigation"
    claims: Mapping[str, PaperClaim] = PAPER_CLAIMS
    levels: tuple[int, ...] = PAPER_LEVELS
    level_param: str = VD_LEVEL_PARAM
    level_sigmas: Mapping[int, float] = LEVEL_SIGMA
    #: Said after the report's count of agreeing numbers.
    note = ("The docs (docs/report.md, docs/results-morgado2014.md) discuss why navbench can differ: the INFANTE "
            "surrogate model, the baseline's calibration, the filter's model-error noise and the metric definitions.")

    def applies(self, config: Mapping[str, Any]) -> bool:
        """Whether the paper's numbers can apply to a store (its manifest ``config``): its scenario flies the
        INFANTE surrogate (another vehicle is another study)."""
        return config.get("scenario", {}).get("truth", {}).get("plant") == PAPER_PLANT

    def strategy_level(self, strategy_config: Mapping[str, Any]) -> int | float | None:
        """The VD perturbation level of a strategy (its ``vehicle_dynamics`` aiding's ``level``: an int level or a
        float relative 1σ, as configured), or None."""
        for aiding in strategy_config.get("aiding", []):
            if aiding.get("id") == VD_SOURCE:
                level = aiding.get("level")
                if level is None or isinstance(level, bool):
                    return None
                return int(level) if isinstance(level, numbers.Integral) else float(level)
        return None

    def is_reference_filter(self, strategy_config: Mapping[str, Any]) -> bool:
        """Whether a strategy is one of the paper's filters: exactly the sources of :data:`PAPER_SOURCES` (the
        unaided filter), or those plus :data:`VD_SOURCE` without a beyond-the-paper option, on the strapdown INS.
        Tuning parameters do not matter; a different or an extra source (a loosely-coupled USBL, a depth gauge), a
        departure of :data:`BEYOND_PAPER_VD_PARAMS` or an INS diagnostic (:data:`BEYOND_PAPER_INS_PARAMS`) does."""
        aiding = strategy_config.get("aiding", [])
        ids = [entry.get("id") for entry in aiding]
        if sorted(ids) not in (sorted(PAPER_SOURCES), sorted((*PAPER_SOURCES, VD_SOURCE))):
            return False
        propagator = strategy_config.get("propagator", {})
        if propagator.get("id", PAPER_PROPAGATOR) != PAPER_PROPAGATOR:
            return False
        if propagator.get("second_order") or propagator.get("linearize_at", "estimate") != "estimate":
            return False
        for entry in aiding:
            if entry.get("id") != VD_SOURCE:
                continue
            if entry.get("estimate_current") or (entry.get("settle_s") or 0) > 0:
                return False
            if entry.get("cross_covariance", True) is False:
                return False
        return True

    def paper_level(self, level: int | float | None) -> int | None:
        """The paper's level (0–3) of a VD ``level``: an int level itself, a float relative 1σ equal to a level's σ
        (:data:`LEVEL_SIGMA`: 0.03 is level 1) that level; None for any other σ (the paper has no number for it)."""
        if level is None or isinstance(level, bool):
            return None
        if isinstance(level, numbers.Integral):
            return int(level)
        for k, sigma in LEVEL_SIGMA.items():
            if math.isclose(float(level), sigma, rel_tol=1e-9, abs_tol=1e-12):
                return k
        return None

    def level_sigma(self, level: int | float) -> float:
        """The relative 1σ of a VD ``level`` (an int level through :data:`LEVEL_SIGMA`, a float is the σ itself)."""
        if isinstance(level, numbers.Integral) and not isinstance(level, bool):
            return LEVEL_SIGMA.get(int(level), float("nan"))
        return float(level)

    def level_axis_title(self) -> str:
        """The horizontal-axis title of a level sweep's figures."""
        return "relative 1σ of the VD model's hydrodynamic coefficients (1)"

    def explanations(self, report) -> list[str]:
        """Plain sentences on why the flagged numbers differ, with this report's own figures.

        Each one appears only when its comparison is in the table; the analysis behind them is in
        ``docs/results-morgado2014.md``.
        """
        out = []
        h = report.headline
        if not len(h):
            return out
        drifts = {}
        for strategy in report.baselines:
            rows = h[(h["metric"] == "outage 2 y drift") & (h["strategy"] == strategy)]
            if len(rows):
                drifts[strategy] = float(rows["navbench"].iloc[0])
        if drifts:
            said = "; ".join(f"'{b}' {v:.4g} m" for b, v in drifts.items())
            out.append(
                f"The baseline's second-outage y drift sets the scale of every ratio: {said}, where the paper reports "
                "17.62 m. 'unaided' is matched to the simulated sensors; a baseline named '-calibrated' makes one "
                "declared choice the paper leaves open, calibrated on that one number (docs/decisions.md, 'Calibrated "
                "baseline'), and every other number against it is a prediction.")
        # The paper's VD filters only (cells the headline gives paper numbers): not a loosely-coupled or other variant.
        with_paper = h[np.isfinite(h["paper"].astype(float))]
        vd_cells = [c for c in with_paper["cell"].unique()
                    if not with_paper[with_paper["cell"] == c]["strategy"].isin(report.baselines).any()]
        yaw = [v for v in (_headline_value(report, "yaw RMS", c) for c in vd_cells) if np.isfinite(v)]
        if yaw:
            out.append(
                f"The VD filters' yaw RMS is {_span(yaw)} deg, against the paper's ≈ 0.04 deg. The one-change "
                "experiments behind the difference (the initial errors, the VD model-error noise) are in "
                "docs/results-morgado2014.md.")
        win = report.windows
        if win is not None and len(win):
            pos = win[(win["metric"] == "position RMS") & win["cell"].isin(vd_cells)]
            spans = [f"{_span(part['ratio'].tolist())} over '{window}' ([{part['t0_s'].iloc[0]:g}, "
                     f"{part['t1_s'].iloc[0]:g}] s)" for window, part in pos.groupby("window", sort=False)]
            if spans:
                out.append(
                    f"The baseline/VD position RMS ratio is {' and '.join(spans)}, over every baseline and level (the "
                    "table 'Where the VD helps'). The embedded model knows no current (paper §V-B), so the ratio falls "
                    "once the current acts.")
        vd_drift = [v for v in (_headline_value(report, "outage 2 y drift", c) for c in vd_cells) if np.isfinite(v)]
        if vd_drift:
            out.append(
                f"Where the physics is the same, navbench agrees. With the current acting over the second outage, "
                f"every VD filter drifts ≈ current × 20 s: {_span(vd_drift)} m, against the "
                "paper's ≈ 2 m.")
        out.append("The vehicle is a surrogate of INFANTE (NPS AUV II hydrodynamics on INFANTE's rigid body), and the "
                   "mission is a reconstruction of Fig. 3. The one-transponder geometry, which decides how observable "
                   "the position is, therefore differs from the paper's too.")
        return out
