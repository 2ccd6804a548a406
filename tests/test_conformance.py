"""The conformance kit over every registered aiding source, and deliberately broken sources it must reject."""

from __future__ import annotations

import numpy as np
import pytest

from navbench import hookimpl, testing
from navbench.errors import MissingSensorError
from navbench.estimation import so3
from navbench.plugins import load_registry
from navbench.protocols import AidingResult, ErrorModel
from navbench_magnetometer.aiding import MagnetometerAiding


@pytest.fixture(scope="module")
def kit():
    return testing.make_context(n_runs=4, seed=0, duration_s=10.0)


def _strategy_params(registry, source_id: str) -> dict:
    """The parameters the first registered strategy composes ``source_id`` with ({} if none uses it)."""
    for sid in registry.ids("strategy"):
        for entry in registry.get("strategy", sid).obj.get("aiding", []):
            if entry.get("id") == source_id:
                return {k: v for k, v in entry.items() if k != "id"}
    return {}


REGISTRY = load_registry()


@pytest.mark.parametrize("check", testing.all_checks(), ids=lambda c: c.__name__)
@pytest.mark.parametrize("source_id", REGISTRY.ids("aiding"))
def test_registered_source_conforms(kit, source_id, check):
    """Every registered source, third-party ones included, on the paper scenario. A third-party source that needs a
    sensor the paper scenario lacks (e.g. examples/navbench-depth's gauge, once installed) is skipped with the reason:
    it runs the kit in its own tests on its own scenario (docs/authoring.md). navbench's own sources never skip."""
    component = REGISTRY.get("aiding", source_id)
    try:
        check(component.obj, kit, _strategy_params(REGISTRY, source_id))
    except MissingSensorError as exc:
        if component.distribution == "navbench":
            raise
        pytest.skip(f"{source_id} ({component.distribution}) needs what the paper scenario lacks: {exc}")


def test_vehicle_dynamics_builds_with_its_defaults(kit):
    """The default level is the int level 1 (a float would be read as a relative 1σ)."""
    REGISTRY.get("aiding", "vehicle_dynamics").obj(setup=kit.setup())


# ----------------------------------------------------------------------------------------------------------------
# Fakes: a correct stateful third-party source, and broken ones.
# ----------------------------------------------------------------------------------------------------------------


class HardIronMagnetometer(MagnetometerAiding):
    """Magnetometer with an estimated hard-iron bias ``mag_bias`` (b frame, nT): ``z = R̂(m_b − b̂) − m_e``, so
    ``H_mag_bias = −R̂`` (the sensor has no bias: the truth is 0)."""

    extra_states = (("mag_bias", 3),)

    def __init__(self, setup, **kw):
        super().__init__(setup, **kw)
        self.bias_nt = np.zeros((setup.n_runs, 3))

    def initial_covariance(self, nav):
        return {("mag_bias", "mag_bias"): np.broadcast_to(100.0 * np.eye(3), (nav.n_runs, 3, 3)).copy()}

    def propagate(self, ctx):
        return ErrorModel(F={}, G={("mag_bias", "mag_bias_walk"): np.eye(3)}, psd={"mag_bias_walk": np.full(3, 1e-2)})

    def residual(self, ctx):
        res = super().residual(ctx)
        if res is None:
            return None
        z = res.z - np.einsum("nij,nj->ni", ctx.nav.mat_eb, self.bias_nt)
        return AidingResult(z=np.where(res.valid[:, None], z, 0.0), H={**res.H, "mag_bias": -ctx.nav.mat_eb.copy()},
                            R=res.R, valid=res.valid)

    def correct(self, dx, ctx):
        self.bias_nt = self.bias_nt - dx["mag_bias"]

    def error_against_truth(self, truth, index):
        return {"mag_bias": self.bias_nt.copy()}


class _ThirdPartyPlugin:
    @hookimpl
    def navbench_register(self, registry):
        registry.add("aiding", "hard_iron_magnetometer", HardIronMagnetometer)


def test_third_party_stateful_source_passes_through_the_registry(kit):
    registry = load_registry(extra_plugins=[_ThirdPartyPlugin()])
    factory = registry.get("aiding", "hard_iron_magnetometer").obj
    testing.check_aiding_source(factory, n_runs=4, seed=0, registry=registry)  # raises if any check fails


class WrongSignH(MagnetometerAiding):
    def residual(self, ctx):
        res = super().residual(ctx)
        res.H = {"att": -res.H["att"]}  # +[m_e×]: the sign error a z = predicted − measured author would make
        return res


class UnbatchedR(MagnetometerAiding):
    def residual(self, ctx):
        res = super().residual(ctx)
        res.R = self.R  # (m, m) instead of (N, m, m)
        return res


