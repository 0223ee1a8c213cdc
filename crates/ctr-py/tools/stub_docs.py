#!/usr/bin/env python3
"""Writes the docstrings of the native module into its type stubs.

The Rust doc comments (``crates/ctr-py/src``) are the one source of the documentation of
``ctr._ctr``: PyO3 turns them into ``__doc__``. The hand-written stubs
(``python/ctr/_ctr.pyi``) carry the types; this tool copies every public class's, method's,
property's and function's ``__doc__`` into the stub, so that IDEs show the same text on hover as
``help()``. ``tests/test_typing.py`` fails when a stub docstring differs from the runtime one.

Usage (after building and installing the module, e.g. ``pip install ./crates/ctr-py``)::

    python crates/ctr-py/tools/stub_docs.py          # rewrites python/ctr/_ctr.pyi
    python crates/ctr-py/tools/stub_docs.py --check  # exit 1 if it would change anything
"""

from __future__ import annotations

import argparse
import ast
import inspect
import sys
from pathlib import Path
from typing import Any, List, Optional, Tuple

STUB = Path(__file__).resolve().parent.parent / "python" / "ctr" / "_ctr.pyi"


def runtime_doc(module: Any, cls: Optional[str], name: str) -> Optional[str]:
    """The cleaned ``__doc__`` of ``module.cls.name`` (or ``module.name``), None without."""
    owner = getattr(module, cls) if cls else module
    if cls and name == cls:
        obj = owner
    else:
        obj = inspect.getattr_static(owner, name, None) if cls else getattr(owner, name, None)
    if isinstance(obj, (staticmethod, classmethod)):
        obj = obj.__func__
    if obj is None:
        return None
    doc = getattr(obj, "__doc__", None)
    if not isinstance(doc, str) or not doc.strip():
        return None
    return inspect.cleandoc(doc)


def documented(name: str) -> bool:
    """Whether a stub member takes a docstring: public names (dunders have Python's)."""
    return not name.startswith("_")


def literal(doc: str, indent: str) -> str:
    """``doc`` as a triple-quoted docstring at ``indent``."""
    text = doc.replace("\\", "\\\\").replace('"""', '\\"\\"\\"')
    lines = text.split("\n")
    if len(lines) == 1 and len(indent) + len(text) + 6 <= 100:
        return f'{indent}"""{text}"""'
    body = "\n".join(f"{indent}{line}" if line else "" for line in lines)
    return f'{indent}"""\n{body}\n{indent}"""'


def edits(source: str, module: Any) -> List[Tuple[int, int, str]]:
    """Replacements (first line, last line, both 1-based and inclusive, new text) that put the
    runtime docstrings into the stub."""
    tree = ast.parse(source)
    lines = source.split("\n")
    out: List[Tuple[int, int, str]] = []

    def function(node: ast.FunctionDef, cls: Optional[str], indent: str) -> None:
        if not documented(node.name):
            return
        doc = runtime_doc(module, cls, node.name)
        if doc is None:
            return
        first = node.body[0]
        # the signature: from the `def` line to the start of the body (`...` or a docstring)
        head_lines = lines[node.lineno - 1 : first.lineno]
        head_lines[-1] = head_lines[-1][: first.col_offset].rstrip()
        head = "\n".join(head_lines).rstrip()
        assert head.endswith(":"), head
        out.append((node.lineno, node.end_lineno or node.lineno,
                    f"{head}\n{literal(doc, indent + '    ')}"))

    for node in tree.body:
        if isinstance(node, ast.FunctionDef):
            function(node, None, "")
        elif isinstance(node, ast.ClassDef):
            doc = runtime_doc(module, node.name, node.name)
            first = node.body[0]
            if doc is not None:
                has_doc = (isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant)
                           and isinstance(first.value.value, str))
                text = literal(doc, "    ")
                if has_doc:
                    out.append((first.lineno, first.end_lineno or first.lineno, text))
                else:
                    # a new docstring goes before the first member (and its decorators)
                    start = min([first.lineno] + [d.lineno for d in
                                                  getattr(first, "decorator_list", [])])
                    out.append((start, start - 1, text))
            for item in node.body:
                if isinstance(item, ast.FunctionDef):
                    function(item, node.name, "    ")
    return out


def apply(source: str, changes: List[Tuple[int, int, str]]) -> str:
    lines = source.split("\n")
    for first, last, text in sorted(changes, key=lambda c: c[0], reverse=True):
        lines[first - 1 : last] = text.split("\n")
    return "\n".join(lines)


def main(argv: Optional[List[str]] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--check", action="store_true",
                        help="exit 1 (and change nothing) if the stub is not up to date")
    args = parser.parse_args(argv)
    from ctr import _ctr

    source = STUB.read_text()
    # idempotent: strip nothing, replace the docstrings and bodies in place
    new = apply(source, edits(source, _ctr))
    if args.check:
        if new != source:
            print(f"{STUB} is not up to date: run {Path(__file__).name}", file=sys.stderr)
            return 1
        return 0
    if new != source:
        STUB.write_text(new)
        print(f"updated {STUB}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
