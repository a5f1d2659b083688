"""RBF field optimisation (curvelab.optimize): estimates against analytic truth, the GA's
reproducibility, checkpoint and resume, parallel back-ends, rejected candidates, the CLI."""

from __future__ import annotations

import json
import socket
import time

import numpy as np
import pytest

from conftest import box_mesh
from curvelab.checkpoint import load_checkpoint
from curvelab.design import Evaluator, OptimizeParams
from curvelab.design import estimate_objective as estimate_scores
from curvelab.errors import InputError
from curvelab.estimate import EstimateParams, Scores, level_set_curvatures, vertex_average
from curvelab.field import gradient_operator, planar_field
from curvelab.optimize import optimize, pareto_front_data
from curvelab.rbf import RBFDesign, RBFParams
from curvelab.tetmesh import TetMesh

SMALL = dict(nb=(2, 4), pop_size=8, n_gen=4, seed=3)


def sheared_box(shear: float, n=(6, 6, 6), size=(12.0, 12.0, 12.0), jitter=0.0) -> TetMesh:
    V, T = box_mesh(*n, size=size, jitter=jitter)
    V = V.copy()
    V[:, 0] += shear * V[:, 2]
    return TetMesh(V=V, T=T, source=f"sheared box {shear}")


@pytest.fixture(scope="module")
def part():
    return sheared_box(0.8, jitter=0.2)


@pytest.fixture(scope="module")
def ev(part):
    return Evaluator(part, OptimizeParams(**SMALL))


# -- the estimate against analytic truth -------------------------------------------------------


def _curvatures(V, T, phi, smoothing=1):
    G, vol = gradient_operator(V, T)
    A = vertex_average(T, vol, len(V))
    return level_set_curvatures(G, A, T, (G @ phi).reshape(-1, 3), smoothing)


def test_level_set_curvature_of_spheres_on_irregular_tets():
    """phi = |x - c|: level sets are spheres, k1 = k2 = +1/r (convex seen from outside)."""
    V, T = box_mesh(16, 16, 16, size=(10.0, 10.0, 10.0), jitter=0.2)
    c = np.array([5.0, 5.0, -20.0])
    phi = np.linalg.norm(V - c, axis=1)
    cen = V[T].mean(1)
    r = np.linalg.norm(cen - c, axis=1)
    inner = np.all((cen > 2.5) & (cen < 7.5), axis=1)  # one ring of tets off the boundary
    k1, k2 = _curvatures(V, T, phi, smoothing=1)
    # one smoothing pass: ~2.5 % median error on a 20 % jittered grid (measured 2.4 %, 2.8 %)
    assert np.median(np.abs(k1 * r - 1)[inner]) < 0.05
    assert np.median(np.abs(k2 * r - 1)[inner]) < 0.05
    raw1, _ = _curvatures(V, T, phi, smoothing=0)
    assert np.median(np.abs(raw1 * r - 1)[inner]) > 0.1  # why the smoothing is there


def test_level_set_curvature_sign_of_a_bowl():
    """phi = z - rho^2 / (2R): the level sets are bowls, concave seen from above, k ~ -1/R."""
    V, T = box_mesh(12, 12, 12, size=(10.0, 10.0, 10.0))
    R = 20.0
    phi = V[:, 2] - ((V[:, 0] - 5) ** 2 + (V[:, 1] - 5) ** 2) / (2 * R)
    k1, k2 = _curvatures(V, T, phi)
    cen = V[T].mean(1)
    mid = np.all((cen > 3) & (cen < 7), axis=1) & (np.linalg.norm(cen[:, :2] - 5, axis=1) < 1)
    assert np.all(k2[mid] < 0)
    np.testing.assert_allclose(np.median(k1[mid]) * R, -1.0, atol=0.05)
    np.testing.assert_allclose(np.median(k2[mid]) * R, -1.0, atol=0.05)


@pytest.mark.parametrize("shear", [0.0, 0.5, 1.5])
def test_staircase_estimate_on_a_sheared_box(shear):
    """Planar field: VE = dF/2 * (top area + |shear| * 2 * wall area projected), exactly."""
    mesh = sheared_box(shear)
    e = Evaluator(mesh, OptimizeParams(**SMALL))
    s = estimate_scores(e, planar_field(mesh, e.base))
    dF, L = e.params.rbf.layer_height, 12.0
    # top face: |n.nu| = 1; each x-wall: area L*L*sqrt(1+s^2), |n.nu| = s / sqrt(1+s^2)
    expected = dF / 2 * (L * L + 2 * shear * L * L)
    assert s.VE == pytest.approx(expected, rel=1e-9)


def test_overhang_count_matches_the_metric_exactly():
    from curvelab.metrics import overhang

    mesh = sheared_box(1.5)  # the +x wall leans 56 deg past vertical: beyond 135 deg
    e = Evaluator(mesh, OptimizeParams(**SMALL))
    f = planar_field(mesh, e.base)
    s = estimate_scores(e, f)
    wall = np.isclose(mesh.V[:, 0] - 1.5 * mesh.V[:, 2], 12.0)
    z = mesh.V[:, 2]
    y = mesh.V[:, 1]
    inner = wall & (z > 1e-9) & (z < 12 - 1e-9) & (y > 1e-9) & (y < 12 - 1e-9)
    assert s.VO >= inner.sum() > 0
    assert s.VO <= wall.sum()
    assert s.VO == overhang(mesh, f.grad, base=f.base).count


def test_geodesic_is_the_baseline_and_a_point_of_the_design_space(ev):
    rng = np.random.default_rng(0)
    F, G, s = ev.evaluate(ev.geodesic_x(rng))
    b = ev.baseline
    assert (s.VE, s.VU, s.VO, s.SE) == (b.VE, b.VU, b.VO, b.SE)
    assert F[0] == pytest.approx(1.0) and np.all(G <= 0)


