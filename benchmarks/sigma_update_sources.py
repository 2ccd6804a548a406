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

import sys

from one_change import arguments, baseline, run_and_print


def main(argv=None) -> int:
    args = arguments(__doc__, argv, runs=60)
    scenario, registry, base = baseline(args)

    import navbench_magnetometer.aiding as mag
    import navbench_usbl.aiding as usbl
    from navbench.aiding import SampledAidingSource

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
    for label, estimator, mag_patch, usbl_patch in configs:
        saved = [(cls, name, cls.__dict__.get(name)) for cls, patch in ((mag.MagnetometerAiding, mag_patch),
                                                                       (usbl.UsblTightAiding, usbl_patch))
                 for name in patch]
        for cls, patch in ((mag.MagnetometerAiding, mag_patch), (usbl.UsblTightAiding, usbl_patch)):
            for name, value in patch.items():
                setattr(cls, name, value)
        try:
            run_and_print(label, scenario, registry, base, estimator, args.runs)
        finally:
            for cls, name, value in saved:
                if value is None:
                    delattr(cls, name)
                else:
                    setattr(cls, name, value)
    assert mag.MagnetometerAiding.residual_at is explicit
    return 0


if __name__ == "__main__":
    sys.exit(main())
