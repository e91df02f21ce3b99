"""Pressure force and adiabatic heating, the symmetric SPH form (SPEC; Monaghan 1992 eqs. 3.3, 3.9):

    dv_i/dt = - sum_j m_j (P_i/rho_i^2 + P_j/rho_j^2) grad_i W_ij
    du_i/dt = (P_i/rho_i^2) sum_j m_j (v_i - v_j) . grad_i W_ij

Pairwise antisymmetric, so linear momentum is conserved to round-off. The time-step
limit is the Courant condition dt = C_CFL min_i h_i / c_i (params["timestep"]["cfl"]);
the viscous signal velocity is added by the viscosity term when it is present.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxsph.kernels import Kernel
from jaxsph.physics.common import relative_velocity, symmetric_grad_w
from jaxsph.physics.term import Term
from jaxsph.state import Rates


def hydro(kernel: Kernel, *, symmetrise: bool = False) -> Term:
    """The hydrodynamic term.

    Args:
      kernel: smoothing kernel.
      symmetrise: average grad W(h_i), grad W(h_j) (needed when h varies across pairs).
    """

    def rates(state, fields, pairs, params):
        grad_w = symmetric_grad_w(kernel, pairs, fields.smoothing_length, symmetrise)
        p_rho2 = fields.pressure / fields.density**2
        p_i, p_j = p_rho2[:, None], p_rho2[pairs.j]
        m_j = jnp.where(pairs.mask, state.mass[pairs.j], 0.0)
        acc = -jnp.sum((m_j * (p_i + p_j))[..., None] * grad_w, axis=1)
        v_ij = relative_velocity(state.velocity, pairs)
        du = p_rho2 * jnp.sum(m_j * jnp.sum(v_ij * grad_w, axis=-1), axis=1)
        return Rates(acc, du, {})

    def max_dt(state, fields, pairs, params):
        c = jnp.maximum(fields.sound_speed, jnp.finfo(fields.sound_speed.dtype).tiny)
        return params["timestep"]["cfl"] * jnp.min(fields.smoothing_length / c)

    return Term("hydro", rates, max_dt)
