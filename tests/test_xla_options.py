"""The XLA:CPU options jaxsph adds at import (jaxsph.xla_options)."""

import os
import subprocess
import sys

from jaxsph import xla_options


def test_options_are_added_only_for_tested_versions_and_never_over_the_users():
    flag = xla_options.CPU_FLAGS[0]
    assert xla_options.wanted_flags({}, "0.10.2") == [flag]
    assert xla_options.wanted_flags({"XLA_FLAGS": "--xla_dump_to=/tmp/x"}, "0.10.2") == [flag]
    # the user's own value of the option is kept, whichever it is
    name = flag.split("=")[0]
    assert xla_options.wanted_flags({"XLA_FLAGS": f"{name}=true"}, "0.10.2") == []
    assert xla_options.wanted_flags({"JAXSPH_XLA_FLAGS": "off"}, "0.10.2") == []
    # an option a jaxlib does not know aborts the process: untested versions get none
    assert xla_options.wanted_flags({}, "0.11.0") == []
    assert xla_options.wanted_flags({}, "0.9.2") == []
    assert xla_options.wanted_flags({}, None) == []
    assert xla_options._version("0.10.2.dev20261201") == (0, 10, 2)


def test_import_sets_the_option_before_the_backend_starts_and_keeps_other_flags():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    env.pop("JAXSPH_XLA_FLAGS", None)
    code = ("import os, jaxsph, jax; print(os.environ['XLA_FLAGS']); "
            "print(len(jax.devices()))")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, check=True).stdout.split("\n")
    wanted = xla_options.wanted_flags(env, xla_options.metadata.version("jaxlib"))
    assert out[0] == " ".join(["--xla_force_host_platform_device_count=2", *wanted])
    assert out[1] == "2"
