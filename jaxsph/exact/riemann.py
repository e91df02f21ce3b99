"""Exact Riemann solver for the 1-D ideal-gas Euler equations.

Follows E. F. Toro, *Riemann Solvers and Numerical Methods for Fluid Dynamics*
(3rd ed., 2009), chapter 4: the pressure function f(p) (eq. 4.5, with f_L, f_R
of eqs. 4.6-4.7) solved by Newton-Raphson (sec. 4.3), the particle velocity
u* (eq. 4.9), the full wave-pattern sampling (sec. 4.5) and vacuum (sec. 4.6):
initially vacuum states (rho = 0, secs. 4.6.1-4.6.2) and vacuum generation when
the pressure-positivity condition (eq. 4.40) fails (sec. 4.6.3).

Everything is written with ``jnp``/``lax`` only, so ``jax.jit``, ``jax.grad``
and ``jax.vmap`` work.  Branches are selected with ``jnp.where`` and every
unselected branch is evaluated on "safe" arguments (double-where), so values
*and* gradients stay finite, including in and next to vacuum.  Dtypes follow
the inputs.  Non-vacuum states need rho > 0 and p > 0; a state with rho == 0
is treated as vacuum (its pressure and velocity are ignored).
"""
import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

__all__ = ["RiemannState", "sample", "star_state"]


class RiemannState(NamedTuple):
    """Primitive state on one side of the discontinuity (scalars or 0-d arrays)."""

    density: Any
    velocity: Any
    pressure: Any


def _float_dtype(*xs):
    dt = jnp.result_type(*xs)
    return dt if jnp.issubdtype(dt, jnp.floating) else jnp.result_type(dt, float)


def _pressure_function(p, rho, pk, ak, g):
    """f_K(p) (Toro eqs. 4.6/4.7) and its derivative f_K'(p) (sec. 4.3.2)."""
    a_k = 2.0 / ((g + 1.0) * rho)                    # A_K
    b_k = (g - 1.0) / (g + 1.0) * pk                 # B_K
    q = jnp.sqrt(a_k / (p + b_k))
    f_shock = (p - pk) * q
    d_shock = q * (1.0 - 0.5 * (p - pk) / (b_k + p))
    ratio = p / pk
    f_rare = 2.0 * ak / (g - 1.0) * (ratio ** ((g - 1.0) / (2.0 * g)) - 1.0)
    d_rare = ratio ** (-(g + 1.0) / (2.0 * g)) / (rho * ak)
    shock = p > pk
    return jnp.where(shock, f_shock, f_rare), jnp.where(shock, d_shock, d_rare)


def _initial_guess(rl, ul, pl, al, rr, ur, pr, ar, g, floor):
    """Adaptive PVRS / TRRS / TSRS guess (Toro sec. 4.3.2 and sec. 9.5.1)."""
    du = ur - ul
    p_pv = jnp.maximum(0.5 * (pl + pr) - 0.125 * du * (rl + rr) * (al + ar), floor)
    p_min, p_max = jnp.minimum(pl, pr), jnp.maximum(pl, pr)
    z = (g - 1.0) / (2.0 * g)
    num = jnp.maximum(al + ar - 0.5 * (g - 1.0) * du, 0.0)
    p_tr = (num / (al / pl ** z + ar / pr ** z)) ** (1.0 / z)
    gl = jnp.sqrt(2.0 / ((g + 1.0) * rl) / (p_pv + (g - 1.0) / (g + 1.0) * pl))
    gr = jnp.sqrt(2.0 / ((g + 1.0) * rr) / (p_pv + (g - 1.0) / (g + 1.0) * pr))
    p_ts = (gl * pl + gr * pr - du) / (gl + gr)
    use_pv = (p_max / p_min < 2.0) & (p_pv >= p_min) & (p_pv <= p_max)
    guess = jnp.where(use_pv, p_pv, jnp.where(p_pv < p_min, p_tr, p_ts))
    return jnp.maximum(guess, floor)


