"""navbench.aiding.SampledAidingSource: the sample lookup, validity, masking and gate every sampled source shares."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from navbench.aiding import SampledAidingSource, chi_square_gate
from navbench.errors import ConfigError
from navbench.plugins import load_registry
from navbench.protocols import (
    BASE_ERROR_BLOCKS,
    AidingSource,
    ErrorLayout,
    ImuStep,
    NavState,
    RunSetup,
    SensorData,
    StepContext,
)
from navbench_magnetometer import MagnetometerAiding
from navbench_usbl import UsblLooseAiding, UsblTightAiding

N = 4
H_TOY = np.array([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0]])


class ToyAiding(SampledAidingSource):
    """Two rows ``z = y − 3 p̂_xy`` on the sensor ``toy``'s sample ``y`` (N, 2)."""

    def __init__(self, gate_probability=None, cross_cov=False, name="toy"):
        super().__init__("toy", name, n_rows=2, gate_probability=gate_probability)
        self.cross_cov = cross_cov

    def measurement(self, ctx, values):
        z = values["y"] - 3.0 * ctx.nav.pos_e[:, :2]
        if self.cross_cov:
            return z, {"pos": H_TOY}, np.diag([4.0, 9.0]), {"vel": np.full((3, 2), 0.5)}
        return z, {"pos": H_TOY}, np.diag([4.0, 9.0])


def toy_data(valid=None, y=None) -> SensorData:
    """Samples at t = 0.0, 0.1, 0.2 s of N runs; all valid unless ``valid`` (N, 3) says otherwise."""
    rng = np.random.default_rng(1)
    y = rng.standard_normal((N, 3, 2)) if y is None else y
    return SensorData(time_s=np.array([0.0, 0.1, 0.2]), values={"y": y},
                      valid=np.ones((N, 3), bool) if valid is None else valid)


def toy_ctx(data: SensorData, time_s: float = 0.1) -> StepContext:
    rng = np.random.default_rng(2)
    nav = NavState(pos_e=rng.standard_normal((N, 3)), vel_e=np.zeros((N, 3)), mat_eb=np.broadcast_to(np.eye(3),
                   (N, 3, 3)).copy(), bias_acc_b=np.zeros((N, 3)), bias_gyro_b=np.zeros((N, 3)))
    imu = ImuStep(np.zeros((N, 1, 3)), np.zeros((N, 1, 3)), np.zeros((N, 3)), np.zeros((N, 3)), 0.02)
    return StepContext(k=5, time_s=time_s, nav=nav, imu=imu, sensors={"toy": data},
                       layout=ErrorLayout(BASE_ERROR_BLOCKS))


def test_the_base_class_satisfies_the_protocol():
    src = ToyAiding()
    assert isinstance(src, AidingSource)
    assert (src.name, src.sensor_id, src.n_rows, src.extra_states, src.gate) == ("toy", "toy", 2, (), np.inf)
    assert src.diagnostics(None, 0) == {}


def test_none_when_the_sensor_has_no_sample_at_this_time():
    assert ToyAiding().residual(toy_ctx(toy_data(), time_s=0.05)) is None
    assert ToyAiding().residual(toy_ctx(toy_data(), time_s=0.3)) is None
    assert ToyAiding().residual(toy_ctx(toy_data(), time_s=0.1 + 1e-9)) is not None  # sample_at's tolerance


def test_none_when_no_run_is_valid():
    valid = np.ones((N, 3), bool)
    valid[:, 1] = False
    assert ToyAiding().residual(toy_ctx(toy_data(valid))) is None
    y = toy_data().values["y"].copy()
    y[:, 1] = np.nan  # flagged valid but every value NaN: no usable run either
    assert ToyAiding().residual(toy_ctx(toy_data(y=y))) is None


