"""Multi-file snapshots (GADGET/SWIFT convention, jaxsph/snapshot_sets.py): a set of k files
reads back bit for bit the single file's arrays (every field, every particle type) from any
of its names; its files hold the Morton segments the devices own; writes are atomic and
replace the other form; a bad set is refused naming the file. The slow test restarts a
4-device run's per-device files on 1 and 2 devices (subprocess, 4 host devices)."""

import json
import os
import shutil
import subprocess
import sys
from types import SimpleNamespace

import h5py
import numpy as np
import pytest

from jaxsph import io, snapshot_sets
from jaxsph.space import Box
from jaxsph.state import BIRTH_TIME, INITIAL_MASS, make_state, particles

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
FIELDS = ("position", "velocity", "mass", "internal_energy", "smoothing_length", "time")


def _gas(n, dim, rng, dtype=np.float64):
    return make_state(rng.uniform(-1, 1, (n, dim)), rng.normal(size=(n, dim)),
                      rng.uniform(1, 2, n), rng.uniform(1, 2, n), rng.uniform(0.05, 0.1, n),
                      time=0.375, extra={"alpha": rng.uniform(size=n)}, dtype=dtype)


def _cases():
    """(state, fields, box, files) of every kind: 3D gas in a periodic box with fields,
    gas + dark matter + stars (with star fields) in free space, 1D gas, float32 2D gas."""
    rng = np.random.default_rng(7)
    gas = _gas(60, 3, rng)
    fields = SimpleNamespace(density=rng.uniform(1, 2, 60), pressure=rng.uniform(1, 2, 60))
    typed = particles(gas=gas, dark_matter=(rng.normal(size=(25, 3)), rng.normal(size=(25, 3)),
                                            rng.uniform(1, 2, 25)),
                      stars=(rng.normal(size=(9, 3)), np.zeros((9, 3)), rng.uniform(1, 2, 9)))
    extra = {**typed.extra, BIRTH_TIME: np.where(np.arange(typed.n) >= 85, 0.25, 0.0),
             INITIAL_MASS: np.where(np.arange(typed.n) >= 85, 1.5, 0.0)}
    typed = typed.replace(extra={k: np.asarray(v, np.float64) for k, v in extra.items()})
    cube = Box((-1.0,) * 3, (1.0,) * 3, True)
    return {"gas3d": (gas, fields, cube, 4), "typed": (typed, fields, None, 5),
            "gas1d": (_gas(40, 1, rng), None, Box((-1.0,), (1.0,), True), 3),
            "float32": (_gas(30, 2, rng, np.float32), None, None, 2)}


CASES = _cases()


def _assert_same(a, b):
    for name in FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype, name
        np.testing.assert_array_equal(x, y, err_msg=name)
    assert sorted(a.extra) == sorted(b.extra) and a.counts == b.counts
    for key in a.extra:
        np.testing.assert_array_equal(a.extra[key], b.extra[key], err_msg=key)


def _write_set(folder, case, name="snapshot_003", **kw):
    state, fields, box, files = CASES[case]
    io.write_snapshot(os.path.join(folder, name + ".hdf5"), state, fields, box=box,
                      meta={"scene": case}, files=kw.pop("files", files), **kw)
    return os.path.join(folder, name)


