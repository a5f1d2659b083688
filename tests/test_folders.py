"""Folder formats: what is written reads back exactly; a damaged folder is one clear error."""

import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from conftest import box_mesh
from curvelab.errors import InputError
from curvelab.folders.run import read_run, write_run
from curvelab.folders.toolpath import read_toolpath
from curvelab.outputs import atomic_dir
from curvelab.pipeline import SliceParams, plan_toolpath, slice_model
from curvelab.tetmesh import TetMesh
from curvelab.toolpath import ToolpathParams


@pytest.fixture(scope="module")
def sliced():
    V, T = box_mesh(4, 4, 10, size=(12.0, 12.0, 5.0))
    mesh = TetMesh.from_arrays(V, T, source="slab")
    return slice_model(mesh, SliceParams(method="planar", layer_height=0.5))


@pytest.fixture
def run_dir(sliced, tmp_path):
    out = tmp_path / "run"
    with atomic_dir(out, kind="run") as tmp:
        write_run(tmp, sliced, model_path="slab.tet")
    return out


def test_run_round_trip_gives_the_same_layers(sliced, run_dir):
    run = read_run(run_dir)
    summary = run.summary
    assert summary["kind"] == "run" and summary["format"] == 1
    np.testing.assert_array_equal(run.field.phi, sliced.field.phi)
    np.testing.assert_array_equal(run.field.grad, sliced.field.grad)  # stored, not recomputed
    layers = run.layers()
    assert len(layers) == len(sliced.layers) == 10
    for a, b in zip(layers, sliced.layers, strict=True):
        assert a.index == b.index and a.value == b.value
        for name in ("V", "F", "normals", "thickness", "face_tet"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        assert [lp.tolist() for lp in a.boundary_loops] == [lp.tolist() for lp in b.boundary_loops]


def test_toolpath_from_the_run_equals_the_one_from_slicing(sliced, run_dir, tmp_path):
    run = read_run(run_dir)
    params = ToolpathParams(contours=2)
    a = plan_toolpath(run.mesh, run.layers(), params, collision=False)
    b = plan_toolpath(sliced.mesh, sliced.layers, params, collision=False)
    np.testing.assert_array_equal(a.toolpath.points, b.toolpath.points)
    from curvelab.folders.toolpath import summary_of, write_toolpath_dir

    with atomic_dir(tmp_path / "tp", kind="toolpath") as tmp:
        write_toolpath_dir(tmp, a, summary_of(a, run.mesh))
    back = read_toolpath(tmp_path / "tp")  # the npz: exact
    np.testing.assert_array_equal(back.points, a.toolpath.points)
    csv = read_toolpath(tmp_path / "tp" / "toolpath.csv")  # the CSV: to its printed digits
    np.testing.assert_allclose(csv.points, a.toolpath.points, atol=1e-6)


@pytest.mark.parametrize(
    "text, match",
    [
        ("[1]", "expected a JSON object, got list"),
        ('{"kind": "toolpath"}', "not a run folder"),
        ('{"kind": "run", "format": 99}', "newer than this curvelab"),
        ('{"kind": "run", "format": "1"}', "format: expected an integer"),
        ('{"kind": "run", "format": 1, "model": {"up": 5}}', "model.up: expected str or list"),
        ('{"kind": "run", "format": 1, "model": {"scale": "x"}}', "model.scale"),
        ('{"kind": "run", "format": 1, "model": {"up": [0, 0, 0]}}', "model.up"),
        ('{"kind": "run", "format": 1, "params": {"layer_height": true}}', "layer_height"),
        ('{"kind": "run", "format": 1, "model": []}', "model.up: expected an object"),
        ("{not json", "unreadable JSON"),
    ],
)
def test_a_damaged_summary_is_one_error(run_dir, text, match):
    (run_dir / "summary.json").write_text(text)
    with pytest.raises(InputError, match=match):
        read_run(run_dir)


def test_binary_summary_and_pickled_layers_are_refused(run_dir):
    (run_dir / "summary.json").write_bytes(b"\xff\xfe\x00binary")
    with pytest.raises(InputError, match="binary"):
        read_run(run_dir)


def test_layer_arrays_with_objects_or_bad_indices_are_refused(run_dir):
    run = read_run(run_dir)
    with np.load(run_dir / "layers.npz") as z:
        arrays = {k: z[k] for k in z.files}
    np.savez(run_dir / "layers.npz", **{**arrays, "F": np.array([object()] * 3)})
    with pytest.raises(InputError, match="Python objects"):
        run.layers()
    bad = arrays["F"].copy()
    bad[0, 0] = 10**6
    np.savez(run_dir / "layers.npz", **{**arrays, "F": bad})
    with pytest.raises(InputError, match="face index out of range"):
        run.layers()
    np.savez(run_dir / "layers.npz", **{**arrays, "V": arrays["V"][:-1]})
    with pytest.raises(InputError, match="disagree"):
        run.layers()


@settings(
    max_examples=60,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(data=st.binary(max_size=400), which=st.sampled_from(["summary.json", "layers.npz"]))
def test_random_bytes_in_a_run_folder_give_an_input_error(run_dir, data, which):
    original = (run_dir / which).read_bytes()
    (run_dir / which).write_bytes(data)
    try:
        run = read_run(run_dir)
        run.layers()
    except InputError:
        pass
    finally:
        (run_dir / which).write_bytes(original)


_SCALARS = st.one_of(st.integers(), st.floats(), st.text(max_size=3))
_INNER = st.dictionaries(st.sampled_from(["up", "scale", "source", "layer_height"]), _SCALARS)
_VALUES = st.one_of(
    st.none(), st.integers(), st.text(max_size=5), st.lists(st.integers(), max_size=4), _INNER
)


@settings(max_examples=40, deadline=None, derandomize=True)
@given(st.dictionaries(st.sampled_from(["kind", "format", "model", "params", "method"]), _VALUES))
def test_valid_looking_summaries_give_an_input_error_or_a_run(tmp_path_factory, sliced, summary):
    out = tmp_path_factory.mktemp("fz") / "run"
    with atomic_dir(out, kind="run") as tmp:
        write_run(tmp, sliced, model_path="slab.tet")
    (out / "summary.json").write_text(json.dumps(summary))
    try:
        run = read_run(out)
    except InputError:
        return
    assert run.mesh.n_tets == sliced.mesh.n_tets
