"""Embedded vehicle-dynamics aiding ``vehicle_dynamics`` (paper §IV, eqs. 12–20, Remark 1).

The source owns one extra error-state block, ``omega`` (``δω = ω̂ − ω``, b frame, rad/s): its own angular-velocity
estimate ω̂, propagated by RK4 integration of the run's *perturbed* model ``ω̇ = f_ω(ω, v_b, R, f_ctrl)`` (eq. 12), with
``v̂_b = R̂ᵀ v̂_e`` and ``R̂`` from the INS and the measured actuators ``f_ctrl``. The filter's model knows no current
(unless ``estimate_current``: see :class:`VehicleDynamicsAiding`).

Residuals at each filter step (``K`` IMU samples of ``dt_h`` per step ``dt = K dt_h``; bars are means over the step):

* ``z_ω = ω̄_r − ω̂`` (eq. 18), with the bias-compensated gyro rate ``ω̄_r = ω − δb_ω + n̄_ω`` (eq. 2):
  ``z_ω = −δω − δb_ω + n̄_ω``.
* ``z_v = f_v(ω̂, v̂_b, R̂, f_ctrl) − v̂̇_b`` (eq. 19) with the accelerometer-derived ``v̂̇_b = ā_r − ω̄_r × v̂_b + R̂ᵀ g``
  (eq. 1 solved for v̇_b). Using ``a_r = v̇_b + ω×v_b − Rᵀg − δb_a + n_a``, ``v̂_b − v_b ≈ R̂ᵀ δv + R̂ᵀ[v̂_e×] δλ``
  (eq. 16, sign per our error definitions), ``R̂ᵀg − Rᵀg ≈ R̂ᵀ[g×] δλ`` and ``f(R̂) − f(R) ≈ J_R δλ`` with
  ``J_R = ∂f(exp(ε) R̂)/∂ε``, the first-order residual is (eq. 20)::

      z_v ≈ (A_vv + [ω̄_r×]) R̂ᵀ δv
          + ((A_vv + [ω̄_r×]) R̂ᵀ [v̂_e×] + J_vR − R̂ᵀ[g×]) δλ
          + A_vω δω + [v̂_b×] δb_ω + δb_a − n̄_a − [v̂_b×] n̄_ω      (A_vv = ∂f_v/∂v_b, A_vω = ∂f_v/∂ω)

Extra-state dynamics (eq. 17): ``δω̇ = A_ωω δω + A_ωv R̂ᵀ δv + (A_ωv R̂ᵀ[v̂_e×] + J_ωR) δλ + w_ω``, where the model
error ``w_ω`` (white, PSD ``omega_model_psd``) stands for the perturbed parameters and the unmodelled current.

Noise correlation (Remark 1). The same IMU samples drive the INS over the step and form ā_r, ω̄_r, so with
per-sample white noise of PSD ``q_a``, ``q_g`` (σ² dt_h) the step's process noise ``w_{k-1}`` (``w_vel ≈ R̂ Σ n_a dt_h``,
``w_att ≈ R̂ Σ n_ω dt_h``) is correlated with this step's residual noise ``v_k``::

    M[vel, z_v] = −R̂ q_a,    M[att, z_v] = R̂ q_g [v̂_b×],    M[att, z_ω] = R̂ q_g

and ``R`` holds ``Cov(n̄_ω) = q_g/dt``, ``Cov(n̄_a) = q_a/dt`` plus the model-error variance of ``f_v``
(``accel_model_sd_mps2``). ``cross_covariance = false`` drops M (the plain update) for comparison.

Jacobians ``A`` and ``J_R`` come from the plant's analytic ``accelerations_and_jacobians`` when it has one (central
finite differences otherwise), evaluated once per step at the a-priori estimate and reused for the next step's
extra-state rows (a documented approximation: those F rows are linearised at the previous a-priori rather than the
a-posteriori point, a difference of one correction).
"""

from __future__ import annotations

import numpy as np

from navbench.errors import ConfigError
from navbench.estimation import so3
from navbench.protocols import AidingResult, ErrorModel, NavState, RunSetup, StepContext, Truth

# Central-difference steps: O(h²) truncation with h ~ 1e-4 of the variables' scale (m/s, rad/s, rad) keeps the
# relative Jacobian error ~1e-8 while the rounding error (eps·|f|/h ~ 1e-12) stays negligible.
_H_VEL = 1e-4
_H_OMEGA = 1e-5
_H_ATT = 1e-5