@pytest.mark.parametrize("case", sorted(CASES))
def test_set_reads_back_the_single_file_bit_for_bit(case, tmp_path):
    """Pass criterion: from its base name, its virtual file and each of its files, the set
    gives the State, densities, pressures and metadata of the single file (==, dtypes
    kept); each file has the full Header with its own counts; its rows are the file's own
    contiguous rows of each type in the virtual datasets."""
    state, fields, box, k = CASES[case]
    single = tmp_path / "single.hdf5"
    io.write_snapshot(single, state, fields, box=box, meta={"scene": case})
    base = _write_set(tmp_path, case)
    ref, ref_info = io.read_snapshot(single)
    _assert_same(ref, state)
    parts = [f"{base}.{j}.hdf5" for j in range(k)]
    assert sorted(os.listdir(tmp_path)) == sorted(
        ["single.hdf5", "snapshot_003.hdf5"] + [os.path.basename(p) for p in parts])
    for name in [base, base + ".hdf5"] + parts:
        back, info = io.read_snapshot(name)
        _assert_same(back, ref)
        assert info["files"] == k and info["meta"] == ref_info["meta"]
        for key in ("density", "pressure"):
            if fields is None:
                assert info[key] is None
            else:
                np.testing.assert_array_equal(info[key], ref_info[key])
        light = io.read_info(name)
        assert (light["n"], light["counts"], light["files"]) == (state.n, state.counts, k)
    totals = np.zeros(6, np.int64)
    with h5py.File(base + ".hdf5", "r") as virtual:
        assert virtual["Header"].attrs["Virtual"][0] == 1
        assert virtual["Header"].attrs["NumFilesPerSnapshot"][0] == 1
        for j, path in enumerate(parts):
            with h5py.File(path, "r") as f:
                header = f["Header"].attrs
                assert (header["NumFilesPerSnapshot"][0], header["ThisFile"][0]) == (k, j)
                assert header["Virtual"][0] == 0 and header["NumPart_ThisFile"].sum() > 0
                np.testing.assert_array_equal(header["NumPart_Total"],
                                              virtual["Header"].attrs["NumPart_Total"])
                totals += header["NumPart_ThisFile"].astype(np.int64)
        np.testing.assert_array_equal(totals, virtual["Header"].attrs["NumPart_Total"])
        for group in (g for g in virtual if g.startswith("PartType")):
            ids = virtual[group]["ParticleIDs"][()]
            joined = np.concatenate([h5py.File(p, "r")[group]["ParticleIDs"][()]
                                     for p in parts if group in h5py.File(p, "r")])
            np.testing.assert_array_equal(ids, joined)        # file order, files contiguous
            np.testing.assert_array_equal(np.sort(ids), h5py.File(single, "r")[group][
                "ParticleIDs"][()])


