"""Shared helpers for the runtime tests: compiled test games and act lookup."""

from __future__ import annotations

import functools
from pathlib import Path

from rdsl.compiler.compile import compile_file

ROOT = Path(__file__).resolve().parent.parent
GAMES = Path(__file__).resolve().parent / "games"
ARM = ROOT / "games" / "arm_imitation.rdl"


@functools.cache
def game(name: str):
    """A compiled game: a file in tests/games (without .rdl) or 'arm' for the paper's game."""
    path = ARM if name == "arm" else GAMES / f"{name}.rdl"
    return compile_file(path)[0]


def game_from_text(name: str, text: str):
    return compile_file(GAMES / f"{name}.rdl", text=text)[0]


def sys_act(g, label: str) -> int:
    return g.system_acts.index(label)


def user_act(g, label: str) -> int:
    return g.user_acts.index(label)


def form(g, name: str) -> int:
    return g.form_names.index(name)


def field(g, label: str) -> int:
    return [f.label for f in g.model.fields].index(label)


def value_index(g, label: str, value) -> int:
    return g.model.fields[field(g, label)].domain.index(value)


def likelihood(k: int, value: int, conf: float):
    """The documented virtual evidence: c on the recognised value, (1 - c)/(k - 1) on each other."""
    import numpy as np

    lik = np.full(k, (1 - conf) / (k - 1))
    lik[value] = conf
    return lik


def star_posterior(spec, observations):
    """p(estimate | recognitions) by hand for a network whose observed nodes are children of the
    estimate root, each recognition an independent observation: prior × ∏ Σ_v L(v) p(v | root)."""
    import numpy as np

    nodes = {n.name: n for n in spec.nodes}
    post = np.array([row[0] for row in nodes[spec.estimate].cpt], dtype=float)
    for name, lik in observations:
        cpt = np.array(nodes[name].cpt)  # rows: node state; columns: the root's state
        post = post * np.array([sum(lik[v] * cpt[v, t] for v in range(len(lik))) for t in range(len(post))])
    return post / post.sum()
