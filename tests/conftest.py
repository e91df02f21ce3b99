"""Tests run in float64; long runs are marked `slow` (run them with `pytest -m slow`)."""

import jax

jax.config.update("jax_enable_x64", True)


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: long runs, excluded from the default suite")


def _enable_compilation_cache():
    """Share compiled steps across tests: every `build(...)` makes a new Model closure, but
    identical models lower to identical HLO, so XLA's persistent cache can reuse them."""
    import os
    import pathlib

    cache = os.environ.get("JAXSPH_COMPILATION_CACHE",
                           str(pathlib.Path(__file__).resolve().parent.parent
                               / ".pytest_cache" / "jax-compilation"))
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


_enable_compilation_cache()
