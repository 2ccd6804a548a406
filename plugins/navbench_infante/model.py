"""The INFANTE AUV *surrogate* plant: 6-DOF nonlinear vehicle dynamics in Fossen's notation (paper eqs. 10–13, 21).

Rigid body from Morgado et al. 2014 Table I; hydrodynamic derivatives of the NPS AUV II (Healey & Lienard 1993)
dimensionalised with INFANTE's length; added mass of an ellipsoid (Lamb); strip-theory cross-flow drag; a roll
derivative for the differential planes; NPS propeller model sized for a 2 m/s cruise. See
``docs/infante-surrogate.md`` and ``parameters.toml`` for provenance.

Equation of motion, all velocities water-relative (paper eq. 21: valid for an irrotational current; for a neutrally
buoyant body it also holds for a time-varying uniform current, because the Froude–Krylov force then equals m·a_c)::

    (M_RB + M_A) q̇_r = τ_rest(R) + τ_hydro(q_r, f_ctrl) + τ_prop(u_r, n) + τ_crossflow(q_r) − C_RB(q_r) q_r
                       [− C_A(q_r) q_r, only if ``added_mass_coriolis``: the NPS derivatives already contain it]

``q_r = [v_r; ω]`` with ``v_r = v_b − Rᵀ v_c`` the body velocity relative to the water. ``M_RB``, ``C_RB`` use the
linear-velocity-independent parametrisation (Fossen 2011, eq. 3.60), so by Fossen's Property 2 the rigid-body terms
are the same in q and q_r for a constant current.

Inputs ``f_ctrl = [δbc, δsc, δd, δr, n]`` (rad, rad, rad, rad, rad/s) map onto the NPS terms as: port/starboard bow
planes ``δbp, δbs = δbc ± δd`` (so NPS ``δbp + δbs = 2 δbc``), stern planes ``δsc ± δd`` (NPS ``δs = δsc``, and the
per-fin drag ``Σ δ² ∝ δsc² + δd²``), rudder ``δr``, propeller ``n``. ``+δd`` (port planes trailing edge down,
starboard up) gives a positive (starboard-down) roll moment; the differential mode adds no net heave or pitch.

Everything is batched over runs' parameter sets: a plant built from ``N`` parameter sets takes inputs ``(N, ...)``
(or extra leading axes ``(S, N, ...)``, which the batched Jacobians use).
"""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from functools import cache
from pathlib import Path
from types import MappingProxyType

import numpy as np
from scipy.special import elliprd

from navbench.estimation.so3 import skew

PARAMETERS_FILE = Path(__file__).with_name("parameters.toml")

#: Input order of ``f_ctrl``.
FCTRL_NAMES = ("delta_bc", "delta_sc", "delta_d", "delta_r", "n")

# Augmented variable columns every monomial of τ is built from (see _TERMS and _rigid_terms): velocities, the NPS
# plane inputs, u·ε(u, n), the propeller term, and g_b = Rᵀ e_z (the only place attitude enters).
_ONE, _U, _V, _W, _P, _Q, _R, _DB2, _DS, _DD, _DR, _UEPS, _PROP, _GX, _GY, _GZ = range(16)
_VEL, _OMEGA, _GRAV = (_U, _V, _W), (_P, _Q, _R), (_GX, _GY, _GZ)
_N_AUG = 16
_PLANE_SCALE = np.array([2.0, 1.0, 1.0, 1.0])  # [δbc, δsc, δd, δr] → [δbp + δbs, δs, δd, δr]
_LEVI_CIVITA = tuple((i, j, k, s) for (i, j, k), s in [((0, 1, 2), 1), ((1, 2, 0), 1), ((2, 0, 1), 1),
                                                        ((0, 2, 1), -1), ((2, 1, 0), -1), ((1, 0, 2), -1)])

# Every NPS term: (dof, coefficient, length power k of r_k = ½ρL^k, factors). A coefficient that appears twice
# (X'δsδs on δsc² and δd²) sums its monomials. Read next to the reference file's equations.
_TERMS: tuple[tuple[int, str, int, tuple[int, ...]], ...] = (
    # Surge X
    (0, "Xvv", 2, (_V, _V)), (0, "Xww", 2, (_W, _W)),
    (0, "Xvr", 3, (_V, _R)), (0, "Xwq", 3, (_W, _Q)), (0, "Xvp", 3, (_V, _P)),
    (0, "Xqq", 4, (_Q, _Q)), (0, "Xrr", 4, (_R, _R)), (0, "Xpr", 4, (_P, _R)), (0, "Xpp", 4, (_P, _P)),
    (0, "Xrdr", 3, (_U, _R, _DR)), (0, "Xqds", 3, (_U, _Q, _DS)), (0, "Xqdb2", 3, (_U, _Q, _DB2)),
    (0, "Xvdr", 2, (_U, _V, _DR)), (0, "Xwds", 2, (_U, _W, _DS)), (0, "Xwdb2", 2, (_U, _W, _DB2)),
    (0, "Xdsds", 2, (_U, _U, _DS, _DS)), (0, "Xdsds", 2, (_U, _U, _DD, _DD)), (0, "Xdrdr", 2, (_U, _U, _DR, _DR)),
    (0, "Xqdsn", 3, (_UEPS, _Q, _DS)), (0, "Xwdsn", 2, (_UEPS, _W, _DS)), (0, "Xdsdsn", 2, (_UEPS, _U, _DS, _DS)),
    (0, "Cd0", 2, (_PROP,)),
    # Sway Y
    (1, "Yv", 2, (_U, _V)), (1, "Yvw", 2, (_V, _W)), (1, "Ydr", 2, (_U, _U, _DR)),
    (1, "Yp", 3, (_U, _P)), (1, "Yr", 3, (_U, _R)), (1, "Yvq", 3, (_V, _Q)), (1, "Ywp", 3, (_W, _P)),
    (1, "Ywr", 3, (_W, _R)),
    (1, "Ypq", 4, (_P, _Q)), (1, "Yqr", 4, (_Q, _R)),
    # Heave Z
    (2, "Zw", 2, (_U, _W)), (2, "Zvv", 2, (_V, _V)), (2, "Zds", 2, (_U, _U, _DS)), (2, "Zdb2", 2, (_U, _U, _DB2)),
    (2, "Zq", 3, (_U, _Q)), (2, "Zvp", 3, (_V, _P)), (2, "Zvr", 3, (_V, _R)),
    (2, "Zpp", 4, (_P, _P)), (2, "Zpr", 4, (_P, _R)), (2, "Zrr", 4, (_R, _R)),
    (2, "Zqn", 3, (_UEPS, _Q)), (2, "Zwn", 2, (_UEPS, _W)), (2, "Zdsn", 2, (_UEPS, _U, _DS)),
    # Roll K
    (3, "Kv", 3, (_U, _V)), (3, "Kvw", 3, (_V, _W)),
    (3, "Kp", 4, (_U, _P)), (3, "Kr", 4, (_U, _R)), (3, "Kvq", 4, (_V, _Q)), (3, "Kwp", 4, (_W, _P)),
    (3, "Kwr", 4, (_W, _R)),
    (3, "Kpq", 5, (_P, _Q)), (3, "Kqr", 5, (_Q, _R)),
    (3, "Kpn", 4, (_UEPS, _P)), (3, "Kprop", 3, (_U, _U)), (3, "Kdd", 3, (_U, _U, _DD)),
    # Pitch M
    (4, "Mw", 3, (_U, _W)), (4, "Mvv", 3, (_V, _V)), (4, "Mds", 3, (_U, _U, _DS)), (4, "Mdb2", 3, (_U, _U, _DB2)),
    (4, "Mq", 4, (_U, _Q)), (4, "Mvp", 4, (_V, _P)), (4, "Mvr", 4, (_V, _R)),
    (4, "Mpp", 5, (_P, _P)), (4, "Mpr", 5, (_P, _R)), (4, "Mrr", 5, (_R, _R)),
    (4, "Mqn", 4, (_UEPS, _Q)), (4, "Mwn", 3, (_UEPS, _W)), (4, "Mdsn", 3, (_UEPS, _U, _DS)),
    # Yaw N
    (5, "Nv", 3, (_U, _V)), (5, "Nvw", 3, (_V, _W)), (5, "Ndr", 3, (_U, _U, _DR)), (5, "Nprop", 3, (_U, _U)),
    (5, "Np", 4, (_U, _P)), (5, "Nr", 4, (_U, _R)), (5, "Nvq", 4, (_V, _Q)), (5, "Nwp", 4, (_W, _P)),
    (5, "Nwr", 4, (_W, _R)),
    (5, "Npq", 5, (_P, _Q)), (5, "Nqr", 5, (_Q, _R)),
)

