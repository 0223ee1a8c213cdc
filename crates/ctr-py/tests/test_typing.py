"""The hand-written stubs: checked by mypy (strict) on typed code that uses every public name,
and compared with the native module (every class, member and parameter name)."""

from __future__ import annotations

import ast
import inspect
import os
import subprocess
import sys
from pathlib import Path

import pytest

import ctr
from ctr import _ctr

HERE = Path(__file__).resolve().parent
PACKAGE = HERE.parent / "python" / "ctr"
STUB = PACKAGE / "_ctr.pyi"


def mypy_env() -> dict[str, str]:
    """mypy reads the package from this repository's python/ folder (the files the wheel
    ships), ahead of an installed copy."""
    return dict(os.environ, MYPYPATH=str(PACKAGE.parent))


def stub_classes() -> dict[str, dict[str, list[str] | None]]:
    """Class -> member -> parameter names (None for properties) of the stub."""
    tree = ast.parse(STUB.read_text())
    classes: dict[str, dict[str, list[str] | None]] = {}
    for node in tree.body:
        if isinstance(node, ast.ClassDef):
            members: dict[str, list[str] | None] = {}
            for item in node.body:
                if isinstance(item, ast.FunctionDef):
                    is_prop = any(isinstance(d, ast.Name) and d.id == "property"
                                  for d in item.decorator_list)
                    args = [a.arg for a in item.args.args + item.args.kwonlyargs]
                    members[item.name] = None if is_prop else [a for a in args if a != "self"]
            classes[node.name] = members
    return classes


def test_stub_lists_exactly_the_native_classes_and_members() -> None:
    stubs = stub_classes()
    native = {name for name, obj in vars(_ctr).items() if isinstance(obj, type)}
    assert set(stubs) == native
    for cls_name, members in stubs.items():
        cls = getattr(_ctr, cls_name)
        public = {m for m in dir(cls) if not m.startswith("_")}
        stub_public = {m for m in members if not m.startswith("_")}
        assert stub_public == public, cls_name
        for m, params in members.items():
            if params is None:
                assert isinstance(inspect.getattr_static(cls, m), property) or hasattr(cls, m)
                continue
            if m.startswith("__"):
                continue
            sig = inspect.signature(getattr(cls, m))
            names = [p for p in sig.parameters if p not in ("self", "cls", "$self", "$cls")]
            assert names == params, f"{cls_name}.{m}: runtime {names}, stub {params}"
            for p in sig.parameters.values():
                if p.name in ("self", "cls"):
                    continue
    tree = ast.parse(STUB.read_text())
    functions = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
    assert functions == {n for n, o in vars(_ctr).items()
                         if callable(o) and not isinstance(o, type)}


def test_package_exports_match_all() -> None:
    assert sorted(ctr.__all__) == sorted(n for n in ctr.__all__ if hasattr(ctr, n))
    assert (PACKAGE / "py.typed").is_file()
    installed = Path(ctr.__file__).parent
    assert (installed / "py.typed").is_file() and (installed / "_ctr.pyi").is_file()


def test_mypy_strict_on_the_package_and_a_typed_user() -> None:
    pytest.importorskip("mypy")
    cmd = [sys.executable, "-m", "mypy", "--strict", "--no-incremental",
           "--cache-dir", os.devnull, "--python-version", f"{sys.version_info.major}.{sys.version_info.minor}",
           str(PACKAGE), str(HERE / "typing" / "usage.py")]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=HERE, env=mypy_env())
    assert res.returncode == 0, res.stdout + res.stderr


def test_mypy_catches_a_wrong_use(tmp_path: Path) -> None:
    """The check can fail: a misuse against the stubs is reported."""
    pytest.importorskip("mypy")
    bad = tmp_path / "bad.py"
    bad.write_text("import ctr\n"
                   "r = ctr.Robot.khadem2020()\n"
                   "x: str = r.solve([0.0] * 6).residual\n"
                   "r.solve([0.0] * 6, psi=None)\n"
                   "n: str = ctr.Mpc(r).horizon\n"
                   "ctr.simulate('s.toml', controler='mpc')\n")
    cmd = [sys.executable, "-m", "mypy", "--strict", "--no-incremental",
           "--cache-dir", os.devnull, str(bad)]
    res = subprocess.run(cmd, capture_output=True, text=True, env=mypy_env())
    assert res.returncode == 1
    assert 'Incompatible types in assignment (expression has type "float"' in res.stdout
    assert 'Unexpected keyword argument "psi"' in res.stdout
    assert 'Unexpected keyword argument "controler"' in res.stdout
    assert 'expression has type "int", variable has type "str"' in res.stdout


def stub_literal(name: str) -> set[str]:
    """The strings of the stub's ``name = Literal[...]`` alias."""
    for node in ast.parse(STUB.read_text()).body:
        if (isinstance(node, ast.Assign) and isinstance(node.targets[0], ast.Name)
                and node.targets[0].id == name):
            sub = node.value
            assert isinstance(sub, ast.Subscript)
            elts = sub.slice.elts if isinstance(sub.slice, ast.Tuple) else [sub.slice]
            return {e.value for e in elts if isinstance(e, ast.Constant)}
    raise AssertionError(f"no {name} in the stub")


