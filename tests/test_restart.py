"""Restart and data safety: a restarted run equals the straight run bit for bit, writes are
atomic under SIGKILL, output folders are never overwritten by accident."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import h5py
import numpy as np
import pytest

from jaxsph import io, restart
from jaxsph.scenes import build
from jaxsph.simulate import run

FIELDS = ("position", "velocity", "mass", "internal_energy", "smoothing_length", "time")


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    """A Sod run (3 outputs) writing restartable snapshots."""
    out = tmp_path_factory.mktemp("straight")
    setup = build("sod", resolution=64, smoothing="fixed")
    writer = restart.SnapshotWriter(str(out), setup)
    result = run(setup.model, setup.state, setup.params, output_times=setup.output_times,
                 on_snapshot=writer)
    return out, setup, result


def test_snapshots_carry_what_a_restart_needs(straight):
    out, setup, result = straight
    paths = restart.list_snapshots(out)
    assert [os.path.basename(p) for p in paths] == [f"snapshot_00{i}.hdf5" for i in range(3)]
    _, info = io.read_snapshot(paths[-1])
    meta = info["meta"]
    assert meta["scene"] == "sod" and meta["config"]["resolution"] == 64
    assert meta["step"] == result.steps and meta["output_index"] == 2
    assert meta["reallocations"] == result.reallocations
    assert meta["params"]["eos/gamma"] == 1.4 and meta["params"]["viscosity/alpha"] == 1.0
    assert meta["time"] == setup.output_times[-1]


def test_restart_equals_straight_run_bit_for_bit(straight, tmp_path):
    """Pass criterion: every field of the final state identical (==), same step count.
    The neighbour list is re-allocated from every output state in both runs (run's
    reallocate_at_outputs), so the restart sees the same list width and order."""
    out, setup, result = straight
    plan = restart.resume(restart.list_snapshots(out)[1])
    assert plan.output_times == (setup.output_times[2],)
    assert plan.run_kwargs["start_output_index"] == 2
    writer = restart.SnapshotWriter(str(tmp_path), plan.setup)
    again = run(plan.setup.model, plan.state, plan.setup.params,
                output_times=plan.output_times, on_snapshot=writer, **plan.run_kwargs)
    assert again.steps == result.steps
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(again.final_state, name),
                                      getattr(result.final_state, name), err_msg=name)
    # The continued run's snapshot is the straight run's, index and metadata included.
    new, info = io.read_snapshot(tmp_path / "snapshot_002.hdf5")
    old, old_info = io.read_snapshot(out / "snapshot_002.hdf5")
    assert info["meta"] == old_info["meta"]
    np.testing.assert_array_equal(info["density"], old_info["density"])


def test_resume_errors_name_what_is_wrong(straight, tmp_path):
    out, setup, _ = straight
    plain = tmp_path / "plain.hdf5"
    io.write_snapshot(plain, setup.state, box=setup.model.box, meta={"scene": "sod"})
    with pytest.raises(ValueError, match="was not written by `jaxsph run`.*lacks config, step, "
                                         "output_index, reallocations"):
        restart.resume(plain)
    first = restart.list_snapshots(out)[0]
    with pytest.raises(ValueError, match="cannot change alpha, resolution \\(only t_end"):
        restart.resume(first, {"alpha": 2.0, "resolution": 128})
    with pytest.raises(ValueError, match="belongs to scene 'sod', not 'rarefaction'"):
        restart.resume(first, scene="rarefaction")
    with pytest.raises(ValueError, match="nothing left to run"):
        restart.resume(restart.list_snapshots(out)[-1])
    # A later t_end scales the output times (0.102, 0.21, 0.3): those after t = 0.2 remain.
    plan = restart.resume(restart.list_snapshots(out)[-1], {"t_end": 0.3})
    assert plan.output_times == pytest.approx((0.21, 0.3))
    assert plan.run_kwargs["start_output_index"] == 3


def test_prepare_output_dir(tmp_path, straight):
    out, setup, _ = straight
    target = tmp_path / "run"
    assert restart.prepare_output_dir(target) == []          # created
    io.write_snapshot(target / "snapshot_000.hdf5", setup.state, box=setup.model.box)
    (target / "errors.json").write_text("{}")
    with pytest.raises(ValueError, match="already holds a run; choose another --out or pass "
                                         "--overwrite"):
        restart.prepare_output_dir(target)
    # A killed write leaves a dot-prefixed temporary: readers ignore it, the next run removes it.
    stale = target / ".tmp-abc.hdf5"
    stale.write_bytes(b"half")
    assert restart.list_snapshots(target) == [str(target / "snapshot_000.hdf5")]
    assert restart.prepare_output_dir(target, resume_from=target / "snapshot_000.hdf5") \
        == [str(stale)]
    assert (target / "snapshot_000.hdf5").exists()            # resuming keeps the run
    restart.prepare_output_dir(target, overwrite=True)          # replacing removes it
    assert os.listdir(target) == []
    elsewhere = tmp_path / "other"
    io.write_snapshot(tmp_path / "snapshot_000.hdf5", setup.state, box=setup.model.box)
    restart.prepare_output_dir(elsewhere, resume_from=tmp_path / "snapshot_000.hdf5")
    (tmp_path / "afile").write_text("x")
    with pytest.raises(ValueError, match="is a file"):
        restart.prepare_output_dir(tmp_path / "afile")


def test_multi_file_snapshots_count_as_one_output(tmp_path, straight):
    """A set (snapshot_001.0.hdf5 ... and its virtual snapshot_001.hdf5) is one output of
    list_snapshots; run_files lists every file, so --overwrite removes them all."""
    out, setup, _ = straight
    target = tmp_path / "run"
    target.mkdir()
    io.write_snapshot(target / "snapshot_000.hdf5", setup.state, box=setup.model.box)
    io.write_snapshot(target / "snapshot_001.hdf5", setup.state, box=setup.model.box, files=3)
    io.write_snapshot(target / "snapshot_002.hdf5", setup.state, box=setup.model.box, files=2)
    os.remove(target / "snapshot_002.hdf5")     # a set without its virtual file
    assert restart.list_snapshots(target) == [str(target / n) for n in (
        "snapshot_000.hdf5", "snapshot_001.hdf5", "snapshot_002.0.hdf5")]
    assert len(restart.run_files(target)) == 1 + 4 + 2
    restart.prepare_output_dir(target, overwrite=True)
    assert os.listdir(target) == []


def test_resume_from_a_multi_file_snapshot_is_the_single_files(straight, tmp_path):
    """The same snapshot written as 3 files resumes, from its virtual file, its base name
    or any of its files, into the Plan of the single file: state bit for bit, same output
    times, counters and parameters (so the continued run is the same run)."""
    out, setup, _ = straight
    single = restart.list_snapshots(out)[1]
    state, info = io.read_snapshot(single)
    fields = type("Fields", (), {"density": info["density"], "pressure": info["pressure"]})
    restart.write_run_snapshot(str(tmp_path / "snapshot_001.hdf5"), setup, state, fields,
                               info["meta"], files=3)
    want = restart.resume(single)
    for name in ("snapshot_001.hdf5", "snapshot_001", "snapshot_001.2.hdf5"):
        plan = restart.resume(tmp_path / name)
        assert plan.output_times == want.output_times and plan.run_kwargs == want.run_kwargs
        for field in FIELDS:
            np.testing.assert_array_equal(getattr(plan.state, field),
                                          getattr(want.state, field), err_msg=field)
        assert restart._flatten(plan.setup.params) == restart._flatten(want.setup.params)


WRITER = textwrap.dedent("""
    import sys, numpy as np
    from jaxsph import io
    from jaxsph.state import make_state
    n, folder = int(sys.argv[1]), sys.argv[2]
    x = np.linspace(-1, 1, n, endpoint=False)
    k = 0
    while True:
        s = make_state(x, np.zeros(n), np.full(n, 1.0 / n), np.full(n, float(k)), np.full(n, 0.01),
                       time=float(k), dtype=np.float64)
        io.write_snapshot(f"{folder}/snapshot_{k % 3:03d}.hdf5", s, meta={"k": k})
        print(k, flush=True)
        k += 1
