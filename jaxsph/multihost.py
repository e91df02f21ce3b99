"""Runs whose devices span several processes (hosts) after `jax.distributed.initialize`.

Every process runs the same host loop (SPMD). Host reads of a global array that spans
other processes' devices gather it (`multihost_utils.process_allgather`: a collective, so
every process reads the same arrays in the same order); only process 0 writes files. With
one process every helper here is a plain read or the identity, so single-process runs are
unchanged. `check_launch` / `start` are the command line's `--coordinator HOST:PORT
--num-processes P --process-id I` (or `--coordinator auto`: JAX's cluster detection).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

MESSAGE_BYTES = 2048        # an error message as all processes see it (longer: cut)


def several() -> bool:
    """Whether this run spans several processes (jax.process_count() > 1)."""
    return jax.process_count() > 1


def is_writer() -> bool:
    """Whether this process writes the run's files (process 0; a single process always)."""
    return jax.process_index() == 0


def mesh_devices(n: int) -> list:
    """The `n` devices of a run's 1D mesh: the first n of jax.devices() in one process;
    with P processes n / P of each process's own devices, process by process (every
    process takes part, each with the same share). ValueError if n is not a multiple of P
    or a process has fewer than n / P devices."""
    if not several():
        return jax.devices()[:n]
    count = jax.process_count()
    per_process = [[d for d in jax.devices() if d.process_index == p] for p in range(count)]
    if n % count:
        raise ValueError(f"{n} devices asked for across {count} processes; a run on several "
                         f"processes needs a multiple of {count} (the same number on each), "
                         "or --devices all")
    share = n // count
    short = [p for p, devices in enumerate(per_process) if len(devices) < share]
    if short:
        raise ValueError(f"{n} devices across {count} processes needs {share} on each; "
                         f"process(es) {short} have fewer ({[len(per_process[p]) for p in short]})")
    return [d for devices in per_process for d in devices[:share]]


def to_host(tree):
    """NumPy copies of every leaf of `tree` [same shapes]: a global array that spans other
    processes' devices (not fully addressable, not replicated) is gathered, so every process
    gets its whole value. A collective when any leaf is gathered: every process must call
    it on the same arrays."""
    from jax.experimental import multihost_utils

    def read(x):
        if (isinstance(x, jax.Array) and not x.is_fully_addressable
                and not x.is_fully_replicated):
            return np.asarray(multihost_utils.process_allgather(x, tiled=True))
        return np.asarray(x)

    return jax.tree_util.tree_map(read, tree)


def to_local(tree):
    """`tree` with every leaf an array of this process's default device holding the whole
    value (`to_host`, then jnp.asarray); the identity with one process."""
    if not several():
        return tree
    return jax.tree_util.tree_map(jnp.asarray, to_host(tree))


def check_launch(coordinator=None, num_processes=None, process_id=None) -> dict | None:
    """The keyword arguments of `jax.distributed.initialize` for `--coordinator HOST:PORT
    --num-processes P --process-id I`, checked without touching JAX; None when none is
    given (one process). `coordinator="auto"` leaves what is not given to JAX's cluster
    detection (Slurm, Open MPI, mpi4py, Cloud TPU, Kubernetes; JAX_COORDINATOR_ADDRESS and
    JAX_COORDINATOR_PORT are read there)."""
    if coordinator is None and num_processes is None and process_id is None:
        return None
    if coordinator is None:
        raise ValueError("--num-processes / --process-id need --coordinator HOST:PORT (the "
                         "address of process 0, the same on every process) or --coordinator "
                         "auto (JAX's cluster detection: Slurm, Open MPI)")
    kwargs = {}
    for name, value in (("num_processes", num_processes), ("process_id", process_id)):
        if value is None:
            continue
        try:
            number = int(value)
        except (TypeError, ValueError):
            number = -1
        if isinstance(value, bool) or number < (1 if name == "num_processes" else 0):
            flag = "--" + name.replace("_", "-")
            low = "an int >= 1" if name == "num_processes" else "an int >= 0"
            raise ValueError(f"{flag} expects {low}, got {value!r}")
        kwargs[name] = number
    if coordinator == "auto":
        return kwargs
    host, _, port = str(coordinator).rpartition(":")
    if not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise ValueError(f"--coordinator expects HOST:PORT (process 0's address and a free "
                         f"port, e.g. localhost:12345 or 10.0.0.1:1234) or 'auto', got "
                         f"{coordinator!r}")
    missing = [f"--{k.replace('_', '-')}" for k in ("num_processes", "process_id")
               if k not in kwargs]
    if missing:
        raise ValueError(f"--coordinator {coordinator} needs {' and '.join(missing)} too "
                         "(the number of processes, and this process's index 0 ... P - 1)")
    if kwargs["process_id"] >= kwargs["num_processes"]:
        raise ValueError(f"--process-id must be below --num-processes "
                         f"({kwargs['num_processes']}): an int in 0 ... "
                         f"{kwargs['num_processes'] - 1}, got {kwargs['process_id']}")
    return {"coordinator_address": str(coordinator), **kwargs}


def start(coordinator=None, num_processes=None, process_id=None, *,
          timeout_s: int = 300) -> bool:
    """`jax.distributed.initialize` with the checked `check_launch` arguments (before
    anything touches a JAX backend); False, doing nothing, when none is given. Waits up to
    `timeout_s` for every process to connect."""
    kwargs = check_launch(coordinator, num_processes, process_id)
    if kwargs is None:
        return False
    jax.distributed.initialize(**kwargs, initialization_timeout=int(timeout_s))
    return True


def agree(error: str | None) -> None:
    """Every process learns whether any process failed a check (`error`: its message, or
    None): ValueError on every process naming the first that failed and its message, so no
    process goes on to wait for the others in a collective. Nothing with one process."""
    if not several():
        return
    from jax.experimental import multihost_utils

    text = (error or "").encode()[:MESSAGE_BYTES]
    buffer = np.zeros(MESSAGE_BYTES + 1, np.uint8)
    buffer[0] = error is not None
    buffer[1:1 + len(text)] = np.frombuffer(text, np.uint8)
    every = np.asarray(multihost_utils.process_allgather(buffer))    # [processes, bytes]
    failed = np.flatnonzero(every[:, 0])
    if failed.size:
        first = int(failed[0])
        message = bytes(every[first, 1:]).rstrip(b"\0").decode(errors="replace")
        if error is not None:
            raise ValueError(error)
        raise ValueError(f"process {first} of {jax.process_count()}: {message}")
