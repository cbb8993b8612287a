"""The one-way pipeline: each stage imports only the stages before it."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent / "rdsl"
# stage order; `diagnostics` serves every stage and may read only the AST's spans
ORDER = ["diagnostics", "syntax", "semantics", "compiler", "runtime", "faces", "cli"]
EXCEPTIONS = {("diagnostics", "rdsl.syntax.ast")}


def stage(module: str) -> str | None:
    parts = module.split(".")
    if parts[0] != "rdsl" or len(parts) < 2:
        return None
    return parts[1]


def imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
    return out


FILES = sorted(p for p in ROOT.rglob("*.py") if p.relative_to(ROOT).parts[0] in {s + ".py" for s in ORDER} | set(ORDER))


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(ROOT)))
def test_imports_only_earlier_stages(path):
    own = path.relative_to(ROOT).parts[0].removesuffix(".py")
    allowed = set(ORDER[: ORDER.index(own) + 1])
    for module in imports(path):
        s = stage(module)
        if s is None or s == own or (own, module) in EXCEPTIONS:
            continue
        assert s in allowed, f"{path.relative_to(ROOT)} imports {module}: {s} comes after {own}"


def test_every_stage_is_checked():
    names = {p.relative_to(ROOT).parts[0].removesuffix(".py") for p in FILES}
    assert {"syntax", "semantics", "compiler", "runtime", "cli", "diagnostics"} <= names
