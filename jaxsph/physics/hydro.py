"""Pressure force and adiabatic heating, the symmetric SPH form (SPEC; Monaghan 1992 eqs. 3.3, 3.9):

    dv_i/dt = - sum_j m_j (P_i/rho_i^2 + P_j/rho_j^2) grad_i W_ij
    du_i/dt = (P_i/rho_i^2) sum_j m_j (v_i - v_j) . grad_i W_ij

or, with `grad_h=True`, the grad-h form for variable h (SPEC; Springel & Hernquist 2002
eqs. 7, 9 in energy form; Price 2012 eqs. 34-35), W_ij(h) = W(|r_i - r_j|, h):

    dv_i/dt = - sum_j m_j [P_i/(Omega_i rho_i^2) grad_i W_ij(h_i) + P_j/(Omega_j rho_j^2) grad_i W_ij(h_j)]
    du_i/dt = P_i/(Omega_i rho_i^2) sum_j m_j (v_i - v_j) . grad_i W_ij(h_i)

or, with `formulation="pressure-energy"`, the pressure-energy form (Saitoh & Makino 2013
eqs. 15-16; Hopkins 2013 eqs. 17-19 with h from the mass density, x~ = m): the pressure is
the smoothed energy density P_i = sum_j (gamma-1) m_j u_j W_ij(h_i) (self included) instead
of (gamma-1) rho_i u_i, continuous across a contact discontinuity where rho jumps and P
does not, so the contact feels no spurious "surface tension" (the square test):

    dv_i/dt = - sum_j m_j [A_i ((gamma-1) u_j - g_i) grad_i W_ij(h_i)
                           + A_j ((gamma-1) u_i - g_j) grad_i W_ij(h_j)]
    du_i/dt = A_i sum_j m_j ((gamma-1) u_j - g_i) (v_i - v_j) . grad_i W_ij(h_i)
    A_i = (gamma-1) u_i / P_i,   g_i = h_i / (d rho_i Omega_i) dP_i/dh_i

(Hopkins' f_ij = 1 - g_i / ((gamma-1) u_j); g = 0 for fixed h). With one u for every
particle it is the density-energy form exactly (P_i = (gamma-1) u rho_i, f_ij = 1/Omega_i);
sum_i m_i (du_i/dt + v_i . dv_i/dt) = 0 pair by pair, so total energy is conserved by the
semi-discrete equations. Ideal gas only (P = (gamma-1) rho u defines the weights). The
Fields' pressure stays (gamma-1) rho u (snapshots, EOS, viscosity); the smoothed P is the
term's own, one pair sum over the force pairs.

With `gradients="integral"` either form takes the integral-approach gradients of
physics.gradients (G_ij(h_i), G_ij(h_j) for grad_i W_ij(h_i), grad_i W_ij(h_j); Rosswog 2015
eqs. 29-30), exact for linear fields on any particle distribution, without the grad-h
corrections (Omega = 1, f_ij = 1), their matrices built with V = m / rho in both forms
(pressure-energy's own volumes (gamma-1) m u / P were tried: 1.3x worse on a smooth
pressure gradient, and no better at the square's corners; experiments/results/formulations.md).

All are pairwise antisymmetric, so linear momentum is conserved to round-off. With
grad-h, du_i/dt = (P_i/rho_i^2) d rho_i/dt of the summed density at the solved h
(Price 2012 eq. 31), so u stays on its adiabat. The time-step limit is the Courant
condition dt = C_CFL min_i h_i / (c_i + max_j max(-v_ij . r_ij / |r_ij|, 0))
(params["timestep"]["cfl"]): SPEC's C_CFL h / c plus the fastest approach speed of a
neighbour; the viscous signal velocity is added by the viscosity term when present.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxsph.arrays import dot
from jaxsph.density import density_and_h_derivatives
from jaxsph.kernels import Kernel
from jaxsph.physics.common import (
    courant_limits,
    courant_speed,
    relative_velocity,
    symmetric_grad_w,
)
from jaxsph.physics.gradients import integral_gradients
from jaxsph.physics.term import Term, limited_term
from jaxsph.state import Rates

CFL = "CFL (C_CFL h / (c + v_approach))"
FORMULATIONS = ("density-energy", "pressure-energy")
GRADIENTS = ("kernel", "integral")


def hydro(kernel: Kernel, *, symmetrise: bool = False, grad_h: bool = False,
          formulation: str = "density-energy", gradients: str = "kernel") -> Term:
    """The hydrodynamic term.

    Args:
      kernel: smoothing kernel.
      symmetrise: average grad W(h_i), grad W(h_j) (variable h without grad-h terms).
        Has no effect with `grad_h`, which pairs each pressure with its own h.
      grad_h: the grad-h (Omega) form; needs fields.omega from a variable-h density
        stage (`jaxsph.smoothing.variable_density`). With Omega = 1 and one h for all it
        equals the default form.
      formulation: "density-energy" (P = (gamma-1) rho u) or "pressure-energy" (the
        smoothed P above; with grad_h its f_ij terms, else f_ij = 1).
      gradients: "kernel" (grad W) or "integral": the integral-approach G_ij of
        physics.gradients in place of grad W(h_i), grad W(h_j), in the forms without the
        grad-h terms (Rosswog 2015 eqs. 29-30: Omega = 1, f_ij = 1; h still solved).
    """
    if not isinstance(symmetrise, bool) or not isinstance(grad_h, bool):
        raise ValueError(f"hydro: symmetrise and grad_h must be bools, got "  # noqa: TRY004
                         f"symmetrise={symmetrise!r}, grad_h={grad_h!r}")
    if gradients not in GRADIENTS:
        raise ValueError(f"hydro: gradients must be one of {GRADIENTS}, got {gradients!r}")
    if formulation not in FORMULATIONS:
        raise ValueError(f"hydro: formulation must be one of {FORMULATIONS}, "
                         f"got {formulation!r}")

    def gradient_pair(state, fields, pairs):
        """(grad_i W_ij(h_i), grad_i W_ij(h_j)) or their integral-approach replacements
        (volumes m / rho); without grad_h one array twice (grad W(h_i), or with
        `symmetrise` its mean with grad W(h_j))."""
        h = fields.smoothing_length
        if gradients == "integral":
            return integral_gradients(kernel, state.mass / fields.density, h, pairs)
        if grad_h:
            return (symmetric_grad_w(kernel, pairs, h, False),
                    kernel.grad_w(pairs.dx, pairs.r, pairs.at_j(h)))
        grad = symmetric_grad_w(kernel, pairs, h, symmetrise)
        return grad, grad

    def rates(state, fields, pairs, params):
        grad_w, _ = gradient_pair(state, fields, pairs)
        p_rho2 = fields.pressure / fields.density**2
        m_j = pairs.at_j(state.mass)
        v_ij = relative_velocity(state.velocity, pairs)
        acc, du = pairs.sums(
            -(m_j * (pairs.at_i(p_rho2) + pairs.at_j(p_rho2)))[:, None] * grad_w,
            m_j * dot(v_ij, grad_w))
        return Rates(acc, p_rho2 * du, {})

    def rates_grad_h(state, fields, pairs, params):
        grad_i, grad_j = gradient_pair(state, fields, pairs)          # grad W_ij(h_i), (h_j)
        a = fields.pressure / (fields.omega * fields.density**2)
        m_j = pairs.at_j(state.mass)
        v_ij = relative_velocity(state.velocity, pairs)
        acc, du = pairs.sums(
            -m_j[:, None] * (pairs.at_i(a)[:, None] * grad_i + pairs.at_j(a)[:, None] * grad_j),
            m_j * dot(v_ij, grad_i))
        return Rates(acc, a * du, {})

    def rates_general(state, fields, pairs, params):
        # -m_j (w_i G_i + w_j G_j) and m_j w_i v_ij . G_i with the form's pair weights
        if formulation == "pressure-energy":
            h = fields.smoothing_length
            e = (params["eos"]["gamma"] - 1.0) * state.internal_energy    # (gamma-1) u
            with_f = grad_h and gradients == "kernel"
            p_bar = density_and_h_derivatives(kernel, state.mass * e, h, pairs,
                                              order=1 if with_f else 0)
            # A_i = 0 where P_i = 0 (cold gas all round: no pressure force; double-where
            # keeps the gradient finite)
            warm = p_bar[0] > 0
            a = jnp.where(warm, e / jnp.where(warm, p_bar[0], 1.0), 0.0)
            g = (h * p_bar[1] / (kernel.dim * fields.density * fields.omega) if with_f
                 else jnp.zeros_like(a))
            weight_i = pairs.at_i(a) * (pairs.at_j(e) - pairs.at_i(g))   # A_i ((g-1) u_j - g_i)
            weight_j = pairs.at_j(a) * (pairs.at_i(e) - pairs.at_j(g))
        else:       # integral gradients, density-energy: P / rho^2 (no Omega)
            a = fields.pressure / fields.density**2
            weight_i, weight_j = pairs.at_i(a), pairs.at_j(a)
        grad_i, grad_j = gradient_pair(state, fields, pairs)
        m_j = pairs.at_j(state.mass)
        v_ij = relative_velocity(state.velocity, pairs)
        acc, du = pairs.sums(
            -m_j[:, None] * (weight_i[:, None] * grad_i + weight_j[:, None] * grad_j),
            m_j * weight_i * dot(v_ij, grad_i))
        return Rates(acc, du, {})

    def dt_limits(state, fields, pairs, params):
        # Courant condition with the pairwise approach speed added to c_i: without it an
        # inviscid run (alpha = beta = 0) lets particles cross within one step where a cold
        # gas is hit by a fast flow (Problem 3: c = 0.12 against v ~ 20).
        return {CFL: courant_limits(params["timestep"]["cfl"], fields.smoothing_length,
                                    courant_speed(kernel, state, fields, pairs))}

    if formulation == "pressure-energy" or gradients == "integral":
        chosen = rates_general
    else:
        chosen = rates_grad_h if grad_h else rates
    return limited_term("hydro", chosen, dt_limits)
