"""A game's numbers by name: what `--set` overrides and `rdsl fit` writes back (docs/fit.md).

One analysis pass over the syntax tree (`parameters`) names every number a researcher may
change without touching the game's structure, with the span of its literal in its file:

    channel.NAME.error               a channel's error rate
    channel.NAME.miss                its miss rate
    channel.NAME.false_alarm         its false alarm rate
    channel.NAME.confuse.N.K         target K of its N-th `confuse` row, as written
    channel.NAME.confidence.right    the confidence distribution of its right recognitions
    channel.NAME.confidence.wrong    ... and of its wrong ones
    channel.NAME.confidence.N.right  ... and of its N-th `confidence … when` (.wrong too)
    user.coherence                   the simulated user's coherence
    user.choose.N.K                  branch K of the N-th `choose` of the user model, as written
    const.NAME (or NAME)             a constant
    param.NAME (or NAME)             a parameter's default (what it is when the game runs alone)

A rate written as an expression (`error if Room == noisy then 0.3 else 0.1`) is named, not set or
fitted. The channel and user numbers are the simulator's numbers: they change what the simulated user and its
channels do, never a state, an act or a rule of the robot. The structure hash (`structure_hash`)
is the game's text with those literals left out, so a policy or a log of the same game with other
simulator numbers is recognised as of the same game. A constant is part of the structure, and so is a
parameter's default (on either side: it is the value the game has alone).

`rewrite` puts new literals in place of old ones, leaving every other character as it was: the
comments, the layout and every other number."""

from __future__ import annotations

import bisect
import functools
import hashlib
import math
import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

from rdsl.errors import RdslUserError
from rdsl.syntax import ast as A

SIMULATOR = ("error", "miss", "false_alarm", "confuse", "confidence", "coherence", "choose")


@dataclass(frozen=True)
class Parameter:
    name: str
    kind: str  # "probability" | "distribution" | "weight" | "constant"
    text: str  # the literal as written
    span: A.Span  # the literal's own span
    what: str  # in words, for tables and errors
    literal: bool = True  # False for a weight written as an expression: named, never set or fitted

    @property
    def simulator(self) -> bool:
        return self.kind != "constant"

    @property
    def value(self) -> float | tuple[str, tuple[float, ...]] | None:
        return parse_value(self.kind, self.text) if self.literal else None


class ParameterError(RdslUserError):
    """A --set that names no parameter, or gives it a value of the wrong kind."""


def parameters(items: Iterable[A.Item], sources: dict[str, str]) -> tuple[Parameter, ...]:
    """Every named number of a game's items (imports included), in the order of the text. A literal in a
    template is one literal of the text, named once (by its first instance): setting it sets it in all."""
    seen: set[tuple[str, int, int]] = set()
    out = []
    for p in _params(tuple(items), sources):
        place = (p.span.file, p.span.line, p.span.column)
        if place not in seen:
            seen.add(place)
            out.append(p)
    return tuple(out)


def _params(items: tuple[A.Item, ...], sources: dict[str, str]) -> Iterator[Parameter]:
    for item in items:
        if isinstance(item, A.ChannelDecl):
            yield from _channel_params(item, sources)
        elif isinstance(item, A.UserModel):
            if item.coherence is not None:
                yield Parameter("user.coherence", "probability", *_after_keyword(item.coherence_span, sources),
                                "the user's coherence")
            for n, choose in enumerate(_chooses(item), 1):
                for k, choice in enumerate(choose.choices, 1):
                    p = choice.probability
                    literal = isinstance(p, A.Num) or (isinstance(p, A.Unary) and isinstance(p.operand, A.Num))
                    yield Parameter(f"user.choose.{n}.{k}", "weight", _text(p.span, sources), p.span,
                                    f"branch {k} of the user model's choose at {choose.span}", literal)
            yield from (_param(p, sources) for p in item.params if p.default is not None)
        elif isinstance(item, A.ConstDecl):
            v = item.value
            literal = isinstance(v, A.Num) or (isinstance(v, A.Unary) and isinstance(v.operand, A.Num))
            yield Parameter(f"const.{item.name}", "constant", _text(v.span, sources), v.span,
                            f"the constant '{item.name}'", literal)
        elif isinstance(item, A.ParamDecl) and item.default is not None:
            yield _param(item, sources)


def _param(p: A.ParamDecl, sources: dict[str, str]) -> Parameter:
    """A parameter's default, named as a constant is (a value of an enumeration is named, never set)."""
    v = p.default
    assert v is not None  # (the callers pass parameters with a default)
    literal = isinstance(v, A.Num) or (isinstance(v, A.Unary) and isinstance(v.operand, A.Num))
    return Parameter(f"param.{p.name}", "constant", _text(v.span, sources), v.span,
                     f"the default of the parameter '{p.name}'", literal)


