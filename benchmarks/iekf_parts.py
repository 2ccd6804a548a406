"""What in the invariant EKF removes the unaided filter's 30–50 s NEES transient: the one-change experiments behind
``reports/estimators/README.md``.

    .venv/bin/python benchmarks/iekf_parts.py [--runs 300] [--duration 60]      # ≈ 3 min on 2 cores

The paper's baseline (``unaided``) on the paper's scenario cut to ``--duration`` s (seed 2014, the matrix's draws),
under the EKF and under the IEKF with one of its parts at a time: the group retraction alone (the covariance kept,
as the EKF's); the covariance's transport alone (the additive correction, as the EKF's); both, with the NEES of the
paper's error against P instead of the group error's; the whole filter. numpy backends throughout (the parts are
switched off by replacing the filter's methods). Printed: ANEES/dof over 30–50 s and the attitude RMS after 30 s.
"""

from __future__ import annotations

import sys

from one_change import arguments, baseline, run_and_print


def main(argv=None) -> int:
    args = arguments(__doc__, argv, runs=300)
    scenario, registry, base = baseline(args)

    from navbench_iekf import InvariantEKF

    def transport_only(self, nav):
        dx = self.reset()
        if not self.diverged.all():
            self._transport(~self.diverged, dx["pos"], dx["vel"])
        return dx

    def no_transport(self, runs, d_pos, d_vel):
        return None

    iekf = {"id": "iekf", "backend": "numpy"}
    configs = [
        ("ekf", {"id": "ekf", "backend": "numpy"}, {}),
        ("iekf, the retraction alone (P kept)", iekf, {"_transport": no_transport}),
        ("iekf, the transport alone (additive correction)", iekf, {"reset_at": transport_only}),
        ("iekf, NEES of the paper error against P", iekf, {"nees_at": None}),
        ("iekf", iekf, {}),
    ]
    for label, estimator, patch in configs:
        saved = {name: InvariantEKF.__dict__[name] for name in patch}
        for name, value in patch.items():
            setattr(InvariantEKF, name, value)
        try:
            run_and_print(label, scenario, registry, base, estimator, args.runs)
        finally:
            for name, value in saved.items():
                setattr(InvariantEKF, name, value)
    return 0


if __name__ == "__main__":
    sys.exit(main())
