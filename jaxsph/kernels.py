"""Smoothing kernels W(r, h) = sigma_d / h^d f(q), q = r / h, with compact support
`support * h`: cubic spline M4 (Monaghan 1992; SPEC), quintic spline M6
(Schoenberg 1946; Price 2012 table 1) and Wendland C2 / C4 (Wendland 1995;
Dehnen & Aly 2012 table 1, written here with support 2h like M4).

`get_kernel(name, dim)` returns a hashable `Kernel`, so it can be a static argument.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import jax
import jax.numpy as jnp


def _cubic(q):
    return jnp.where(q < 1.0, 1.0 - 1.5 * q**2 + 0.75 * q**3,
                     0.25 * jnp.maximum(2.0 - q, 0.0) ** 3)


def _quintic(q):
    def p5(a):
        return jnp.maximum(a - q, 0.0) ** 5
    return p5(3.0) - 6.0 * p5(2.0) + 15.0 * p5(1.0)


def _wendland_c2_1d(q):
    s = q / 2.0
    return jnp.maximum(1.0 - s, 0.0) ** 3 * (1.0 + 3.0 * s)


def _wendland_c2(q):
    s = q / 2.0
    return jnp.maximum(1.0 - s, 0.0) ** 4 * (1.0 + 4.0 * s)


def _wendland_c4_1d(q):
    s = q / 2.0
    return jnp.maximum(1.0 - s, 0.0) ** 5 * (1.0 + 5.0 * s + 8.0 * s**2)


def _wendland_c4(q):
    s = q / 2.0
    return jnp.maximum(1.0 - s, 0.0) ** 6 * (1.0 + 6.0 * s + 35.0 / 3.0 * s**2)


# name -> (support in units of h, {dim: (f, sigma_d)}); sigma_d normalises to 1.
_KERNELS: dict[str, tuple[float, dict[int, tuple[Callable, float]]]] = {
    "cubic": (2.0, {1: (_cubic, 2.0 / 3.0), 2: (_cubic, 10.0 / (7.0 * math.pi)),
                    3: (_cubic, 1.0 / math.pi)}),
    "quintic": (3.0, {1: (_quintic, 1.0 / 120.0), 2: (_quintic, 7.0 / (478.0 * math.pi)),
                      3: (_quintic, 1.0 / (120.0 * math.pi))}),
    "wendland_c2": (2.0, {1: (_wendland_c2_1d, 5.0 / 8.0),
                          2: (_wendland_c2, 7.0 / (4.0 * math.pi)),
                          3: (_wendland_c2, 21.0 / (16.0 * math.pi))}),
    "wendland_c4": (2.0, {1: (_wendland_c4_1d, 3.0 / 4.0),
                          2: (_wendland_c4, 9.0 / (4.0 * math.pi)),
                          3: (_wendland_c4, 495.0 / (256.0 * math.pi))}),
}

KERNEL_NAMES = tuple(_KERNELS)


@dataclasses.dataclass(frozen=True)
class Kernel:
    """A radial kernel in `dim` dimensions. Hashable: use as a static argument.

    Attributes:
      name: one of KERNEL_NAMES.
      dim: 1, 2 or 3.
      support: support radius in units of h (W = 0 for r >= support * h).
    """

    name: str
    dim: int
    support: float

    @property
    def _f(self):
        return _KERNELS[self.name][1][self.dim][0]

    @property
    def sigma(self) -> float:
        return _KERNELS[self.name][1][self.dim][1]

    def f(self, q):
        """The dimensionless profile: W(r, h) = sigma / h^dim f(r / h)."""
        return self._f(q)

    def _f_and_df(self, q):
        return jax.jvp(self._f, (q,), (jnp.ones_like(q),))

    def w(self, r, h):
        """W(r, h); r, h broadcastable arrays."""
        return self.sigma / h**self.dim * self._f(r / h)

    def dw_dr(self, r, h):
        """dW/dr (<= 0), finite at r = 0 where it vanishes."""
        _, df = self._f_and_df(r / h)
        return self.sigma / h ** (self.dim + 1) * df

    def dw_dh(self, r, h):
        """dW/dh = -(sigma / h^(d+1)) (d f(q) + q f'(q)); used by grad-h terms."""
        q = r / h
        f, df = self._f_and_df(q)
        return -self.sigma / h ** (self.dim + 1) * (self.dim * f + q * df)

    def grad_w(self, dx, r, h):
        """grad_i W(r_i - r_j, h) = dW/dr * dx / r.

        Args:
          dx: [..., dim] r_i - r_j.  r: [...] |dx|.  h: [...] or scalar.
        Returns:
          [..., dim]; zero (with finite gradients) where r = 0.
        """
        safe_r = jnp.where(r > 0, r, 1.0)
        factor = jnp.where(r > 0, self.dw_dr(r, h) / safe_r, 0.0)
        return factor[..., None] * dx


def get_kernel(name: str = "cubic", dim: int = 1) -> Kernel:
    """Look up a kernel by name; raises ValueError listing the valid names and dims."""
    if name not in _KERNELS:
        raise ValueError(f"unknown kernel {name!r}; valid kernels: {', '.join(KERNEL_NAMES)}")
    if dim not in (1, 2, 3):
        raise ValueError(f"kernel dimension must be 1, 2 or 3, got {dim!r}")
    return Kernel(name=name, dim=dim, support=_KERNELS[name][0])
