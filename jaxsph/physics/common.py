"""Pair helpers shared by the hydrodynamic terms."""

from __future__ import annotations

import jax.numpy as jnp

from jaxsph.kernels import Kernel
from jaxsph.state import Pairs


def symmetric_grad_w(kernel: Kernel, pairs: Pairs, smoothing_length, symmetrise: bool):
    """grad_i W_ij: [n, k, dim]; the mean of grad W(h_i) and grad W(h_j) when `symmetrise`
    (SPEC, variable h), else grad W(h_i) (exact when h is one value for all)."""
    h_i = smoothing_length[:, None]
    grad = kernel.grad_w(pairs.dx, pairs.r, h_i)
    if symmetrise:
        grad = 0.5 * (grad + kernel.grad_w(pairs.dx, pairs.r, smoothing_length[pairs.j]))
    return jnp.where(pairs.mask[..., None], grad, 0.0)


def relative_velocity(velocity, pairs: Pairs):
    """v_i - v_j: [n, k, dim], zero on padded slots."""
    return jnp.where(pairs.mask[..., None], velocity[:, None, :] - velocity[pairs.j], 0.0)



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
