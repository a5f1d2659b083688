"""Toolpaths (paper §3.2, Eq. 12–13): contours, joins, nozzle vectors, extrusion, outputs, CLI."""

from __future__ import annotations

import base64
import json
import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from scipy.spatial import Delaunay

from conftest import box_mesh
from curvelab.errors import InputError
from curvelab.layers import Layer
from curvelab.meshops import boundary_loops, islands, vertex_normals
from curvelab.toolpath import (
    Toolpath,
    ToolpathParams,
    build_toolpath,
    contour_values,
    extrusion,
    iso_contours,
    layer_paths,
    mean_normal,
    nozzle_directions,
    overhang_check,
    plan_geometry,
    plan_toolpath,
    print_time,
    toolpath_csv,
    toolpath_vtp,
    waypoints_text,
)


def _layer(V, F, index=0, thickness=0.5):
    F = np.asarray(F, np.int64)
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    flip = n[:, 2] < 0
    F[flip] = F[flip][:, [0, 2, 1]]
    return Layer(
        index=index,
        value=float(index),
        V=V,
        F=F,
        normals=vertex_normals(V, F),
        face_tet=np.zeros(len(F), np.int64),
        boundary_loops=boundary_loops(F),
        thickness=np.full(len(V), float(thickness)),
    )


def disk(R=10.0, h=0.5, z=0.0, index=0, hole=0.0, centre=(0.0, 0.0)):
    """Rings of points every h, Delaunay, minus the triangles inside ``hole``."""
    pts = [[0.0, 0.0]] if hole == 0 else []
    for r in np.arange(max(h, hole), R + 1e-9, h):
        n = max(6, int(round(2 * np.pi * r / h)))
        t = np.arange(n) * 2 * np.pi / n + 0.37 * r
        pts += list(np.c_[r * np.cos(t), r * np.sin(t)])
    P = np.array(pts)
    F = Delaunay(P).simplices
    if hole:
        c = P[F].mean(axis=1)
        F = F[np.linalg.norm(c, axis=1) > hole]
    V = np.c_[P + np.asarray(centre), np.full(len(P), z)]
    return _layer(V, F, index=index)


def cap(Rs=20.0, rim=12.0, h=0.5):
    """A spherical cap of radius Rs (centre at the origin) seen from +z, up to radius ``rim``."""
    L = disk(R=rim, h=h)
    x, y = L.V[:, 0], L.V[:, 1]
    V = np.c_[x, y, np.sqrt(Rs**2 - x**2 - y**2)]
    return _layer(V, L.F)


def test_disk_contours_are_concentric_circles_at_the_line_width():
    L = disk(R=10.0)
    r = layer_paths(L, ToolpathParams(fill=True))
    rad = np.linalg.norm(r["points"][:, :2], axis=1)
    levels = np.unique(r["level"])
    assert len(levels) == 10  # 0.5, 1.5, ..., 9.5 mm from the boundary
    for k in levels:
        s = r["level"] == k
        want = 10.0 - (k + 0.5)
        # marching-triangle chords cut inside a circle by up to h^2 / (8 r) on this 0.5 mm mesh
        tol = 0.01 + 0.25 / (8 * want) + 0.06 / want
        assert np.abs(rad[s] - want).max() < tol, (k, rad[s].min(), rad[s].max())
    g5 = layer_paths(L, ToolpathParams(contours=5))
    assert np.unique(g5["level"]).tolist() == [0, 1, 2, 3, 4]


def test_no_jump_longer_than_the_line_width_inside_an_island():
    w = 1.0
    for L in (disk(R=10.0), disk(R=12.0, hole=4.0), cap()):
        g, _ = plan_geometry([L], ToolpathParams(fill=True, line_width=w))
        seg = np.linalg.norm(np.diff(g.points, axis=0), axis=1)
        printing = ~g.travel[1:]
        same_loop = np.diff(g.loop) == 0
        assert not g.travel[1:][same_loop].any()
        assert seg[same_loop].max() <= w + 1e-9  # inside a contour: the segment limit
        conn = ~same_loop & printing  # connectors from one loop to the next: about one width
        assert conn.sum() >= 3
        assert np.all((seg[conn] > 0.7 * w) & (seg[conn] < 1.3 * w)), seg[conn]
        # the toolpath itself: nothing printed longer than the link limit
        tp = build_toolpath(g, ToolpathParams(fill=True, line_width=w))
        s2 = np.linalg.norm(np.diff(tp.points, axis=0), axis=1)
        assert s2[~tp.travel[1:]].max() <= 1.5 * w + 1e-9


