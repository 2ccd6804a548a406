"""The loosely-coupled USBL source ``usbl_loose``: its fix, its covariance, the conformance kit, and filtered runs.

Independent truths: the truth trajectory (noise-free fixes), the sensor's own noise generator (Monte Carlo of R), the
kit's finite differences (H and the neglected attitude term), and the chi-square distribution of the NIS.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
from scipy.stats import chi2
from short_scenarios import PAPER_TOML

from navbench import testing
from navbench.config import load_toml
from navbench.errors import ConfigError
from navbench.estimation import so3
from navbench.plugins import load_registry
from navbench.rng import RunStreams
from navbench.simulation.pipeline import run_strategy
from navbench.simulation.scenario import resolve_scenario
from navbench.simulation.strategy import resolve_strategy
from navbench.study import metrics
from navbench_usbl import geometry
from navbench_usbl.loose import UsblLooseAiding
from navbench_usbl.sensor import UsblSensor

REGISTRY = load_registry()


class _Setup:
    """The part of RunSetup the source's constructor uses: the scenario's sensor model."""

    def __init__(self, usbl: UsblSensor):
        self.usbl = usbl

    def sensor(self, sensor_id, needed_by):
        return self.usbl


def _source(usbl: UsblSensor | None = None, **params) -> UsblLooseAiding:
    return UsblLooseAiding(_Setup(usbl or UsblSensor()), **params)


# ----------------------------------------------------------------------------------------------------------------
# The fix
# ----------------------------------------------------------------------------------------------------------------


def test_noise_free_fix_is_the_truth_position():
    """Noise-free ranges and bearing, rotated with the true attitude, give the IMU position to 1e-9 m, for any
    attitude and any transponder direction (behind, above, below, near field), and a wrapped azimuth changes nothing."""
    rng = np.random.default_rng(3)
    n = 400
    usbl = UsblSensor()
    mat_eb = so3.exp_so3(rng.uniform(-np.pi, np.pi, (n, 3)) / np.sqrt(3.0))  # attitudes all over SO(3)
    # Distances from 1 m (the array is 0.3 m across: the near field, where a mean of the ranges is cm off) to 1 km.
    offset = rng.normal(size=(n, 3))
    offset *= (10.0 ** rng.uniform(0.0, 3.0, n) / np.linalg.norm(offset, axis=1))[:, None]
    pos_e = usbl.transponder_e - offset
    ranges_m = geometry.ranges(usbl.transponder_e, pos_e, mat_eb, usbl.receivers_b)
    bearing_rad = geometry.bearing(usbl.transponder_e, pos_e, mat_eb, usbl.array_center_b)
    src = _source(usbl)
    pos_fix, cov, _ = src.fix(ranges_m, bearing_rad, mat_eb)
    np.testing.assert_allclose(pos_fix, pos_e, rtol=0, atol=1e-9)
    assert np.all(np.isfinite(cov))
    for shift in (2.0 * np.pi, -2.0 * np.pi):  # the sensor wraps the azimuth to [−π, π): either side is one fix
        shifted = bearing_rad + [0.0, shift]
        np.testing.assert_allclose(src.fix(ranges_m, shifted, mat_eb)[0], pos_fix, rtol=0, atol=1e-9)
    # The plain mean of the ranges is not the centroid's range: the fix would be off by up to cm in the near field.
    assert np.max(np.abs(ranges_m.mean(axis=1) - geometry.centroid_range(ranges_m, usbl.receivers_b))) > 1e-3


def test_azimuth_across_the_wrap_gives_a_small_residual():
    """Transponder straight behind (azimuth ±π): noisy azimuths on either side of the wrap give fixes 2·r·ε apart, not
    a bogus 2π jump."""
    usbl = UsblSensor(transponder_e_m=(-200.0, 0.0, 0.0))  # behind a vehicle heading north at the origin
    mat_eb = np.eye(3)[None].repeat(2, axis=0)
    pos_e = np.zeros((2, 3))
    ranges_m = geometry.ranges(usbl.transponder_e, pos_e, mat_eb, usbl.receivers_b)
    true_bearing = geometry.bearing(usbl.transponder_e, pos_e, mat_eb, usbl.array_center_b)
    assert abs(abs(true_bearing[0, 1]) - np.pi) < 1e-12
    eps = 1e-3
    bearing_rad = np.array([[0.0, np.pi - eps], [0.0, geometry.wrap_angle(np.pi + eps)]])  # −π + ε after the wrap
    pos_fix = _source(usbl).fix(ranges_m, bearing_rad, mat_eb)[0]
    # The two fixes are the points at ∓ε from the line of sight, r ≈ 200.3 m from the centroid: 2 r ε ≈ 0.4 m apart.
    assert np.linalg.norm(pos_fix[0] - pos_fix[1]) == pytest.approx(2 * 200.3 * np.sin(eps), rel=1e-3)


@pytest.mark.parametrize("noise_model", ["independent", "arrival_times"])
def test_covariance_matches_a_monte_carlo_of_the_sensor(noise_model):
    """R from first-order propagation vs 20 000 draws of the usbl sensor's own noise at one fix (t = 5 s, 200 m).

    The errors ``p_fix − p`` (true attitude) are whitened with ``R = L Lᵀ``: their covariance must be I. Sample
    (co)variances of n = 20 000 unit normals have 1σ √(2/n) = 0.010 (diagonal) and √(1/n) = 0.007 (off-diagonal); the
    bound is 5σ. What it catches: σ_r = 0.3 m instead of 0.15 m for the mean of 4 independent ranges puts 1/4 on the
    radial diagonal, and ignoring the common-mode range error of 'arrival_times' (σ_r ≈ 0.30 m there, not 0.15 m)
    puts ≈ 4 there; a missing cos(el) or an azimuth/elevation swap moves the lateral entries by O(1).
    """
    kit = testing.make_context(n_runs=2, seed=0, duration_s=10.0)
    usbl = UsblSensor(**{**kit.scenario.data["sensors"]["usbl"], "noise_model": noise_model})
    n = 20_000
    data = usbl.measure(kit.truth, RunStreams(11, tuple(range(n)), "usbl-loose-mc"))
    s = int(np.flatnonzero(np.isclose(data.time_s, 5.0))[0])
    i = int(np.flatnonzero(np.isclose(kit.truth.time_s, 5.0))[0])
    mat_eb = np.broadcast_to(kit.truth.mat_eb[i], (n, 3, 3))
    pos_fix, cov, _ = _source(usbl).fix(data.values["range_m"][:, s], data.values["bearing_rad"][:, s], mat_eb)
    err = pos_fix - kit.truth.pos_e[i]
    # R varies with the measured values by ~σ/r relative (< 1e-2): the whitening uses each draw's own R.
    white = np.linalg.solve(np.linalg.cholesky(cov), err[..., None])[..., 0]
    sample = np.cov(white.T)
    assert np.all(np.abs(np.diag(sample) - 1.0) <= 5 * np.sqrt(2.0 / n)), np.round(sample, 4)
    off = sample[~np.eye(3, dtype=bool)]
    assert np.all(np.abs(off) <= 5 * np.sqrt(1.0 / n)), np.round(sample, 4)
    # The mean: the angle noise shortens the converted vector by ≈ r·σ² = 200 m × (7 mrad)² ≈ 0.01 m (second order,
    # not in the first-order model); against the 0.15 m radial 1σ that is ≈ 0.07 in whitened units.
    assert np.all(np.abs(white.mean(axis=0)) < 0.1)


# ----------------------------------------------------------------------------------------------------------------
# Conformance and the neglected attitude term
# ----------------------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def kit():
    return testing.make_context(n_runs=4, seed=0, duration_s=10.0)


def test_attitude_jacobian_variant_passes_every_check(kit):
    """With ``attitude_jacobian = true`` H is the full derivative: every check, the att block included, passes."""
    testing.check_aiding_source(UsblLooseAiding, params={"attitude_jacobian": True}, registry=kit.registry)


def test_classical_neglect_is_declared_and_real(kit):
    """The classical fix depends on the attitude by ``[(s − p_fix)×]`` (≈ 200 m per rad, the kit's finite
    differences), H omits it, and the source says so: without the declaration the kit rejects the att block."""
    pr = testing.probe(UsblLooseAiding, kit, {}, 1.0)
    assert set(pr.result.H) == {"pos"} and pr.before.neglected_blocks == ("att",)
    J = pr.jacobian("att", 1e-5)
    expected = so3.skew(pr.before.transponder_e - (pr.result.z + kit.nav_at(pr.k).pos_e))
    # Central differences of a rotation with a 1e-5 rad step: relative error ~1e-10; 1e-6 leaves margin.
    np.testing.assert_allclose(J, expected, rtol=1e-6, atol=1e-6)
    assert np.min(np.linalg.norm(expected, axis=(1, 2))) > 100.0  # the 200 m lever: not a small omission

    class Undeclared(UsblLooseAiding):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self.neglected_blocks = ()

    with pytest.raises(AssertionError, match=r"check_jacobian: .*block 'att'"):
        testing.check_jacobian(Undeclared, kit, {})

    class DeclaredButPresent(UsblLooseAiding):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, attitude_jacobian=True, **kwargs)
            self.neglected_blocks = ("att",)

    with pytest.raises(AssertionError, match=r"neglected_blocks but its H has that block"):
        testing.check_jacobian(DeclaredButPresent, kit, {})


@pytest.mark.parametrize(("params", "key"), [
    ({"attitude_jacobian": "yes"}, "aiding.usbl_loose.attitude_jacobian = 'yes'"),
    ({"gate_probability": 1.5}, "aiding.usbl_loose.gate_probability = 1.5"),
    ({"gate_probability": True}, "aiding.usbl_loose.gate_probability = True"),
])
def test_bad_parameters_raise_one_config_error(params, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        _source(**params)


def test_gate_is_the_chi_square_quantile_of_three_rows():
    assert _source().gate == np.inf
    assert _source(gate_probability=0.99).gate == pytest.approx(chi2.ppf(0.99, 3), rel=1e-12)


def test_lc_strategies_are_the_tight_ones_with_the_fix_swapped():
    """``unaided-lc`` / ``vd-l1-lc`` are ``unaided`` / ``vd-l1`` with usbl_tight replaced by usbl_loose (same VD
    parameters); the ``-att`` variants add the attitude Jacobian."""
    for lc, tight, extra in (("unaided-lc", "unaided", {}), ("vd-l1-lc", "vd-l1", {}),
                             ("unaided-lc-att", "unaided", {"attitude_jacobian": True}),
                             ("vd-l1-lc-att", "vd-l1", {"attitude_jacobian": True})):
        lc_aiding = REGISTRY.get("strategy", lc).obj["aiding"]
        tight_aiding = REGISTRY.get("strategy", tight).obj["aiding"]
        swapped = [{"id": "usbl_loose", **extra} if a["id"] == "usbl_tight" else a for a in tight_aiding]
        assert lc_aiding == swapped, lc


# ----------------------------------------------------------------------------------------------------------------
# Filtered runs
# ----------------------------------------------------------------------------------------------------------------

DURATION_S = 40.0
N_RUNS = 20
SETTLED_S = 10.0  # the first fixes meet a-priori attitude errors of degrees (5 deg/s gyro bias): the EKF transient


@pytest.fixture(scope="module")
def filtered():
    """unaided (tight), unaided-lc (classical) and unaided-lc-att on the paper scenario cut to 40 s (no outage, no
    current), with the reduced initial errors of docs/results-morgado2014.md (1 m, 0.1 m/s, 0.1 deg) so that the
    first-order EKF's own transient does not mask the measurement model; identical draws for the three."""
    raw = copy.deepcopy(load_toml(PAPER_TOML))
    raw.pop("matrix", None)
    raw["scenario"].update(duration_s=DURATION_S, name="usbl-loose-test")
    raw["truth"]["current"] = {"speed_mps": 0.0}
    raw["sensors"]["usbl"]["outages_s"] = []
    raw["initial_error"] = {"pos_sd_m": 1.0, "vel_sd_mps": 0.1, "att_sd_deg": 0.1}
    scenario = resolve_scenario(raw, REGISTRY)
    out = {}
    for sid in ("unaided", "unaided-lc", "unaided-lc-att"):
        res = run_strategy(scenario, resolve_strategy(sid, REGISTRY), REGISTRY, tuple(range(N_RUNS)), master_seed=7)
        settled = res.time_s >= SETTLED_S
        pos_rms = float(np.sqrt(np.mean(np.sum(res.arrays["pos_err"][:, settled] ** 2, axis=-1))))
        source = "usbl_loose" if "usbl_loose" in res.nis else "usbl_tight"
        out[sid] = (res, settled, pos_rms, res.nis[source], res.nis_dof[source])
    return out


