"""jaxsph.arrays: the written-out row-wise products equal jnp.sum over the component axis."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph.arrays import dot, norm2


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_dot_and_norm2_equal_the_summed_products(dim):
    rng = np.random.default_rng(dim)
    a, b = rng.normal(size=(2, 5, 7, dim))
    want = np.sum(a * b, axis=-1)
    np.testing.assert_allclose(dot(a, b), want, rtol=1e-15, atol=1e-15)     # numpy in
    np.testing.assert_allclose(dot(jnp.asarray(a), jnp.asarray(b)), want, rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(norm2(jnp.asarray(a)), np.sum(a * a, axis=-1), rtol=1e-15)
    assert dot(jnp.asarray(a, jnp.float32), jnp.asarray(b, jnp.float32)).dtype == jnp.float32
