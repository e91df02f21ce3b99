"""Tests run in float64; long runs are marked `slow` (run them with `pytest -m slow`)."""

import jax

jax.config.update("jax_enable_x64", True)


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: long runs, excluded from the default suite")
