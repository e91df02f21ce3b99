"""Array primitives the pair loops call on every pair, written for XLA:CPU's fast paths.

- `dot(a, b)`, `norm2(a)`: row-wise products of small vectors, [..., d] x [..., d] -> [...]
  (d = dim <= 3). The sum over the component axis is written out (d products, d - 1 adds)
  instead of `jnp.sum(..., axis=-1)`, which XLA:CPU (jaxlib 0.10) hands to a YNNPACK
  reduction costing ~5x the written-out sum on a [P, 3] array. Values agree with
  `jnp.sum` to round-off (the adds run left to right). Numpy or jax arrays.

Measurements: experiments/row_reductions.py, results/row_reductions.md.
"""

from __future__ import annotations


def dot(a, b):
    """sum_k a[..., k] b[..., k]: [..., d], [..., d] -> [...]."""
    total = a[..., 0] * b[..., 0]
    for k in range(1, a.shape[-1]):
        total = total + a[..., k] * b[..., k]
    return total


def norm2(a):
    """|a|^2 row-wise: [..., d] -> [...]."""
    return dot(a, a)