def test_attitude_jacobian_nis_is_chi_square_3(filtered):
    """NIS of usbl_loose (attitude_jacobian = true) over 20 runs × 30 fixes after the transient.

    Pooled mean: for a consistent filter the innovations are white, so the 600 NIS sum to a chi-square with 1800 dof;
    its two-sided 99.9 % band for the mean is ≈ [0.89, 1.12] × 3 (measured: 1.07 × 3; the remaining excess is the
    first fixes' linearisation, still decaying). Over time: the run-averaged NIS (20 runs, chi-square(60)/20) must be
    inside its 95 % band at ≥ 85 % of the fixes (expected 95 %; a binomial over 30 fixes has 1σ 4 %: 85 % is 2.5σ).
    """
    res, settled, _, nis, dof = filtered["unaided-lc-att"]
    used = (dof > 0) & settled[None]
    assert used.sum() == N_RUNS * (DURATION_S - SETTLED_S + 1)
    total_dof = int(dof[used].sum())
    lo, hi = chi2.ppf([0.0005, 0.9995], total_dof) / used.sum()
    assert lo <= nis[used].mean() <= hi, (nis[used].mean(), lo, hi)
    avg, band_lo, band_hi = metrics.run_average_nis(nis[:, settled], dof[:, settled])
    assert metrics.fraction_within_band(avg, band_lo, band_hi) >= 0.85