def test_a_source_may_keep_a_result_with_no_valid_run():
    class Always(ToyAiding):
        none_when_all_invalid = False

    valid = np.ones((N, 3), bool)
    valid[:, 1] = False
    y = toy_data().values["y"].copy()
    y[:, 1] = np.nan
    res = Always().residual(toy_ctx(toy_data(valid, y)))
    assert not res.valid.any() and np.all(res.z == 0.0) and np.all(res.H["pos"] == 0.0)
    assert np.array_equal(res.R, np.broadcast_to(np.eye(2), (N, 2, 2)))
    assert Always().residual(toy_ctx(toy_data(valid, y), time_s=0.05)) is None  # still None without a sample


def test_all_valid_runs_get_the_measurement_exactly():
    data = toy_data()
    ctx = toy_ctx(data)
    res = ToyAiding().residual(ctx)
    z = data.values["y"][:, 1] - 3.0 * ctx.nav.pos_e[:, :2]
    assert np.array_equal(res.z, z) and res.valid.all()
    assert res.H["pos"].shape == (N, 2, 3) and np.array_equal(res.H["pos"], np.broadcast_to(H_TOY, (N, 2, 3)))
    assert np.array_equal(res.R, np.broadcast_to(np.diag([4.0, 9.0]), (N, 2, 2)))
    assert res.cross_cov == {} and res.gate == np.inf


def test_invalid_runs_are_masked_and_finite():
    valid = np.ones((N, 3), bool)
    valid[0, 1] = False  # an outage of run 0
    y = toy_data().values["y"].copy()
    y[0, 1] = np.nan  # the sensor's NaN in the outage
    y[2, 1, 0] = np.nan  # a NaN sample flagged valid: run 2 must become invalid too
    data = toy_data(valid, y)
    ctx = toy_ctx(data)
    res = ToyAiding(cross_cov=True).residual(ctx)
    assert res.valid.tolist() == [False, True, False, True]
    assert np.all(np.isfinite(res.z)) and np.all(res.z[[0, 2]] == 0.0)
    for arr in (*res.H.values(), res.R, *res.cross_cov.values()):
        assert np.all(np.isfinite(arr))
    assert np.all(res.H["pos"][[0, 2]] == 0.0) and np.array_equal(res.R[0], np.eye(2))
    assert res.cross_cov["vel"].shape == (N, 3, 2) and np.all(res.cross_cov["vel"][[0, 2]] == 0.0)
    # Valid runs: bitwise what the measurement gave; the sensor's own mask is not touched.
    z = y[:, 1] - 3.0 * ctx.nav.pos_e[:, :2]
    assert np.array_equal(res.z[[1, 3]], z[[1, 3]])
    assert np.array_equal(res.H["pos"][[1, 3]], np.broadcast_to(H_TOY, (2, 2, 3)))
    assert np.array_equal(res.R[[1, 3]], np.broadcast_to(np.diag([4.0, 9.0]), (2, 2, 2)))
    assert np.all(res.cross_cov["vel"][[1, 3]] == 0.5)
    assert data.valid[2, 1] and not data.valid[0, 1]


@pytest.mark.filterwarnings("ignore:overflow encountered in reduce:RuntimeWarning")  # numpy's, on the overflowing sum
@pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "sum"])
def test_finite_entries_whose_sum_overflows_stay_valid(compiled, monkeypatch):
    """All-finite residuals and blocks are told by one call (``_all_finite``: compiled, or by one sum without
    numba); entries near the float64 maximum make a sum overflow to inf while every entry is finite: those runs must
    stay valid (the per-run test decides), and an inf entry next to them must still make its own run invalid."""
    from navbench import aiding

    if compiled:
        pytest.importorskip("numba")
        aiding._all_finite(np.zeros(1))  # (the kernel loaded)
    else:
        monkeypatch.setattr(aiding, "_ALL_FINITE", [None])
    big = np.finfo(float).max / 2

    class Huge(ToyAiding):
        def measurement(self, ctx, values):
            z = np.full((N, 2), big)  # the sum over all runs overflows
            z[3, 0] = np.inf  # run 3 alone is not finite
            H = np.broadcast_to(np.full((2, 3), big), (N, 2, 3)).copy()  # a batched block whose sum overflows too
            return z, {"pos": H}, np.diag([4.0, 9.0])

    res = Huge().residual(toy_ctx(toy_data()))
    assert not np.isfinite(np.full((N, 2), big).sum())  # (the case this test is about)
    assert res.valid.tolist() == [True, True, True, False]
    assert np.all(res.z[:3] == big) and res.z[3, 0] == 0.0


