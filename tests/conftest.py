"""Tests run in float64; long runs are marked `slow` (run them with `pytest -m slow`)."""

import gc

import jax
import pytest

jax.config.update("jax_enable_x64", True)


@pytest.fixture(autouse=True, scope="module")
def _free_compiled_programs():
    """Drop every compiled program after each test module. Each XLA CPU executable holds
    memory maps of its own; a one-process suite that keeps thousands of them can reach the
    kernel's map limit (vm.max_map_count, 65530 here), after which XLA crashed (segfault or
    abort inside compile or the persistent cache) at the same test in three full runs."""
    yield
    jax.clear_caches()
    gc.collect()


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: long runs, excluded from the default suite")


def _enable_compilation_cache():
    """Share compiled programs across tests through XLA's persistent compilation cache: many
    tests build the same scene (a new model, so a new jit, with the same program), and a
    cache hit skips the compilation (the executable read back is the one compiled). The
    cache lives in a fresh folder per test session (JAXSPH_COMPILATION_CACHE=DIR to keep one
    across sessions; JAXSPH_COMPILATION_CACHE=off to compile everything), made by the
    session's first process and named to the pytest-xdist workers it starts through the
    same variable, so the two workers share it (a program one compiled is read by the
    other) and only the first process removes it. An earlier
    suite-wide cache crashed inside XLA, in runs before the per-module
    `_free_compiled_programs` above kept the suite below the kernel's memory-map limit (the
    likely cause); with it, full runs with the cache on have not crashed."""
    import os
    import tempfile

    cache = os.environ.get("JAXSPH_COMPILATION_CACHE", "")
    if cache.lower() == "off":
        return
    if not cache:
        import atexit
        import shutil

        cache = tempfile.mkdtemp(prefix="jaxsph-test-cache-")
        atexit.register(shutil.rmtree, cache, ignore_errors=True)
        os.environ["JAXSPH_COMPILATION_CACHE"] = cache      # inherited by the workers
    jax.config.update("jax_compilation_cache_dir", cache)
    # Every program is kept, however quick to compile (JAXSPH_COMPILATION_CACHE_MIN_S=0.5
    # keeps only those above 0.5 s): experiments/results/test_cache_threshold.md.
    minimum = float(os.environ.get("JAXSPH_COMPILATION_CACHE_MIN_S", "0"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", minimum)


_enable_compilation_cache()
