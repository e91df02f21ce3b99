"""Snapshots opened by the ecosystem's readers, with no arguments: swiftsimio and yt (its
SWIFT frontend) read positions, velocities, masses, densities, internal energies and
smoothing lengths back equal to the written values, in the written units; yt projects
an Evrard snapshot and the projection holds the sphere's mass where the sphere is.

yt 4.4's SWIFT frontend calls int()/float() on SWIFT's length-1 Header and Units arrays
(also on SWIFT's own files), which NumPy >= 2.4 refuses (TypeError); swiftsimio requires
those arrays. The yt tests xfail on exactly that error and run in full with NumPy < 2.4
(experiments/results/ecosystem.md records such a run).
"""

import math

import h5py
import numpy as np
import pytest

from jaxsph import io, units
from jaxsph.kernels import get_kernel
from jaxsph.scenes import build
from jaxsph.simulate import make_fields

swiftsimio = pytest.importorskip("swiftsimio")
unyt = pytest.importorskip("unyt")

U = units.GRAVITY_UNITS


def _write(tmp_path_factory, name, **kw):
    setup = build(name, **kw)
    # A time other than 0 and non-zero velocities, so that their units are tested too.
    setup.state = setup.state.replace(time=setup.state.time + 0.125,
                                      velocity=0.25 * setup.state.position + 0.5)
    nbrs = setup.model.allocate(setup.state)
    fields, _ = make_fields(setup.model)(setup.state, nbrs, setup.params)
    path = tmp_path_factory.mktemp(name) / "snapshot_000.hdf5"
    io.write_snapshot(path, setup.state, fields, box=setup.model.box, kernel=setup.model.kernel,
                      gamma=float(setup.params["eos"]["gamma"]), meta={"scene": name})
    return path, setup, fields


@pytest.fixture(scope="module")
def sod(tmp_path_factory):
    return _write(tmp_path_factory, "sod", resolution=64, smoothing="fixed")


@pytest.fixture(scope="module")
def evrard(tmp_path_factory):
    return _write(tmp_path_factory, "evrard", n=300, neighbours="all_pairs")


def _expected(path, setup, fields):
    """What a reader must see: file coordinates (code + offset), SWIFT h, cgs factors."""
    _, info = io.read_snapshot(path)
    dim = setup.state.dim
    with h5py.File(path, "r") as f:
        offset = f["jaxsph"].attrs["CoordinateOffset"]
    x = np.zeros((setup.state.n, 3)) - offset
    x[:, :dim] = np.asarray(setup.state.position) - offset[:dim]
    if info["periodic"]:
        x[:, :dim] = np.mod(x[:, :dim], info["box_size"])
    v = np.zeros((setup.state.n, 3))
    v[:, :dim] = np.asarray(setup.state.velocity)
    kernel = setup.model.kernel
    h = np.asarray(setup.state.smoothing_length) * kernel.support / units.KERNEL_GAMMA[
        kernel.name][dim]
    return {"coordinates": (x, "cm", U.length_cgs), "velocities": (v, "cm/s",
                                                                  U.length_cgs / U.time_cgs),
            "masses": (np.asarray(setup.state.mass), "g", U.mass_cgs),
            "internal_energies": (np.asarray(setup.state.internal_energy), "cm**2/s**2",
                                  (U.length_cgs / U.time_cgs) ** 2),
            "densities": (np.asarray(fields.density), "g/cm**3",
                          U.mass_cgs / U.length_cgs ** 3),
            "pressures": (np.asarray(fields.pressure), "g/(cm*s**2)",
                          U.mass_cgs / U.length_cgs / U.time_cgs ** 2),
            "smoothing_lengths": (h, "cm", U.length_cgs)}


@pytest.mark.parametrize("scene", ["sod", "evrard"])
def test_swiftsimio_reads_values_and_units(scene, request):
    path, setup, fields = request.getfixturevalue(scene)
    data = swiftsimio.load(str(path))
    assert data.metadata.dimension == setup.state.dim
    # swiftsimio rounds each code unit to 5 significant figures of the nearest named unit
    # (metadata/unit/unit_types.find_nearest_base_unit: U_t = 4.7148 Myr): cgs values
    # agree to that rounding; the numbers in code units agree exactly.
    unit_rtol = 2e-5
    assert float(data.metadata.time.to("s").value) == pytest.approx(
        float(setup.state.time) * U.time_cgs, rel=unit_rtol)
    assert float(data.metadata.time.value) == float(setup.state.time)
    _, info = io.read_snapshot(path)
    np.testing.assert_allclose(data.metadata.boxsize.to("cm").value[:setup.state.dim],
                               info["box_size"] * U.length_cgs, rtol=unit_rtol)
    for name, (values, unit, factor) in _expected(path, setup, fields).items():
        read = getattr(data.gas, name)
        assert read is not None, name
        # Same numbers in code units, and the right physical unit.
        np.testing.assert_allclose(np.asarray(read.value), values, rtol=1e-14, atol=1e-14,
                                   err_msg=name)
        np.testing.assert_allclose(read.to(unit).value, values * factor, rtol=unit_rtol,
                                   err_msg=name)


