"""`pip install .` at the repository root builds the same module as `pip install
./crates/ctr-py`: the root pyproject.toml points maturin at the binding crate and repeats the
crate's project metadata, and cargo at the root is not affected by it."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path
from typing import Any, Dict

import pytest

from conftest import REPO

tomllib = pytest.importorskip("tomllib")  # Python >= 3.11

CRATE = REPO / "crates" / "ctr-py"


def load(path: Path) -> Dict[str, Any]:
    with path.open("rb") as f:
        result: Dict[str, Any] = tomllib.load(f)
    return result


def test_root_pyproject_builds_the_binding_crate() -> None:
    root = load(REPO / "pyproject.toml")
    crate = load(CRATE / "pyproject.toml")
    assert root["build-system"] == crate["build-system"]
    m = root["tool"]["maturin"]
    assert (REPO / m["manifest-path"]).resolve() == (CRATE / "Cargo.toml").resolve()
    assert (REPO / m["python-source"]).resolve() == (CRATE / "python").resolve()
    assert m["module-name"] == crate["tool"]["maturin"]["module-name"] == "ctr._ctr"
    # the same distribution: name, dependencies, extras, Python versions
    for key in ("name", "requires-python", "license", "dependencies", "dynamic",
                "optional-dependencies", "classifiers"):
        assert root["project"][key] == crate["project"][key], key
    assert (REPO / root["project"]["readme"]).is_file()


def test_cargo_at_the_root_ignores_the_pyproject() -> None:
    cargo = shutil.which("cargo")
    if cargo is None:
        pytest.skip("no cargo")
    res = subprocess.run([cargo, "metadata", "--no-deps", "--format-version", "1",
                          "--offline"], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    names = {p["name"] for p in json.loads(res.stdout)["packages"]}
    assert {"ctr-control", "ctr-py", "ctr-model", "ctr-mpc"} <= names
