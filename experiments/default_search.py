"""Search for a Riemann-scene default that reaches Sod L1(rho) <= 5e-3 at 400/unit (issue 8).

Each case is a dict of scene parameters (plus "problem", "res"); one JSON line per run
(volume- and particle-weighted L1 at the last output time, steps, wall time incl. compile).

    python experiments/default_search.py '[{"eta": 1.0, "switch": "cullen-dehnen"}, ...]'
    python experiments/default_search.py            # the cases of results/default_search.md

Results: experiments/results/default_search.{jsonl,md} (the md table is written by hand
from the jsonl; the runs were made with Evrard running on the other core).
"""
import json
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)
import numpy as np

from jaxsph import analysis, simulate
from jaxsph.scenes import build


def one(problem, res, **kn):
    s = build(problem, resolution=res, **kn)
    t0 = time.perf_counter()
    r = simulate.run(s.model, s.state, s.params, output_times=s.output_times[-1:], steps_per_chunk=64)
    st, f = r.outputs[-1]
    x = np.asarray(st.position[:, 0])
    l1 = analysis.l1_errors(st, f, s.exact(x, s.output_times[-1]), region=s.region)
    l1p = analysis.l1_errors(st, f, s.exact(x, s.output_times[-1]), region=s.region, weight="particle")
    row = dict(problem=problem, res=res, **kn, steps=r.steps, wall=time.perf_counter()-t0,
               rho=l1["density"], v=l1["velocity"], P=l1["pressure"], u=l1["internal_energy"], rho_p=l1p["density"])
    print(json.dumps(row), flush=True)
    return row

CASES = [dict(eta=1.0, switch="cullen-dehnen", **extra) for extra in (
    {}, {"alpha_min": 0.02}, {"alpha_min": 0.2}, {"alpha": 1.5, "beta": 3.0}, {"beta": 1.0},
    {"beta": 3.0}, {"decay": 0.05}, {"decay": 0.2}, {"alpha_u": 0.3}, {"kernel": "quintic"},
    {"cfl": 0.2}, {"cfl": 0.5})] + [dict(eta=e, switch="cullen-dehnen") for e in (0.9, 0.95, 1.05)]
cases = json.loads(sys.argv[1]) if len(sys.argv) > 1 else CASES
for c in cases:
    p = c.pop("problem", "sod")
    res = c.pop("res", 400)
    try:
        one(p, res, **c)
    except Exception as e:
        print(json.dumps(dict(problem=p, res=res, **c, error=repr(e)[:300])), flush=True)
