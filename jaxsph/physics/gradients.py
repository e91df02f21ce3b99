"""Integral-approach gradients (Garcia-Senz, Cabezon & Escartin 2012; Rosswog 2015 sec. 2.3).

The kernel gradient grad_i W_ij(h) of standard SPH is replaced by

    G_ij(h_i) = C_i (r_j - r_i) W_ij(h_i),   C_i = tau_i^-1,
    tau_i = sum_j V_j (r_j - r_i) (r_j - r_i)^T W_ij(h_i)

(Rosswog 2015 eqs. 23-26) with particle volumes V_j (physics.hydro passes m_j / rho_j),
for which sum_j V_j (f_j - f_i) G_ij = grad f exactly when f is
linear, on any particle distribution: the zeroth- and first-order errors of the kernel
gradient (the noise of a disordered or sheared lattice) are gone from the pressure
force. Used in the pairwise-antisymmetric forms (physics.hydro), G_ij(h_i) with the
matrix of i and G_ij(h_j) = C_j (r_j - r_i) W_ij(h_j) with that of j, momentum and energy
are still conserved to round-off.

A particle whose tau is near-singular (fewer than d independent neighbour directions:
det tau_i <= DET_FLOOR (tr tau_i / d)^d) keeps the kernel gradient.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxsph.kernels import Kernel
from jaxsph.state import Pairs

DET_FLOOR = 1e-6


def upper_entries(dim: int):
    """The (a, b), a <= b, entries of a symmetric dim x dim matrix."""
    return [(a, b) for a in range(dim) for b in range(a, dim)]


def symmetric_inverse(t, dim: int):
    """(C [n, dim, dim] = t^-1, ok [n]) of the symmetric matrices whose upper entries are
    t[(a, b)] [n] (closed form: the adjugate over the determinant)."""
    def e(a, b):
        return t[(min(a, b), max(a, b))]

    if dim == 1:
        det = e(0, 0)
        adj = [[jnp.ones_like(det)]]
    elif dim == 2:
        det = e(0, 0) * e(1, 1) - e(0, 1) ** 2
        adj = [[e(1, 1), -e(0, 1)], [-e(0, 1), e(0, 0)]]
    else:
        c00 = e(1, 1) * e(2, 2) - e(1, 2) ** 2
        c01 = e(0, 2) * e(1, 2) - e(0, 1) * e(2, 2)
        c02 = e(0, 1) * e(1, 2) - e(0, 2) * e(1, 1)
        c11 = e(0, 0) * e(2, 2) - e(0, 2) ** 2
        c12 = e(0, 1) * e(0, 2) - e(0, 0) * e(1, 2)
        c22 = e(0, 0) * e(1, 1) - e(0, 1) ** 2
        det = e(0, 0) * c00 + e(0, 1) * c01 + e(0, 2) * c02
        adj = [[c00, c01, c02], [c01, c11, c12], [c02, c12, c22]]
    trace = sum(e(a, a) for a in range(dim)) / dim
    ok = det > DET_FLOOR * trace**dim
    safe = jnp.where(ok, det, 1.0)
    c = jnp.stack([jnp.stack([adj[a][b] / safe for b in range(dim)], -1) for a in range(dim)], -2)
    return c, ok


def integral_gradients(kernel: Kernel, volume, smoothing_length, pairs: Pairs):
    """(G_ij(h_i), G_ij(h_j)), each [P, dim], replacing grad_i W_ij(h_i), grad_i W_ij(h_j).

    Args:
      volume: [n] particle volumes V_j. smoothing_length: [n]. pairs: the force pairs
        (every j with r_ij < support h_i is among them).
    """
    dim = kernel.dim
    h_i, h_j = pairs.at_i(smoothing_length), pairs.at_j(smoothing_length)
    x_ji = jnp.where(pairs.mask[:, None], -pairs.dx, 0.0)              # r_j - r_i
    w_i = jnp.where(pairs.mask, kernel.w(pairs.r, h_i), 0.0)
    w_j = jnp.where(pairs.mask, kernel.w(pairs.r, h_j), 0.0)
    vw = pairs.at_j(volume) * w_i
    keys = upper_entries(dim)
    sums = pairs.sums(*(vw * x_ji[:, a] * x_ji[:, b] for a, b in keys))
    c, ok = symmetric_inverse(dict(zip(keys, sums)), dim)

    def g(c_rows, ok_rows, w, h):
        # C x_ji W, written out per component (no [..., 3] reductions: arrays.dot's reason)
        cx = jnp.stack([sum(c_rows[:, a, b] * x_ji[:, b] for b in range(dim))
                        for a in range(dim)], -1)
        return jnp.where(ok_rows[:, None], cx * w[:, None], kernel.grad_w(pairs.dx, pairs.r, h))

    return g(pairs.at_i(c), pairs.at_i(ok), w_i, h_i), g(pairs.at_j(c), pairs.at_j(ok), w_j, h_j)