def _channel_params(item: A.ChannelDecl, sources: dict[str, str]) -> Iterator[Parameter]:
    base, name = f"channel.{item.name}", item.name
    fa = item.false_alarm
    for key, rate, span, what in (("error", item.error, item.error_span, "error rate"),
                                  ("miss", item.miss, item.miss_span, "miss rate"),
                                  ("false_alarm", None if fa is None else fa.rate,
                                   fa.rate_span if fa is not None else A.NOWHERE, "false alarm rate")):
        if rate is None:
            continue
        if isinstance(rate, (int, float)):
            text, at = _after_keyword(span, sources) if key != "false_alarm" else (_text(span, sources), span)
            yield Parameter(f"{base}.{key}", "probability", text, at, f"the {what} of channel '{name}'")
        else:
            yield Parameter(f"{base}.{key}", "probability", _text(rate.span, sources), rate.span,
                            f"the {what} of channel '{name}' (an expression)", False)
    for n, row in enumerate(item.confusions, 1):
        for k, t in enumerate(row.targets, 1):
            text, at = _after(t.act.span, t.span, sources)
            yield Parameter(f"{base}.confuse.{n}.{k}", "probability", text, at,
                            f"the probability that channel '{name}' hears {_text(row.act.span, sources)} as "
                            f"{_text(t.act.span, sources)}")
    for side, dist in (("right", item.right), ("wrong", item.wrong)):
        if dist is not None:
            yield Parameter(f"{base}.confidence.{side}", "distribution", _text(dist.span, sources), dist.span,
                            f"the confidence of channel '{name}' when it is {side}")
    for n, c in enumerate(item.confidences, 1):
        for side, dist in (("right", c.right), ("wrong", c.wrong)):
            yield Parameter(f"{base}.confidence.{n}.{side}", "distribution", _text(dist.span, sources), dist.span,
                            f"the confidence of channel '{name}' when it is {side} and its 'when' {n} holds")


def _after(first: A.Span, whole: A.Span, sources: dict[str, str]) -> tuple[str, A.Span]:
    """The literal that follows `first` within `whole` (a confusion target's probability), and its span."""
    tail = A.Span(whole.file, first.end_line, first.end_column, whole.end_line, whole.end_column)
    text = _text(tail, sources)
    skip = len(text) - len(text.lstrip())
    return text[skip:], A.Span(whole.file, first.end_line, first.end_column + skip, whole.end_line, whole.end_column)


def _chooses(user: A.UserModel) -> Iterator[A.Choose]:
    """The user model's `choose` statements in the order of the text (nested ones after their parent)."""
    bodies: list[tuple] = [r.body for r in user.notices] + [r.body for r in user.responses]
    bodies += [user.otherwise or (), user.on_start]
    # by place: a template's instances share their text, so one `choose` of the text is one
    found: dict[tuple[str, int, int], A.Choose] = {}
    for body in bodies:
        for c in _walk_chooses(body):
            found.setdefault((c.span.file, c.span.line, c.span.column), c)
    yield from (found[k] for k in sorted(found))


def _walk_chooses(body) -> Iterator[A.Choose]:
    for st in body:
        if isinstance(st, A.Choose):
            yield st
            for c in st.choices:
                yield from _walk_chooses(c.body)
        elif isinstance(st, A.If):
            yield from _walk_chooses(st.then)
            yield from _walk_chooses(st.orelse)
        elif isinstance(st, A.For):
            yield from _walk_chooses(st.body)


# ---------------------------------------------------------------- spans and text
@functools.lru_cache(maxsize=16)  # every literal of a file looks its place up in the same text
def _offsets(text: str) -> list[int]:
    starts, at = [0], 0
    for line in text.splitlines(keepends=True):
        at += len(line)
        starts.append(at)
    return starts


def _range(span: A.Span, text: str) -> tuple[int, int]:
    starts = _offsets(text)
    return starts[span.line - 1] + span.column - 1, starts[span.end_line - 1] + span.end_column - 1


def _text(span: A.Span, sources: dict[str, str]) -> str:
    a, b = _range(span, sources[span.file])
    return sources[span.file][a:b]


def _after_keyword(clause: A.Span, sources: dict[str, str]) -> tuple[str, A.Span]:
    """The literal of `KEYWORD NUMBER` (a clause's span) and its own span."""
    text = _text(clause, sources)
    m = re.match(r"\s*\w+\s+", text)
    skip = m.end() if m else 0
    # a clause is on one line here: the grammar puts the keyword and its number together
    span = A.Span(clause.file, clause.line, clause.column + skip, clause.end_line, clause.end_column)
    return text[skip:], span


def rewrite(sources: dict[str, str], changes: dict[A.Span, str]) -> dict[str, str]:
    """The texts with each span's characters replaced by its new text; everything else kept."""
    out = dict(sources)
    by_file: dict[str, list[tuple[int, int, str]]] = {}
    for span, new in changes.items():
        a, b = _range(span, sources[span.file])
        by_file.setdefault(span.file, []).append((a, b, new))
    for file, edits in by_file.items():
        text = out[file]
        for a, b, new in sorted(edits, reverse=True):
            text = text[:a] + new + text[b:]
        out[file] = text
    return out


