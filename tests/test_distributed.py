"""Runs on several devices (jaxsph.distributed) against the single-device run.

The multi-device runs need XLA_FLAGS=--xla_force_host_platform_device_count=N before jax is
imported, so they run tests/distributed_runs.py in a subprocess; the decomposition and the
searches' padding rows are tested here in-process.

Particle IDs: `distributed.run` checks at every chunk that the slabs hold every ID exactly
once (RuntimeError otherwise), and the outputs come back in ID order, so equal positions at
the outputs also say every particle kept its identity across domains.
"""

import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph import distributed
from jaxsph.neighbours import sorted_1d, tree
from jaxsph.space import Box

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
# Bounds: the sharded run sums every pair in the same order as the single-device run, so
# the fields came out bit for bit equal (0) in every case measured; round-off is allowed.
FIRST_OUTPUT_BOUND = 1e-12
ENERGY_BOUND = 1e-6


def _runs(scene, devices, *sets, owned=None, halo=None, headroom=1.25, outputs=0,
          fields_only=False, timeout=900):
    cmd = [sys.executable, os.path.join(HERE, "distributed_runs.py"), scene,
           *map(str, devices), "--set", *sets, "--outputs", str(outputs),
           "--headroom", str(headroom)] + (["--fields-only"] if fields_only else [])
    if owned:
        cmd += ["--owned", str(owned)]
    if halo:
        cmd += ["--halo", str(halo)]
    env = {**os.environ, "PYTHONPATH": ROOT + os.pathsep + os.environ.get("PYTHONPATH", "")}
    env.pop("XLA_FLAGS", None)
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=timeout)
    assert out.returncode == 0, out.stderr[-3000:]
    line = [x for x in out.stdout.splitlines() if x.startswith("RESULT ")][-1]
    return json.loads(line[len("RESULT "):])


def _check(report, bound=FIRST_OUTPUT_BOUND):
    for n_dev, run in report["runs"].items():
        assert run["steps"] == report["steps_1"], (n_dev, run)
        for name, value in run["first_output_relative_difference"].items():
            assert value <= bound, (n_dev, name, value)
        assert run["last_energy_relative_difference"] <= ENERGY_BOUND, (n_dev, run)


def test_one_sharded_evaluation_equals_the_single_device_one():
    """Density, h, pressure and dt_max of the Sod state (fixed h, 200 particles) from one
    rate evaluation on 4 devices (halo exchange, shard_map) vs one device, to round-off."""
    report = _runs("sod", [4], "switch=none", "resolution=100", "setup=equal-spacing",
                   "smoothing=fixed", fields_only=True)
    run = report["runs"]["4"]
    for name in ("density", "smoothing_length", "pressure", "dt_max"):
        assert run[name] <= FIRST_OUTPUT_BOUND, (name, run)
    assert run["owned"] == 50 and run["halo"] >= 1


SOD = ("switch=none", "resolution=100", "setup=equal-spacing", "t_end=0.02")


@pytest.mark.slow
def test_sod_on_four_devices_equals_one_device_with_overflowing_capacities():
    """Sod (1D, equal spacing, 200 particles, switch=none) on 4 devices, starting from an owned slab of 8
    rows (the decomposition overflows and grows it) and capacities without head-room
    (the halo buffers overflow inside a chunk, which is redone): the run equals the
    single-device one (fields to FIRST_OUTPUT_BOUND at the first output, energy to 1e-6
    at the last)."""
    report = _runs("sod", [4], *SOD, owned=8, halo=1, headroom=1.0)
    _check(report)
    run = report["runs"]["4"]
    assert run["reallocations"] >= 1
    assert run["owned"] >= 50 and sum(run["owned_particles"]) == report["n"]


@pytest.mark.slow
def test_sod_on_four_and_eight_devices_float64_and_float32():
    _check(_runs("sod", [1, 4, 8], "switch=none", "resolution=200", "t_end=0.03"))
    _check(_runs("sod", [4], "switch=none", "resolution=200", "t_end=0.03", "dtype=float32"),
           bound=1e-5)
    _check(_runs("sod", [4], "switch=morris-monaghan", "resolution=200", "t_end=0.03"))


@pytest.mark.slow
def test_sedov_3d_on_four_and_eight_devices():
    _check(_runs("sedov", [1, 4, 8], "n=8", "outputs=2", "radius=0.2"))


@pytest.mark.slow
def test_evrard_on_four_and_eight_devices():
    """Evrard (512 particles, self-gravity by direct summation: each device sums over every
    device's particles, gathered, at its own rows; tree neighbour search) to t = 0.3 on 1,
    4 and 8 devices: the fields at t = 0.1 equal the single-device run's to
    FIRST_OUTPUT_BOUND (measured: <= 3e-16) and the total energy (potential included) at
    t = 0.3 to 1e-6."""
    _check(_runs("evrard", [1, 4, 8], "n=512", outputs=3))


