"""Runs across several processes (`jax.distributed.initialize`, jaxsph.multihost) on this one
machine: 2 processes with 2 host devices each (gloo collectives on CPU, the coordinator on
localhost) run `jaxsph run ... --devices all` together on 4 devices, against the
single-process runs on 4 devices and on 1. The processes are started by
tests/multihost_runs.py, which kills them past a deadline (a hung collective fails the test
instead of hanging the suite).
"""

import importlib.util
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from jaxsph import cli, io, multihost

HERE = os.path.dirname(os.path.abspath(__file__))
_spec = importlib.util.spec_from_file_location("multihost_runs",
                                               os.path.join(HERE, "multihost_runs.py"))
runs = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(runs)

SOD = ("switch=none", "resolution=100", "setup=equal-spacing", "t_end=0.02")
FIELDS = ("position", "velocity", "internal_energy", "smoothing_length")
BOUND = 1e-12       # measured: 0 (bit for bit) against 4 devices in one process


def _sets(items):
    return [x for item in items for x in ("--set", item)]


def _cli_env(tmp_path, local_devices):
    # A compilation cache of the test's own (the CLI's default is ~/.cache/jaxsph).
    env = runs.process_env(local_devices)
    env["JAXSPH_CACHE_DIR"] = str(tmp_path / "cache")
    return env


def _differences(a_path, b_path):
    """Max relative differences per field between two snapshots' states and densities."""
    a, info_a = io.read_snapshot(a_path)
    b, info_b = io.read_snapshot(b_path)
    out = {}
    for name in FIELDS:
        x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        out[name] = float(np.max(np.abs(x - y)) / np.max(np.abs(x)))
    for name in ("density", "pressure"):
        x, y = np.asarray(info_a[name]), np.asarray(info_b[name])
        out[name] = float(np.max(np.abs(x - y) / np.abs(x)))
    return out, info_a["meta"]["step"], info_b["meta"]["step"]


@pytest.mark.slow
def test_sod_across_two_processes_equals_one_process(tmp_path):
    """Sod (200 particles, equal spacing, switch=none, t_end = 0.02, 3 outputs) by 2
    processes x 2 host devices, `jaxsph run sod --devices all --coordinator localhost:PORT
    --num-processes 2 --process-id I`: the first output equals the single-process runs on 4
    devices and on 1 device to BOUND per field, the later outputs too (measured: 4 devices
    0, bit for bit, at every output; 1 device <= 9.3e-16 at the first, <= 6.6e-16 at the
    others), with the same steps at every output; only process 0 writes (process 1 was
    given another --out, which stays absent). 160-180 s on one pinned core (the 2
    processes ~90 s, then the two references)."""
    run0, run1 = tmp_path / "run", tmp_path / "run-1"
    port = runs.free_port()
    commands = [runs.launch_line(["run", "sod", *_sets(SOD), "--devices", "all", "--no-plot",
                                  "--out", str(run0 if i == 0 else run1)], port, 2, i)
                for i in range(2)]
    results = runs.launch(commands, _cli_env(tmp_path, 2), timeout_s=900,
                          log_dir=tmp_path / "logs")
    for i, (code, text) in enumerate(results):
        assert code == 0, (i, text[-3000:])
    assert not run1.exists()
    with open(run0 / "summary.json") as f:
        summary = json.load(f)
    assert summary["processes"] == 2 and summary["devices"]["devices"] == 4
    assert sum(summary["devices"]["owned_particles"]) == summary["n_particles"] == 200
    # The references: one process with 4 host devices, on 4 devices and on 1.
    env = _cli_env(tmp_path, 4)
    steps = {"multi": summary["steps"]}
    for name, devices in (("four", "4"), ("one", "1")):
        out = subprocess.run(["taskset", "-c", "0", sys.executable, "-m", "jaxsph.cli", "run",
                              "sod", *_sets(SOD), "--devices", devices, "--no-plot", "--out",
                              str(tmp_path / name)], capture_output=True, text=True, env=env,
                             timeout=900)
        assert out.returncode == 0, out.stderr[-3000:]
        with open(tmp_path / name / "summary.json") as f:
            steps[name] = json.load(f)["steps"]
    assert len(set(steps.values())) == 1, steps
    for index in range(3):
        snap = f"snapshot_{index:03d}.hdf5"
        for name in ("four", "one"):
            diff, step_multi, step_ref = _differences(tmp_path / name / snap, run0 / snap)
            assert step_multi == step_ref, (name, snap, step_multi, step_ref)
            print(name, snap, diff)
            for field, value in diff.items():
                assert value <= BOUND, (name, snap, field, value)


