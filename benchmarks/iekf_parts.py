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

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=300)
    parser.add_argument("--duration", type=float, default=60.0)
    args = parser.parse_args(argv)

    from short_scenarios import paper_scenario

    from navbench.simulation.pipeline import run_strategy
    from navbench.simulation.strategy import resolve_strategy, strategy_from_mapping
    from navbench_iekf import InvariantEKF

    def transport_only(self, nav):
        dx = self.reset()
        if not self.diverged.all():
            self._transport(~self.diverged, dx["pos"], dx["vel"])
        return dx

    def no_transport(self, runs, d_pos, d_vel):
        return None

    scenario, registry = paper_scenario(duration_s=args.duration, name="morgado2014")
    base = resolve_strategy("unaided", registry)
    iekf = {"id": "iekf", "backend": "numpy"}
    configs = [
        ("ekf", {"id": "ekf", "backend": "numpy"}, {}),
        ("iekf, the retraction alone (P kept)", iekf, {"_transport": no_transport}),
        ("iekf, the transport alone (additive correction)", iekf, {"reset_at": transport_only}),
        ("iekf, NEES of the paper error against P", iekf, {"nees_at": None}),
        ("iekf", iekf, {}),
    ]
    print(f"unaided, {args.runs} runs x {args.duration:g} s of the paper's scenario, seed 2014")
    for label, estimator, patch in configs:
        saved = {name: InvariantEKF.__dict__[name] for name in patch}
        for name, value in patch.items():
            setattr(InvariantEKF, name, value)
        try:
            strategy = strategy_from_mapping("x", {**base.to_dict(), "estimator": estimator}, registry)
            result = run_strategy(scenario, strategy, registry, tuple(range(args.runs)), master_seed=2014)
        finally:
            for name, value in saved.items():
                setattr(InvariantEKF, name, value)
        t, ok = result.time_s, ~result.diverged
        window = (t >= 30) & (t <= 50)
        anees = np.nanmean(result.arrays["nees"][ok][:, window].astype(float)) / result.nees_dof
        att = np.degrees(np.sqrt(np.nanmean(result.arrays["att_err"][ok][:, t >= 30].astype(float) ** 2)))
        print(f"  {label:<50} ANEES/dof 30–50 s {anees:6.3f}   attitude RMS {att:.4f} deg   diverged {(~ok).sum()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
