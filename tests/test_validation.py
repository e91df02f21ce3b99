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
    with pytest.raises(ValueError, match="unknown parameter 'alhpa' .* valid parameters: "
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