@pytest.mark.parametrize("launch", ["explicit", "slurm"])
def test_refusal_on_process_0_is_raised_on_every_process(tmp_path, launch):
    """Process 0's output folder holds a run (no --overwrite): process 0 refuses it, and
    process 1 (whose check passes) is told so through `multihost.agree`; both exit with 2
    before anything compiles, neither waits for the other. Launched with --coordinator
    HOST:PORT --num-processes --process-id, and with --coordinator auto under a Slurm step's
    environment variables (JAX's cluster detection; the port from JAX_COORDINATOR_PORT)."""
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "summary.json").write_text("{}")
    port = runs.free_port()
    args = [["run", "sod", "--set", "switch=none", "--devices", "all",
             "--out", str(tmp_path / ("run" if i == 0 else "run-1"))] for i in range(2)]
    if launch == "explicit":
        commands = [runs.launch_line(a, port, 2, i) for i, a in enumerate(args)]
        env = _cli_env(tmp_path, 2)
    else:
        commands = [[sys.executable, "-m", "jaxsph.cli", *a, "--coordinator", "auto"]
                    for a in args]
        env = [{**_cli_env(tmp_path, 2), "SLURM_JOB_ID": "1", "SLURM_STEP_NODELIST": "localhost",
                "SLURM_NTASKS": "2", "SLURM_PROCID": str(i), "SLURM_LOCALID": str(i),
                "JAX_COORDINATOR_PORT": str(port)} for i in range(2)]
    results = runs.launch(commands, env, timeout_s=240, log_dir=tmp_path / "logs")
    assert [code for code, _ in results] == [2, 2], results
    assert "already holds a run" in results[0][1]
    assert "process 0 of 2:" in results[1][1] and "already holds a run" in results[1][1]
    assert not (tmp_path / "run-1").exists()


@pytest.mark.parametrize("devices, words", [
    ("3", "needs a multiple of 2"), ("1", "needs --devices all (or a multiple of 2)"),
    ("8", "JAX sees 4 across 2 processes")])
def test_device_counts_across_processes_are_refused(tmp_path, devices, words):
    """--devices across 2 processes x 2 devices: not a multiple of 2, 1 (the whole run in
    every process) and more than the 4 devices are refused on both processes, exit 2."""
    port = runs.free_port()
    commands = [runs.launch_line(["run", "sod", "--set", "switch=none", "--devices", devices,
                                  "--out", str(tmp_path / f"run-{i}")], port, 2, i)
                for i in range(2)]
    results = runs.launch(commands, _cli_env(tmp_path, 2), timeout_s=240,
                          log_dir=tmp_path / "logs")
    assert [code for code, _ in results] == [2, 2], results
    for _, text in results:
        assert words in text, text[-2000:]


@pytest.mark.parametrize("argv, words", [
    (["--coordinator", "localhost"], "expects HOST:PORT"),
    (["--coordinator", "localhost:99999", "--num-processes", "2", "--process-id", "0"],
     "expects HOST:PORT"),
    (["--coordinator", "localhost:1234", "--num-processes", "2"], "needs --process-id"),
    (["--coordinator", "localhost:1234", "--num-processes", "2", "--process-id", "2"],
     "must be below --num-processes"),
    (["--coordinator", "localhost:1234", "--num-processes", "0", "--process-id", "0"],
     "--num-processes expects an int >= 1"),
    (["--coordinator", "localhost:1234", "--num-processes", "2", "--process-id", "x"],
     "--process-id expects an int >= 0"),
    (["--num-processes", "2", "--process-id", "1"], "need --coordinator"),
])
def test_launch_options_are_refused_before_connecting(argv, words, capsys, tmp_path):
    """Bad launch options exit with 2 and say what would be right, before
    jax.distributed.initialize (so in this process, whose backend is already up)."""
    code = cli.main(["run", "sod", "--out", str(tmp_path / "run"), *argv])
    assert code == 2
    err = capsys.readouterr().err
    assert words in err
    assert not (tmp_path / "run").exists()


def test_check_launch_arguments():
    assert multihost.check_launch() is None
    assert multihost.check_launch("10.0.0.1:1234", "4", "3") == {
        "coordinator_address": "10.0.0.1:1234", "num_processes": 4, "process_id": 3}
    assert multihost.check_launch("auto") == {}
    assert multihost.check_launch("auto", process_id=1) == {"process_id": 1}


def test_single_process_helpers_are_plain_reads():
    """With one process: to_local is the identity, to_host np.asarray, the mesh the first n
    devices, agree does nothing, and this process writes."""
    import jax
    import jax.numpy as jnp

    x = {"a": jnp.arange(3.0), "b": jnp.asarray(True)}
    assert multihost.to_local(x) is x
    host = multihost.to_host(x)
    assert isinstance(host["a"], np.ndarray) and host["a"].dtype == np.float64
    assert multihost.mesh_devices(1) == jax.devices()[:1]
    assert not multihost.several() and multihost.is_writer()
    multihost.agree(None)
    multihost.agree("ignored with one process")


def test_launcher_kills_processes_past_the_deadline(tmp_path):
    """A process that never ends (a hung collective) is killed at the deadline, and once
    one process failed the others only get `grace_s`; neither case hangs the test."""
    import time

    sleeper = [sys.executable, "-c", "import time; time.sleep(120)"]
    t0 = time.monotonic()
    with pytest.raises(TimeoutError, match="killed"):
        runs.launch([sleeper, sleeper], runs.process_env(1), timeout_s=2, log_dir=tmp_path)
    failing = [sys.executable, "-c", "raise SystemExit(1)"]
    with pytest.raises(TimeoutError, match="process 0 \\(exit 1\\)"):
        runs.launch([failing, sleeper], runs.process_env(1), timeout_s=60, grace_s=1,
                    log_dir=tmp_path)
    assert time.monotonic() - t0 < 30
