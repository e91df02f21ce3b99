"""Ideal-gas equation of state P = (gamma - 1) rho u and its sound speed c = sqrt(gamma P / rho)."""

from __future__ import annotations

import jax.numpy as jnp


def pressure(density, internal_energy, gamma):
    """P = (gamma - 1) rho u.  Shapes: [n] -> [n]."""
    return (gamma - 1.0) * density * internal_energy


def sound_speed(density, pressure_, gamma):
    """c = sqrt(gamma P / rho), with a double-where so c = 0 (finite gradient) at P <= 0."""
    c2 = gamma * pressure_ / density
    positive = c2 > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, c2, 1.0)), 0.0)


def internal_energy(density, pressure_, gamma):
    """u = P / ((gamma - 1) rho)."""
    return pressure_ / ((gamma - 1.0) * density)