def _solve(left, right, gamma, iterations):
    """Cast inputs, compute sound speeds, vacuum flags, p* and u*."""
    dt = _float_dtype(*left, *right, gamma)
    rl, ul, pl = (jnp.asarray(v, dt) for v in left)
    rr, ur, pr = (jnp.asarray(v, dt) for v in right)
    g = jnp.asarray(gamma, dt)
    vac_l, vac_r = rl <= 0, rr <= 0
    one = jnp.ones((), dt)
    # double-where "safe" copies: a vacuum side is replaced by rho = p = 1
    rl_s, pl_s = jnp.where(vac_l, one, rl), jnp.where(vac_l, one, pl)
    rr_s, pr_s = jnp.where(vac_r, one, rr), jnp.where(vac_r, one, pr)
    al_s, ar_s = jnp.sqrt(g * pl_s / rl_s), jnp.sqrt(g * pr_s / rr_s)
    al, ar = jnp.where(vac_l, 0.0, al_s), jnp.where(vac_r, 0.0, ar_s)
    # vacuum-front speeds S*_L, S*_R (sec. 4.6); against an initial vacuum
    # the opposite front coincides with the rarefaction tail
    sl_raw = ul + 2.0 * al / (g - 1.0)
    sr_raw = ur - 2.0 * ar / (g - 1.0)
    s_vl = jnp.where(vac_l, sr_raw, sl_raw)
    s_vr = jnp.where(vac_r, sl_raw, sr_raw)
    # pressure-positivity condition, eq. 4.40: fails -> vacuum is generated
    vac = vac_l | vac_r | (2.0 * (al + ar) / (g - 1.0) <= ur - ul)

    # Newton-Raphson on f(p) = f_L + f_R + du (eq. 4.5); a vacuum problem is
    # swapped for a trivial one so that no branch ever sees bad numbers.
    nl = (jnp.where(vac, one, rl_s), jnp.where(vac, 0.0, ul), jnp.where(vac, one, pl_s))
    nr = (jnp.where(vac, one, rr_s), jnp.where(vac, 0.0, ur), jnp.where(vac, one, pr_s))
    nal, nar = jnp.sqrt(g * nl[2] / nl[0]), jnp.sqrt(g * nr[2] / nr[0])
    floor = jnp.finfo(dt).eps ** 2 * (nl[2] + nr[2])

    def f_and_df(p, nl, nr, nal, nar, g):
        fl, dfl = _pressure_function(p, nl[0], nl[2], nal, g)
        fr, dfr = _pressure_function(p, nr[0], nr[2], nar, g)
        return fl + fr + (nr[1] - nl[1]), dfl + dfr, fl, fr

    sg = lax.stop_gradient
    c = tuple(sg(v) for v in (*nl, *nr, nal, nar, g))
    cl, cr = c[0:3], c[3:6]

    def newton(_, p):
        f, df, _, _ = f_and_df(p, cl, cr, c[6], c[7], c[8])
        return jnp.maximum(p - f / df, sg(floor))

    p0 = _initial_guess(*cl, c[6], *cr, c[7], c[8], sg(floor))
    p = sg(lax.fori_loop(0, iterations, newton, p0))
    # one final, differentiable Newton step with frozen f': its gradient is the
    # implicit-function-theorem derivative dp*/dtheta = -(df/dtheta) / f'(p*)
    f, df, _, _ = f_and_df(p, nl, nr, nal, nar, g)
    p = jnp.maximum(p - f / sg(df), floor)
    _, _, fl, fr = f_and_df(p, nl, nr, nal, nar, g)
    u = 0.5 * (nl[1] + nr[1]) + 0.5 * (fr - fl)              # eq. 4.9

    p_star = jnp.where(vac, 0.0, p)
    u_star = jnp.where(vac, 0.5 * (s_vl + s_vr), u)
    return {"g": g, "rl": rl, "ul": ul, "pl": pl, "al": al,
            "rr": rr, "ur": ur, "pr": pr, "ar": ar,
            "rl_s": rl_s, "pl_s": pl_s, "al_s": al_s, "rr_s": rr_s, "pr_s": pr_s, "ar_s": ar_s,
            "vac_l": vac_l, "vac_r": vac_r, "vac": vac, "s_vl": s_vl, "s_vr": s_vr,
            "p": p_star, "u": u_star, "p_safe": jnp.where(vac, one, p)}


def star_state(left, right, gamma, *, iterations=30, return_vacuum=False):
    """Star-region pressure and velocity (Toro sec. 4.3).

    Args:
      left, right: ``RiemannState`` of scalars / 0-d arrays (arrays of equal
        shape also work elementwise, or use ``jax.vmap``).
      gamma: ratio of specific heats.
      iterations: fixed number of Newton iterations (static).
      return_vacuum: if True also return the boolean vacuum flag.

    Returns:
      ``(p_star, u_star)`` (or ``(p_star, u_star, vacuum)``), 0-d arrays.  If
      vacuum is present (an input density is 0, or eq. 4.40 fails) then
      ``p_star = 0`` and ``u_star = (S*_L + S*_R) / 2``, the mean of the two
      vacuum-front speeds (sec. 4.6).  Gradients of p* use the implicit
      function theorem (one differentiable Newton step at the converged root).
    """
    s = _solve(left, right, gamma, iterations)
    return (s["p"], s["u"], s["vac"]) if return_vacuum else (s["p"], s["u"])