def test_hole_loops_are_joined_and_far_connectors_are_travels():
    L = disk(R=12.0, hole=4.0)
    g, rep = plan_geometry([L], ToolpathParams(contours=3))
    assert rep["islands"] == 1 and rep["skipped_islands"] == 0
    # level 0 has a loop round the outside and one round the hole: the hop between is a travel
    assert g.travel.sum() >= 2
    radii = np.linalg.norm(g.points[:, :2], axis=1)
    assert radii.min() < 5.0 and radii.max() > 11.0


def test_islands_are_separate_and_each_starts_with_a_travel():
    a, b = disk(R=5.0), disk(R=5.0, centre=(20.0, 0.0))
    V = np.vstack([a.V, b.V])
    F = np.vstack([a.F, b.F + len(a.V)])
    L = _layer(V, F)
    assert len(islands(L.F)) == 2
    g, rep = plan_geometry([L], ToolpathParams())
    assert rep["islands"] == 2
    assert set(np.unique(g.island).tolist()) == {0, 1}
    starts = np.flatnonzero(np.diff(g.island) != 0) + 1
    assert g.travel[0] and g.travel[starts].all()


def test_seams_are_staggered_unless_aligned():
    layers = [disk(R=8.0, z=0.5 * (k + 1), index=k) for k in range(4)]

    def first_angles(seam):
        g, _ = plan_geometry(layers, ToolpathParams(seam=seam))
        firsts = [np.flatnonzero(g.layer == k)[0] for k in range(4)]
        return np.degrees(np.arctan2(g.points[firsts, 1], g.points[firsts, 0]))

    stag = first_angles("stagger")
    d = (np.diff(stag) + 180) % 360 - 180
    assert np.all(np.abs(d) > 20)  # golden-angle turns, not one line
    al = first_angles("aligned")
    assert np.ptp(al) < 5


def test_alpha0_beta1_gives_the_layer_normals_and_alpha1_the_mean_normal():
    L = cap(Rs=20.0, rim=12.0)
    g, _ = plan_geometry([L], ToolpathParams())
    tp = build_toolpath(g, ToolpathParams(travel_lift=0), alpha=0.0, beta=1.0)
    assert np.allclose(tp.directions, g.normals)
    exact = tp.points / np.linalg.norm(tp.points, axis=1, keepdims=True)  # sphere normals
    ang = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", tp.directions, exact), -1, 1)))
    assert ang.max() < 1.0  # interpolated vertex normals on a 0.5 mm mesh of a 20 mm sphere
    tp1 = build_toolpath(g, ToolpathParams(travel_lift=0), alpha=1.0, beta=0.0)
    avg = mean_normal(L.V, L.F)
    assert np.allclose(tp1.directions, avg)
    assert np.allclose(avg, [0, 0, 1], atol=1e-9)  # symmetric cap
    # Eq. 12 by hand at one point
    a, b = 0.35, 0.65
    v = a * avg + b * g.normals[7]
    assert np.allclose(nozzle_directions(g.normals[7:8], avg, a, b)[0], v / np.linalg.norm(v))


def test_extrusion_matches_a_hand_computation():
    P = np.array([[0, 0, 0], [10, 0, 0], [10, 5, 0], [30, 5, 0], [30, 8, 0]], float)
    h = np.array([0.4, 0.4, 0.6, 0.5, 0.5])
    travel = np.array([True, False, False, True, False])
    E = extrusion(P, h, travel, ToolpathParams())
    k = 0.7 * 1.0 / (math.pi * 0.875**2)
    e1 = k * 10 * 0.4
    e2 = e1 + k * 5 * 0.5  # mean of 0.4 and 0.6
    e3 = e2  # travel
    e4 = e3 + k * 3 * 0.5
    assert np.allclose(E, [0, e1, e2, e3, e4], rtol=1e-12)
    assert np.all(np.diff(E) >= 0)


def test_print_time_from_feed_rates():
    L = disk(R=6.0)
    p = ToolpathParams(print_speed=10.0, travel_speed=50.0)
    tp = plan_toolpath([L], p)
    t = print_time(tp, p)
    seg = np.linalg.norm(np.diff(tp.points, axis=0), axis=1)
    assert t["print_s"] == pytest.approx(seg[~tp.travel[1:]].sum() / 10.0)
    assert t["total_s"] == pytest.approx(t["print_s"] + seg[tp.travel[1:]].sum() / 50.0)