def test_status_literals_hold_what_the_module_returns() -> None:
    """The status words are typed as Literals, and the module returns those words."""
    assert stub_literal("_SolveStatus") == {"converged", "not_converged", "snapped"}
    assert stub_literal("_CalibrationStatus") == {"converged", "stalled", "max_iterations"}
    r = ctr.Robot.khadem2020()
    assert r.solve([-0.25, -0.2, -0.1, 0.3, -0.5, 1.0]).status in stub_literal("_SolveStatus")
    members = stub_classes()
    assert members["Solution"]["status"] is None and members["Calibration"]["status"] is None
    returns = {(c.name, f.name): ast.unparse(f.returns) for c in ast.parse(STUB.read_text()).body
               if isinstance(c, ast.ClassDef) for f in c.body
               if isinstance(f, ast.FunctionDef) and f.returns is not None}
    assert returns[("Solution", "status")] == "_SolveStatus"
    assert returns[("Calibration", "status")] == "_CalibrationStatus"


def load_stub_docs_tool():  # type: ignore[no-untyped-def]
    import importlib.util

    path = HERE.parent / "tools" / "stub_docs.py"
    spec = importlib.util.spec_from_file_location("stub_docs", path)
    assert spec and spec.loader
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_stub_docstrings_are_the_runtime_docstrings() -> None:
    """Issue 21, point 6: the stubs carried no docstrings, so an IDE showed bare signatures.
    The Rust doc comments are the one source: every public class, method, property and
    function of the stub has a docstring, and it is the runtime `__doc__` (tools/stub_docs.py
    writes them; this fails when a doc comment changed and the stub was not regenerated)."""
    tool = load_stub_docs_tool()
    tree = ast.parse(STUB.read_text())
    missing, differ = [], []

    def check(node: ast.AST, cls: str | None, name: str) -> None:
        runtime = tool.runtime_doc(_ctr, cls, name)
        stub = ast.get_docstring(node, clean=True)  # type: ignore[arg-type]
        where = f"{cls}.{name}" if cls and cls != name else name
        if runtime is None:
            missing.append(f"{where}: no runtime docstring (document it in the Rust source)")
        elif stub != runtime:
            differ.append(where)

    for node in tree.body:
        if isinstance(node, ast.FunctionDef) and not node.name.startswith("_"):
            check(node, None, node.name)
        elif isinstance(node, ast.ClassDef):
            check(node, node.name, node.name)
            for item in node.body:
                if isinstance(item, ast.FunctionDef) and not item.name.startswith("_"):
                    check(item, node.name, item.name)
    assert not missing, missing
    assert not differ, f"stub docstrings differ from the runtime ones (run tools/stub_docs.py): {differ}"
    assert tool.main(["--check"]) == 0


def test_the_docs_tool_puts_a_changed_docstring_back(tmp_path: Path) -> None:
    """The check can fail: a stub whose docstring was edited by hand is reported and rewritten
    to the runtime text."""
    tool = load_stub_docs_tool()
    source = STUB.read_text()
    doc = tool.runtime_doc(_ctr, "Robot", "solve")
    assert doc and doc.split("\n")[0] in source
    edited = source.replace(doc.split("\n")[0], "An edited first line.", 1)
    assert edited != source
    fixed = tool.apply(edited, tool.edits(edited, _ctr))
    assert fixed == source


def test_controller_names_and_statuses_are_literals_from_the_runtime() -> None:
    """The stub's Literal types hold exactly the words the module defines (one source: the
    Rust enums, exported as tuples), so mypy refuses `controller="mpcc"`."""
    assert stub_literal("_ControllerName") == set(_ctr.CONTROLLER_NAMES)
    assert set(_ctr.CONTROLLER_NAMES) == {"mpc", "mpc-stable", "jacobian", "dls"}
    assert stub_literal("_SolveStatus") == set(_ctr.SOLVE_STATUSES)
    assert stub_literal("_CalibrationStatus") == set(_ctr.CALIBRATION_STATUSES)
    text = STUB.read_text()
    assert "controller: Union[_ControllerName, Mpc, JacobianController, DlsController, None]" in text


def test_mypy_refuses_an_unknown_controller_name(tmp_path: Path) -> None:
    pytest.importorskip("mypy")
    bad = tmp_path / "bad_name.py"
    bad.write_text("import ctr\nctr.simulate('s.toml', controller='mpcc')\n")
    cmd = [sys.executable, "-m", "mypy", "--strict", "--no-incremental",
           "--cache-dir", os.devnull, str(bad)]
    res = subprocess.run(cmd, capture_output=True, text=True, env=mypy_env())
    assert res.returncode == 1 and "Literal['mpcc']" in res.stdout, res.stdout