def _side(s, S, sign):
    """Sample one side of the wave pattern (Toro sec. 4.5; sign=+1 left, -1 right).

    The right side is the mirror image of the left one (u -> -u, S -> -S)."""
    k = "l" if sign > 0 else "r"
    g, vac, p, u = s["g"], s["vac"], s["p"], sign * s["u"]
    rk, uk, pk, ak = s["r" + k], sign * s["u" + k], s["p" + k], s["a" + k]
    rk_s, pk_s, ak_s = s["r" + k + "_s"], s["p" + k + "_s"], s["a" + k + "_s"]
    sv = sign * s["s_v" + k]
    S = sign * S
    gm = (g - 1.0) / (g + 1.0)
    ratio = s["p_safe"] / pk_s
    shock = (p > pk) & ~vac
    # shock: speed and post-shock density; rarefaction: isentropic density
    s_shock = uk - ak_s * jnp.sqrt((g + 1.0) / (2.0 * g) * ratio + (g - 1.0) / (2.0 * g))
    rho_star = jnp.where(shock, rk_s * (ratio + gm) / (gm * ratio + 1.0),
                         rk_s * ratio ** (1.0 / g))
    s_head = jnp.where(s["vac_" + k], sv, uk - ak)
    s_tail = jnp.where(vac, sv, u - ak_s * ratio ** ((g - 1.0) / (2.0 * g)))
    # star (or, in a vacuum problem, vacuum) state next to the contact
    zero = jnp.zeros_like(S)
    star = (jnp.where(vac, zero, rho_star), jnp.where(vac, S, u), jnp.where(vac, zero, p))
    # isentropic fan; bracket evaluated only inside the fan (double-where)
    in_fan = ~shock & (S > s_head) & (S < s_tail)
    b = 2.0 / (g + 1.0) + (g - 1.0) / ((g + 1.0) * ak_s) * (uk - S)
    b = jnp.where(in_fan, b, 1.0)
    fan = (rk * b ** (2.0 / (g - 1.0)),
           2.0 / (g + 1.0) * (ak + 0.5 * (g - 1.0) * uk + S),
           pk * b ** (2.0 * g / (g - 1.0)))
    upstream = jnp.where(shock, S <= s_shock, S <= s_head)
    out = [jnp.where(upstream, w0, jnp.where(in_fan, wf, ws))
           for w0, wf, ws in zip((rk, uk, pk), fan, star)]
    out[1] = sign * out[1]
    return out


def sample(x, t, *, left, right, gamma, x0=0.0, iterations=30):
    """Sample the exact solution W(x, t) of the Riemann problem (Toro sec. 4.5-4.6).

    Args:
      x: positions, array of shape [n] (any shape works, elementwise).
      t: time, scalar.  The self-similar variable is S = (x - x0) / t, so
        t > 0 is required for the evolved solution; for t <= 0 the initial
        discontinuity is returned (left state for x < x0, right for x >= x0).
      left, right: ``RiemannState`` of scalars; gamma: ratio of specific heats.
      x0: initial position of the discontinuity.

    Returns:
      dict with ``density``, ``velocity``, ``pressure`` and specific
      ``internal_energy`` = p / ((gamma - 1) rho), each of x's shape.  In vacuum
      density = pressure = internal_energy = 0 exactly and the (physically
      undefined) velocity is returned as x/t, continuous with the adjoining
      rarefaction tails whose speeds are S*_L = uL + 2aL/(g-1) and
      S*_R = uR - 2aR/(g-1).
    """
    # One compiled program per shape (eagerly, each of the ~60 operations compiles alone);
    # a 1D x is padded to a bucket (a power of two, at least SAMPLE_BUCKET points), so the
    # error table at the particles and the figure's grid share one compilation.
    if np.ndim(x) != 1:
        return _sample(x, t, left, right, gamma, x0, iterations)
    n = np.shape(x)[0]
    size = max(SAMPLE_BUCKET, 1 << max(0, n - 1).bit_length())
    padded = jnp.pad(jnp.asarray(x), (0, size - n), mode="edge") if n else jnp.zeros(size)
    out = _sample(padded, t, left, right, gamma, x0, iterations)
    return {k: v[:n] for k, v in out.items()}


SAMPLE_BUCKET = 2048


@functools.partial(jax.jit, static_argnames="iterations")
def _sample(x, t, left, right, gamma, x0, iterations):
    s = _solve(left, right, gamma, iterations)
    dt = s["g"].dtype
    x, t, x0 = jnp.asarray(x, dt), jnp.asarray(t, dt), jnp.asarray(x0, dt)
    evolved = t > 0
    S = (x - x0) / jnp.where(evolved, t, 1.0)
    wl, wr = _side(s, S, +1), _side(s, S, -1)
    is_left = S <= s["u"]
    rho, u, p = (jnp.where(is_left, a, b) for a, b in zip(wl, wr))
    u = jnp.where(rho > 0, u, S)
    # t <= 0: the initial discontinuity
    init_left = x < x0
    rho0, u0, p0 = (jnp.where(init_left, a, b) for a, b in
                    zip((s["rl"], s["ul"], s["pl"]), (s["rr"], s["ur"], s["pr"])))
    rho, u, p = (jnp.where(evolved, a, b) for a, b in ((rho, rho0), (u, u0), (p, p0)))
    pos = rho > 0
    e = jnp.where(pos, p / ((s["g"] - 1.0) * jnp.where(pos, rho, 1.0)), 0.0)
    return {"density": rho, "velocity": u, "pressure": jnp.where(pos, p, 0.0),
            "internal_energy": e}