def structure_hash(params: Iterable[Parameter], sources: dict[str, str], items: Iterable[A.Item] = ()) -> str:
    """The game's texts with the simulator's literals and the `reference` declarations of `items` left
    out: equal for two games that differ only in their channels' errors and confidences, their user
    model's coherence and weights, and the published figures they are compared with."""
    edits = {p.span: "#" for p in params if p.simulator and p.literal}
    masked = rewrite(sources, {**edits, **reference_edits(items, sources)})
    h = hashlib.sha256(b"rdsl-structure 1\0")
    for text in masked.values():
        h.update(text.encode("utf-8"))
        h.update(b"\0")
    return h.hexdigest()


def reference_edits(items: Iterable[A.Item], sources: dict[str, str]) -> dict[A.Span, str]:
    """Each `reference` declaration replaced by nothing, with the comments inside it, the full-line
    comments just above it and the blank space before them: a file with a reference block reads as
    the same file without it."""
    edits = {}
    for item in items:
        if isinstance(item, A.ReferenceDecl):
            text = sources[item.span.file]
            start = _range(item.span, text)[0]
            while True:  # the comment lines right above it introduce it: they go with it
                above = text[:start].rstrip(" \t")
                if not above.endswith("\n"):
                    break
                head = text.rfind("\n", 0, len(above) - 1) + 1
                if not text[head:len(above)].lstrip().startswith(("//", "#")):
                    break
                start = head
            start = len(text[:start].rstrip())
            line = bisect.bisect_right(_offsets(text), start)
            column = start - _offsets(text)[line - 1] + 1
            edits[A.Span(item.span.file, line, column, item.span.end_line, item.span.end_column)] = ""
    return edits


def without_references(items: Iterable[A.Item], sources: dict[str, str]) -> dict[str, str]:
    """The texts as they would be without their `reference` declarations (what the source hash covers)."""
    return rewrite(sources, reference_edits(items, sources))


# ---------------------------------------------------------------- values
_NUMBER = re.compile(r"^\s*[-+]?(\d+(\.\d*)?|\.\d+)([eE][-+]?\d+)?\s*$")
_DIST = re.compile(r"^\s*([A-Za-z_]\w*)\s*\((.*)\)\s*$")


def parse_value(kind: str, text: str):
    """A literal's value: a float, or (distribution name, parameters); ValueError when it is not one."""
    if kind == "distribution":
        m = _DIST.match(text)
        if not m:
            raise ValueError(f"{text!r} is not a distribution such as Beta(5, 2)")
        args = tuple(_number(a) for a in m.group(2).split(","))
        return m.group(1), args
    return _number(text)


def _number(text: str) -> float:
    if not _NUMBER.match(text):
        raise ValueError(f"{text.strip()!r} is not a number")
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(f"{text.strip()!r} is not a finite number")
    return value


def literal(kind: str, value) -> str:
    """The text a value is written back as: a number with at most 4 significant digits, or a distribution."""
    if kind == "distribution":
        name, args = value
        return f"{name}({', '.join(_short(a) for a in args)})"
    if kind == "constant" and float(value).is_integer():
        return str(int(value))
    return _short(value)


def _short(x: float) -> str:
    text = f"{float(x):.4g}"
    return repr(float(x)) if "e" in text else text


def find(params: tuple[Parameter, ...], name: str) -> Parameter:
    """The parameter a --set names: a full name, or a constant's (or a parameter's default's) bare name."""
    for p in params:
        if p.name == name or (p.kind == "constant" and p.name in (f"const.{name}", f"param.{name}")):
            return p
    from rdsl.diagnostics import suggest

    names = [p.name for p in params]
    hint = suggest(name, names + [p.name.split(".", 1)[1] for p in params if p.kind == "constant"])
    listed = ", ".join(names) if len(names) <= 12 else ", ".join(names[:12]) + ", …"
    raise ParameterError(f"the game has no number named {name!r}" + (f"; {hint}" if hint else "")
                         + (f" (it has: {listed})" if names else " (it has none)"))


def split_values(text: str) -> list[str]:
    """`0.1,0.2` or `Beta(3,2),Beta(4,3)`: the values of a --set, split at commas outside parentheses."""
    out: list[str] = []
    cur: list[str] = []
    depth = 0
    for ch in text:
        if ch == "(":
            depth += 1
        elif ch == ")":
            depth -= 1
        if ch == "," and depth == 0:
            out.append("".join(cur).strip())
            cur = []
        else:
            cur.append(ch)
    out.append("".join(cur).strip())
    return out


def choose_statements(items: Iterable[A.Item]) -> tuple[A.Choose, ...]:
    """The user model's `choose` statements, the N-th of which (from 1) has the weights `user.choose.N.K`."""
    for item in items:
        if isinstance(item, A.UserModel):
            return tuple(_chooses(item))
    return ()