def _yt_load(path):
    yt = pytest.importorskip("yt")
    try:
        return yt, yt.load(str(path))
    except TypeError as err:
        if "0-dimensional arrays" in str(err) and np.lib.NumpyVersion(np.__version__) >= "2.4.0":
            pytest.xfail("yt's SWIFT frontend calls int()/float() on SWIFT's length-1 "
                         f"Header/Units arrays; NumPy {np.__version__} refuses: {err}")
        raise


YT_1D = ("yt 4.4's SWIFT frontend sets a periodicity list of length Dimension and its "
         "particle index reads three entries: every 1D/2D SWIFT file stops with IndexError "
         "in ParticleBitmap")


@pytest.mark.parametrize("scene", [
    pytest.param("sod", marks=pytest.mark.xfail(raises=IndexError, strict=True, reason=YT_1D)),
    "evrard"])
def test_yt_reads_values_and_units(scene, request):
    path, setup, fields = request.getfixturevalue(scene)
    yt, ds = _yt_load(path)
    assert type(ds).__name__ == "SwiftDataset"
    assert ds.dimensionality == setup.state.dim
    assert float(ds.current_time.to("s")) == pytest.approx(float(setup.state.time) * U.time_cgs,
                                                           rel=1e-14)
    ad = ds.all_data()
    ids = np.asarray(ad["PartType0", "ParticleIDs"]).astype(int)
    expected = _expected(path, setup, fields)
    names = {"coordinates": "Coordinates", "velocities": "Velocities", "masses": "Mass",
             "internal_energies": "InternalEnergies", "densities": "Densities",
             "smoothing_lengths": "SmoothingLengths"}
    for key, field in names.items():
        values, unit, factor = expected[key]
        read = ad["PartType0", field]
        np.testing.assert_allclose(read.to(unit).value, values[ids] * factor, rtol=1e-12,
                                   err_msg=field)
    np.testing.assert_allclose(ad["gas", "density"].to("g/cm**3").value,
                               expected["densities"][0][ids] * expected["densities"][2],
                               rtol=1e-12)


def test_yt_projection_of_evrard_holds_the_sphere(evrard):
    """yt's SPH projection of the density along z: its integral over the image is the
    sphere's mass (1 in code units; the image covers the whole box) to 2 %, and the
    column density falls outwards as the Evrard profile's, Sigma(R) = (M / pi R0^2)
    asinh(sqrt(R0^2 - R^2) / R) for rho = M / (2 pi R0^2 r): Sigma(0.3) / Sigma(0.6) within
    15 % of the exact 2.36 (N = 300 lattice particles, spacing ~0.24, h ~ 0.2)."""
    path, setup, _ = evrard
    yt, ds = _yt_load(path)
    width = float(ds.domain_width[0].to("code_length"))
    prj = ds.proj(("gas", "density"), "z")
    res = 256
    frb = prj.to_frb((width, "code_length"), res, center=ds.domain_center)
    sigma = frb["gas", "density"].to("code_mass/code_length**2").value
    pixel = (width / res) ** 2
    assert sigma.sum() * pixel == pytest.approx(float(np.sum(setup.state.mass)), rel=0.02)
    _, info = io.read_snapshot(path)
    centre = -info["coordinate_offset"]                 # the code's origin in file coordinates
    grid = (np.arange(res) + 0.5) * width / res
    gx, gy = np.meshgrid(grid, grid, indexing="xy")
    radius = np.hypot(gx - centre[0], gy - centre[1])

    def ring(r, dr=0.05):
        return sigma.T[np.abs(radius - r) < dr].mean()   # frb arrays are [y, x]

    def exact(r):
        return math.asinh(math.sqrt(1 - r * r) / r) / math.pi

    assert ring(0.3) / ring(0.6) == pytest.approx(exact(0.3) / exact(0.6), rel=0.15)


def test_kernel_gamma_is_twice_the_standard_deviation():
    """Dehnen & Aly 2012 sec. 2.3 / SWIFT kernel_hydro.h: gamma_K = H / (2 sigma), sigma^2 the
    kernel's variance per axis; recomputed from jaxsph's normalised kernels."""
    from jaxsph import kernels

    for name, by_dim in units.KERNEL_GAMMA.items():
        for dim, gamma in by_dim.items():
            k = get_kernel(name, dim)
            q = np.linspace(0.0, k.support, 200_001)
            f, sigma_d = kernels._KERNELS[name][1][dim]
            w = np.asarray(f(q)) * sigma_d * {1: 2.0, 2: 2 * math.pi, 3: 4 * math.pi}[dim] \
                * q ** (dim - 1)
            var = np.trapezoid(q * q * w, q) / dim / np.trapezoid(w, q)
            assert k.support / (2 * math.sqrt(var)) == pytest.approx(gamma, abs=2e-6), (name, dim)


