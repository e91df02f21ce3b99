"""HDF5 snapshots in the GADGET/SWIFT layout, written atomically, and read back as states.

Layout: group `Header` (attributes Time, BoxSize [3], Dimension, NumPart_ThisFile [6],
NumPart_Total [6], NumPart_Total_HighWord [6], MassTable [6], NumFilesPerSnapshot,
Redshift, Flag_Entropy_ICs) and group `PartType0` (Coordinates [N, 3] with unused axes
zero, Velocities [N, 3], Masses, InternalEnergy, Density, Pressure, SmoothingLength,
ParticleIDs). Coordinates are stored as the code holds them (a shock tube lives on
[-1, 1)); the box's lower corner is the attribute `BoxLower` of group `jaxsph`, which
also keeps the scene name, its parameters and the step count (JSON attributes).
A file is written under a dot-prefixed temporary name (`.tmp-*`) in the same folder,
flushed, then renamed (os.replace, atomic), so a reader never sees a half-written snapshot
under the final name, even when the process is killed (tests/test_restart.py SIGKILLs a
writer); `restart.prepare_output_dir` removes stale temporaries. Reading names what is
missing, mis-shaped or unreadable (truncated) instead of raising h5py's errors.
"""

from __future__ import annotations

import json
import os
import tempfile

import h5py
import jax.numpy as jnp
import numpy as np

from jaxsph.state import State

REQUIRED = ("Coordinates", "Velocities", "Masses", "InternalEnergy", "SmoothingLength")


def _pad3(a):
    a = np.asarray(a)
    out = np.zeros((a.shape[0], 3), a.dtype)
    out[:, : a.shape[1]] = a
    return out