""")


def test_sigkill_during_writes_leaves_complete_files(tmp_path):
    """Pass criterion: after SIGKILL at arbitrary moments of back-to-back snapshot writes,
    every file under a final name reads back complete and self-consistent (u == k == time),
    and whatever was half written is a dot-prefixed temporary (ignored, cleaned)."""
    script = tmp_path / "writer.py"
    script.write_text(WRITER)
    killed_mid_write = 0
    # At least three kills at spread-out moments, and more until one lands inside a write
    # (on a fast, quiet machine a write is short enough for a kill to miss it by chance).
    delays = (0.05, 0.13, 0.29, 0.02, 0.09, 0.17, 0.23, 0.07, 0.11, 0.19, 0.31, 0.03)
    for trial, delay in enumerate(delays):
        if trial >= 3 and killed_mid_write:
            break
        folder = tmp_path / f"trial{trial}"
        folder.mkdir()
        proc = subprocess.Popen([sys.executable, str(script), "400000", str(folder)],
                                stdout=subprocess.PIPE, text=True)
        try:
            for _ in range(2):                                # two complete writes first
                assert proc.stdout.readline() != ""
            time.sleep(delay)
        finally:
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            proc.stdout.close()
        killed_mid_write += bool(restart.stale_temporaries(folder))
        snaps = restart.list_snapshots(folder)
        assert len(snaps) >= 2
        for path in snaps:
            state, info = io.read_snapshot(path)
            k = info["meta"]["k"]
            assert float(state.time) == k
            np.testing.assert_array_equal(state.internal_energy, np.full(400000, float(k)))
        names = os.listdir(folder)
        assert all(n.startswith(".tmp-") or restart.SNAPSHOT_PATTERN.match(n) for n in names)
        restart.prepare_output_dir(folder, overwrite=True)
        assert restart.stale_temporaries(folder) == []
    # The writes take nearly all the writer's time, so kills land inside a write.
    assert killed_mid_write >= 1


def test_cli_restart_continues_bit_for_bit(tmp_path):
    from jaxsph import cli

    base = ["run", "sod", "--set", "resolution=64", "--set", "smoothing=fixed", "--no-plot"]
    assert cli.main(base + ["--out", str(tmp_path / "a")]) == 0
    assert cli.main(base + ["--out", str(tmp_path / "a")]) == 2          # refuses: holds a run
    first = tmp_path / "a" / "snapshot_000.hdf5"
    assert cli.main(["run", "sod", "--restart", str(first), "--out", str(tmp_path / "b"),
                     "--no-plot"]) == 0
    # initial.hdf5 is a restart point too: the whole run again, bit for bit.
    assert cli.main(["run", "sod", "--restart", str(tmp_path / "a" / "initial.hdf5"), "--out",
                     str(tmp_path / "c"), "--no-plot"]) == 0
    a, _ = io.read_snapshot(tmp_path / "a" / "snapshot_002.hdf5")
    for other in ("b", "c"):
        b, _ = io.read_snapshot(tmp_path / other / "snapshot_002.hdf5")
        for name in FIELDS:
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert sorted(p.name for p in (tmp_path / "c").iterdir()) == [
        "errors.json", "snapshot_000.hdf5", "snapshot_001.hdf5", "snapshot_002.hdf5", "summary.json"]


def test_cli_files_per_snapshot(tmp_path, straight):
    """`--files-per-snapshot 3` writes every snapshot as 3 files + the virtual file, equal to
    the single-file run (`straight`) bit for bit; `--restart` from a set's base name
    continues it (here into single files); bad values are refused before anything runs."""
    from jaxsph import cli

    base = ["run", "sod", "--set", "resolution=64", "--set", "smoothing=fixed", "--no-plot"]
    for bad in ("0", "two", "per-process"):
        assert cli.main(base + ["--out", str(tmp_path / "bad"), "--files-per-snapshot",
                                bad]) == 2
    assert not (tmp_path / "bad").exists()
    assert cli.main(base + ["--out", str(tmp_path / "bad"), "--files-per-snapshot",
                            "1000"]) == 2                       # more files than particles
    assert not restart.holds_run(tmp_path / "bad")
    assert cli.main(base + ["--out", str(tmp_path / "m"), "--files-per-snapshot", "3"]) == 0
    names = sorted(p.name for p in (tmp_path / "m").iterdir())
    assert [n for n in names if n.startswith("snapshot_002")] == [
        "snapshot_002.0.hdf5", "snapshot_002.1.hdf5", "snapshot_002.2.hdf5", "snapshot_002.hdf5"]
    assert json.loads((tmp_path / "m" / "summary.json").read_text())["files_per_snapshot"] == 3
    assert cli.main(["run", "sod", "--restart", str(tmp_path / "m" / "snapshot_000"), "--out",
                     str(tmp_path / "r"), "--no-plot"]) == 0
    a, _ = io.read_snapshot(straight[0] / "snapshot_002.hdf5")
    for other in ("m/snapshot_002.1.hdf5", "r/snapshot_002.hdf5"):
        b, _ = io.read_snapshot(tmp_path / other)
        for name in FIELDS:
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=other)


@pytest.mark.slow
def test_restart_reads_metadata_without_float32_warnings(tmp_path):
    """`--restart` in a fresh process (x64 off until the snapshot's dtype is known) reads
    the metadata without making JAX arrays: no 'truncated to dtype float32' warning."""
    out = tmp_path / "w"
    base = [sys.executable, "-W", "always", "-m", "jaxsph.cli", "run", "sod", "--no-plot",
            "--no-compile-cache"]
    subprocess.run(base + ["--set", "resolution=64", "--set", "smoothing=fixed", "--out",
                           str(out)], check=True, capture_output=True)
    done = subprocess.run(base + ["--restart", str(out / "snapshot_001.hdf5"), "--out",
                                  str(tmp_path / "r")], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert "truncated to dtype" not in done.stderr and "Warning" not in done.stderr


@pytest.mark.slow
def test_killed_cli_run_restarts_from_its_last_snapshot(tmp_path):
    """SIGKILL a real `jaxsph run` after its first snapshot; restart from the last complete
    snapshot into the same folder; the final snapshot equals an uninterrupted run's."""
    out = tmp_path / "killed"
    args = [sys.executable, "-m", "jaxsph.cli", "run", "sod", "--set", "resolution=64",
            "--set", "smoothing=fixed", "--set", "t_end=0.6", "--no-plot", "--out", str(out)]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 300
        while not restart.list_snapshots(out) if out.exists() else True:
            assert time.time() < deadline and proc.poll() is None
            time.sleep(0.05)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    last = restart.list_snapshots(out)[-1]
    from jaxsph import cli

    assert cli.main(["run", "sod", "--restart", last, "--no-plot"]) == 0
    full = tmp_path / "full"
    assert cli.main(args[3:-1] + [str(full)]) == 0
    a, _ = io.read_snapshot(out / "snapshot_002.hdf5")
    b, _ = io.read_snapshot(full / "snapshot_002.hdf5")
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert json.loads(h5py.File(out / "snapshot_002.hdf5")["jaxsph"].attrs["meta"])["step"] > 0
