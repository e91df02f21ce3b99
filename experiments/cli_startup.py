"""Process wall time of `jaxsph run sod` (the README's first command) on a first run (empty
compilation cache) and a second run (the cache the first one filled), pinned to one core.

Each run is a fresh process: `taskset -c CORE python -m jaxsph.cli run sod
--out TMP [--compile-cache]` (the README's command, figure included; `--no-plot` leaves
the figure out) with JAXSPH_CACHE_DIR pointing at a new folder, timed from outside; the run's
own summary.json gives the compilations, cache hits and compile seconds. Writes
experiments/results/cli_startup.{md,json}.

    python experiments/cli_startup.py [--core 1] [--repeats 1] [--scene sod] [--no-plot]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")


def one_run(scene, cache, out, core, no_cache=False, plot=True):
    env = dict(os.environ, JAXSPH_CACHE_DIR=cache)
    cmd = (["taskset", "-c", str(core)] if shutil.which("taskset") else []) + [
        sys.executable, "-m", "jaxsph.cli", "run", scene, "--no-progress",
        "--out", out] + ([] if plot else ["--no-plot"]) + (["--no-compile-cache"] if no_cache else ["--compile-cache"])
    load = os.getloadavg()[0]
    start = time.perf_counter()
    done = subprocess.run(cmd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - start
    if done.returncode != 0:
        raise RuntimeError(done.stderr)
    with open(os.path.join(out, "summary.json")) as f:
        summary = json.load(f)
    return {"process_wall_s": wall, "load_1min_before": load,
            **{k: summary[k] for k in ("wall_s", "cpu_s", "compiles", "compile_cache_hits",
                                       "compile_s", "steps", "n_particles")}}


def main(argv=None):
    parser = argparse.ArgumentParser()
    parser.add_argument("--core", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--scene", default="sod")
    parser.add_argument("--no-plot", action="store_true", help="leave the figure out")
    args = parser.parse_args(argv)
    rows = []
    for rep in range(args.repeats):
        tmp = tempfile.mkdtemp(prefix="cli_startup_")
        cache = os.path.join(tmp, "cache")
        for label, no_cache in (("first (empty cache)", False), ("second (warm cache)", False),
                                ("no cache (--no-compile-cache)", True)):
            out = os.path.join(tmp, label.split()[0])
            row = {"repeat": rep, "run": label, **one_run(args.scene, cache, out, args.core,
                                                          no_cache, not args.no_plot)}
            print(json.dumps(row), flush=True)
            rows.append(row)
        shutil.rmtree(tmp, ignore_errors=True)
    os.makedirs(RESULTS, exist_ok=True)
    meta = {"scene": args.scene, "core": args.core, "cpu_count": os.cpu_count(),
            "python": sys.version.split()[0], "command": f"taskset -c {args.core} python -m "
            f"jaxsph.cli run {args.scene} --no-progress --out DIR"
            + (" --no-plot" if args.no_plot else "")}
    name = "cli_startup_no_plot" if args.no_plot else "cli_startup"
    with open(os.path.join(RESULTS, f"{name}.json"), "w") as f:
        json.dump({"meta": meta, "rows": rows}, f, indent=2)
    lines = [f"# `jaxsph run {args.scene}`: first and second run (persistent compilation cache)",
             "", f"`python experiments/cli_startup.py` -- each run a fresh process, "
             f"`{meta['command']}`, JAXSPH_CACHE_DIR a new folder per repeat; the first run "
             "fills it, the second reads it (both with `--compile-cache`); the third runs without it (`--no-compile-cache`). Process wall time is "
             "measured from outside (interpreter start, imports, compilation, the run, "
             "snapshots); compilations, cache hits and compile seconds come from the run's "
             "summary.json (JAX monitoring events: tracing + lowering + XLA compile or cache "
             "load). Machine: a 2-core CPU shared with other work (1-minute load average "
             "before each run shown): times are noisy.", "",
             "| run | process wall (s) | in-run wall (s) | compilations | from cache | "
             "compile s | steps | load |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['run']} | {r['process_wall_s']:.1f} | {r['wall_s']:.1f} | "
                     f"{r['compiles']} | {r['compile_cache_hits']} | {r['compile_s']:.1f} | "
                     f"{r['steps']} | {r['load_1min_before']:.2f} |")
    notes = os.path.join(RESULTS, f"{name}_notes.md")
    if os.path.exists(notes):
        lines += ["", open(notes).read().strip()]
    with open(os.path.join(RESULTS, f"{name}.md"), "w") as f:
        f.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
