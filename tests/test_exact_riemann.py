"""Tests for the exact Riemann solver (Toro 2009, ch. 4)."""
import jax

jax.config.update("jax_enable_x64", True)

import math  # noqa: E402

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from jaxsph.exact.riemann import RiemannState  # noqa: E402
from jaxsph.exact.riemann import sample as sample_eager  # noqa: E402
from jaxsph.exact.riemann import star_state as star_state_eager  # noqa: E402

# jitted versions keep the test suite fast (eager dispatch compiles op by op)
sample = jax.jit(sample_eager, static_argnames=("iterations",))
star_state = jax.jit(star_state_eager, static_argnames=("iterations", "return_vacuum"))

GAMMA = 1.4

# Toro Table 4.3 (p*, u*) and Table 4.4 (rho*_L, rho*_R), gamma = 1.4
TORO = {
    1: ((1.0, 0.0, 1.0), (0.125, 0.0, 0.1), 0.30313, 0.92745, 0.42632, 0.26557),
    2: ((1.0, -2.0, 0.4), (1.0, 2.0, 0.4), 0.00189, 0.0, 0.02185, 0.02185),
    3: ((1.0, 0.0, 1000.0), (1.0, 0.0, 0.01), 460.894, 19.5975, 0.57506, 5.99924),
    4: ((1.0, 0.0, 0.01), (1.0, 0.0, 100.0), 46.0950, -6.19633, 5.99242, 0.57511),
    5: ((5.99924, 19.5975, 460.894), (5.99242, -6.19633, 46.0950),
        1691.64, 8.68975, 14.2823, 31.0426),
}
VACUUM = (RiemannState(1.0, -4.0, 0.4), RiemannState(1.0, 4.0, 0.4))
SOD = (RiemannState(1.0, 0.0, 1.0), RiemannState(0.125, 0.0, 0.1))


def _states(case):
    left, right = TORO[case][:2]
    return RiemannState(*left), RiemannState(*right)


def _half_ulp(value):
    """Half a unit in the last digit printed in Toro's tables."""
    s = repr(value)
    decimals = len(s.split(".")[1]) if "." in s else 0
    return 0.5 * 10.0 ** (-decimals) * 1.0001


@pytest.mark.parametrize("case", sorted(TORO))
def test_star_state_table_4_3(case):
    p_ref, u_ref = TORO[case][2:4]
    p, u, vac = star_state(*_states(case), GAMMA, return_vacuum=True)
    assert not bool(vac)
    # to the digits given: |error| < 1e-4 relative (5-6 significant figures),
    # and for Test 2 (3 significant figures, u* = 0) to the last digit printed
    assert abs(float(p) - p_ref) <= max(1e-4 * abs(p_ref), _half_ulp(p_ref) if case == 2 else 0)
    assert abs(float(u) - u_ref) <= max(1e-4 * abs(u_ref), 1e-12)


@pytest.mark.parametrize("case", sorted(TORO))
def test_star_densities_table_4_4(case):
    left, right = _states(case)
    rho_l_ref, rho_r_ref = TORO[case][4:6]
    p, u = star_state(left, right, GAMMA)
    t = 0.1
    out = sample(jnp.array([u - 1e-4, u + 1e-4]) * t, t, left=left, right=right, gamma=GAMMA)
    np.testing.assert_allclose(out["density"], [rho_l_ref, rho_r_ref], rtol=1e-4)
    np.testing.assert_allclose(out["pressure"], [p, p], rtol=1e-12)
    np.testing.assert_allclose(out["velocity"], [u, u], rtol=1e-12, atol=1e-14)