def test_decomposition_is_contiguous_balanced_and_flags_overflow():
    """Morton segments: every ID once, segment sizes differ by at most 1, each segment a
    contiguous run of the curve; a slab smaller than a segment is flagged."""
    from jaxsph.scenes import get_scene

    scene = get_scene("sedov")
    setup = scene.builder(scene.resolve({"n": "6"}))
    n, n_dev = setup.state.n, 4
    owned = -(-n // n_dev)
    ids, over = distributed._decompose(setup.model, n_dev, owned, setup.state)
    ids = np.asarray(ids).reshape(n_dev, owned)
    assert not bool(over)
    real = ids[ids >= 0]
    assert np.array_equal(np.sort(real), np.arange(n))
    sizes = (ids >= 0).sum(axis=1)
    assert sizes.max() - sizes.min() <= 1
    keys = np.asarray(distributed.curve_keys(setup.state.position, setup.model.box))
    for d in range(n_dev - 1):
        assert keys[ids[d][ids[d] >= 0]].max() <= keys[ids[d + 1][ids[d + 1] >= 0]].min()
    _, over = distributed._decompose(setup.model, n_dev, owned - 1, setup.state)
    assert bool(over)


def _pairs(nbrs):
    count = int(nbrs.count)
    return set(zip(np.asarray(nbrs.i)[:count].tolist(), np.asarray(nbrs.j)[:count].tolist()))


@pytest.mark.parametrize("dim", [1, 2])
def test_searches_ignore_padding_rows(dim):
    """Rows with h = 0 appended to a particle set change no pair among the real rows and
    have no pair themselves (the padding of a sharded run's device rows)."""
    rng = np.random.default_rng(3)
    n, pads = 300, 40
    box = Box(lower=(-0.5,) * dim, upper=(0.5,) * dim, periodic=True)
    x = rng.uniform(-0.5, 0.5, (n, dim))
    h = 1.2 * rng.uniform(0.8, 1.2, n) / n ** (1 / dim)
    search = sorted_1d(box) if dim == 1 else tree(box)
    radius = 2.5 * h.max()
    plain = search.allocate_h(jnp.asarray(x), radius, jnp.asarray(h))
    xp = np.concatenate([x, np.repeat(x[:1], pads, axis=0)])
    hp = np.concatenate([h, np.zeros(pads)])
    padded = search.allocate_h(jnp.asarray(xp), radius, jnp.asarray(hp))
    assert not bool(plain.did_overflow) and not bool(padded.did_overflow)
    assert _pairs(plain) == _pairs(padded)
    # inside jit, after the rows moved (a rebuild), the same holds
    moved = jnp.asarray(xp) + 0.01
    moved = jnp.where(moved >= 0.5, moved - 1.0, moved)
    rebuilt = jax.jit(lambda p, nb: search.update_h(p, radius, nb, jnp.asarray(hp)))(
        moved, padded)
    reference = search.allocate_h(moved[:n], radius, jnp.asarray(h))
    assert _pairs(rebuilt) == _pairs(reference)


def test_devices_argument_and_unsupported_physics_are_refused():
    with pytest.raises(ValueError, match="int >= 1 or 'all'"):
        distributed.resolve_devices(0)
    with pytest.raises(ValueError, match="XLA_FLAGS"):
        distributed.resolve_devices(len(jax.devices()) + 1)
    from jaxsph.scenes import get_scene

    for name, sets, words in (("sod", {}, "cullen-dehnen"),
                              ("sod", {"timesteps": "individual", "switch": "none"},
                               "individual time steps"),
                              ("evrard", {"gravity": "tree"}, "tree gravity")):
        scene = get_scene(name)
        config = scene.resolve(sets)
        setup = scene.builder(config)
        with pytest.raises(ValueError, match=words) as err:
            distributed.check_supported(setup.model, setup.state, params=setup.params,
                                        config=setup.config)
        assert "supported:" in str(err.value)


def test_cli_devices_refused_before_running(tmp_path):
    env = {**os.environ, "PYTHONPATH": ROOT,
           "XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
    out = subprocess.run([sys.executable, "-m", "jaxsph.cli", "run", "evrard", "--devices", "2",
                          "--set", "gravity=tree", "--out", str(tmp_path / "run")],
                         capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 2
    assert "does not support tree gravity" in out.stderr and "supported:" in out.stderr
    assert not (tmp_path / "run" / "summary.json").exists()
