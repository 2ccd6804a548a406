"""The truth's IMU increments through the strapdown INS reproduce the truth; ``navbench scenario show`` draws it.

The paper-mission truth (200 s, RK4 at 100 Hz) is generated once for the module (~7-10 s) in a temporary cache.

Why the bounds hold (largest error norm over the shipped 200 s mission, measured: 5.9e-7 m, 1.2e-8 m/s, 2.2e-11 rad):

* the truth's ``dtheta_b``, ``dvel_b`` are ∫ω dt and ∫f dt integrated alongside the state by RK4, so they agree with
  the trajectory to RK4 accuracy (tests/test_truth.py: a 4x finer integration moves the position by 3e-8 m);
* the INS's two-sample coning/sculling/scrolling is exact for ω and f linear over each 20 ms cycle (ins.py); what is
  left is the curvature of ω and f inside a cycle (the weave, and the 10 ms zero-order-hold fin commands that put
  kinks in f): ~2e-15 rad per cycle, 2e-11 rad after 1e4 cycles — far above the rounding of R (~1e-14 after 1e4
  products), so the bound tests the algorithm, not the arithmetic. The velocity error then grows like g·δλ·t plus the
  sculling residual, the position error like its integral.

The bounds are ~8-10x the measured errors (margin for another libm/BLAS summation order), still ~5 orders of
magnitude below the 0.3 m USBL range noise. They are not loose: plain integration without coning/sculling/scrolling
misses them by orders of magnitude within 60 s, and a 1e-7 rad/s gyro bias (0.02 deg/h, 2e-5 of Table II's 5 deg/s)
misses the attitude bound 1e5-fold.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from navbench import cli
from navbench.estimation.so3 import log_so3
from navbench.plugins import load_registry
from navbench.protocols import NavState
from navbench.simulation.pipeline import get_truth
from navbench.simulation.scenario import load_scenario
from navbench_strapdown import StrapdownINS

PAPER = Path(__file__).resolve().parents[1] / "benchmarks" / "morgado2014.toml"

POS_BOUND_M = 5e-6  #: 8x the measured 5.9e-7 m
VEL_BOUND_MPS = 1e-7  #: 8x the measured 1.2e-8 m/s
ATT_BOUND_RAD = 2e-10  #: 9x the measured 2.2e-11 rad


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    path = tmp_path_factory.mktemp("navbench-cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("NAVBENCH_CACHE_DIR", str(path))
        yield path


@pytest.fixture(scope="module")
def registry():
    return load_registry()


@pytest.fixture(scope="module")
def scenario(registry):
    return load_scenario(PAPER, registry)[0]


@pytest.fixture(scope="module")
def truth(cache_dir, scenario, registry):
    return get_truth(scenario, registry)


def _initial_nav(truth, n_runs: int) -> NavState:
    """The truth's t = 0 state for ``n_runs`` identical runs, zero bias estimates."""
    def rep(x):
        return np.repeat(np.asarray(x)[None], n_runs, axis=0)
    return NavState(rep(truth.pos_e[0]), rep(truth.vel_e[0]), rep(truth.mat_eb[0]), np.zeros((n_runs, 3)),
                    np.zeros((n_runs, 3)))


def _free_inertial(ins: StrapdownINS, truth, dtheta_b, dvel_b, duration_s: float):
    """Propagate (no filter) over ``duration_s``; errors vs truth at every filter step: pos (N, S, 3) m, vel (N, S, 3)
    m/s, att δλ with R̃ = R̂ Rᵀ (N, S, 3) rad."""
    K = ins.steps_per_update
    n_steps = int(round(duration_s / ins.dt))
    nav = _initial_nav(truth, dtheta_b.shape[0])
    pos_err = np.empty((nav.n_runs, n_steps, 3))
    vel_err, att_err = np.empty_like(pos_err), np.empty_like(pos_err)
    for k in range(1, n_steps + 1):  # sequential by nature
        i0, i1 = (k - 1) * K, k * K
        nav, _ = ins.propagate(nav, dtheta_b[:, i0:i1], dvel_b[:, i0:i1])
        pos_err[:, k - 1] = nav.pos_e - truth.pos_e[i1]
        vel_err[:, k - 1] = nav.vel_e - truth.vel_e[i1]
        att_err[:, k - 1] = log_so3(nav.mat_eb @ truth.mat_eb[i1].T)
    return pos_err, vel_err, att_err


def _max_norm(err: np.ndarray) -> np.ndarray:
    """Largest error norm over time, per run (N,)."""
    return np.linalg.norm(err, axis=-1).max(axis=-1)


def truth_gravity(truth) -> float:
    """The gravity the truth was generated with (m/s²): from its provenance, or the library default when the truth
    came from the disk cache (arrays only)."""
    from navbench.units import GRAVITY_LISBON

    return float(truth.attrs.get("gravity_mps2", GRAVITY_LISBON))


