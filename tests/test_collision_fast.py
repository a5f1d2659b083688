"""The fast checker: its tree (layers, then space) and its agreement with analytic truth and with
the brute-force checker, on synthetic paths and on the kitten."""

from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import make_toolpath
from curvelab.collision import Nozzle, PrintedPart, check_collisions, checked_points

SLIM = Nozzle(
    cone_half_angle=10.0, cone_height=10.0, holder_diameter=4.0, holder_height=40.0, body=()
)


def _rings(seed: int, sizes=(40, 90, 25, 60, 120, 10, 75), order=None):
    """Stacked wavy rings of uneven size (so layer runs fall anywhere in the tree), with noisy
    nozzle axes; ``order`` prints the layers in that order (indices need not rise)."""
    rng = np.random.default_rng(seed)
    P, L, T = [], [], []
    for k in order if order is not None else range(len(sizes)):
        n = sizes[k]
        t = np.linspace(0, 2 * np.pi, n, endpoint=False)
        r = 6.0 + 0.15 * n / 10 + 0.8 * np.sin(3 * t + k)
        z = 0.5 * (k + 1) + 0.6 * np.cos(2 * t)
        P.append(np.stack([r * np.cos(t), r * np.sin(t), z], axis=1))
        L.append(np.full(n, k))
        tr = np.zeros(n, bool)
        tr[0] = True
        T.append(tr)
    P = np.vstack(P)
    D = np.array([0, 0, 1.0]) + rng.normal(scale=0.6, size=(len(P), 3))
    D /= np.linalg.norm(D, axis=1, keepdims=True)
    return make_toolpath(P, D, np.concatenate(L), np.concatenate(T))


@pytest.mark.parametrize("leaf", [1, 3, 4, 16])
def test_the_tree_splits_layers_at_their_boundaries_then_space_at_the_median(leaf):
    tp = _rings(0)
    part = PrintedPart(tp, leaf=leaf, max_piece=0.7)
    layer = tp.layer[part.laid]
    mid = 0.5 * (part.start + part.end)
    s = len(part.laid)
    assert s > 200
    bounds = np.flatnonzero(layer[1:] != layer[:-1]) + 1
    # the pieces of one layer stay together, layers in print order
    assert len(bounds) == len(np.unique(tp.layer)) - 1
    levels = part._levels
    assert levels[0][4].tolist() == [0] and levels[0][5].tolist() == [s]
    covered = np.zeros(s, np.int64)
    for depth, (rows, first, argfirst, kid, S, E) in enumerate(levels):
        is_leaf = kid < 0
        assert (E - S > 0).all()
        assert ((E - S <= leaf) == is_leaf).all()
        for a, b in zip(S[is_leaf], E[is_leaf], strict=True):
            covered[a:b] += 1
        # boxes, slabs, first-laid times and witnesses hold their pieces
        for i, (a, b) in enumerate(zip(S, E, strict=True)):
            X = np.vstack([part.start[a:b], part.end[a:b]])
            c, e, n, t, rad = rows[i, 0:3], rows[i, 3:6], rows[i, 6:9], rows[i, 9], rows[i, 10]
            assert (np.abs(X - c) <= e + 1e-5).all()
            assert rad >= np.linalg.norm(e) - 1e-5
            if np.linalg.norm(n) > 0.5:
                assert (np.abs((X - c) @ n) <= t + 1e-4).all()
            assert first[i] == part.laid[a:b].min()
            assert a <= argfirst[i] < b and part.laid[argfirst[i]] == first[i]
        if depth + 1 == len(levels):
            assert is_leaf.all()
            break
        nS, nE = levels[depth + 1][4], levels[depth + 1][5]
        for i in np.flatnonzero(~is_leaf):
            a, b, j = S[i], E[i], kid[i]
            assert nS[j] == a and nE[j] == nS[j + 1] and nE[j + 1] == b
            cut = nS[j + 1]
            inside = bounds[(bounds > a) & (bounds < b)]
            if len(inside):  # several layers: the boundary nearest the middle
                assert cut in inside
                assert abs(cut - (a + b) / 2) == np.abs(inside - (a + b) / 2).min()
            else:  # one layer: the median along the longest axis of the midpoints' box
                M = mid[a:b]
                ax = np.argmax(M.max(axis=0) - M.min(axis=0))
                assert cut == (a + b) // 2
                assert M[: cut - a, ax].max() <= M[cut - a :, ax].min()
    assert (covered == 1).all()  # the leaves partition the pieces


