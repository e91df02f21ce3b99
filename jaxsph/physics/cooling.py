"""Radiative cooling of primordial gas as an operator split around the hydro step.

`cooling(units=..., t_floor=1e4)` returns a `Term` with an `operator` (see physics.term):
u -> u(t + dt) at fixed density for the collisional-ionisation-equilibrium H/He cooling
function of Katz, Weinberg & Hernquist (1996; `cooling_rates`), integrated *exactly*
(Townsend 2009, ApJS 181, 391, sec. 2) on a piecewise power-law table of
Lambda(u) = Lambda(T(u)), T(u) with the equilibrium mean molecular weight. The step is stable
and monotone for any dt, never goes below the floor u(T_floor), never heats, and sets no dt
limit unless `dt_factor` asks for a cooling-time limiter. The radiated specific energy is
added to State.extra["radiated"], so u + radiated is conserved per particle to round-off.
Differentiable: params["cooling"]["scale"] multiplies Lambda. With a uniform UV background
(`photo`), `implicit_integrate` (backward Euler, photo-ionisation equilibrium) replaces the
exact integration.

Units: u in code units of a `CodeUnits` / `jaxsph.units.UnitSystem` (default GALACTIC:
kpc, 1e10 Msun, km/s, so u in (km/s)^2 and t in kpc / (km/s) = 0.9778 Gyr); density in
code units; T in K;
n_H = X rho / m_p in cm^-3 with X = 0.76; gamma = 5/3 (u = 3/2 k T / (mu m_p)).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from jaxsph.physics import cooling_rates as rates_
from jaxsph.physics.term import Term
from jaxsph.state import RADIATED as _RADIATED
from jaxsph.state import require_extra, zero_rates

KPC_CM = 3.0856775814913673e21
MSUN_G = 1.3271244e26 / 6.67430e-8   # GM_sun (IAU 2015) / G (CODATA 2018), as jaxsph.units
RADIATED = _RADIATED            # the State.extra key this term owns (the energy ledger)
EXTRA_INIT = {RADIATED: lambda state, params: 0.0}   # nothing radiated at the start
EXTRA_FIELDS = (RADIATED,)


class CodeUnits(NamedTuple):
    """cgs values of the code's mass, length and time units. Same field names as
    `jaxsph.units.UnitSystem` (issue 12), which can be passed wherever a CodeUnits is."""

    mass_cgs: float
    length_cgs: float
    time_cgs: float


def density_cgs(units) -> float:
    """g cm^-3 per code density unit."""
    return units.mass_cgs / units.length_cgs**3


def specific_energy_cgs(units) -> float:
    """erg g^-1 per code specific-energy unit, (U_L / U_t)^2."""
    return (units.length_cgs / units.time_cgs) ** 2


# kpc, 1e10 Msun, km/s (GADGET's galactic units): U_t = kpc / (km/s) = 0.9778 Gyr.
GALACTIC = CodeUnits(mass_cgs=1e10 * MSUN_G, length_cgs=KPC_CM, time_cgs=KPC_CM / 1e5)


def hydrogen_density(density, units=GALACTIC):
    """n_H [cm^-3] = X rho / m_p of a code density."""
    return rates_.HYDROGEN_FRACTION * density * density_cgs(units) / rates_.PROTON_MASS


def code_density(n_H, units=GALACTIC):
    """Code density of hydrogen density n_H [cm^-3] (inverse of `hydrogen_density`)."""
    return n_H * rates_.PROTON_MASS / (rates_.HYDROGEN_FRACTION * density_cgs(units))


def lambda_to_code(units=GALACTIC) -> float:
    """Factor c with du/dt [code] = -c rho [code] Lambda/n_H^2 [erg cm^3 s^-1]:
    du/dt = -n_H^2 Lambda / rho = -(X / m_p)^2 rho Lambda, converted to code units."""
    x_over_mp = rates_.HYDROGEN_FRACTION / rates_.PROTON_MASS
    return (x_over_mp**2 * density_cgs(units) * units.time_cgs / specific_energy_cgs(units))


class CoolingTable(NamedTuple):
    """Piecewise power law Lambda(u) on N nodes (numpy float64, code units).

    Attributes:
      log_u: [N] log of u at the nodes (node 0 is the floor).
      log_t: [N] log T [K] at the nodes.
      log_rate: [N] log of L(u) = c Lambda(T(u)) (du/dt = -rho L), clipped below at
        `clip` times its maximum.
      slope: [N-1] alpha_k = dlog L / dlog u on segment k.
      y: [N] Townsend's temporal evolution function at the nodes, Y_{N-1} = 0 (his eq. 24,
        in u instead of T): Y(u) = (L_ref / u_ref) int_u^{u_ref} du' / L(u').
      weight: [N-1] (L_ref / u_ref) u_k / L_k.
      rate_ref: L_ref / u_ref = L(u_{N-1}) / u_{N-1}.
    """

    log_u: np.ndarray
    log_t: np.ndarray
    log_rate: np.ndarray
    slope: np.ndarray
    y: np.ndarray
    weight: np.ndarray
    rate_ref: float


def _segment_integral(s, la, lb, xp):
    """int_{e^la}^{e^lb} x^(s - 1) dx = (e^{s lb} - e^{s la}) / s (lb - la at s = 0)."""
    small = xp.abs(s) < 1e-9
    s_safe = xp.where(small, 1.0, s)
    power = xp.exp(s_safe * la) * xp.expm1(s_safe * (lb - la)) / s_safe
    return xp.where(small, lb - la, power)


def make_table(units=GALACTIC, t_floor: float = 1e4, t_max: float = 1e9,
               dlog10_t: float = 0.005, clip: float = 1e-10) -> CoolingTable:
    """Tabulate the KWH96 collisional-equilibrium cooling for `exact_integrate`.

    Nodes are uniform in log10 T from t_floor to t_max (above t_max the last power law is
    extrapolated: free-free, Lambda ~ T^0.5). Lambda below `clip` x its maximum is raised
    to it (below ~8000 K Lambda falls like exp(-118348 / T); the clip keeps Y finite in
    float32 and only acts with floors below ~9000 K, where cooling times exceed 1e10 x the
    shortest).
    """
    if not (10.0 <= t_floor < t_max):
        raise ValueError(f"cooling t_floor must be in [10, t_max = {t_max:g}) K, got {t_floor!r}")
    if not (0 < dlog10_t <= 0.1):
        raise ValueError(f"cooling table spacing dlog10_t must be in (0, 0.1], got {dlog10_t!r}")
    n = int(math.ceil(math.log10(t_max / t_floor) / dlog10_t)) + 1
    temperature = np.logspace(math.log10(t_floor), math.log10(t_max), n)
    u = rates_.specific_energy(temperature) / specific_energy_cgs(units)
    rate = lambda_to_code(units) * rates_.net_cooling(temperature)
    rate = np.maximum(rate, clip * rate.max())
    log_u, log_rate = np.log(u), np.log(rate)
    if not np.all(np.diff(log_u) > 0):
        raise ValueError("u(T) is not increasing on the table; use a finer dlog10_t")
    lb = np.diff(log_u)
    slope = np.diff(log_rate) / lb
    rate_ref = rate[-1] / u[-1]
    weight = rate_ref * u[:-1] / rate[:-1]
    pieces = weight * _segment_integral(1.0 - slope, np.zeros_like(lb), lb, np)
    y = np.concatenate([np.cumsum(pieces[::-1])[::-1], [0.0]])
    return CoolingTable(log_u=log_u, log_t=np.log(temperature), log_rate=log_rate,
                        slope=slope, y=y, weight=weight, rate_ref=float(rate_ref))


def _segment(nodes, x):
    return jnp.clip(jnp.searchsorted(nodes, x, side="right") - 1, 0, nodes.shape[0] - 2)


def temperature(table: CoolingTable, u):
    """T [K] of code u [n] (log-log interpolation of the table; T ~ u extrapolated outside)."""
    dtype = jnp.result_type(u)
    log_u, log_t = jnp.asarray(table.log_u, dtype), jnp.asarray(table.log_t, dtype)
    lu = jnp.log(u)
    k = _segment(log_u, lu)
    inside = (lu >= log_u[0]) & (lu <= log_u[-1])
    slope = jnp.where(inside, (log_t[k + 1] - log_t[k]) / (log_u[k + 1] - log_u[k]), 1.0)
    base = jnp.where(lu < log_u[0], 0, k)
    return jnp.exp(log_t[base] + slope * (lu - log_u[base]))


def cooling_rate(table: CoolingTable, u, density, scale=1.0):
    """du/dt [code] = -scale rho L(u) of the tabulated power law; 0 at and below the floor."""
    dtype = jnp.result_type(u)
    log_u = jnp.asarray(table.log_u, dtype)
    lu = jnp.log(u)
    k = _segment(log_u, lu)
    log_l = jnp.asarray(table.log_rate, dtype)[k] + jnp.asarray(table.slope, dtype)[k] * (
        lu - log_u[k])
    return jnp.where(lu > log_u[0], -scale * density * jnp.exp(log_l), 0.0)


def exact_integrate(table: CoolingTable, u, density, dt, scale=1.0):
    """u after cooling for dt at fixed density: Townsend (2009) exact integration.

    Y(u_new) = Y(u) + (L_ref / u_ref) scale rho dt (his eq. 26), inverted on the segment
    that holds it (eq. 28 for a power-law segment). Exact for the tabulated Lambda, so
    stable and monotone for any dt; u_new >= u_floor; u <= u_floor is left unchanged.

    Args:
      table: from `make_table`.  u: [n] code specific energy.  density: [n] code density.
      dt: [] or [n] time step (>= 0).  scale: [] multiplier on Lambda.
    Returns:
      [n] new u (dtype of u).
    """
    dtype = jnp.result_type(u)
    log_u = jnp.asarray(table.log_u, dtype)
    slope = jnp.asarray(table.slope, dtype)
    y_nodes = jnp.asarray(table.y, dtype)
    weight = jnp.asarray(table.weight, dtype)
    above_floor = u > jnp.exp(log_u[0])
    lu = jnp.log(jnp.where(above_floor, u, jnp.exp(log_u[-1])))
    k = _segment(log_u, lu)
    lb = log_u[k + 1] - log_u[k]
    y_u = y_nodes[k + 1] + weight[k] * _segment_integral(1.0 - slope[k], lu - log_u[k], lb, jnp)
    y_new = y_u + jnp.asarray(table.rate_ref, dtype) * scale * density * dt
    # Segment j holds y_new: Y_{j+1} <= y_new < Y_j (Y falls with u, so search -Y).
    j = _segment(-y_nodes, -y_new)
    lb = log_u[j + 1] - log_u[j]
    s = 1.0 - slope[j]
    d = (y_new - y_nodes[j + 1]) / weight[j]    # = int_{x_new}^{e^lb} x^(s-1) dx, x = u / u_j
    small = jnp.abs(s) < 1e-9
    s_safe = jnp.where(small, 1.0, s)
    arg = jnp.maximum(-s_safe * d * jnp.exp(-s_safe * lb), -1.0 + jnp.finfo(dtype).eps)
    la = jnp.where(small, lb - d, lb + jnp.log1p(arg) / s_safe)
    u_new = jnp.exp(log_u[j] + la)
    u_new = jnp.where(y_new >= y_nodes[0], jnp.exp(log_u[0]), u_new)
    u_new = jnp.minimum(u_new, u)     # round-off must not heat
    return jnp.where(above_floor & (y_new > y_u), u_new, u)


def cooling(*, units=GALACTIC, t_floor: float = 1e4, dt_factor: float | None = None,
            dlog10_t: float = 0.005, photo: dict | None = None) -> Term:
    """The cooling Term: an operator (state, fields, params, dt) -> state, no rates.

    Args:
      units: the code unit system of u, rho and t.
      t_floor: temperature floor [K]: cooling stops there (and never heats gas below it).
      dt_factor: None (default): no dt limit. Otherwise the limiter dt <= dt_factor * t_cool,
        t_cool = u / |du/dt|, for runs where the hydro-cooling coupling needs resolving.
      dlog10_t: table spacing in log10 T.
      photo: optional uniform UV background {cooling_rates.PHOTO_KEYS: value}: then the
        operator is `implicit_integrate` (backward Euler on the photo-ionisation
        equilibrium rates, first order in dt, stable for any dt) instead of the exact
        collisional-equilibrium integration; no cooling-time limiter with it.
    Needs params["cooling"]["scale"] ([] multiplier on Lambda, 1 for KWH96) and the state
    field extra["radiated"] (`init_radiated`).
    """
    if dt_factor is not None and not dt_factor > 0:
        raise ValueError(f"cooling dt_factor must be > 0 or None, got {dt_factor!r}")
    if photo is not None:
        rates_._check_photo(photo, 1.0)
        if dt_factor is not None:
            raise ValueError("cooling: the cooling-time limiter (dt_factor) is not available "
                             "with a UV background (photo); use one or the other")
    table = make_table(units, t_floor=t_floor, dlog10_t=dlog10_t)

    def rates(state, fields, pairs, params):
        return zero_rates(state)

    def operator(state, fields, params, dt):
        u = state.internal_energy
        if photo is None:
            u_new = exact_integrate(table, u, fields.density, dt, params["cooling"]["scale"])
        else:
            u_new = implicit_integrate(u, fields.density, dt, photo, units=units,
                                       t_floor=t_floor, scale=params["cooling"]["scale"])
        radiated = require_extra(state, RADIATED, "cooling")
        extra = {**state.extra, RADIATED: radiated + (u - u_new)}
        return state.replace(internal_energy=u_new, extra=extra)

    if dt_factor is None:
        return Term("cooling", rates, operator=operator, extra_init=EXTRA_INIT)

    def dt_limits(state, fields, pairs, params):
        u = state.internal_energy
        du = jnp.abs(cooling_rate(table, u, fields.density, params["cooling"]["scale"]))
        cooling_on = du > 0
        t_cool = u / jnp.where(cooling_on, du, 1.0)
        return {"cooling time": jnp.where(cooling_on, dt_factor * t_cool, jnp.inf)}

    def max_dt(state, fields, pairs, params):
        return jnp.min(dt_limits(state, fields, pairs, params)["cooling time"])

    return Term("cooling", rates, max_dt, dt_limits, operator, extra_init=EXTRA_INIT)


def cooling_params(scale: float = 1.0, dtype=None) -> dict:
    """params["cooling"] of the cooling term."""
    return {"scale": jnp.asarray(scale, dtype)}


def init_radiated(state):
    """`state` with extra["radiated"] = 0 (the specific energy radiated so far)."""
    return state.replace(extra={**state.extra, RADIATED: jnp.zeros_like(state.internal_energy)})


def u_from_temperature(T, units=GALACTIC):
    """Code u of temperature T [K] in collisional equilibrium (numpy float64)."""
    return rates_.specific_energy(np.asarray(T, np.float64)) / specific_energy_cgs(units)


def temperature_from_u(u, units=GALACTIC):
    """T [K] of code u in collisional equilibrium, exact (bisection; numpy float64)."""
    return rates_.temperature(np.asarray(u, np.float64) * specific_energy_cgs(units))


def implicit_integrate(u, density, dt, photo: dict, *, units=GALACTIC, t_floor: float = 1e4,
                       t_max: float = 1e9, scale=1.0, iterations: int = 60):
    """u after dt of cooling and photo-heating at fixed density, backward Euler:

        u(T_new) = u - dt scale (X / m_p)^2 rho Lambda_net(T_new, n_H)   (code units)

    with Lambda_net and u(T) of the photo-ionisation equilibrium at the particle's n_H
    (`cooling_rates`, KWH96 eqs. 33-38 iterated in n_e). Stable for any dt, first order in
    dt; as dt -> inf it lands on the thermal equilibrium Lambda_net = 0 nearest to T (a
    fixed point of the scheme). The root is bracketed on the side of T the net rate points
    to and found by bisection in log T; one Newton step without gradient through the
    bracket gives the implicit-function derivative. T stays in [t_floor, t_max].

    Args:
      u: [n] code specific energy.  density: [n] code density.  dt: [] or [n].
      photo: {cooling_rates.PHOTO_KEYS: value} (static floats).
    Returns:
      [n] new u.
    """
    import jax

    n_H = hydrogen_density(density, units)
    c = lambda_to_code(units)
    e_unit = specific_energy_cgs(units)

    def u_of(log_t):
        return rates_.specific_energy(jnp.exp(log_t), n_H, photo) / e_unit

    def residual(log_t):
        lam = rates_.net_cooling(jnp.exp(log_t), n_H, photo)
        return u_of(log_t) - u + dt * scale * c * density * lam

    lo0 = jnp.full_like(u, math.log(t_floor))
    hi0 = jnp.full_like(u, math.log(t_max))
    # T(u) itself: bisection of u_of(log T) = u.
    def bisect(f, lo, hi):
        def body(_, bounds):
            lo, hi = bounds
            mid = 0.5 * (lo + hi)
            neg = f(mid) < 0
            return jnp.where(neg, mid, lo), jnp.where(neg, hi, mid)
        lo, hi = jax.lax.fori_loop(0, iterations, body, (lo, hi))
        return 0.5 * (lo + hi)

    log_t_old = bisect(lambda lt: u_of(lt) - u, lo0, hi0)
    cooling_side = residual(log_t_old) >= 0          # net cooling: the root is below T
    lo = jnp.where(cooling_side, lo0, log_t_old)
    hi = jnp.where(cooling_side, log_t_old, hi0)
    root = jax.lax.stop_gradient(bisect(residual, lo, hi))
    # Newton step for the derivative (dT/dtheta = -dG/dtheta / G'); at the root it moves
    # nothing (G = 0), so the value is the bisection's.
    g, g_prime = jax.jvp(residual, (root,), (jnp.ones_like(root),))
    log_t = root - g / jax.lax.stop_gradient(g_prime)
    floor_hit = residual(lo0) >= 0                    # no root above the floor
    log_t = jnp.where(cooling_side & floor_hit, lo0, log_t)
    return jnp.where(u > 0, u_of(log_t), u)
