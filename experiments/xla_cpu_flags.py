"""Compile time, stepping time and results with jaxsph's XLA:CPU options on and off.

Each run is `jaxsph run SCENE --no-compile-cache` in a fresh process on one pinned core
(experiments/recompiles.run_cli), once with the options jaxsph sets at import
(jaxsph.xla_options) and once with JAXSPH_XLA_FLAGS=off (XLA's defaults). Stepping is the
wall time less the compile time the run reports. The last snapshots of the two runs are
compared: the largest relative density difference.

    python experiments/xla_cpu_flags.py --core 1 --setting on   # and --setting off
    python experiments/xla_cpu_flags.py --render                # results/xla_cpu_flags.md
"""

import argparse
import json
import pathlib

import h5py
import numpy as np
from recompiles import run_cli

RUNS = {
    "sod (main job)": ["sod"],
    "rarefaction": ["rarefaction"],
    "sedov-2d-n32": ["sedov", "dim=2"],
    "sedov-3d-n12": ["sedov", "n=12"],
    "blob-2d-n16": ["blob", "dim=2", "n=16"],
    "evrard-n1000-tree-t1": ["evrard", "n=1000", "gravity=tree", "t_end=1.0"],
}
SETTINGS = {"on": {}, "off": {"JAXSPH_XLA_FLAGS": "off"}}
HERE = pathlib.Path(__file__).parent
RESULTS = HERE / "results"
JSON = RESULTS / "xla_cpu_flags.json"
SNAPSHOTS = HERE / "out" / "xla_cpu_flags"   # kept for the comparison, not committed


def folder(name, setting):
    return SNAPSHOTS / setting / name.split()[0]


def last_density(name, setting):
    last = sorted(folder(name, setting).glob("snapshot_*.hdf5"))[-1]
    with h5py.File(last) as f:
        return np.asarray(f["PartType0/Densities"])


def render():
    data = json.loads(JSON.read_text())
    lines = ["# XLA:CPU options: compile and stepping time",
             "",
             "`python experiments/xla_cpu_flags.py` (one fresh process per run, one pinned "
             "core, `--no-compile-cache`, float64). `on`: the options jaxsph sets at import "
             "(`--xla_cpu_use_fusion_emitters=false`); `off`: `JAXSPH_XLA_FLAGS=off`, XLA's "
             "defaults. Stepping = wall - compile. Ratios are off / on. `max drho/rho`: the "
             "largest relative density difference between the two runs' last snapshots.",
             "",
             "| run | steps | compile s off / on | stepping s off / on | wall s off / on | "
             "wall ratio | compile ratio | max drho/rho |",
             "|---|---|---|---|---|---|---|---|"]
    for name in RUNS:
        on, off = data.get("on", {}).get(name), data.get("off", {}).get(name)
        if on is None or off is None:
            continue
        step_on, step_off = on["wall_s"] - on["compile_s"], off["wall_s"] - off["compile_s"]
        difference = (f"{on['max_density_difference']:.1e}" if "max_density_difference" in on
                      else "n/a")
        lines.append(
            f"| {name} | {on['steps']} / {off['steps']} | {off['compile_s']:.1f} / "
            f"{on['compile_s']:.1f} | {step_off:.1f} / {step_on:.1f} | {off['wall_s']:.1f} / "
            f"{on['wall_s']:.1f} | {off['wall_s'] / on['wall_s']:.2f} | "
            f"{off['compile_s'] / on['compile_s']:.2f} | {difference} |")
    notes = RESULTS / "xla_cpu_flags_notes.md"
    if notes.exists():
        lines += ["", notes.read_text().strip()]
    (RESULTS / "xla_cpu_flags.md").write_text("\n".join(lines) + "\n")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--core", type=int, default=0)
    ap.add_argument("--setting", choices=list(SETTINGS), default="on")
    ap.add_argument("--only", nargs="*", default=None, help="names from RUNS")
    ap.add_argument("--compare", action="store_true",
                    help="add the snapshot comparison to the json (both settings run)")
    ap.add_argument("--render", action="store_true")
    args = ap.parse_args()
    if args.compare:
        data = json.loads(JSON.read_text())
        for name in RUNS:
            a, b = last_density(name, "on"), last_density(name, "off")
            data["on"][name]["max_density_difference"] = float(np.max(np.abs(a - b) / b))
        JSON.write_text(json.dumps(data, indent=1) + "\n")
    if args.render or args.compare:
        render()
        return
    for name in args.only or RUNS:
        scene, *sets = RUNS[name]
        out = folder(name, args.setting)
        out.mkdir(parents=True, exist_ok=True)
        summary = run_cli(scene, sets, args.core, env=SETTINGS[args.setting], out=out)
        result = {k: summary[k] for k in ("steps", "wall_s", "compiles", "compile_s")}
        print(name, args.setting, result, flush=True)
        data = json.loads(JSON.read_text()) if JSON.exists() else {}   # two may run at once
        data.setdefault(args.setting, {})[name] = result
        JSON.write_text(json.dumps(data, indent=1) + "\n")
    render()


if __name__ == "__main__":
    main()
