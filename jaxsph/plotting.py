"""Figures: 1D profiles (density, velocity, pressure, internal energy) against the exact solution."""

from __future__ import annotations

import numpy as np

from jaxsph.analysis import FIELDS, simulated_profiles

LABELS = {"density": r"$\rho$", "velocity": "$v$", "pressure": "$P$",
          "internal_energy": "$u$"}


def plot_profiles(snapshots, exact_fn, path=None, *, region=None, title=None, xlim=None):
    """Particles (dots) vs exact solution (line), one row per snapshot, four columns.

    Args:
      snapshots: list of (state, fields) of 1D runs.
      exact_fn: exact(x [m], t) -> dict of profiles, or None.
      path: PNG file to write (None: return the figure only).
      region: (low, high) shaded as the compared region.
    Returns:
      The matplotlib Figure.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    rows = len(snapshots)
    fig, axes = plt.subplots(rows, 4, figsize=(14, 3.0 * rows), squeeze=False)
    for row, (state, fields) in enumerate(snapshots):
        sim = simulated_profiles(state, fields)
        t = float(state.time)
        lo, hi = xlim or (sim["x"].min(), sim["x"].max())
        # The exact solution holds only where the problem's own waves are (e.g. not
        # beyond the second interface of a periodic tube): draw it inside `region`.
        glo, ghi = region if region is not None else (lo, hi)
        grid = np.linspace(glo, ghi, 2000)
        ref = exact_fn(grid, t) if exact_fn is not None else None
        for col, name in enumerate(FIELDS):
            ax = axes[row, col]
            ax.plot(sim["x"], sim[name], ".", ms=2.5, color="C0", label="jaxsph")
            if ref is not None:
                ax.plot(grid, np.asarray(ref[name]), "-", lw=1.0, color="k", label="exact")
            if region is not None:
                ax.axvspan(region[0], region[1], color="0.92", zorder=-1)
            ax.set_xlim(lo, hi)
            ax.set_title(f"{LABELS[name]}  t = {t:.4g}", fontsize=10)
            if row == rows - 1:
                ax.set_xlabel("x")
        axes[0, 0].legend(fontsize=8, loc="best")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
        plt.close(fig)
    return fig
