"""`CompiledGame`: the compiler's output, plain data the runtime executes.

Saved as `game.json` (the model, as tagged JSON) beside `game.npz` (the arrays),
loaded with `allow_pickle=False`: nothing a user receives is a pickle.
"""

from __future__ import annotations

import dataclasses
import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rdsl.compiler import program as P
from rdsl.compiler.statespace import FieldSpec, FormSpec, StateSpace
from rdsl.errors import RdslUserError
from rdsl.semantics import domains as D
from rdsl.semantics import ir as I
from rdsl.semantics import model as M
from rdsl.semantics.work import Work, bound
from rdsl.syntax.ast import Span

FORMAT = "rdsl-compiled-game"
FORMAT_VERSION = 2  # 2: expressions are typed nodes with their spans
MAX_SUBGAME_DEPTH = 4  # rdsl.syntax.hierarchy.MAX_DEPTH: a saved tree deeper than a loadable one is damaged

# Only these types may be rebuilt from a file: loading never instantiates anything else.
_TYPES = {cls.__name__: cls for cls in (
    M.Field, M.Predicate, M.Act, M.Form, M.Variable, M.Rule, M.UserSpec, M.ChannelSpec,
    M.ObserveSpec, M.NodeDef, M.BeliefSpec, M.RewardSpec, M.Model, M.Reference, M.ReferenceFigure,
    D.EnumDomain, D.RangeDomain, D.SeqDomain, Span, *I.NODE_TYPES,
    P.Program, P.Handler, P.Rules, P.User, P.Distribution, P.ConfidenceWhen, P.Channel, P.Becomes, P.ActReward,
    P.Reward, P.FormIndex, P.Setting,
    M.AfterSpec, M.SubgameSpec, M.InvocationSpec, M.BaselineSpec, P.Invocation, P.Baseline,
    M.OutcomeSpec,
)}


class GameFileError(RdslUserError):
    """A compiled game that cannot be loaded; the message names the file."""


