"""Command line: `jaxsph list [-v]`, `jaxsph run SCENE [--set key=value ...] [--out DIR]
[--restart SNAPSHOT] [--devices N|all] [--files-per-snapshot N|per-device]
[--coordinator HOST:PORT|auto --num-processes P --process-id I]`, `jaxsph plot SNAPSHOT ...`,
`jaxsph tune`, `jaxsph --version`.

`run` writes into its folder: snapshots (SWIFT layout, yt and swiftsimio open them),
`initial.hdf5` (t = 0), `summary.json` (steps, wall/CPU time, compilations, memory),
`errors.json` and `SCENE.png` for the shock tubes, `energies.csv`, `energies.png` and
`profiles.png` for Evrard. Compiled steps are kept in JAX's persistent cache
(`$JAXSPH_CACHE_DIR`, default ~/.cache/jaxsph/jax), so a second run of the same set-up does
not compile again; `--no-compile-cache` switches it off. (It was opt-in after crashes in
the cache's write and read during full test-suite runs. Those runs came before the fix that
keeps a suite process below the kernel's memory-map limit, the likely cause; since then the
whole suite runs with the cache on for every test, strong shock included, without a crash.)
"""

from __future__ import annotations

import argparse
import os
import sys


def cache_dir() -> str:
    """The persistent compilation cache folder: $JAXSPH_CACHE_DIR, else
    $XDG_CACHE_HOME/jaxsph/jax, else ~/.cache/jaxsph/jax."""
    if os.environ.get("JAXSPH_CACHE_DIR"):
        return os.environ["JAXSPH_CACHE_DIR"]
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "jaxsph", "jax")