def plant_jacobians(plant, vel_b, omega_b, mat_eb, fctrl):
    """Jacobians of (f_v, f_ω) w.r.t. v_b, ω and the attitude (left perturbation exp(ε) R).

    All inputs batched (N, ...). Returns ``f_v, f_ω`` (N, 3) and a dict of (N, 3, 3) blocks
    ``vv, vw, vR, wv, ww, wR`` (first letter: which of f_v / f_ω; second: with respect to v, ω, R). Uses the plant's
    analytic ``accelerations_and_jacobians`` (one evaluation) when it has one, else 18 central differences.
    """
    analytic = getattr(plant, "accelerations_and_jacobians", None)
    if analytic is not None:
        f_v, f_w, jac = analytic(vel_b, omega_b, mat_eb, fctrl)  # jac[...]: (N, 6, 3), rows [f_v; f_ω]
        blocks = {}
        for wrt, key in (("v", "vel"), ("w", "omega"), ("R", "att")):
            blocks["v" + wrt], blocks["w" + wrt] = jac[key][:, :3], jac[key][:, 3:]
        return f_v, f_w, blocks
    f_v, f_w = plant.accelerations(vel_b, omega_b, mat_eb, fctrl)
    n = vel_b.shape[0]
    eye = np.eye(3)
    jac = {key: np.empty((n, 3, 3)) for key in ("vv", "vw", "vR", "wv", "ww", "wR")}
    for i in range(3):
        dv = _H_VEL * eye[i]
        a_v, a_w = plant.accelerations(vel_b + dv, omega_b, mat_eb, fctrl)
        b_v, b_w = plant.accelerations(vel_b - dv, omega_b, mat_eb, fctrl)
        jac["vv"][:, :, i] = (a_v - b_v) / (2 * _H_VEL)
        jac["wv"][:, :, i] = (a_w - b_w) / (2 * _H_VEL)
        dw = _H_OMEGA * eye[i]
        a_v, a_w = plant.accelerations(vel_b, omega_b + dw, mat_eb, fctrl)
        b_v, b_w = plant.accelerations(vel_b, omega_b - dw, mat_eb, fctrl)
        jac["vw"][:, :, i] = (a_v - b_v) / (2 * _H_OMEGA)
        jac["ww"][:, :, i] = (a_w - b_w) / (2 * _H_OMEGA)
        rot = so3.exp_so3(_H_ATT * eye[i])
        a_v, a_w = plant.accelerations(vel_b, omega_b, rot @ mat_eb, fctrl)
        b_v, b_w = plant.accelerations(vel_b, omega_b, rot.T @ mat_eb, fctrl)
        jac["vR"][:, :, i] = (a_v - b_v) / (2 * _H_ATT)
        jac["wR"][:, :, i] = (a_w - b_w) / (2 * _H_ATT)
    return f_v, f_w, jac


def plant_linearization(plant, vel_b, omega_b, mat_eb, fctrl):
    """``f_v`` (N, 3) and the Jacobians of ``[f_v; f_ω]`` as the plant's analytic method gives them, row-stacked:
    ``{"vel", "omega", "att"}: (N, 6, 3)`` (rows 0–2 f_v's, 3–5 f_ω's; attitude as :func:`plant_jacobians`). What the
    source keeps at every step: the analytic path's arrays as they come (no six block views a step), the 18 central
    differences of :func:`plant_jacobians` stacked where the plant has no analytic method."""
    analytic = getattr(plant, "accelerations_and_jacobians", None)
    if analytic is not None:
        f_v, _, jac = analytic(vel_b, omega_b, mat_eb, fctrl)
        return f_v, jac
    f_v, _, blocks = plant_jacobians(plant, vel_b, omega_b, mat_eb, fctrl)
    return f_v, {key: np.concatenate([blocks["v" + wrt], blocks["w" + wrt]], axis=1)
                 for wrt, key in (("v", "vel"), ("w", "omega"), ("R", "att"))}