def test_the_tree_keeps_every_bead_piece():
    tp = _rings(1)
    part = PrintedPart(tp, max_piece=0.7)
    P = np.asarray(tp.points)
    for k in np.flatnonzero(~tp.travel[1:]) + 1:
        on = part.laid == k
        L = np.linalg.norm(P[k] - P[k - 1])
        assert on.sum() == max(1, math.ceil(L / 0.7 - 1e-9))
        assert np.isclose(np.linalg.norm(part.end[on] - part.start[on], axis=1).sum(), L)


def _line_part():
    """One straight bead along x from -40 to 40 mm at the origin."""
    x = np.linspace(-40, 40, 81)
    P = np.stack([x, np.zeros_like(x), np.zeros_like(x)], axis=1)
    tr = np.zeros(len(P), bool)
    tr[0] = True
    return make_toolpath(P, np.tile([0, 0, 1.0], (len(P), 1)), np.zeros(len(P)), tr)


@pytest.mark.parametrize("nozzle", [Nozzle(), SLIM], ids=["V6", "slim"])
def test_a_straight_bead_hits_the_part_of_the_nozzle_at_its_height_analytically(nozzle):
    # the axis lies in the y-z plane, so the bead (along x) keeps one height a over the tip
    # plane and its nearest approach to the axis is r (at x = 0): it is inside part j iff
    # a lies in j's height range (above the ignore plane, below the top by the tolerance) and
    # r < radius_j(a) - tolerance
    tol, lower = 0.1, 0.5
    part = PrintedPart(_line_part(), platform=False)
    rng = np.random.default_rng(0)
    k = 4000
    a = rng.uniform(-1.0, nozzle.height + 1.0, k)
    radius = np.where(np.isfinite(nozzle.radius(a)), nozzle.radius(a), 0.0)
    r = np.abs(radius - tol + rng.normal(scale=1.5, size=k))  # many near the surface
    th = rng.uniform(-1.2, 1.2, k)
    axes = np.stack([np.zeros(k), np.sin(th), np.cos(th)], axis=1)
    w = a[:, None] * axes + r[:, None] * np.stack([np.zeros(k), np.cos(th), -np.sin(th)], 1)
    tips = -w  # the bead's nearest point relative to the tip is w
    parts = nozzle.parts()
    want = np.full(k, -1)
    for j, (_, a0, a1, r0, r1) in enumerate(parts):
        rj = r0 + (r1 - r0) * (a - a0) / (a1 - a0)
        inside = (a > max(a0, lower)) & (a < min(a1, nozzle.height - tol)) & (r < rj - tol)
        want[inside] = j
    # keep away from the boundaries by more than rounding
    edges = np.array([p[1] for p in parts] + [nozzle.height - tol, lower])
    far = (np.abs(a[:, None] - edges[None, :]).min(axis=1) > 1e-6) & (
        np.abs(r - (radius - tol)) > 1e-6
    )
    got, wit = part.hits(nozzle, tips, axes, np.full(k, len(part.laid) + 1000), np.full(k, lower))
    assert (want[far] >= 0).sum() > 500 and (want[far] < 0).sum() > 500
    assert np.array_equal(got[far], want[far])
    hit = got >= 0
    assert np.allclose(wit[hit][:, 1:], 0.0)  # witnesses lie on the bead
    brute, _ = part.hits(nozzle, tips, axes, np.full(k, 10**6), np.full(k, lower), method="brute")
    assert np.array_equal(got, brute)


