"""Restarts and output folders: everything `jaxsph run SCENE --restart SNAPSHOT` needs.

A snapshot written through `SnapshotWriter` carries in its `jaxsph/meta` attribute the
scene name, the resolved config, the parameter values, the step count, the output index
and the neighbour re-allocation count (`run_meta`). `resume(snapshot)` rebuilds the scene
from that config and returns the state, the remaining output times and the counters for
`simulate.run`; because `run` re-allocates its neighbour list from every output state
(deterministic in state and re-allocation count), the continued run repeats the straight
run bit for bit on the same machine and dtype. A snapshot may be a multi-file set
(`SnapshotWriter(files=k)`; `--files-per-snapshot per-device`: one file per device): it
counts as one output (`list_snapshots`) and `resume` takes any of its names; it holds the
whole state whatever the device count, so a run may continue on other devices (the sharded
physics equals the single-device one to round-off, docs/distributed.md).
`prepare_output_dir` refuses to write into a folder that holds another run unless asked to
overwrite, and removes stale temporary files (`.tmp-*`) that a killed write may have left;
readers ignore dot files.
"""

from __future__ import annotations

import dataclasses
import glob
import os
import re

import numpy as np

from jaxsph import io

FORMAT = 1
# snapshot_003.hdf5 (one file) or snapshot_003.2.hdf5 (file 2 of a multi-file set).
SNAPSHOT_PATTERN = re.compile(r"^snapshot_(\d+)(?:\.(\d+))?\.hdf5$")
# The files `jaxsph run` writes beside its snapshots (and `--overwrite` removes), plus
# `<scene>.png` of every scene.
RUN_FILES = ("errors.json", "initial.hdf5", "summary.json", "energies.csv", "energies.png",
             "profiles.png")


def run_files(folder) -> list[str]:
    """The files of a run in `folder`: snapshots and `RUN_FILES` / scene figures there."""
    from jaxsph.scenes import SCENES

    names = RUN_FILES + tuple(f"{name}.png" for name in SCENES)
    return snapshot_files(folder) + [os.path.join(folder, n) for n in names
                                     if os.path.exists(os.path.join(folder, n))]
# Parameters that do not change the physics, so a restart may change them.
RESTART_OVERRIDABLE = ("t_end",)
META_KEYS = ("scene", "config", "step", "output_index", "reallocations")


def snapshot_name(index: int) -> str:
    """File name of output `index`: snapshot_000.hdf5, ... (a multi-file snapshot's base
    name: its files are snapshot_000.0.hdf5, ...)."""
    return f"snapshot_{index:03d}.hdf5"


def snapshot_files(folder) -> list[str]:
    """Every snapshot file in `folder` (single files and each file of a set), by output
    index and file number (dot files are never listed)."""
    found = []
    for name in os.listdir(folder):
        match = SNAPSHOT_PATTERN.match(name)
        if match:
            part = -1 if match.group(2) is None else int(match.group(2))
            found.append((int(match.group(1)), part, os.path.join(folder, name)))
    return [path for *_, path in sorted(found)]


def list_snapshots(folder) -> list[str]:
    """One path per output in `folder`, by output index: the single file, or for a
    multi-file snapshot its first file (snapshot_003.0.hdf5; `io.read_snapshot` reads the
    whole set from it). Dot files are never listed."""
    first = {}
    for path in snapshot_files(folder):
        index = int(SNAPSHOT_PATTERN.match(os.path.basename(path)).group(1))
        first.setdefault(index, path)       # the single file sorts before a set's files
    return [first[index] for index in sorted(first)]


def stale_temporaries(folder) -> list[str]:
    """Temporary files (`.tmp-*`) left in `folder` by a write that was killed."""
    return sorted(glob.glob(os.path.join(glob.escape(os.fspath(folder)), ".tmp-*")))


def holds_run(folder) -> bool:
    return os.path.isdir(folder) and bool(run_files(folder))