def test_sod_wave_structure():
    left, right = SOD
    g, t = GAMMA, 0.2
    p, u = map(float, star_state(left, right, g))
    a_l, a_r = math.sqrt(g), math.sqrt(g * 0.1 / 0.125)
    a_star_l = a_l * (p / 1.0) ** ((g - 1) / (2 * g))
    s_shock = a_r * math.sqrt((g + 1) / (2 * g) * p / 0.1 + (g - 1) / (2 * g))
    assert s_shock == pytest.approx(1.75216, rel=1e-5)
    head, tail, contact, shock = -a_l * t, (u - a_star_l) * t, u * t, s_shock * t
    d = 1e-7
    xs = jnp.array([-1.0, head - d, head + d, tail - d, tail + d, contact - d, contact + d,
                    shock - d, shock + d, 1.0])
    out = sample(xs, t, left=left, right=right, gamma=g)
    rho, vel, pre = (np.asarray(out[k]) for k in ("density", "velocity", "pressure"))
    tol = {"rtol": 0, "atol": 1e-5}
    np.testing.assert_allclose(rho[[0, 1]], 1.0, **tol)               # undisturbed left
    np.testing.assert_allclose(rho[2], 1.0, **tol)                    # fan head continuous
    np.testing.assert_allclose(rho[[3, 4, 5]], 0.42632, atol=1e-5)    # tail continuous, plateau
    np.testing.assert_allclose(rho[[6, 7]], 0.26557, atol=1e-5)       # right star plateau
    np.testing.assert_allclose(rho[[8, 9]], 0.125, **tol)             # undisturbed right
    np.testing.assert_allclose(vel[[4, 5, 6, 7]], u, rtol=1e-12)
    np.testing.assert_allclose(pre[[4, 5, 6, 7]], p, rtol=1e-12)
    np.testing.assert_allclose(vel[[0, 1, 8, 9]], 0.0, atol=1e-12)
    np.testing.assert_allclose(pre[[8, 9]], 0.1, rtol=1e-12)
    # inside the fan the velocity is linear in x: u = 2/(g+1) (a_L + x/t)
    xf = jnp.linspace(head, tail, 7)[1:-1]
    fan = sample(xf, t, left=left, right=right, gamma=g)
    np.testing.assert_allclose(fan["velocity"], 2 / (g + 1) * (a_l + xf / t), rtol=1e-12)
    np.testing.assert_allclose(fan["internal_energy"],
                               fan["pressure"] / ((g - 1) * fan["density"]), rtol=1e-12)
    assert np.all(np.diff(np.asarray(fan["density"])) < 0)


def _conserved(out, g):
    rho, u = out["density"], out["velocity"]
    return jnp.stack([rho, rho * u, rho * (0.5 * u**2 + out["internal_energy"])])


def _flux(state, g):
    rho, u, p = state
    e_tot = rho * 0.5 * u**2 + p / (g - 1)
    return np.array([rho * u, rho * u**2 + p, u * (e_tot + p)])


CONSERVATION_CASES = {f"toro{k}": (_states(k), 0.035) for k in sorted(TORO)}
CONSERVATION_CASES["vacuum"] = (VACUUM, 0.5)
CONSERVATION_CASES["right_vacuum"] = ((RiemannState(1.0, 0.5, 1.0), RiemannState(0.0, 0.0, 0.0)), 0.2)
CONSERVATION_CASES["left_vacuum"] = ((RiemannState(0.0, 0.0, 0.0), RiemannState(0.5, -1.0, 2.0)), 0.2)


@pytest.mark.parametrize("name", sorted(CONSERVATION_CASES))
def test_integral_conservation(name):
    """d/dt int_a^b U dx = F(W_L) - F(W_R) while the waves stay inside [a, b]."""
    (left, right), t = CONSERVATION_CASES[name]
    g, half = GAMMA, 4.0
    x = jnp.linspace(-half, half, 800_001)
    out = sample(x, t, left=left, right=right, gamma=g)
    for k in out:
        assert bool(jnp.all(jnp.isfinite(out[k])))
    # the boundaries still see the initial states
    for k, i, side in (("density", 0, left), ("density", -1, right),
                       ("pressure", 0, left), ("pressure", -1, right)):
        ref = side.density if k == "density" else (side.pressure if side.density > 0 else 0.0)
        assert float(out[k][i]) == pytest.approx(ref, rel=1e-12, abs=1e-300)
    u_grid = _conserved(out, g)
    integral = np.asarray(jnp.trapezoid(u_grid, x, axis=-1))
    initial = half * (_flux_free(left, g) + _flux_free(right, g))
    expected = initial + t * (_flux(left, g) - _flux(right, g))
    # trapezoid error: at most dx * jump / 2 per discontinuity (<= 4 of them)
    dx = float(x[1] - x[0])
    tol = 2.0 * dx * np.asarray(jnp.max(jnp.abs(u_grid), axis=-1)) + 1e-12 * np.abs(expected)
    np.testing.assert_array_less(np.abs(integral - expected), tol)


