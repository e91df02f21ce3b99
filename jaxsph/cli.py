"""Command line: `jaxsph list`, `jaxsph run SCENE [--set key=value ...] [--out DIR]`."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time


def _parse_sets(items) -> dict:
    overrides = {}
    for item in items or []:
        if "=" not in item:
            raise ValueError(f"--set expects key=value, got {item!r}")
        key, value = item.split("=", 1)
        overrides[key.strip()] = value.strip()
    return overrides


def cmd_list(args) -> int:
    from jaxsph.scenes import SCENES

    for name, scene in SCENES.items():
        print(f"{name:14s} {scene.summary}")
        if args.verbose:
            for p in scene.parameters:
                print(f"    {p.name:12s} = {p.default!s:12s} {p.describe_range()}; {p.help}")
    if not args.verbose:
        print("\n(`jaxsph list -v` shows each scene's parameters with defaults and ranges)")
    return 0


def _prepare_out(out: str, overwrite: bool) -> None:
    if os.path.isdir(out) and any(n.startswith("snapshot_") or n == "errors.json"
                                  for n in os.listdir(out)):
        if not overwrite:
            raise ValueError(f"output folder {out!r} already holds a run; choose another --out "
                             "or pass --overwrite to replace it")
    os.makedirs(out, exist_ok=True)


def cmd_run(args) -> int:
    import jax

    from jaxsph import io, simulate
    from jaxsph.analysis import l1_errors
    from jaxsph.plotting import plot_profiles
    from jaxsph.scenes import get_scene

    scene = get_scene(args.scene)
    overrides = _parse_sets(args.set)
    config = scene.resolve(overrides)
    if config.get("dtype", "float64") == "float64":
        jax.config.update("jax_enable_x64", True)
    out = args.out or os.path.join("runs", args.scene)
    _prepare_out(out, args.overwrite)
    setup = scene.builder(config)
    meta = {"scene": setup.name, "config": config}
    table = []

    def on_output(index, state, fields):
        io.write_snapshot(os.path.join(out, f"snapshot_{index:03d}.hdf5"), state, fields,
                          box=setup.model.box, meta=meta)
        if setup.exact is not None and setup.state.dim == 1:
            exact = setup.exact(state.position[:, 0], float(state.time))
            table.append({"time": float(state.time),
                          **l1_errors(state, fields, exact, setup.region)})

    start = time.perf_counter()
    result = simulate.run(setup.model, setup.state, setup.params,
                          output_times=setup.output_times, on_output=on_output,
                          integrator=setup.config.get("integrator", "rk2"),
                          progress=args.progress)
    wall = time.perf_counter() - start
    print(f"{setup.name}: {setup.state.n} particles, {result.steps} steps, "
          f"{wall:.2f} s wall (compilation included); snapshots in {out}/")
    if table:
        print("L1 errors (volume-weighted, |x| < 0.5):")
        print(f"{'t':>8s} {'rho':>10s} {'v':>10s} {'P':>10s} {'u':>10s}")
        for row in table:
            print(f"{row['time']:8.4g} {row['density']:10.3e} {row['velocity']:10.3e} "
                  f"{row['pressure']:10.3e} {row['internal_energy']:10.3e}")
        with open(os.path.join(out, "errors.json"), "w") as f:
            json.dump({"scene": setup.name, "config": config, "steps": result.steps,
                       "wall_s": wall, "l1": table}, f, indent=2)
        if not args.no_plot:
            png = os.path.join(out, f"{setup.name}.png")
            plot_profiles(result.outputs, setup.exact, png, region=setup.region,
                          title=f"{setup.name} ({setup.state.n} particles)")
            print(f"plot: {png}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="jaxsph", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    p_list = sub.add_parser("list", help="list scenes and their parameters")
    p_list.add_argument("-v", "--verbose", action="store_true")
    p_list.set_defaults(func=cmd_list)
    p_run = sub.add_parser("run", help="run a scene")
    p_run.add_argument("scene")
    p_run.add_argument("--set", action="append", metavar="KEY=VALUE",
                       help="override a scene parameter (repeatable)")
    p_run.add_argument("--out", help="output folder (default runs/SCENE)")
    p_run.add_argument("--overwrite", action="store_true",
                       help="allow writing into a folder that already holds a run")
    p_run.add_argument("--no-plot", action="store_true")
    p_run.add_argument("--progress", action="store_true", help="show a progress bar")
    p_run.set_defaults(func=cmd_run)
    from jaxsph.tune import main_tune, tune_parser

    p_tune = sub.add_parser("tune", help="fit viscosity (alpha, beta) jointly to the exact "
                                         "Riemann profiles of Problems 1-3")
    tune_parser(p_tune)
    p_tune.set_defaults(func=lambda args: main_tune(args=args))
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except ValueError as err:
        print(f"jaxsph: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