#: The model-error noise is one family with one scale s: R sd of z_v's model error ``accel_model_sd_mps2 = s`` (m/s²)
#: and the PSD of ω̂'s model error ``omega_model_psd = OMEGA_PSD_PER_ACCEL_VAR · s²`` ((rad/s²)²/Hz). The ratio is the
#: one docs/decisions.md derives for the current's effect (a 0.055 m/s² z_v bias beside a 0.02 rad/s² ω̇ bias).
OMEGA_PSD_PER_ACCEL_VAR = 1e-2
#: The paper strategies' s (``vd-l0`` … ``vd-l3``; docs/decisions.md, "The paper's VD noise"): the smallest s of the
#: √2 grid of ``benchmarks/vd-noise-rule.toml`` at which no run of any level is lost. Also the source's default.
PAPER_ACCEL_MODEL_SD_MPS2 = 0.2
PAPER_OMEGA_MODEL_PSD = OMEGA_PSD_PER_ACCEL_VAR * PAPER_ACCEL_MODEL_SD_MPS2**2
#: navbench's robust tuning, inflated for the unknown current (the ``vd-l*-inflated`` strategies; docs/decisions.md,
#: "Model-error tuning"). Also the default of the settling phase's looser values.
INFLATED_ACCEL_MODEL_SD_MPS2 = 1.0
INFLATED_OMEGA_MODEL_PSD = OMEGA_PSD_PER_ACCEL_VAR * INFLATED_ACCEL_MODEL_SD_MPS2**2

#: Horizontal current (north, east) into e: ``c_e = E c``.
_E_HORIZONTAL = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
_F64 = np.dtype(np.float64)