def prepare_output_dir(out, overwrite: bool = False, *, resume_from=None) -> list[str]:
    """Make `out` ready for a run; returns the stale temporary files it removed.

    Args:
      out: output folder (created if missing).
      overwrite: replace a run already in `out`: its own files (`run_files`: snapshots,
        initial.hdf5, summary.json, errors.json, energies.csv, figures) are deleted first,
        so the folder never mixes two runs; any other file stays.
      resume_from: snapshot a restart continues from; a run in `out` is then accepted
        when the snapshot lies in `out` itself (the continuation rewrites the later
        snapshots of the same run, each atomically).
    Raises:
      ValueError if `out` holds a run and neither `overwrite` nor a matching
      `resume_from` allows writing there, or `out` is a file.
    """
    out = os.fspath(out)
    if os.path.exists(out) and not os.path.isdir(out):
        raise ValueError(f"output folder {out!r} is a file; choose another --out")
    continuing = (resume_from is not None and os.path.samefile(
        os.path.dirname(os.path.abspath(resume_from)), out)) if os.path.isdir(out) else False
    if holds_run(out) and not continuing:
        if not overwrite:
            raise ValueError(f"output folder {out!r} already holds a run; choose another --out "
                             "or pass --overwrite to replace it")
        for path in run_files(out):
            os.remove(path)
    os.makedirs(out, exist_ok=True)
    removed = stale_temporaries(out)
    for path in removed:
        os.remove(path)
    return removed


def _flatten(tree, prefix=()):
    if isinstance(tree, dict):
        out = {}
        for key, value in tree.items():
            out.update(_flatten(value, prefix + (key,)))
        return out
    return {"/".join(prefix): np.asarray(tree).tolist()}


def run_meta(setup, info: dict, params=None) -> dict:
    """The metadata a restart needs: scene, config, params, counters (JSON-serialisable).

    Args:
      setup: the Setup being run (name, config, params).
      info: `simulate.run`'s on_snapshot info: step, output_index, reallocations, time.
      params: the parameter pytree actually used (default setup.params).
    """
    return {"format": FORMAT, "scene": setup.name, "config": setup.config,
            "params": _flatten(setup.params if params is None else params),
            "step": int(info["step"]), "output_index": int(info["output_index"]),
            "reallocations": int(info["reallocations"]), "time": float(info["time"]),
            "output_times": [float(t) for t in setup.output_times]}


@dataclasses.dataclass
class SnapshotWriter:
    """`simulate.run(..., on_snapshot=SnapshotWriter(out, setup))`: writes
    `out/snapshot_<index>.hdf5` atomically, with `run_meta` in its `jaxsph` group; with
    files = k > 1 the set `out/snapshot_<index>.0.hdf5` ... `.{k-1}.hdf5`
    (`io.write_snapshot(files=k)`: one file per device of a k-device run). In a run across
    several processes only process 0 writes (`multihost.is_writer`)."""

    out: str
    setup: object
    params: dict | None = None
    written: list = dataclasses.field(default_factory=list)
    files: int = 1

    def __post_init__(self):
        # Before the run compiles: a bad count fails here, not at the first output.
        from jaxsph import snapshot_sets

        self.files = snapshot_sets.check_files(self.files, int(self.setup.state.n))

    def __call__(self, index, state, fields, info):
        from jaxsph import multihost

        if not multihost.is_writer():
            return      # a run across several processes: process 0 writes
        path = os.path.join(self.out, snapshot_name(index))
        write_run_snapshot(path, self.setup, state, fields,
                           run_meta(self.setup, info, self.params), files=self.files)
        self.written.append(path)


def write_run_snapshot(path, setup, state, fields, meta, *, files: int = 1):
    """`io.write_snapshot` with the run's box, kernel, units and adiabatic index (`files`
    files: see `io.write_snapshot`)."""
    gamma = setup.params.get("eos", {}).get("gamma") if isinstance(setup.params, dict) else None
    io.write_snapshot(path, state, fields, box=setup.model.box, meta=meta,
                      kernel=setup.model.kernel, units=getattr(setup, "units", None),
                      gamma=None if gamma is None else float(gamma), files=files)


def files_per_snapshot(value, devices) -> int:
    """The files per snapshot of `--files-per-snapshot VALUE` on `devices` devices (an int
    resolved from --devices): an int >= 1, or "per-device" (one file per device)."""
    if value == "per-device":
        return int(devices)
    try:
        files = int(value)
    except (TypeError, ValueError):
        files = 0
    if files < 1 or isinstance(value, bool):
        raise ValueError(f"--files-per-snapshot expects an int >= 1 or 'per-device', got "
                         f"{value!r}")
    return files


@dataclasses.dataclass
class Plan:
    """What `simulate.run` needs to start or continue a scene run.

    Attributes:
      setup: the built scene (model, params, output_times, exact, ...).
      state: the state to start from (the snapshot's for a restart).
      output_times: the output times still to reach.
      run_kwargs: start_step, start_output_index, start_reallocations for `run`.
      snapshot: the snapshot a restart continues from, or None.
    """

    setup: object
    state: object
    output_times: tuple
    run_kwargs: dict
    snapshot: str | None = None


