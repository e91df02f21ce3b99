"""XLA:CPU compile options jaxsph sets when it is imported, before JAX starts its backend.

`--xla_cpu_use_fusion_emitters=false`: XLA:CPU emits its fused loops with its older LLVM
emitters instead of the MLIR fusion emitters. jaxsph's programs are many small fusions
(pair sums, the h solve's loops); with the older emitters they compile faster, and the
step ran as fast in all but one of the measured runs (experiments/results/xla_cpu_flags.md,
compile_flags.md). Only the CPU backend reads it. An option already in XLA_FLAGS is left
as written; JAXSPH_XLA_FLAGS=off sets nothing. Applied only for the jaxlib versions it was
measured on (an option a jaxlib does not know aborts the process), and only if JAX has not
started a backend yet (XLA reads XLA_FLAGS once, when it starts).
"""

from __future__ import annotations

import os
import sys
from importlib import metadata

CPU_FLAGS = ("--xla_cpu_use_fusion_emitters=false",)
# [first, last) jaxlib versions the options were measured on.
TESTED_JAXLIB = ((0, 10, 2), (0, 11, 0))


def _version(text: str) -> tuple:
    parts = []
    for piece in text.split(".")[:3]:
        digits = "".join(c for c in piece if c.isdigit())
        parts.append(int(digits or 0))
    return tuple(parts + [0] * (3 - len(parts)))


def _backend_started() -> bool:
    bridge = sys.modules.get("jax._src.xla_bridge")
    return bool(getattr(bridge, "_backends", None))


def wanted_flags(environ, jaxlib_version: str | None) -> list[str]:
    """The options of CPU_FLAGS to add to `environ`'s XLA_FLAGS (none when switched off,
    for an untested or unknown jaxlib version, or for options already named there)."""
    if environ.get("JAXSPH_XLA_FLAGS", "").lower() == "off" or jaxlib_version is None:
        return []
    if not TESTED_JAXLIB[0] <= _version(jaxlib_version) < TESTED_JAXLIB[1]:
        return []
    current = environ.get("XLA_FLAGS", "")
    return [f for f in CPU_FLAGS if f.split("=")[0] not in current]


def apply(environ=os.environ) -> list[str]:
    """Add the wanted options to environ["XLA_FLAGS"]; returns those added."""
    if _backend_started():
        return []
    try:
        version = metadata.version("jaxlib")
    except metadata.PackageNotFoundError:
        version = None
    add = wanted_flags(environ, version)
    if add:
        environ["XLA_FLAGS"] = " ".join([environ.get("XLA_FLAGS", "").strip(), *add]).strip()
    return add
