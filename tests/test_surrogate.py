"""The tabulated surrogate: its slow twin (direct Cantera), the file, the build, the CLI."""

from __future__ import annotations

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import last_json, main_rc

import surrogate
from campaigns.cli import main
from surrogate import chemistry
from surrogate.build import TableBuildError, build_table
from surrogate.certificate import TOLERANCE, sample_points, violations, with_certificate
from surrogate.table import GridSpec, Table, TableError, _digest, default_table, load_table

TINY = GridSpec(phi_min=0.6, phi_max=1.4, n_phi=5, n_T2=3, n_p4=3)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A tiny real table built by two loky worker processes, saved to disk."""
    t = build_table(TINY, jobs=2, progress=False, certify_points=30, certify_seed=3)
    path = tmp_path_factory.mktemp("tiny") / "tiny.npz"
    t.save(path)
    return t, path


# --- the slow twin: shipped table vs direct Cantera -------------------------------------------
def test_shipped_table_meets_tolerance_on_held_out_points(table):
    q = sample_points(table.spec, 400, seed=2718)
    ref = chemistry.cantera_equilibrium(q[:, 0], q[:, 1], q[:, 2])
    got = table.lookup(q[:, 0], q[:, 1], q[:, 2])
    assert not np.any(np.asarray(got.clamped))
    for name in ("T_eq", "gamma", "R"):
        rel = np.abs(np.asarray(getattr(got, name)) - ref[name]) / ref[name]
        assert rel.max() <= 1e-4, (name, rel.max())
    x = ref["X_CO"]
    d = np.abs(np.asarray(got.X_CO) - x)
    big = x >= 1e-4
    assert big.sum() > 100 and (~big).sum() > 5  # both regimes are exercised
    assert (d[big] / x[big]).max() <= 1e-3
    assert d[~big].max() <= 1e-7
    # and the stored certificate says the same, on more points
    cert = table.certificate
    assert cert["points"] >= 300 and not violations(cert, table.provenance["tolerance"])


def test_shipped_table_provenance(table):
    prov = table.provenance
    assert prov["species"] == list(chemistry.SKEL20)
    assert prov["cantera_version"] and prov["fuel"] == "C4H6" and "O2" in prov["air"]
    assert prov["build_duration_s"] > 0 and prov["built_at"]
    assert prov["failures"]["failed_count"] == 0
    assert math.isclose(table.f_stoich, chemistry.f_stoich(), rel_tol=1e-12)
    s = table.spec
    assert (s.phi_min, s.phi_max, s.T2_min, s.T2_max, s.p4_min, s.p4_max) == (
        0.3, 2.0, 500.0, 1000.0, 3e3, 150e3)
    assert default_table() is default_table()  # cached


def test_lookup_reproduces_nodes(table):
    """At grid nodes the interpolant equals the stored Cantera values (to rounding)."""
    phi, T, p = table.spec.nodes()
    g = table.spec.ghosts
    i, j, k = 10 + g[0], 7 + g[1], 5 + g[2]
    ref = chemistry.cantera_equilibrium(phi[i], T[j], p[k])
    got = table.lookup(phi[i], T[j], p[k])
    for name in ("T_eq", "gamma", "R", "X_CO"):
        assert float(getattr(got, name)) == pytest.approx(float(ref[name]), rel=1e-11)


# --- the slow twin of the lookup algorithm: corner-by-corner NumPy interpolation --------------
def _reference_lookup(table, phi_G, T_2, p_4):
    """The tensor-product interpolant written out per query and per stencil corner, straight
    from the grid (no cell layout, no single gather): Catmull-Rom or linear weights per axis."""
    spec = table.spec
    grid = table.grid_values()
    bounds = spec.transformed_bounds()
    n_dom = (spec.n_phi, spec.n_T2, spec.n_p4)
    out = np.empty((len(phi_G), 4))
    for q, (a, b, c) in enumerate(zip(phi_G, T_2, p_4, strict=True)):
        x = (float(spec.s_phi(np.clip(a, spec.phi_min, spec.phi_max))),
             float(np.clip(b, spec.T2_min, spec.T2_max)),
             math.log(np.clip(c, spec.p4_min, spec.p4_max)))
        starts, weights = [], []
        for xi, (lo, hi), n, order in zip(x, bounds, n_dom, spec.orders, strict=True):
            u = (xi - lo) / ((hi - lo) / (n - 1))
            i = int(min(max(math.floor(u), 0), n - 2))
            t = u - i
            if order == 2:
                w = [1 - t, t]
            else:  # Catmull-Rom
                w = [0.5 * (-t**3 + 2 * t**2 - t), 0.5 * (3 * t**3 - 5 * t**2 + 2),
                     0.5 * (-3 * t**3 + 4 * t**2 + t), 0.5 * (t**3 - t**2)]
            starts.append(i)
            weights.append(w)
        acc = np.zeros(4)
        for da, wa in enumerate(weights[0]):
            for db, wb in enumerate(weights[1]):
                for dc, wc in enumerate(weights[2]):
                    acc += wa * wb * wc * grid[starts[0] + da, starts[1] + db, starts[2] + dc]
        out[q] = acc
    return out


@pytest.mark.parametrize("method", sorted(surrogate.table.METHODS))
def test_one_gather_lookup_equals_corner_by_corner_twin(method, table):
    """The lookup (cell layout, one gather per query) equals the plain per-corner sum for every
    interpolation method, inside the grid, on its faces and clamped outside. Tolerance 1e-12
    relative: only the order of the 16-64 products of the sum differs."""
    rng = np.random.default_rng(7)
    if method == "cubic-phi":
        t = table  # the shipped table itself
    else:  # any values will do: this checks the interpolation algebra, not the chemistry
        spec = GridSpec(n_phi=13, n_T2=6, n_p4=5, method=method)
        t = Table(values=jnp.asarray(rng.uniform(0.5, 2.0, (math.prod(spec.shape), 4))),
                  spec=spec, f_stoich=0.07)
    s = t.spec
    n = 300
    phi = rng.uniform(s.phi_min - 0.1, s.phi_max + 0.1, n)
    T = rng.uniform(s.T2_min - 20, s.T2_max + 20, n)
    p = np.exp(rng.uniform(np.log(s.p4_min) - 0.1, np.log(s.p4_max) + 0.1, n))
    phi[:3], T[3:6], p[6:9] = s.phi_max, s.T2_min, s.p4_max  # exactly on faces
    got = t.lookup(phi, T, p)
    ref = _reference_lookup(t, phi, T, p)
    np.testing.assert_allclose(np.asarray(got.T_eq), ref[:, 0], rtol=1e-12)
    np.testing.assert_allclose(np.asarray(got.gamma), ref[:, 1], rtol=1e-12)
    np.testing.assert_allclose(np.asarray(got.R), ref[:, 2], rtol=1e-12)
    np.testing.assert_allclose(np.log(np.asarray(got.X_CO)), ref[:, 3], rtol=1e-12, atol=1e-12)


# --- clamping ---------------------------------------------------------------------------------
def test_out_of_grid_is_clamped_flagged_finite(table):
    phi = np.array([0.1, 3.0, 0.8, 0.8, 0.8, 0.8, 0.8, -1.0, 0.8])
    T_2 = np.array([700, 700, 300, 1500, 700, 700, 700, 700, 700.0])
    p_4 = np.array([3e4, 3e4, 3e4, 3e4, 100.0, 1e6, 3e4, 3e4, 0.0])
    s = table.lookup(phi, T_2, p_4)
    assert np.asarray(s.clamped).tolist() == [True] * 6 + [False, True, True]
    for f in s[:4]:
        assert np.all(np.isfinite(np.asarray(f)))
    edge = table.lookup(np.clip(phi, 0.3, 2.0), np.clip(T_2, 500, 1000), np.clip(p_4, 3e3, 1.5e5))
    np.testing.assert_allclose(np.asarray(s.T_eq), np.asarray(edge.T_eq), rtol=1e-14)
    g = jax.grad(lambda x: table.lookup(x, 700.0, 3e4).T_eq)(5.0)  # clamped: zero slope
    assert float(g) == 0.0


def test_nan_query_stays_visible(table):
    assert np.isnan(float(table.lookup(np.nan, 700.0, 3e4).T_eq))


# --- JAX: jit, vmap, grad, broadcasting, pytree ------------------------------------------------
def test_jit_vmap_grad_broadcast(table):
    phi = jnp.linspace(0.4, 1.8, 7)
    direct = table.lookup(phi, 700.0, 3e4)
    vm = jax.vmap(lambda x: table.lookup(x, 700.0, 3e4))(phi)
    jt = jax.jit(lambda t, x: t.lookup(x, 700.0, 3e4))(table, phi)  # the table as a pytree arg
    for a, b, c in zip(direct[:4], vm[:4], jt[:4], strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-14)
        np.testing.assert_allclose(np.asarray(a), np.asarray(c), rtol=1e-14)
    assert direct.T_eq.dtype == jnp.float64
    # broadcasting over NumPy arrays: (3, 1) x (4,) -> (3, 4)
    b = table.lookup(np.array([[0.5], [1.0], [1.5]]), np.linspace(500, 1000, 4), 5e4)
    assert np.asarray(b.T_eq).shape == (3, 4) and np.asarray(b.clamped).shape == (3, 4)
    # gradient: finite, and close to a central difference of direct Cantera
    grads = jax.grad(lambda x, y, z: table.lookup(x, y, z).T_eq, argnums=(0, 1, 2))(
        0.8, 700.0, 3e4)
    assert all(np.isfinite(float(g)) for g in grads)
    h = 1e-4
    fd = (chemistry.cantera_equilibrium(0.8 + h, 700.0, 3e4)["T_eq"]
          - chemistry.cantera_equilibrium(0.8 - h, 700.0, 3e4)["T_eq"]) / (2 * h)
    assert float(grads[0]) == pytest.approx(float(fd), rel=1e-2)
    vg = jax.vmap(jax.grad(lambda x: table.lookup(x, 800.0, 1e5).X_CO))(phi)
    assert np.all(np.isfinite(np.asarray(vg)))


# --- the file ---------------------------------------------------------------------------------
def test_corrupted_file_is_refused(tmp_path, table):
    src = surrogate.table.default_table_path().read_bytes()
    bad = bytearray(src)
    for pos in (len(bad) // 3, len(bad) // 2):
        bad[pos] ^= 0xFF
    path = tmp_path / "flipped.npz"
    path.write_bytes(bytes(bad))
    with pytest.raises(TableError, match="corrupted"):
        load_table(path)


def _rewrite(src, dst, edit_meta=None, edit_values=None, fix_digest=True):
    with np.load(src) as z:
        data = {k: z[k] for k in z.files}
    meta = json.loads(str(data["meta"]))
    if edit_meta:
        edit_meta(meta)
    data["meta"] = np.array(json.dumps(meta, sort_keys=True))
    if edit_values:
        data["values"] = edit_values(data["values"].copy())
    if fix_digest:
        data["sha256"] = np.array(_digest(data, str(data["meta"])))
    np.savez(dst, **data)


def test_checksum_mismatch_is_refused(tmp_path, tiny):
    _, src = tiny
    path = tmp_path / "edited.npz"

    def nudge(v):
        v[1, 1, 1, 0] *= 1.0001
        return v

    _rewrite(src, path, edit_values=nudge, fix_digest=False)  # a valid zip, wrong data
    with pytest.raises(TableError, match="SHA-256"):
        load_table(path)


def test_wrong_schema_is_refused(tmp_path, tiny):
    _, src = tiny
    path = tmp_path / "schema.npz"
    _rewrite(src, path, edit_meta=lambda m: m.update(schema_version=99))
    with pytest.raises(TableError, match="schema version 99"):
        load_table(path)
    with pytest.raises(TableError, match="not found"):
        load_table(tmp_path / "missing.npz")


# --- the build --------------------------------------------------------------------------------
def test_tiny_build_round_trips(tiny):
    t, path = tiny
    back = load_table(path)
    assert back.spec == TINY and back.spec.shape == (7, 3, 3)
    np.testing.assert_array_equal(np.asarray(back.values), np.asarray(t.values))
    assert back.provenance == t.provenance and back.f_stoich == t.f_stoich
    assert back.provenance["jobs"] == 2 and back.provenance["nodes"] == 63
    q = (0.77, 640.0, 2.2e4)
    assert float(back.lookup(*q).T_eq) == float(t.lookup(*q).T_eq)
    assert back.certificate["points"] == 30


class FailAt:
    """Point function that raises for the given solvers at chosen nodes, else calls Cantera."""

    def __init__(self, nodes, solvers):
        self.nodes = [tuple(n) for n in nodes]
        self.solvers = set(solvers)

    def __call__(self, gas, phi_G, T_2, p_4, solvers):
        if solvers[0] in self.solvers and any(
            np.allclose((phi_G, T_2, p_4), n, rtol=1e-12) for n in self.nodes
        ):
            raise chemistry.EquilibriumError(f"injected failure ({solvers[0]})")
        return chemistry.equilibrate_point(gas, phi_G, T_2, p_4, solvers=solvers)


def _some_nodes(spec, picks):
    phi, T, p = spec.nodes()
    return [(phi[i], T[j], p[k]) for i, j, k in picks]


def test_injected_failures_are_retried_and_recorded(tmp_path, tiny):
    ref, _ = tiny
    nodes = _some_nodes(TINY, [(0, 0, 0), (3, 1, 2), (6, 2, 1)])
    t = build_table(TINY, jobs=2, progress=False, point_fn=FailAt(nodes, {"auto"}))
    f = t.provenance["failures"]
    assert f["retried_count"] == 3 and f["failed_count"] == 0
    assert sorted(tuple(r[:3]) for r in f["retried"]) == sorted(nodes)
    assert {r[3] for r in f["retried"]} == {"gibbs"}
    # the other solver gives the same equilibrium
    np.testing.assert_allclose(np.asarray(t.values), np.asarray(ref.values), rtol=1e-7)
    path = t.save(tmp_path / "retried.npz")
    with np.load(path) as z:
        assert z["retried_coords"].shape == (3, 3)
        assert set(z["retried_solver"].tolist()) == {"gibbs"}
    assert load_table(path).provenance["failures"]["retried_count"] == 3


def test_failure_of_every_solver_stops_the_build_or_is_filled(tmp_path, tiny):
    ref, _ = tiny
    nodes = _some_nodes(TINY, [(3, 1, 1), (4, 2, 0)])
    fail_all = FailAt(nodes, set(chemistry.SOLVERS))
    with pytest.raises(TableBuildError, match=r"every solver .* at 2 of 63 nodes"):
        build_table(TINY, jobs=2, progress=False, point_fn=fail_all)
    t = build_table(TINY, jobs=2, progress=False, point_fn=fail_all, on_failure="fill")
    f = t.provenance["failures"]
    assert f["failed_count"] == 2 and "neighbours" in f["fill_rule"]
    assert sorted(map(tuple, f["filled"])) == sorted(nodes)
    v, r = t.grid_values(), ref.grid_values()
    assert np.all(np.isfinite(v))
    assert abs(v[3, 1, 1, 0] / r[3, 1, 1, 0] - 1) < 0.05  # a plausible fill, not a hole
    untouched = np.ones(v.shape[:3], bool)
    untouched[3, 1, 1] = untouched[4, 2, 0] = False
    np.testing.assert_array_equal(v[untouched], r[untouched])
    with np.load(t.save(tmp_path / "filled.npz")) as z:
        assert z["filled_coords"].shape == (2, 3)


# --- CLI --------------------------------------------------------------------------------------
def test_cli_exit_codes(tmp_path, tiny, capsys):
    t, path = tiny
    assert main(["table", "info", "--table", str(path), "--json"]) == 0
    assert last_json(capsys.readouterr().out)["shape"] == [7, 3, 3]
    # a table whose stored tolerance is tightened beyond its accuracy fails its check
    tight = with_certificate(t, t.certificate, {k: 1e-12 for k in TOLERANCE})
    tight_path = tight.save(tmp_path / "tight.npz")
    assert main(["table", "check", "--table", str(tight_path), "--points", "20", "--seed", "4",
                 "--json"]) == 1
    out = last_json(capsys.readouterr().out)
    assert out["passes"] is False and out["violations"] and out["points"] == 20
    # the shipped table passes its own check
    assert main(["table", "check", "--points", "50", "--seed", "5", "--json"]) == 0
    assert last_json(capsys.readouterr().out)["passes"] is True
    out_path = tmp_path / "cli.npz"
    assert main(["table", "build", "--out", str(out_path), "--phi-min", "0.8", "--phi-max", "1.2",
                 "--n-phi", "3", "--n-t2", "2",
                 "--n-p4", "2", "--jobs", "1", "--certify-points", "10", "--no-progress",
                 "--json"]) == 0
    assert last_json(capsys.readouterr().out)["nodes"] == 5 * 2 * 2
    assert load_table(out_path).spec.n_phi == 3
    for argv in (
        ["table", "check", "--points", "-1"],
        ["table", "check", "--table", str(tmp_path / "nope.npz")],
        ["table", "info", "--table", str(tmp_path / "nope.npz")],
        ["table", "build", "--jobs", "0"],
        ["table", "build", "--phi-min", "1.5", "--phi-max", "0.5"],
        ["table", "build", "--p4-min-kpa", "-3"],
        ["table", "build", "--n-t2", "1"],
        ["table", "build", "--n-phi", "3"],  # the cubic ghost node would be at phi_G < 0
        ["table", "build", "--method", "quintic"],
        ["table", "check", "--points", "many"],
    ):
        assert main_rc(argv) == 2, argv
    err = capsys.readouterr().err
    assert "Traceback" not in err and "--jobs" in err


# --- physics: the NO effect (docs/physics.md §7) ---------------------------------------------------
def test_skel20_is_hotter_than_full_set_because_it_lacks_no():
    """SKEL20 has no NO, so it puts that energy into T_eq: hotter than the full set, < 25 K."""
    skel = chemistry.make_phase()
    full = chemistry.make_phase(chemistry.full_species_names())
    assert "NO" in full.species_names and "NO" not in skel.species_names
    dT = []
    for phi in (0.4, 0.7, 1.0, 1.5):
        for T_2 in (500.0, 800.0, 1100.0):
            for p_4 in (10e3, 100e3, 400e3):
                a = chemistry.equilibrate_point(skel, phi, T_2, p_4)[0]
                b = chemistry.equilibrate_point(full, phi, T_2, p_4)[0]
                dT.append(a - b)
    dT = np.array(dT)
    assert np.abs(dT).max() <= 25.0, dT
    assert dT.mean() > 0.0
