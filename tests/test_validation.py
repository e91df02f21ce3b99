"""Bad input: a clear ValueError naming what is wrong and what is valid, before compilation."""

import numpy as np
import pytest

from jaxsph.scenes import build, get_scene
from jaxsph.simulate import run
from jaxsph.state import make_state


def test_unknown_scene_lists_valid_ones():
    with pytest.raises(ValueError, match="unknown scene 'sodd'; valid scenes: sod, rarefaction"):
        get_scene("sodd")


def test_unknown_parameter_lists_valid_ones():
    with pytest.raises(ValueError, match="unknown parameter 'alhpa' .* valid parameters: .*"
                                         "resolution, setup, t_end, gamma"):
        build("sod", alhpa=1.0)


@pytest.mark.parametrize("key,value,message", [
    ("resolution", "abc", "'resolution' must be int in \\[16, 10000000\\], got 'abc'"),
    ("resolution", 2.5, "'resolution' must be int"),
    ("resolution", 4, "'resolution' must be int in \\[16"),
    ("alpha", -1.0, "'alpha' must be float in \\[0.0, inf\\], got -1.0"),
    ("gamma", 1.0, "'gamma' must be float in \\(1.0, inf\\]"),
    ("cfl", 1.5, "'cfl' must be float in \\(0.0, 1.0\\]"),
    ("t_end", 0.0, "'t_end' must be float in \\(0.0, inf\\]"),
    ("t_end", -1.0, "'t_end' must be float in \\(0.0"),
    ("kernel", "gauss", "'kernel' must be one of cubic, quintic, wendland_c2, wendland_c4"),
    ("setup", "random", "'setup' must be one of equal-mass, equal-spacing"),
    ("alpha", "nan", "'alpha' must be finite"),
])
def test_ill_typed_or_out_of_range_parameters(key, value, message):
    with pytest.raises(ValueError, match=message):
        build("sod", **{key: value})


def good_state(**changes):
    n = 20
    fields = dict(position=np.linspace(-0.9, 0.9, n), velocity=np.zeros(n), mass=np.full(n, 0.1),
                  internal_energy=np.ones(n), smoothing_length=np.full(n, 0.2))
    fields.update(changes)
    return make_state(**fields)


@pytest.mark.parametrize("changes,message", [
    ({"mass": np.r_[0.0, np.full(19, 0.1)]}, "mass must be > 0; particle IDs \\[0\\] have 0.0"),
    ({"mass": np.r_[np.full(19, 0.1), -1.0]}, "mass must be > 0; particle IDs \\[19\\]"),
    ({"smoothing_length": np.r_[np.full(3, 0.2), 0.0, np.full(16, 0.2)]},
     "smoothing_length must be > 0; particle IDs \\[3\\]"),
    ({"internal_energy": np.r_[np.nan, np.ones(19)]},
     "initial internal_energy is not finite \\(NaN or Inf\\) for particle IDs \\[0\\]"),
    ({"position": np.r_[np.linspace(-0.9, 0.9, 19), np.nan]},
     "initial position is not finite .* IDs \\[19\\]"),
])
def test_bad_initial_state(changes, message):
    setup = build("sod", resolution=64, smoothing="fixed")
    with pytest.raises(ValueError, match=message):
        run(setup.model, good_state(**changes), setup.params, output_times=[0.01])


def test_bad_output_times():
    setup = build("sod", resolution=64, smoothing="fixed")
    with pytest.raises(ValueError, match="output_times must be increasing and after t = 0.0"):
        run(setup.model, setup.state, setup.params, output_times=[0.0])
    with pytest.raises(ValueError, match="output_times must be increasing"):
        run(setup.model, setup.state, setup.params, output_times=[0.1, 0.05])


# ---------------------------------------------------------------------------------------
# The catalogue (docs/validation.md): every documented row is checked against behaviour.

import ast  # noqa: E402
import os  # noqa: E402

import jax.numpy as jnp  # noqa: E402

from jaxsph import validate  # noqa: E402

DOC = os.path.join(os.path.dirname(__file__), os.pardir, "docs", "validation.md")


def _doc_rows(section):
    text = open(DOC).read()
    part = text.split(section, 1)[1].split("\n## ", 1)[0]
    rows = []
    for line in part.splitlines():
        if line.startswith("| ") and not line.startswith("| scenes") and \
                not line.startswith("| where"):
            rows.append([c.strip().replace("\\|", "|") for c in line.strip("|").split(" | ")])
    return rows


def test_catalogue_is_up_to_date():
    assert open(DOC).read() == validate.catalogue_markdown(), \
        "regenerate: python -m jaxsph.validate > docs/validation.md"


PARAMETER_ROWS = _doc_rows("## Scene parameters")


@pytest.mark.parametrize("row", PARAMETER_ROWS, ids=lambda r: f"{r[1]}={r[4]}:{r[0][:12]}")
def test_documented_parameter_error(row):
    scenes, name, _, _, value, error = row
    value = ast.literal_eval(value.strip("`"))
    for scene in scenes.split(", "):
        with pytest.raises(ValueError) as info:
            validate.all_scenes()[scene].resolve({name.strip("`"): value})
        assert str(info.value) == error


def _state(n=20, **changes):
    fields = dict(position=np.linspace(-0.9, 0.9, n), velocity=np.zeros(n), mass=np.full(n, 0.1),
                  internal_energy=np.ones(n), smoothing_length=np.full(n, 0.2))
    fields.update(changes)
    return make_state(**fields)


