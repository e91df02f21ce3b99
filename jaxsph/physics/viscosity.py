"""Artificial viscosity: Monaghan (1992) mu_ij form (SPEC) and Monaghan (1997) signal-velocity form.

Monaghan (1992) eqs. 4.1-4.2 (SPEC):
    Pi_ij = (-alpha c_ij mu_ij + beta mu_ij^2) / rho_ij   if v_ij . r_ij < 0, else 0
    mu_ij = h_ij v_ij . r_ij / (|r_ij|^2 + epsilon h_ij^2)
Monaghan (1997) eqs. 4.2-4.3 ("SPH and Riemann solvers"), w_ij = v_ij . r_ij / |r_ij|:
    Pi_ij = -alpha v_sig w_ij / (2 rho_ij),  v_sig = c_i + c_j - 3 w_ij   if w_ij < 0, else 0
Both enter the equations in the same way:
    dv_i/dt += - sum_j m_j Pi_ij grad_i W_ij
    du_i/dt += 1/2 sum_j m_j Pi_ij v_ij . grad_i W_ij
(pairwise antisymmetric: momentum and total energy are conserved). c_ij, rho_ij, h_ij are
pair means; alpha, beta, epsilon come from params["viscosity"] (differentiable).

A `switch` (jaxsph.physics.switches) scales Pi_ij by the pair mean s_ij = (s_i + s_j)/2 of a
per-particle factor s_i in [0, 1] (Balsara 1995; alpha_i / alpha for the time-dependent
switches, so params["viscosity"]["alpha"] is then alpha_max and beta keeps its ratio to alpha).
Time-step limits (the larger signal speed, unswitched, so the step never depends on s_i;
maxima over interacting pairs, r_ij < support max(h_i, h_j)):
    mu form:     dt_i = C_CFL h_i / (c_i + 1.2 (alpha c_i + beta max_j |mu_ij|))  (Monaghan 1992 eq. 4.7)
    signal form: dt_i = C_CFL h_i / max_j v_sig,ij  (v_sig,ij = c_i + c_j when no pair approaches;
                 Monaghan 1997 eq. 4.8; SWIFT / GADGET-2 use the same signal speed)
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxsph.arrays import dot
from jaxsph.kernels import Kernel
from jaxsph.physics.common import (
    courant_limits,
    relative_velocity,
    symmetric_grad_w,
    within_support,
)
from jaxsph.physics.term import Term, limited_term
from jaxsph.state import Rates

VISCOSITY_FORMS = ("monaghan", "signal")
VISCOUS = "viscous signal (C_CFL h / v_sig)"


def _mu(state, fields, pairs, epsilon):
    """mu_ij [P] for approaching pairs (0 otherwise) and v_ij [P, dim]."""
    v_ij = relative_velocity(state.velocity, pairs)
    vr = dot(v_ij, pairs.dx)
    h = fields.smoothing_length
    h_ij = 0.5 * (pairs.at_i(h) + pairs.at_j(h))
    approaching = pairs.mask & (vr < 0)
    # double-where: self pairs and padded slots have r = 0, so with epsilon = 0 the
    # unselected branch would be 0 / 0 and make the gradient NaN.
    denominator = jnp.where(approaching, pairs.r**2 + epsilon * h_ij**2, 1.0)
    mu = jnp.where(approaching, h_ij * vr / denominator, 0.0)
    return mu, v_ij


def approach_speed(state, pairs):
    """w_ij = min(v_ij . r_ij / |r_ij|, 0): [P] (<= 0, zero on padded and receding pairs)
    and v_ij [P, dim]. Double-where keeps the gradient finite at r = 0."""
    v_ij = relative_velocity(state.velocity, pairs)
    vr = dot(v_ij, pairs.dx)
    ok = pairs.mask & (pairs.r > 0)
    w = jnp.where(ok, vr / jnp.where(ok, pairs.r, 1.0), 0.0)
    return jnp.minimum(w, 0.0), v_ij


def signal_speed(state, fields, pairs):
    """Pair signal speed v_sig,ij = c_i + c_j - 3 w_ij [P] (Monaghan 1997 eq. 4.3), zero on
    padded slots, and w_ij [P], v_ij [P, dim]."""
    w, v_ij = approach_speed(state, pairs)
    c = fields.sound_speed
    v_sig = jnp.where(pairs.mask, pairs.at_i(c) + pairs.at_j(c) - 3.0 * w, 0.0)
    return v_sig, w, v_ij


def _pair_factor(switch, state, fields, pairs, params):
    """s_ij [P] = mean of the switch's per-particle factors, or None without a switch."""
    if switch is None:
        return None
    s = switch.factor(state, fields, pairs, params)
    return 0.5 * (pairs.at_i(s) + pairs.at_j(s))