def test_gravity_units_make_g_one():
    assert U.gravitational_constant == pytest.approx(1.0, rel=1e-12)
    assert U.time_cgs / (3.15576e13) == pytest.approx(4.714, rel=1e-3)      # Myr
    assert unyt.unyt_quantity(U.mass_cgs, "g").to("Msun").value == pytest.approx(1e10, rel=1e-4)
    with pytest.raises(ValueError, match="must be > 0"):
        units.gravity_units(length_cgs=-1.0)


@pytest.fixture(scope="module")
def gas_and_dark_matter(tmp_path_factory):
    """Evrard gas (300) with 200 dark-matter and 50 star particles (PartType0, 1, 4)."""
    from jaxsph.state import particles

    setup = build("evrard", n=300, neighbours="all_pairs")
    rng = np.random.default_rng(0)
    state = particles(gas=setup.state,
                      dark_matter=(rng.normal(scale=0.4, size=(200, 3)),
                                   rng.normal(size=(200, 3)), 1e-3),
                      stars=(rng.normal(scale=0.2, size=(50, 3)), np.zeros((50, 3)), 2e-3))
    nbrs = setup.model.allocate(state)
    fields, _ = make_fields(setup.model)(state, nbrs, setup.params)
    path = tmp_path_factory.mktemp("typed") / "snapshot_000.hdf5"
    io.write_snapshot(path, state, fields, box=setup.model.box, kernel=setup.model.kernel)
    return path, state


def test_swiftsimio_reads_every_particle_type(gas_and_dark_matter):
    """swiftsimio finds gas, dark matter and stars with their counts and exact values."""
    path, state = gas_and_dark_matter
    data = swiftsimio.load(str(path))
    with h5py.File(path, "r") as f:
        offset = f["jaxsph"].attrs["CoordinateOffset"]
    x = np.asarray(state.position) - offset
    for group, rows in (("gas", slice(0, 300)), ("dark_matter", slice(300, 500)),
                        ("stars", slice(500, 550))):
        part = getattr(data, group)
        np.testing.assert_allclose(part.coordinates.value, x[rows], rtol=1e-14, atol=1e-14)
        np.testing.assert_array_equal(part.masses.value, np.asarray(state.mass)[rows])
        np.testing.assert_array_equal(part.particle_ids.value, np.arange(550)[rows])
    assert data.metadata.n_dark_matter == 200 and data.metadata.n_stars == 50


def test_yt_reads_every_particle_type(gas_and_dark_matter):
    path, state = gas_and_dark_matter
    yt, ds = _yt_load(path)
    ad = ds.all_data()
    for ptype, rows in (("PartType0", slice(0, 300)), ("PartType1", slice(300, 500)),
                        ("PartType4", slice(500, 550))):
        ids = np.asarray(ad[ptype, "ParticleIDs"]).astype(int)
        np.testing.assert_array_equal(np.sort(ids), np.arange(550)[rows])
        np.testing.assert_allclose(ad[ptype, "Mass"].to("code_mass").value,
                                   np.asarray(state.mass)[ids], rtol=1e-12)


def test_readers_open_a_multi_file_set_through_its_virtual_file(gas_and_dark_matter, tmp_path):
    """A 3-file set: swiftsimio (and yt) open its virtual file snapshot_000.hdf5 as the
    whole snapshot (every type, every particle, values by ID equal to the single file's);
    one file of the set alone is a partial snapshot holding only its own rows (swiftsimio
    flags it partial; yt's SWIFT frontend reads one file)."""
    path, state = gas_and_dark_matter
    io.write_snapshot(tmp_path / "snapshot_000.hdf5", state, files=3)
    single = swiftsimio.load(str(path))
    whole = swiftsimio.load(str(tmp_path / "snapshot_000.hdf5"))
    assert not whole.metadata.partial_snapshot
    for group in ("gas", "dark_matter", "stars"):
        a, b = getattr(single, group), getattr(whole, group)
        order = np.argsort(b.particle_ids.value)
        np.testing.assert_array_equal(b.particle_ids.value[order], a.particle_ids.value)
        np.testing.assert_array_equal(b.masses.value[order], a.masses.value)
        np.testing.assert_array_equal(b.velocities.value[order], a.velocities.value)
        assert b.masses.units == a.masses.units
    one = swiftsimio.load(str(tmp_path / "snapshot_000.1.hdf5"))
    with h5py.File(tmp_path / "snapshot_000.1.hdf5", "r") as f:
        own = f["Header"].attrs["NumPart_ThisFile"]
    assert one.metadata.partial_snapshot and len(one.gas.masses) == own[0] < 300
    yt, ds = _yt_load(tmp_path / "snapshot_000.hdf5")
    ad = ds.all_data()
    for ptype, count in (("PartType0", 300), ("PartType1", 200), ("PartType4", 50)):
        ids = np.asarray(ad[ptype, "ParticleIDs"]).astype(int)
        assert len(ids) == count
        np.testing.assert_allclose(ad[ptype, "Mass"].to("code_mass").value,
                                   np.asarray(state.mass)[ids], rtol=1e-12)
