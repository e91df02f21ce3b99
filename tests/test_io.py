"""Snapshots: GADGET/SWIFT layout, round trip, atomic writes, clear errors on bad files."""

import os

import h5py
import numpy as np
import pytest

from jaxsph import io
from jaxsph.scenes import build
from jaxsph.simulate import make_fields


@pytest.fixture(scope="module")
def snapshot(tmp_path_factory):
    setup = build("sod", resolution=64, smoothing="fixed")
    nbrs = setup.model.allocate(setup.state)
    fields, _ = make_fields(setup.model)(setup.state, nbrs, setup.params)
    path = tmp_path_factory.mktemp("snap") / "snapshot_000.hdf5"
    io.write_snapshot(path, setup.state, fields, box=setup.model.box, meta={"scene": "sod"})
    return path, setup, fields


def test_layout_matches_gadget_swift(snapshot):
    path, setup, _ = snapshot
    n = setup.state.n
    with h5py.File(path, "r") as f:
        header = f["Header"].attrs
        for key in ("Time", "BoxSize", "Dimension", "NumPart_ThisFile", "NumPart_Total",
                    "MassTable", "NumFilesPerSnapshot", "Redshift"):
            assert key in header
        assert list(header["NumPart_ThisFile"]) == [n, 0, 0, 0, 0, 0]
        assert header["Dimension"] == 1 and header["Redshift"] == 0
        np.testing.assert_array_equal(header["BoxSize"], [2.0, 0.0, 0.0])
        part = f["PartType0"]
        assert part["Coordinates"].shape == (n, 3) and part["Velocities"].shape == (n, 3)
        np.testing.assert_array_equal(part["Coordinates"][:, 1:], 0.0)
        for name in ("Masses", "InternalEnergy", "Density", "Pressure", "SmoothingLength",
                     "ParticleIDs"):
            assert part[name].shape == (n,)


def test_round_trip(snapshot):
    path, setup, fields = snapshot
    state, info = io.read_snapshot(path)
    for name in ("position", "velocity", "mass", "internal_energy", "smoothing_length"):
        np.testing.assert_array_equal(getattr(state, name), getattr(setup.state, name))
    np.testing.assert_array_equal(info["density"], fields.density)
    assert info["meta"] == {"scene": "sod"} and info["periodic"]
    np.testing.assert_array_equal(info["box_lower"], [-1.0])


def test_no_temporary_files_left(snapshot):
    path, *_ = snapshot
    assert [n for n in os.listdir(path.parent) if n.startswith(".tmp-")] == []


def test_failed_write_keeps_previous_file(snapshot, tmp_path):
    path, setup, fields = snapshot
    target = tmp_path / "snap.hdf5"
    io.write_snapshot(target, setup.state, fields, box=setup.model.box)
    before = target.read_bytes()
    with pytest.raises(TypeError):
        io.write_snapshot(target, setup.state, fields, box=setup.model.box, meta={"x": object()})
    assert target.read_bytes() == before
    assert [n for n in os.listdir(tmp_path) if n.startswith(".tmp-")] == []


def test_bad_files_give_clear_errors(tmp_path, snapshot):
    truncated = tmp_path / "truncated.hdf5"
    truncated.write_bytes(snapshot[0].read_bytes()[:500])
    with pytest.raises(ValueError, match="cannot open snapshot .* truncated"):
        io.read_snapshot(truncated)
    other = tmp_path / "other.hdf5"
    with h5py.File(other, "w") as f:
        f.create_group("Header").attrs["Time"] = 0.0
        f.create_group("PartType0")["Coordinates"] = np.zeros((3, 3))
    with pytest.raises(ValueError, match="lacks PartType0/Velocities, PartType0/Masses"):
        io.read_snapshot(other)
    with h5py.File(tmp_path / "nohead.hdf5", "w") as f:
        f.create_group("PartType0")
    with pytest.raises(ValueError, match="has no group 'Header'"):
        io.read_snapshot(tmp_path / "nohead.hdf5")


def test_inconsistent_or_corrupt_files_name_the_dataset(tmp_path, snapshot):
    path, setup, fields = snapshot
    bad = tmp_path / "short.hdf5"
    bad.write_bytes(path.read_bytes())
    with h5py.File(bad, "a") as f:
        del f["PartType0/Masses"]
        f["PartType0/Masses"] = np.ones(3)
    with pytest.raises(ValueError, match=r"PartType0/Masses has shape \(3,\), expected \[{n}\] "
                                         r"\(N = {n} particles".format(n=setup.state.n)):
        io.read_snapshot(bad)
    meta = tmp_path / "meta.hdf5"
    meta.write_bytes(path.read_bytes())
    with h5py.File(meta, "a") as f:
        f["jaxsph"].attrs["meta"] = "{not json"
    with pytest.raises(ValueError, match="jaxsph/meta is not valid JSON"):
        io.read_snapshot(meta)
    # Cut inside the data (the superblock and headers survive): the read names the dataset
    # or says the file cannot be opened -- never a bare h5py OSError.
    for cut in (0.5, 0.8, 0.95):
        data = path.read_bytes()
        part = tmp_path / f"cut{cut}.hdf5"
        part.write_bytes(data[: int(cut * len(data))])
        with pytest.raises(ValueError, match="truncated"):
            io.read_snapshot(part)