@pytest.mark.parametrize("leaf", [1, 4, 16])
def test_layers_printed_out_of_order_agree_with_brute_force(leaf):
    tp = _rings(2, order=[0, 2, 1, 4, 3, 6, 5])
    part = PrintedPart(tp, up=(0, 0, 1), floor=-0.5, leaf=leaf)
    for nz in (Nozzle(), SLIM):
        fast = check_collisions(tp, part, nz)
        brute = check_collisions(tp, part, nz, method="brute")
        assert 20 < fast.hits < fast.checked
        assert np.array_equal(fast.kind, brute.kind) and np.array_equal(fast.part, brute.part)


def test_a_part_of_one_bead_piece():
    tp = make_toolpath([[0, 0, 0], [1, 0, 0], [0.5, 0, -1.0]], [[0, 0, 1.0]] * 3, [0, 0, 1],
                       [True, False, True])  # fmt: skip
    part = PrintedPart(tp, platform=False)
    assert len(part.laid) == 1 and len(part._levels) == 1
    nz = Nozzle()
    tips = np.array([[0.5, 0, -0.8], [0.5, 0, -1.5], [0.5, 3.0, -1.5]])  # the bead at a = 0.8
    got, _ = part.hits(nz, tips, np.tile([0, 0, 1.0], (3, 1)), np.full(3, 2), np.full(3, 0.5))
    assert got.tolist() == [nz.part_names.index("tip"), nz.part_names.index("cone"), -1]


@pytest.fixture(scope="module")
def kitten_path(kitten):
    from curvelab.pipeline import SliceParams, slice_model
    from curvelab.toolpath import ToolpathParams, build_toolpath, plan_geometry

    sliced = slice_model(kitten, SliceParams(layer_height=1.0))
    params = ToolpathParams()
    geom, _ = plan_geometry(sliced.layers, params)
    tp = build_toolpath(geom, params, alpha=0.0, beta=1.0)
    return tp, kitten.up, float((kitten.V @ kitten.up).min())


def test_the_kitten_check_agrees_with_brute_force_on_a_sample(kitten_path):
    tp, up, floor = kitten_path
    part = PrintedPart(tp, up=up, floor=floor)
    nz = Nozzle()
    full = check_collisions(tp, part, nz)
    assert full.hits > 500
    rng = np.random.default_rng(0)
    sample = np.union1d(
        rng.choice(checked_points(tp), 120, replace=False),
        rng.choice(np.flatnonzero(full.hit), 40, replace=False),
    )
    brute = check_collisions(tp, part, nz, points=sample, method="brute")
    assert brute.hits >= 40
    assert np.array_equal(brute.kind[sample], full.kind[sample])
    assert np.array_equal(brute.part[sample], full.part[sample])
    # witnesses: laid bead points inside the reported part, by the tolerance
    i = np.flatnonzero(full.hit & (full.kind != 3))
    w = full.witness[i] - tp.points[i]
    a = np.einsum("ij,ij->i", w, tp.directions[i])
    r = np.sqrt(np.maximum(np.einsum("ij,ij->i", w, w) - a * a, 0))
    pa = np.array([p[1:] for p in nz.parts()])[full.part[i]]
    assert ((a >= pa[:, 0] - 1e-9) & (a <= pa[:, 1] + 1e-9)).all()
    rp = pa[:, 2] + (pa[:, 3] - pa[:, 2]) * (a - pa[:, 0]) / (pa[:, 1] - pa[:, 0])
    assert (r < rp - 0.1 + 1e-9).all()


def test_the_kitten_check_does_not_depend_on_the_leaf_size(kitten_path):
    tp, up, floor = kitten_path
    ref = check_collisions(tp, PrintedPart(tp, up=up, floor=floor), Nozzle())
    for leaf in (1, 16):
        rep = check_collisions(tp, PrintedPart(tp, up=up, floor=floor, leaf=leaf), Nozzle())
        assert np.array_equal(rep.kind, ref.kind) and np.array_equal(rep.part, ref.part), leaf
