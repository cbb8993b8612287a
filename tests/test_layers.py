"""The one-way pipeline: each stage imports only the stages before it.

An import is any way of reaching a module: `import rdsl.x`, `from rdsl import x`, `from rdsl.x import y`,
a relative `from .. import x` (resolved against the importing module's package), in a function as at the
top, and `importlib.import_module("rdsl.x")` or `__import__("rdsl.x")` with a literal name.
"""

import ast
import importlib.util
from pathlib import Path

import pytest

import rdsl

ROOT = Path(__file__).resolve().parent.parent / "rdsl"
# stage order: `errors` (the base of user-facing errors) and `source` (spans, the text of files read)
# serve every stage; `diagnostics` serves every stage after them
ORDER = ["errors", "source", "diagnostics", "syntax", "semantics", "compiler", "runtime", "faces", "cli"]
STAGE_OF = {
    "envs": "faces",  # a top-level module that is a face (the Gymnasium environments)
    "__version__": "errors",  # `from rdsl import __version__`: a string of the package, importing nothing
    **{name: "runtime" for name in rdsl.__all__},  # the package's API (rdsl.Session, …): the runtime's names
    "RdslUserError": "errors",  # but for the base of its errors
}
EXCEPTIONS: set[tuple[str, str]] = set()  # (stage, module) pairs allowed against the order; none now
LOADERS = {"import_module", "__import__"}  # importlib.import_module(NAME), __import__(NAME)


def stage(module: str) -> str | None:
    parts = module.split(".")
    if parts[0] != "rdsl" or len(parts) < 2:
        return None
    return STAGE_OF.get(parts[1], parts[1])


def module_name(rel: Path) -> str:
    """`runtime/sweep.py` → `rdsl.runtime.sweep`; `runtime/__init__.py` → `rdsl.runtime`."""
    parts = ["rdsl", *rel.with_suffix("").parts]
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports(text: str, module: str, is_package: bool = False) -> set[str]:
    """Every rdsl module (or name in one) that `text`, the source of `module`, imports."""
    package = module if is_package else module.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = importlib.util.resolve_name("." * node.level + (node.module or ""), package) if node.level \
                else node.module
            out.add(base)
            out.update(f"{base}.{a.name}" for a in node.names)  # `from rdsl import cli` imports rdsl.cli
        elif isinstance(node, ast.Call) and _loader(node.func) and node.args:
            name = node.args[0]
            if isinstance(name, ast.Constant) and isinstance(name.value, str):
                out.add(name.value)
    return out


def _loader(func: ast.expr) -> bool:
    return (isinstance(func, ast.Attribute) and func.attr in LOADERS) or (isinstance(func, ast.Name)
                                                                          and func.id in LOADERS)


def violations(rel: Path, text: str) -> list[str]:
    """What the file at `rel` (relative to rdsl/), whose source is `text`, imports against the order."""
    first = rel.parts[0].removesuffix(".py")
    own = STAGE_OF.get(first, first)
    allowed = set(ORDER[: ORDER.index(own) + 1])
    out = []
    for module in sorted(imports(text, module_name(rel), rel.name == "__init__.py")):
        s = stage(module)
        if s is None or s == own or (own, module) in EXCEPTIONS:
            continue
        if s not in ORDER:
            out.append(f"{rel} imports {module}: {s} is no stage of the order (tests/test_layers.py)")
        elif s not in allowed:
            out.append(f"{rel} imports {module}: {s} comes after {own}")
    return out


def _checked(p: Path) -> bool:
    first = p.relative_to(ROOT).parts[0].removesuffix(".py")
    return STAGE_OF.get(first, first) in ORDER


FILES = sorted(p for p in ROOT.rglob("*.py") if _checked(p))


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(ROOT)))
def test_imports_only_earlier_stages(path):
    found = violations(path.relative_to(ROOT), path.read_text(encoding="utf-8"))
    assert not found, "\n".join(found)


def test_every_stage_is_checked():
    names = {STAGE_OF.get(n, n) for n in (p.relative_to(ROOT).parts[0].removesuffix(".py") for p in FILES)}
    assert set(ORDER) <= names
    assert {p.name for p in FILES} >= {"sweep.py", "evaluation.py", "fit.py", "envs.py", "source.py", "errors.py"}


# ---------------------------------------------------------------- the checker itself
PLANTED = [  # each, in rdsl/runtime/sweep.py, reaches up into the CLI
    "from rdsl import cli",
    "from rdsl import compiler, cli as c",
    "import rdsl.cli",
    "import rdsl.cli as c",
    "from rdsl.cli import _game",
    "from .. import cli",
    "from ..cli import _game",
    "def run(args):\n    from rdsl import cli\n    return cli._game(args)",
    "import importlib\nCLI = importlib.import_module('rdsl.cli')",
    "from importlib import import_module\nimport_module('rdsl.cli')",
    "__import__('rdsl.cli')",
    "from rdsl.faces import play",
]


@pytest.mark.parametrize("text", PLANTED)
def test_the_checker_catches_a_planted_upward_import(text):
    found = violations(Path("runtime/sweep.py"), text)
    assert found and all("comes after runtime" in v for v in found), found


def test_the_checker_passes_what_is_allowed():
    allowed = ("from rdsl.compiler.game import CompiledGame\nfrom . import env\nfrom .native import kernel_for\n"
               "from ..semantics import work\nimport rdsl.source\nfrom rdsl import errors\n"
               "importlib.import_module('rdsl.runtime.fit')\nimport_module(name)\n")
    assert violations(Path("runtime/sweep.py"), allowed) == []
    assert violations(Path("runtime/native/kernel.py"), "from .. import env\nfrom ... import diagnostics") == []
    assert violations(Path("cli.py"), "from rdsl.faces import play\nimport rdsl.runtime.sweep") == []


def test_relative_imports_resolve_against_the_package():
    assert "rdsl.cli" in imports("from .. import cli", "rdsl.runtime.sweep")
    assert "rdsl.cli" in imports("from .. import cli", "rdsl.runtime", is_package=True)
    assert "rdsl.cli" in imports("from ... import cli", "rdsl.runtime.native.kernel")
    assert "rdsl.cli" in imports("from . import cli", "rdsl", is_package=True)
    assert violations(Path("syntax/__init__.py"), "from .. import semantics")  # __init__'s package is itself
    assert violations(Path("source.py"), "from .diagnostics import Diagnostic")
    assert violations(Path("diagnostics.py"), "from rdsl.syntax.ast import Span")  # the old exception
