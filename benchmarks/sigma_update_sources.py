"""Which residual's unscented update removes the unaided filter's 30–50 s NEES transient, and why the magnetometer's
model must be explicit (the one-change experiments behind ``reports/estimators/README.md``).

    .venv/bin/python benchmarks/sigma_update_sources.py [--runs 60] [--duration 60]      # ≈ 2 min on 2 cores

The paper's baseline (``unaided``) on the paper's scenario cut to ``--duration`` s (seed 2014, the matrix's draws),
under: the EKF; the UKF with the sigma update of both sources; of the USBL alone; of the magnetometer alone; and of
both with the magnetometer's residual at a sample in its implicit form ``R m_b − m_e`` (the reading rotated by each
sample's attitude) instead of the explicit ``R̂ (m_b − Rᵀ m_e)``. Printed: ANEES/dof over 30–50 s and the attitude
RMS after 30 s per configuration.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=60)
    parser.add_argument("--duration", type=float, default=60.0)
    args = parser.parse_args(argv)

    from short_scenarios import paper_scenario

    import navbench_magnetometer.aiding as mag
    import navbench_usbl.aiding as usbl
    from navbench.aiding import SampledAidingSource
    from navbench.simulation.pipeline import run_strategy
    from navbench.simulation.strategy import resolve_strategy, strategy_from_mapping

    scenario, registry = paper_scenario(duration_s=args.duration, name="morgado2014")
    base = resolve_strategy("unaided", registry)
    explicit = mag.MagnetometerAiding.residual_at
    no_measure = {"_measure_function": lambda self, ctx, sample: None}
    configs = [
        ("ekf", {"id": "ekf"}, {}, {}),
        ("ukf, sigma update of both", {"id": "ukf", "update": "sigma"}, {}, {}),
        ("ukf, sigma update of the USBL only", {"id": "ukf", "update": "sigma"}, no_measure, {}),
        ("ukf, sigma update of the magnetometer only", {"id": "ukf", "update": "sigma"}, {}, no_measure),
        ("ukf, sigma update of both, magnetometer implicit", {"id": "ukf", "update": "sigma"},
         {"residual_at": SampledAidingSource.residual_at}, {}),
    ]
    print(f"unaided, {args.runs} runs x {args.duration:g} s of the paper's scenario, seed 2014")
    for label, estimator, mag_patch, usbl_patch in configs:
        saved = [(cls, name, cls.__dict__.get(name)) for cls, patch in ((mag.MagnetometerAiding, mag_patch),
                                                                       (usbl.UsblTightAiding, usbl_patch))
                 for name in patch]
        for cls, patch in ((mag.MagnetometerAiding, mag_patch), (usbl.UsblTightAiding, usbl_patch)):
            for name, value in patch.items():
                setattr(cls, name, value)
        try:
            strategy = strategy_from_mapping("x", {**base.to_dict(), "estimator": estimator}, registry)
            result = run_strategy(scenario, strategy, registry, tuple(range(args.runs)), master_seed=2014)
        finally:
            for cls, name, value in saved:
                if value is None:
                    delattr(cls, name)
                else:
                    setattr(cls, name, value)
        t, ok = result.time_s, ~result.diverged
        window = (t >= 30) & (t <= 50)
        anees = np.nanmean(result.arrays["nees"][ok][:, window].astype(float)) / result.nees_dof
        att = np.degrees(np.sqrt(np.nanmean(result.arrays["att_err"][ok][:, t >= 30].astype(float) ** 2)))
        print(f"  {label:<50} ANEES/dof 30–50 s {anees:6.3f}   attitude RMS {att:.4f} deg   diverged {(~ok).sum()}")
    assert mag.MagnetometerAiding.residual_at is explicit
    return 0


if __name__ == "__main__":
    sys.exit(main())
