"""Checks of user input that run on the host before anything is compiled."""

from __future__ import annotations

import numpy as np


def check_state(state) -> None:
    """Raise ValueError naming the first problem with an initial state.

    Checks shapes ([n, dim] position and velocity, [n] per-particle fields), finiteness of
    every field, mass > 0, smoothing_length > 0 and internal_energy >= 0.
    """
    position = np.asarray(state.position)
    if position.ndim != 2 or position.shape[1] not in (1, 2, 3):
        raise ValueError(f"position must have shape [n, dim] with dim 1, 2 or 3, "
                         f"got {position.shape}")
    n = position.shape[0]
    if n < 1:
        raise ValueError("the state holds no particles")
    if np.shape(state.velocity) != position.shape:
        raise ValueError(f"velocity must have the shape of position {position.shape}, "
                         f"got {np.shape(state.velocity)}")
    for name in ("mass", "internal_energy", "smoothing_length"):
        if np.shape(getattr(state, name)) != (n,):
            raise ValueError(f"{name} must have shape [n] = ({n},), "
                             f"got {np.shape(getattr(state, name))}")
    fields = {"position": position, "velocity": state.velocity, "mass": state.mass,
              "internal_energy": state.internal_energy,
              "smoothing_length": state.smoothing_length, "time": state.time,
              **{f"extra[{k}]": v for k, v in state.extra.items()}}
    for name, value in fields.items():
        value = np.asarray(value)
        bad = ~np.isfinite(value)
        if bad.any():
            ids = np.flatnonzero(bad.reshape(bad.shape[0], -1).any(axis=1)) if value.ndim else []
            raise ValueError(f"initial {name} is not finite (NaN or Inf) for particle IDs "
                             f"{list(map(int, ids[:10]))}; every value must be a finite number")
    for name, strict in (("mass", True), ("smoothing_length", True), ("internal_energy", False)):
        value = np.asarray(getattr(state, name))
        bad = value <= 0 if strict else value < 0
        if bad.any():
            ids = np.flatnonzero(bad)
            rule = "> 0" if strict else ">= 0"
            raise ValueError(f"{name} must be {rule}; particle IDs {ids[:10].tolist()} have "
                             f"{float(value[ids[0]])!r}")
