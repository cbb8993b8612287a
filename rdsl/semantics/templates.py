"""Utterance templates: jinja2 in a sandbox, checked when the game is compiled.

A game file runs no code: templates render in `SandboxedEnvironment` with
`StrictUndefined`, and any reach for attributes or items (the way out of a
sandbox starts with `''.__class__`) is refused before anything renders.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Iterable
from typing import Any

from rdsl.diagnostics import suggest


@functools.cache
def environment():
    from jinja2 import StrictUndefined
    from jinja2.sandbox import SandboxedEnvironment

    return SandboxedEnvironment(undefined=StrictUndefined, autoescape=False)


# A template of text and {{ NAME }} only, as nearly every utterance is, is read and rendered here in
# one pass (a 2 MB template in well under a second); anything else goes to jinja2, which renders it
# or says what is wrong with it. Both give the same text: `tests/test_templates.py` compares them.
_PLACE = re.compile(r"\{\{[ \t\n]*([A-Za-z_][A-Za-z0-9_]*)[ \t\n]*\}\}")
_JINJA = ("{{", "{%", "{#")


@functools.lru_cache(maxsize=1024)
def _simple(text: str) -> tuple | None:
    """(texts, names): the template split at its {{ NAME }}s, when that is all it holds; else None."""
    texts, names, at = [], [], 0
    for m in _PLACE.finditer(text):
        texts.append(text[at:m.start()])
        names.append(m.group(1))
        at = m.end()
    texts.append(text[at:])
    if any(mark in t for t in texts for mark in _JINJA) or any(t.endswith("{") and i < len(names)
                                                               for i, t in enumerate(texts)):
        return None  # a tag, a comment, an expression or a brace jinja2 might read otherwise
    if text.endswith("\n"):  # jinja2 drops one trailing newline (keep_trailing_newline is off)
        texts[-1] = texts[-1][:-1]
    return tuple(texts), tuple(names)


def check_template(text: str, names: Iterable[str]) -> list[tuple[str, str | None]]:
    """Problems with a template: syntax, undefined names, attribute access."""
    known = set(names)
    simple = _simple(text)
    if simple is not None:
        return [(f"the utterance template uses the undefined name '{name}'", suggest(name, known))
                for name in sorted(set(simple[1]) - known)]
    from jinja2 import TemplateSyntaxError, nodes

    env = environment()
    try:
        tree = env.parse(text)
    except TemplateSyntaxError as e:
        return [(f"the utterance template does not parse: {e.message}", None)]
    problems: list[tuple[str, str | None]] = []
    for node in tree.find_all((nodes.Getattr, nodes.Getitem)):
        attr = getattr(node, "attr", None)
        what = f"'.{attr}'" if attr else "indexing"
        problems.append((f"the utterance template reaches into a value ({what}); templates may only name values",
                         "write {{ name }} with a constant, variable, predicate or act parameter"))
    for _ in tree.find_all((nodes.Call, nodes.Filter, nodes.Test)):
        problems.append(("the utterance template calls a function or filter; templates may only name values", None))
        break
    # Only text and {{ name }}: a tag ({% for %}, {% include %}, {% set %}, …) or an operator would
    # fail or misbehave when the template renders, long after the game was checked.
    allowed = (nodes.Template, nodes.Output, nodes.TemplateData, nodes.Name, nodes.Const,
               nodes.Getattr, nodes.Getitem, nodes.Call, nodes.Filter, nodes.Test)  # the last four: reported above
    for node in tree.find_all(nodes.Node):
        if not isinstance(node, allowed):
            what = f"a '{{% {type(node).__name__.lower()} %}}' tag" if isinstance(node, nodes.Stmt) else "an expression"
            problems.append((f"the utterance template uses {what}; templates may only name values",
                             "write text and {{ name }} with a constant, variable, predicate or act parameter"))
            break
    if problems:  # nothing of a refused template is evaluated, not even by jinja's constant folding
        return problems
    for name in sorted(_names(tree) - known):
        problems.append((f"the utterance template uses the undefined name '{name}'", suggest(name, known)))
    return problems


def _names(tree) -> set[str]:
    """The names a parsed template reads, from its syntax tree alone: jinja's own
    `find_undeclared_variables` compiles the template, and compiling folds constants."""
    from jinja2 import nodes

    return {n.name for n in tree.find_all(nodes.Name) if n.ctx == "load"}


@functools.lru_cache(maxsize=1024)
def template_names(text: str) -> frozenset[str]:
    """The names a template reads (none when it does not parse: that is reported on its own)."""
    simple = _simple(text)
    if simple is not None:
        return frozenset(simple[1])
    from jinja2 import TemplateSyntaxError

    try:
        return frozenset(_names(environment().parse(text)))
    except TemplateSyntaxError:
        return frozenset()


def render(text: str, values: dict[str, Any]) -> str:
    simple = _simple(text)
    if simple is None:
        return _compiled(text).render(**values)
    texts, names = simple
    out = [texts[0]]
    for name, after in zip(names, texts[1:]):
        if name not in values:
            from jinja2 import UndefinedError

            raise UndefinedError(f"'{name}' is undefined")
        out.append(str(values[name]))
        out.append(after)
    return "".join(out)


@functools.lru_cache(maxsize=1024)
def _compiled(text: str):
    """A template compiled once: compiling costs some 0.3 ms, rendering a few µs (a live turn renders two)."""
    return environment().from_string(text)