def test_encode_decode_round_trip(ev, part):
    rng = np.random.default_rng(1)
    x = rng.uniform(ev.xl, ev.xu)
    d = ev.decode(x)
    assert 2 <= d.n_centres <= 4
    # every centre is a tet centroid of the part
    cen = part.centroids
    for c in d.centres:
        assert np.min(np.linalg.norm(cen - c, axis=1)) == 0.0
    d2 = ev.decode(ev.encode(d, rng))
    np.testing.assert_array_equal(d2.centres, d.centres)
    np.testing.assert_allclose(d2.values, d.values, rtol=1e-12)
    np.testing.assert_allclose(ev.weight(x), ev.weight(ev.encode(d, rng)), rtol=1e-12)


# -- rejected candidates -----------------------------------------------------------------------


def test_nan_genes_are_rejected_not_raised(ev):
    x = np.full(ev.n_var, np.nan)
    F, G, s = ev.evaluate(x)
    assert not s.finite and np.all(F >= 1e11) and np.all(G >= 1e11)


def test_nan_field_is_rejected(ev, monkeypatch):
    rng = np.random.default_rng(2)
    x = rng.uniform(ev.xl, ev.xu)
    orig = ev.solver._poisson_interior  # the solve FieldSolver.field uses
    monkeypatch.setattr(ev.solver, "_poisson_interior", lambda *a, **k: orig(*a, **k) * np.nan)
    F, G, s = ev.evaluate(x)
    assert not s.finite and np.all(F >= 1e11)


def test_run_survives_nan_candidates(part):
    """An objective that returns NaN for a third of the candidates: the run goes on."""
    calls = []

    def flaky(e, fld):
        calls.append(1)
        s = estimate_scores(e, fld)
        if len(calls) > 1 and len(calls) % 3 == 0:
            from dataclasses import replace

            return replace(s, VE=float("nan"))
        return s

    e = Evaluator(part, OptimizeParams(**SMALL), objective=flaky)
    r = optimize(e, progress=False)
    assert all(s.finite for s in r.scores)
    assert sum(not s.finite for _, s in r.all_scores) > 0


# -- the GA ------------------------------------------------------------------------------------


def test_run_is_reproducible_and_never_worse_than_geodesic(ev):
    r1 = optimize(ev, progress=False)
    r2 = optimize(ev, progress=False)
    np.testing.assert_array_equal(r1.X, r2.X)
    np.testing.assert_array_equal(r1.F, r2.F)
    assert r1.n_evals == len(r1.all_scores) and len(r1.history) == ev.params.n_gen
    # the geodesic design is in the first population and NSGA-II is elitist
    _, _, g = ev.evaluate(ev.geodesic_x(np.random.default_rng(0)))
    Fg, _ = ev.objectives(g)
    assert np.min(r1.F[r1.feasible].sum(axis=1)) <= Fg.sum() + 1e-12
    other = optimize(ev, OptimizeParams(**{**SMALL, "seed": 4}), progress=False)
    assert not np.array_equal(other.X, r1.X)
    d = pareto_front_data(r1)
    assert len(d["pareto_VE"]) == len(r1.X) and 0 <= d["chosen"] < len(r1.X)
    assert d["baseline_VE"] == ev.baseline.VE


def test_scalarised_run_has_one_objective(part):
    e = Evaluator(part, OptimizeParams(**{**SMALL, "weights": (1.0, 0.5)}))
    r = optimize(e, progress=False)
    assert r.F.shape[1] == 1


def test_resume_after_a_kill_gives_the_same_pareto_set(ev, tmp_path):
    full = optimize(ev, checkpoint=tmp_path / "a.npz", progress=False)

    class Killed(Exception):
        pass

    def kill_at_2(gen, row):
        if gen == 2:
            raise Killed

    ck = tmp_path / "b.npz"
    with pytest.raises(Killed):
        optimize(ev, checkpoint=ck, callback=kill_at_2, progress=False)
    assert len(load_checkpoint(ck).history) == 2
    resumed = optimize(ev, checkpoint=ck, resume=True, progress=False)
    np.testing.assert_array_equal(resumed.X, full.X)
    np.testing.assert_array_equal(resumed.F, full.F)
    assert [h["evals"] for h in resumed.history] == [h["evals"] for h in full.history]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.npz", "b.npz"]  # no temp files


