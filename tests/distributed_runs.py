"""Helper for tests/test_distributed.py: runs a scene on 1 device (simulate.run) and on N
(jaxsph.distributed.run) in a process started with N host devices, prints a JSON line.

    python tests/distributed_runs.py SCENE DEVICES... [--set key=value ...] [--owned C]
        [--halo H] [--headroom F] [--fields-only]

XLA_FLAGS=--xla_force_host_platform_device_count must be set before jax is imported, so
this always runs in its own process.
"""

import argparse
import json
import os
import sys


def main(argv=None):
    parser = argparse.ArgumentParser()
    parser.add_argument("scene")
    parser.add_argument("devices", type=int, nargs="+")
    parser.add_argument("--set", nargs="*", default=[])
    parser.add_argument("--owned", type=int)
    parser.add_argument("--halo", type=int)
    parser.add_argument("--headroom", type=float, default=1.25)
    parser.add_argument("--fields-only", action="store_true")
    parser.add_argument("--outputs", type=int, default=0, help="first k output times (0: all)")
    args = parser.parse_args(argv)
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                               f" --xla_force_host_platform_device_count={max(args.devices)}")
    import jax

    overrides = dict(item.split("=", 1) for item in args.set)
    if overrides.get("dtype", "float64") == "float64":
        jax.config.update("jax_enable_x64", True)
    import numpy as np

    from jaxsph import distributed, simulate
    from jaxsph.scenes import get_scene

    scene = get_scene(args.scene)
    config = scene.resolve(overrides)
    setup = scene.builder(config)
    times = setup.output_times[:args.outputs] if args.outputs else setup.output_times

    def energy(state):
        """Thermal + kinetic (+ potential for a scene with gravity, the direct sum)."""
        m = np.asarray(state.mass, np.float64)
        v = np.asarray(state.velocity, np.float64)
        total = float(np.sum(m * (np.asarray(state.internal_energy, np.float64)
                                  + 0.5 * np.sum(v * v, axis=1))))
        if "gravity" in setup.params:
            from jaxsph.physics.gravity import potential_energy
            total += float(potential_energy(state, setup.params))
        return total

    if args.fields_only:       # one rate evaluation: fields and dt_max, no time loop
        model, state, params = setup.model, setup.state, setup.params
        f1, dt1 = simulate.make_fields(model)(state, model.allocate(state), params)
        report = {"n": int(state.n), "runs": {}}
        for n_dev in args.devices:
            engine = distributed.Engine(model, n_dev)
            nb = engine.allocate(state)
            fd, dtd = engine.fields(state, nb, params)
            report["runs"][str(n_dev)] = {
                "density": float(np.max(np.abs(np.asarray(fd.density) - np.asarray(f1.density))
                                        / np.asarray(f1.density))),
                "smoothing_length": float(np.max(np.abs(
                    np.asarray(fd.smoothing_length) - np.asarray(f1.smoothing_length))
                    / np.asarray(f1.smoothing_length))),
                "pressure": float(np.max(np.abs(np.asarray(fd.pressure) - np.asarray(f1.pressure))
                                         / np.asarray(f1.pressure))),
                "dt_max": abs(float(dtd) - float(dt1)) / float(dt1),
                "owned": nb.owned, "halo": nb.halo}
        print("RESULT " + json.dumps(report))
        return
    ref = simulate.run(setup.model, setup.state, setup.params, output_times=times)
    report = {"n": int(setup.state.n), "steps_1": ref.steps, "runs": {}}
    capacity = None
    if args.owned or args.halo:
        capacity = {"owned": args.owned or 1, "halo": args.halo or 1}
    for n_dev in args.devices:
        res = distributed.run(setup.model, setup.state, setup.params, output_times=times,
                              devices=n_dev, config=config, initial_capacity=capacity,
                              headroom=args.headroom)
        first_state, first_fields = res.outputs[0]
        state0, fields0 = ref.outputs[0]
        diff = {}
        for name in ("position", "velocity", "internal_energy", "smoothing_length"):
            a, b = np.asarray(getattr(state0, name)), np.asarray(getattr(first_state, name))
            diff[name] = float(np.max(np.abs(a - b)) / np.max(np.abs(a)))
        a, b = np.asarray(fields0.density), np.asarray(first_fields.density)
        diff["density"] = float(np.max(np.abs(a - b) / a))
        e_ref, e_dist = energy(ref.outputs[-1][0]), energy(res.outputs[-1][0])
        report["runs"][str(n_dev)] = {
            "steps": res.steps, "reallocations": res.reallocations,
            "first_output_relative_difference": diff,
            "last_energy_relative_difference": abs(e_dist - e_ref) / abs(e_ref),
            "chunks": res.shards.chunks,
            "owned": res.shards.owned, "halo": res.shards.halo,
            "owned_particles": res.shards.owned_particles,
            "local_pairs": res.shards.local_pairs}
    print("RESULT " + json.dumps(report))


if __name__ == "__main__":
    sys.exit(main())
