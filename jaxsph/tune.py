"""Gradient-based tuning of the Monaghan viscosity (alpha, beta) against exact Riemann profiles.

`tune_viscosity(problems, resolution=..., steps=...)` fits one (alpha, beta) jointly over
the 1D Riemann problems 1-3 of the SPEC (sod, rarefaction, strong-shock) with optax
(Adam or L-BFGS). The parameters are kept positive with alpha = softplus(theta_alpha),
beta = softplus(theta_beta); the objective is the mean over problems of
`differentiable.profile_loss` (L1 or L2 misfit of rho, v, P at each problem's last
output time), differentiated through whole runs (`differentiable.rollout`).
`main_tune(argv)` is the `jaxsph tune` command line.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp

from jaxsph.differentiable import (
    NORMS,
    PROFILE_FIELDS,
    RolloutError,
    check_rollout,
    profile_loss,
    with_viscosity,
)
from jaxsph.validate import check_all_of, check_one_of

PROBLEMS = ("sod", "rarefaction", "strong-shock")
OPTIMIZERS = ("adam", "lbfgs")


def _softplus_inverse(y):
    return float(y + math.log(-math.expm1(-y)))


def riemann_setup(name: str, *, resolution: int = 100, alpha: float = 1.0, beta: float = 2.0,
                  epsilon: float = 0.01, t_end: float | None = None, dtype: str | None = None,
                  neighbours: str | None = None):
    """The `jaxsph.scenes` Setup of SPEC Problem `name` (in PROBLEMS) for tuning.

    Fixed smoothing length (one h = 1.2 x the sparse spacing), no viscosity switch,
    equal-mass tube; the neighbour search defaults to
    all_pairs for small tubes (a sorted window would be as wide as the tube) and to
    sorted_1d otherwise. dtype defaults to float64 when x64 is enabled.
    """
    from jaxsph.scenes import build

    check_one_of("problem", name, PROBLEMS)
    if dtype is None:
        dtype = "float64" if jax.config.read("jax_enable_x64") else "float32"
    if neighbours is None:
        neighbours = "all_pairs" if resolution < 250 else "auto"
    # The constant-alpha Monaghan (1992) viscosity of the SPEC (no switch), eta = 1.2: the
    # quantity tuned is that alpha, not a switch's alpha_max.
    overrides = dict(resolution=resolution, smoothing="fixed", alpha=alpha, beta=beta,
                     epsilon=epsilon, dtype=dtype, neighbours=neighbours, switch="none", eta=1.2)
    if t_end is not None:
        overrides["t_end"] = t_end
    return build(name, **overrides)


@dataclasses.dataclass
class TuneResult:
    """What `tune_viscosity` returns.

    Attributes:
      alpha, beta: fitted values.
      history: per iteration dict(step, loss, alpha, beta, per_problem={name: loss}).
      initial: dict(loss, per_problem) at the starting values.
      final: dict(loss, per_problem) at the fitted values.
      n_steps: {problem: differentiable step count used}.
      wall_s: total wall time.
    """

    alpha: float
    beta: float
    history: list
    initial: dict
    final: dict
    n_steps: dict
    wall_s: float

    def to_json(self) -> dict:
        return dataclasses.asdict(self)


class Objective:
    """The joint tuning objective over problems, as a function of theta [2].

    alpha, beta = softplus(theta); value(theta) is the mean over problems of each
    problem's `profile_loss`. Each problem's loss is jit-compiled once (forward and
    value_and_grad) and rebuilt with more steps when the Courant limit asks for it.

    Attributes:
      problems: names; setups: {name: Setup}; losses: {name: profile loss}.
    """

    def __init__(self, problems: Sequence[str] = PROBLEMS, *, resolution: int = 100,
                 norm: str = "l1", fields: Sequence[str] = ("density", "velocity", "pressure"),
                 init: tuple = (1.0, 2.0), epsilon: float = 0.01, t_ends: dict | None = None,
                 setups: dict | None = None, safety: float = 1.5,
                 checkpoint_every: int | None = None):
        check_all_of("problem", problems, PROBLEMS)
        check_one_of("norm", norm, NORMS)
        check_all_of("profile field", fields, PROFILE_FIELDS)
        if not (init[0] > 0 and init[1] > 0):
            raise ValueError(f"init must be positive (alpha, beta), got {init!r}")
        self.problems = tuple(problems)
        self.setups = {}
        for name in self.problems:
            setup = (setups or {}).get(name)
            if setup is None:
                setup = riemann_setup(name, resolution=resolution, alpha=init[0], beta=init[1],
                                      epsilon=epsilon)
            self.setups[name] = setup
        self._kwargs = {name: dict(norm=norm, fields=tuple(fields),
                                   t_end=(t_ends or {}).get(name), safety=safety,
                                   checkpoint_every=checkpoint_every)
                        for name in self.problems}
        self.losses, self._compiled, self._pure = {}, {}, {}
        for name in self.problems:
            self._build(name)

    def _build(self, name, n_steps=None):
        setup = self.setups[name]
        kwargs = dict(self._kwargs[name])
        if n_steps is not None:  # keep the neighbour list, only the step count changes
            kwargs.update(n_steps=n_steps, nbrs=self.losses[name].nbrs)
        loss = profile_loss(setup, **kwargs)
        base = setup.params

        def of_theta(theta):
            a, b = jax.nn.softplus(theta[0]), jax.nn.softplus(theta[1])
            return loss(with_viscosity(base, alpha=a, beta=b))

        self.losses[name] = loss
        self._compiled[name] = (jax.jit(jax.value_and_grad(of_theta, has_aux=True)),
                                jax.jit(of_theta))
        self._pure[name] = of_theta

    @property
    def n_steps(self) -> dict:
        return {name: loss.n_steps for name, loss in self.losses.items()}

    def _one(self, name, theta, with_grad):
        for _ in range(4):
            value_and_grad, value_only = self._compiled[name]
            if with_grad:
                (value, aux), grad = value_and_grad(theta)
            else:
                (value, aux), grad = value_only(theta), None
            try:
                check_rollout(aux.rollout)
                return value, grad, aux
            except RolloutError as err:
                if "too few" not in str(err):
                    raise
                self._build(name, int(math.ceil(1.5 * self.losses[name].n_steps)))
        raise RolloutError(f"{name}: the step count is still too small after 4 rebuilds")

    def value_and_grad(self, theta):
        """(joint loss [], d loss / d theta [2], {problem: loss}) at theta."""
        theta = jnp.asarray(theta)
        total, grad, per = 0.0, jnp.zeros_like(theta), {}
        for name in self.problems:
            value, g, _ = self._one(name, theta, True)
            per[name] = float(value)
            total = total + value / len(self.problems)
            grad = grad + g / len(self.problems)
        return total, grad, per

    def value(self, theta):
        """(joint loss [], {problem: loss}) at theta (forward runs only)."""
        theta = jnp.asarray(theta)
        per = {name: float(self._one(name, theta, False)[0]) for name in self.problems}
        return sum(per.values()) / len(per), per

    def traceable_value(self, theta):
        """Joint loss [] as a pure function (no host checks): for optax line searches,
        which trace it. Validity is checked at the accepted point by `value_and_grad`."""
        return sum(self._pure[name](theta)[0] for name in self.problems) / len(self.problems)

    def details(self, theta) -> dict:
        """{problem: {field: misfit}} at theta (forward runs)."""
        theta = jnp.asarray(theta)
        return {name: {k: float(v) for k, v in self._one(name, theta, False)[2].per_field.items()}
                for name in self.problems}


def theta_of(alpha: float, beta: float):
    """softplus pre-image [2] of (alpha, beta)."""
    return jnp.asarray([_softplus_inverse(alpha), _softplus_inverse(beta)])


def viscosity_of(theta) -> tuple:
    """(alpha, beta) = softplus(theta) as floats."""
    return tuple(float(v) for v in jax.nn.softplus(jnp.asarray(theta)))


def tune_viscosity(problems: Sequence[str] = PROBLEMS, *, resolution: int = 100,
                   steps: int = 40, optimizer: str = "adam", learning_rate: float = 0.05,
                   norm: str = "l1", fields: Sequence[str] = ("density", "velocity", "pressure"),
                   init: tuple = (1.0, 2.0), epsilon: float = 0.01,
                   t_ends: dict | None = None, setups: dict | None = None,
                   safety: float = 1.5, checkpoint_every: int | None = None,
                   objective: Objective | None = None,
                   callback: Callable | None = None, verbose: bool = False) -> TuneResult:
    """Fit (alpha, beta) jointly over `problems` by gradient descent through whole runs.

    Args:
      problems: names in PROBLEMS (one viscosity for all of them).
      resolution: particles per unit length in the dense state of each tube.
      steps: optimiser iterations.
      optimizer: "adam" (optax.adam(learning_rate) on the softplus pre-images) or
        "lbfgs" (optax.lbfgs with its zoom line search; learning_rate unused).
      norm: "l1" or "l2" misfit (see `differentiable.profile_misfit`).
      fields: profiles compared, from differentiable.PROFILE_FIELDS.
      init: starting (alpha, beta).
      t_ends: {problem: comparison time}; default each problem's last output time.
      setups: {problem: Setup} to use instead of `riemann_setup(problem, ...)`.
      safety: step-count margin over an adaptive run at the starting values; when the
        Courant limit later needs more steps (larger viscosity) the problem's loss is
        rebuilt with 1.5x the steps.
      objective: a prebuilt `Objective` (reuses its compiled functions; then problems,
        resolution, norm, fields, epsilon, t_ends, setups, safety are ignored).
      callback: called as callback(record) after every iteration.
    Returns:
      TuneResult; alpha, beta are those of the lowest loss seen.
    """
    import optax

    if optimizer not in OPTIMIZERS:
        raise ValueError(f"unknown optimizer {optimizer!r}; valid: {', '.join(OPTIMIZERS)}")
    if not (isinstance(steps, int) and steps >= 0):
        raise ValueError(f"steps must be a non-negative int, got {steps!r}")
    if not (init[0] > 0 and init[1] > 0):
        raise ValueError(f"init must be positive (alpha, beta), got {init!r}")
    started = time.perf_counter()
    if objective is None:
        objective = Objective(problems, resolution=resolution, norm=norm, fields=fields,
                              init=init, epsilon=epsilon, t_ends=t_ends, setups=setups,
                              safety=safety, checkpoint_every=checkpoint_every)
    theta = theta_of(*init)
    opt = optax.adam(learning_rate) if optimizer == "adam" else optax.lbfgs()
    opt_state = opt.init(theta)
    history = []

    def record(step, value, per, theta):
        a, b = viscosity_of(theta)
        rec = dict(step=step, loss=float(value), alpha=a, beta=b, per_problem=per)
        history.append(rec)
        if callback is not None:
            callback(rec)
        if verbose:
            print(f"step {step:3d}  loss {float(value):.6f}  alpha {a:.4f}  beta {b:.4f}",
                  flush=True)

    value, grad, per = objective.value_and_grad(theta)
    initial = dict(loss=float(value), per_problem=per)
    record(0, value, per, theta)
    for step in range(1, steps + 1):
        if optimizer == "adam":
            updates, opt_state = opt.update(grad, opt_state, theta)
        else:
            updates, opt_state = opt.update(
                grad, opt_state, theta, value=value, grad=grad,
                value_fn=objective.traceable_value)
        theta = optax.apply_updates(theta, updates)
        value, grad, per = objective.value_and_grad(theta)
        record(step, value, per, theta)
    best = min(history, key=lambda r: r["loss"])
    final = dict(loss=best["loss"], per_problem=best["per_problem"])
    return TuneResult(alpha=best["alpha"], beta=best["beta"], history=history, initial=initial,
                      final=final, n_steps=objective.n_steps,
                      wall_s=time.perf_counter() - started)


def tune_parser(parser: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    """Arguments of `jaxsph tune` (adds to `parser` when given, e.g. a CLI subparser)."""
    parser = parser or argparse.ArgumentParser(
        prog="jaxsph tune", description="fit viscosity (alpha, beta) to exact Riemann profiles")
    parser.add_argument("--problems", default=",".join(PROBLEMS),
                        help=f"comma-separated subset of {', '.join(PROBLEMS)}")
    parser.add_argument("--resolution", type=int, default=100,
                        help="particles per unit length on the left (default 100)")
    parser.add_argument("--steps", type=int, default=40, help="optimiser iterations")
    parser.add_argument("--optimizer", choices=OPTIMIZERS, default="adam")
    parser.add_argument("--learning-rate", type=float, default=0.05)
    parser.add_argument("--norm", choices=NORMS, default="l1")
    parser.add_argument("--alpha", type=float, default=1.0, help="starting alpha")
    parser.add_argument("--beta", type=float, default=2.0, help="starting beta")
    parser.add_argument("--out", default=None, help="write the result as JSON to this file")
    return parser


def main_tune(argv: Sequence[str] | None = None, args: argparse.Namespace | None = None) -> int:
    """`jaxsph tune`: fit, print the per-problem table, optionally write JSON. Returns 0.

    Either parses `argv` (see `tune_parser`) or takes already parsed `args` (from the
    `jaxsph` CLI's subparser). Bad problem names raise ValueError.
    """
    if args is None:
        args = tune_parser().parse_args(argv)
    problems = tuple(p.strip() for p in args.problems.split(",") if p.strip())
    check_all_of("problem", problems, PROBLEMS)
    jax.config.update("jax_enable_x64", True)
    result = tune_viscosity(problems, resolution=args.resolution, steps=args.steps,
                            optimizer=args.optimizer, learning_rate=args.learning_rate,
                            norm=args.norm, init=(args.alpha, args.beta), verbose=True)
    print(f"fitted alpha = {result.alpha:.5f}, beta = {result.beta:.5f} "
          f"({result.wall_s:.1f} s)")
    print(f"{'problem':<14}{'loss before':>14}{'loss after':>14}")
    for name in problems:
        print(f"{name:<14}{result.initial['per_problem'][name]:>14.6f}"
              f"{result.final['per_problem'][name]:>14.6f}")
    print(f"{'joint':<14}{result.initial['loss']:>14.6f}{result.final['loss']:>14.6f}")
    if args.out:
        with open(args.out, "w") as handle:
            json.dump(result.to_json(), handle, indent=2)
    return 0