@pytest.mark.parametrize("dim", [1, 3])
def test_files_hold_the_rows_each_device_owns(dim):
    """File d of a k-file set is the Morton segment jaxsph.distributed gives device d at
    the decomposition of the same state (its `_decompose`, k devices)."""
    from jaxsph import distributed

    rng = np.random.default_rng(dim)
    state = _gas(203, dim, rng)
    box = Box((-1.0,) * dim, (1.0,) * dim, True)
    for k in (2, 3, 4):
        owned = -(-state.n // k)
        ids, _ = distributed._decompose(SimpleNamespace(box=box), k, owned, state)
        ids = np.asarray(ids).reshape(k, owned)
        for d, rows in enumerate(snapshot_sets.curve_split(state, box, k)):
            np.testing.assert_array_equal(rows["gas"], np.sort(ids[d][ids[d] >= 0]))


def test_a_write_replaces_the_other_form(tmp_path):
    """One name holds one snapshot: a set replaces the single file (its virtual file takes
    the name), a smaller set removes the files beyond it, a single file removes the set;
    reading gives the latest write each time; no temporary is left."""
    state, fields, box, _ = CASES["gas3d"]
    path = tmp_path / "snap.hdf5"
    io.write_snapshot(path, state, fields, box=box)
    io.write_snapshot(path, state, fields, box=box, files=4)
    assert sorted(os.listdir(tmp_path)) == ["snap.0.hdf5", "snap.1.hdf5", "snap.2.hdf5",
                                            "snap.3.hdf5", "snap.hdf5"]
    later = state.replace(time=state.time + 1.0)
    io.write_snapshot(path, later, fields, box=box, files=2)
    assert sorted(os.listdir(tmp_path)) == ["snap.0.hdf5", "snap.1.hdf5", "snap.hdf5"]
    assert float(io.read_snapshot(path)[0].time) == float(later.time)
    io.write_snapshot(path, state, fields, box=box)
    assert os.listdir(tmp_path) == ["snap.hdf5"]
    assert io.read_info(path)["files"] == 1


def test_failed_writes_leave_no_partial_set(tmp_path, monkeypatch):
    """A failure while writing (bad meta, an error in the third file) keeps the previous set
    as it was; a failure between the renames removes the set's files (never part new, part
    old); no temporary is left either way."""
    before = _write_set(tmp_path, "gas3d")
    snapshot = {n: (tmp_path / n).read_bytes() for n in os.listdir(tmp_path)}
    state, fields, box, _ = CASES["gas3d"]
    with pytest.raises(TypeError):
        io.write_snapshot(before + ".hdf5", state, fields, box=box, meta={"x": object()},
                          files=4)
    calls = []
    real = io._write_file

    def failing(*args):
        calls.append(1)
        if len(calls) == 3:
            raise OSError("disk full (simulated)")
        return real(*args)

    monkeypatch.setattr(io, "_write_file", failing)
    with pytest.raises(OSError, match="simulated"):
        io.write_snapshot(before + ".hdf5", state, fields, box=box, files=4)
    monkeypatch.setattr(io, "_write_file", real)
    assert {n: (tmp_path / n).read_bytes() for n in os.listdir(tmp_path)} == snapshot
    renames = []
    real_replace = os.replace

    def replace(src, dst):
        renames.append(dst)
        if len(renames) == 2:
            raise OSError("rename failed (simulated)")
        real_replace(src, dst)

    monkeypatch.setattr(snapshot_sets.os, "replace", replace)
    with pytest.raises(OSError, match="simulated"):
        io.write_snapshot(before + ".hdf5", state, fields, box=box, files=4)
    assert os.listdir(tmp_path) == []


KILLED_WRITER = """
import os, sys
import numpy as np
from jaxsph import io, snapshot_sets
from jaxsph.state import make_state
n, path = 64, sys.argv[1]
x = np.linspace(-1, 1, n, endpoint=False)
state = make_state(x, np.zeros(n), np.ones(n), np.full(n, 2.0), np.full(n, 0.1), time=1.0,
                   dtype=np.float64)
renames, replace = [], os.replace
def dying(src, dst):
    replace(src, dst)
    renames.append(dst)
    if len(renames) == 2:
        os._exit(9)            # killed between the second and third rename
snapshot_sets.os.replace = dying
io.write_snapshot(path, state, files=4)
"""


def test_a_write_killed_between_renames_is_refused_not_misread(tmp_path):
    """A process killed after renaming 2 of a new set's 4 files over an older set leaves
    new files 0-1, old files 2-3 and the old virtual file: every name of the set is
    refused (another write's FileSet), none reads half old, half new; the two complete
    temporaries are dot files that prepare_output_dir removes."""
    from jaxsph import restart

    base = _write_set(tmp_path, "gas1d", files=4)
    script = tmp_path / "killed.py"
    script.write_text(KILLED_WRITER)
    env = {**os.environ, "PYTHONPATH": ROOT + os.pathsep + os.environ.get("PYTHONPATH", "")}
    done = subprocess.run([sys.executable, str(script), base + ".hdf5"], env=env,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 9, done.stderr[-2000:]
    for name in (base, base + ".hdf5", f"{base}.1.hdf5", f"{base}.3.hdf5"):
        with pytest.raises(ValueError, match="another write"):
            io.read_snapshot(name)
    assert len(restart.stale_temporaries(tmp_path)) == 3      # files 2, 3 and the virtual


def test_bad_sets_name_the_file(tmp_path):
    """Pass criterion: every broken set (a file missing, a file or the virtual file of
    another write, a file under another index, a file outside its set's name, Headers that
    disagree, duplicated or foreign IDs, a plain file beside a set, no such name) raises a
    ValueError that names the file and what is wrong."""
    os.makedirs(tmp_path / "a")
    os.makedirs(tmp_path / "b")
    base, other = _write_set(tmp_path / "a", "gas3d"), _write_set(tmp_path / "b", "gas3d")

    def part(b, j):
        return f"{b}.{j}.hdf5"

    def refused(pattern, name=None):
        with pytest.raises(ValueError, match=pattern):
            io.read_snapshot(name or base)
        with pytest.raises(ValueError, match=pattern):
            io.read_info(name or base)

    keep = tmp_path / "keep"
    shutil.copytree(tmp_path / "a", keep)

    def restore():
        shutil.rmtree(tmp_path / "a")
        shutil.copytree(keep, tmp_path / "a")

    os.remove(part(base, 2))
    refused(r"has NumFilesPerSnapshot = 4 but '.*snapshot_003\.2\.hdf5' is missing")
    refused(r"'.*snapshot_003\.2\.hdf5' is missing", part(base, 3))
    restore()
    os.remove(part(base, 0))
    refused(r"is the virtual file of a multi-file set, but its first file "
            r"'.*snapshot_003\.0\.hdf5' is missing")
    refused(r"'.*snapshot_003\.0\.hdf5' is missing", part(base, 1))
    restore()
    shutil.copy(part(other, 1), part(base, 1))            # a file of another write
    refused(r"snapshot_003\.1\.hdf5' is of another write than .*: FileSet", part(base, 0))
    restore()
    shutil.copy(other + ".hdf5", base + ".hdf5")          # the virtual file of another write
    refused(r"is the virtual file of another write")
    restore()
    shutil.copy(part(base, 1), part(base, 3))
    refused(r"is file 3 by its name but its Header says ThisFile = 1", part(base, 3))
    refused(r"snapshot_003\.3\.hdf5' says ThisFile = 1, expected 3", part(base, 0))
    restore()
    shutil.copy(part(base, 1), tmp_path / "a" / "odd.hdf5")
    refused(r"NumFilesPerSnapshot = 4, so it is one file of a set, but its name is not",
            str(tmp_path / "a" / "odd.hdf5"))
    with h5py.File(part(base, 2), "a") as f:
        f["Header"].attrs["NumFilesPerSnapshot"] = np.array([3], np.int32)
    refused(r"snapshot_003\.2\.hdf5' says NumFilesPerSnapshot = 3, but its set has 4 files")
    restore()
    with h5py.File(part(base, 2), "a") as f:
        total = f["Header"].attrs["NumPart_Total"]
        f["Header"].attrs["NumPart_Total"] = total + np.uint64(1)
    refused(r"snapshot_003\.2\.hdf5': NumPart_Total .* differs from")
    restore()
    with h5py.File(part(base, 0), "r") as f:
        taken = f["PartType0/ParticleIDs"][0]
    with h5py.File(part(base, 1), "a") as f:
        f["PartType0/ParticleIDs"][0] = taken
    with pytest.raises(ValueError, match=r"ParticleIDs \d+ appears more than once "
                                         r"\('.*\.0\.hdf5', '.*\.1\.hdf5'\)"):
        io.read_snapshot(base)
    with h5py.File(part(base, 1), "a") as f:
        f["PartType0/ParticleIDs"][0] = 600
    with pytest.raises(ValueError, match=r"snapshot_003\.1\.hdf5': ParticleIDs 600 outside "
                                         r"\[0, 60\)"):
        io.read_snapshot(base)
    restore()
    with h5py.File(base + ".hdf5", "w") as f:     # a plain single file beside the set
        f.create_group("Header").attrs["Time"] = 0.0
    refused(r"exists both as a single file and as a set of files")
    refused(r"no such file \(nor '.*nothere\.0\.hdf5', the first file of a multi-file set\)",
            str(tmp_path / "nothere.hdf5"))


def test_collisionless_ids_must_stay_in_their_block(tmp_path):
    """A gas ID swapped with a dark-matter ID inside one file is refused (each ID is still
    there once, but the rows would change type)."""
    base = _write_set(tmp_path, "typed")

    def both(j):
        with h5py.File(f"{base}.{j}.hdf5", "r") as f:
            return "PartType0" in f and "PartType1" in f

    with h5py.File(f"{base}.{next(j for j in range(5) if both(j))}.hdf5", "a") as f:
        gas, dm = f["PartType0/ParticleIDs"][()], f["PartType1/ParticleIDs"][()]
        gas[0], dm[0] = dm[0], gas[0]
        f["PartType0/ParticleIDs"][...] = gas
        f["PartType1/ParticleIDs"][...] = dm
    with pytest.raises(ValueError, match=r"ParticleIDs of its gas particles lie outside the "
                                         r"gas rows \[0, 60\)"):
        io.read_snapshot(base)


def test_files_per_snapshot_is_checked():
    state, fields, box, _ = CASES["gas1d"]
    for bad in (0, -2, True, 2.5, "2"):
        with pytest.raises(ValueError, match=r"files \(files per snapshot\) must be an int "
                                             rf">= 1, got {bad!r}"):
            io.write_snapshot("never.hdf5", state, files=bad)
    with pytest.raises(ValueError, match=r"files = 41 per snapshot for 40 particles: at most "
                                         r"one file per particle \(files <= 40\)"):
        io.write_snapshot("never.hdf5", state, files=41)
    assert not os.path.exists("never.hdf5")


def test_another_codes_set_is_joined_in_file_order(tmp_path):
    """A multi-file set without the jaxsph group (SWIFT's distributed snapshots, GADGET-4's
    HDF5 sets) is read as its files' PartType0 rows one after the other."""
    rng = np.random.default_rng(3)
    x, m = rng.uniform(size=(10, 3)), rng.uniform(1, 2, 10)
    for j, rows in enumerate((slice(0, 4), slice(4, 10))):
        with h5py.File(tmp_path / f"snapshot_0007.{j}.hdf5", "w") as f:
            f.create_group("Header").attrs.update({
                "Time": [0.5], "Dimension": [3], "NumFilesPerSnapshot": [2], "ThisFile": [j],
                "NumPart_ThisFile": [rows.stop - rows.start, 0, 0, 0, 0, 0],
                "NumPart_Total": [10, 0, 0, 0, 0, 0]})
            part = f.create_group("PartType0")
            part["Coordinates"], part["Velocities"] = x[rows], np.zeros((rows.stop - rows.start, 3))
            part["Masses"], part["InternalEnergies"] = m[rows], m[rows]
            part["SmoothingLengths"] = m[rows]
    state, info = io.read_snapshot(tmp_path / "snapshot_0007.1.hdf5")
    np.testing.assert_array_equal(state.position, x)
    np.testing.assert_array_equal(state.mass, m)
    assert info["files"] == 2 and io.read_info(tmp_path / "snapshot_0007")["n"] == 10


@pytest.mark.slow
def test_restart_across_device_counts(tmp_path):
    """Sod (200 particles, equal spacing, switch=none, t_end = 0.02, 3 outputs) on 4 host
    devices writing one file per device, restarted from its first output on 1 device (from
    the set's base name) and on 2 devices (from one of its files): the same steps and final
    state as the uninterrupted 4-device run. Measured (pinned core): on 2 devices bit for
    bit (0); on 1 device within 6.6e-16 relative (the single-device path sums in another
    order than the sharded one: the 4-device run itself differs from the 1-device run by
    <= 9.3e-16 at the first output). Bound asserted: 1e-12 relative per field, and every
    file of the 4-device snapshot holds exactly the rows its device owns."""
    cmd = [sys.executable, os.path.join(HERE, "restart_runs.py"), str(tmp_path), "--set",
           "switch=none", "resolution=100", "setup=equal-spacing", "t_end=0.02"]
    env = {**os.environ, "PYTHONPATH": ROOT + os.pathsep + os.environ.get("PYTHONPATH", "")}
    env.pop("XLA_FLAGS", None)
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=1800)
    assert out.returncode == 0, out.stderr[-3000:]
    line = [x for x in out.stdout.splitlines() if x.startswith("RESULT ")][-1]
    report = json.loads(line[len("RESULT "):])
    assert report["devices"] == {"four": 4, "one": 1, "on1": 1, "on2": 2}
    assert len(set(report["steps"].values())) == 1, report["steps"]
    assert report["per_device_files_hold_owned_rows"] == [True] * 4
    assert [n for n in report["files"]["four"] if n.startswith("snapshot_000.")] == [
        f"snapshot_000.{d}.hdf5" for d in range(4)] + ["snapshot_000.hdf5"]
    assert "snapshot_001.1.hdf5" in report["files"]["on2"]
    assert "snapshot_001.hdf5" in report["files"]["on1"]
    for name, diff in report["vs_four"].items():
        for field, value in diff.items():
            assert value <= 1e-12, (name, field, value)
    for field, value in report["first_output_four_vs_one"].items():
        assert value <= 1e-12, (field, value)