def test_resume_checks_its_checkpoint(ev, part, tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        optimize(ev, checkpoint=tmp_path / "none.npz", resume=True)
    with pytest.raises(InputError, match="resume: needs a checkpoint path"):
        optimize(ev, resume=True)
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a pickle")
    with pytest.raises(InputError, match="unreadable"):
        optimize(ev, checkpoint=bad, resume=True)
    ck = tmp_path / "c.npz"
    optimize(ev, OptimizeParams(**{**SMALL, "n_gen": 1}), checkpoint=ck, progress=False)
    other = Evaluator(part, OptimizeParams(**{**SMALL, "seed": 9, "n_gen": 1}))
    with pytest.raises(InputError, match="another model or other parameters"):
        optimize(other, checkpoint=ck, resume=True)


def test_two_worker_processes_give_the_serial_result(ev, tmp_path):
    """Same seed, 1 and 2 (forked) workers: the same Pareto set, designs (decoded on the
    workers), history rows (but their times) and checkpointed archive."""
    serial = optimize(ev, checkpoint=tmp_path / "a.npz", progress=False)
    par = optimize(ev, workers=2, checkpoint=tmp_path / "b.npz", progress=False)
    np.testing.assert_array_equal(par.X, serial.X)
    np.testing.assert_array_equal(par.F, serial.F)
    for a, b in zip(serial.designs, par.designs, strict=True):
        np.testing.assert_array_equal(a.centres, b.centres)
        np.testing.assert_array_equal(a.values, b.values)
        assert a.scale == b.scale
    assert [{**r, "s": 0} for r in serial.history] == [{**r, "s": 0} for r in par.history]
    ca, cb = load_checkpoint(tmp_path / "a.npz"), load_checkpoint(tmp_path / "b.npz")
    assert list(ca.archive) == list(cb.archive) and list(ca.archive.values()) == list(
        cb.archive.values()
    )


def test_dask_local_cluster_gives_the_serial_result(ev):
    from distributed import LocalCluster

    serial = optimize(ev, progress=False)
    with LocalCluster(
        n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None
    ) as cluster:
        r = optimize(ev, dask=cluster.scheduler_address, progress=False)
    np.testing.assert_array_equal(r.X, serial.X)
    np.testing.assert_array_equal(r.F, serial.F)


def test_unreachable_dask_address_fails_fast_with_one_line(ev):
    with socket.socket() as s:  # a loopback port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    t = time.perf_counter()
    with pytest.raises(
        InputError, match=r"dask: no scheduler answers at 'tcp://127.0.0.1:\d+'"
    ) as e:
        optimize(ev, dask=f"tcp://127.0.0.1:{port}", dask_timeout=2.0, progress=False)
    assert time.perf_counter() - t < 6.0
    assert "\n" not in str(e.value)


# -- parameters --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kw, msg",
    [
        ({"nb": (0, 3)}, "N_B: range 0..3 is outside the allowed 1..10"),
        ({"nb": (5, 11)}, "outside the allowed 1..10"),
        ({"nb": (6, 4)}, "or lo > hi"),
        ({"nb": "x"}, "nb: expected an integer or"),
        ({"pop_size": 2}, "pop_size: expected an integer >= 4"),
        ({"n_gen": 0}, "n_gen: expected an integer >= 1"),
        ({"seed": -1}, "seed: expected an integer >= 0"),
        ({"weights": (0, 0)}, "weights: expected"),
        ({"thickness_tol": 1.5}, "thickness_tol"),
        ({"rbf": RBFParams(nb_max=4), "nb": (2, 6)}, "outside the allowed 1..4"),
    ],
)
def test_bad_parameters_raise(kw, msg):
    with pytest.raises(InputError, match=msg):
        OptimizeParams(**kw)


def test_bad_estimate_parameters_raise():
    with pytest.raises(InputError, match="cv_length"):
        EstimateParams(cv_length=0)
    with pytest.raises(InputError, match="overhang_deg"):
        EstimateParams(overhang_deg=45)
    with pytest.raises(InputError, match="smoothing: expected an integer"):
        EstimateParams(smoothing=-1)
    with pytest.raises(InputError, match="curvature_gain"):
        EstimateParams(curvature_gain=0.0)


def test_bad_run_arguments_raise(ev):
    with pytest.raises(InputError, match="workers: expected an integer >= 1"):
        optimize(ev, workers=0)
    with pytest.raises(InputError, match="x: expected"):
        ev.evaluate(np.zeros(3))
    with pytest.raises(InputError, match="N_B: the design has 1 centres, this run searches 2..4"):
        ev.encode(RBFDesign(centres=ev.mesh.centroids[:1], values=[1.0]))


# -- command line ------------------------------------------------------------------------------


def test_cli_optimize_writes_a_run_and_resumes(tmp_path, part):
    from curvelab.cli import main
    from curvelab.io import write_tet

    model = tmp_path / "part.tet"
    write_tet(model, part.V, part.T)
    out = tmp_path / "run"
    argv = [
        "optimize", str(model), "--nb", "2-3", "--pop", "6", "--gens", "2", "--rerank", "1",
        "--layer-height", "0.8", "--out", str(out), "--full-evals", "3",
    ]  # fmt: skip
    assert main(argv) == 0
    for name in ("design.json", "field.vtu", "layers.vtp", "metrics.csv", "pareto.csv",
                 "history.csv", "summary.json", "checkpoint.npz", "model.tet"):  # fmt: skip
        assert (out / name).is_file(), name
    d = RBFDesign.from_json((out / "design.json").read_text())
    assert 2 <= d.n_centres <= 3
    s = json.loads((out / "summary.json").read_text())
    fallback = s["optimize"]["fallback_to_geodesic"]
    assert s["method"] == ("geodesic" if fallback else "rbf")
    assert s["optimize"]["generations"] == 2
    assert set(s["metrics_full"]) == {"rbf", "geodesic"}
    # header, the one re-scored, and what the full-metric stage scored: 3 in all at most, the
    # geodesic field not counted (the re-rank's one design may be it)
    n_rows = (out / "fullmetric.csv").read_text().count("\n") - 1
    assert 1 <= n_rows <= 4 and s["optimize"]["full_evals"] <= 3
    stage = (out / "fullstage.csv").read_text().splitlines()
    assert stage[0].startswith("gen,full_evals,sliced_evals") and len(stage) >= 2
    assert s["optimize"]["rerank_alone"]["message"] and "moved_by_full_stage" in s["optimize"]
    resp = s["optimize"]["thickness_response"]  # None exactly when the geodesic field is kept
    assert (resp is None) == fallback and (fallback or 0 < resp["slope"] < 1.5)
    hist = (out / "history.csv").read_text().splitlines()
    assert hist[0].split(",")[-4:] == ["rej_V_O", "rej_thickness", "rej_layers", "rej_failed"]
    # resume a finished run with more generations: it continues from generation 2
    more = ["--rerank", "0", "--resume", "--full-evals", "0"]
    again = [a if a != "2" else "3" for a in argv[:8]] + argv[10:14] + more
    assert again[7] == "3" and "--layer-height" in again
    assert main(again) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["optimize"]["generations"] == 3 and s["optimize"]["resumed"]


