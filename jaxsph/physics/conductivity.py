"""Artificial conductivity (Price 2008 eqs. 28, 30; Price 2012 eq. 104): smooths u across a
contact discontinuity so that pressure is continuous there (removes the "pressure blip"):

    du_i/dt += sum_j m_j alpha_u v_sig^u (u_i - u_j) F_ij / rho_ij,
    v_sig^u = sqrt(|P_i - P_j| / rho_ij),   F_ij = r_hat_ij . grad_i W_ij = dW/dr <= 0,

with rho_ij the pair mean and grad W the mean of grad W(h_i), grad W(h_j). F_ij <= 0 makes
it a diffusion (u_i > u_j lowers u_i). Every factor but (u_i - u_j) is symmetric in i, j,
so sum_i m_i du_i/dt = 0 pairwise: total energy is conserved to round-off (on a symmetric
pair list). alpha_u comes from params["conductivity"]["alpha_u"] (Price 2008 used 1).
No time-step limit of its own: the diffusion number alpha_u v_sig^u dt / h stays below
the Courant number because v_sig^u <= c_ij up to O(1) (|Delta P| / rho <= P / rho).
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxsph.arrays import dot
from jaxsph.kernels import Kernel
from jaxsph.physics.common import symmetric_grad_w
from jaxsph.physics.term import Term
from jaxsph.state import Rates


def conductivity(kernel: Kernel) -> Term:
    """The Price (2008) artificial conductivity term "conductivity" (see module docstring)."""

    def rates(state, fields, pairs, params):
        alpha_u = params["conductivity"]["alpha_u"]
        grad_w = symmetric_grad_w(kernel, pairs, fields.smoothing_length, True)
        ok = pairs.mask & (pairs.r > 0)
        r_safe = jnp.where(ok, pairs.r, 1.0)
        f_ij = jnp.where(ok, dot(grad_w, pairs.dx) / r_safe, 0.0)
        rho_ij = 0.5 * (pairs.at_i(fields.density) + pairs.at_j(fields.density))
        dp = jnp.abs(pairs.at_i(fields.pressure) - pairs.at_j(fields.pressure)) / rho_ij
        positive = ok & (dp > 0)
        v_sig_u = jnp.where(positive, jnp.sqrt(jnp.where(positive, dp, 1.0)), 0.0)
        u = state.internal_energy
        du_ij = pairs.at_i(u) - pairs.at_j(u)
        m_j = jnp.where(ok, pairs.at_j(state.mass), 0.0)
        du = pairs.sum(m_j * alpha_u * v_sig_u * du_ij * f_ij / rho_ij)
        return Rates(jnp.zeros_like(state.velocity), du, {})

    return Term("conductivity", rates)