@dataclass(frozen=True, eq=False)
class CompiledGame:
    model: M.Model
    source_hash: str
    mask: np.ndarray  # bool [n_forms, n_system_acts]
    warnings: tuple[dict, ...]
    # the text without the simulator's numbers (rdsl.compiler.parameters): equal for games that differ
    # only in their channels' and user model's numbers; "" in a game file saved before it existed
    structure_hash: str = ""
    # the sub-games it invokes, each compiled as if alone, in model.subgames order (docs/design/hierarchy.md)
    children: tuple[CompiledGame, ...] = ()

    # -- derived, rebuilt on load (cheap)
    @property
    def space(self) -> StateSpace:
        cached = self.__dict__.get("_space")
        if cached is None:
            cached = build_space(self.model, budget=None)
            object.__setattr__(self, "_space", cached)
        return cached

    @property
    def program(self) -> P.Program:
        """The lowered program both backends execute (`rdsl.compiler.program`)."""
        cached = self.__dict__.get("_program")
        if cached is None:
            cached = P.lower(self.model, self.space)
            object.__setattr__(self, "_program", cached)
        return cached

    @property
    def work(self) -> Work:
        """The most one turn and a dialogue's start may compute (`rdsl.semantics.work`)."""
        cached = self.__dict__.get("_work")
        if cached is None:
            cached = bound(self.model)
            object.__setattr__(self, "_work", cached)
        return cached

    @property
    def name(self) -> str:
        return self.model.name

    @property
    def references(self) -> tuple[M.Reference, ...]:
        """The published results the game declares it should be compared with (`reference` blocks)."""
        return self.model.references

    @property
    def form_names(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.model.forms)

    @property
    def system_acts(self) -> tuple[str, ...]:
        return tuple(a.label for a in self.model.system_acts)

    @property
    def user_acts(self) -> tuple[str, ...]:
        return tuple(a.label for a in self.model.user_acts)

    @property
    def relational_states(self) -> int:
        return self.space.n_states

    @property
    def propositional_states(self) -> int:
        return self.space.propositional

    def __eq__(self, other: object) -> bool:
        return (isinstance(other, CompiledGame) and self.model == other.model
                and self.source_hash == other.source_hash and self.warnings == other.warnings
                and np.array_equal(self.mask, other.mask) and self.children == other.children)

    __hash__ = None  # type: ignore[assignment]  # unhashable, with its own __eq__ (typeshed: a method)

    # -- persistence
    def save(self, directory: str | Path) -> Path:
        out = Path(directory)
        out.mkdir(parents=True, exist_ok=True)
        doc = {
            "format": FORMAT, "version": FORMAT_VERSION, "game": self.model.name,
            "source_hash": self.source_hash, "structure_hash": self.structure_hash, "warnings": list(self.warnings),
            "model": to_json(self.model), "program": to_json(self.program),
        }
        if self.children:  # each sub-game saved whole beside it, as it would be alone (subgames/<name>/)
            doc["subgames"] = [{"name": spec.name, "source_hash": child.source_hash}
                               for spec, child in zip(self.model.subgames, self.children)]
            for spec, child in zip(self.model.subgames, self.children):
                child.save(out / "subgames" / spec.name)
        _atomic_write(out / "game.json", json.dumps(doc, indent=1, sort_keys=True).encode("utf-8"))
        buf = _npz_bytes(mask=self.mask, source_hash=np.array(self.source_hash))
        _atomic_write(out / "game.npz", buf)
        return out

    @classmethod
    def load(cls, directory: str | Path, _depth: int = 0) -> CompiledGame:
        d = Path(directory)
        if _depth > MAX_SUBGAME_DEPTH:
            raise GameFileError(f"{d}: sub-games nested more than {MAX_SUBGAME_DEPTH} deep (damaged)")
        jpath, npath = d / "game.json", d / "game.npz"
        try:
            doc = json.loads(jpath.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise GameFileError(f"{jpath}: no compiled game here (run 'rdsl compile FILE -o {d}')") from None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as e:
            raise GameFileError(f"{jpath}: not a readable compiled game ({type(e).__name__})") from None
        if not isinstance(doc, dict) or doc.get("format") != FORMAT:
            raise GameFileError(f"{jpath}: not an rdsl compiled game")
        if doc.get("version") != FORMAT_VERSION:
            raise GameFileError(f"{jpath}: format version {doc.get('version')} is not {FORMAT_VERSION}; "
                                "recompile the game")
        try:
            with np.load(npath, allow_pickle=False) as z:
                mask = np.array(z["mask"], dtype=bool)
                arrays_hash = str(z["source_hash"])
        except FileNotFoundError:
            raise GameFileError(f"{npath}: missing") from None
        except Exception as e:  # zipfile, KeyError, ValueError: a damaged file
            raise GameFileError(f"{npath}: damaged ({e})") from None
        if arrays_hash != doc.get("source_hash"):
            raise GameFileError(f"{npath}: belongs to another compilation than {jpath.name}")
        try:
            model, program = from_json(doc["model"]), from_json(doc["program"])
        except (KeyError, TypeError, ValueError, RecursionError) as e:
            raise GameFileError(f"{jpath}: damaged model ({type(e).__name__}: {str(e)[:200]})") from None
        if not isinstance(model, M.Model) or mask.shape != (len(model.forms), len(model.system_acts)):
            raise GameFileError(f"{jpath}: damaged model")
        mask.setflags(write=False)
        children = _load_children(d, model, doc.get("subgames", []), _depth)
        game = cls(model, doc["source_hash"], mask, tuple(doc.get("warnings", ())), str(doc.get("structure_hash", "")),
                   children)
        try:  # the state space and the program, from a model a hand may have edited: any failure is damage
            same = program == game.program
        except Exception as e:  # any: whatever a tampered model makes the lowering do, it is not a bug
            raise GameFileError(f"{jpath}: damaged model ({type(e).__name__}); recompile the game") from None
        if not same:  # a file edited by hand, or written by another rdsl: never run it half-right
            raise GameFileError(f"{jpath}: the program does not match the model (damaged); recompile the game")
        object.__setattr__(game, "_program", program)  # the one read from the file, spans and all
        return game


def _load_children(d: Path, model: M.Model, listed: Any, depth: int) -> tuple[CompiledGame, ...]:
    """The sub-games saved beside a root (subgames/<name>/), each the one the root was compiled with: its
    source hash is the one the root's model records."""
    specs = model.subgames
    names = [x.get("name") if isinstance(x, dict) else None for x in listed] if isinstance(listed, list) else None
    if names != [s.name for s in specs]:
        raise GameFileError(f"{d / 'game.json'}: its sub-games do not match its model (damaged); recompile the game")
    children = []
    for spec in specs:
        child = CompiledGame.load(d / "subgames" / spec.name, depth + 1)
        if child.source_hash != spec.source_hash:
            raise GameFileError(f"{d / 'subgames' / spec.name}: not the sub-game '{spec.name}' this game was compiled "
                                "with (its source hash differs); recompile the game")
        children.append(child)
    return tuple(children)


def build_space(model: M.Model, budget: int | None) -> StateSpace:
    fields = tuple(FieldSpec(f.label, f.domain.size) for f in model.fields)
    forms = tuple(FormSpec(f.name, f.terms, f.bound) for f in model.forms)
    return StateSpace.build(fields, forms, goal=model.goal, budget=budget if budget is not None else 2**62)


# ------------------------------------------------------------- tagged JSON
def to_json(x: Any) -> Any:
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        out = {"@": type(x).__name__}
        for f in dataclasses.fields(x):  # spans too: they take no part in equality, but errors name them
            out[f.name] = to_json(getattr(x, f.name))
        return out
    if isinstance(x, (tuple, list)):
        return [to_json(v) for v in x]
    if isinstance(x, dict):
        raise TypeError("dicts are not part of the model")
    if isinstance(x, float) and not np.isfinite(x):
        raise ValueError("non-finite number in the model")
    return x


def from_json(x: Any) -> Any:
    if isinstance(x, dict):
        tag = x.get("@")
        cls = _TYPES.get(tag) if isinstance(tag, str) else None
        if cls is None:
            raise ValueError(f"unknown type {tag!r}")
        kwargs = {k: from_json(v) for k, v in x.items() if k != "@"}
        return cls(**kwargs)
    if isinstance(x, list):
        return tuple(from_json(v) for v in x)
    return x


# ------------------------------------------------------------- atomic files
def _npz_bytes(**arrays: np.ndarray) -> bytes:
    """An .npz archive with fixed timestamps: the same arrays always give the same bytes."""
    import io
    import zipfile

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as zf:
        for name, array in arrays.items():
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            with zf.open(info, "w", force_zip64=True) as f:
                np.lib.format.write_array(f, np.asanyarray(array), allow_pickle=False)
    return buf.getvalue()


def file_hashes(folder: Path, names) -> dict[str, str]:
    """The SHA-256 of each named file in `folder`: what the last file of an output set records, so that
    a reader can tell one run's files from a mix of two (a write that died part-way through the set)."""
    import hashlib

    return {name: hashlib.sha256((Path(folder) / name).read_bytes()).hexdigest() for name in names}


def mixed_files(folder: Path, recorded: dict) -> list[str]:
    """The files of a set that are missing or are not the ones its last file recorded."""
    out = []
    for name, digest in sorted(recorded.items()):
        try:
            if file_hashes(folder, [name])[name] != digest:
                out.append(name)
        except OSError:
            out.append(name)
    return out


class NpzError(RdslUserError):
    """An .npz file that is not one of ours, or too large for what it claims to hold."""


def read_npz(path: Path, limits: dict[str, int], optional: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """The members named in `limits` (each at most that many bytes once inflated, checked before it
    is inflated), and those of `optional` that are there; any other member is never read. Raises
    FileNotFoundError, or NpzError saying what is wrong."""
    import zipfile

    try:
        with zipfile.ZipFile(path) as zf:
            infos = {i.filename: i for i in zf.infolist()}
    except zipfile.BadZipFile:
        raise NpzError("not an .npz archive") from None
    for name, limit in limits.items():
        info = infos.get(f"{name}.npy")
        if info is None:
            if name in optional:
                continue
            raise NpzError(f"it has no '{name}'")
        if info.file_size > limit:
            raise NpzError(f"its '{name}' holds {info.file_size:,} bytes, more than the {limit:,} it may")
    out = {}
    try:
        with np.load(path, allow_pickle=False) as z:
            for name in limits:
                if f"{name}.npy" in infos:
                    out[name] = np.array(z[name])
    except (ValueError, OSError, zipfile.BadZipFile, EOFError) as e:
        raise NpzError(f"damaged ({type(e).__name__})") from None
    return out


def _file_mode() -> int:
    """The mode a new file gets under this process's umask (mkstemp's files are 0600 whatever it is)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


_MODE = _file_mode()  # read once, at import, before any thread could race the two calls


def _atomic_write(path: Path, data: bytes) -> None:
    """Write to a temporary file in the same folder, then rename: never a half-written file. The file
    takes the user's umask, as a file written by `open` would."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        os.fchmod(fd, _MODE)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