#: Added-mass derivatives (prime, computed from the ellipsoid) and the length power of each: M_A = −diag(r_k X'u̇, …).
ADDED_MASS_TERMS: tuple[tuple[str, int], ...] = (
    ("Xudot", 3), ("Yvdot", 3), ("Zwdot", 3), ("Kpdot", 5), ("Mqdot", 5), ("Nrdot", 5),
)


#: Fewest columns the surrogate's batched products are given (zero-padded up to it): OpenBLAS takes another kernel,
#: with another summation order, for a product of 1-3 columns than for a wide one, so without the padding a run's
#: result would depend on the size of its batch by ~1e-15 (tests/test_matrix.py, every chunk size bitwise equal).
_MIN_COLUMNS = 8


def _contract(a: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``a @ x`` (a (..., M, K), x (..., K, C) → (..., M, C)) with at least :data:`_MIN_COLUMNS` columns computed."""
    columns = x.shape[-1]
    if columns >= _MIN_COLUMNS:
        return a @ x
    padded = np.zeros((*x.shape[:-1], _MIN_COLUMNS))
    padded[..., :columns] = x
    return (a @ padded)[..., :columns]


@dataclass(frozen=True)
class InfanteGeometry:
    """Fixed (never perturbed) geometry and model-structure constants of the surrogate, from ``parameters.toml``."""

    length_m: float
    ellipsoid_semi_axes_m: tuple[float, float, float]
    crossflow_height_m: float
    crossflow_breadth_m: float
    crossflow_strips: int
    fin_arm_m: float
    added_mass_coriolis: bool
    thrust_coefficient_factor: float
    max_rate_rad_s: float


@dataclass(frozen=True)
class InfanteParameters:
    """A batch of ``N`` parameter sets of the INFANTE surrogate (leading run axis on every array).

    mass_kg, density_kg_m3, weight_n, buoyancy_n (N,) · inertia_diag_kg_m2 (N, 3) about the body origin ·
    cg_b_m, cb_b_m (N, 3) · hydro: {name: (N,)} nondimensional (prime) hydrodynamic coefficients, including the
    ellipsoid added mass (``Xudot`` …), the roll-plane derivative ``Kdd``, cross-flow ``Cdy``, ``Cdz`` and propulsion
    ``Cd0``, ``speed_per_rate_m`` (m/rad) · geometry: shared, unperturbed.
    """

    mass_kg: np.ndarray
    density_kg_m3: np.ndarray
    weight_n: np.ndarray
    buoyancy_n: np.ndarray
    inertia_diag_kg_m2: np.ndarray
    cg_b_m: np.ndarray
    cb_b_m: np.ndarray
    hydro: Mapping[str, np.ndarray]
    geometry: InfanteGeometry = field(compare=False)

    #: The rigid-body fields, in the order perturbations are drawn.
    RIGID_FIELDS = ("mass_kg", "density_kg_m3", "buoyancy_n", "weight_n", "inertia_diag_kg_m2", "cg_b_m", "cb_b_m")

    @property
    def n_runs(self) -> int:
        return self.mass_kg.shape[0]

    def take(self, runs) -> InfanteParameters:
        """The sub-batch of the given run positions (index array, slice or boolean mask)."""
        rigid = {name: getattr(self, name)[runs] for name in self.RIGID_FIELDS}
        return replace(self, **rigid, hydro=MappingProxyType({k: v[runs] for k, v in self.hydro.items()}))

    def as_flat(self) -> dict[str, np.ndarray]:
        """Every perturbable scalar as ``{name: (N,)}`` (vector fields split as ``name[i]``), for tables and tests."""
        out: dict[str, np.ndarray] = {}
        for name in self.RIGID_FIELDS:
            value = getattr(self, name)
            if value.ndim == 1:
                out[name] = value
            else:
                out.update({f"{name}[{i}]": value[:, i] for i in range(value.shape[1])})
        out.update(self.hydro)
        return out


# -------------------------------------------------------------------------------------------------------------------
# Nominal parameters
# -------------------------------------------------------------------------------------------------------------------


def ellipsoid_added_mass(semi_axes_m, density_kg_m3: float) -> np.ndarray:
    """Added mass of a triaxial ellipsoid moving in unbounded fluid (Lamb 1932, art. 114–115), about its centre.

    Returns ``[A11, A22, A33, A44, A55, A66]`` (kg, kg, kg, kg m², kg m², kg m²), all positive (``M_A = diag(A)``).
    ``α0 = abc ∫₀^∞ dλ / ((a²+λ) Δ)`` etc. are Carlson integrals: ``α0 = (2/3) abc R_D(b², c², a²)``.
    """
    a, b, c = (float(s) for s in semi_axes_m)
    abc = a * b * c
    alpha0 = 2.0 / 3.0 * abc * elliprd(b * b, c * c, a * a)
    beta0 = 2.0 / 3.0 * abc * elliprd(a * a, c * c, b * b)
    gamma0 = 2.0 / 3.0 * abc * elliprd(a * a, b * b, c * c)
    fluid_mass = 4.0 / 3.0 * np.pi * density_kg_m3 * abc
    translation = [k0 / (2.0 - k0) * fluid_mass for k0 in (alpha0, beta0, gamma0)]

    def rotation(b2: float, c2: float, beta: float, gamma: float) -> float:
        # Lamb art. 115: rotation about the axis normal to the (b, c) plane.
        if abs(b2 - c2) < 1e-15 * max(b2, c2):
            return 0.0  # axis of symmetry: a spheroid spinning about its axis displaces no fluid
        return fluid_mass / 5.0 * (b2 - c2) ** 2 * (gamma - beta) / (2.0 * (b2 - c2) + (b2 + c2) * (beta - gamma))

    rotational = [
        rotation(b * b, c * c, beta0, gamma0),
        rotation(c * c, a * a, gamma0, alpha0),
        rotation(a * a, b * b, alpha0, beta0),
    ]
    return np.array(translation + rotational)


def roll_plane_derivative(hydro: Mapping[str, float], fin_arm_m: float, length_m: float) -> float:
    """``K'δd``: roll moment of the differential planes, from the NPS plane lift derivatives (per fin).

    A fin's lift is ``½ρu² S C_Lα δ``; the NPS heave derivatives give ``S C_Lα = |Z'δb/2| L²`` per bow fin and
    ``|Z'δs| L² / 2`` per stern fin. With the four planes at ``±y_fin`` deflected ``±δd``, the moment is
    ``K = ½ρu² y_fin (2 |Z'δb/2| + |Z'δs|) L² δd`` = ``r3 u² K'δd δd``.
    """
    return fin_arm_m / length_m * (2.0 * abs(hydro["Zdb2"]) + abs(hydro["Zds"]))


@cache
def _nominal_table() -> tuple[dict, InfanteGeometry, dict[str, float]]:
    with PARAMETERS_FILE.open("rb") as fh:
        table = tomllib.load(fh)
    geo, prop = table["geometry"], table["propulsion"]
    geometry = InfanteGeometry(
        length_m=float(geo["length_m"]),
        ellipsoid_semi_axes_m=tuple(float(s) for s in geo["ellipsoid_semi_axes_m"]),
        crossflow_height_m=float(geo["crossflow_height_m"]),
        crossflow_breadth_m=float(geo["crossflow_breadth_m"]),
        crossflow_strips=int(geo["crossflow_strips"]),
        fin_arm_m=float(geo["fin_arm_m"]),
        added_mass_coriolis=bool(geo["added_mass_coriolis"]),
        thrust_coefficient_factor=float(prop["thrust_coefficient_factor"]),
        max_rate_rad_s=float(prop["max_rate_rad_s"]),
    )
    hydro: dict[str, float] = {}
    for group in table["hydrodynamic"].values():
        hydro.update({name: float(value) for name, value in group.items()})
    # Derived coefficients (documented in parameters.toml): ellipsoid added mass in prime form, roll-plane derivative.
    rho, length = float(table["rigid_body"]["density_kg_m3"]), geometry.length_m
    # Lamb's factors of the ellipsoid's *shape*, applied to INFANTE's displaced volume m/ρ (neutral buoyancy): the
    # hull is boxier than the (L/2, 0.55, 0.30) ellipsoid, whose own volume is only 2/3 of INFANTE's.
    semi = geometry.ellipsoid_semi_axes_m
    volume_ratio = float(table["rigid_body"]["mass_kg"]) / rho / (4.0 / 3.0 * np.pi * semi[0] * semi[1] * semi[2])
    added = volume_ratio * ellipsoid_added_mass(semi, rho)
    for (name, power), value in zip(ADDED_MASS_TERMS, added):
        hydro[name] = -value / (0.5 * rho * length**power)
    hydro["Kdd"] = roll_plane_derivative(hydro, geometry.fin_arm_m, length)
    return table, geometry, hydro


def parameter_table() -> dict:
    """The raw ``parameters.toml`` contents (read once)."""
    return _nominal_table()[0]


def nominal_parameters(n_runs: int = 1) -> InfanteParameters:
    """``n_runs`` identical copies of the nominal INFANTE-surrogate parameter set."""
    table, geometry, hydro = _nominal_table()
    rb = table["rigid_body"]

    def rep(value) -> np.ndarray:
        arr = np.asarray(value, dtype=float)
        return np.repeat(arr[None, ...], n_runs, axis=0)

    return InfanteParameters(
        mass_kg=rep(rb["mass_kg"]),
        density_kg_m3=rep(rb["density_kg_m3"]),
        weight_n=rep(rb["weight_n"]),
        buoyancy_n=rep(rb["buoyancy_n"]),
        inertia_diag_kg_m2=rep(rb["inertia_diag_kg_m2"]),
        cg_b_m=rep(rb["cg_b_m"]),
        cb_b_m=rep(rb["cb_b_m"]),
        hydro=MappingProxyType({name: rep(value) for name, value in sorted(hydro.items())}),
        geometry=geometry,
    )


# -------------------------------------------------------------------------------------------------------------------
# Backend choice
# -------------------------------------------------------------------------------------------------------------------

#: Backend of plants built without ``backend=``: ``"numba"`` (the compiled kernel of :mod:`._kernels`), ``"numpy"``
#: (the reference path below), or None: numba when it imports. The environment variable
#: ``NAVBENCH_INFANTE_BACKEND`` sets it for a whole process (e.g. to run a study on the reference path).
DEFAULT_BACKEND: str | None = os.environ.get("NAVBENCH_INFANTE_BACKEND") or None
BACKENDS = ("numba", "numpy")

_KERNELS: list = []  # [module or None] once the numba import has been tried
_KERNEL_TAILS = ((3,), (3,), (3, 3), (5,))  # trailing shapes of vel_b, omega_b, mat_eb, fctrl
_F64 = np.dtype(np.float64)


def _plain(x, shape: tuple[int, ...]) -> bool:
    """Whether ``x`` is a C-contiguous float64 ndarray of ``shape`` (what the kernels take as it is)."""
    return type(x) is np.ndarray and x.dtype is _F64 and x.shape == shape and x.flags.c_contiguous


def _kernels():
    """:mod:`._kernels`, imported on first use (numba's import costs ~0.3 s), or None without numba."""
    if not _KERNELS:
        try:
            from navbench_infante import _kernels as module
        except ImportError:
            module = None
        _KERNELS.append(module)
    return _KERNELS[0]


def _resolve_backend(backend: str | None) -> str:
    backend = backend or DEFAULT_BACKEND or ("numba" if _kernels() is not None else "numpy")
    if backend not in BACKENDS:
        raise ValueError(f"unknown INFANTE plant backend {backend!r}: 'numba' or 'numpy'")
    if backend == "numba" and _kernels() is None:
        raise ImportError("the 'numba' INFANTE plant backend needs numba (pip install 'numba>=0.59')")
    return backend


# -------------------------------------------------------------------------------------------------------------------
# The plant
# -------------------------------------------------------------------------------------------------------------------


def _rigid_terms(mass, cg, inertia, net_weight, arm, added_mass=None) -> list[tuple[int, tuple[int, ...], np.ndarray]]:
    """Monomial terms ``(dof, factors, coefficient (N,))`` of ``τ_rest − C_RB(q) q [− C_A(q) q]``.

    ``C_RB q = [m(ω×v + ω×(ω×r_g)); m r_g×(ω×v) + ω×(I ω)]`` (Fossen 2011 eq. 3.60), written with
    ``(a×b)_i = Σ ε_ijk a_j b_k`` and ``ω×(ω×r) = ω (ω·r) − r |ω|²``, ``r×(ω×v) = ω (r·v) − v (r·ω)``.
    """
    terms: list[tuple[int, tuple[int, ...], np.ndarray]] = []
    for i in range(3):
        terms.append((i, (_GRAV[i],), net_weight))  # (W − B) g_b
        for k in range(3):
            terms.append((i, (_OMEGA[i], _OMEGA[k]), -mass * cg[:, k]))  # −m ω (ω·r_g)
            terms.append((i, (_OMEGA[k], _OMEGA[k]), mass * cg[:, i]))  # +m r_g |ω|²
            terms.append((3 + i, (_OMEGA[i], _VEL[k]), -mass * cg[:, k]))  # −m ω (r_g·v)
            terms.append((3 + i, (_VEL[i], _OMEGA[k]), mass * cg[:, k]))  # +m v (r_g·ω)
    for i, j, k, sign in _LEVI_CIVITA:
        terms.append((i, (_OMEGA[j], _VEL[k]), -sign * mass))  # −m ω×v
        terms.append((3 + i, (_OMEGA[j], _OMEGA[k]), -sign * inertia[:, k]))  # −ω×(I ω)
        terms.append((3 + i, (_GRAV[k],), sign * arm[:, j]))  # (W r_g − B r_b) × g_b
        if added_mass is not None:  # −C_A q = −[ω×(A_v v); v×(A_v v) + ω×(A_ω ω)]
            terms.append((i, (_OMEGA[j], _VEL[k]), -sign * added_mass[:, k]))
            terms.append((3 + i, (_VEL[j], _VEL[k]), -sign * added_mass[:, k]))
            terms.append((3 + i, (_OMEGA[j], _OMEGA[k]), -sign * added_mass[:, 3 + k]))
    return terms


# Variables τ is differentiated in by the sparse tables (the output blocks, in this order). Attitude enters only the
# restoring forces, linearly in g_b, so its Jacobian is a constant matrix applied outside them; u·ε(u, n) and the
# propeller term are chained into ∂/∂u and ∂/∂n afterwards.
_JAC_STATE = (_U, _V, _W, _P, _Q, _R, _UEPS, _PROP)
_JAC_FINS = (_DB2, _DS, _DD, _DR)

# Output columns of the (…, N, 6, X) result of InfanteDynamics._evaluate: q̇ itself, then ∂q̇/∂(v_b, ω, δλ, f_ctrl).
_COL_VALUE, _COL_VEL, _COL_OMEGA, _COL_ATT, _COL_FCTRL = 0, slice(1, 4), slice(4, 7), slice(7, 10), slice(10, 15)
_N_COLS_STATE, _N_COLS_FULL = 10, 15

# Cross-flow drag contributions (see InfanteDynamics._crossflow): per generalised force (dof, component i of the local
# flow (v + x r, w − x q), power k of x in the strip sum, sign of −d), and per velocity (column, component j it moves,
# extra power of x, sign): v and w move the two components directly, r and q through ±x.
_CROSSFLOW_DOFS = ((1, 0, 0, -1.0), (2, 1, 0, -1.0), (4, 1, 1, 1.0), (5, 0, 1, -1.0))
_CROSSFLOW_VARS = ((2, 0, 0, 1.0), (6, 0, 1, 1.0), (3, 1, 0, 1.0), (5, 1, 1, -1.0))
_CROSSFLOW_ROWS = [_V, _R, _W, _Q]  # [v, r; w, q]: what the two local-flow components are built from


class _MonomialBlock:
    """Rows ``start:start+M`` of the evaluation array: products of 2–4 augmented rows, sorted by degree."""

    def __init__(self, start: int, monomials: list[tuple[int, ...]]) -> None:
        self.start, self.size = start, len(monomials)
        degree = np.array([len(m) for m in monomials])
        assert np.all(np.diff(degree) >= 0) and (self.size == 0 or degree[0] >= 2)
        padded = np.array([m + (_ONE,) * (4 - len(m)) for m in monomials], dtype=np.intp).reshape(-1, 4)
        self.factors = tuple(padded.T)
        self.tail3, self.tail4 = int(np.searchsorted(degree, 3)), int(np.searchsorted(degree, 4))

    def evaluate(self, rows: np.ndarray) -> None:
        """Fill ``rows[start:start+M]`` (M, L, N) in place from the augmented rows ``rows[:16]``."""
        f0, f1, f2, f3 = self.factors
        out = rows[self.start : self.start + self.size]
        np.multiply(rows[f0], rows[f1], out=out)
        out[self.tail3 :] *= rows[f2[self.tail3 :]]
        out[self.tail4 :] *= rows[f3[self.tail4 :]]


class _SparsePolynomial:
    """``τ − C q`` except the cross-flow drag, and its derivatives in the augmented variables, as sparse sums.

    Every output (τ, and ∂τ/∂a for each ``a`` of ``_JAC_STATE + _JAC_FINS``) is ``Σ_e c_e(Θ) φ_{m(e)}``: one entry
    per (output, dof, monomial) with the coefficients of repeated terms summed here once, the exponent of ``a`` and
    the NPS plane scale (∂/∂δbc = 2 ∂/∂(δbp + δbs)) folded into ``c_e``. An evaluation is a gather of the entries'
    monomials, one product with the ``(E, 1, N)`` coefficients and a 0/1 ``(6, E)`` matrix product per output block,
    so its cost is a fixed handful of array operations whatever the number of terms. The monomials ``τ`` needs come
    first (``value_block``), those only the derivatives need after (``jac_block``).

    terms: ``(dof, factors, coefficient (N,))`` as built by :class:`InfanteDynamics`.
    """

    def __init__(self, terms, n_runs: int) -> None:
        plane_scale = dict(zip(_JAC_FINS, _PLANE_SCALE))
        value: dict[tuple[int, tuple[int, ...]], np.ndarray] = {}
        deriv: dict[tuple[int, int, tuple[int, ...]], np.ndarray] = {}
        for dof, cols, coef in terms:
            mono = tuple(sorted(cols))
            value[dof, mono] = value.get((dof, mono), 0.0) + coef
            for var in set(mono) & set(_JAC_STATE + _JAC_FINS):
                rest = list(mono)
                rest.remove(var)
                key = (var, dof, tuple(rest))
                deriv[key] = deriv.get(key, 0.0) + mono.count(var) * plane_scale.get(var, 1.0) * coef

        # Row of every monomial: () is the ONE row, (a,) the augmented row a, higher degrees follow row 16.
        def high(monos) -> list[tuple[int, ...]]:
            return sorted({m for m in monos if len(m) >= 2}, key=lambda m: (len(m), m))

        value_monos = high(m for _, m in value)
        known = set(value_monos)
        jac_monos = [m for m in high(m for _, _, m in deriv) if m not in known]
        self.value_block = _MonomialBlock(_N_AUG, value_monos)
        self.jac_block = _MonomialBlock(_N_AUG + len(value_monos), jac_monos)
        self.n_rows = _N_AUG + len(value_monos) + len(jac_monos)
        row = {m: _N_AUG + i for i, m in enumerate(value_monos + jac_monos)}
        row.update({(): _ONE, **{(a,): a for a in range(_N_AUG)}})

        def table(entries, n_out: int):
            """[(output, mono, coef)] -> rows (E,), coefficients (E, 1, N), 0/1 output map (n_out, E)."""
            entries = sorted(entries, key=lambda e: (e[0], row[e[1]]))
            rows = np.array([row[m] for _, m, _ in entries], dtype=np.intp)
            coef = np.stack([np.broadcast_to(c, (n_runs,)) for _, _, c in entries])[:, None, :]
            onehot = np.zeros((n_out, len(entries)))
            onehot[[o for o, _, _ in entries], np.arange(len(entries))] = 1.0
            return rows, coef, onehot

        self.value_rows, self.value_coef, self.value_onehot = table([(d, m, c) for (d, m), c in value.items()], 6)
        # Derivative entries grouped by dof (groups of similar size, unlike per-variable ones), padded to a common
        # width (row ONE, coefficient 0) so that one batched (6, B, W) @ (6, W, L·N) product sums them all into the
        # variables' blocks. Within a dof the state variables' entries come first: the state-only Jacobian is the
        # prefix of width ``state_width``.
        variables = _JAC_STATE + _JAC_FINS
        groups = [[[(variables.index(v), m, c) for (v, d, m), c in deriv.items() if d == dof and v in part]
                   for dof in range(6)] for part in (_JAC_STATE, _JAC_FINS)]
        self.state_width = max(len(g) for g in groups[0])
        width = self.state_width + max(len(g) for g in groups[1])
        self.jac_rows = np.full((6, width), _ONE, dtype=np.intp)
        self.jac_coef = np.zeros((6, width, 1, n_runs))
        self.jac_onehot = np.zeros((6, len(variables), width))
        for dof in range(6):
            for offset, group in ((0, groups[0][dof]), (self.state_width, groups[1][dof])):
                if group:
                    span = slice(offset, offset + len(group))
                    self.jac_rows[dof, span], self.jac_coef[dof, span], self.jac_onehot[dof, :, span] = table(
                        group, len(variables))

    def value(self, rows: np.ndarray) -> np.ndarray:
        """τ (6, L, N) from ``rows`` (R, L, N) whose augmented rows are set (fills the value monomials)."""
        self.value_block.evaluate(rows)
        terms = rows[self.value_rows]
        terms *= self.value_coef
        return _contract(self.value_onehot, terms.reshape(terms.shape[0], -1)).reshape(6, *rows.shape[1:])

    def derivatives(self, rows: np.ndarray, wrt_fins: bool) -> np.ndarray:
        """∂τ/∂a (6, B, L, N) for a in ``_JAC_STATE`` (+ ``_JAC_FINS``: B = 8 or 12); call after :meth:`value`."""
        self.jac_block.evaluate(rows)
        width, n_vars = (self.jac_rows.shape[1], 12) if wrt_fins else (self.state_width, 8)
        terms = rows[self.jac_rows[:, :width]]  # (6, W, L, N)
        terms *= self.jac_coef[:, :width]
        out = _contract(self.jac_onehot[:, :n_vars, :width], terms.reshape(6, width, -1))
        return out.reshape(6, n_vars, *rows.shape[1:])


class InfanteDynamics:
    """The INFANTE AUV surrogate's dynamics: ``(f_v, f_ω) = f(v_r, ω, R, f_ctrl; Θ)`` for ``N`` parameter sets at once
    (the registered plant, with its mission and perturbations, is :class:`navbench_infante.plant.InfantePlant`).

    Construction precomputes every dimensional coefficient and the inverse mass matrix ``(M_RB + M_A)⁻¹`` (N, 6, 6),
    so one evaluation costs a fixed handful of array operations whatever ``N`` is. The Jacobians are analytic
    (:meth:`accelerations_and_jacobians`).

    params: a batch of parameter sets (default: one nominal set). backend: ``"numba"`` (one compiled kernel per
    evaluation, :mod:`navbench_infante._kernels`, reading the same tables) or ``"numpy"`` (the reference path);
    None takes :data:`DEFAULT_BACKEND`, else numba when it imports. Both agree to rounding (summation order differs,
    see :mod:`navbench_infante._kernels`). ``backend`` can also be assigned on a built plant.
    """

    id = "infante"

    def __init__(self, params: InfanteParameters | None = None, *, backend: str | None = None) -> None:
        self.backend = backend
        params = nominal_parameters() if params is None else params
        self.params = params
        geo = params.geometry
        rho, length = params.density_kg_m3, geo.length_m
        r_k = {k: 0.5 * rho * length**k for k in range(2, 6)}  # (N,) each

        # Mass matrix M_RB + M_A (Fossen 2011 eq. 3.44 with I_o about the origin), inverted once per parameter set.
        mass, cg = params.mass_kg, params.cg_b_m
        m_rb = np.zeros((params.n_runs, 6, 6))
        m_rb[:, :3, :3] = mass[:, None, None] * np.eye(3)
        m_rb[:, :3, 3:] = -mass[:, None, None] * skew(cg)
        m_rb[:, 3:, :3] = mass[:, None, None] * skew(cg)
        m_rb[:, 3:, 3:] = params.inertia_diag_kg_m2[:, :, None] * np.eye(3)
        self.added_mass = np.stack(
            [-r_k[power] * params.hydro[name] for name, power in ADDED_MASS_TERMS], axis=-1
        )  # (N, 6), positive
        self.mass_matrix = m_rb + self.added_mass[:, :, None] * np.eye(6)
        self.mass_matrix_inv = np.linalg.inv(self.mass_matrix)

        # Restoring: τ_rest = [(W − B) g_b; (W r_g − B r_b) × g_b] with g_b = Rᵀ e_z (down, in b).
        self._net_weight = params.weight_n - params.buoyancy_n  # (N,)
        self._restoring_arm = params.weight_n[:, None] * cg - params.buoyancy_n[:, None] * params.cb_b_m  # (N, 3) N m
        # ∂τ_rest/∂g_b = [(W − B) I; [arm×]], stored (3, 6, 1, N) (g component, dof, lead, run) for the attitude rows.
        dtau_dg = np.concatenate([self._net_weight[:, None, None] * np.eye(3), skew(self._restoring_arm)], axis=1)
        self._dtau_dg = np.ascontiguousarray(dtau_dg.transpose(2, 1, 0)[:, :, None, :])

        # τ − C q is linear in the parameters: τ = Σ c(Θ) φ(q, R, f_ctrl) + τ_crossflow, with φ the monomials of _TERMS
        # and of the rigid-body/restoring terms, held as sparse tables (see _SparsePolynomial).
        terms = [(dof, cols, r_k[power] * params.hydro[name]) for dof, name, power, cols in _TERMS]
        terms += _rigid_terms(mass, cg, params.inertia_diag_kg_m2, self._net_weight, self._restoring_arm,
                              self.added_mass if geo.added_mass_coriolis else None)
        self._poly = _SparsePolynomial(terms, params.n_runs)

        # Propulsion: X_prop = r2 Cd0 (k n|k n| − u|u|) (the Cd0 term of _TERMS); ε(n) terms need u·ε(u, n).
        self._speed_per_rate = params.hydro["speed_per_rate_m"]  # (N,)
        c_t1 = geo.thrust_coefficient_factor * length**2 / 2.0
        self._ct1 = c_t1
        self._eps_den = np.sqrt(c_t1 + 1.0) - 1.0

        # Cross-flow strips (midpoint rule over the hull): positions x_s (S,) and ½ρ C_d h dx per strip, stored
        # (2, 1, 1, N) for the (component, strip, lead, run) arrays; strip-sum weights [1, x, x²] (3, S).
        n_strips = geo.crossflow_strips
        dx = length / n_strips
        self._x_strip = -length / 2.0 + dx * (np.arange(n_strips) + 0.5)
        self._cy = (0.5 * rho * params.hydro["Cdy"] * geo.crossflow_height_m * dx)[:, None]
        self._cz = (0.5 * rho * params.hydro["Cdz"] * geo.crossflow_breadth_m * dx)[:, None]
        self._c_cross = np.stack([self._cy[:, 0], self._cz[:, 0]])[:, None, None, :]
        self._strip_powers = self._x_strip[None, :] ** np.arange(3)[:, None]
        # (a, b) = (v + x r, w − x q) = local_flow @ [v, r; w, q]: one small matmul for both components.
        ones = np.ones(n_strips)
        self._local_flow = np.stack([np.stack([ones, self._x_strip], -1), np.stack([ones, -self._x_strip], -1)])
        # Flat gather/scatter plan of the strip sums into (column, dof) of the pre-M⁻¹ array: values, then Jacobian.
        value_plan = [(0, dof, 3 * i + k, s) for dof, i, k, s in _CROSSFLOW_DOFS]
        jac_plan = [(col, dof, 3 * (2 + 2 * i + j) + k + dk, s * sv)
                    for dof, i, k, s in _CROSSFLOW_DOFS for col, j, dk, sv in _CROSSFLOW_VARS]
        self._cross_value_plan = self._plan(value_plan)
        self._cross_full_plan = self._plan(value_plan + jac_plan)

    @property
    def backend(self) -> str:
        """``"numba"`` or ``"numpy"``: which implementation evaluates the model (assignable; None: the default)."""
        return self._backend

    @backend.setter
    def backend(self, value: str | None) -> None:
        self._backend = _resolve_backend(value)
        self._kernel_tables = None  # packed on the first compiled evaluation

    def _tables(self):
        """The compiled kernels' copy of this plant's tables (:func:`navbench_infante._kernels.pack`, flattened into
        the two arrays the kernels take), made once."""
        if self._kernel_tables is None:
            kernels = _KERNELS[0]
            self._kernel_tables = kernels.flatten(kernels.pack(self, (_ONE, _U, _P, _DB2, _UEPS, _PROP, _GX, _N_AUG),
                                                               _JAC_STATE + _JAC_FINS))
        return self._kernel_tables

    def _evaluate_compiled(self, vel_b, omega_b, mat_eb, fctrl, order: int, apply_minv: bool = True) -> np.ndarray:
        """:meth:`_evaluate` by the compiled kernel: (…, N, 6, X), or (order 0) (…, N, 6), q̇ if ``apply_minv``
        else τ − C q. Inputs with fewer leading axes than the others (a shared R or f_ctrl) are not copied."""
        kernels, tables = _KERNELS[0], self._tables()
        n_cols = kernels.N_COLS[order]
        n = vel_b.shape[0] if type(vel_b) is np.ndarray and vel_b.ndim == 2 else -1
        if (n >= 0 and _plain(vel_b, (n, 3)) and _plain(omega_b, (n, 3)) and _plain(mat_eb, (n, 3, 3))
                and _plain(fctrl, (n, 5))):
            # The common call (one point per run, (N, ·) each): the general path below with its shapes known.
            out = np.empty((n, 6, n_cols))
            kernels.run(tables, order, apply_minv, vel_b, omega_b, mat_eb, fctrl, out)  # (the reshapes in numba)
            return out.reshape(n, 6) if order == 0 else out
        # (Plain Python below: at N ~ 100 the numpy helpers' ~1-2 µs per call would be a sizeable part of the cost.)
        args = [x if type(x) is np.ndarray and x.dtype == np.float64 else np.asarray(x, dtype=float)
                for x in (vel_b, omega_b, mat_eb, fctrl)]
        n = args[0].shape[-2]
        leads = [x.shape[:x.ndim - 1 - len(tail)] for x, tail in zip(args, _KERNEL_TAILS)]
        lead = max(leads, key=len)
        if any(x_lead != lead and x_lead != () for x_lead in leads):
            lead = np.broadcast_shapes(*leads)
        n_lead = math.prod(lead)
        for i, (x, tail, x_lead) in enumerate(zip(args, _KERNEL_TAILS, leads)):
            if x_lead != lead and math.prod(x_lead) != 1:
                x = np.broadcast_to(x, (*lead, n, *tail))
            x = x.reshape(-1, n, *tail)  # (L or 1, N, tail)
            args[i] = x if x.flags.c_contiguous else np.ascontiguousarray(x)
        out = np.empty((n_lead, n, 6, n_cols))
        kernels.run(tables, order, apply_minv, *args, out)
        return out.reshape(*lead, n, 6) if order == 0 else out.reshape(*lead, n, 6, n_cols)

    @staticmethod
    def _plan(entries):
        cols, dofs, src, sign = (np.array(x) for x in zip(*entries))
        return cols, dofs, src, sign[:, None]

    @staticmethod
    def nominal_parameters(n_runs: int = 1) -> InfanteParameters:
        """See :func:`nominal_parameters`."""
        return nominal_parameters(n_runs)

    @property
    def n_runs(self) -> int:
        return self.params.n_runs

    @property
    def max_rate_rad_s(self) -> float:
        return self.params.geometry.max_rate_rad_s

    # -- evaluation core ---------------------------------------------------------------------------------------------

    def _augmented_rows(self, vel_b, omega_b, mat_eb, fctrl, with_jac: bool):
        """Rows (R, L, N) with the 16 augmented variables set, and (if with_jac) the propeller-term derivatives.

        Inputs (L, N, ·). Returns ``rows, (∂(uε)/∂u, ∂(uε)/∂n, ∂prop/∂u, ∂prop/∂n)`` (each (L, N), or None).
        """
        rows = np.empty((self._poly.n_rows, *vel_b.shape[:-1]))
        rows[_ONE] = 1.0
        rows[_U : _W + 1] = vel_b.transpose(2, 0, 1)
        rows[_P : _R + 1] = omega_b.transpose(2, 0, 1)
        rows[_DB2 : _DR + 1] = fctrl[..., :4].transpose(2, 0, 1)
        rows[_DB2] *= _PLANE_SCALE[0]
        rows[_GX : _GZ + 1] = mat_eb[..., 2, :].transpose(2, 0, 1)  # g_b = Rᵀ e_z: the third row of R

        # u·ε(u, n) of the NPS propeller-wake terms, written without 1/u: with η = k n/u,
        # u ε = −u + sgn(n) (√(u² + C_t1 k n|k n| sgn u) − |u|) / (√(C_t1 + 1) − 1); zero at the design point η = 1.
        u, n = rows[_U], fctrl[..., 4]  # (L, N)
        k = self._speed_per_rate
        k_n = k * n
        abs_kn, abs_u = np.abs(k_n), np.abs(u)
        sgn_u = np.where(u >= 0.0, 1.0, -1.0)  # sgn(0) = +1, so d|u|/du = sgn_u is the right derivative at u = 0
        inner = u * u + self._ct1 * k_n * abs_kn * sgn_u
        root = np.sqrt(np.maximum(inner, 0.0))
        sgn_n_den = np.sign(n) / self._eps_den
        rows[_UEPS] = -u + sgn_n_den * (root - abs_u)
        rows[_PROP] = k_n * abs_kn - u * abs_u
        if not with_jac:
            return rows, None
        # ∂root = ∂inner / (2 root); where the radicand is clipped (inner ≤ 0) the clipped root is flat: 1/∞ = 0.
        inv_root = 1.0 / np.where(inner > 0.0, root, np.inf)
        d_ueps_du = -1.0 + sgn_n_den * (u * inv_root - sgn_u)
        d_ueps_dn = sgn_n_den * (self._ct1 * k * abs_kn * sgn_u) * inv_root
        return rows, (d_ueps_du, d_ueps_dn, -2.0 * abs_u, 2.0 * k * abs_kn)

    def _crossflow(self, rows: np.ndarray, out: np.ndarray, with_jac: bool) -> None:
        """Add the strip-theory cross-flow drag (and its velocity Jacobian) into ``out`` (6, X, L, N) in place.

        At strip x the local cross-flow is ``(a, b) = (v + x r, w − x q)``; with ``s = |(a, b)|`` and
        ``D = (c_y a² + c_z b²)/s`` the strip force is ``−D (a, b)``; Y, Z sum it, M = −Σ x Z_s, N = Σ x Y_s. Its
        Jacobian in (a, b) is ``−(D I + (a, b)ᵀ (D_a, D_b))`` with ``D_j = j (2 c_j − D/s)/s`` — C¹ everywhere (the
        force is O(s²)), smooth except where a strip's (a, b) = 0, where the second derivative jumps.
        """
        lead = rows.shape[1:]
        n_strips = self._x_strip.size
        flow = _contract(self._local_flow, rows[_CROSSFLOW_ROWS].reshape(2, 2, -1))
        ab = flow.reshape(2, n_strips, *lead)  # (2, S, L, N)
        ab2 = ab * ab
        s2 = ab2[0] + ab2[1]
        s2 += 1e-30  # only guards 0/0 at zero cross-flow (the drag and its Jacobian are 0 there)
        inv_s = np.sqrt(s2)
        np.divide(1.0, inv_s, out=inv_s)
        ab2 *= self._c_cross
        drag = ab2[0]
        drag += ab2[1]
        drag *= inv_s  # D (S, L, N)
        stack = np.empty((6 if with_jac else 2, n_strips, *lead))
        np.multiply(drag, ab, out=stack[:2])
        if with_jac:
            grad = 2.0 * self._c_cross - drag * inv_s  # (2, S, L, N): D_j = a_j (2 c_j − D/s)/s
            grad *= ab
            grad *= inv_s
            np.multiply(ab[:, None], grad[None], out=stack[2:].reshape(2, 2, n_strips, *lead))
            stack[2] += drag
            stack[5] += drag
        sums = _contract(self._strip_powers, stack.reshape(len(stack), n_strips, -1))
        cols, dofs, src, sign = self._cross_full_plan if with_jac else self._cross_value_plan
        out[dofs, cols] += (sign * sums.reshape(-1, sums.shape[-1])[src]).reshape(len(src), *lead)

    def _evaluate(self, vel_b, omega_b, mat_eb, fctrl, order: int) -> np.ndarray:
        """``q̇`` and (order 1) ∂q̇/∂(v_b, ω, δλ), (order 2) also ∂q̇/∂f_ctrl, as (…, N, 6, X), X = 1, 10 or 15.

        order 0 returns τ − C q (…, N, 6) instead (no M⁻¹).
        """
        if self._backend == "numba":
            return self._evaluate_compiled(vel_b, omega_b, mat_eb, fctrl, order, apply_minv=False)
        lead, n = vel_b.shape[:-2], vel_b.shape[-2]

        def flat(x, tail):  # (…, N, tail) -> (L, N, tail), broadcasting to vel_b's leading axes
            if x.shape[:-len(tail)] != (*lead, n):
                x = np.broadcast_to(x, (*lead, n, *tail))
            return x.reshape(-1, n, *tail)

        vel, omega, mat, ctrl = flat(vel_b, (3,)), flat(omega_b, (3,)), flat(mat_eb, (3, 3)), flat(fctrl, (5,))
        rows, dprop = self._augmented_rows(vel, omega, mat, ctrl, with_jac=order > 0)
        tau = self._poly.value(rows)
        if order == 0:
            self._crossflow(rows, tau[:, None], with_jac=False)
            return tau.transpose(1, 2, 0).reshape(*lead, n, 6)

        n_cols = _N_COLS_STATE if order == 1 else _N_COLS_FULL
        jac = self._poly.derivatives(rows, wrt_fins=order == 2)  # (6, B, L, N)
        pre = np.empty((6, n_cols, *tau.shape[1:]))  # (6, X, L, N): ∂τ columns before M⁻¹
        pre[:, _COL_VALUE] = tau
        pre[:, 1:7] = jac[:, :6]
        d_ueps_du, d_ueps_dn, d_prop_du, d_prop_dn = dprop
        j_ueps, j_prop = jac[:, 6], jac[:, 7]  # chain rule through u·ε(u, n) and the propeller term
        pre[:, 1] += j_ueps * d_ueps_du + j_prop * d_prop_du
        # Attitude (left perturbation exp([ε×]) R, ε in e): ∂g_b/∂ε = Rᵀ[e_z×] = [R₁ᵀ, −R₀ᵀ, 0] (rows R_i of R).
        rows_r = mat[..., :2, :].transpose(2, 3, 0, 1)  # (2, 3, L, N)
        dtau_dg = self._dtau_dg
        pre[:, 7] = (dtau_dg * rows_r[1][:, None]).sum(0)
        pre[:, 8] = (dtau_dg * rows_r[0][:, None]).sum(0)
        pre[:, 8] *= -1.0
        pre[:, 9] = 0.0  # yaw leaves g_b unchanged
        if order == 2:
            pre[:, 10:14] = jac[:, 8:12]
            pre[:, 14] = j_ueps * d_ueps_dn + j_prop * d_prop_dn
        self._crossflow(rows, pre, with_jac=True)
        # One batched (N, 6, 6) @ (N, 6, X) product on a run-major copy (strided operands make matmul 5x slower).
        out = np.matmul(self.mass_matrix_inv, np.ascontiguousarray(pre.transpose(2, 3, 0, 1)))
        return out.reshape(*lead, n, 6, n_cols)

    # -- public evaluation -------------------------------------------------------------------------------------------

    def generalized_force(self, vel_b, omega_b, mat_eb, fctrl) -> np.ndarray:
        """Right-hand side ``τ − C_RB(q_r) q_r`` (…, N, 6) in N and N m; inputs (…, N, 3|3×3|5), water-relative."""
        return self._evaluate(vel_b, omega_b, mat_eb, fctrl, order=0)

    def q_dot(self, vel_b, omega_b, mat_eb, fctrl) -> np.ndarray:
        """``q̇_r = (M_RB + M_A)⁻¹ (τ − C q)`` stacked ``[f_v, f_ω]`` (…, N, 6)."""
        if self._backend == "numba":
            return self._evaluate_compiled(vel_b, omega_b, mat_eb, fctrl, order=0)
        tau = self._evaluate(vel_b, omega_b, mat_eb, fctrl, order=0)
        return np.einsum("nij,...nj->...ni", self.mass_matrix_inv, tau)

    def accelerations(self, vel_b, omega_b, mat_eb, fctrl) -> tuple[np.ndarray, np.ndarray]:
        """``(f_v, f_ω)`` of eqs. (12)–(13): d(v_r)/dt (N, 3) m/s² and dω/dt (N, 3) rad/s².

        vel_b (N, 3) water-relative body velocity m/s · omega_b (N, 3) rad/s · mat_eb (N, 3, 3) · fctrl (N, 5).
        """
        qd = self.q_dot(vel_b, omega_b, mat_eb, fctrl)
        return qd[..., :3], qd[..., 3:]

    @property
    def held_input_rk4(self):
        """The compiled RK4 step an embedded-model aiding source integrates, or None on the numpy backend.

        A callable ``(omega_b, vel_free_b, vel_held_b, mat_eb, fctrl, dt) -> (omega_b, vel_free_b)``, all (N, ·):
        one RK4 step of ``ω̇ = f_ω(v_held, ω)`` and ``v̇_free = f_v(v_free, ω)`` with R and f_ctrl held (the VD
        source's ω̂ and its diagnostic velocity), in one kernel call instead of four stacked :meth:`accelerations`
        calls and their glue. Same bits as that numpy formula on this backend (``tests/test_infante_kernels.py``).
        """
        return self._held_input_rk4 if self._backend == "numba" else None

    def _held_input_rk4(self, omega_b, vel_free_b, vel_held_b, mat_eb, fctrl, dt):
        kernels, tables = _KERNELS[0], self._tables()
        f64 = np.ascontiguousarray
        n = omega_b.shape[0]
        omega_out, vel_out = np.empty((n, 3)), np.empty((n, 3))
        kernels.run_held_input_rk4(tables, float(dt), f64(omega_b, float), f64(vel_free_b, float),
                                   f64(vel_held_b, float), f64(mat_eb, float), f64(fctrl, float), omega_out, vel_out)
        return omega_out, vel_out

    def linear_acceleration(self, vel_b, omega_b, mat_eb, fctrl) -> np.ndarray:
        """``f_v`` alone (N, 3) m/s² (rows 0–2 of ``M⁻¹``; τ is needed whole because ``M⁻¹`` couples the axes)."""
        tau = self.generalized_force(vel_b, omega_b, mat_eb, fctrl)
        return np.einsum("nij,...nj->...ni", self.mass_matrix_inv[:, :3], tau)

    def angular_acceleration(self, vel_b, omega_b, mat_eb, fctrl) -> np.ndarray:
        """``f_ω`` alone (N, 3) rad/s²."""
        tau = self.generalized_force(vel_b, omega_b, mat_eb, fctrl)
        return np.einsum("nij,...nj->...ni", self.mass_matrix_inv[:, 3:], tau)

    # -- Jacobians ---------------------------------------------------------------------------------------------------

    def accelerations_and_jacobians(self, vel_b, omega_b, mat_eb, fctrl, *, wrt_fctrl: bool = False):
        """``(f_v, f_ω, jac)`` with the analytic Jacobians of ``q̇_r = [f_v; f_ω]`` (rows), in one evaluation.

        Inputs as :meth:`accelerations` (…, N, ·). ``jac``: ``{"vel": (…, N, 6, 3), "omega": (…, N, 6, 3),
        "att": (…, N, 6, 3)}`` (+ ``"fctrl": (…, N, 6, 5)`` if ``wrt_fctrl``), all views of one array. ``att`` is
        w.r.t. the left perturbation ``R(δλ) = exp([δλ×]) R`` (δλ in e, as the estimate's error of :mod:`navbench`);
        only the restoring forces depend on it, and ``∂(Rᵀ e_z)/∂δλ = Rᵀ[e_z×]``.

        Every term is polynomial in (v, ω, f_ctrl, g_b) except the cross-flow strips (C¹, smooth away from a strip's
        zero cross-flow) and the propeller terms ``|u|``, ``sgn u``, ``sgn n`` and ``√(·)``: at ``u = 0`` the model
        itself jumps (u·ε switches branch) and the Jacobian returned is the ``u ≥ 0`` one-sided derivative; where the
        radicand of u·ε is clipped at 0 (reversed flow through the propeller) its derivative is taken as 0, and next
        to that boundary it grows like 1/√(radicand).
        """
        out = self._evaluate(vel_b, omega_b, mat_eb, fctrl, order=2 if wrt_fctrl else 1)
        jac = {"vel": out[..., _COL_VEL], "omega": out[..., _COL_OMEGA], "att": out[..., _COL_ATT]}
        if wrt_fctrl:
            jac["fctrl"] = out[..., _COL_FCTRL]
        return out[..., :3, _COL_VALUE], out[..., 3:, _COL_VALUE], jac

    def jacobians(self, vel_b, omega_b, mat_eb, fctrl) -> dict[str, np.ndarray]:
        """Analytic Jacobians of ``q̇_r = [f_v; f_ω]`` (rows) at the given point, for every run in one vectorised call.

        Returns ``{"vel": (N, 6, 3), "omega": (N, 6, 3), "fctrl": (N, 6, 5), "att": (N, 6, 3)}``; see
        :meth:`accelerations_and_jacobians` (``att``: left perturbation ``exp([δλ×]) R``, δλ in e).
        """
        return self.accelerations_and_jacobians(vel_b, omega_b, mat_eb, fctrl, wrt_fctrl=True)[2]

    #: Central-difference steps of :meth:`finite_difference_jacobians` for velocity (m/s), angular rate (rad/s), fins
    #: (rad) and propeller rate (rad/s). The model is polynomial of degree ≤ 4 in these except for the ε(n) and
    #: cross-flow terms, so the truncation error h²/6·f''' is ~1e-11 relative at h = 1e-5, and the rounding error
    #: eps·|τ|/(|M| h) ~ 1e-10 m/s² per unit.
    JACOBIAN_STEPS = (1e-5, 1e-5, 1e-5, 1e-3)

    def finite_difference_jacobians(self, vel_b, omega_b, mat_eb, fctrl) -> dict[str, np.ndarray]:
        """Central-difference ``vel``, ``omega``, ``fctrl`` Jacobians (and the analytic ``att``), as :meth:`jacobians`.

        The 2·11 perturbed inputs are stacked on a leading axis (one plant call). Kept as a cross-check and a
        baseline for ``benchmarks/bench_plant.py``; inputs (N, ·).
        """
        h_v, h_w, h_fin, h_n = self.JACOBIAN_STEPS
        steps = np.array([h_v] * 3 + [h_w] * 3 + [h_fin] * 4 + [h_n])
        n_in = steps.size
        x0 = np.concatenate([vel_b, omega_b, fctrl], axis=-1)  # (N, 11)
        delta = np.concatenate([np.diag(steps), -np.diag(steps)])  # (22, 11)
        x = x0[None] + delta[:, None, :]  # (22, N, 11)
        qd = self.q_dot(x[..., :3], x[..., 3:6], np.broadcast_to(mat_eb, (2 * n_in, *mat_eb.shape)), x[..., 6:])
        jac = np.moveaxis((qd[:n_in] - qd[n_in:]) / (2.0 * steps)[:, None, None], 0, -1)  # (N, 6, 11)

        dg_datt = np.swapaxes(mat_eb, -1, -2) @ skew(np.array([0.0, 0.0, 1.0]))  # (N, 3, 3)
        dtau = np.concatenate(
            [self._net_weight[:, None, None] * dg_datt, skew(self._restoring_arm) @ dg_datt], axis=-2
        )  # (N, 6, 3)
        return {
            "vel": jac[..., 0:3],
            "omega": jac[..., 3:6],
            "fctrl": jac[..., 6:11],
            "att": self.mass_matrix_inv @ dtau,
        }