def test_error_free_increments_reproduce_the_truth_over_the_full_mission(truth, scenario):
    sc = scenario.data["scenario"]
    ins = StrapdownINS(sc["imu_rate_hz"], sc["filter_rate_hz"], gravity_e=(0.0, 0.0, truth_gravity(truth)))
    # Run 0: the exact increments. Run 1: the same plus a 1e-7 rad/s gyro bias the INS does not know about (control:
    # the attitude bound must be able to fail).
    bias_rps = 1e-7  # about the body z axis, which stays within 8 deg of the vertical: |δλ(t)| ≈ b t
    dtheta = np.stack([truth.dtheta_b, truth.dtheta_b + np.outer(bias_rps * np.diff(truth.time_s), [0.0, 0.0, 1.0])])
    dvel = np.stack([truth.dvel_b, truth.dvel_b])
    pos_err, vel_err, att_err = _free_inertial(ins, truth, dtheta, dvel, sc["duration_s"])
    pos, vel, att = _max_norm(pos_err), _max_norm(vel_err), _max_norm(att_err)
    print(f"\nfree-inertial error over {sc['duration_s']:g} s: position {pos[0]:.2e} m, velocity {vel[0]:.2e} m/s, "
          f"attitude {att[0]:.2e} rad; with a {bias_rps:g} rad/s gyro bias: attitude {att[1]:.2e} rad")
    assert pos[0] < POS_BOUND_M
    assert vel[0] < VEL_BOUND_MPS
    assert att[0] < ATT_BOUND_RAD
    # The control: δλ grows like b·t = 2e-5 rad at 200 s, 1e5 x the bound.
    assert att[1] > 100 * ATT_BOUND_RAD
    assert att[1] == pytest.approx(bias_rps * sc["duration_s"], rel=0.02)  # 1 − cos 8° = 1 %


def test_plain_integration_misses_the_bounds(truth, scenario):
    # Without coning/sculling/scrolling the same 60 s already miss the bounds by orders of magnitude: the bounds
    # really test the multirate algorithm, not just "nothing blew up".
    sc = scenario.data["scenario"]
    ins = StrapdownINS(sc["imu_rate_hz"], sc["filter_rate_hz"], gravity_e=(0.0, 0.0, truth_gravity(truth)),
                       corrections=False)
    pos_err, vel_err, att_err = _free_inertial(ins, truth, truth.dtheta_b[None], truth.dvel_b[None], 60.0)
    assert _max_norm(pos_err)[0] > 10 * POS_BOUND_M
    assert _max_norm(vel_err)[0] > 10 * VEL_BOUND_MPS
    assert _max_norm(att_err)[0] > 10 * ATT_BOUND_RAD


def test_scenario_show_prints_the_mission_and_writes_the_figure(truth, cache_dir, tmp_path, capsys):
    figure = tmp_path / "figs" / "mission.png"
    code = cli.main(["scenario", "show", str(PAPER), "--plot", str(figure)])
    out, err = capsys.readouterr()
    assert (code, err) == (0, "")
    assert figure.is_file() and figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert figure.stat().st_size > 50_000  # a 16x10.5 in figure at 130 dpi with six panels, not an empty canvas
    assert not list(figure.parent.glob(".mission.*"))  # the atomic write left no temporary file
    assert f"wrote {figure}" in out

    lines = dict(line.split(":", 1) for line in out.splitlines() if ":" in line and not line.startswith("wrote"))
    # Independent counts: 1 Hz fixes at t = 1 … 200 s; the closed windows [90, 110] and [160, 180] hold 21 each.
    assert lines["usbl fixes"].strip() == "200, of which 42 fall in outages (158 used)"
    assert lines["outages"].strip() == "[90, 110], [160, 180] s (40 s in total)"
    assert lines["current"].strip() == "0.1 m/s from 110 deg (towards 290 deg), [125, 185] s"
    assert "surrogate" in lines["plant"]
    distance = np.linalg.norm(np.array([0.0, 200.0, 0.0]) - truth.pos_e, axis=1)
    assert lines["transponder"].strip().endswith(f"distance {distance.min():.1f} to {distance.max():.1f} m")
    depth = truth.pos_e[:, 2]
    assert lines["depth"].strip() == f"{depth.min():.2f} to {depth.max():.2f} m"
    # The Fig. 3 mission: ~2 m/s, starts at ~10 m and ends >= 30 m deeper after the dive, fins inside ±20°.
    speed = np.linalg.norm(truth.vel_e, axis=1)
    assert 1.8 < speed.min() and speed.max() < 2.2
    assert abs(depth[0] - 10.0) < 0.5 and depth[-1] - depth[0] > 25.0
    assert np.abs(truth.fctrl[:, :4]).max() < np.deg2rad(20.0) + 1e-12


def test_scenario_show_svg_names_the_surrogate_and_the_windows(truth, cache_dir, tmp_path, capsys):
    figure = tmp_path / "mission.svg"
    assert cli.main(["scenario", "show", str(PAPER), "--plot", str(figure)]) == 0
    capsys.readouterr()
    text = figure.read_text()  # SVG text is kept as text (svg.fonttype = none), so labels are searchable
    for label in ("surrogate", "USBL outage", "current", "transponder", "depth (m)", "fins (deg)",
                  "propeller (rpm)", "time (s)", "north (m)", "east (m)"):
        assert label in text, label
    assert oct(figure.stat().st_mode & 0o777) == oct(0o666 & ~_umask())


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
