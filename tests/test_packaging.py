"""environment.yml mirrors pyproject.toml's dependencies (conda users get the same set)."""

import re
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _names(specs):
    return {re.split(r"[<>=\[ ]", s.strip())[0].lower().replace("_", "-") for s in specs}


def test_environment_yml_lists_every_pip_dependency():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    wanted = _names(project["dependencies"])
    for extra, specs in project["optional-dependencies"].items():
        if extra != "all":
            wanted |= _names(specs)
    text = (ROOT / "environment.yml").read_text()
    listed = _names(m.group(1) for m in re.finditer(r"^\s*-\s+([A-Za-z0-9_.\-]+)", text, re.M))
    assert wanted - listed == set(), f"missing from environment.yml: {sorted(wanted - listed)}"