def test_a_non_finite_jacobian_or_covariance_makes_the_run_invalid():
    class NanModel(ToyAiding):
        def measurement(self, ctx, values):
            z, H, R = super().measurement(ctx, values)
            H = {"pos": np.broadcast_to(H_TOY, (N, 2, 3)).copy()}
            H["pos"][1, 0, 0] = np.inf
            R = np.broadcast_to(R, (N, 2, 2)).copy()
            R[3, 1, 1] = np.nan
            return z, H, R

    res = NanModel().residual(toy_ctx(toy_data()))
    assert res.valid.tolist() == [True, False, True, False]
    assert np.all(np.isfinite(res.H["pos"])) and np.all(np.isfinite(res.R))


def test_a_wrong_number_of_rows_is_a_bug_not_a_silent_gate():
    class ThreeRows(ToyAiding):
        def measurement(self, ctx, values):
            z, H, R = super().measurement(ctx, values)
            return np.hstack([z, z[:, :1]]), {"pos": np.vstack([H_TOY, H_TOY[:1]])}, np.eye(3)

    with pytest.raises(ValueError, match="3 residual rows; the source declared n_rows = 2"):
        ThreeRows().residual(toy_ctx(toy_data()))


@pytest.mark.parametrize("p", [0.5, 0.9, 0.99, 0.999])
def test_the_gate_is_the_chi_square_quantile(p):
    src = ToyAiding(gate_probability=p)
    assert src.gate == chi2.ppf(p, 2)
    assert src.residual(toy_ctx(toy_data())).gate == chi2.ppf(p, 2)
    for m in (1, 3, 10):
        assert chi_square_gate("k", p, m) == chi2.ppf(p, m)


def test_no_gate_probability_means_no_gate():
    assert ToyAiding().gate == np.inf
    assert ToyAiding(gate_probability=None).residual(toy_ctx(toy_data())).gate == np.inf


@pytest.mark.parametrize("value", [0, 1, -1, "x", True, False, 0.0, 1.0, 1.5, float("nan"), [0.9]])
def test_a_bad_gate_probability_is_one_config_error_naming_the_key(value):
    with pytest.raises(ConfigError) as info:
        ToyAiding(gate_probability=value)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"aiding.toy.gate_probability = {value!r}: ")
    assert "between 0 and 1" in message


def test_the_key_follows_the_name_or_the_given_prefix():
    with pytest.raises(ConfigError, match=r"^aiding\.toy2\.gate_probability = 2"):
        ToyAiding(gate_probability=2, name="toy2")

    class Keyed(ToyAiding):
        def __init__(self, gate_probability):
            SampledAidingSource.__init__(self, "toy", "toy", n_rows=2, gate_probability=gate_probability,
                                         key="strategies.x.aiding[0]")

    with pytest.raises(ConfigError, match=r"^strategies\.x\.aiding\[0\]\.gate_probability = 'x'"):
        Keyed("x")


def test_n_rows_must_be_a_positive_int():
    for bad in (0, -1, 2.0, True):
        with pytest.raises(ValueError, match="n_rows"):
            SampledAidingSource.__init__(ToyAiding.__new__(ToyAiding), "toy", "toy", n_rows=bad)


def test_measurement_is_required():
    class NoModel(SampledAidingSource):
        pass

    with pytest.raises(TypeError, match="measurement"):
        NoModel("toy", "toy", n_rows=1)


