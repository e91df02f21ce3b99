"""Pair helpers shared by the hydrodynamic terms."""

from __future__ import annotations

import jax.numpy as jnp

from jaxsph.arrays import dot
from jaxsph.kernels import Kernel
from jaxsph.state import Pairs


def symmetric_grad_w(kernel: Kernel, pairs: Pairs, smoothing_length, symmetrise: bool):
    """grad_i W_ij: [P, dim]; the mean of grad W(h_i) and grad W(h_j) when `symmetrise`
    (SPEC, variable h), else grad W(h_i) (exact when h is one value for all)."""
    grad = kernel.grad_w(pairs.dx, pairs.r, pairs.at_i(smoothing_length))
    if symmetrise:
        grad = 0.5 * (grad + kernel.grad_w(pairs.dx, pairs.r, pairs.at_j(smoothing_length)))
    return jnp.where(pairs.mask[:, None], grad, 0.0)


def within_support(kernel: Kernel, pairs: Pairs, smoothing_length):
    """[P] bool: the pair interacts, r_ij < support * max(h_i, h_j).

    Signal speeds and time-step maxima run over these pairs only, so they do not depend
    on which extra candidates (skin, head-room) a neighbour search happens to list.
    """
    reach = kernel.support * jnp.maximum(pairs.at_i(smoothing_length),
                                         pairs.at_j(smoothing_length))
    return pairs.mask & (pairs.r < reach)


def courant_speed(kernel: Kernel, state, fields, pairs: Pairs):
    """c_i + max_j max(-v_ij . r_ij / |r_ij|, 0) over the pairs within support: [n], the
    signal speed of the hydro term's Courant limit dt_i = C_CFL h_i / (this)."""
    v_ij = relative_velocity(state.velocity, pairs)
    safe_r = jnp.where(pairs.mask & (pairs.r > 0), pairs.r, 1.0)
    w_ij = jnp.where(pairs.mask, dot(v_ij, pairs.dx) / safe_r, 0.0)
    near = within_support(kernel, pairs, fields.smoothing_length)
    approach = pairs.max(jnp.where(near, jnp.maximum(-w_ij, 0.0), 0.0), initial=0.0)
    return fields.sound_speed + approach


def relative_velocity(velocity, pairs: Pairs):
    """v_i - v_j: [P, dim], zero on padded slots."""
    return jnp.where(pairs.mask[:, None], pairs.at_i(velocity) - pairs.at_j(velocity), 0.0)



def courant_limits(cfl, smoothing_length, signal):
    """Per-particle C_CFL h_i / s_i: [n], inf where the signal speed s_i is 0.

    Double-where: a particle with no signal speed (P = 0 and nothing approaching) sets no
    limit, and the gradient stays finite (h / max(s, tiny) would have derivative -inf
    there, and jnp.min's zero cotangent times inf is NaN).
    """
    positive = signal > 0
    # C_CFL inside the where: C_CFL * inf would give d/dC_CFL = inf, and 0 * inf = NaN.
    return jnp.where(positive, cfl * smoothing_length / jnp.where(positive, signal, 1.0),
                     jnp.inf)
