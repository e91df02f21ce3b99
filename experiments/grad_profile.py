"""Where the gradient's time goes: the XLA thunks of the forward and of value_and_grad of the
default Sod loss (`grad_cost.py`'s set-up, one checkpoint per step), traced once each with
the JAX profiler and summed by HLO opcode (control-flow thunks left out: their bodies are
counted). Thunk counts and mean microseconds per thunk show whether the program is bound by
the work in its ops or by their number.

  taskset -c 1 python experiments/grad_profile.py [--steps 260] [--resolution 100]
Writes experiments/results/grad_profile.{json,md}.
"""

from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import re
import shutil
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent


def profile(fn, args) -> dict:
    import jax

    compiled = jax.jit(fn).lower(*args).compile()
    kind = {m.group(1): m.group(2) for m in re.finditer(
        r"^\s*(?:ROOT )?%?([\w.\-]+) = \S+ ([\w\-]+)\(", compiled.as_text(), re.M)}
    jax.block_until_ready(compiled(*args))
    folder = tempfile.mkdtemp()
    jax.profiler.start_trace(folder, create_perfetto_trace=True)
    jax.block_until_ready(compiled(*args))
    jax.profiler.stop_trace()
    trace = json.load(gzip.open(glob.glob(f"{folder}/**/*perfetto_trace.json.gz",
                                          recursive=True)[0]))
    shutil.rmtree(folder, ignore_errors=True)
    events = trace["traceEvents"] if isinstance(trace, dict) else trace
    us, count = collections.Counter(), collections.Counter()
    for e in events:
        name = e.get("name", "")
        if e.get("ph") != "X" or name not in kind or re.match(
                r"(while|cond|conditional|call)[.\d]*$", name):
            continue
        us[kind[name]] += e.get("dur", 0)
        count[kind[name]] += 1
    fusions = compiled.as_text().count(" fusion(")
    return {"thunk_us": sum(us.values()), "thunks": sum(count.values()),
            "fusions_in_program": fusions,
            "by_opcode": {k: {"us": v, "thunks": count[k]} for k, v in us.most_common()}}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=260)
    ap.add_argument("--resolution", type=int, default=100)
    args = ap.parse_args()
    sys.path.insert(0, str(HERE))
    import jax

    jax.config.update("jax_enable_x64", True)
    from grad_cost import LAYOUTS, _setup

    from jaxsph.differentiable import profile_loss

    setup, nbrs, _ = _setup(args.resolution)
    loss = profile_loss(setup, n_steps=args.steps, nbrs=nbrs, **LAYOUTS["steps"])
    rows = {"forward": profile(loss, (setup.params,)),
            "value_and_grad": profile(jax.value_and_grad(loss, has_aux=True), (setup.params,))}
    out = {"steps": args.steps, "resolution": args.resolution, "n": int(setup.state.n), **rows}
    (HERE / "results" / "grad_profile.json").write_text(json.dumps(out, indent=1))
    f, g = rows["forward"], rows["value_and_grad"]
    lines = ["# Where the gradient's time goes (experiments/grad_profile.py)", "",
             f"Default Sod loss, resolution {args.resolution} ({out['n']} particles), "
             f"{args.steps} steps, one checkpoint per step; one traced execution each, "
             "thunk durations summed by HLO opcode.", "",
             "| program | fusions in program | thunks executed | thunk ms | us per thunk |",
             "|---|---|---|---|---|"]
    for name, r in rows.items():
        lines.append(f"| {name} | {r['fusions_in_program']} | {r['thunks']} | "
                     f"{r['thunk_us'] / 1e3:.1f} | {r['thunk_us'] / r['thunks']:.2f} |")
    lines += ["", f"Ratios value_and_grad / forward: thunks {g['thunks'] / f['thunks']:.2f}, "
              f"thunk time {g['thunk_us'] / f['thunk_us']:.2f}.", "",
              "| opcode | forward ms (thunks) | value_and_grad ms (thunks) |", "|---|---|---|"]
    for k in list(g["by_opcode"])[:8]:
        fk = f["by_opcode"].get(k, {"us": 0, "thunks": 0})
        gk = g["by_opcode"][k]
        lines.append(f"| {k} | {fk['us'] / 1e3:.1f} ({fk['thunks']}) | "
                     f"{gk['us'] / 1e3:.1f} ({gk['thunks']}) |")
    (HERE / "results" / "grad_profile.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