def _run_with(params=None, state=None, **kwargs):
    setup = build("sod", resolution=64, smoothing="fixed")
    p = setup.params if params is None else params(setup.params)
    run(setup.model, setup.state if state is None else state, p,
        **{"output_times": [0.01], **kwargs})


def _set(params, group, key, value):
    return {**params, group: {**params[group], key: jnp.asarray(value)}}


def _bad_state_field(name, value):
    def trigger():
        s = _state()
        _run_with(state=s.replace(**{name: value}))
    return trigger


def _too_few_particles():
    setup = build("sod", resolution=16, smoothing="fixed")
    run(setup.model, setup.state, setup.params, output_times=[0.01])


def _resume_plain(tmp):
    from jaxsph import io, restart
    setup = build("sod", resolution=64, smoothing="fixed")
    io.write_snapshot(os.path.join(tmp, "plain.hdf5"), setup.state, box=setup.model.box)
    restart.resume(os.path.join(tmp, "plain.hdf5"))


def _prepare_full(tmp):
    from jaxsph import restart
    open(os.path.join(tmp, "errors.json"), "w").write("{}")
    restart.prepare_output_dir(tmp)


def _read_truncated(tmp):
    from jaxsph import io
    open(os.path.join(tmp, "t.hdf5"), "wb").write(b"\x89HDF\r\n\x1a\n" + b"\0" * 100)
    io.read_snapshot(os.path.join(tmp, "t.hdf5"))


def _read_other_code(tmp):
    import h5py

    from jaxsph import io
    with h5py.File(os.path.join(tmp, "o.hdf5"), "w") as f:
        f.create_group("Header").attrs["Time"] = 0.0
        f.create_group("PartType0")["Coordinates"] = np.zeros((3, 3))
    io.read_snapshot(os.path.join(tmp, "o.hdf5"))


TRIGGERS = {
    "gamma <= 1": lambda tmp: _run_with(lambda p: _set(p, "eos", "gamma", 1.0)),
    "C_CFL outside (0, 1]": lambda tmp: _run_with(lambda p: _set(p, "timestep", "cfl", 1.5)),
    "negative alpha": lambda tmp: _run_with(lambda p: _set(p, "viscosity", "alpha", -1.0)),
    "non-finite parameter": lambda tmp: _run_with(
        lambda p: _set(p, "viscosity", "beta", np.nan)),
    "missing gamma or cfl": lambda tmp: _run_with(lambda p: {**p, "eos": {}}),
    "negative pressure (u < 0) in the IC": lambda tmp: _bad_state_field(
        "internal_energy", jnp.ones(20).at[5].set(-1.0))(),
    "zero or negative mass (density) in the IC": lambda tmp: _bad_state_field(
        "mass", jnp.full(20, 0.1).at[0].set(-1.0))(),
    "h <= 0": lambda tmp: _bad_state_field(
        "smoothing_length", jnp.full(20, 0.2).at[3].set(0.0))(),
    "NaN / Inf in any field": lambda tmp: _bad_state_field(
        "velocity", jnp.zeros((20, 1)).at[7, 0].set(jnp.inf))(),
    "wrong shapes (velocity)": lambda tmp: _bad_state_field("velocity", jnp.zeros((20, 2)))(),
    "wrong shapes (per-particle field)": lambda tmp: _bad_state_field(
        "mass", jnp.full(19, 0.1))(),
    "position not [n, dim]": lambda tmp: _bad_state_field("position", jnp.zeros((20, 4)))(),
    "mixed dtypes": lambda tmp: _bad_state_field(
        "mass", jnp.full(20, 0.1, dtype=jnp.float32))(),
    "N too small for the kernel": lambda tmp: _too_few_particles(),
    "not increasing / not after t0": lambda tmp: _run_with(output_times=[0.0]),
    "negative or non-finite": lambda tmp: _run_with(dt_min=-1.0),
    "density <= 0": lambda tmp: validate.check_riemann_states((-1.0, 0, 1), (1, 0, 1), 1.4),
    "negative pressure": lambda tmp: validate.check_riemann_states((1, 0, 1), (1, 0, -0.1), 1.4),
    "snapshot without run metadata": _resume_plain,
    "folder holds a run": _prepare_full,
    "truncated / not HDF5": _read_truncated,
    "missing datasets": _read_other_code,
}


CHECK_ROWS = _doc_rows("## Python API and files")


@pytest.mark.parametrize("row", CHECK_ROWS, ids=lambda r: f"{r[0]}:{r[1]}")
def test_documented_check_error(row, tmp_path):
    where, condition, error = row
    trigger = TRIGGERS.get(condition)
    if where == "`check_riemann_states`" and condition == "gamma <= 1":
        def trigger(tmp):
            validate.check_riemann_states((1, 0, 1), (1, 0, 1), 1.0)
    assert trigger is not None, f"no test for catalogue row {row}"
    with pytest.raises(ValueError) as info:
        trigger(str(tmp_path))
    assert error.replace("`", "") in str(info.value).replace("`", "")


def test_traced_params_are_not_checked():
    import jax

    from jaxsph.validate import check_params

    def f(gamma):
        check_params({"eos": {"gamma": gamma}, "timestep": {"cfl": 0.3}})
        return gamma

    jax.jit(f)(1.4)