def test_travel_lift_rises_along_the_nozzle_vector():
    a, b = disk(R=4.0, index=0, z=0.5), disk(R=4.0, index=1, z=1.0)
    g, _ = plan_geometry([a, b], ToolpathParams())
    tp = build_toolpath(g, ToolpathParams(travel_lift=3.0))
    j = np.flatnonzero(tp.travel)[1:]  # every travel after the first point
    assert len(tp) == len(g) + 2 * (len(np.flatnonzero(g.travel)) - 1)
    up = tp.points[j] - tp.points[j - 1]
    assert np.any(np.isclose(up[:, 2], 3.0) | np.isclose(up[:, 2], -3.0))


def test_contour_values_g_and_fill():
    D = np.array([0.0, 3.2, 7.9])
    assert np.allclose(contour_values(D, 1.0, 5), [0.5, 1.5, 2.5, 3.5, 4.5])
    assert np.allclose(contour_values(D, 1.0, None), 0.5 + np.arange(8))
    assert len(contour_values(np.array([0.0, 0.3]), 1.0, None)) == 0


def test_iso_contours_are_closed_and_counter_clockwise():
    L = disk(R=5.0)
    D = 5.0 - np.linalg.norm(L.V[:, :2], axis=1)
    cs = iso_contours(L.V, L.F, D, 2.0)
    assert len(cs) == 1 and cs[0].closed
    P = cs[0].points
    area = 0.5 * np.sum(P[:, 0] * np.roll(P[:, 1], -1) - np.roll(P[:, 0], -1) * P[:, 1])
    assert area == pytest.approx(np.pi * 3.0**2, rel=0.02)  # positive: counter-clockwise


@pytest.mark.parametrize(
    "kw, needle",
    [
        ({"line_width": 0}, "line_width"),
        ({"contours": 0}, "contours"),
        ({"alpha": -0.1}, "alpha"),
        ({"alpha": 0.0, "beta": 0.0}, "alpha, beta"),
        ({"seam": "spiral"}, "seam"),
        ({"mean_normal": "part"}, "mean_normal"),
        ({"mu": 3.0}, "mu"),
        ({"print_speed": float("nan")}, "print_speed"),
    ],
)
def test_bad_parameters_name_the_argument(kw, needle):
    with pytest.raises(InputError, match=needle):
        ToolpathParams(**kw)


def test_writers_round_trip():
    L = disk(R=4.0)
    tp = plan_toolpath([L], ToolpathParams())
    txt = waypoints_text(tp, 0).splitlines()
    assert len(txt) == len(tp)
    row = np.array(txt[3].split(), float)
    assert np.allclose(row, np.r_[tp.points[3], tp.directions[3]], atol=1e-6)
    csv = toolpath_csv(tp).splitlines()
    assert csv[0] == "x,y,z,nx,ny,nz,E,h,layer,island,travel"
    assert len(csv) == len(tp) + 1
    last = csv[-1].split(",")
    assert float(last[6]) == pytest.approx(tp.extrusion[-1], abs=1e-6)
    root = ET.fromstring(toolpath_vtp(tp))
    piece = root.find("PolyData/Piece")
    assert int(piece.get("NumberOfPoints")) == len(tp)

    def arr(name):
        el = [d for d in root.iter("DataArray") if d.get("Name") == name][0]
        raw = base64.b64decode(el.text)
        size = int(np.frombuffer(raw[:8], "<u8")[0])
        return np.frombuffer(raw[8 : 8 + size], "<f8" if el.get("type") == "Float64" else "<i8")

    assert np.allclose(arr("Points").reshape(-1, 3), tp.points)
    assert np.allclose(arr("direction").reshape(-1, 3), tp.directions)
    assert int(piece.get("NumberOfLines")) >= 1


