"""Monaghan (1992) artificial viscosity (SPEC; Monaghan 1992 eqs. 4.1-4.2):

    Pi_ij = (-alpha c_ij mu_ij + beta mu_ij^2) / rho_ij   if v_ij . r_ij < 0, else 0
    mu_ij = h_ij v_ij . r_ij / (|r_ij|^2 + epsilon h_ij^2)
    dv_i/dt += - sum_j m_j Pi_ij grad_i W_ij
    du_i/dt += 1/2 sum_j m_j Pi_ij v_ij . grad_i W_ij

c_ij, rho_ij, h_ij are pair means; alpha, beta, epsilon come from params["viscosity"]
so they can be differentiated. Its time-step limit adds the viscous signal velocity
(Monaghan 1992 eq. 4.7 / Monaghan 1989):
    dt_i = C_CFL h_i / (c_i + 1.2 (alpha c_i + beta max_j |mu_ij|)).
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxsph.kernels import Kernel
from jaxsph.physics.common import relative_velocity, symmetric_grad_w
from jaxsph.physics.term import Term
from jaxsph.state import Rates


def _mu(state, fields, pairs, epsilon):
    """mu_ij [n, k] for approaching pairs (0 otherwise) and v_ij [n, k, dim]."""
    v_ij = relative_velocity(state.velocity, pairs)
    vr = jnp.sum(v_ij * pairs.dx, axis=-1)
    h = fields.smoothing_length
    h_ij = 0.5 * (h[:, None] + h[pairs.j])
    approaching = pairs.mask & (vr < 0)
    mu = jnp.where(approaching, h_ij * vr / (pairs.r**2 + epsilon * h_ij**2), 0.0)
    return mu, v_ij


def monaghan_viscosity(kernel: Kernel, *, symmetrise: bool = False) -> Term:
    """The Monaghan (1992) viscosity term (see module docstring)."""

    def rates(state, fields, pairs, params):
        visc = params["viscosity"]
        mu, v_ij = _mu(state, fields, pairs, visc["epsilon"])
        c_ij = 0.5 * (fields.sound_speed[:, None] + fields.sound_speed[pairs.j])
        rho_ij = 0.5 * (fields.density[:, None] + fields.density[pairs.j])
        pi_ij = (-visc["alpha"] * c_ij * mu + visc["beta"] * mu**2) / rho_ij
        m_pi = jnp.where(pairs.mask, state.mass[pairs.j] * pi_ij, 0.0)
        grad_w = symmetric_grad_w(kernel, pairs, fields.smoothing_length, symmetrise)
        acc = -jnp.sum(m_pi[..., None] * grad_w, axis=1)
        du = 0.5 * jnp.sum(m_pi * jnp.sum(v_ij * grad_w, axis=-1), axis=1)
        return Rates(acc, du, {})

    def max_dt(state, fields, pairs, params):
        visc = params["viscosity"]
        mu, _ = _mu(state, fields, pairs, visc["epsilon"])
        c = fields.sound_speed
        signal = c + 1.2 * (visc["alpha"] * c + visc["beta"] * jnp.max(jnp.abs(mu), axis=1))
        signal = jnp.maximum(signal, jnp.finfo(c.dtype).tiny)
        return params["timestep"]["cfl"] * jnp.min(fields.smoothing_length / signal)

    return Term("viscosity", rates, max_dt)
