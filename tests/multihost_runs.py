"""Launcher for tests/test_multihost.py: P processes on this one machine that together run
one command across P x D devices (each process with D host devices, JAX_PLATFORMS=cpu, gloo
collectives, the coordinator on localhost at a free port), killed if they outlive a
deadline, so a hung collective cannot hang the suite.

    python tests/multihost_runs.py [--processes P] [--local-devices D] [--timeout S] \\
        -- run SCENE ... --devices all

runs `python -m jaxsph.cli run SCENE ... --coordinator localhost:PORT --num-processes P
--process-id I` for I = 0 ... P - 1 and prints each process's exit code and last lines.
"""

import argparse
import os
import signal
import socket
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def free_port() -> int:
    """A TCP port on localhost free at the time of the call (the coordinator's)."""
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def process_env(local_devices: int, base: dict | None = None) -> dict:
    """The environment of one process: D host devices, CPU only, gloo collectives across
    processes, this checkout importable."""
    env = dict(os.environ if base is None else base)
    env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={int(local_devices)}"
    env["JAX_PLATFORMS"] = "cpu"
    env["JAX_CPU_COLLECTIVES_IMPLEMENTATION"] = "gloo"
    env["PYTHONPATH"] = ROOT + os.pathsep + env.get("PYTHONPATH", "")
    return env


def launch_line(args, port: int, processes: int, process_id: int) -> list[str]:
    """`python -m jaxsph.cli ARGS` with the launch options of process `process_id`."""
    return [sys.executable, "-m", "jaxsph.cli", *args, "--coordinator", f"localhost:{port}",
            "--num-processes", str(processes), "--process-id", str(process_id)]


def launch(commands, env, *, timeout_s: float, log_dir, grace_s: float = 60.0,
           prefix=("taskset", "-c", "0")):
    """Start every command (one process each, in its own session), wait for all of them.

    Args:
      commands: argument lists, one per process.
      env: their environment (`process_env`), or one per command.
      timeout_s: deadline for all of them together; past it every process still running is
        killed (SIGKILL to its process group) and TimeoutError raised with the logs.
      log_dir: folder for each process's output (`process_I.log`, stdout and stderr).
      grace_s: once one process failed, how long the others may still take (they may be
        waiting for it in a collective) before they are killed.
      prefix: put before each command (default: pinned to core 0).
    Returns:
      [(exit code, log text)] in the order of `commands`; a killed process has -9.
    """
    os.makedirs(log_dir, exist_ok=True)
    logs = [os.path.join(log_dir, f"process_{i}.log") for i in range(len(commands))]
    procs = []
    try:
        envs = env if isinstance(env, (list, tuple)) else [env] * len(commands)
        for command, log, env_i in zip(commands, logs, envs):
            with open(log, "w") as out:
                procs.append(subprocess.Popen([*prefix, *command], stdout=out,
                                              stderr=subprocess.STDOUT, env=env_i, cwd=ROOT,
                                              start_new_session=True))
        deadline = time.monotonic() + timeout_s
        while any(p.poll() is None for p in procs):
            now = time.monotonic()
            if any(p.poll() not in (None, 0) for p in procs):
                deadline = min(deadline, now + grace_s)
            if now > deadline:
                break
            time.sleep(0.5)
        timed_out = any(p.poll() is None for p in procs)
    finally:
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
    texts = []
    for log in logs:
        with open(log, errors="replace") as f:
            texts.append(f.read())
    if timed_out:
        tails = "\n".join(f"--- process {i} (exit {p.returncode}):\n{t[-3000:]}"
                          for i, (p, t) in enumerate(zip(procs, texts)))
        raise TimeoutError(f"processes still running after {timeout_s} s (or after one "
                           f"failed), killed:\n{tails}")
    return [(p.returncode, t) for p, t in zip(procs, texts)]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--processes", type=int, default=2)
    parser.add_argument("--local-devices", type=int, default=2)
    parser.add_argument("--timeout", type=float, default=900.0)
    parser.add_argument("--log-dir", default="multihost-logs")
    parser.add_argument("cli", nargs=argparse.REMAINDER,
                        help="after --: the jaxsph command line (run SCENE ...)")
    args = parser.parse_args(argv)
    cli = args.cli[1:] if args.cli[:1] == ["--"] else args.cli
    port = free_port()
    commands = [launch_line(cli, port, args.processes, i) for i in range(args.processes)]
    results = launch(commands, process_env(args.local_devices), timeout_s=args.timeout,
                     log_dir=args.log_dir)
    for i, (code, text) in enumerate(results):
        print(f"process {i}: exit {code}\n" + "\n".join(text.splitlines()[-5:]))
    return max(abs(code) for code, _ in results)


if __name__ == "__main__":
    sys.exit(main())