def write_snapshot(path, state: State, fields=None, *, box=None, meta: dict | None = None):
    """Write `state` (and derived `fields`) to `path` atomically.

    Args:
      path: destination file name (.hdf5 / .h5).
      state: State with position [n, dim].
      fields: Fields for Density and Pressure (omitted when None).
      box: jaxsph.space.Box or None.
      meta: JSON-serialisable dict stored in group `jaxsph` (scene, config, step, ...).
    """
    path = os.fspath(path)
    n, dim = state.position.shape
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".hdf5", dir=folder)
    os.close(fd)
    try:
        with h5py.File(tmp, "w") as f:
            header = f.create_group("Header")
            box_size = np.zeros(3)
            box_lower = np.zeros(3)
            if box is not None:
                box_size[:dim] = box.length
                box_lower[:dim] = box.lower
            counts = np.array([n, 0, 0, 0, 0, 0], dtype=np.uint64)
            header.attrs.update({
                "Time": float(state.time), "BoxSize": box_size, "Dimension": np.int32(dim),
                "NumPart_ThisFile": counts, "NumPart_Total": counts,
                "NumPart_Total_HighWord": np.zeros(6, np.uint64),
                "MassTable": np.zeros(6), "NumFilesPerSnapshot": np.int32(1),
                "Redshift": 0.0, "Flag_Entropy_ICs": np.int32(0)})
            part = f.create_group("PartType0")
            part["Coordinates"] = _pad3(state.position)
            part["Velocities"] = _pad3(state.velocity)
            part["Masses"] = np.asarray(state.mass)
            part["InternalEnergy"] = np.asarray(state.internal_energy)
            part["SmoothingLength"] = np.asarray(state.smoothing_length)
            part["ParticleIDs"] = np.arange(n, dtype=np.uint64)
            if fields is not None:
                part["Density"] = np.asarray(fields.density)
                part["Pressure"] = np.asarray(fields.pressure)
            for key, value in state.extra.items():
                part[f"Extra_{key}"] = np.asarray(value)
            ours = f.create_group("jaxsph")
            ours.attrs["BoxLower"] = box_lower
            ours.attrs["Periodic"] = bool(box.periodic) if box is not None else False
            ours.attrs["meta"] = json.dumps(meta or {})
            f.flush()
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def read_snapshot(path, *, dtype=None):
    """Read a snapshot back: (State, info dict with 'meta', 'box_size', 'box_lower', ...).

    Raises ValueError naming what is missing when the file is not a readable snapshot
    (truncated, another code's file without a field we need, missing groups).
    """
    path = os.fspath(path)
    try:
        f = h5py.File(path, "r")
    except OSError as err:
        raise ValueError(f"cannot open snapshot {path!r} as HDF5 ({err}); the file may be "
                         "truncated or not a snapshot") from None
    with f:
        for group in ("Header", "PartType0"):
            if group not in f:
                raise ValueError(f"snapshot {path!r} has no group {group!r}; "
                                 "expected a GADGET/SWIFT-layout file")
        part, header = f["PartType0"], f["Header"]
        missing = [name for name in REQUIRED if name not in part]
        if missing:
            raise ValueError(f"snapshot {path!r} lacks PartType0/{', PartType0/'.join(missing)}")
        if "Time" not in header.attrs:
            raise ValueError(f"snapshot {path!r} lacks the Header attribute 'Time'")
        dim = int(header.attrs.get("Dimension", 3))
        if dim not in (1, 2, 3):
            raise ValueError(f"snapshot {path!r} has Header/Dimension = {dim}; "
                             "expected 1, 2 or 3")

        def read(name):
            try:
                return part[name][()]
            except (OSError, KeyError, RuntimeError) as err:
                raise ValueError(f"snapshot {path!r}: cannot read PartType0/{name} ({err}); "
                                 "the file is truncated or corrupt") from None

        data = {name: read(name) for name in REQUIRED}
        coords = data["Coordinates"]
        if coords.ndim != 2 or coords.shape[1] < dim:
            raise ValueError(f"snapshot {path!r}: PartType0/Coordinates has shape {coords.shape}, "
                             f"expected [N, 3] (at least [N, {dim}])")
        n = coords.shape[0]
        for name, value in data.items():
            vector = name in ("Coordinates", "Velocities")
            ok = (value.ndim == 2 and value.shape[0] == n and value.shape[1] >= dim) if vector \
                else value.shape == (n,)
            if not ok:
                want = f"[{n}, 3]" if vector else f"[{n}]"
                raise ValueError(f"snapshot {path!r}: PartType0/{name} has shape {value.shape}, "
                                 f"expected {want} (N = {n} particles from Coordinates)")
        extra = {k[len("Extra_"):]: read(k) for k in part if k.startswith("Extra_")}
        ours = f["jaxsph"] if "jaxsph" in f else None
        try:
            meta = json.loads(ours.attrs["meta"]) if ours is not None and "meta" in ours.attrs \
                else {}
        except ValueError:
            raise ValueError(f"snapshot {path!r}: attribute jaxsph/meta is not valid "
                             "JSON") from None
        info = {
            "meta": meta,
            "box_size": np.asarray(header.attrs.get("BoxSize", np.zeros(3)))[:dim],
            "box_lower": (np.asarray(ours.attrs["BoxLower"])[:dim] if ours is not None
                          else np.zeros(dim)),
            "periodic": bool(ours.attrs["Periodic"]) if ours is not None else False,
            "density": read("Density") if "Density" in part else None,
            "pressure": read("Pressure") if "Pressure" in part else None,
        }
        dtype = dtype or data["Coordinates"].dtype
        state = State(
            position=jnp.asarray(data["Coordinates"][:, :dim], dtype),
            velocity=jnp.asarray(data["Velocities"][:, :dim], dtype),
            mass=jnp.asarray(data["Masses"], dtype),
            internal_energy=jnp.asarray(data["InternalEnergy"], dtype),
            smoothing_length=jnp.asarray(data["SmoothingLength"], dtype),
            time=jnp.asarray(header.attrs["Time"], dtype),
            extra={k: jnp.asarray(v, dtype) for k, v in extra.items()})
    return state, info