class NanLeak(MagnetometerAiding):
    def residual(self, ctx):
        data = ctx.sensors[self.sensor_id]
        s = data.sample_at(ctx.time_s)
        res = super().residual(ctx)
        z = np.einsum("nij,nj->ni", ctx.nav.mat_eb, data.values["mag_b"][:, s] * 1e9) - self.field_e_nt
        res.z, res.valid = z, data.valid[:, s].copy()  # NaN readings passed on as valid
        return res


class BatchDependent(MagnetometerAiding):
    def residual(self, ctx):
        res = super().residual(ctx)
        res.z = res.z - res.z.mean(axis=0)  # "common-mode removal" across runs couples them
        return res


class UndeclaredExtra(MagnetometerAiding):
    def residual(self, ctx):
        res = super().residual(ctx)
        res.H = {**res.H, "mag_bias": np.zeros((res.z.shape[0], 3, 3))}  # block never declared in extra_states
        return res


class WrongCorrectSign(HardIronMagnetometer):
    def correct(self, dx, ctx):
        self.bias_nt = self.bias_nt + dx["mag_bias"]


class WrongExtraJacobian(HardIronMagnetometer):
    def residual(self, ctx):
        res = super().residual(ctx)
        res.H["mag_bias"] = so3.skew(np.ones(3)) @ res.H["mag_bias"]  # wrong extra-block column space
        return res


class DropoutMagnetometer(MagnetometerAiding):
    """A correct source whose validity differs per run: each sample is lost with probability ½, drawn from the run's
    own stream (as a DVL's random bottom-lock dropouts would be), so it is batch-independent."""

    def __init__(self, setup, **kw):
        super().__init__(setup, **kw)
        self.kept = setup.streams.normal("mag_dropout", (4096,)) > 0.0  # (N, samples), per run

    def residual(self, ctx):
        res = super().residual(ctx)
        if res is None:
            return None
        s = ctx.sensors[self.sensor_id].sample_at(ctx.time_s)
        res.valid = res.valid & self.kept[:, s % self.kept.shape[1]]
        return res


def test_kit_accepts_a_source_whose_validity_differs_per_run(kit):
    """Issue #13 item 8: check_batch_independence compared the first step at which any run of the batch is valid with
    the first step at which run i alone is valid, so a correct per-run-dropout source failed."""
    batch = testing.probe(DropoutMagnetometer, kit, {}, 1.0)
    assert not np.asarray(batch.result.valid).all()  # some run is invalid where the batch first has a valid one
    testing.check_batch_independence(DropoutMagnetometer, kit, {})


@pytest.mark.parametrize(("fake", "check", "message"), [
    (WrongSignH, testing.check_jacobian, r"check_jacobian: .*block 'att'"),
    (UnbatchedR, testing.check_result_shapes, r"check_result_shapes: .*R shape \(3, 3\)"),
    (NanLeak, testing.check_invalid_measurements, r"check_invalid_measurements: .*NaN 'magnetometer'.*z has NaN"),
    (BatchDependent, testing.check_batch_independence, r"check_batch_independence: .*z: differs"),
    (UndeclaredExtra, testing.check_result_shapes, r"check_result_shapes: .*H\['mag_bias'\]: not a block"),
    (UndeclaredExtra, testing.check_extra_states, r"check_extra_states: .*blocks \['mag_bias'\]"),
    (WrongCorrectSign, testing.check_extra_states, r"check_extra_states: .*correct"),
    (WrongExtraJacobian, testing.check_jacobian, r"check_jacobian: .*block 'mag_bias'"),
], ids=lambda v: getattr(v, "__name__", None))
def test_kit_rejects_broken_source(kit, fake, check, message):
    with pytest.raises(AssertionError, match=message):
        check(fake, kit, {})


def test_check_aiding_source_reports_every_failed_check(kit):
    with pytest.raises(AssertionError, match=r"conformance check\(s\) failed") as info:
        testing.check_aiding_source(WrongSignH)
    assert "check_jacobian" in str(info.value) and "check_result_shapes" not in str(info.value)


def test_short_scenario_drops_windows_past_its_end(kit):
    assert kit.scenario.duration_s == 10.0
    assert kit.scenario.data["sensors"]["usbl"]["outages_s"] == []  # the paper's outages start at 90 s
    assert kit.truth.time_s[-1] == pytest.approx(10.0)


@pytest.mark.parametrize("check", testing.all_checks(), ids=lambda c: c.__name__)
def test_vehicle_dynamics_with_current_estimation_conforms(kit, check):
    """The VD source with its optional water-current block passes every check (Jacobians of the new block too)."""
    check(REGISTRY.get("aiding", "vehicle_dynamics").obj, kit, {"level": 1, "estimate_current": True})