def _flux_free(state, g):
    rho, u, p = state
    return np.array([rho, rho * u, 0.5 * rho * u**2 + p / (g - 1)])


def test_sod_mass_conservation():
    left, right = SOD
    x = jnp.linspace(-1.0, 1.0, 400_001)
    rho = sample(x, 0.2, left=left, right=right, gamma=GAMMA)["density"]
    assert float(jnp.trapezoid(rho, x)) == pytest.approx(1.0 + 0.125, rel=1e-6)


def test_vacuum_generation():
    left, right = VACUUM
    g, t = GAMMA, 0.5
    p, u, vac = star_state(left, right, g, return_vacuum=True)
    assert bool(vac) and float(p) == 0.0 and float(u) == 0.0
    a = math.sqrt(g * 0.4)
    s_l, s_r = -4.0 + 2 * a / (g - 1), 4.0 - 2 * a / (g - 1)      # vacuum fronts
    x = jnp.linspace(-5.0, 5.0, 10_001)
    out = sample(x, t, left=left, right=right, gamma=g)
    for k in out:
        assert bool(jnp.all(jnp.isfinite(out[k])))
    rho = np.asarray(out["density"])
    assert np.all(rho >= 0) and np.all(np.asarray(out["pressure"]) >= 0)
    inside = (np.asarray(x) >= s_l * t) & (np.asarray(x) <= s_r * t)
    assert inside.sum() > 100
    assert np.all(rho[inside] == 0.0)
    assert np.all(np.asarray(out["pressure"])[inside] == 0.0)
    assert np.all(np.asarray(out["internal_energy"])[inside] == 0.0)
    # velocity in vacuum is returned as x/t (continuous with the fan tails)
    np.testing.assert_allclose(np.asarray(out["velocity"])[inside], np.asarray(x)[inside] / t,
                               rtol=1e-12, atol=1e-12)
    assert np.all(rho[~inside] > 0)
    # the rarefaction fans go continuously to zero at the fronts
    edge = sample(jnp.array([s_l * t - 1e-6, s_r * t + 1e-6]), t, left=left, right=right, gamma=g)
    np.testing.assert_allclose(edge["density"], 0.0, atol=1e-20)
    np.testing.assert_allclose(edge["velocity"], [s_l, s_r], atol=1e-5)

    def loss(lp):
        o = sample(x, t, left=left._replace(pressure=lp), right=right, gamma=g)
        return sum(jnp.sum(v) for v in o.values())

    grad = jax.grad(loss)(0.4)
    assert bool(jnp.isfinite(grad))
    grads = jax.grad(lambda lft, r, g: loss_all(x, t, lft, r, g), argnums=(0, 1, 2))(
        RiemannState(*map(jnp.asarray, left)), RiemannState(*map(jnp.asarray, right)), g)
    assert all(bool(jnp.isfinite(v)) for v in jax.tree_util.tree_leaves(grads))


def loss_all(x, t, left, right, g):
    o = sample(x, t, left=left, right=right, gamma=g)
    ps, us = star_state(left, right, g)
    return sum(jnp.sum(v) for v in o.values()) + ps + us


@pytest.mark.parametrize("case", ["sod", "toro2", "vacuum", "right_vacuum"])
def test_gradients_finite_everywhere(case):
    left, right = {"sod": SOD, "toro2": _states(2), "vacuum": VACUUM,
                   "right_vacuum": CONSERVATION_CASES["right_vacuum"][0]}[case]
    x = jnp.linspace(-3.0, 3.0, 2001)
    def to_arr(s):
        return RiemannState(*map(jnp.asarray, s))

    grads = jax.grad(loss_all, argnums=(2, 3, 4))(x, 0.3, to_arr(left), to_arr(right), GAMMA)
    assert all(bool(jnp.isfinite(v)) for v in jax.tree_util.tree_leaves(grads))


