"""The compiled backend: each game's turn and learning loop generated as Python source and compiled by numba.

`kernel_for(game)` gives the game's `Kernel` (`kernel.py`), or None with the reason
when it cannot run: numba is not importable, or the game uses a construct that only
the interpreter runs (`codegen.Unsupported`). `hierarchy_kernel_for(game)` gives a game
with sub-games its `HierarchyKernel` (`hierarchy.py`), which trains it. The interpreter (`rdsl/runtime/env.py`)
is the reference: for the same seed both write the same bytes (tests/test_backends.py).
"""

from __future__ import annotations

BACKENDS = ("compiled", "interp")
_KERNELS: dict[tuple[int, str], tuple[object, str | None]] = {}


def kernel_for(game):
    """(kernel, None), or (None, why the interpreter runs instead); loaded once per game and process."""
    key = (id(game), game.source_hash)
    hit = _KERNELS.get(key)
    if hit is None:
        hit = _KERNELS[key] = _load(game)
    return hit


_NAMED = object()


def hierarchy_kernel_for(game, mode: str = "hsmq", baseline: object = _NAMED):
    """For a game with sub-games: (HierarchyKernel, None), or (None, why the interpreter runs instead): numba
    is not importable, a game of the tree uses what only the interpreter runs, sub-games nest deeper than one
    level, or `mode` is neither "hsmq" nor "fixed" (the flat agent runs on the interpreter). For "fixed", say
    which baseline (`baseline`, None for the first), as HierarchyKernel.train must be told it too."""
    if mode not in ("hsmq", "fixed") or (mode == "fixed" and baseline is _NAMED):
        return None, f"the compiled backend does not run the {mode!r} mode of a hierarchy"
    key = (id(game), game.source_hash + ":hierarchy")
    hit = _KERNELS.get(key)
    if hit is None:
        hit = _KERNELS[key] = _load(game, hierarchy=True)
    return hit


def _load(game, hierarchy: bool = False):
    try:
        import numba  # noqa: F401 (only whether it imports)
    except ImportError as e:  # a platform without numba's wheels: the interpreter is complete without it
        return None, f"numba cannot be imported ({e})"
    from rdsl.runtime.native.codegen import Unsupported
    from rdsl.runtime.native.kernel import CacheError, load

    if game.children and not hierarchy:  # a hierarchy's kernel only trains (hierarchy_kernel_for)
        return None, "the compiled backend trains a game with sub-games (hierarchy_kernel_for), nothing else yet"
    try:
        return load(game), None
    except Unsupported as e:
        return None, f"the compiled backend does not run {e}"
    except CacheError as e:
        return None, str(e)