def _frustum_mesh(r_bottom, r_top, height, n=24):
    from curvelab.mesher import tetrahedralize
    from curvelab.tetmesh import TetMesh

    t = np.arange(n) * 2 * np.pi / n
    bot = np.c_[r_bottom * np.cos(t), r_bottom * np.sin(t), np.zeros(n)]
    top = np.c_[r_top * np.cos(t), r_top * np.sin(t), np.full(n, height)]
    V = np.vstack([bot, top, [[0, 0, 0]], [[0, 0, height]]])
    cb, ct = 2 * n, 2 * n + 1
    F = []
    for i in range(n):
        j = (i + 1) % n
        F += [[i, j, n + j], [i, n + j, n + i], [cb, j, i], [ct, n + i, n + j]]
    Vt, Tt = tetrahedralize(V, np.array(F), max_volume=4.0)
    return TetMesh.from_arrays(Vt, Tt, up="+z")


def test_overhang_check_flags_an_overhanging_wall_only():
    from curvelab.field import planar_field
    from curvelab.layers import layer_values, slice_field

    for r_top, expect in ((10.0, False), (22.0, True)):
        mesh = _frustum_mesh(10.0, r_top, 8.0)
        f = planar_field(mesh)
        layers = slice_field(mesh, f.phi, layer_values(f.phi, 1.0), grad=f.grad)
        rep = overhang_check(layers, mesh)  # P_V = the layer normal = +z
        if expect:  # the wall leans out by atan(12/8) = 56 deg: 146 deg from +z
            assert rep.violations > 0.8 * rep.checked
            assert rep.max_angle_deg == pytest.approx(90 + math.degrees(math.atan(12 / 8)), abs=2)
            assert set(rep.per_layer) <= {L.index for L in layers}
        else:
            assert rep.violations == 0 and rep.max_angle_deg < 95


def test_plan_toolpath_reports_progress_and_keeps_the_contract():
    layers = [disk(R=5.0, z=0.5 * (k + 1), index=k) for k in range(3)]
    seen = []

    def progress(it, desc=None):
        seen.append(desc)
        return it

    tp = plan_toolpath(layers, ToolpathParams(), progress=progress)
    assert seen == ["toolpath"]
    assert isinstance(tp, Toolpath)
    n = len(tp)
    assert tp.points.shape == (n, 3) and tp.directions.shape == (n, 3)
    assert np.allclose(np.linalg.norm(tp.directions, axis=1), 1.0)
    assert tp.travel[0] and np.all(np.diff(tp.extrusion) >= 0)
    assert np.all(np.diff(tp.layer) >= 0)


def test_cli_toolpath_writes_the_outputs(tmp_path, capsys):
    from curvelab.cli import main
    from curvelab.io import write_tet
    from curvelab.machine.gcode import gcode_to_toolpath

    V, T = box_mesh(4, 4, 3, size=(12.0, 12.0, 1.5))
    model = tmp_path / "slab.tet"
    write_tet(model, V, T)
    run = tmp_path / "run"
    assert main(["slice", str(model), "--method", "planar", "--out", str(run)]) == 0
    out = tmp_path / "tp"
    gcode = tmp_path / "part.gcode"
    args = [
        "toolpath",
        str(run),
        "--alpha",
        "0.3",
        "--contours",
        "3",
        "--gcode",
        str(gcode),
        "--verify",
        "--out",
        str(out),
    ]
    assert main(args) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["alpha"] == 0.3 and s["beta"] == pytest.approx(0.7)
    assert s["collision"]["hits"] == 0  # flat layers, upright nozzle
    assert s["overhang"]["violations"] == 0
    assert s["model"]["up"] == [0.0, 0.0, 1.0]
    rows = (out / "toolpath.csv").read_text().splitlines()
    assert len(rows) == s["points"] + 1
    assert len(list((out / "waypoints").glob("layer_*.txt"))) == s["layers"] == 3
    # the program (approach moves, start/end code) read back: every toolpath point in order
    assert s["gcode"]["verify"]["ok"] and s["gcode"]["worst_tip_deviation_mm"] <= 0.05
    back = gcode_to_toolpath(gcode.read_text())
    P = np.loadtxt(out / "toolpath.csv", delimiter=",", skiprows=1)
    d = np.linalg.norm(back["points"][:, None, :] - P[None, :, :3], axis=2).min(axis=0)
    assert d.max() <= 0.5e-4 * np.sqrt(3) + 1e-9  # X, Y, Z written with the profile's 4 decimals
    assert "collision points" in capsys.readouterr().out
    # bad combinations exit 2 with one line
    assert (
        main(["toolpath", str(run), "--auto-orient", "--beta", "0.5", "--out", str(tmp_path / "x")])
        == 2
    )
    assert "--beta" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
    # the automatic search: flat layers collide nowhere, so plain normals (alpha 0) win
    auto = tmp_path / "auto"
    assert main(["toolpath", str(run), "--auto-orient", "--no-remesh", "--out", str(auto)]) == 0
    s2 = json.loads((auto / "summary.json").read_text())
    assert s2["alpha"] == 0.0 and s2["collision"]["hits"] == 0
    assert s2["auto_orient"]["evaluated"][0][:2] == [0.0, 0]


