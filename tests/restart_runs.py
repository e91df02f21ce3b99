"""Helper for tests/test_snapshot_sets.py: a run on 4 host devices writing one file per
device, restarted from its first output on 1 and on 2 devices, against the uninterrupted
4-device and 1-device runs; prints a JSON line.

    python tests/restart_runs.py OUT [--set key=value ...]

XLA_FLAGS=--xla_force_host_platform_device_count must be set before jax is imported, so
this always runs in its own process (as tests/distributed_runs.py).
"""

import argparse
import json
import os
import sys

FIELDS = ("position", "velocity", "mass", "internal_energy", "smoothing_length", "time")


def main(argv=None):
    parser = argparse.ArgumentParser()
    parser.add_argument("out")
    parser.add_argument("--set", nargs="*", default=[])
    args = parser.parse_args(argv)
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                               + " --xla_force_host_platform_device_count=4")
    import h5py
    import numpy as np

    from jaxsph import cli, distributed, io, restart

    # A compilation cache of this process's own (the restarts reuse the fresh runs' steps).
    os.environ["JAXSPH_CACHE_DIR"] = os.path.join(args.out, "cache")
    sets = [x for item in args.set for x in ("--set", item)]

    def run(name, *extra):
        code = cli.main(["run", "sod", "--no-plot", "--out", os.path.join(args.out, name),
                         *extra])
        if code != 0:
            raise SystemExit(f"jaxsph run {name} exited with {code}")

    four = os.path.join(args.out, "four")
    run("four", *sets, "--devices", "4", "--files-per-snapshot", "per-device")
    run("one", *sets)
    # The restarts name the set differently: its base name, and one file of it.
    run("on1", "--restart", os.path.join(four, "snapshot_000"))
    run("on2", "--restart", os.path.join(four, "snapshot_000.2.hdf5"), "--devices", "2",
        "--files-per-snapshot", "per-device")

    last = restart.snapshot_name(2)
    finals = {name: io.read_snapshot(os.path.join(args.out, name, last))
              for name in ("four", "one", "on1", "on2")}

    def differences(a, b):
        out = {}
        for field in FIELDS:
            x, y = np.asarray(getattr(a, field)), np.asarray(getattr(b, field))
            scale = float(np.max(np.abs(x))) or 1.0
            out[field] = float(np.max(np.abs(x - y)) / scale)
        return out

    # Do the per-device files hold what each device owns at the decomposition of the
    # output state (the first chunk after it)?
    state, _ = io.read_snapshot(os.path.join(four, "snapshot_000"))
    setup_model = restart.resume(os.path.join(four, "snapshot_000")).setup.model
    owned = -(-state.n // 4)
    ids, _ = distributed._decompose(setup_model, 4, owned, state)
    ids = np.asarray(ids).reshape(4, owned)
    per_device = []
    for d in range(4):
        with h5py.File(os.path.join(four, f"snapshot_000.{d}.hdf5"), "r") as f:
            in_file = np.sort(f["PartType0/ParticleIDs"][()].astype(np.int64))
        per_device.append(bool(np.array_equal(in_file, np.sort(ids[d][ids[d] >= 0]))))
    summaries = {}
    for name in ("four", "one", "on1", "on2"):
        with open(os.path.join(args.out, name, "summary.json")) as f:
            summaries[name] = json.load(f)
    report = {
        "files": {name: sorted(os.listdir(os.path.join(args.out, name)))
                  for name in ("four", "on1", "on2")},
        "steps": {name: s["steps"] for name, s in summaries.items()},
        "devices": {name: (s.get("devices") or {}).get("devices", 1)
                    for name, s in summaries.items()},
        "per_device_files_hold_owned_rows": per_device,
        "vs_four": {name: differences(finals["four"][0], finals[name][0])
                    for name in ("one", "on1", "on2")},
        "vs_one": {name: differences(finals["one"][0], finals[name][0])
                   for name in ("four", "on1", "on2")},
        "first_output_four_vs_one": differences(
            io.read_snapshot(os.path.join(four, "snapshot_000"))[0],
            io.read_snapshot(os.path.join(args.out, "one", restart.snapshot_name(0)))[0]),
    }
    print("RESULT " + json.dumps(report))


if __name__ == "__main__":
    sys.exit(main())
