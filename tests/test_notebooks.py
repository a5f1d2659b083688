"""Notebook hygiene: parameters first, no algorithm code, outputs stripped (nbval runs them)."""

import ast
import json
from pathlib import Path

import pytest

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))
ALLOWED_IMPORTS = ("curvelab", "IPython.display", "pathlib", "json")
FORBIDDEN = (
    ast.FunctionDef,
    ast.AsyncFunctionDef,
    ast.ClassDef,
    ast.For,
    ast.While,
    ast.Lambda,
    ast.ListComp,
    ast.DictComp,
    ast.SetComp,
    ast.GeneratorExp,
)


def _code_cells(nb):
    return [
        ("".join(c["source"]) if isinstance(c["source"], list) else c["source"])
        for c in nb["cells"]
        if c["cell_type"] == "code"
    ]


def test_there_is_a_notebook_per_stage():
    names = {p.stem[:2] for p in NOTEBOOKS}
    assert {"00", "01", "02", "04"} <= names, names


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_holds_no_algorithm_and_no_outputs(path):
    nb = json.loads(path.read_text())
    cells = _code_cells(nb)
    assert cells and cells[0].lstrip().startswith("# Parameters"), "first code cell sets parameters"
    for c in nb["cells"]:
        if c["cell_type"] == "code":
            assert c.get("outputs") == [] and c.get("execution_count") is None, (
                "outputs not stripped"
            )
    for src in cells:
        tree = ast.parse(src)
        for node in ast.walk(tree):
            assert not isinstance(node, FORBIDDEN), (
                f"algorithm code in a notebook: {ast.dump(node)[:60]}"
            )
            if isinstance(node, ast.Import):
                for a in node.names:
                    assert a.name.startswith(ALLOWED_IMPORTS), f"import {a.name}"
            if isinstance(node, ast.ImportFrom):
                assert (node.module or "").startswith(ALLOWED_IMPORTS), f"from {node.module} import"


def test_the_checker_catches_algorithm_code(tmp_path):
    bad = {
        "cells": [
            {
                "cell_type": "code",
                "source": "# Parameters\nimport numpy as np\n",
                "outputs": [],
                "execution_count": None,
            }
        ]
    }
    p = tmp_path / "bad.ipynb"
    p.write_text(json.dumps(bad))
    with pytest.raises(AssertionError, match="import numpy"):
        test_notebook_holds_no_algorithm_and_no_outputs(p)