def test_cli_bad_input_exits_2(tmp_path, capsys):
    from curvelab.cli import main

    assert main(["optimize", str(tmp_path / "none.tet"), "--out", str(tmp_path / "o")]) == 2
    assert main(["optimize", "x.tet", "--nb", "3-2-1", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "--nb: expected K or LO-HI" in err
    assert main(["optimize", "x.tet", "--nb", "12", "--out", str(tmp_path / "o")]) == 2
    assert "N_B: range 12..12" in capsys.readouterr().err
    assert main(["optimize", "x.tet", "--eps-range", "3", "--out", str(tmp_path / "o")]) == 2
    assert "--eps-range: expected LO-HI" in capsys.readouterr().err
    assert main(["optimize", "x.tet", "--eps-range", "9-2", "--out", str(tmp_path / "o")]) == 2
    assert "eps_range: need 0 < lo < hi" in capsys.readouterr().err
    assert main(["optimize", "x.tet", "--full-evals", "-1", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "--full-evals: expected an integer >= 0, got -1" in err and err.count("\n") == 1


def test_layer_budget_keeps_the_geodesic_height_and_the_design_reproduces_it(ev, part):
    rng = np.random.default_rng(5)
    x = rng.uniform(ev.xl, ev.xu)
    x[ev.value_genes] = rng.uniform(-0.5, 0.5, len(ev.value_genes))
    f = ev.field_of(x)
    assert f.phi.max() == pytest.approx(ev.geodesic.phi.max(), rel=1e-12)
    d = ev.decode(x)
    assert d.scale != 1.0
    g = ev.field_of(RBFDesign.from_json(d.to_json()))  # a design file alone gives the field
    np.testing.assert_allclose(g.phi, f.phi, rtol=1e-9, atol=1e-9 * f.phi.max())
    # the thickness response: the budget's uniform scale is no shape change; the Poisson step
    # keeps most of a smooth weight's change and little of per-tet noise; a field whose
    # gradient is R times the geodesic one realises all of it
    from curvelab.design import thickness_response
    from curvelab.field import Field

    smooth = thickness_response(ev, f)
    assert 0.4 < smooth["slope"] < 1.0 and smooth["r2"] > 0.5
    noise = np.exp(rng.normal(0.0, 0.2, part.n_tets))
    assert thickness_response(ev, ev.solver.field(noise, method="rbf"))["slope"] < 0.2
    geo = ev.geodesic
    exact = Field(phi=geo.phi, H=geo.H, grad=geo.grad * 3 * noise[:, None], method="rbf",
                  base=geo.base, weight=3 * noise)  # fmt: skip
    assert thickness_response(ev, exact)["slope"] == pytest.approx(1.0, rel=1e-9)
    assert np.isnan(thickness_response(ev, geo)["slope"])
    free = Evaluator(part, OptimizeParams(**SMALL, layer_budget=None))
    assert free.decode(x).scale == 1.0
    assert free.field_of(x).phi.max() != pytest.approx(ev.geodesic.phi.max(), rel=1e-3)
    with pytest.raises(InputError, match="layer_budget"):
        OptimizeParams(layer_budget="max")


def test_tables_quick_on_one_model(tmp_path, capsys):
    """`curvelab tables --quick`: both tables as Markdown and CSV, numbers from the full metric;
    even on a coarse mesh the geodesic field beats planar slicing on V_O and VE, and Table 2
    (nested N_B ranges) never reports a worse full-metric objective for a larger range."""
    import csv

    from curvelab.cli import main

    out = tmp_path / "tables"
    small = ["--pop", "8", "--gens", "3", "--rerank", "6"]  # the orderings here need no budget
    # genus3: at this budget an unseeded 4-6 run returns the geodesic field (objective 2.0)
    # after the 2-3 run found 1.99, so the monotone check below fails without nesting
    argv = ["tables", "--quick", "--models", "genus3", *small, "--out", str(out)]
    assert main(argv) == 0
    md = (out / "tables.md").read_text()
    assert "## Table 1 (quick mode)" in md and "## Table 2 (quick mode)" in md
    assert md in capsys.readouterr().out
    rows = list(csv.DictReader((out / "tables.csv").open()))
    methods = [r["method"] for r in rows]
    assert methods == ["planar", "geodesic", "rbf", "rbf N_B 2-3", "rbf N_B 4-6", "rbf N_B 8-10"]
    r = {row["method"]: row for row in rows}
    assert int(r["geodesic"]["V_O"]) < int(r["planar"]["V_O"])
    assert float(r["geodesic"]["VE"]) < float(r["planar"]["VE"])
    nb = [int(r[f"rbf N_B {a}-{b}"]["N_B"]) for a, b in ((2, 3), (4, 6), (8, 10))]
    assert 2 <= nb[0] <= 3 and 4 <= nb[1] <= 6 and 8 <= nb[2] <= 10
    data = json.loads((out / "tables.json").read_text())
    assert data["mode"] == "quick"
    # Table 2 nested: a larger N_B range never reports a worse full-metric objective
    t2 = data["models"][0]["table2"]
    keys = [(row["tier"], row["objective"]) for row in t2]  # the same field: equal to 1e-9
    assert all(b[0] < a[0] or (b[0] == a[0] and b[1] <= a[1] * (1 + 1e-9))
               for a, b in zip(keys, keys[1:], strict=False))  # fmt: skip
    assert data["models"][0]["table2_monotone"]
    assert "| yes |" in md
    capsys.readouterr()
    bad = tmp_path / "bad"
    assert main(["tables", "--quick", "--models", "genus2", "--pop", "0", "--out", str(bad)]) == 2
    assert "--pop" in capsys.readouterr().err and not bad.exists()


def test_optimize_rbf_returns_design_field_and_result(part):
    """The entry point for `curvelab compare`: the field is the design's own field."""
    from curvelab.metrics import MetricParams
    from curvelab.optimize import optimize_rbf

    params = OptimizeParams(**{**SMALL, "n_gen": 2, "rbf": RBFParams(layer_height=0.8)})
    mp = MetricParams(remesh=False)
    design, fld, result = optimize_rbf(part, params, metric_params=mp, rerank=4, progress=False)
    e = Evaluator(part, params)
    assert fld.phi.max() == pytest.approx(e.geodesic.phi.max(), rel=1e-9)  # layer budget
    ch = result.choice
    assert len(ch.candidates) == 4 and sum(r["chosen"] for r in ch.candidates) == (not ch.fallback)
    if ch.fallback:  # nothing at least as good: the geodesic field itself, said so
        assert fld.method == "geodesic" and "geodesic field is returned" in ch.message
        np.testing.assert_array_equal(fld.phi, e.geodesic.phi)
    else:
        assert fld.method == "rbf"
        if ch.index >= 0:  # a Pareto design: the result's best is it
            np.testing.assert_array_equal(design.values, result.best_design.values)
        np.testing.assert_allclose(fld.phi, e.field_of(design).phi, rtol=1e-9, atol=1e-9)
        b = ch.baseline
        assert ch.scores.VE <= b.VE and ch.scores.n_thickness_violations <= b.n_thickness_violations


def _full(VE=10.0, VU=100.0, VO=20.0, n=5.0, layers=50):
    return Scores(VE=VE, VU=VU, VO=VO, SE=0.0, n_layers=layers, thickness_violation=0.0,
                  source="full", n_thickness_violations=n)  # fmt: skip


def test_full_acceptance_never_takes_a_design_worse_than_geodesic():
    from curvelab.optimize import full_acceptable, full_rank_key

    b = _full()
    p = OptimizeParams()
    assert full_acceptable(_full(VE=9.0, VU=80.0), b, p)
    assert not full_acceptable(_full(VE=10.5, VU=50.0), b, p)  # VE worse
    assert not full_acceptable(_full(VE=9.0, n=6.0), b, p)  # printed thickness worse
    assert not full_acceptable(_full(VE=9.0, n=-1.0), b, p)  # thickness not measured
    assert full_acceptable(_full(VE=9.0, VO=25.0), b, p)  # V_O within max(10 %, 5 vertices)
    assert not full_acceptable(_full(VE=9.0, VO=26.0), b, p)
    assert full_acceptable(_full(VE=9.0, layers=60), b, p)  # layer count free by default
    p10 = OptimizeParams(layer_budget="geodesic+10")
    assert full_acceptable(_full(VE=9.0, layers=55), b, p10)
    assert not full_acceptable(_full(VE=9.0, layers=56), b, p10)
    # acceptable and better on V_U first, then acceptable, then the rest
    cases = [_full(VE=9.9, VU=99.0), _full(VE=5.0, VU=150.0), _full(VE=11.0, VU=10.0)]
    keys = [full_rank_key(f, b, p) for f in [*cases, Scores.rejected("full")]]
    assert keys == sorted(keys)


def test_choice_takes_both_gains_at_once_not_the_sum(ev):
    """The choice among full-metric designs (YogaNew's, 40 x 25, geodesic+10: the numbers of
    three of its 100): the sum of ratios took V_U -54.6 % / VE -11.8 %, the plain max-min
    V_U -18.9 % / VE -14.21 %; both gains against their margins take V_U -47.9 % / VE -14.19 %;
    past both margins the sum decides."""
    from curvelab.optimize import (
        _candidate_row,
        _choose_among,
        full_acceptable,
        full_choice_key,
        full_rank_key,
        margin_fraction,
    )

    b = _full(VE=1661.5, VU=1675.0, VO=6.0, n=20.0, layers=310)
    sum_pick = _full(VE=1464.7, VU=760.0, VO=6.0, n=14.0, layers=321)
    ve_pick = _full(VE=1425.4, VU=1358.0, VO=6.0, n=14.0, layers=341)
    both = _full(VE=1425.8, VU=873.0, VO=6.0, n=17.0, layers=327)
    cands = [sum_pick, ve_pick, both]
    p = OptimizeParams(layer_budget="geodesic+10")
    assert all(full_acceptable(f, b, p) for f in cands)
    assert min(cands, key=lambda f: full_rank_key(f, b, p)) is sum_pick  # the old rule
    assert min(cands, key=lambda f: max(f.VE / b.VE, f.VU / b.VU)) is ve_pick  # plain max-min
    assert min(cands, key=lambda f: full_choice_key(f, b, p)) is both
    assert margin_fraction(both, b) == pytest.approx((1 - 1425.8 / 1661.5) / 0.15)
    # past both margins the sum decides (YogaNew, free layer count: 648 against 537 layers)
    bf = _full(VE=1661.5, VU=1671.0, VO=6.0, n=20.0, layers=310)
    by_sum = _full(VE=827.4, VU=797.0, VO=5.0, n=9.0, layers=648)
    by_margin = _full(VE=945.5, VU=686.0, VO=6.0, n=12.0, layers=537)
    pf = OptimizeParams(layer_budget=None)
    assert full_acceptable(by_sum, bf, pf) and full_acceptable(by_margin, bf, pf)
    assert margin_fraction(by_margin, bf) > margin_fraction(by_sum, bf) > 1.0
    assert min([by_margin, by_sum], key=lambda f: full_choice_key(f, bf, pf)) is by_sum
    # the run's own choice goes by it
    rng = np.random.default_rng(5)
    X = [rng.uniform(ev.xl, ev.xu) for _ in cands]
    rows = [_candidate_row(i, f, f, full_acceptable(f, b, ev.params)) for i, f in enumerate(cands)]
    res = optimize(ev, progress=False)
    ch = _choose_among(ev, res, X, cands, rows, b, workers=1, measure=False, t0=0.0)
    assert not ch.fallback and ch.x is X[2] and ch.scores is both and rows[2]["chosen"]
    # with the run's weights the choice is their sum, as the user asked
    pw = OptimizeParams(layer_budget="geodesic+10", weights=(1.0, 1.0))
    assert min(cands, key=lambda f: full_choice_key(f, b, pw)) is sum_pick


def test_table2_monotone_is_the_choice_key():
    """Table 2 compares the ranges by the choice's own key: a larger N_B whose sum of ratios
    grew but whose common gain grew too is not worse; round-off (the seed measured again) is
    equal; a smaller common gain is worse whatever the sum."""
    from curvelab.tables import _not_worse, _objective

    a = (0, -0.79, 1.335)
    assert _not_worse((0, -0.946, 1.379), a)
    assert _not_worse((0, -0.79 * (1 + 1e-12), 1.335 * (1 + 1e-12)), a)
    assert not _not_worse((0, -0.75, 1.0), a)
    assert _not_worse((0, -0.1, 5.0), (1, -2.0, 0.1))  # a better tier first
    cell = _objective({"objective": 1.379, "margins": 0.946, "tier": 0})
    assert cell == "0.946 of margins, sum 1.379"


def test_history_keeps_rejection_rates_per_constraint(ev):
    from curvelab.design import CONSTRAINTS

    res = optimize(ev, progress=False)
    for row in res.history:
        rates = [row[f"rej_{c}"] for c in CONSTRAINTS] + [row["rej_failed"]]
        assert all(0.0 <= r <= 1.0 for r in rates)
    assert CONSTRAINTS == ("V_O", "thickness", "layers")
    assert all(row["rej_layers"] == 0.0 for row in res.history)  # no layer constraint by default


def test_rerank_candidates_are_distinct_and_start_with_the_in_loop_choice(ev):
    from curvelab.optimize import rerank_candidates

    res = optimize(ev, progress=False)
    X = rerank_candidates(ev, res, 10)
    assert len(X) == 10 and len({x.tobytes() for x in X}) == 10
    np.testing.assert_array_equal(X[0], res.X[res.best])


def test_full_scores_in_a_pool_match_this_process(part):
    from curvelab.metrics import MetricParams
    from curvelab.optimize import full_scores_of

    params = OptimizeParams(**{**SMALL, "rbf": RBFParams(layer_height=0.8)})
    e = Evaluator(part, params, metric_params=MetricParams(remesh=False))
    rng = np.random.default_rng(1)
    X = [e.geodesic_x(rng)] + [rng.uniform(e.xl, e.xu) for _ in range(2)]
    base = full_scores_of(e, X[:1], None)[0]
    serial = full_scores_of(e, X, base, workers=1)
    pooled = full_scores_of(e, X, base, workers=2)
    assert serial == pooled and base == serial[0] and base.n_thickness_violations >= 0


def test_tables_data_root_from_argument_or_environment(tmp_path, monkeypatch, capsys):
    from curvelab import tables
    from curvelab.cli import main

    monkeypatch.delenv(tables.DATA_ENV, raising=False)
    assert tables.data_root(tmp_path) == tmp_path
    monkeypatch.setenv(tables.DATA_ENV, str(tmp_path))
    assert tables.data_root() == tmp_path
    with pytest.raises(InputError, match=r"--data: .*none' is not a folder"):
        tables.data_root(tmp_path / "none")
    monkeypatch.setenv(tables.DATA_ENV, str(tmp_path / "none"))
    with pytest.raises(InputError, match=r"CURVELAB_DATA: .*none' is not a folder"):
        tables.data_root()
    monkeypatch.delenv(tables.DATA_ENV)  # no default built from the package's location
    with pytest.raises(InputError, match="no data folder; pass --data DIR or set CURVELAB_DATA"):
        tables.data_root()
    assert main(["tables", "--models", "genus2"]) == 2
    assert capsys.readouterr().err.count("\n") == 1
    assert main(["tables", "--models", "genus2", "--data", str(tmp_path)]) == 2
    assert "table model missing" in capsys.readouterr().err


def test_padding_a_design_with_more_centres_keeps_its_field(ev, part):
    """Table 2 seeds a larger N_B range with the smaller one's design plus centres valued at its
    own interpolant: by uniqueness of the interpolant the weight is unchanged, also where the
    interpolant leaves the value bounds (no new centre is put there: its value would be
    clipped and the field would change)."""
    from dataclasses import replace

    from curvelab.rbf import weight_field
    from curvelab.tables import pad_design

    rbf = RBFParams(nb_max=10)
    for seed, spread in ((4, 0.2), (4, 1.0)):
        rng = np.random.default_rng(seed)
        x = rng.uniform(ev.xl, ev.xu)
        x[ev.value_genes] = rng.uniform(-spread, spread, len(ev.value_genes))
        d = replace(ev.decode(x), scale=1.0)
        raw = weight_field(part, d, rbf, check_inside=False, raw=True)
        out = np.mean((raw < rbf.r_min) | (raw > rbf.r_max))
        assert (out == 0) if spread < 1 else (out > 0.3)  # the second case has clamped regions
        big = pad_design(ev, d, d.n_centres + 3, rng)
        assert big.n_centres == d.n_centres + 3
        R0 = weight_field(part, d, rbf, check_inside=False)
        R1 = weight_field(part, big, rbf, check_inside=False)
        np.testing.assert_allclose(R1, R0, rtol=1e-8, atol=1e-10)


def test_surrogate_check_reports_rank_agreement():
    from curvelab.optimize import surrogate_check

    def row(ve_e, ve_f, vu_e, vu_f, ok):
        return {"VE_est": ve_e, "VE_full": ve_f, "VU_est": vu_e, "VU_full": vu_f, "acceptable": ok}

    rows = [row(1.0, 2.0, 10.0, 5.0, True), row(2.0, 4.0, 20.0, 4.0, False),
            row(3.0, 6.0, 30.0, 3.0, True), row(4.0, np.nan, 40.0, 1.0, False)]  # fmt: skip
    d = surrogate_check(rows)
    assert d["n"] == 3 and d["acceptable"] == 2
    assert d["spearman_VE"] == pytest.approx(1.0) and d["spearman_VU"] == pytest.approx(-1.0)
    assert d["median_full_over_est_VE"] == pytest.approx(2.0)


# -- the full-metric stage ---------------------------------------------------------------------


def test_design_key_is_equal_exactly_for_equal_fields(ev):
    rng = np.random.default_rng(5)
    x = rng.uniform(ev.xl, ev.xu)
    x[ev.value_genes] = rng.uniform(-0.3, 0.3, len(ev.value_genes))
    np.testing.assert_array_equal(ev.weight(x), ev.weight(x.copy()))
    assert ev.design_key(x) == ev.design_key(x.copy())
    # two geodesic vectors with different centres: both the geodesic field
    g1, g2 = ev.geodesic_x(rng), ev.geodesic_x(rng)
    assert not np.array_equal(g1, g2) and ev.design_key(g1) == ev.design_key(g2) == b"geodesic"
    # a centre gene moved less than the distance to another centroid: same tet, same field
    y = x.copy()
    off = 1 if ev._has_nb_gene else 0
    y[off] += 1e-9
    assert ev.design_key(y) == ev.design_key(x)
    np.testing.assert_array_equal(ev.weight(y), ev.weight(x))
    z = x.copy()
    z[ev.value_genes[0]] += 0.01
    assert ev.design_key(z) != ev.design_key(x)


class _Analytic:
    """An executor whose "full" and "sliced" objectives are a known quadratic of the log centre
    values: VE = 100 (1 + mean((v - a)^2) - mean(a^2)), V_U = 10 VE, minimum at v = a (VE 91
    for a = +-0.3 alternating: a change of shape, zero mean), the geodesic field (v = 0) at
    VE 100. ``bad`` makes every non-geodesic design VE 200."""

    def __init__(self, ev, a=None, bad=False):
        a = np.resize([0.3, -0.3], ev.params.nb[1]) if a is None else a
        self.ev, self.a, self.bad, self.calls = ev, np.asarray(a, float), bad, []

    def __call__(self):
        return self

    def score(self, x, objective):
        _, vals, _ = self.ev.decode_slots(x)
        v = np.log(vals)
        ve = 100.0 * (1 + np.mean((v - self.a) ** 2) - np.mean(self.a**2))
        ve = 200.0 if self.bad and np.any(v != 0) else ve
        return Scores(VE=ve, VU=10 * ve, VO=0.0, SE=0.0, n_layers=10, thickness_violation=0.0,
                      source=objective, n_thickness_violations=0.0)  # fmt: skip

    def scores(self, X, objective):
        self.calls.append((objective, len(X)))
        return [self.score(x, objective) for x in X]

    def submit_scores(self, X, objective):
        from curvelab.executors import _Pending

        return [_Pending(lambda s=s: s) for s in self.scores(X, objective)]


def _analytic_cache(ev, exe):
    from curvelab.optimize import FineCache

    g = ev.xl.copy()
    g[ev.value_genes] = 0.0
    base = [(g, exe.score(g, "full")), (g, exe.score(g, "sliced"))]
    return FineCache(ev, exe, entries=base)


def test_full_stage_closes_most_of_the_gap_on_a_known_quadratic(part):
    """(mu + lambda) on the full metric: from one seed near the geodesic field, 60 evaluations
    bring VE from 100 towards the optimum 91 (measured: 91.12, 99 % of the gap closed)."""
    from curvelab.optimize import RefineParams, refine_by_full_metric

    e = Evaluator(part, OptimizeParams(nb=(4, 4), pop_size=8, n_gen=1, layer_budget=None))
    exe = _Analytic(e)
    cache = _analytic_cache(e, exe)
    rng = np.random.default_rng(0)
    seed = e.geodesic_x(rng)
    seed[e.value_genes] = 0.05 * exe.a / 0.3
    rp = RefineParams(full_evals=60, children=6)
    X, F, hist = refine_by_full_metric(e, cache, [seed], rp)
    assert cache.n_requested("full") == 60 and len(X) == 59  # the seed counts as one
    best = min(f.VE for f in F)
    assert best < 100 - 0.75 * 9  # three quarters of the gap at least
    assert [r["gen"] for r in hist] == list(range(1, len(hist) + 1))
    assert all(a["best_total"] >= b["best_total"] for a, b in zip(hist, hist[1:], strict=False))
    # every design scored once: the executor saw each distinct design a single time
    assert sum(n for o, n in exe.calls if o == "full") == 60


def test_level_keeping_steps_change_the_shape_not_the_mean(part):
    from curvelab.optimize import _children

    e = Evaluator(part, OptimizeParams(nb=(4, 4), pop_size=8, n_gen=1, layer_budget=None))
    x = e.geodesic_x(np.random.default_rng(0))
    x[e.value_genes] = [0.1, -0.2, 0.0, 0.3]
    rng = np.random.default_rng(1)
    kept = _children(e, [x], 50, 0.1, 0.0, rng, keep_level=True)
    plain = _children(e, [x], 50, 0.1, 0.0, rng, keep_level=False)
    m0 = x[e.value_genes].mean()
    np.testing.assert_allclose(kept[:, e.value_genes].mean(axis=1), m0, atol=1e-12)
    assert np.std(plain[:, e.value_genes].mean(axis=1) - m0) > 0.02  # sigma / sqrt(4) = 0.05
    assert np.std(kept[:, e.value_genes] - x[e.value_genes]) > 0.05  # the shape does move


def test_full_stage_returns_the_geodesic_field_when_nothing_beats_it(part):
    from curvelab.optimize import (
        RefineParams,
        _candidate_row,
        _choose_among,
        full_acceptable,
        refine_by_full_metric,
    )

    e = Evaluator(part, OptimizeParams(nb=(4, 4), pop_size=8, n_gen=1, layer_budget=None))
    exe = _Analytic(e, bad=True)
    cache = _analytic_cache(e, exe)
    seed = e.geodesic_x(np.random.default_rng(0))
    seed[e.value_genes] = 0.05
    # the screen (sliced VE within 2 % of the geodesic field's) stops every child: none is sent
    X, F, hist = refine_by_full_metric(e, cache, [seed], RefineParams(full_evals=20, children=4))
    assert X == [] and cache.n_requested("full") == 1
    base = cache.baseline("full")
    rows = [
        _candidate_row(0, f, f, full_acceptable(f, base, e.params))
        for f in [exe.score(seed, "full")]
    ]
    res = optimize(e, progress=False)
    ch = _choose_among(e, res, [seed], [exe.score(seed, "full")], rows, base, workers=1,
                       measure=False, t0=0.0)  # fmt: skip
    assert ch.fallback and ch.x is None and ch.scores == base
    assert "the geodesic field is returned" in ch.message


def test_fine_cache_scores_each_distinct_design_once(part):
    e = Evaluator(part, OptimizeParams(nb=(4, 4), pop_size=8, n_gen=1, layer_budget=None))
    exe = _Analytic(e)
    cache = _analytic_cache(e, exe)
    rng = np.random.default_rng(2)
    x = rng.uniform(e.xl, e.xu)
    y = x.copy()
    y[0] += 1e-9  # the same centre tets: the same design
    g = e.geodesic_x(rng)
    out = cache.scores([x, y, g, x], "full")
    assert exe.calls == [("full", 1)] and out[0] == out[1] == out[3]
    assert out[2] == cache.baseline("full")  # all values 1: answered by the baseline
    cache.scores([y], "full")
    assert exe.calls == [("full", 1)] and cache.n_requested("full") == 1
    cache.scores([x], "sliced")
    assert exe.calls == [("full", 1), ("sliced", 1)]


def test_killed_full_stage_resumes_to_the_same_choice(part, tmp_path):
    """A checkpoint keeps every sliced / full evaluation after each batch: cut its fine archive
    to what a kill mid-stage leaves, resume, and the run ends with the uninterrupted choice,
    scoring only what was lost."""
    from dataclasses import replace as dc_replace

    from curvelab.checkpoint import save_checkpoint
    from curvelab.metrics import MetricParams
    from curvelab.optimize import RefineParams, optimize_model

    params = OptimizeParams(**{**SMALL, "rbf": RBFParams(layer_height=0.8), "layer_budget": None})
    mp = MetricParams(remesh=False)
    rp = RefineParams(full_evals=8, children=3)
    ck = tmp_path / "c.npz"
    run = optimize_model(part, params, metric_params=mp, rerank=3, refine=rp, checkpoint=ck,
                         progress=False)  # fmt: skip
    st = load_checkpoint(ck)
    n_full = sum(s.source == "full" for _, s in st.fine)
    assert run.choice.n_full == 8 and n_full == 9  # and the geodesic field
    assert len(run.choice.refine_history) >= 1 and len(st.fine_history) >= 1
    cut = tmp_path / "cut.npz"
    half = len(st.fine) // 2
    save_checkpoint(cut, dc_replace(st, fine=st.fine[:half], fine_history=[]))
    again = optimize_model(part, params, metric_params=mp, rerank=3, refine=rp,
                           checkpoint=tmp_path / "d.npz", resume=cut, progress=False)  # fmt: skip
    assert again.choice.scores == run.choice.scores
    assert again.choice.message == run.choice.message
    assert [r["VE_full"] for r in again.choice.candidates] == [
        r["VE_full"] for r in run.choice.candidates
    ]
    assert len(load_checkpoint(tmp_path / "d.npz").fine) == len(st.fine)
    # other metric parameters: its full scores do not count for this run
    with pytest.raises(InputError, match="other metric parameters"):
        optimize_model(part, params, metric_params=MetricParams(remesh=False, h_max=0.95),
                       rerank=3, refine=rp, resume=ck, progress=False)  # fmt: skip


def test_refine_params_are_checked():
    from curvelab.optimize import RefineParams, optimize_model

    with pytest.raises(InputError, match="full_evals: expected an integer >= 0"):
        RefineParams(full_evals=-1)
    with pytest.raises(InputError, match="children"):
        RefineParams(children=0)
    with pytest.raises(InputError, match="sigma: must be > 0"):
        RefineParams(sigma=0.0)
    with pytest.raises(InputError, match="refine: expected RefineParams"):
        optimize_model(sheared_box(0.0), refine="many")


def test_rerank_then_stage_on_one_cache_scores_each_design_once(part):
    """What ``curvelab tables`` does after its GA: the re-rank and the full-metric stage on one
    :class:`FineCache` (its own pool), the geodesic field's known scores passed in."""
    from curvelab.design import full_metrics
    from curvelab.metrics import MetricParams
    from curvelab.optimize import (
        FineCache,
        RefineParams,
        choose_by_full_metric,
        full_acceptable,
        refine_choice,
    )

    params = OptimizeParams(**{**SMALL, "rbf": RBFParams(layer_height=0.8), "layer_budget": None})
    e = Evaluator(part, params, metric_params=MetricParams(remesh=False))
    res = optimize(e, progress=False)
    base = full_metrics(e, e.geodesic)[0]
    with FineCache.on_pool(e, 1) as cache:
        first = choose_by_full_metric(e, res, 3, baseline=base, cache=cache, measure=False)
        ch = refine_choice(e, res, first, cache, RefineParams(full_evals=6, children=3))
    assert ch.rerank is first and first.metrics is None and ch.metrics is not None
    assert ch.baseline == base and cache.computed["full"] == ch.n_full <= 6
    assert len(ch.candidates) == len(ch.X) >= len(first.X)
    assert ch.fallback or full_acceptable(ch.scores, base, params)
