"""Loading a hierarchy: a root game file and, depth first, the sub-games it declares (`subgame NAME = "FILE"`).

`load_program` keeps a `SubgameDecl` as an item and does not follow it; `load_tree` does. Each child is read
exactly as it is when compiled alone (its own imports under the rules that apply to it then), so its text
and everything made of it are its standalone ones. The path is resolved against the declaring file and must
name a `.rdl` file inside the root's folder tree or a folder of `import_path` (the rules of imports). A file
already on the path from the root is a cycle. The texts of every file join in `ProgramTree.sources()`, so a
diagnostic quotes the line of whichever file it is in (each program keeps its own texts, which its hashes
read). docs/design/hierarchy.md, section 2.2.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from rdsl.diagnostics import Diagnostic, RdslError
from rdsl.source import Sources
from rdsl.syntax import ast as A
from rdsl.syntax.parser import Program, SourceRefused, decode_source, load_program, read_source

MAX_SUBGAMES = 16  # nodes of one hierarchy (each a whole game), the root included
MAX_DEPTH = 4  # sub-games of sub-games: at most this many levels below the root


@dataclass(frozen=True)
class ProgramTree:
    name: str  # "" for the root, else the `subgame` declaration's name
    program: Program
    decl: A.SubgameDecl | None
    children: tuple[ProgramTree, ...]  # in declaration order

    def sources(self) -> Sources:
        """The texts of every file of the tree (each program keeps its own, which its hashes read), so that
        a diagnostic in any of them quotes its line."""
        out = Sources()
        for node in self.nodes():
            for name, text in node.program.sources.texts.items():
                out.texts.setdefault(name, text)
        return out

    def nodes(self) -> list[ProgramTree]:
        """The tree in pre-order: this node, then each child's nodes."""
        out = [self]
        for c in self.children:
            out += c.nodes()
        return out


def subgame_decls(program: Program) -> list[A.SubgameDecl]:
    return [i for i in program.items if isinstance(i, A.SubgameDecl)]


def load_tree(path: str | Path, text: str | None = None, import_path: tuple[str | Path, ...] = (),
              replaced: dict[str, str] | None = None) -> ProgramTree:
    """The root game and every sub-game below it, each loaded as if alone. Raises RdslError (with the
    sources of every file read so far) for a file that cannot be loaded or a cycle."""
    root = load_program(path, text, import_path, replaced)
    if not subgame_decls(root):
        return ProgramTree("", root, None, ())
    loader = _Loader(root, import_path, replaced)
    try:
        children = loader.children(root, (Path(path).resolve(),), 1)
    except RdslError as e:
        e.sources = loader.sources  # type: ignore[attr-defined]  # so a diagnostic can quote its line
        raise
    return ProgramTree("", root, None, children)


class _Loader:
    def __init__(self, root: Program, import_path: tuple[str | Path, ...], replaced: dict[str, str] | None):
        self.sources = Sources(dict(root.sources.texts))  # every file's text, the root's first
        self.folder = Path(root.path).resolve().parent
        self.import_path = tuple(import_path)
        self.allowed = tuple(dict.fromkeys([self.folder, *(Path(p).resolve() for p in import_path)]))
        self.replaced = replaced
        self.count = 1

    def children(self, program: Program, stack: tuple[Path, ...], depth: int) -> tuple[ProgramTree, ...]:
        return tuple(self.child(program, d, stack, depth) for d in subgame_decls(program))

    def child(self, parent: Program, decl: A.SubgameDecl, stack: tuple[Path, ...], depth: int) -> ProgramTree:
        if "\0" in decl.path:
            raise _error(decl, "a sub-game's path cannot hold a NUL character", "import-refused")
        file = Path(parent.path).resolve().parent / decl.path
        real = file.resolve()
        if real in stack:
            chain = " -> ".join(p.name for p in (*stack, real))
            raise _error(decl, f"cycle of sub-games: {chain}", "subgame-cycle")
        if depth > MAX_DEPTH:
            raise _error(decl, f"sub-games nest more than {MAX_DEPTH} levels deep", "limit")
        if self.count >= MAX_SUBGAMES:
            raise _error(decl, f"a hierarchy has at most {MAX_SUBGAMES} games (the root and its sub-games)", "limit")
        self.count += 1
        display = _display(real)
        program = self.read(decl, file, display)
        for name, text in program.sources.texts.items():
            self.sources.texts.setdefault(name, text)  # for a diagnostic of a later child
        return ProgramTree(decl.name, program, decl, self.children(program, (*stack, real), depth + 1))

    def read(self, decl: A.SubgameDecl, file: Path, display: str) -> Program:
        """The child, loaded as `rdsl compile` would load it alone (its imports confined to its own folder
        tree, the root's and those of --import-path)."""
        given = self.replaced.get(display) if self.replaced else None
        if given is None:
            try:
                given = decode_source(read_source(file, self.allowed), display)
            except SourceRefused as e:
                raise _error(decl, f"cannot load the sub-game {decl.path!r}: {e}", "import-refused") from None
            except OSError as e:
                raise _error(decl, f"cannot load the sub-game {decl.path!r}: {e.strerror or e}",
                             "import-missing") from None
        try:
            return load_program(display, given, (*self.import_path, self.folder), self.replaced)
        except RdslError as e:
            for name, text in getattr(e, "sources", Sources()).texts.items():
                self.sources.texts.setdefault(name, text)
            raise


def _error(decl: A.SubgameDecl, message: str, code: str) -> RdslError:
    return RdslError([Diagnostic("error", message, decl.span, code=code)])


def _display(target: Path) -> str:
    """A file's name as diagnostics give it: relative to the working folder when it is under it."""
    try:
        return str(target.relative_to(Path.cwd()))
    except ValueError:
        return str(target)
