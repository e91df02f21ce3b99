"""jaxsph: differentiable smoothed-particle hydrodynamics in JAX."""