def test_initial_vacuum_states():
    g, t = GAMMA, 0.2
    left = RiemannState(1.0, 0.5, 1.0)
    front = 0.5 + 2 * math.sqrt(g) / (g - 1)
    p, u, vac = star_state(left, RiemannState(0.0, 0.0, 0.0), g, return_vacuum=True)
    assert bool(vac) and float(p) == 0.0 and float(u) == pytest.approx(front, rel=1e-14)
    x = jnp.array([front * t - 1e-3, front * t + 1e-3, 3.0])
    out = sample(x, t, left=left, right=RiemannState(0.0, 0.0, 0.0), gamma=g)
    assert float(out["density"][0]) > 0 and np.all(np.asarray(out["density"][1:]) == 0)
    np.testing.assert_allclose(out["velocity"][1:], x[1:] / t, rtol=1e-12)
    np.testing.assert_allclose(out["pressure"][1:], 0.0, atol=0)
    # mirror image: left vacuum, right gas moving with -0.5
    mirror = sample(-x, t, left=RiemannState(0.0, 0.0, 0.0), right=left._replace(velocity=-0.5),
                    gamma=g)
    for k in out:
        np.testing.assert_allclose(mirror[k], out[k] * (-1 if k == "velocity" else 1), atol=1e-14)


def test_t_zero_returns_initial_discontinuity():
    left, right = SOD
    x = jnp.array([-0.5, -1e-9, 1e-9, 0.5]) + 0.3
    out = jax.jit(sample_eager)(x, 0.0, left=left, right=right, gamma=GAMMA, x0=0.3)
    np.testing.assert_allclose(out["density"], [1.0, 1.0, 0.125, 0.125])
    np.testing.assert_allclose(out["pressure"], [1.0, 1.0, 0.1, 0.1])
    np.testing.assert_allclose(out["internal_energy"], [2.5, 2.5, 2.0, 2.0])
    shifted = sample(x, 0.2, left=left, right=right, gamma=GAMMA, x0=0.3)
    plain = sample(x - 0.3, 0.2, left=left, right=right, gamma=GAMMA)
    np.testing.assert_allclose(shifted["density"], plain["density"], rtol=1e-12)


def test_jit_matches_eager():
    left, right = SOD
    x = jnp.linspace(-0.5, 0.5, 101)
    eager = sample_eager(x, 0.2, left=left, right=right, gamma=GAMMA)
    jitted = jax.jit(sample_eager)(x, 0.2, left=left, right=right, gamma=GAMMA)
    for k in eager:
        np.testing.assert_allclose(jitted[k], eager[k], rtol=1e-13, atol=1e-15)
    p, u = jax.jit(star_state_eager)(left, right, GAMMA)
    np.testing.assert_allclose([p, u], star_state_eager(left, right, GAMMA), rtol=1e-13)


def _smooth_points(left, right, g, t):
    """Points well inside the fan and both star plateaux of the Sod problem."""
    return jnp.array([-0.15, -0.1, 0.0, 0.1, 0.25]) * t / 0.2


@pytest.mark.parametrize("field", ["left.pressure", "left.density", "right.velocity", "gamma"])
def test_grad_matches_finite_differences(field):
    t = 0.2
    x = _smooth_points(*SOD, GAMMA, t)

    def loss(theta):
        left, right, g = SOD[0], SOD[1], GAMMA
        if field == "gamma":
            g = theta
        else:
            side, name = field.split(".")
            if side == "left":
                left = left._replace(**{name: theta})
            else:
                right = right._replace(**{name: theta})
        out = sample(x, t, left=left, right=right, gamma=g)
        ps, us = star_state(left, right, g)
        w = jnp.arange(1.0, 1.0 + x.size)
        return (jnp.sum(w * out["density"]) + jnp.sum(w * out["velocity"])
                + jnp.sum(w * out["pressure"]) + jnp.sum(out["internal_energy"]) + ps + us)

    theta0 = {"left.pressure": 1.0, "left.density": 1.0, "right.velocity": 0.0,
              "gamma": GAMMA}[field]
    grad = float(jax.grad(loss)(theta0))
    h = 1e-5
    fd = (float(loss(theta0 + h)) - float(loss(theta0 - h))) / (2 * h)
    assert grad == pytest.approx(fd, rel=1e-6)


