"""Kernel units: normalisation in 1D/2D/3D, derivatives against finite differences."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph.kernels import KERNEL_NAMES, get_kernel


def radial_integral(kernel, h=0.7, n=200_001):
    """int W dV over the support: 2 int dr (1D), 2 pi int r dr (2D), 4 pi int r^2 dr (3D)."""
    r = np.linspace(0.0, kernel.support * h, n)
    w = np.asarray(kernel.w(jnp.asarray(r), h))
    shell = {1: 2.0 * np.ones_like(r), 2: 2 * math.pi * r, 3: 4 * math.pi * r**2}[kernel.dim]
    return np.trapezoid(w * shell, r)


@pytest.mark.parametrize("name", KERNEL_NAMES)
@pytest.mark.parametrize("dim", [1, 2, 3])
def test_normalisation(name, dim):
    assert radial_integral(get_kernel(name, dim)) == pytest.approx(1.0, abs=1e-8)


def test_cubic_matches_spec():
    # SPEC: W = sigma_d/h^d {1 - 3/2 q^2 + 3/4 q^3; 1/4 (2-q)^3; 0}, and the talk's 3D form.
    k = get_kernel("cubic", 3)
    h = 1.3
    for q in (0.0, 0.4, 1.0, 1.5, 1.99, 2.0, 2.5):
        talk = 3 / (2 * math.pi * h**3) * ((2 / 3 - q**2 + q**3 / 2) if q < 1
                                            else ((2 - q) ** 3 / 6 if q < 2 else 0.0))
        assert float(k.w(q * h, h)) == pytest.approx(talk, rel=1e-13, abs=1e-15)
    assert float(get_kernel("cubic", 1).w(0.0, 1.0)) == pytest.approx(2 / 3)
    assert float(get_kernel("cubic", 2).w(0.0, 1.0)) == pytest.approx(10 / (7 * math.pi))


@pytest.mark.parametrize("name", KERNEL_NAMES)
@pytest.mark.parametrize("dim", [1, 2, 3])
def test_derivatives_against_finite_differences(name, dim):
    k = get_kernel(name, dim)
    h = 0.9
    r = jnp.linspace(0.013, k.support * h * 1.05, 97)
    step = 1e-6
    fd_r = (k.w(r + step, h) - k.w(r - step, h)) / (2 * step)
    np.testing.assert_allclose(k.dw_dr(r, h), fd_r, atol=1e-7, rtol=1e-6)
    fd_h = (k.w(r, h + step) - k.w(r, h - step)) / (2 * step)
    np.testing.assert_allclose(k.dw_dh(r, h), fd_h, atol=1e-7, rtol=1e-6)
    assert bool(jnp.all(k.dw_dr(r, h) <= 1e-15))
    assert float(k.w(k.support * h, h)) == 0.0


def test_grad_w_safe_at_zero_separation():
    k = get_kernel("cubic", 3)
    dx = jnp.zeros(3)
    assert np.all(np.asarray(k.grad_w(dx, jnp.asarray(0.0), 1.0)) == 0.0)
    # gradient through r = 0 must stay finite (double-where in grad_w and in the safe norm)
    def safe_norm(x):
        r2 = jnp.sum(x * x)
        return jnp.where(r2 > 0, jnp.sqrt(jnp.where(r2 > 0, r2, 1.0)), 0.0)

    g = jax.grad(lambda x: jnp.sum(k.grad_w(x, safe_norm(x), 1.0)))(dx)
    assert np.all(np.isfinite(np.asarray(g)))


def test_dtype_follows_input():
    k = get_kernel("wendland_c4", 2)
    assert k.w(jnp.float32(0.3), jnp.float32(1.0)).dtype == jnp.float32
    assert k.dw_dr(jnp.float64(0.3), 1.0).dtype == jnp.float64


def test_unknown_kernel_lists_valid_names():
    with pytest.raises(ValueError, match="valid kernels: cubic, quintic, wendland_c2, wendland_c4"):
        get_kernel("gaussian", 1)
    with pytest.raises(ValueError, match="dimension must be 1, 2 or 3"):
        get_kernel("cubic", 4)