# -- the first-party sources on the base class ------------------------------------------------------------------------


def _setup() -> RunSetup:
    scenario = {"scenario": {"filter_rate_hz": 50.0}, "sensors": {"usbl": {}, "magnetometer": {}}}
    return RunSetup(n_runs=2, streams=None, scenario=scenario, registry=load_registry())


@pytest.mark.parametrize(("factory", "rows"), [(UsblTightAiding, 10), (UsblLooseAiding, 3), (MagnetometerAiding, 3)])
def test_first_party_sources_are_sampled_sources(factory, rows):
    src = factory(setup=_setup())
    assert isinstance(src, SampledAidingSource) and src.n_rows == rows and src.gate == np.inf


@pytest.mark.parametrize(("factory", "params", "rows"), [
    (UsblTightAiding, {}, 10), (UsblTightAiding, {"measurements": "ranges"}, 4), (UsblLooseAiding, {}, 3)])
def test_usbl_gates_use_their_fused_rows(factory, params, rows):
    assert factory(setup=_setup(), gate_probability=0.99, **params).gate == chi2.ppf(0.99, rows)


@pytest.mark.parametrize("factory", [UsblTightAiding, UsblLooseAiding])
@pytest.mark.parametrize("value", [0, 0.0, 1, -1, "x", True])
def test_usbl_sources_reject_a_bad_gate_probability_naming_their_key(factory, value):
    key = {UsblTightAiding: "usbl_tight", UsblLooseAiding: "usbl_loose"}[factory]
    with pytest.raises(ConfigError, match=rf"^aiding\.{key}\.gate_probability = "):
        factory(setup=_setup(), gate_probability=value)


def test_the_guide_documents_the_base_class():
    from test_authoring_docs import code_lines, render  # the guide's canonical signature rendering

    lines = code_lines()
    for method in (SampledAidingSource.__init__, SampledAidingSource.measurement):
        assert render(method) in lines, f"docs/authoring.md: add `{render(method)}` to a code block (§5)"


class ConstantToy(ToyAiding):
    """``ToyAiding`` whose ``H`` and ``R`` are read-only constants (checked and broadcast once) or, with
    ``writable``, the same arrays left writable (checked at every step). It keeps a result with no valid run (so
    the masking can be seen)."""

    none_when_all_invalid = False

    def __init__(self, writable=False):
        super().__init__()
        self.H, self.R = H_TOY.copy(), np.diag([4.0, 9.0])
        if not writable:
            self.H.setflags(write=False)
            self.R.setflags(write=False)

    def measurement(self, ctx, values):
        return values["y"] - 3.0 * ctx.nav.pos_e[:, :2], {"pos": self.H}, self.R


def test_a_read_only_constant_is_checked_once_and_the_result_is_the_same():
    data, plain = toy_data(), ToyAiding()
    src = ConstantToy()
    for _ in range(2):  # the second step reads the cached broadcast
        res, ref = src.residual(toy_ctx(data)), plain.residual(toy_ctx(data))
        for got, want in ((res.z, ref.z), (res.H["pos"], ref.H["pos"]), (res.R, ref.R), (res.valid, ref.valid)):
            assert got.shape == want.shape and np.array_equal(got, want)
    cached = src.__dict__["_constants"]
    assert {id(src.H), id(src.R)} <= cached.keys()
    assert src.residual(toy_ctx(data)).H["pos"] is cached[id(src.H)][1]  # the same view, not rebuilt
    # A different batch size is broadcast anew.
    short = SensorData(time_s=data.time_s, values={"y": data.values["y"][:2]}, valid=data.valid[:2])
    ctx = toy_ctx(short)
    ctx.nav = ctx.nav.take(np.arange(2))
    assert src.residual(ctx).H["pos"].shape == (2, 2, 3)