def enable_compile_cache(folder: str | None = None) -> str:
    """Turn on JAX's persistent compilation cache in `folder` (default `cache_dir()`), for
    every compilation however short (the run's chunk, fields, allocation helpers). A cache
    folder already configured in JAX (JAX_COMPILATION_CACHE_DIR, the test suite's) is kept
    unless $JAXSPH_CACHE_DIR names one. Returns the folder in use."""
    import jax

    configured = jax.config.jax_compilation_cache_dir
    if folder is None and configured and not os.environ.get("JAXSPH_CACHE_DIR"):
        return configured      # a cache the caller set up (JAX_COMPILATION_CACHE_DIR, tests)
    folder = folder or cache_dir()
    os.makedirs(folder, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", folder)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return folder


def _parse_sets(items) -> dict:
    overrides = {}
    for item in items or []:
        if "=" not in item:
            raise ValueError(f"--set expects key=value, got {item!r}")
        key, value = item.split("=", 1)
        overrides[key.strip()] = value.strip()
    return overrides


def describe_range(p) -> str:
    """A parameter's valid values as `--set` accepts them (an absent bound is open: inf
    itself is never accepted)."""
    if p.choices:
        return "one of " + ", ".join(map(str, p.choices))
    if p.low is None and p.high is None:
        return f"any {p.kind.__name__}"
    lo = "(" if (p.low_open or p.low is None) else "["
    hi = ")" if (p.high_open or p.high is None) else "]"
    low = "-inf" if p.low is None else repr(p.low)
    high = "inf" if p.high is None else repr(p.high)
    return f"{p.kind.__name__} in {lo}{low}, {high}{hi}"


def cmd_list(args) -> int:
    from jaxsph.scenes import SCENES

    name_width = max(len(n) for n in SCENES) + 2
    for name, scene in SCENES.items():
        print(f"{name:{name_width}s}{scene.summary}")
        if args.verbose:
            width = max(len(p.name) for p in scene.parameters)
            shown = [str(p.default) for p in scene.parameters]
            value_width = max(len(s) for s in shown)
            for p, default in zip(scene.parameters, shown):
                print(f"    {p.name:{width}s} = {default:{value_width}s}  "
                      f"{describe_range(p)}; {p.help}")
    if not args.verbose:
        print("\n(`jaxsph list -v` shows each scene's parameters with defaults and ranges)")
    return 0


def cmd_run(args) -> int:
    from jaxsph import multihost, runner

    # Before anything touches a JAX backend: the launch options, then the connection.
    several = (multihost.start(args.coordinator, args.num_processes, args.process_id)
               and multihost.several())
    if not several:
        make_plan, out, cache, devices, files = _prepare_run(args, several=False)
    else:
        # Every process checks the run; a refusal on one is raised on all (none goes on
        # to wait for the others in a collective).
        error = None
        try:
            make_plan, out, cache, devices, files = _prepare_run(args, several=True)
        except ValueError as err:
            error = str(err)
        multihost.agree(error)
    runner.run_plan(make_plan, out, restart_from=args.restart, plot=not args.no_plot,
                    progress=args.progress, cache=cache, devices=devices, files=files)
    return 0


def _prepare_run(args, *, several: bool):
    """`jaxsph run`'s checks, all before anything compiles, and the output folder (with
    `several` processes made ready by process 0 only): (make_plan, out, cache, devices,
    files)."""
    from jaxsph import multihost, restart
    from jaxsph.scenes import get_scene

    scene = get_scene(args.scene)
    overrides = _parse_sets(args.set)
    devices = _devices(args.devices)
    files = restart.files_per_snapshot(args.files_per_snapshot, 1)     # the value's form
    # Before anything compiles: JAX decides once per process whether the cache is used.
    cache = None if args.no_compile_cache else enable_compile_cache()
    if args.restart:
        # A missing or unreadable file is reported before anything is compiled.
        plan = restart.resume(args.restart, overrides, scene=args.scene)
        out = args.out or os.path.dirname(os.path.abspath(args.restart))
    else:
        import jax

        config = scene.resolve(overrides)
        if config.get("dtype", "float64") == "float64":
            jax.config.update("jax_enable_x64", True)
        plan = None
        out = args.out or os.path.join("runs", args.scene)
    if several and devices == 1:
        import jax

        raise ValueError(f"a run across {jax.process_count()} processes needs --devices all "
                         f"(or a multiple of {jax.process_count()}); --devices 1 would run "
                         "the whole scene in every process")
    if not several or multihost.is_writer():
        restart.prepare_output_dir(out, args.overwrite, resume_from=args.restart)
    if devices != 1:
        # Before anything compiles: the device count, and the physics a sharded run has.
        from jaxsph import distributed

        devices = distributed.resolve_devices(devices)
        setup = plan.setup if plan is not None else scene.builder(config)
        distributed.check_supported(setup.model, setup.state, params=setup.params,
                                    config=setup.config)
        if plan is None:
            plan = restart.fresh(setup)
    files = restart.files_per_snapshot(args.files_per_snapshot, devices)
    if plan is not None:
        from jaxsph import snapshot_sets

        snapshot_sets.check_files(files, int(plan.state.n))
    make_plan = (lambda: plan) if plan is not None else (
        lambda: restart.fresh(scene.builder(config)))
    return make_plan, out, cache, devices, files


def _devices(value):
    """--devices: an int >= 1 or "all"."""
    if value == "all":
        return value
    try:
        devices = int(value)
    except (TypeError, ValueError):
        devices = 0
    if devices < 1:
        raise ValueError(f"--devices expects an int >= 1 or 'all', got {value!r}")
    return devices


def cmd_plot(args) -> int:
    import jax

    from jaxsph import io
    from jaxsph.runner import SnapshotFields

    # Snapshots are read at their own precision (float64 files with x64 on).
    jax.config.update("jax_enable_x64", True)
    from jaxsph.plotting import plot_profiles, plot_projection, plot_radial

    snaps = []
    for path in args.snapshot:
        state, info = io.read_snapshot(path)
        snaps.append((state, SnapshotFields(info), info))
    dim = snaps[0][0].dim
    if any(s.dim != dim for s, _, _ in snaps):
        raise ValueError("jaxsph plot: the snapshots have different dimensions")
    kind = args.kind or ("profile" if dim == 1 else "radial")
    valid = {1: ("profile",), 2: ("projection",), 3: ("radial", "projection")}[dim]
    if kind not in valid:
        raise ValueError(f"--kind {kind} does not apply to {dim}D snapshots; valid: "
                         f"{', '.join(valid)}")
    png = args.out or os.path.splitext(args.snapshot[-1])[0] + f"_{kind}.png"
    if kind == "profile":
        exact, region = _scene_exact(snaps[0][2]["meta"])
        plot_profiles([(s, f) for s, f, _ in snaps], exact, png, region=region,
                      title=os.path.basename(args.snapshot[-1]))
    elif kind == "radial":
        plot_radial([(s, f) for s, f, _ in snaps], png)
    else:
        plot_projection(snaps[-1][0], png)
    print(f"plot: {png}")
    return 0


def _scene_exact(meta):
    """(exact_fn, region) of the scene that wrote a snapshot, or (None, None)."""
    from jaxsph.scenes import SCENES

    name = meta.get("scene")
    if name not in SCENES or "config" not in meta:
        return None, None
    scene = SCENES[name]
    stored = {k: v for k, v in meta["config"].items() if v is not None}
    setup = scene.builder(scene.resolve(stored))
    return setup.exact, setup.region


def build_parser() -> argparse.ArgumentParser:
    from jaxsph import io
    from jaxsph.scenes import SCENES

    parser = argparse.ArgumentParser(prog="jaxsph", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"jaxsph {io.code_version()}")
    sub = parser.add_subparsers(dest="command", required=True)
    p_list = sub.add_parser("list", help="list scenes and their parameters")
    p_list.add_argument("-v", "--verbose", action="store_true",
                        help="show every parameter with its default and valid values")
    p_list.set_defaults(func=cmd_list)
    scenes = "\n".join(f"  {name:14s} {s.summary}" for name, s in SCENES.items())
    p_run = sub.add_parser(
        "run", help="run a scene", formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Run a scene and write its snapshots, summary.json and figures.",
        epilog=f"scenes:\n{scenes}\n\n`jaxsph list -v` shows each scene's parameters.")
    p_run.add_argument("scene", help="scene name (listed below)")
    p_run.add_argument("--set", action="append", metavar="KEY=VALUE",
                       help="override a scene parameter (repeatable)")
    p_run.add_argument("--out", help="output folder (default runs/SCENE)")
    p_run.add_argument("--overwrite", action="store_true",
                       help="replace the run already in --out (removes only that run's own "
                            "files: snapshots, initial.hdf5, summary.json, errors.json, "
                            "energies.csv, its figures)")
    p_run.add_argument("--restart", metavar="SNAPSHOT",
                       help="continue the run that wrote SNAPSHOT (any snapshot_NNN.hdf5 or "
                            "initial.hdf5; for a multi-file snapshot any of its files or its "
                            "base name snapshot_NNN), bit for bit (on another --devices "
                            "count to round-off, docs/distributed.md); writes into its folder "
                            "unless --out")
    p_run.add_argument("--devices", default="1", metavar="N",
                       help="run on N devices (an int, or 'all': every device, of every "
                            "process with --coordinator) with "
                            "jax.sharding / shard_map (jaxsph.distributed); default 1. On CPU "
                            "set XLA_FLAGS=--xla_force_host_platform_device_count=N first")
    p_run.add_argument("--coordinator", metavar="HOST:PORT",
                       help="run across several processes (hosts): process 0's address and a "
                            "free port, the same on every process, with --num-processes and "
                            "--process-id (jax.distributed.initialize; on CPU its collectives "
                            "are gloo's), and --devices all; or 'auto': JAX's cluster "
                            "detection (Slurm, Open MPI). Every process runs the same command; "
                            "process 0 writes the files (docs/distributed.md)")
    p_run.add_argument("--num-processes", metavar="P",
                       help="the number of processes of a run across processes (--coordinator)")
    p_run.add_argument("--process-id", metavar="I",
                       help="this process's index, 0 ... P - 1 (--coordinator)")
    p_run.add_argument("--files-per-snapshot", default="1", metavar="N",
                       help="write each snapshot as N files snapshot_NNN.0.hdf5 ... plus "
                            "SWIFT's virtual file snapshot_NNN.hdf5 over them (the GADGET/"
                            "SWIFT multi-file convention, cut along the Morton curve), or "
                            "'per-device': one file per device (the rows each device owns); "
                            "default 1: one gathered file snapshot_NNN.hdf5")
    p_run.add_argument("--no-plot", action="store_true",
                       help="write no figures (snapshots, summary.json, errors.json only)")
    p_run.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                       help="progress bar on stderr (default: when stderr is a terminal)")
    p_run.add_argument("--compile-cache", action="store_true",
                       help="keep compiled steps in JAX's persistent compilation cache "
                            "($JAXSPH_CACHE_DIR, default ~/.cache/jaxsph/jax): the default")
    p_run.add_argument("--no-compile-cache", action="store_true",
                       help="do not use the persistent compilation cache")
    p_run.set_defaults(func=cmd_run)
    p_plot = sub.add_parser("plot", help="plot snapshot files (profile, radial, projection)")
    p_plot.add_argument("snapshot", nargs="+", help="snapshot file(s) written by `jaxsph run`")
    p_plot.add_argument("--kind", choices=("profile", "radial", "projection"),
                        help="1D: profile (against the exact solution when the scene has "
                             "one); 3D: radial (default) or projection (column density "
                             "along z of the last snapshot)")
    p_plot.add_argument("--out", metavar="PNG",
                        help="figure file (default: beside the last snapshot, "
                             "NAME_KIND.png)")
    p_plot.set_defaults(func=cmd_plot)
    from jaxsph.tune import main_tune, tune_parser

    p_tune = sub.add_parser("tune", help="fit the default scene's knobs (--params, default "
                                         "alpha,beta) jointly to the exact Riemann profiles "
                                         "of Problems 1-3")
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
    except (FloatingPointError, RuntimeError) as err:
        # NonFiniteError, TimeStepError, StepLimitError, overflow: the run stopped loudly;
        # every snapshot written before stays (nothing is written from a bad state).
        print(f"jaxsph: run stopped: {type(err).__name__}: {err}", file=sys.stderr)
        return 3


if __name__ == "__main__":
    sys.exit(main())