@pytest.mark.parametrize("case", [1, 3, 4, 5])
def test_star_pressure_gradient_finite_differences(case):
    left, right = _states(case)

    def p_star(pl):
        return star_state(left._replace(pressure=pl), right, GAMMA)[0]

    pl = left.pressure
    h = 1e-5 * pl
    fd = (float(p_star(pl + h)) - float(p_star(pl - h))) / (2 * h)
    assert float(jax.grad(p_star)(pl)) == pytest.approx(fd, rel=1e-6)


def _pressure_function_np(p, rho, u_unused, pk, g):
    a = math.sqrt(g * pk / rho)
    if p > pk:
        big_a, big_b = 2 / ((g + 1) * rho), (g - 1) / (g + 1) * pk
        return (p - pk) * math.sqrt(big_a / (p + big_b))
    return 2 * a / (g - 1) * ((p / pk) ** ((g - 1) / (2 * g)) - 1)


def test_random_states_against_bisection():
    rng = np.random.default_rng(0)
    n = 64
    rho = 10.0 ** rng.uniform(-2, 2, (2, n))
    pre = 10.0 ** rng.uniform(-3, 3, (2, n))
    vel = rng.uniform(-3, 3, (2, n))
    g = 5.0 / 3.0
    left, right = RiemannState(rho[0], vel[0], pre[0]), RiemannState(rho[1], vel[1], pre[1])
    p_all, _, vac_all = star_state(left, right, g, return_vacuum=True)   # broadcasting
    p_vm, _ = jax.vmap(lambda lft, r: star_state(lft, r, g))(left, right)
    np.testing.assert_allclose(p_vm, p_all, rtol=1e-13)
    n_checked = 0
    for i in range(n):
        wl, wr = (rho[0, i], vel[0, i], pre[0, i]), (rho[1, i], vel[1, i], pre[1, i])
        a_l, a_r = math.sqrt(g * wl[2] / wl[0]), math.sqrt(g * wr[2] / wr[0])
        vacuum = 2 * (a_l + a_r) / (g - 1) <= wr[1] - wl[1]
        assert bool(vac_all[i]) == vacuum
        if vacuum:
            assert float(p_all[i]) == 0.0
            continue
        def f(p, wl=wl, wr=wr):
            return (_pressure_function_np(p, *wl, g) + _pressure_function_np(p, *wr, g)
                    + wr[1] - wl[1])

        lo, hi = 0.0, max(wl[2], wr[2])
        while f(hi) < 0:
            hi *= 2
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if f(mid) < 0 else (lo, mid)
        assert float(p_all[i]) == pytest.approx(0.5 * (lo + hi), rel=1e-10)
        n_checked += 1
    assert n_checked > n // 2


def test_float32_in_float32_out():
    f32 = jnp.float32
    left = RiemannState(f32(1.0), f32(0.0), f32(1.0))
    right = RiemannState(f32(0.125), f32(0.0), f32(0.1))
    x = jnp.linspace(-0.5, 0.5, 101, dtype=f32)
    p, u = star_state(left, right, f32(GAMMA))
    assert p.dtype == f32 and u.dtype == f32
    out = sample(x, f32(0.2), left=left, right=right, gamma=f32(GAMMA))
    ref = sample(x.astype(jnp.float64), 0.2, left=SOD[0], right=SOD[1], gamma=GAMMA)
    for k, v in out.items():
        assert v.dtype == f32, k
        assert bool(jnp.all(jnp.isfinite(v)))
    np.testing.assert_allclose(float(p), 0.30313, rtol=1e-4)
    # away from the discontinuities the float32 solution matches float64
    assert np.median(np.abs(np.asarray(out["density"]) - np.asarray(ref["density"]))) < 1e-5
    g32 = jax.grad(lambda lp: jnp.sum(sample(x, f32(0.2), left=left._replace(pressure=lp),
                                             right=right, gamma=f32(GAMMA))["density"]))(f32(1.0))
    assert g32.dtype == f32 and bool(jnp.isfinite(g32))
    vac = sample(x, f32(0.5), left=RiemannState(*map(f32, VACUUM[0])),
                 right=RiemannState(*map(f32, VACUUM[1])), gamma=f32(GAMMA))
    assert vac["density"].dtype == f32 and bool(jnp.all(vac["density"] >= 0))