def test_new_constants_at_every_step_do_not_grow_the_cache():
    class FreshConstants(ToyAiding):
        def measurement(self, ctx, values):
            R = np.diag([4.0, 9.0])
            R.setflags(write=False)
            return values["y"] - 3.0 * ctx.nav.pos_e[:, :2], {"pos": H_TOY}, R

    src, data = FreshConstants(), toy_data()
    for _ in range(100):
        assert src.residual(toy_ctx(data)).valid.all()
    assert len(src.__dict__["_constants"]) <= 32


def test_a_writable_matrix_is_checked_at_every_step():
    """Only read-only arrays that own their memory are cached: a writable one (or a view) that turns NaN between
    steps makes every run invalid at the step it does."""
    data = toy_data()
    src = ConstantToy(writable=True)
    assert src.residual(toy_ctx(data)).valid.all()
    src.R[1, 1] = np.nan
    res = src.residual(toy_ctx(data))
    assert not res.valid.any() and np.all(np.isfinite(res.R))
    view_src = ConstantToy()
    base = np.diag([4.0, 9.0])
    view_src.R = base[:]  # a view: its base may change, so it is not a constant
    view_src.R.setflags(write=False)
    assert view_src.residual(toy_ctx(data)).valid.all()
    base[0, 0] = np.inf
    assert not view_src.residual(toy_ctx(data)).valid.any()


def test_a_non_finite_constant_invalidates_every_run():
    src = ConstantToy(writable=True)
    src.H[0, 0] = np.nan
    src.H.setflags(write=False)
    res = src.residual(toy_ctx(toy_data()))
    assert not res.valid.any() and np.all(res.z == 0.0) and np.all(res.H["pos"] == 0.0)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_sample_at_is_searchsorted_within_the_tolerance(dtype):
    """``SensorData.sample_at`` (a bisect on a float64 ``time_s``) against the definition by ``np.searchsorted``, at
    the samples, next to them (inside and outside the tolerance) and between them, for an irregular series; and a
    new ``time_s`` array is searched, not the old one's cached copy."""
    rng = np.random.default_rng(4)
    times = np.cumsum(rng.uniform(0.01, 0.3, 200)).astype(dtype)
    data = SensorData(time_s=times, values={}, valid=np.ones((1, len(times)), bool))
    queries = np.concatenate([times, times + 5e-7, times - 5e-7, times + 2e-6, times - 2e-6,
                              rng.uniform(-1.0, float(times[-1]) + 1.0, 500)]).astype(float).tolist()

    def by_searchsorted(t, tol=1e-6):
        i = int(np.searchsorted(times, t - tol))
        return i if i < len(times) and abs(times[i] - t) <= tol else None

    got = [data.sample_at(t) for t in queries]
    assert got == [by_searchsorted(t) for t in queries]
    assert sum(g is not None for g in got) >= 3 * len(times)  # the samples and the within-tolerance neighbours
    data.time_s = times + dtype(100.0)
    assert data.sample_at(float(times[0])) is None and data.sample_at(float(data.time_s[0])) == 0


@pytest.mark.parametrize("shape", [(1, 3), (7, 2), (5, 4, 3), (40,)])
def test_all_finite_matches_numpy_on_every_layout(shape):
    """The compiled test against ``np.isfinite(a).all()``: clean arrays, a NaN / inf / −inf at random places,
    strided and transposed views, float32 and int arrays (the sum path), each with the same answer."""
    from navbench.aiding import _all_finite

    pytest.importorskip("numba")
    rng = np.random.default_rng(len(shape))
    for trial in range(12):
        a = rng.standard_normal(shape) * 1e3
        if trial % 4:
            a.flat[rng.integers(a.size)] = (np.nan, np.inf, -np.inf)[trial % 3]
        for view in (a, a[::2], a.T, a.astype(np.float32), np.ascontiguousarray(a.T)):
            assert _all_finite(view) is bool(np.isfinite(view).all()), (trial, view.dtype, view.strides)
    assert _all_finite(np.arange(6).reshape(2, 3)) is True
