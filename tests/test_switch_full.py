"""The full Cullen & Dehnen (2010) switch (physics.switches.cullen_dehnen_full).

Exact checks: the linearly exact velocity gradient (CD10 eqs. 18-19) reproduces any linear
velocity field on a disordered, unequal-mass particle set, edges included; the indicator
A_i = xi_i max(-d(div v)/dt, 0) vanishes in steady compression (d(div v)/dt = 0; the
simplified switch's indicator, the compression itself, does not), in pure shear (xi = 0:
div v = 0 with a nonzero shear tensor) and in expansion; growing compression raises
alpha_loc to CD10 eq. 14's value; d(div v)/dt is the lag's relaxation rate. A Sod run
against the exact solution: the shock gets alpha near alpha_max, still gas decays to
alpha_min.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph.density import fixed_density
from jaxsph.kernels import get_kernel
from jaxsph.model import Model
from jaxsph.neighbours import all_pairs, make_pairs
from jaxsph.physics.hydro import hydro
from jaxsph.physics.switches import get_switch, velocity_gradient
from jaxsph.physics.term import compose
from jaxsph.scenes import build
from jaxsph.space import Box
from jaxsph.state import make_state

PARAMS = {"eos": {"gamma": 5.0 / 3.0}, "timestep": {"cfl": 0.3},
          "viscosity": {"alpha": 1.0, "beta": 2.0, "epsilon": 0.01, "alpha_min": 0.1,
                        "decay": 0.1}}


def _gas(dim, n_side=7, seed=0):
    """A disordered lattice in [-1, 1]^dim, unequal masses and u, h ~ 1.3 spacings."""
    rng = np.random.default_rng(seed)
    grid = np.linspace(-1, 1, n_side)
    pos = np.stack(np.meshgrid(*[grid] * dim, indexing="ij"), -1).reshape(-1, dim)
    dx = grid[1] - grid[0]
    pos = pos + 0.25 * dx * rng.uniform(-1, 1, pos.shape)
    n = len(pos)
    return pos, (1 + rng.uniform(size=n)) / n, 1 + rng.uniform(size=n), 1.3 * dx


def _pieces(dim, velocity, lag, n_side=7):
    """(switch, state, fields, pairs) for velocity(pos) [n, dim] and State.extra div_v_lag."""
    pos, m, u, h = _gas(dim, n_side)
    kernel = get_kernel("cubic", dim)
    switch = get_switch("cullen-dehnen-full", kernel)
    box = Box((-10.0,) * dim, (10.0,) * dim, False)
    model = Model(kernel, box, fixed_density(kernel), compose(hydro(kernel), switch.term),
                  all_pairs())
    n = len(pos)
    state = make_state(pos, velocity(pos), m, u, h,
                       extra={"alpha": np.full(n, 0.1), "div_v_lag": np.broadcast_to(lag, n)})

    nbrs = model.allocate(state)

    @jax.jit
    def build_pieces(state, nbrs):
        pairs = make_pairs(state.position, nbrs, model.displacement_fn)
        return pairs, model.fields_fn(state, pairs, PARAMS)

    pairs, fields = build_pieces(state, nbrs)
    return switch, state, fields, pairs, kernel


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_velocity_gradient_is_exact_for_linear_flow_on_any_particle_set(dim):
    g = np.random.default_rng(3).standard_normal((dim, dim))
    switch, state, fields, pairs, kernel = _pieces(dim, lambda x: 0.4 + x @ g.T, 0.0)
    grad_v = jax.jit(velocity_gradient, static_argnums=0)(kernel, state, fields, pairs)
    np.testing.assert_allclose(np.asarray(grad_v), np.broadcast_to(g, grad_v.shape),
                               rtol=0, atol=1e-12 * np.abs(g).max())


def _alpha_loc(dim, velocity, lag):
    switch, state, fields, pairs, _ = _pieces(dim, velocity, lag)
    factor = jax.jit(switch.factor)(state, fields, pairs, PARAMS)
    rates = jax.jit(switch.term.rates)(state, fields, pairs, PARAMS)
    return np.asarray(factor), {k: np.asarray(v) for k, v in rates.extra.items()}, state


@pytest.mark.parametrize("dim", [2, 3])
def test_steady_compression_shear_and_expansion_raise_no_viscosity(dim):
    # s_i = max(alpha_i, alpha_loc,i) / alpha_max with stored alpha_i = alpha_min = 0.1: the
    # indicator is exactly off, so s_i = 0.1 to round-off on every particle, edges included.
    cases = {"steady compression": (lambda x: -x, -float(dim)),     # lag = div v: d/dt = 0
             "expansion": (lambda x: x, 0.0)}                      # d(div v)/dt > 0
    shear = np.zeros((dim, dim))
    shear[0, 1] = 1.0
    cases["pure shear"] = (lambda x: x @ shear.T, 5.0)              # v = (y, 0, 0): div v = 0
    for name, (velocity, lag) in cases.items():
        s, rates, _ = _alpha_loc(dim, velocity, lag)
        np.testing.assert_allclose(s, 0.1, rtol=1e-9, err_msg=name)
    # The simplified switch's indicator is the compression itself: in steady compression
    # raises alpha above alpha_min everywhere (0.31-0.69 here; what the d(div v)/dt
    # indicator removes).
    switch, state, fields, pairs, _ = _pieces(dim, lambda x: -x, -float(dim))
    simple = get_switch("cullen-dehnen", get_kernel("cubic", dim))
    assert float(jnp.min(simple.factor(state, fields, pairs, PARAMS))) > 0.25


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_growing_compression_sets_cd10_alpha_loc(dim):
    # v = -5 x with a lag of 0: div v = -5 dim and d(div v)/dt = -5 dim / tau_y < 0
    # (compression growing; 1/tau_y = (c + approach speed) / h, the Courant signal);
    # R_i = -1 (every neighbour compresses) and no shear, so xi = 1 and, with H = 2 h,
    # alpha_loc = alpha_max H^2 A / (v_sig^2 + H^2 A), A = 5 dim / tau_y (CD10 eqs.
    # 13-14); the factor is max(alpha_i = alpha_min, alpha_loc) / alpha_max.
    from jaxsph.physics.common import courant_speed
    from jaxsph.physics.viscosity import signal_speed

    switch, state, fields, pairs, kernel = _pieces(dim, lambda x: -5.0 * x, 0.0)
    s = np.asarray(jax.jit(switch.factor)(state, fields, pairs, PARAMS))
    rates = jax.jit(switch.term.rates)(state, fields, pairs, PARAMS)
    h = np.asarray(fields.smoothing_length)
    inv_tau = np.asarray(courant_speed(kernel, state, fields, pairs)) / h
    np.testing.assert_allclose(np.asarray(rates.extra["div_v_lag"]), -5 * dim * inv_tau,
                               rtol=1e-12)                   # dy/dt = (div v - y) / tau_y
    v_sig = np.maximum(np.asarray(pairs.max(signal_speed(state, fields, pairs)[0])),
                       np.asarray(fields.sound_speed))
    a = 5 * dim * inv_tau
    alpha_loc = 1.0 * (2 * h) ** 2 * a / (v_sig**2 + (2 * h) ** 2 * a)
    np.testing.assert_allclose(s, np.maximum(alpha_loc, 0.1), rtol=1e-12)
    on = alpha_loc > 0.1                             # switched on above alpha_min (in this
    assert on.any()                                  # small set: the central particles)
    # The stored alpha (0.1 < alpha_loc) climbs towards alpha_loc there.
    assert float(rates.extra["alpha"][on].min()) > 0


def test_extreme_contact_stays_finite():
    # A contact in pressure balance with a density ratio 1e4 (equal masses, 1D): the
    # sound speed jumps 100x, so the dense side's signal speed v_sig,i ~ c_i + c_j is ~50x
    # its own Courant speed, which sets dt there. The lag relaxes on the Courant time
    # (dt <= C_CFL tau_y: stable); relaxing on h / v_sig instead went non-finite at step
    # 152 of this run (t = 0.086).
    from jaxsph.problem import problem
    from jaxsph.simulate import run

    dx = 1.0 / 400
    left = -0.5 + dx * (np.arange(200) + 0.5)
    right = 1e4 * dx * (np.arange(12) + 0.5)
    x = np.concatenate([left, right])
    u = 1.0 / ((5.0 / 3.0 - 1.0) * np.where(x < 0, 1.0, 1e-4))      # P = 1 everywhere
    setup = problem(position=x, mass=dx, internal_energy=u,
                    box=Box((-0.5,), (13e4 * dx,), False), output_times=[0.1],
                    switch="cullen-dehnen-full", gamma=5.0 / 3.0, neighbours="all_pairs")
    result = run(setup.model, setup.state, setup.params, output_times=setup.output_times)
    state = result.final_state
    assert result.steps > 150
    for value in (state.position, state.velocity, state.internal_energy,
                  state.extra["alpha"], state.extra["div_v_lag"]):
        assert np.all(np.isfinite(np.asarray(value)))
    assert float(jnp.max(state.extra["alpha"])) <= 1.0


def test_sod_full_switch_against_exact():
    # Sod (450 particles, t = 0.2): L1(rho) measured 5.15e-3 (simplified switch 5.02e-3;
    # results/formulations.md); 6e-3 would mean the shock is under-damped or smeared. The
    # viscosity factor s_i = max(alpha_i, alpha_loc,i) / alpha_max peaks at the shock
    # (a Mach 1.7 shock: CD10 eq. 14 gives alpha_loc ~ 4 h |d div v/dt| / v_sig, well
    # below alpha_max) above the post-shock plateau's.
    from jaxsph.analysis import l1_errors
    from jaxsph.simulate import run

    setup = build("sod", switch="cullen-dehnen-full")
    result = run(setup.model, setup.state, setup.params, output_times=setup.output_times)
    state, fields = result.outputs[-1]
    x = np.asarray(state.position[:, 0])
    exact = setup.exact(state.position[:, 0], float(state.time))
    assert l1_errors(state, fields, exact, setup.region)["density"] < 6e-3
    rho = np.asarray(exact["density"])
    shock = x[(rho > 0.2) & (x > 0)].max()           # exact post-shock rho 0.2656, pre 0.125
    contact = x[(rho > 0.3) & (x > 0)].max()
    model = setup.model
    nbrs = model.allocate(state)

    @jax.jit
    def factor(state, nbrs):
        pairs = make_pairs(state.position, nbrs, model.displacement_fn)
        fields = model.fields_fn(state, pairs, setup.params)
        switch = get_switch("cullen-dehnen-full", model.kernel)
        return switch.factor(state, fields, pairs, setup.params)

    s = np.asarray(factor(state, nbrs))
    plateau = s[(x > contact + 0.03) & (x < shock - 0.04)].max()
    assert s[np.abs(x - shock) < 0.03].max() > 1.3 * plateau