def test_boundary_split_only_when_a_contour_lies_beyond_the_straight_band():
    # inside the band the straight distance to the boundary edges sets the contours, so the
    # split (more geodesic sources) changes nothing there; beyond it, it is kept
    assert ToolpathParams(contours=2).step == math.inf
    assert ToolpathParams(contours=5).step == 0.5 and ToolpathParams(fill=True).step == 0.5
    assert ToolpathParams(contours=2, boundary_step=0.25).step == 0.25
    from curvelab.toolpath.distance import distance_to_edges

    L = cap(h=1.0)
    P = {s: layer_paths(L, ToolpathParams(contours=2, boundary_step=s, simplify_tol=0))["points"]
         for s in (None, 0.5)}  # fmt: skip
    assert len(P[None]) > 50
    d = distance_to_edges(P[None], P[0.5][:-1], P[0.5][1:], k=32)  # to the other's segments
    assert d.max() < 1e-9


def _c_shape(h=0.5):
    """A flat C: a ring of radii 4 and 10 mm with a 0.6 mm wide slit, so that points on the two
    sides of the slit are 0.6 mm apart in the plane and ~40 mm apart on the surface."""
    L = disk(R=10.0, h=h, hole=4.0)
    c = L.V[L.F].mean(axis=1)
    F = L.F[~((np.abs(c[:, 1]) < 0.3) & (c[:, 0] > 0))]
    used, F = np.unique(F, return_inverse=True)
    return _layer(L.V[used], F.reshape(-1, 3))


@pytest.mark.parametrize("shape", ["disk", "cap", "c"])
@pytest.mark.parametrize("reach", [0.5, 2.25])
def test_boundary_distance_within_reach_gives_the_same_contours(shape, reach):
    from curvelab.meshops import boundary_vertices
    from curvelab.toolpath import boundary_distance
    from curvelab.toolpath.distance import _straight_within

    L = {"disk": lambda: disk(R=12.0, h=0.4, hole=3.0), "cap": cap, "c": _c_shape}[shape]()
    V, F = L.V, np.asarray(L.F, np.int64)
    src = boundary_vertices(F)
    full = boundary_distance(V, F, src, band=1.25)
    part = boundary_distance(V, F, src, band=1.25, reach=reach, straight_first=False)
    fast = boundary_distance(V, F, src, band=1.25, reach=reach)
    assert np.isfinite(part).all() and np.isfinite(fast).all()
    # the exact method on the faces within reach: same values wherever a level up to reach can
    # cut a face, larger than reach elsewhere
    longest = np.linalg.norm(V[F] - V[np.roll(F, 1, axis=1)], axis=2).max()
    near = full <= reach + longest
    assert near.sum() > 20 and (~near).sum() > 20
    assert np.array_equal(part[near], full[near])
    assert (part[~near] > reach).all()
    # decided by the straight band inside it (reach 0.5 < band 1.25), not beyond (2.25)
    decided = _straight_within(V, F, src, 1.25, reach) is not None
    assert decided == (reach < 1.25)
    # the same values on every face with a vertex below reach, larger than reach elsewhere
    low = np.zeros(len(V), bool)
    low[F[(full[F] < reach).any(axis=1)].ravel()] = True
    assert low.sum() > 20 and (~low).sum() > 20
    assert np.abs(fast[low] - full[low]).max() <= 1e-12
    assert (fast[~low] > reach).all()
    for level in np.arange(0.25, reach + 1e-9, 0.5):
        a = iso_contours(V, F, full, level)
        b = iso_contours(V, F, part, level)
        c = iso_contours(V, F, fast, level)
        assert len(a) == len(b) == len(c) > 0
        for ca, cb, cc in zip(a, b, c, strict=True):
            assert np.array_equal(ca.points, cb.points)
            assert np.array_equal(ca.face, cc.face)
            assert np.abs(ca.points - cc.points).max() <= 1e-12