def fresh(setup) -> Plan:
    """The Plan of a run from the scene's initial state."""
    return Plan(setup=setup, state=setup.state, output_times=tuple(setup.output_times),
                run_kwargs={"start_step": 0, "start_output_index": 0, "start_reallocations": 0})


def resume(snapshot, overrides: dict | None = None, *, scene: str | None = None) -> Plan:
    """The Plan that continues the run which wrote `snapshot`.

    Args:
      snapshot: a snapshot written by `jaxsph run` (SnapshotWriter): a single file, or any
        file, the virtual file or the base name of a multi-file snapshot.
      overrides: parameter changes; only `RESTART_OVERRIDABLE` ones (t_end) are allowed,
        the physics must stay the run's.
      scene: the scene named on the command line, checked against the snapshot's.
    Raises:
      ValueError naming what is missing or inconsistent (not a run snapshot, another
      scene, a physics parameter changed, the run already finished).
    """
    import jax

    from jaxsph.scenes import get_scene

    snapshot = os.fspath(snapshot)
    # Metadata only: no JAX array is made before the run's dtype (x64) is set.
    meta = io.read_info(snapshot)["meta"]
    missing = [k for k in META_KEYS if k not in meta]
    if missing:
        raise ValueError(f"snapshot {snapshot!r} was not written by `jaxsph run` (or by an "
                         f"older version): its jaxsph/meta lacks {', '.join(missing)}; "
                         "a restart needs scene, config, step, output_index and reallocations")
    if scene is not None and scene != meta["scene"]:
        raise ValueError(f"snapshot {snapshot!r} belongs to scene {meta['scene']!r}, "
                         f"not {scene!r}")
    the_scene = get_scene(meta["scene"])
    changed = dict(overrides or {})
    refused = [k for k in changed if k not in RESTART_OVERRIDABLE]
    if refused:
        raise ValueError(f"a restart continues the snapshot's physics; cannot change "
                         f"{', '.join(refused)} (only {', '.join(RESTART_OVERRIDABLE)} may be "
                         "set on restart)")
    # None marks a default computed by the scene (e.g. t_end = the SPEC's last time).
    stored_config = {k: v for k, v in meta["config"].items() if v is not None}
    config = the_scene.resolve({**stored_config, **changed})
    if config.get("dtype", "float64") == "float64":
        jax.config.update("jax_enable_x64", True)
    setup = the_scene.builder(config)
    state, _ = io.read_snapshot(snapshot, dtype=setup.state.position.dtype)
    if (state.n != setup.state.n or state.dim != setup.state.dim
            or state.counts != setup.state.counts):
        raise ValueError(f"snapshot {snapshot!r} holds {state.n} particles in {state.dim}D "
                         f"(type counts {state.counts}); scene {setup.name!r} with its config "
                         f"has {setup.state.n} in {setup.state.dim}D (type counts "
                         f"{setup.state.counts})")
    stored = meta.get("params")
    if stored is not None:
        setup.params = _restore_params(setup.params, stored, snapshot)
    t = float(state.time)
    remaining = tuple(tt for tt in setup.output_times if tt > t)
    if not remaining:
        raise ValueError(f"snapshot {snapshot!r} is at t = {t:.6g}, the run's last output "
                         "time: nothing left to run (set a later t_end)")
    return Plan(setup=setup, state=state, output_times=remaining,
                run_kwargs={"start_step": int(meta["step"]),
                            "start_output_index": int(meta["output_index"]) + 1,
                            "start_reallocations": int(meta["reallocations"])},
                snapshot=snapshot)


def _restore_params(params, stored: dict, snapshot):
    """The builder's params with the snapshot's values (same keys required, dtypes kept)."""
    import jax.numpy as jnp

    flat = _flatten(params)
    if set(flat) != set(stored):
        raise ValueError(f"snapshot {snapshot!r} holds parameters {sorted(stored)} but the "
                         f"scene builds {sorted(flat)}")

    def restore(tree, prefix=()):
        if isinstance(tree, dict):
            return {k: restore(v, prefix + (k,)) for k, v in tree.items()}
        return jnp.asarray(stored["/".join(prefix)], jnp.asarray(tree).dtype)

    return restore(params)