def test_classical_lc_is_inconsistent_and_worse_than_tight(filtered):
    """The classical fix (H = −I, attitude taken as known) with the paper's 5 deg/s gyro bias: before the first fix
    the attitude about the axis the magnetometer cannot see drifts by degrees, and 200 m × 0.05 rad ≈ 10 m of fix error
    that R (1.4 m lateral) does not admit is fed to the filter as position. Its NIS is orders of magnitude above
    chi-square(3) and its position error far above the tight filter's (measured: NIS ≈ 1e5 × 3, RMS hundreds of m
    against 2.4 m). Thresholds (NIS > 10 × 3, RMS > 3 × tight) are far from both outcomes."""
    _, settled, pos_rms_lc, nis, dof = filtered["unaided-lc"]
    used = (dof > 0) & settled[None]
    assert nis[used].mean() > 10 * 3
    assert pos_rms_lc > 3 * filtered["unaided"][2]


def test_lc_with_attitude_jacobian_beats_tight_in_position(filtered):
    """With the attitude term modelled, range + bearing carries the same kind of information as ranges + RDOAs (one
    range, two body-frame angles) but more of it: 0.4 deg of bearing is 1.4 m lateral at 200 m, while the six 6 mm
    RDOAs over 0.3 m baselines give 2.8–3.0 m (their Fisher information, i.e. 0.81–0.86 deg). So the loose position
    RMS must be below the tight one (measured 1.9 m vs 2.4 m over t ≥ 10 s); the tight coupling's advantage here is
    the attitude term, not the data."""
    assert filtered["unaided-lc-att"][2] < filtered["unaided"][2]
