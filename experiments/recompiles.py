"""Compilations and re-allocations of runs whose lists re-allocate, old code against new.

Each run is `jaxsph run SCENE --set ... --no-compile-cache` in a fresh process on one pinned
core; its summary.json gives steps, wall, compiles, compile time and re-allocations. With
`--code DIR` the runs use the jaxsph package in DIR (a git worktree of an earlier commit),
so one script measures both sides of a change.

    python experiments/recompiles.py --core 1 --label new
    git worktree add /tmp/old <commit>; python experiments/recompiles.py --core 1 \
        --label old --code /tmp/old
    python experiments/recompiles.py --render      # results/recompiles.md from the json
"""

import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile

RUNS = {
    "blob-2d-n16": ["blob", "dim=2", "n=16"],
    "sedov-2d-n32": ["sedov", "dim=2"],
    "sedov-3d-n12": ["sedov", "n=12"],
    "evrard-n1000-tree-t1": ["evrard", "n=1000", "gravity=tree", "t_end=1.0"],
    "rarefaction-400": ["rarefaction"],
    "strong-shock-400": ["strong-shock"],
}
RESULTS = pathlib.Path(__file__).parent / "results"
JSON = RESULTS / "recompiles.json"
KEYS = ("steps", "wall_s", "compiles", "compile_s", "reallocations", "peak_rss_bytes")


def run_cli(scene, sets, core, code=None, env=None, out=None):
    """summary.json of `jaxsph run SCENE --set ...` in a fresh process on core `core`
    (`code`: folder holding the jaxsph package; `env`: variables added to the environment;
    `out`: folder kept for the snapshots, else a temporary one)."""
    environ = dict(os.environ, **(env or {}))
    # `python -m` puts its working folder first on sys.path: run from the code's folder
    code = pathlib.Path(code or pathlib.Path(__file__).parent.parent).resolve()
    environ["PYTHONPATH"] = str(code)
    with tempfile.TemporaryDirectory() as scratch:
        folder = out or scratch
        cmd = ["taskset", "-c", str(core), sys.executable, "-m", "jaxsph.cli", "run", scene,
               "--out", str(folder), "--no-compile-cache", "--no-plot", "--no-progress"]
        for s in sets:
            cmd += ["--set", s]
        subprocess.run(cmd, env=environ, cwd=code, check=True, stdout=subprocess.DEVNULL)
        return json.loads((pathlib.Path(folder) / "summary.json").read_text())


def run_one(name, core, code):
    scene, *sets = RUNS[name]
    summary = run_cli(scene, sets, core, code)
    return {k: summary[k] for k in KEYS}


def render():
    data = json.loads(JSON.read_text())
    labels = list(data)
    lines = ["# Recompilations of runs whose neighbour lists re-allocate",
             "",
             "`python experiments/recompiles.py` (one fresh process per run, one pinned core, "
             "`--no-compile-cache`, float64). Wall includes compilation; `stepping` is wall "
             "minus compile time.",
             "",
             "| run | code | steps | compiles | compile s | stepping s | wall s | "
             "re-allocations | peak RSS GB |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name in RUNS:
        for label in labels:
            r = data[label].get(name)
            if r is None:
                continue
            lines.append(f"| {name} | {label} | {r['steps']} | {r['compiles']} | "
                         f"{r['compile_s']:.1f} | {r['wall_s'] - r['compile_s']:.1f} | "
                         f"{r['wall_s']:.1f} | {r['reallocations']} | "
                         f"{r['peak_rss_bytes'] / 1e9:.2f} |")
    notes = RESULTS / "recompiles_notes.md"
    if notes.exists():
        lines += ["", notes.read_text().strip()]
    (RESULTS / "recompiles.md").write_text("\n".join(lines) + "\n")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--core", type=int, default=0)
    ap.add_argument("--label", default="new")
    ap.add_argument("--code", default=None, help="folder holding the jaxsph package to run")
    ap.add_argument("--only", nargs="*", default=None, help="names from RUNS")
    ap.add_argument("--render", action="store_true")
    args = ap.parse_args()
    if args.render:
        render()
        return
    for name in args.only or RUNS:
        result = run_one(name, args.core, args.code)
        print(name, args.label, result, flush=True)
        # re-read before writing: two labels may run at once, one per core
        data = json.loads(JSON.read_text()) if JSON.exists() else {}
        data.setdefault(args.label, {})[name] = result
        JSON.write_text(json.dumps(data, indent=1) + "\n")
    render()


if __name__ == "__main__":
    main()
