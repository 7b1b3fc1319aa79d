"""The layout rules of the four packages, checked on their source (ast, no imports run).

* Naming: a module without a leading underscore is a public namespace and its package's
  docstring names it (``pkg.name``); every other module is private (``_name.py``).
* Public seams: no package imports another package's private module (``ingest._x``,
  ``from fusion.smoother import _y``); tests and benchmarks may.
* Argument parsing lives only in ``nearcubic/_cli``: library functions take typed
  parameters, never an ``argparse.Namespace``.
"""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("fusion", "ingest", "replay", "nearcubic")
#: Where parsing the command line is allowed (one module per subcommand, python-can style).
CLI = ROOT / "nearcubic" / "_cli"


def _modules() -> list[Path]:
    return sorted(p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py"))


def _imported(tree: ast.AST) -> list[tuple[int, str]]:
    """(line, dotted name) of every absolute import, ``from a.b import c`` as ``a.b.c``."""
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out += [(node.lineno, f"{node.module}.{a.name}") for a in node.names]
    return out


def _private(dotted: str) -> bool:
    return any(part.startswith("_") and not part.startswith("__") for part in dotted.split("."))


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(ROOT)))
def test_no_private_import_across_packages_and_no_argparse_in_libraries(path):
    own = path.relative_to(ROOT).parts[0]
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for line, name in _imported(tree):
        top = name.split(".")[0]
        where = f"{path.relative_to(ROOT)}:{line}"
        if top in PACKAGES and top != own:
            assert not _private(name), f"{where} imports {name}, private to {top}"
        if top == "argparse":
            assert path.is_relative_to(CLI), f"{where} imports argparse outside nearcubic/_cli"


def _public_modules() -> list[str]:
    out = []
    for path in _modules():
        rel = path.relative_to(ROOT).with_suffix("")
        parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
        if rel.name == "__main__" or _private(".".join(parts)) or len(parts) < 2:
            continue
        out.append(".".join(parts))
    return out


@pytest.mark.parametrize("name", _public_modules())
def test_public_module_is_named_in_its_package_docstring(name):
    parent = name.rsplit(".", 1)[0]
    doc = importlib.import_module(parent).__doc__ or ""
    assert name in doc, f"{name} is public (no underscore) but {parent}'s docstring omits it"


def test_the_checks_see_the_known_public_namespaces():
    # a guard for the two tests above: they must find modules to check
    assert {"ingest.schema", "fusion.smoother", "replay.live", "nearcubic.fleet"} <= set(
        _public_modules()
    )
    assert len(_modules()) > 80