def _viscous_rates(kernel, symmetrise, state, fields, pairs, pi_ij, v_ij):
    m_pi = jnp.where(pairs.mask, pairs.at_j(state.mass) * pi_ij, 0.0)
    grad_w = symmetric_grad_w(kernel, pairs, fields.smoothing_length, symmetrise)
    acc, du = pairs.sums(-m_pi[:, None] * grad_w, m_pi * dot(v_ij, grad_w))
    return Rates(acc, 0.5 * du, {})


def _check(symmetrise, switch, who):
    if not isinstance(symmetrise, bool):
        raise ValueError(f"{who}: symmetrise must be a bool, got {symmetrise!r}")
    if switch is not None and not hasattr(switch, "factor"):
        raise ValueError(f"{who}: switch must be None or a Switch from "
                         f"jaxsph.physics.switches.get_switch, got {switch!r}")


def monaghan_viscosity(kernel: Kernel, *, symmetrise: bool = False, switch=None) -> Term:
    """The Monaghan (1992) mu_ij viscosity term (see module docstring).

    Args:
      kernel: smoothing kernel.
      symmetrise: mean of grad W(h_i), grad W(h_j) (variable h).
      switch: None or a `switches.Switch` scaling Pi_ij per pair.
    Returns:
      Term "viscosity" reading params["viscosity"] = {"alpha", "beta", "epsilon"}.
    """
    _check(symmetrise, switch, "monaghan_viscosity")

    def rates(state, fields, pairs, params):
        visc = params["viscosity"]
        mu, v_ij = _mu(state, fields, pairs, visc["epsilon"])
        c_ij = 0.5 * (pairs.at_i(fields.sound_speed) + pairs.at_j(fields.sound_speed))
        rho_ij = 0.5 * (pairs.at_i(fields.density) + pairs.at_j(fields.density))
        pi_ij = (-visc["alpha"] * c_ij * mu + visc["beta"] * mu**2) / rho_ij
        s_ij = _pair_factor(switch, state, fields, pairs, params)
        if s_ij is not None:
            pi_ij = s_ij * pi_ij
        return _viscous_rates(kernel, symmetrise, state, fields, pairs, pi_ij, v_ij)

    def dt_limits(state, fields, pairs, params):
        visc = params["viscosity"]
        mu, _ = _mu(state, fields, pairs, visc["epsilon"])
        c = fields.sound_speed
        near = within_support(kernel, pairs, fields.smoothing_length)
        mu_max = pairs.max(jnp.where(near, jnp.abs(mu), 0.0))
        signal = c + 1.2 * (visc["alpha"] * c + visc["beta"] * mu_max)
        return {VISCOUS: courant_limits(params["timestep"]["cfl"], fields.smoothing_length,
                                        signal)}

    return limited_term("viscosity", rates, dt_limits)


def signal_viscosity(kernel: Kernel, *, symmetrise: bool = False, switch=None) -> Term:
    """The Monaghan (1997) signal-velocity viscosity term (see module docstring).

    Args:
      kernel: smoothing kernel.
      symmetrise: mean of grad W(h_i), grad W(h_j) (variable h).
      switch: None or a `switches.Switch` scaling Pi_ij per pair.
    Returns:
      Term "viscosity" reading params["viscosity"]["alpha"] (beta, epsilon unused).
    """
    _check(symmetrise, switch, "signal_viscosity")

    def rates(state, fields, pairs, params):
        v_sig, w, v_ij = signal_speed(state, fields, pairs)
        rho_ij = 0.5 * (pairs.at_i(fields.density) + pairs.at_j(fields.density))
        pi_ij = -params["viscosity"]["alpha"] * v_sig * w / (2.0 * rho_ij)
        s_ij = _pair_factor(switch, state, fields, pairs, params)
        if s_ij is not None:
            pi_ij = s_ij * pi_ij
        return _viscous_rates(kernel, symmetrise, state, fields, pairs, pi_ij, v_ij)

    def dt_limits(state, fields, pairs, params):
        v_sig, _, _ = signal_speed(state, fields, pairs)
        # An isolated particle (no partner) still has its own sound speed as a signal.
        near = within_support(kernel, pairs, fields.smoothing_length)
        v_max = jnp.maximum(pairs.max(jnp.where(near, v_sig, 0.0)), fields.sound_speed)
        return {VISCOUS: courant_limits(params["timestep"]["cfl"], fields.smoothing_length,
                                        v_max)}

    return limited_term("viscosity", rates, dt_limits)


def get_viscosity(form: str, kernel: Kernel, *, symmetrise: bool = False, switch=None) -> Term:
    """The viscosity term called `form` ("monaghan" or "signal")."""
    if form == "monaghan":
        return monaghan_viscosity(kernel, symmetrise=symmetrise, switch=switch)
    if form == "signal":
        return signal_viscosity(kernel, symmetrise=symmetrise, switch=switch)
    raise ValueError(f"unknown viscosity {form!r}; valid: {', '.join(VISCOSITY_FORMS)}")
