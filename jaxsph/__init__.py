"""jaxsph: differentiable smoothed-particle hydrodynamics in JAX."""

from jaxsph import xla_options as _xla_options

_xla_options.apply()