def _hairpin(gap: float, h: float = 0.25):
    """A strip 40 x 4 mm folded back over itself at s = 20 (two sheets ``gap`` apart):
    ``(V, F, s)`` with each vertex's arc length ``s`` along the strip."""
    s = np.arange(0.0, 40.0 + 1e-9, h)
    t = np.arange(0.0, 4.0 + 1e-9, h)
    S, T = np.meshgrid(s, t, indexing="ij")
    a = np.clip((S - 20.0) / 1.0, 0.0, 1.0) * np.pi  # the bend: a half turn over 1 mm of s
    X = np.where(S <= 20.0, S, np.where(S >= 21.0, 41.0 - S, 20.0 + 0.5 * gap * np.sin(a) / 2))
    Z = 0.5 * gap * (1 - np.cos(a))
    V = np.c_[X.ravel(), T.ravel(), Z.ravel()]
    n = len(t)
    i, j = np.meshgrid(np.arange(len(s) - 1), np.arange(n - 1), indexing="ij")
    q = (i * n + j).ravel()
    F = np.r_[np.c_[q, q + n, q + n + 1], np.c_[q, q + n + 1, q + 1]].astype(np.int64)
    return V, F, S.ravel()


@pytest.mark.parametrize("h", [0.5, 0.25])
def test_straight_band_near_a_sheet_close_in_space_takes_the_exact_distance(h):
    """On the hairpin 0.3 mm apart, the far end of the upper sheet lies 0.3 mm above the lower
    sheet near its start: there the straight distance to the boundary edges (0.3 mm, to the
    upper sheet's end) is far below the surface distance (~1 mm). Those vertices are not
    decided by the bounds; on a 0.5 mm grid they get the exact method on the faces around
    them, on a 0.25 mm grid their paths leave the faces within reach and the exact method runs
    on those. Either way the contours are the exact method's."""
    from curvelab.meshops import boundary_edges, boundary_vertices
    from curvelab.toolpath import boundary_distance
    from curvelab.toolpath.distance import _straight_within, distance_to_edges

    V, F, _ = _hairpin(0.3, h=h)
    src = boundary_vertices(F)
    full = boundary_distance(V, F, src, band=1.25)
    part = boundary_distance(V, F, src, band=1.25, reach=0.5, straight_first=False)
    fast = boundary_distance(V, F, src, band=1.25, reach=0.5)
    assert (_straight_within(V, F, src, 1.25, 0.5) is not None) == (h == 0.5)
    B = boundary_edges(F)
    dE = distance_to_edges(V, V[B[:, 0]], V[B[:, 1]])
    fooled = (dE < 0.5) & (full > 0.9)  # close in space to the other sheet's end only
    assert fooled.sum() >= 5 and not np.isin(np.flatnonzero(fooled), src).any()
    assert np.abs(fast[fooled] - full[fooled]).max() <= 1e-9
    a, b, c = (iso_contours(V, F, D, 0.5) for D in (full, part, fast))
    assert len(a) == len(b) == len(c) > 0
    for ca, cb, cc in zip(a, b, c, strict=True):
        assert np.array_equal(ca.points, cb.points) and np.array_equal(ca.face, cc.face)
        assert np.abs(ca.points - cc.points).max() <= 1e-12


@pytest.mark.parametrize("gap", [0.6, 1.2, 3.0])
def test_boundary_distance_within_reach_on_a_folded_strip(gap):
    """A hairpin strip (two sheets ``gap`` apart, joined at x = 20) with the sources on one
    end: the far end of the other sheet is ``gap`` from them in space, ~40 mm on the surface.
    The faces near the sources then hold a piece cut off from them (the exact method answers 0
    there): that piece must not pass for near."""
    from curvelab.toolpath import boundary_distance

    h = 0.25
    V, F, S = _hairpin(gap, h)
    src = np.flatnonzero(S == 0.0)
    full = boundary_distance(V, F, src)
    part = boundary_distance(V, F, src, reach=0.5)
    assert full.max() > 35.0
    near = full <= 0.5 + 2 * h
    assert np.array_equal(part[near], full[near])
    assert (part[~near] > 0.5).all()
    a_, b_ = iso_contours(V, F, full, 0.5), iso_contours(V, F, part, 0.5)
    assert len(a_) == len(b_) == 1 and np.array_equal(a_[0].points, b_[0].points)
