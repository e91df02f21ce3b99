"""Every neighbour search against brute force (SWIFT test27cells style).

The contract: after filtering a list's candidates with the pair criterion
r_ij < max(R_i, R_j) (R_i = radius, or radius * h_i / max(h) for a variable-h search),
the set of pairs equals the brute-force set exactly; the flat list is sorted by i, holds no
duplicates and is padded with n - 1 beyond its count; a capacity that is too small sets the sticky `did_overflow` and a
re-allocation then gives the exact set again.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph.neighbours import SEARCHES, Search, all_pairs, cell_list, get_search, sorted_1d, tree
from jaxsph.space import Box


def _displacements(x, box):
    d = x[:, None, :] - x[None, :, :]
    if box is not None and box.periodic:
        length = np.asarray(box.length)
        d = d - length * np.round(d / length)
    return np.sqrt(np.sum(d * d, axis=-1))


def brute_pairs(x, reach, box):
    """Set of (i, j), i != j, with r_ij < max(R_i, R_j); reach [n]."""
    x = np.asarray(x, np.float64)
    r = _displacements(x, box)
    m = r < np.maximum(reach[:, None], reach[None, :])
    np.fill_diagonal(m, False)
    i, j = np.nonzero(m)
    return set(zip(i.tolist(), j.tolist()))


def list_pairs(nbrs, x, reach, box):
    """Pairs of a flat list that satisfy the criterion; checks the layout (i sorted,
    indices in range, padding beyond `count`, no duplicate pair)."""
    i, j, count = np.asarray(nbrs.i), np.asarray(nbrs.j), int(nbrs.count)
    n = x.shape[0]
    assert 0 <= count <= i.shape[0], "count must fit the capacity"
    assert i.min() >= 0 and i.max() < n and j.min() >= 0 and j.max() < n, "indices in [0, n)"
    assert np.all(np.diff(i) >= 0), "i must be sorted"
    assert np.all(i[count:] == n - 1) and np.all(j[count:] == n - 1), "padding is n - 1"
    i, j = i[:count], j[:count]
    assert np.all(i != j), "a self pair is listed"
    assert len(set(zip(i.tolist(), j.tolist()))) == count, "a pair is listed twice"
    r = _displacements(np.asarray(x, np.float64), box)
    ok = r[i, j] < np.maximum(reach[i], reach[j])
    return set(zip(i[ok].tolist(), j[ok].tolist()))


def uniform(n, dim, seed=0, side=1.0):
    return np.random.default_rng(seed).uniform(0.0, side, (n, dim))


def evrard_like(n, dim=3, seed=1):
    """Positions with rho ~ 1/r in a unit ball (M(<r) ~ r^2 in 3D, r in 2D), h = 1.2 (m/rho)^(1/d)."""
    rng = np.random.default_rng(seed)
    u = rng.uniform(size=n)
    r = u ** 0.5 if dim == 3 else u
    direction = rng.normal(size=(n, dim))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    x = r[:, None] * direction
    rho = 1.0 / (2 * np.pi * np.maximum(r, 1e-4))
    h = 1.2 * (1.0 / n / rho) ** (1.0 / dim)
    return x, h


# --- uniform-radius searches -------------------------------------------------------

def test_all_pairs_matches_brute_force():
    x = uniform(300, 2)
    radius = 0.1
    nbrs = all_pairs().allocate(jnp.asarray(x), radius)
    reach = np.full(300, radius)
    assert list_pairs(nbrs, x, reach, None) == brute_pairs(x, reach, None)


@pytest.mark.parametrize("periodic", [True, False])
def test_sorted_1d_matches_brute_force(periodic):
    box = Box((-1.0,), (1.0,), periodic)
    x = np.sort(np.random.default_rng(2).uniform(-1, 1, (800, 1)), axis=0)
    radius = 0.02
    search = sorted_1d(box)
    nbrs = search.allocate(jnp.asarray(x), radius)
    reach = np.full(800, radius)
    assert not bool(nbrs.did_overflow)
    assert list_pairs(nbrs, x, reach, box) == brute_pairs(x, reach, box)
    # a moved state through the jitted update (rebuilt or reused) is still exact
    moved = x + np.random.default_rng(3).normal(0, 0.004, x.shape)
    if periodic:
        moved = -1 + np.mod(moved + 1, 2.0)
    new = jax.jit(search.update)(jnp.asarray(moved), radius, nbrs)
    assert not bool(new.did_overflow)
    assert list_pairs(new, moved, reach, box) == brute_pairs(moved, reach, box)


@pytest.mark.parametrize("dim", [2, 3])
def test_cell_list_periodic_matches_brute_force(dim):
    box = Box((0.0,) * dim, (1.0,) * dim, True)
    n = 600
    x = uniform(n, dim, seed=dim)
    radius = 0.12 if dim == 3 else 0.06
    nbrs = cell_list(box).allocate(jnp.asarray(x), radius)
    reach = np.full(n, radius)
    assert not bool(nbrs.did_overflow)
    assert list_pairs(nbrs, x, reach, box) == brute_pairs(x, reach, box)


# --- the tree: variable h ----------------------------------------------------------

@pytest.mark.parametrize("dim,periodic,profile", [
    (3, False, "evrard"), (3, True, "uniform"), (2, False, "evrard"), (2, True, "uniform")])
def test_tree_matches_brute_force(dim, periodic, profile):
    n = 1200 if dim == 3 else 800
    if profile == "evrard":
        x, h = evrard_like(n, dim)
        box = Box((-1.0,) * dim, (1.0,) * dim, False)
    else:
        x = uniform(n, dim, seed=4)
        # h spread of 10x, both gather (r < 2 h_i) and scatter (r < 2 h_j) partners matter
        h = np.exp(np.random.default_rng(5).uniform(np.log(0.01), np.log(0.1), n)) * (
            0.6 if dim == 3 else 0.4)
        box = Box((0.0,) * dim, (1.0,) * dim, True)
    radius = 2.0 * h.max()
    search = tree(box)
    nbrs = search.allocate(jnp.asarray(x), radius, smoothing_length=jnp.asarray(h))
    reach = 2.0 * h
    assert not bool(nbrs.did_overflow)
    want = brute_pairs(x, reach, box)
    assert list_pairs(nbrs, x, reach, box) == want
    if profile == "evrard":
        # the initial 1/r sphere has h ~ r^(1/3): h_max / h_min ~ N^(1/6), 2.8 here; the
        # 50x contrast of a collapsed core is test_tree_strong_h_contrast_...
        assert h.max() / h.min() > 2.5
    # O(pairs): the capacity is a small multiple of the true pair count (skin 1.2^3 x
    # head-room 1.25 x capacity bucket <= 2^(1/4) = 2.6 times), whatever the widest row
    assert nbrs.capacity <= 3.0 * len(want)
    # reused (skin) and rebuilt states through the jitted update stay exact
    update = jax.jit(lambda p, nb: search.update(p, radius, nb, smoothing_length=jnp.asarray(h)))
    rng = np.random.default_rng(6)
    for scale in (0.02, 0.3):
        moved = x + rng.normal(0, scale, x.shape) * h[:, None]
        if periodic:
            moved = np.mod(moved, 1.0)
        new = update(jnp.asarray(moved), nbrs)
        assert not bool(new.did_overflow)
        assert list_pairs(new, moved, reach, box) == brute_pairs(moved, reach, box)


def test_tree_strong_h_contrast_finds_scatter_partners():
    """h over 50x: a small-h particle next to a large-h one is its partner (r < 2 h_j)."""
    box = Box((0.0,) * 3, (1.0,) * 3, False)
    x = uniform(1200, 3, seed=7)
    h = 0.004 + 0.2 * x[:, 0] ** 3     # 0.004 .. 0.204
    search = tree(box)
    nbrs = search.allocate(jnp.asarray(x), 2 * h.max(), smoothing_length=jnp.asarray(h))
    want = brute_pairs(x, 2 * h, box)
    assert h.max() / h.min() > 50
    assert list_pairs(nbrs, x, 2 * h, box) == want
    # Work and memory follow the real pairs: the flat list holds a small multiple of the
    # pairs (skin and head-room), where rows of one width would hold n x the widest row.
    widest = max(np.bincount([i for i, _ in want], minlength=x.shape[0]))
    # (here 77,936 slots for 34,174 pairs; rows of the widest width: 1200 x 180 = 216,000)
    assert nbrs.capacity <= 3.0 * len(want)
    assert nbrs.capacity < 0.4 * x.shape[0] * widest


def test_auto_is_the_tree_in_2d_3d_and_the_window_in_1d():
    assert get_search("auto", Box((0.0,) * 3, (1.0,) * 3, True)).kind == "tree"
    assert get_search("auto", Box((0.0,) * 2, (1.0,) * 2, False)).kind == "tree"
    assert get_search("auto", Box((0.0,), (1.0,), True)).kind == "sorted_1d"


def test_tree_float32_matches_brute_force_away_from_the_boundary():
    box = Box((0.0,) * 3, (1.0,) * 3, True)
    x = uniform(800, 3, seed=8)
    h = np.full(800, 0.06)
    search = tree(box)
    nbrs = search.allocate(jnp.asarray(x, jnp.float32), 0.12,
                           smoothing_length=jnp.asarray(h, jnp.float32))
    assert nbrs.reference_position.dtype == jnp.float32
    # float32 rounding may flip pairs within ~1e-6 of r = R; compare the rest exactly
    r = _displacements(x, box)
    near = np.abs(r - 0.12) < 1e-5
    got = {p for p in list_pairs(nbrs, x, 2 * h, box) if not near[p]}
    want = {p for p in brute_pairs(x, 2 * h, box) if not near[p]}
    assert got == want


# --- overflow: flagged, sticky, fixed by re-allocation ------------------------------

def test_tree_overflow_is_flagged_and_reallocation_is_exact():
    box = Box((0.0,) * 3, (1.0,) * 3, True)
    n = 800
    x = uniform(n, 3, seed=9)
    h = np.full(n, 0.05)
    search = tree(box)
    nbrs = search.allocate(jnp.asarray(x), 0.1, smoothing_length=jnp.asarray(h))
    update = jax.jit(search.update)
    # h doubles: the fixed capacities (k and the tree's pair buffers) are far too small
    big = update(jnp.asarray(x), 0.2, nbrs, smoothing_length=jnp.asarray(2 * h))
    assert bool(big.did_overflow)
    # sticky: going back to the small h does not clear the flag
    back = update(jnp.asarray(x), 0.1, big, smoothing_length=jnp.asarray(h))
    assert bool(back.did_overflow)
    again = search.allocate(jnp.asarray(x), 0.2, smoothing_length=jnp.asarray(2 * h))
    assert not bool(again.did_overflow)
    reach = np.full(n, 0.2)
    assert list_pairs(again, x, reach, box) == brute_pairs(x, reach, box)


def test_reallocation_with_previous_never_shrinks_capacities():
    """After an overflow the run loop passes the old list as `previous`: the new list keeps
    at least its capacities (static shapes converge, no recompilation), and stays exact."""
    box = Box((0.0,) * 3, (1.0,) * 3, True)
    n = 800
    x = uniform(n, 3, seed=9)
    search = tree(box)
    wide = search.allocate(jnp.asarray(x), 0.2, smoothing_length=jnp.full(n, 0.1))
    narrow = search.allocate(jnp.asarray(x), 0.1, smoothing_length=jnp.full(n, 0.05),
                             previous=wide)
    assert narrow.capacity >= wide.capacity
    assert narrow.inner.levels == wide.inner.levels
    assert all(c >= o for c, o in zip(narrow.inner.level_capacity, wide.inner.level_capacity))
    reach = np.full(n, 0.1)
    assert list_pairs(narrow, x, reach, box) == brute_pairs(x, reach, box)
    box1 = Box((-1.0,), (1.0,), True)
    x1 = np.linspace(-1, 1, 400, endpoint=False)[:, None]
    s1 = sorted_1d(box1)
    wide1 = s1.allocate(jnp.asarray(x1), 0.08)
    assert s1.allocate(jnp.asarray(x1), 0.02, previous=wide1).capacity == wide1.capacity


def test_grown_capacity_buckets_and_grows_geometrically():
    """A fresh capacity is the wanted slots rounded up to a 2^(1/4) bucket; one that must
    grow past the old grows 1.25x more (or by a retry's larger head-room), so a count
    rising 1 % per re-allocation (a shock forming) changes the static shapes O(log) times,
    never overflows, and wastes at most 1.25 x 2^(1/4) of the wanted slots."""
    from jaxsph.neighbours.base import CAPACITY_GROWTH, grown_capacity
    for want in (1, 7, 100, 1000, 12345):
        cap = grown_capacity(want, 1.0)
        assert want <= cap <= 2.0**0.25 * want + 1
    assert grown_capacity(900, 1.0, old=1000) == 1000
    # a retry's head-room (grow 1.5 after an overflow) replaces the amortised 1.25x, it does
    # not compound with it (1.5 x 1.25 would give 2048 here)
    assert 1500 <= grown_capacity(1000, 1.0, old=1000, grow=1.5) <= 1.5 * 2.0**0.25 * 1000
    old, changes, count = None, 0, 1000.0
    for _ in range(232):                  # 1000 -> 10^4 in 1 % steps
        cap = grown_capacity(int(count), 1.3, old)
        assert 1.3 * int(count) <= cap <= 1.3 * CAPACITY_GROWTH * 2.0**0.25 * count + 1
        changes += old is not None and cap != old
        old, count = cap, count * 1.01
    assert changes <= 12                  # log(10) / log(1.25) = 10.3; one per step before


def test_tree_reallocations_with_slowly_growing_pairs_keep_their_shapes():
    """Re-allocating with `previous` as the pairs grow 3 % at a time (the run loop at each
    output of a forming shock) keeps the static shapes (capacities, level capacities) of
    the list for most steps, so the step is not recompiled each time; the lists are exact.
    (Before level capacities were grown geometrically: 8 distinct shapes in these 10.)"""
    box = Box((0.0,) * 3, (1.0,) * 3, True)
    n = 2000
    x = uniform(n, 3, seed=9)
    search = tree(box)
    nbrs, shapes = None, set()
    for step in range(10):
        h = np.full(n, 0.04 * 1.01**step)           # 3 % more pairs per step
        nbrs = search.allocate(jnp.asarray(x), 2 * h.max(), smoothing_length=jnp.asarray(h),
                               previous=nbrs)
        if step in (0, 9):          # exact at the first list and at the last, grown one
            assert list_pairs(nbrs, x, 2 * h, box) == brute_pairs(x, 2 * h, box)
        shapes.add((nbrs.capacity, nbrs.inner.levels, nbrs.inner.level_capacity,
                    nbrs.inner.chunk))
    assert len(shapes) <= 3


def test_sorted_1d_window_grows_geometrically_and_stays_exact():
    """The sorted_1d window is a static capacity sized by `grown_capacity` as the pair
    slots are: re-allocated with `previous` while the widest one-sided count rises 3 % at a
    time (a rarefaction's low-density particles reaching into the dense gas), it keeps its
    width for most steps, is never narrower than before, and the lists stay exact. (With
    the window sized to each count without buckets: 9 widths in these 20 lists, 3 now.)"""
    box = Box((-1.0,), (1.0,), True)
    n = 400
    x = np.linspace(-1, 1, n, endpoint=False)[:, None]
    search = sorted_1d(box)
    nbrs, widths = None, []
    for step in range(20):
        radius = 0.04 * 1.03**step
        nbrs = search.allocate(jnp.asarray(x), radius, previous=nbrs)
        assert not bool(nbrs.did_overflow)
        reach = np.full(n, radius)
        assert list_pairs(nbrs, x, reach, box) == brute_pairs(x, reach, box)
        widths.append(nbrs.inner.w)
    assert widths == sorted(widths)
    assert len(set(widths)) <= 4


def test_sorted_1d_overflow_is_flagged():
    box = Box((-1.0,), (1.0,), True)
    x = np.linspace(-1, 1, 400, endpoint=False)[:, None]
    search = sorted_1d(box)
    nbrs = search.allocate(jnp.asarray(x), 0.02)
    grown = jax.jit(search.update)(jnp.asarray(x), 0.08, nbrs)
    assert bool(grown.did_overflow)
    again = search.allocate(jnp.asarray(x), 0.08)
    reach = np.full(400, 0.08)
    assert not bool(again.did_overflow)
    assert list_pairs(again, x, reach, box) == brute_pairs(x, reach, box)


def test_cell_list_overflow_is_flagged():
    box = Box((0.0,) * 2, (1.0,) * 2, True)
    x = uniform(400, 2, seed=10)
    search = cell_list(box)
    nbrs = search.allocate(jnp.asarray(x), 0.05)
    grown = jax.jit(search.update)(jnp.asarray(x), 0.1, nbrs)
    assert bool(grown.did_overflow)
    again = search.allocate(jnp.asarray(x), 0.1)
    reach = np.full(400, 0.1)
    assert list_pairs(again, x, reach, box) == brute_pairs(x, reach, box)


# --- contract and bad input ---------------------------------------------------------

def test_update_h_passes_smoothing_length_only_to_variable_h_searches():
    box = Box((0.0,) * 2, (1.0,) * 2, True)
    x = jnp.asarray(uniform(300, 2, seed=11))
    h = jnp.full(300, 0.03)
    assert tree(box).variable_h and not cell_list(box).variable_h
    assert "tree" in SEARCHES and get_search("tree", box).kind == "tree"
    cells = cell_list(box)
    nbrs = cells.allocate_h(x, 0.06, h)           # must not pass h to jax-md
    nbrs = cells.update_h(x, 0.06, nbrs, h)
    assert not bool(nbrs.did_overflow)
    legacy = Search("legacy", all_pairs().allocate, all_pairs().update)
    assert not legacy.variable_h
    legacy.update_h(x, 0.06, legacy.allocate_h(x, 0.06, h), h)


def test_tree_bad_input_messages():
    with pytest.raises(ValueError, match="tree needs dim 2 or 3"):
        tree(Box((0.0,), (1.0,), True))
    with pytest.raises(ValueError, match="block_size must be a power of two"):
        tree(Box((0.0,) * 2, (1.0,) * 2, True), block_size=12)
    with pytest.raises(ValueError, match="skin must be >= 0"):
        tree(Box((0.0,) * 2, (1.0,) * 2, True), skin=-0.1)
    search = tree(Box((0.0,) * 2, (1.0,) * 2, True))
    x = jnp.asarray(uniform(50, 2))
    with pytest.raises(ValueError, match=r"smoothing_length must have shape \[50\]"):
        search.allocate(x, 0.1, smoothing_length=jnp.ones(49))
    with pytest.raises(ValueError, match=r"position must have shape \[n, 2\]"):
        search.allocate(jnp.ones((50, 3)), 0.1)
    with pytest.raises(ValueError, match="exceeds half the periodic box"):
        search.allocate(x, 0.45)
    with pytest.raises(ValueError, match="radius must be > 0"):
        search.allocate(x, 0.0)
    with pytest.raises(ValueError, match="unknown neighbour search 'kd'.*tree"):
        get_search("kd", Box((0.0,) * 2, (1.0,) * 2, True))


@pytest.mark.parametrize("kind", ["tree", "sorted_1d"])
def test_nan_reference_positions_force_a_rebuild(kind):
    """Regression (Evrard N = 1024, t = 1.9): a list whose reference positions are NaN (built
    from a garbage state) must go stale and be rebuilt, not be reused forever."""
    if kind == "tree":
        box = Box((0.0,) * 3, (1.0,) * 3, True)
        x = uniform(500, 3, seed=3)
        search, radius = tree(box), 0.15
    else:
        box = Box((-1.0,), (1.0,), True)
        x = np.linspace(-1, 1, 400, endpoint=False)[:, None]
        search, radius = sorted_1d(box), 0.02
    good = search.allocate(jnp.asarray(x), radius)
    poisoned = good.replace(reference_position=jnp.full_like(good.reference_position, jnp.nan),
                            i=jnp.full_like(good.i, x.shape[0] - 1),
                            j=jnp.full_like(good.j, x.shape[0] - 1),
                            count=jnp.asarray(0, jnp.int32))
    rebuilt = jax.jit(search.update)(jnp.asarray(x), radius, poisoned)
    reach = np.full(x.shape[0], radius)
    assert list_pairs(rebuilt, x, reach, box) == brute_pairs(x, reach, box)


@pytest.mark.parametrize("case", ["sod", "lattice"])
def test_compacted_subsets_give_the_full_lists_rates_bit_for_bit(case):
    """evaluate compacts the candidates into the pairs inside the gather radius (density)
    and inside the kernel support (forces): the dropped pairs add exact zeros, so the
    density, h, forces and dt equal those over every candidate to the last bit (the switch's
    rate to 4 ulp, see below), with far fewer slots computed."""
    import dataclasses

    from jaxsph.model import evaluate
    from jaxsph.scenes import build
    if case == "sod":
        setup = build("sod", resolution=64)
        model, state, params = setup.model, setup.state, setup.params
    else:
        from jaxsph.kernels import get_kernel
        from jaxsph.scenes.common import hydro_model, hydro_parameters, hydro_params, hydro_state
        from jaxsph.state import make_state
        m = 8
        axis = (np.arange(m) + 0.5) / m
        x = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
        v = np.random.default_rng(0).normal(0.0, 0.3, x.shape)
        config = {p.name: p.default for p in hydro_parameters(
            gamma=5 / 3, switch="cullen-dehnen", searches=("auto", "tree"))}
        box = Box((0.0,) * 3, (1.0,) * 3, True)
        model = hydro_model(config, box)
        state = hydro_state(config, make_state(x, v, 1.0 / m**3, 1.0, 1.2 / m))
        params = hydro_params(config)
        assert get_kernel("cubic", 3) == model.kernel
    nbrs = model.allocate(state, compact=True)    # Sod: below COMPACT_MIN_SLOTS
    assert nbrs.force_capacity < nbrs.gather_capacity <= nbrs.capacity
    full = dataclasses.replace(nbrs, gather_capacity=None, force_capacity=None)
    fn = jax.jit(lambda s, nb: evaluate(model, s, nb, params))
    a, b = fn(state, nbrs), fn(state, full)
    for x_, y_ in [(a[0].acceleration, b[0].acceleration), (a[0].energy_rate, b[0].energy_rate),
                   (a[1].density, b[1].density), (a[1].smoothing_length, b[1].smoothing_length),
                   (a[2], b[2])]:
        np.testing.assert_array_equal(np.asarray(x_), np.asarray(y_))
    # The switch's rate (d alpha/dt from div v and |curl v|): on an AVX-512 CPU (2026-12-25)
    # 40 of the lattice's 512 values differ by one ulp, because div v and |curl v| do
    # (20 and 18 particles) while the forces, density and h above stay bit for bit. The
    # pair sums add the same terms in the same order either way (Pairs.select); the
    # per-pair products m_j v_ij . grad W are emitted by XLA inside two different fused
    # programs, whose rounding (an FMA or not) may differ. At most 4 ulp here.
    for k in a[0].extra:
        x_, y_ = np.asarray(a[0].extra[k]), np.asarray(b[0].extra[k])
        ulp = np.spacing(np.max(np.abs(y_)))
        assert np.max(np.abs(x_ - y_)) <= 4 * ulp, (k, np.max(np.abs(x_ - y_)) / ulp)
    assert not bool(a[3].did_overflow)
    # A force subset too small for the pairs is flagged, never truncated silently.
    tight = dataclasses.replace(nbrs, force_capacity=nbrs.force_capacity // 2)
    assert bool(fn(state, tight)[3].did_overflow)