class VehicleDynamicsAiding:
    """Embedded VD aiding: extra state ω̂ (and optionally the water current), residuals z_ω and z_v every step.

    With ``estimate_current = true`` (beyond the paper: its §VI future work) the source also owns the block
    ``current`` (2): the horizontal water current ĉ in e (north, east, m/s), a random walk ``ċ = w_c`` of PSD
    ``current_walk_psd`` (q_c), prior 1σ ``current_sd_mps``. The model then sees the water-relative velocity
    ``v̂_r = R̂ᵀ(v̂ − E ĉ)`` (eq. 21), and every ``v̂_b`` of the linearisation above becomes ``v̂_r``, with the extra
    Jacobian columns ``∂z_v/∂δc = −(A_vv + [ω̄_r×]) R̂ᵀE`` and ``∂δω̇/∂δc = −A_ωv R̂ᵀE`` (exactly −H_vel E and
    −F_ωv E: the model sees v and c only as v − c; the USBL's ground track separates them).

    The accelerometer reads the water's acceleration: with ``v_e = R v_r + c``, ``a_r = v̇_r + ω × v_r − Rᵀg + Rᵀċ
    − δb_a + n_a``, so ``z_v ∋ −R̂ᵀE Δc/dt`` for the current's change Δc over the step. Under the random walk Δc is
    the step's process noise (Cov q_c dt; the error δc = ĉ − c moves by −Δc), so, as for the IMU noise (Remark 1)::

        R[z_v, z_v] += (q_c/dt) R̂ᵀEEᵀR̂,    M[current, z_v] = +q_c EᵀR̂

    The correlated update then reads a change of the current from the water acceleration in z_v, as well as from the
    USBL track (a current switched on in 1 s is tracked through it; docs/results-morgado2014.md).

    Settling (``settle_s``). The linearisation of f_v, f_ω in v_r is poor at the paper's initial errors (0.5 m/s on a
    2 m/s vehicle; the strip cross-flow drag is not twice differentiable at zero cross-flow): measured along the runs,
    z_v − H δx is 0.03–0.12 m/s² rms in the first second (up to 0.3 m/s² for 0.5 m/s velocity errors) and falls to
    the 0.004 m/s² noise within ~10 s. A tight R then lets the filter's P collapse around wrong estimates, which the
    one transponder corrects only slowly. For ``t < settle_s`` the source uses ``settle_accel_sd_mps2`` and
    ``settle_omega_psd`` instead (never tighter than the steady values); the default ``settle_s = 0`` keeps the
    paper's behaviour. (A P-dependent linearisation-error term would be the principled form; sources do not see P.)
    """

    def __init__(
        self,
        setup: RunSetup,
        level: int | float = 1,
        plant: str = "",
        actuators: str = "actuators",
        omega_model_psd: float = PAPER_OMEGA_MODEL_PSD,
        accel_model_sd_mps2: float = PAPER_ACCEL_MODEL_SD_MPS2,
        initial_omega_sd_dps: float = 1.0,
        cross_covariance: bool = True,
        estimate_current: bool = False,
        current_sd_mps: float = 0.2,
        current_walk_psd: float = 1e-5,
        settle_s: float = 0.0,
        settle_accel_sd_mps2: float = INFLATED_ACCEL_MODEL_SD_MPS2,
        settle_omega_psd: float = INFLATED_OMEGA_MODEL_PSD,
        name: str = "vehicle_dynamics",
        backend: str | None = None,
    ):
        if isinstance(level, bool) or not isinstance(level, (int, float)):
            raise ConfigError(f"aiding.vehicle_dynamics.level = {level!r}: expected a number (0, 1, 2, 3 or a "
                              "relative 1σ)")
        if level < 0:
            raise ConfigError(f"aiding.vehicle_dynamics.level = {level!r}: must be >= 0 (0, 1, 2, 3 or a relative 1σ)")
        for key, value in (("omega_model_psd", omega_model_psd), ("accel_model_sd_mps2", accel_model_sd_mps2),
                           ("initial_omega_sd_dps", initial_omega_sd_dps), ("current_sd_mps", current_sd_mps),
                           ("current_walk_psd", current_walk_psd), ("settle_s", settle_s),
                           ("settle_accel_sd_mps2", settle_accel_sd_mps2), ("settle_omega_psd", settle_omega_psd)):
            if not value >= 0:
                raise ConfigError(f"aiding.vehicle_dynamics.{key} = {value!r}: must be >= 0")
        if backend not in (None, "numba", "numpy"):
            raise ConfigError(f"aiding.vehicle_dynamics.backend = {backend!r}: expected 'numba' or 'numpy' (or leave "
                              "it out: numba when it imports)")
        #: How the residual is computed (not what): the compiled kernel or the numpy reference (the current-state
        #: variant always takes the numpy path).
        self._residual_kernel = _compiled("residual") if backend != "numpy" else None
        self._omega_rows_kernel = _compiled("omega_rows") if backend != "numpy" else None
        self._relative_to_body_kernel = _compiled("relative_to_body") if backend != "numpy" else None
        self._correct_kernel = _compiled("correct_point") if backend != "numpy" else None
        if backend == "numba" and self._residual_kernel is None:
            raise ConfigError("aiding.vehicle_dynamics.backend = 'numba': numba does not import here; use 'numpy'")
        setup.sensor(actuators, needed_by="aiding vehicle_dynamics (measured f_ctrl)")
        self.name = name
        self.actuators = actuators
        self.cross_covariance = bool(cross_covariance)
        self.estimate_current = bool(estimate_current)
        self.extra_states = (("omega", 3), ("current", 2)) if self.estimate_current else (("omega", 3),)
        self.current_var = current_sd_mps**2
        self.current_walk_psd = current_walk_psd
        plant_id = plant or setup.scenario["truth"]["plant"]
        try:
            self.plant = setup.registry.create("plant", plant_id, perturbation=level, streams=setup.streams)
        except (TypeError, ValueError) as exc:  # the plant's own rule for levels (infante: int 0–3 or σ in [0, 0.5])
            raise ConfigError(f"aiding.vehicle_dynamics.level = {level!r}: {exc}") from None
        #: The plant's compiled RK4 of the step (None: this source's numpy ``_rk4``), off with ``backend = "numpy"``.
        self._held_input_rk4 = getattr(self.plant, "held_input_rk4", None) if backend != "numpy" else None
        # M and R use the white-noise PSDs the filter's INS model uses ((m/s²)²·s, (rad/s)²·s = σ² dt_h), so that the
        # cross-covariance is consistent with the Qd of the prediction it pairs with.
        psd = setup.propagator.psd
        self.q_acc, self.q_gyro = float(psd["acc_noise"][0]), float(psd["gyro_noise"][0])
        if not (np.allclose(psd["acc_noise"], self.q_acc) and np.allclose(psd["gyro_noise"], self.q_gyro)):
            raise ConfigError("aiding vehicle_dynamics assumes the same IMU noise PSD on the three axes; got "
                              f"acc {list(psd['acc_noise'])}, gyro {list(psd['gyro_noise'])}")
        self.gravity_e = np.asarray(setup.propagator.gravity_e, dtype=float)
        self.dt = 1.0 / setup.scenario["scenario"]["filter_rate_hz"]
        self.omega_model_psd = omega_model_psd
        self.accel_model_var = accel_model_sd_mps2**2
        # Settling phase: never tighter than the steady tuning (max), so settle_s only ever loosens the filter.
        self.settle_s = float(settle_s)
        self.settle_omega_psd = max(settle_omega_psd, omega_model_psd)
        self.settle_accel_var = max(settle_accel_sd_mps2**2, self.accel_model_var)
        self.initial_omega_var = (initial_omega_sd_dps * np.pi / 180.0) ** 2
        n = setup.n_runs
        self.omega_b = np.zeros((n, 3))  # ω̂
        self.current_e = np.zeros((n, 3))  # E ĉ (stays zero unless the current is estimated)
        self.vel_vd_b = None  # VD-only integrated linear velocity (diagnostic, Fig. 7)
        self._point = None  # (vel_b, mat_eb, fctrl) of the last a-posteriori estimate, the RK4 start point
        self._jac = None
        self._f_v = None
        self._fctrl_held = None  # last good actuator sample per run
        self._fctrl_good = None  # (the actuators' SensorData, its (N, T) good samples): computed on first use
        self._fctrl_fresh = None  # whether this step's actuator sample was good, per run
        # The extra states' G and PSD blocks (steady, settling) are the same at every step: built once, read-only
        # (the filter only reads them; read-only tells a reader so, and a plugin that tried to write one would fail).
        G = {("omega", "vd_omega_model"): np.eye(3)}
        psd = {"vd_omega_model": np.full(3, self.omega_model_psd)}
        psd_settling = {"vd_omega_model": np.full(3, self.settle_omega_psd)}
        if self.estimate_current:
            G[("current", "current_walk")] = np.eye(2)
            psd["current_walk"] = psd_settling["current_walk"] = np.full(2, self.current_walk_psd)
        for block in (*G.values(), *psd.values(), *psd_settling.values()):
            block.setflags(write=False)
        self._noise_model = (G, psd, psd_settling)

    # -- set-up ------------------------------------------------------------------------------------------------------
    def initial_covariance(self, nav: NavState) -> dict[tuple[str, str], np.ndarray]:
        """ω̂(0) = 0 (the mission starts in steady forward motion); δω(0) = −ω(0) has the 1σ ``initial_omega_sd_dps``."""
        n = nav.n_runs
        vel_r = self._vel_rel_b(nav)
        self.vel_vd_b = vel_r.copy()
        self._point = (vel_r, nav.mat_eb.copy(), nav.vel_e - self.current_e)
        cov = {("omega", "omega"): np.broadcast_to(self.initial_omega_var * np.eye(3), (n, 3, 3)).copy()}
        if self.estimate_current:  # ĉ(0) = 0 with 1σ current_sd_mps per horizontal axis
            cov[("current", "current")] = np.broadcast_to(self.current_var * np.eye(2), (n, 2, 2)).copy()
        return cov

    def _vel_rel_b(self, nav: NavState, vel_rel_e: np.ndarray | None = None) -> np.ndarray:
        """``v̂_r = R̂ᵀ(v̂_e − E ĉ)`` (N, 3): the water-relative body velocity the model sees (v̂_b without current);
        ``vel_rel_e``: ``v̂_e − E ĉ`` when the caller has it."""
        if (vel_rel_e is None and self._relative_to_body_kernel is not None and nav.mat_eb.dtype is _F64
                and nav.vel_e.dtype is _F64):
            out = np.empty((nav.mat_eb.shape[0], 3))
            self._relative_to_body_kernel(nav.mat_eb, nav.vel_e, self.current_e, out)  # einsum's bits, one call
            return out
        rel = nav.vel_e - self.current_e if vel_rel_e is None else vel_rel_e
        return np.einsum("nji,nj->ni", nav.mat_eb, rel)

    def _fctrl(self, ctx: StepContext) -> np.ndarray:
        """The measured f_ctrl at this step; a missing or non-finite sample holds the run's last good one."""
        data = ctx.sensors[self.actuators]
        s = data.sample_at(ctx.time_s)
        if s is None:  # actuators slower than the filter: hold the latest sample
            s = max(int(np.searchsorted(data.time_s, ctx.time_s)) - 1, 0)
        fctrl = data.values["fctrl"][:, s]
        if self._fctrl_good is None or self._fctrl_good[0] is not data:  # good samples of the whole series, once
            good = data.valid & np.isfinite(data.values["fctrl"]).all(axis=2)
            self._fctrl_good = (data, good, good.all(axis=0).tolist())  # (…, whether every run's is, per sample)
        good = self._fctrl_good[1][:, s]
        if self._fctrl_held is not None and self._fctrl_good[2][s]:  # the common step: every run has a fresh sample
            self._fctrl_held = np.array(fctrl, dtype=float)
        elif self._fctrl_held is None:
            self._fctrl_held = np.where(good[:, None], fctrl, 0.0)
        else:
            self._fctrl_held = np.where(good[:, None], fctrl, self._fctrl_held)
        self._fctrl_fresh = good
        return self._fctrl_held

    # -- time loop -----------------------------------------------------------------------------------------------------
    def propagate(self, ctx: StepContext) -> ErrorModel:
        vel_b0, mat0, rows_vel_e = self._point  # water-relative body velocity, attitude, v̂_e − Eĉ (a posteriori)
        fctrl = self._fctrl(ctx)
        if self._jac is None:  # first step: linearise at the start point
            self._f_v, self._jac = plant_linearization(self.plant, vel_b0, self.omega_b, mat0, fctrl)
        jac, rows_mat = self._jac, mat0  # jac: (N, 6, 3) rows [f_v; f_ω] (plant_linearization)
        # RK4 of the perturbed model over the step: ω̂ (used by the filter) and the VD-only velocity (diagnostic); in
        # one compiled call where the plant offers it (same bits as _rk4 on that plant's backend).
        rk4 = self._held_input_rk4 or self._rk4
        self.omega_b, self.vel_vd_b = rk4(self.omega_b, self.vel_vd_b, vel_b0, mat0, fctrl, self.dt)
        if self._omega_rows_kernel is not None:
            n = rows_mat.shape[0]
            f_wv, f_watt = np.empty((n, 3, 3)), np.empty((n, 3, 3))
            self._omega_rows_kernel(jac["vel"], jac["att"], rows_mat, rows_vel_e, f_wv, f_watt)
        else:
            mat_be = np.swapaxes(rows_mat, 1, 2)
            f_wv = jac["vel"][:, 3:] @ mat_be
            f_watt = f_wv @ so3.skew(rows_vel_e) + jac["att"][:, 3:]
        F = {("omega", "omega"): jac["omega"][:, 3:], ("omega", "vel"): f_wv, ("omega", "att"): f_watt}
        if self.estimate_current:
            F[("omega", "current")] = -f_wv @ _E_HORIZONTAL
        G, psd_steady, psd_settling = self._noise_model
        psd = psd_settling if ctx.time_s < self.settle_s else psd_steady
        # Linearise at the new a-priori estimate, for this step's residual and next step's F rows.
        vel_r = self._vel_rel_b(ctx.nav)
        self._f_v, self._jac = plant_linearization(self.plant, vel_r, self.omega_b, ctx.nav.mat_eb, fctrl)
        return ErrorModel(F=F, G=dict(G), psd=dict(psd))  # (copies: a caller may add to its dicts)

    def _rk4(self, omega, vel_vd, vel_b, mat, fctrl, dt):
        """RK4 over one filter step: ω̇ = f_ω(ω, v̂_b, R̂, u) with v̂_b, R̂, u held; the VD velocity integrates f_v too.

        Both evaluations of a stage go to the plant as one stacked (2, N, ...) call: the filter's (v̂_b, ω) and the
        diagnostic (v_VD, ω). The reference of a plant's optional compiled ``held_input_rk4``
        (:class:`navbench.protocols.Plant`).
        """

        def rates(w, v_vd):
            f_v, f_w = self.plant.accelerations(np.stack([vel_b, v_vd]), np.stack([w, w]), mat, fctrl)
            return f_w[0], f_v[1]

        k1w, k1v = rates(omega, vel_vd)
        k2w, k2v = rates(omega + 0.5 * dt * k1w, vel_vd + 0.5 * dt * k1v)
        k3w, k3v = rates(omega + 0.5 * dt * k2w, vel_vd + 0.5 * dt * k2v)
        k4w, k4v = rates(omega + dt * k3w, vel_vd + dt * k3v)
        return (omega + dt / 6 * (k1w + 2 * k2w + 2 * k3w + k4w), vel_vd + dt / 6 * (k1v + 2 * k2v + 2 * k3v + k4v))

    def residual(self, ctx: StepContext) -> AidingResult:
        if self._residual_kernel is not None and not self.estimate_current:
            return self._residual_compiled(ctx)
        nav, imu, jac = ctx.nav, ctx.imu, self._jac
        n = nav.n_runs
        mat_be = np.swapaxes(nav.mat_eb, 1, 2)
        vel_rel_e = nav.vel_e - self.current_e  # v̂_e − Eĉ (= v̂_e unless the current is estimated)
        vel_b = np.einsum("nij,nj->ni", mat_be, vel_rel_e)  # v̂_r
        omega_r = imu.omega_b
        gravity_b = np.einsum("nij,j->ni", mat_be, self.gravity_e)
        vel_dot_b = imu.specific_force_b - np.cross(omega_r, vel_b) + gravity_b  # accelerometer-derived v̂̇_r
        z = np.concatenate([omega_r - self.omega_b, self._f_v - vel_dot_b], axis=1)

        j_vv, j_vr, j_vw = jac["vel"][:, :3], jac["att"][:, :3], jac["omega"][:, :3]  # f_v's rows
        a_vv_w = j_vv + so3.skew(omega_r)
        skew_vel_b = so3.skew(vel_b)
        eye = np.broadcast_to(np.eye(3), (n, 3, 3))
        zeros = np.zeros((n, 3, 3))
        H = {
            "vel": np.concatenate([zeros, a_vv_w @ mat_be], axis=1),
            "att": np.concatenate(
                [zeros, a_vv_w @ mat_be @ so3.skew(vel_rel_e) + j_vr - mat_be @ so3.skew(self.gravity_e)], axis=1
            ),
            "bias_acc": np.concatenate([zeros, eye], axis=1),
            "bias_gyro": np.concatenate([-eye, skew_vel_b], axis=1),
            "omega": np.concatenate([-eye, j_vw], axis=1),
        }
        if self.estimate_current:
            H["current"] = np.concatenate([np.zeros((n, 3, 2)), -a_vv_w @ mat_be @ _E_HORIZONTAL], axis=1)
        s_a, s_g = self.q_acc / self.dt, self.q_gyro / self.dt  # variances of the step means n̄_a, n̄_ω
        R = np.zeros((n, 6, 6))
        R[:, :3, :3] = s_g * np.eye(3)
        R[:, :3, 3:] = -s_g * np.swapaxes(skew_vel_b, 1, 2)  # E[n̄_ω (−[v̂_b×] n̄_ω)ᵀ] = −s_g [v̂_b×]ᵀ
        R[:, 3:, :3] = -s_g * skew_vel_b
        model_var = self.settle_accel_var if ctx.time_s < self.settle_s else self.accel_model_var
        R[:, 3:, 3:] = (s_a + model_var) * np.eye(3) + s_g * skew_vel_b @ np.swapaxes(skew_vel_b, 1, 2)
        cross = {}
        if self.cross_covariance:
            cross = {
                "vel": np.concatenate([zeros, -self.q_acc * nav.mat_eb], axis=2),
                "att": np.concatenate([self.q_gyro * nav.mat_eb, self.q_gyro * nav.mat_eb @ skew_vel_b], axis=2),
            }
        if self.estimate_current:
            # The random-walk current makes the water accelerate: the accelerometer reads v̇_r + ω×v_r − Rᵀg + Rᵀċ,
            # so z_v ∋ −R̂ᵀE Δc/dt with Δc = ∫ċ dt over this step (Cov q_c dt). The error δc = ĉ − c moves by
            # w = −Δc in that step (ĉ is held), so R gains (q_c/dt) R̂ᵀEEᵀR̂ and M[current, z_v] = E[w (−R̂ᵀEΔc/dt)ᵀ]
            # = +q_c EᵀR̂ (class docstring).
            mat_be_h = mat_be @ _E_HORIZONTAL  # R̂ᵀE (N, 3, 2)
            R[:, 3:, 3:] += (self.current_walk_psd / self.dt) * mat_be_h @ np.swapaxes(mat_be_h, 1, 2)
            if self.cross_covariance:
                cross["current"] = np.concatenate(
                    [np.zeros((n, 2, 3)), self.current_walk_psd * np.swapaxes(mat_be_h, 1, 2)], axis=2)
        # A run without a fresh actuator sample (or with non-finite data) skips the VD update at this step.
        valid = self._fctrl_fresh & np.all(np.isfinite(z), axis=1)
        return AidingResult(z=np.where(valid[:, None], z, 0.0), H=H, R=R, valid=valid, cross_cov=cross)

    def _residual_compiled(self, ctx: StepContext) -> AidingResult:
        """:meth:`residual` by the compiled kernel (:func:`navbench_vehicle_dynamics._kernels.residual`)."""
        nav, imu, jac = ctx.nav, ctx.imu, self._jac
        n = nav.n_runs
        z = np.empty((n, 6))
        # The H and M blocks as C-contiguous slices of one array each (one allocation, not seven).
        H = dict(zip(("vel", "att", "bias_acc", "bias_gyro", "omega"), np.empty((5, n, 6, 3))))
        R = np.empty((n, 6, 6))
        cross = dict(zip(("vel", "att"), np.empty((2, n, 3, 6)))) if self.cross_covariance else {}
        m_vel, m_att = (cross["vel"], cross["att"]) if cross else (_NO_CROSS, _NO_CROSS)
        model_var = self.settle_accel_var if ctx.time_s < self.settle_s else self.accel_model_var
        f64 = np.ascontiguousarray
        # (The Jacobians as they are: float64 views into the plant's one array, not contiguous; the kernel reads
        # their f_v rows strided instead of three copies per step.)
        finite = self._residual_kernel(
            f64(nav.mat_eb, float), f64(nav.vel_e, float), self.current_e, f64(imu.omega_b, float),
            f64(imu.specific_force_b, float), self.gravity_e, f64(self.omega_b, float), f64(self._f_v, float),
            np.asarray(jac["vel"], float), np.asarray(jac["att"], float), np.asarray(jac["omega"], float), self.q_acc,
            self.q_gyro, self.dt, model_var, self.cross_covariance, z, H["vel"], H["att"], H["bias_acc"],
            H["bias_gyro"], H["omega"], R, m_vel, m_att)
        # (The kernel tells whether z is all finite, the common step: no reduction here, ~4 µs of a step at a few
        # runs, where a numpy reduction among the loop's other calls costs more than its µs alone.)
        valid = self._fctrl_fresh.copy() if finite else self._fctrl_fresh & np.isfinite(z).all(axis=1)
        if np.count_nonzero(valid) != n:  # (z is this call's own array: at the common step it goes on as it is)
            z = np.where(valid[:, None], z, 0.0)
        return AidingResult(z=z, H=H, R=R, valid=valid, cross_cov=cross)

    def correct(self, dx: dict[str, np.ndarray], ctx: StepContext) -> None:
        if self.estimate_current:
            self.current_e = self.current_e - dx["current"] @ _E_HORIZONTAL.T
        nav, d_omega = ctx.nav, dx["omega"]
        if (self._correct_kernel is not None and d_omega.dtype is _F64 and nav.vel_e.dtype is _F64
                and nav.mat_eb.dtype is _F64):
            # The numpy lines below in one call (their bits): ~10 numpy calls a step fewer.
            n = nav.mat_eb.shape[0]
            omega, vel_r, rel, mat = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3, 3))
            self._correct_kernel(self.omega_b, d_omega, nav.vel_e, self.current_e, nav.mat_eb, omega, vel_r, rel, mat)
            self.omega_b, self._point = omega, (vel_r, mat, rel)
            return
        self.omega_b = self.omega_b - d_omega
        vel_rel_e = nav.vel_e - self.current_e
        self._point = (self._vel_rel_b(nav, vel_rel_e), nav.mat_eb.copy(), vel_rel_e)

    # -- outputs -------------------------------------------------------------------------------------------------------
    def error_against_truth(self, truth: Truth, index: int) -> dict[str, np.ndarray]:
        err = {"omega": self.omega_b - truth.omega_b[index]}
        if self.estimate_current:
            err["current"] = self.current_e[:, :2] - truth.current_e[index, :2]
        return err

    def diagnostics(self, truth: Truth, index: int) -> dict[str, np.ndarray]:
        """The VD model's own errors (paper Figs. 7–9), b frame: integrated velocity, acceleration, angular rate
        (N, 3) each; with ``estimate_current`` also ``vd_current_err_n``, ``vd_current_err_e`` (N,) m/s, e frame."""
        if self._f_v is None:  # before the first step: nothing evaluated yet (recorded as NaN)
            return {}
        out = {
            "vd_vel_err": self.vel_vd_b - truth.vel_b[index],
            "vd_acc_err": self._f_v - truth.acc_b[index],
            "vd_omega_err": self.omega_b - truth.omega_b[index],
        }
        if self.estimate_current:  # ĉ − c, north and east (m/s), one (N,) series each: results keep them per run
            err = self.current_e[:, :2] - truth.current_e[index, :2]
            out["vd_current_err_n"], out["vd_current_err_e"] = err[:, 0], err[:, 1]
        return out


_NO_CROSS = np.zeros((1, 3, 6))  # the kernel's M arguments when the cross-covariance is off (never written)


def _compiled(name: str):
    """The compiled kernel ``name`` of :mod:`navbench_vehicle_dynamics._kernels` (``residual``, ``omega_rows``: the
    extra state's F rows, ``relative_to_body``, ``correct_point``), or None without numba."""
    try:
        from navbench_vehicle_dynamics import _kernels
    except ImportError:
        return None
    return getattr(_kernels, name)
