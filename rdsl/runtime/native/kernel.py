"""The compiled backend: a game's generated module, built once per content and cached on disk, and its driver.

`load(game)` writes the module that `codegen.Generator` and `template` (`DIALOGUE`, `RUN`) make
for the game (with its tables beside it, as .npz), imports it, and lets numba compile
it, or load what it compiled before (`cache=True`: the machine code sits in the
module's `__pycache__`). The folder is named by a hash of everything the machine code
depends on: the generated source, the tables, this package's sources and numba's
version, so a changed game or a changed rdsl never meets a stale kernel.

`Kernel.train` runs the same training loop as `rdsl.runtime.train.train`, in chunks of
dialogues between which it reports progress and asks whether to stop, and it hands
back the same random streams (`Draws`), agent (`QAgent`) and trace.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import io
import os
import shutil
import sys
import tempfile
import time
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numba.core.errors import NumbaWarning

from rdsl.compiler.game import CompiledGame
from rdsl.errors import RdslUserError
from rdsl.runtime.agent import QAgent, Settings
from rdsl.runtime.draws import BLOCK, Draws
from rdsl.runtime.env import DialogueEnv, check_max_turns, describe_fields, parse_channels
from rdsl.runtime.evaluate import GameRuntimeError, magnitude
from rdsl.runtime.native import codegen, support, template
from rdsl.runtime.native.codegen import E_FIELDS, SAID_CAPACITY, SIM_FIELDS, Unsupported
from rdsl.semantics import domains as D

# the loop releases the GIL (learners run side by side in threads) and takes it back for the
# moment a block of random numbers is drawn by numpy: numba warns that that part is serial
warnings.filterwarnings("ignore", message="Code running in object mode won't allow parallel execution",
                        category=NumbaWarning)
FORM_CACHE_LIMIT = 1 << 21  # the form cache: an array over the constrained fields' values, up to 16 MiB a learner
TRACE_CHUNK = 1 << 16


def cache_root() -> Path:
    env = os.environ.get("RDSL_CACHE")
    if env:
        return Path(env) / "kernels"
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "rdsl" / "kernels"


# ------------------------------------------------------------------ the game's tables
class Layout:
    """What the generated module reads, worked out from a `DialogueEnv` of the game (its channel
    plans, belief trackers and form index), so both backends share one reading of the model."""

    sim_p: np.ndarray  # the simulator's numbers (codegen's sim_values), set by `source` once the parts are made

    def __init__(self, game: CompiledGame):
        self.game = game
        if any(child.children for child in game.children):
            raise Unsupported("sub-games that invoke sub-games yet (the hierarchy runs on the interpreter)")
        env = DialogueEnv(game, None, trace=False)
        m = game.model
        self.gen = codegen.Generator(game)
        self.tables: dict[str, np.ndarray] = {}
        self.scalars: dict[str, int] = {}
        for t in env._trackers:
            if t.star is None:
                raise Unsupported(f"the belief '{t.spec.name}' is not star-shaped "
                                  "(its network runs on the interpreter)")
        self._plans(env)
        self._beliefs(env)
        self._forms(env)
        self._agent(game)
        self._variables(m)
        silence = game.program.user.silence
        self.scalars.update(N_SYSTEM=len(m.system_acts), N_CHANNELS=len(m.channels),
                            N_BECOMES=len(game.program.reward.becomes), SILENCE=-1 if silence is None else silence,
                            N_BELIEFS=len(m.beliefs))

    def _plans(self, env: DialogueEnv) -> None:
        starts, ch, err, opt_start, opt = [0], [], [], [0], []
        cols: dict[str, list] = {k: [] for k in ("RK", "RA", "RB", "RJ", "WK", "WA", "WB", "WJ")}
        self.betas: list[tuple[float, float]] = []  # in the order DialogueEnv._bind_draws creates the streams
        miss, dyn, cf_start, cf_act, cf_p = [], [], [0], [], []
        for row in env.plans:
            for ci, error, options, right, wrong, _, more in row:
                ch.append(ci)
                err.append(error)
                opt.extend(options)
                opt_start.append(len(opt))
                for side, dist in (("R", right), ("W", wrong)):
                    kind, a, b, j = self._distribution(dist)
                    cols[side + "K"].append(kind)
                    cols[side + "A"].append(a)
                    cols[side + "B"].append(b)
                    cols[side + "J"].append(j)
                dyn.append(more is not None)
                miss.append(more[0] if more is not None else 0.0)
                for target, p in (more[3] if more is not None else ()):
                    cf_act.append(target)
                    cf_p.append(p)
                cf_start.append(len(cf_act))
                for _, c in (more[4] if more is not None else ()):  # DialogueEnv._bind_draws's order
                    self._distribution(c.right)
                    self._distribution(c.wrong)
            starts.append(len(ch))
        t = self.tables
        t["PL_START"] = np.array(starts, dtype=np.int64)
        t["PL_CH"] = np.array(ch, dtype=np.int64).reshape(-1)
        t["PL_ERR"] = np.array(err, dtype=np.float64).reshape(-1)
        t["PL_OPT_START"] = np.array(opt_start, dtype=np.int64)
        t["PL_OPT"] = np.array([*opt, 0], dtype=np.int64)
        for k, v in cols.items():
            t["PL_" + k] = np.array(v, dtype=np.int64 if k[1] in "KJ" else np.float64).reshape(-1)
        for k in ("PL_CH", "PL_ERR", *("PL_" + c for c in cols)):
            if len(t[k]) == 0:
                t[k] = np.zeros(1, dtype=t[k].dtype)
        # the simulator's numbers go in the frame, not the code: they leave the kernel's key (codegen.SIM_FIELDS)
        self.sim = {name.lower(): t.pop(name) for name in ("PL_ERR", "PL_RK", "PL_RA", "PL_RB", "PL_RJ",
                                                           "PL_WK", "PL_WA", "PL_WB", "PL_WJ")}
        self.sim = {("pl_err" if k == "pl_err" else "pl" + k[3] + "_" + k[4]): v for k, v in self.sim.items()}
        t.update(PL_DYN=np.array(dyn or [False], dtype=np.bool_), PL_CF_START=np.array(cf_start, dtype=np.int64),
                 PL_CF_ACT=np.array(cf_act or [0], dtype=np.int64))
        self.sim.update(pl_miss=np.array(miss or [0.0], dtype=np.float64), pl_cf=np.array(cf_p or [0.0]))
        self._alarms(env)  # after every plan: DialogueEnv._bind_draws binds the alarms' samplers last
        self._pairs()
        self.beta_params = np.array(self.betas or [(1.0, 1.0)], dtype=np.float64)

    def _distribution(self, dist) -> tuple[int, float, float, int]:
        """A confidence distribution as the kernel reads it: (kind, a, b, its Beta stream), registering a
        Beta stream the first time it is met (in DialogueEnv._bind_draws's order, so in the same order)."""
        kind, params = dist.kind, dist.params
        j = 0
        if kind == "Beta":
            key = (float(params[0]), float(params[1]))
            if key not in self.betas:
                self.betas.append(key)
            j = self.betas.index(key)
        return {"Fixed": 0, "Beta": 1, "Uniform": 2}[kind], float(params[0]), \
            float(params[1]) if len(params) > 1 else 0.0, j

    def _alarms(self, env: DialogueEnv) -> None:
        """Per channel: whether it may hear a spurious act, its constant rate and the acts it may be."""
        n = len(self.game.program.channels)
        on, rate, start, acts = np.zeros(max(n, 1), dtype=np.bool_), np.zeros(max(n, 1)), [0] * (n + 1), []
        by_channel = {a[0]: a for a in env.alarms}
        for ci in range(n):
            alarm = by_channel.get(ci)
            if alarm is not None:
                on[ci], rate[ci] = True, alarm[1]
                acts.extend(alarm[3])
                self._distribution(alarm[4])
                for _, c in alarm[6]:
                    self._distribution(c.wrong)
            start[ci + 1] = len(acts)
        self.tables.update(CH_ALARM=on, FA_START=np.array(start, dtype=np.int64),
                           FA_ACT=np.array(acts or [0], dtype=np.int64))
        self.sim["fa_p"] = rate
        self.scalars["HAS_ALARMS"] = int(bool(env.alarms))

    def _pairs(self) -> None:
        """Every channel's confidence pairs (codegen.pair_ids): its plain pair, then its `confidence … when`
        ones, as [pair, 0 right | 1 wrong]. A Beta that nothing draws (a channel that hears nothing) is Fixed."""
        rows = []
        for ch in self.game.program.channels:
            rows.append((ch.right, ch.wrong))
            rows.extend((c.right, c.wrong) for c in ch.confidences)
        k, a, b, j = (np.zeros((max(len(rows), 1), 2), dtype=dt) for dt in (np.int64, np.float64, np.float64, np.int64))
        for i, pair in enumerate(rows):
            for side, dist in enumerate(pair):
                used = dist.kind != "Beta" or (float(dist.params[0]), float(dist.params[1])) in self.betas
                k[i, side], a[i, side], b[i, side], j[i, side] = self._distribution(dist) if used else (0, 1.0, 0.0, 0)
        self.sim.update(cp_k=k, cp_a=a, cp_b=b, cp_j=j)
        self.tables["CH_PAIR"] = np.array(codegen.pair_ids(self.game.program)[0] or [0], dtype=np.int64)

    def _beliefs(self, env: DialogueEnv) -> None:
        trackers = env._trackers
        nb = max(len(trackers), 1)
        smax = max([t.slots for t in trackers] + [1])
        kmax = max([len(t._prior) for t in trackers] + [1])
        if kmax > support.MAX_STATES:
            raise Unsupported(f"a belief slot of {kmax} states (the compiled backend sums up to {support.MAX_STATES})")
        nmax = max([len(t.nodes) for t in trackers] + [1])
        vmax = max([max(t.cards.values()) for t in trackers] + [1])
        t = self.tables
        t["SLOTS"] = np.array([tr.slots for tr in trackers] + [0] * (nb - len(trackers)), dtype=np.int64)
        t["K"] = np.array([len(tr._prior) for tr in trackers] + [1] * (nb - len(trackers)), dtype=np.int64)
        prior, to_value = np.zeros((nb, kmax)), np.zeros((nb, kmax))
        keep = np.zeros((nb, kmax), dtype=np.bool_)
        node_k = np.ones((nb, nmax), dtype=np.int64)
        node_lift = np.zeros((nb, nmax), dtype=np.bool_)
        node_rows = np.zeros((nb, nmax, vmax, kmax))
        for b, tr in enumerate(trackers):
            prior[b, :len(tr._prior)] = tr._prior
            values = self.gen.tables[self.gen.element_values(tr.spec.element)]
            for j, e in enumerate(tr.to_element):
                if e >= 0:
                    keep[b, j] = True
                    to_value[b, j] = values[e]
            for n, name in enumerate(tr.nodes):
                node_k[b, n] = tr.cards[name]
                rows = tr._rows.get(name)
                if rows is not None:
                    node_lift[b, n] = True
                    node_rows[b, n, :len(rows), :len(rows[0])] = rows
        t.update(PRIOR=prior, TO_VALUE=to_value, KEEP=keep, NODE_K=node_k, NODE_LIFT=node_lift, NODE_ROWS=node_rows)
        # which observe routes each (belief, channel, act), as BeliefTracker.routes (a later one wins)
        m = self.game.model
        obs_of = np.zeros((nb, max(len(m.channels), 1), max(len(m.user_acts), 1)), dtype=np.int64)
        for b, tr in enumerate(trackers):
            for k, o in enumerate(tr.spec.observes):
                obs_of[b, o.channel, list(o.acts)] = k
        t["OBS_OF"] = obs_of
        self.scalars["MAX_OBS"] = max([len(tr.spec.observes) for tr in trackers] + [1])
        self.shape = (nb, smax, kmax)

    def routes(self, channels: frozenset[int]) -> tuple[np.ndarray, np.ndarray]:
        """Per belief, channel and user act: the observed node (or -1) and its value, for these channels,
        as `BeliefTracker.routes` has them (a later `observe` of the same act and channel wins)."""
        m = self.game.model
        nb = max(len(m.beliefs), 1)
        node = np.full((nb, max(len(m.channels), 1), max(len(m.user_acts), 1)), -1, dtype=np.int64)
        value = np.zeros_like(node)
        for b, spec in enumerate(m.beliefs):
            index = {n.name: i for i, n in enumerate(spec.nodes)}
            for o in spec.observes:
                if o.channel in channels:
                    for act, v in zip(o.acts, o.values):
                        node[b, o.channel, act] = index[o.node]
                        value[b, o.channel, act] = v
        return node, value

    def _forms(self, env: DialogueEnv) -> None:
        m, space = self.game.model, self.game.space
        term_start, lit_start, lit_field, lit_offset, sets = [0], [0], [], [], []
        size = 0
        for form_terms in env.run.form_terms:
            for term in form_terms:
                for f, allowed in term:
                    n = m.fields[f].domain.size
                    row = np.zeros(n, dtype=np.bool_)
                    row[list(allowed)] = True
                    lit_field.append(f)
                    lit_offset.append(size)
                    sets.append(row)
                    size += n
                lit_start.append(len(lit_field))
            term_start.append(len(lit_start) - 1)
        sizes = [m.fields[f].domain.size for f in env.run.constrained]
        strides, acc = [], 1
        for n in reversed(sizes):
            strides.append(acc)
            acc *= n
        strides.reverse()
        self.form_cache_size = acc if acc <= FORM_CACHE_LIMIT else 0
        w_start, w_field, w_weight, offsets = [0], [], [], []
        for offset, weights in env.run.radix:
            offsets.append(offset)
            for f, w in weights:
                w_field.append(f)
                w_weight.append(w)
            w_start.append(len(w_field))
        i64 = np.int64
        self.tables.update(
            FORM_ORDER=np.array(space.order, dtype=i64), TERM_START=np.array(term_start, dtype=i64),
            LIT_START=np.array(lit_start, dtype=i64), LIT_FIELD=np.array(lit_field or [0], dtype=i64),
            LIT_OFFSET=np.array(lit_offset or [0], dtype=i64),
            LIT_SETS=np.concatenate(sets) if sets else np.zeros(1, dtype=np.bool_),
            KEY_FIELDS=np.array(env.run.constrained, dtype=i64).reshape(-1),
            KEY_STRIDES=np.array(strides, dtype=i64).reshape(-1),
            FORM_OFFSET=np.array(offsets, dtype=i64), W_START=np.array(w_start, dtype=i64),
            W_FIELD=np.array(w_field or [0], dtype=i64), W_WEIGHT=np.array(w_weight or [0], dtype=i64))
        self.scalars["GOAL"] = -1 if m.goal is None else m.goal

    def _agent(self, game: CompiledGame) -> None:
        allowed = [np.flatnonzero(row).tolist() for row in game.mask]
        starts, acts = [0], []
        pos = np.zeros(game.mask.shape, dtype=np.int64)
        for f, a in enumerate(allowed):
            acts.extend(a)
            starts.append(len(acts))
            for i, x in enumerate(a):
                pos[f, x] = i
        self.width = max([len(a) for a in allowed] + [1])
        self.tables.update(AL_START=np.array(starts, dtype=np.int64),
                           AL_N=np.array([len(a) for a in allowed], dtype=np.int64),
                           AL_ACTS=np.array(acts or [0], dtype=np.int64), POS=pos,
                           DECIDES=np.array([len(a) > 1 for a in allowed], dtype=np.bool_))

    def after_on(self, channels: str) -> np.ndarray:
        """Per sub-game, whether its `observe … after` evidence counts under this channel condition (each
        sub-game is a source, numbered after the channels: env.parse_channels)."""
        chosen, n_ch = parse_channels(self.game, channels), len(self.game.model.channels)
        return np.array([n_ch + g in chosen for g in range(len(self.game.children))] or [False], dtype=np.bool_)

    def params(self, values: Mapping[str, Any] | None = None) -> np.ndarray:
        """The parameters as the kernel takes them (P of `template.RUN`), in Program.params order: `values` by
        name (an enumeration's value by its name), the others at their defaults."""
        return codegen.param_values(self.game, values or {})

    def outcomes(self, outc: np.ndarray) -> dict[str, Any]:
        """The kernel's outcomes (outc) as the interpreter's DialogueEnv.outcomes gives them: by name, an
        enumeration's value by its name."""
        out: dict[str, Any] = {}
        for x, spec in zip(outc.tolist(), self.game.model.outcomes):
            if isinstance(spec.domain, D.EnumDomain):
                out[spec.name] = spec.domain.values[int(x)] if x >= 0 else None
            else:
                out[spec.name] = x
        return out

    def _variables(self, m) -> None:
        gen = self.gen
        scalars = [v for v in m.variables if v.name in gen.scalar_vars]
        seqs = [v for v in m.variables if v.name in gen.seq_vars]
        self.tables["XV_INIT"] = np.array([gen.scalar_float(v.init) for v in scalars] or [0.0])
        width = max([v.domain.max_length for v in seqs] + [1])
        init = np.zeros((max(len(seqs), 1), width))
        lengths = np.zeros(max(len(seqs), 1), dtype=np.int64)
        for j, v in enumerate(seqs):
            init[j, :len(v.init)] = [gen.scalar_float(x) for x in v.init]
            lengths[j] = len(v.init)
        self.tables.update(QV_INIT=init, QL_INIT=lengths, NO_INDEX=np.zeros(1, dtype=np.int64))


# ------------------------------------------------------------------ the module
def _package_hash() -> str:
    h = hashlib.sha256()
    for mod in (codegen, support, template, sys.modules[__name__]):
        assert mod.__file__ is not None  # rdsl's own modules, each loaded from its file
        h.update(Path(mod.__file__).read_bytes())
    import numba

    h.update(numba.__version__.encode())
    return h.hexdigest()


def source(layout: Layout, children: tuple[str, ...] = ()) -> tuple[str, dict[str, np.ndarray]]:
    """The module's text and its tables; `children` are the modules of the sub-games it invokes (their names
    hold their keys, so this module's key changes whenever a child's does)."""
    parts = layout.gen.parts()
    layout.sim_p = np.array(layout.gen.sim_values or [0.0], dtype=np.float64)  # filled as the parts were made
    parts["UNPACK"] = [f"{E_FIELDS} = E"]
    parts["CLOSE"] = template.CLOSE.strip("\n").split("\n")
    tables = {**layout.gen.tables, **layout.tables}
    # nothing of the game but its code and tables: games that differ only in what the kernel does not
    # read (a seed, a template, a comment) share one kernel
    lines = ["# Generated by rdsl (rdsl/runtime/native): do not edit.",
             "import math", "import os", "", "import numpy as np", "from numba import njit", "",
             "from rdsl.runtime.draws import BLOCK",
             "from rdsl.runtime.evaluate import GameRuntimeError",
             "from rdsl.runtime.native.support import *  # noqa: F403",
             *(f"from {name} import dialogues as dialogues_{i}" for i, name in enumerate(children)), "",
             "_T = np.load(os.path.join(os.path.dirname(__file__), 'tables.npz'), allow_pickle=False)"]
    lines += [f"{name} = _T[{name!r}]" for name in sorted(tables)]
    lines += [f"{name} = {value}" for name, value in sorted(layout.scalars.items())]
    parts["DIALOGUE"] = codegen.fill(template.DIALOGUE, parts).strip("\n").split("\n")
    return "\n".join(lines) + "\n\n" + codegen.fill(template.RUN, parts) + "\n", tables


_LOADED: dict[str, object] = {}


class CacheError(RdslUserError):
    """The kernel cache cannot be written or read: the interpreter runs instead (the message says where)."""


def load(game: CompiledGame) -> Kernel:
    """The game's kernel (built, or found in the cache); `Unsupported` when the game needs the interpreter,
    `CacheError` when the cache folder cannot be used."""
    children = tuple(load(child) for child in game.children)  # each its own kernel, as alone: loaded first
    layout = Layout(game)
    text, tables = source(layout, tuple(c.module.__name__ for c in children))
    buf = io.BytesIO()
    # numbers only (the module loads them with allow_pickle=False). The keyword is not passed here: numpy
    # before 2.1 would store it as one more array, and numpy's stubs let **tables reach that bool parameter.
    np.savez(buf, **tables)  # type: ignore[arg-type]
    key = hashlib.sha256(text.encode() + buf.getvalue() + _package_hash().encode()).hexdigest()[:24]
    module = _LOADED.get(key)
    if module is None:
        folder = cache_root() / key
        try:
            module = _import(folder, key, text, buf.getvalue())
        except Exception:  # a folder left damaged (a full disk, a killed build): built again, once
            try:
                shutil.rmtree(folder, ignore_errors=True)
                module = _import(folder, key, text, buf.getvalue())
            except OSError as e:
                raise CacheError(f"the kernel cache {cache_root()} cannot be used ({e.strerror or e})") from None
        _LOADED[key] = module
    if children:
        from rdsl.runtime.native.hierarchy import HierarchyKernel

        return HierarchyKernel(game, layout, module, children)
    return Kernel(game, layout, module)


def _import(folder: Path, key: str, text: str, tables: bytes):
    """The generated module in `folder`, written there first (whole, by one rename) when it is not."""
    if not (folder / "kernel.py").exists():
        folder.parent.mkdir(parents=True, exist_ok=True, mode=0o700)  # numba's own cache files: this user's alone
        tmp = Path(tempfile.mkdtemp(prefix=".build-", dir=folder.parent))
        (tmp / "tables.npz").write_bytes(tables)
        (tmp / "kernel.py").write_text(text)
        try:
            os.rename(tmp, folder)
        except OSError:  # another process built it first
            shutil.rmtree(tmp, ignore_errors=True)
    if (folder / "kernel.py").read_text() != text:
        raise OSError(f"{folder / 'kernel.py'} is not the kernel it should be")
    spec = importlib.util.spec_from_file_location(f"rdsl_kernel_{key}", folder / "kernel.py")
    assert spec is not None and spec.loader is not None  # a .py file's location always has both
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # numba finds a cached function's module by its name
    spec.loader.exec_module(module)  # our own generated file, from our cache folder
    return module


class _Typed:
    """A kernel function called many times in a run with arguments of the same types. numba's dispatcher types
    every argument at every call (about 10 ms for a hierarchy's nested tuples of arrays, 30% of 10,000 sessions
    of the companion game); this types them at the first call only, then calls the compiled entry point."""

    def __init__(self, dispatcher):
        self.dispatcher, self.entry = dispatcher, None
        self.types: tuple | None = None

    def __call__(self, *args):
        if self.entry is not None:
            return self.entry(*args)
        result = self.dispatcher(*args)
        self.types = tuple(self.dispatcher.typeof_pyval(a) for a in args)
        compiled = self.dispatcher.overloads.get(self.types)
        if compiled is not None:
            self.entry = compiled.entry_point
        return result


class Kernel:
    def __init__(self, game: CompiledGame, layout: Layout, module):
        self.game, self.layout, self.module = game, layout, module
        self.folder = Path(module.__file__).parent

    def message(self, text: str, frame: tuple) -> str:
        """The interpreter's message for an error the kernel raised as a code ('@…'), from the values it
        left in errv and the state it stopped in."""
        errv, fields = frame[-2], frame[0]
        if text == "@index":
            return f"index {int(errv[0])} outside a sequence of length {int(errv[1])}"
        if text == "@float-index":
            return f"index {float(errv[0])!r} outside a sequence of length {int(errv[1])}"
        if text == "@no-form":
            return "no logical form holds in the state " + describe_fields(self.game.model, fields)
        if text.startswith("@") and text[1:].isdigit():
            template, kinds = self.layout.gen.errors[int(text[1:])]
            if int(text[1:]) == 0:
                kinds = ("int", "belief", "float")
            shown = [_shown(errv[j], kind, self.layout.gen.symbols, self.game) for j, kind in enumerate(kinds)]
            return template.format(*shown)
        return text

    def error(self, code: str, frame: tuple) -> GameRuntimeError:
        """The interpreter's GameRuntimeError for a code the kernel raised: its message, and its place,
        rule, dialogue and turn from `where`."""
        e = GameRuntimeError(self.message(code, frame))
        dialogue, turn, site = (int(x) for x in frame[-1][:3])
        if site >= 0:
            e.span, e.rule = self.layout.gen.sites[site]
        e.dialogue, e.turn = dialogue + 1, turn
        return e

    @property
    def cached(self) -> bool:
        """Whether numba has the training loop's machine code on disk (or in this process) already."""
        return bool(self.module.dialogues.overloads) or \
            any((self.folder / "__pycache__").glob("kernel.dialogues-*.nbi"))

    def frame(self, env_draws: Draws, shared: tuple | None = None, union: list | None = None) -> tuple:
        """The arrays of one dialogue's state (E), and the simulation's streams exported into them. In a
        hierarchy every game's frame holds the same stream arrays (`shared`: ub, us, bb, bs, bp over the
        `union` of the Beta streams), and its confidences' stream indices are remapped to that union."""
        lay, m = self.layout, self.game.model
        nb, smax, kmax = lay.shape
        qinit = lay.tables["QV_INIT"]
        betas = _export(env_draws, lay.betas) if shared is None else shared
        sim = [lay.sim[k] for k in SIM_FIELDS[:-1]]
        if union is not None:
            remap = np.array([union.index(b) for b in lay.betas] or [0], dtype=np.int64)
            sim = [remap[v] if k in ("plr_j", "plw_j", "cp_j") else v for k, v in zip(SIM_FIELDS, sim)]
        return (np.zeros(len(m.fields), dtype=np.int64), lay.tables["XV_INIT"].copy(), qinit.copy(),
                lay.tables["QL_INIT"].copy(), np.ones((nb, smax, kmax)), np.zeros((nb, smax), dtype=np.bool_),
                np.zeros((nb, smax), dtype=np.bool_), np.zeros((nb, smax), dtype=np.int64), np.zeros((nb, smax)),
                np.zeros((nb, smax)), np.zeros(nb, dtype=np.int64), np.zeros(nb), np.zeros(nb, dtype=np.bool_),
                env_draws.rng, *betas, *sim, lay.sim_p,
                np.zeros(SAID_CAPACITY, dtype=np.int64), np.zeros(1, dtype=np.int64),
                np.zeros(kmax + 1), np.zeros(1, dtype=np.int64), np.zeros(4), np.full(4, -1, dtype=np.int64))

    def scratch(self) -> tuple:
        """The arrays a dialogue works in (W of `template.DIALOGUE`), made once for a run: nothing in them
        lasts from one dialogue to the next."""
        sc = self.layout.scalars
        n_said, n_ch, nb = SAID_CAPACITY, sc["N_CHANNELS"], max(sc["N_BELIEFS"], 1)
        max_obs, i64 = sc["MAX_OBS"], np.int64
        sources = max(n_ch + len(self.game.children), 1)  # a slot counter per channel, then per sub-game
        return (np.zeros(3, dtype=i64), np.empty(n_said + n_ch, dtype=i64), np.empty(n_said + n_ch),
                np.zeros(nb, dtype=i64), np.zeros((nb, sources), dtype=i64), np.empty((n_said, 5), dtype=i64),
                np.ones((nb, max_obs), dtype=np.bool_),  # per belief and observe: its `when` holds
                np.full((nb, max_obs), -1, dtype=i64),  # the state its `against` names
                np.empty(n_said), np.empty(n_said, dtype=np.bool_), np.zeros(max(sc["N_BECOMES"], 1), dtype=np.bool_))

    def warm(self) -> float:
        """Compile (or load from the cache) the training loop; the seconds it took."""
        start = time.perf_counter()
        # compiled all the same when the run raises: the run the user asked for meets the error, with its own seed
        with contextlib.suppress(GameRuntimeError):
            self.train(Settings.from_game(self.game, dialogues=1), 0, "joint")
        return time.perf_counter() - start

    def train(self, settings: Settings, seed: int = 0, channels: str = "joint",
              progress: Callable[[int], None] | None = None, resume=None,
              should_stop: Callable[[], bool] | None = None):
        """`rdsl.runtime.train.train` on the kernel: the same arguments, the same TrainResult."""
        start = _Start(self.game, settings, seed, resume)
        ep, qval, hkeys, hrows, trace, seconds = self._drive(start, settings, channels,
                                                             _export_q(start.agent, self.layout.width),
                                                             progress, should_stop)
        start.agent.q = self._values(hkeys, hrows, qval)
        from rdsl.runtime.train import TrainResult

        return TrainResult(start.rewards[:ep], start.turns[:ep], start.agent, settings, seed, channels, seconds,
                           (start.env_rng, start.agent_rng), trace.result(ep), start.goals[:ep])

    def run_fixed(self, states: np.ndarray, q: np.ndarray, settings: Settings, streams, channels: str):
        """A fixed policy's dialogues (rdsl.runtime.evaluation): what `train` from a checkpoint with these
        values and streams gives, with learning off in `settings`, without the agent's values either way
        (none change). Returns (rewards, turns, goals, seconds)."""
        start = _Start(self.game, settings, 0, None)
        start.env_rng, start.agent_rng = streams
        table = _table_arrays(self.layout, self.game.space, states, q)
        ep, _, _, _, _, seconds = self._drive(start, settings, channels, table, None, None)
        return start.rewards[:ep], start.turns[:ep], start.goals[:ep], seconds

    def _drive(self, start: _Start, settings: Settings, channels: str, table, progress, should_stop):
        """The kernel's calls for dialogues start.first .. settings.dialogues - 1."""
        check_max_turns(self.game, settings.max_turns)
        lay = self.layout
        for a, b in lay.betas:  # the streams the interpreter binds at its first reset, in its order
            start.env_rng.beta_sampler(a, b)
        frame = self.frame(start.env_rng)
        route_node, route_value = lay.routes(parse_channels(self.game, channels))
        aub, aus = _export_uniform(start.agent_rng)
        fcache = np.full(lay.form_cache_size, -1, dtype=np.int64)
        trace = _TraceBlocks(start, settings)
        s, n, first = settings, settings.dialogues, start.first
        scratch, routes = self.scratch(), (route_node, route_value, fcache, lay.after_on(channels))
        params, outc = lay.params(), np.zeros(max(len(self.game.program.outcomes), 1))
        results = (start.rewards[first:], start.turns[first:], start.goals[first:], trace.ends, first)
        plan = (int(s.max_turns), float(s.alpha), float(s.alpha_decay), float(s.alpha_min), float(s.gamma),
                float(s.epsilon), float(s.epsilon_decay), float(s.epsilon_min), trace.states, trace.codes, trace.used,
                -1)
        ep, chunk, stopped = first, 16, False
        dialogues = _Typed(self.module.dialogues)
        began = time.perf_counter()
        support._STOP.ask = should_stop
        try:
            while ep < n and not stopped:
                t0 = time.perf_counter()
                stop = min(n, ep + chunk)
                try:
                    reached, table, *_ = dialogues(
                        ep, stop, frame, scratch, routes, table, plan, start.agent_rng.rng, aub, aus, results,
                        should_stop is not None, params, outc, False, 0.0, ())
                except GameRuntimeError as e:
                    raise self.error(str(e), frame) from None
                if reached < 0:  # asked to stop before dialogue -reached - 1
                    reached, stopped = -reached - 1, True
                trace.ended(ep, reached)
                if progress is not None:
                    for i in range(ep, reached):
                        progress(i + 1)
                if reached < stop and not stopped:  # the trace block is full: keep it, go on in an empty one
                    trace.flush()
                elif time.perf_counter() - t0 < 0.05:  # calls of about 0.1 s: progress and signals stay prompt
                    chunk = min(chunk * 2, 1 << 14)
                ep = reached
        finally:
            support._STOP.ask = None
        seconds = time.perf_counter() - began
        _import_uniform(start.env_rng, frame[14], frame[15])  # the frame's streams (E_FIELDS: ub, us, bb, bs)
        _import_betas(start.env_rng, lay.betas, frame[16], frame[17])
        _import_uniform(start.agent_rng, aub, aus)
        hkeys, hrows, qval, _ = table
        return ep, qval, hkeys, hrows, trace, seconds

    def invocations(self, settings: Settings, seed: int, channels: str, calls: list[Mapping[str, Any]],
                    gamma_parent: float) -> tuple[list[Invoked], QAgent, tuple[Draws, Draws]]:
        """Dialogues of this game as a parent game invokes them: one call of the kernel's `dialogues` each, with
        that call's parameters (by name; the others at their defaults) and `settings.max_turns` as the limit,
        learning from the seed's streams. Returns per call what the parent reads (Invoked), then the agent
        and the (env, agent) streams where they ended."""
        check_max_turns(self.game, settings.max_turns)
        start, lay, s = _Start(self.game, settings, seed, None), self.layout, settings
        for a, b in lay.betas:
            start.env_rng.beta_sampler(a, b)
        frame = self.frame(start.env_rng)
        routes = (*lay.routes(parse_channels(self.game, channels)), np.full(lay.form_cache_size, -1, dtype=np.int64),
                  lay.after_on(channels))
        aub, aus = _export_uniform(start.agent_rng)
        trace = _TraceBlocks(start, settings)
        plan = (int(s.max_turns), float(s.alpha), float(s.alpha_decay), float(s.alpha_min), float(s.gamma),
                float(s.epsilon), float(s.epsilon_decay), float(s.epsilon_min), trace.states, trace.codes, trace.used,
                -1)
        table, scratch = _export_q(start.agent, lay.width), self.scratch()
        outc, out = np.zeros(max(len(self.game.program.outcomes), 1)), []
        for ep, values in enumerate(calls):
            if trace.used[0] + s.max_turns > len(trace.states):
                trace.flush()
            results = (np.zeros(1), np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.bool_),
                       np.zeros(1, dtype=np.int64), ep)
            try:
                _, table, total, disc, n, _, goal, _ = self.module.dialogues(
                    ep, ep + 1, frame, scratch, routes, table, plan, start.agent_rng.rng, aub, aus, results, False,
                    lay.params(values), outc, True, float(gamma_parent), ())
            except GameRuntimeError as e:
                raise self.error(str(e), frame) from None
            out.append(Invoked(lay.outcomes(outc), float(total), float(disc), int(n), "goal" if goal else "limit"))
        _import_uniform(start.env_rng, frame[14], frame[15])
        _import_betas(start.env_rng, lay.betas, frame[16], frame[17])
        _import_uniform(start.agent_rng, aub, aus)
        start.agent.q = self._values(table[0], table[1], table[2])
        return out, start.agent, (start.env_rng, start.agent_rng)

    def _values(self, hkeys: np.ndarray, hrows: np.ndarray, qval: np.ndarray) -> dict[int, list[float]]:
        """The kernel's table as QAgent's dict: its states in the order they got values, each with its
        allowed acts' values."""
        al_n, space = self.layout.tables["AL_N"], self.game.space
        pairs = _ordered(hkeys, hrows)
        states = np.array([s for s, _ in pairs], dtype=np.int64)
        widths = al_n[space.forms_of(states)].tolist() if len(pairs) else []
        return {state: qval[row, :n].tolist() for (state, row), n in zip(pairs, widths)}


@dataclass(frozen=True)
class Invoked:
    """What one invoked dialogue gives its parent (docs/design/hierarchy.md §2.6): its declared outcomes by name,
    its total reward, that reward discounted under the parent's gamma (sum_j gamma ** (j + 1) * r_j), its turns,
    and how it ended ("goal" or "limit")."""

    outcomes: dict[str, Any]
    total: float
    disc: float
    turns: int
    ended: str


class _Start:
    """Where a run starts: from nothing (the seed's streams), or from a checkpoint."""

    def __init__(self, game: CompiledGame, settings: Settings, seed: int, resume):
        from rdsl.runtime.train import streams

        n = settings.dialogues
        self.rewards, self.turns = np.zeros(n), np.zeros(n, dtype=np.int64)
        self.goals = np.zeros(n, dtype=np.bool_)
        self.agent = QAgent(game, settings)
        self.first, self.trace_start = 0, 0
        self.trace = (np.zeros(0, dtype=np.int64),) * 3  # states, codes, ends
        if resume is None:
            self.env_rng, self.agent_rng = streams(seed)
            return
        self.first = resume.done
        self.rewards[:self.first], self.turns[:self.first] = resume.rewards, resume.turns
        self.goals[:self.first] = resume.goals
        self.agent.load_table(game, resume.states, resume.q)
        self.env_rng, self.agent_rng = resume.env_draws, resume.agent_draws
        if resume.trace is not None:
            self.trace = (resume.trace.states, resume.trace.codes, resume.trace.ends)
            self.trace_start = resume.trace.start
        else:
            self.trace_start = self.first


class _TraceBlocks:
    """The robot's turns (train.Trace): what came before this call, then blocks the kernel fills."""

    def __init__(self, start: _Start, settings: Settings):
        cap = max(TRACE_CHUNK, 4 * settings.max_turns)
        self.states, self.codes = np.zeros(cap, dtype=np.int64), np.zeros(cap, dtype=np.int64)
        self.used = np.zeros(1, dtype=np.int64)
        self.ends = np.zeros(max(settings.dialogues - start.first, 0), dtype=np.int64)
        self.first, self.start = start.first, start.trace_start
        self.done_states, self.done_codes = [start.trace[0]], [start.trace[1]]
        self.done_ends = start.trace[2]
        self.base = len(start.trace[1])  # entries before the current block

    def ended(self, ep: int, reached: int) -> None:
        """Dialogues ep..reached-1 ended: their ends were written relative to the block."""
        self.ends[ep - self.first:reached - self.first] += self.base

    def flush(self) -> None:
        k = int(self.used[0])
        self.done_states.append(self.states[:k].copy())
        self.done_codes.append(self.codes[:k].copy())
        self.base += k
        self.used[0] = 0

    def result(self, ep: int):
        from rdsl.runtime.train import Trace

        self.flush()
        return Trace(np.concatenate(self.done_states), np.concatenate(self.done_codes),
                     np.concatenate([self.done_ends, self.ends[:ep - self.first]]), self.start)


def _shown(value: float, kind, symbols: list[str], game: CompiledGame) -> str:
    """A value the kernel left in errv, as the interpreter's message shows it (repr, or str for 'name')."""
    if kind == "sym":
        return repr(symbols[int(value)])
    if kind == "name":
        return symbols[int(value)]
    if kind == "belief":
        return repr(game.model.beliefs[int(value)].name)
    if kind == "int" or (kind == "num" and float(value).is_integer()):
        return repr(int(value))
    if kind == "bool":
        return repr(bool(value))
    if kind == "magnitude":
        return magnitude(float(value))
    return repr(float(value))


def _ordered(keys: np.ndarray, rows: np.ndarray) -> list[tuple[int, int]]:
    """The hash table's (state, row) pairs in the order the rows were made (the interpreter's insertion order)."""
    used = keys != -1
    order = np.argsort(rows[used], kind="stable")
    return list(zip(keys[used][order].tolist(), rows[used][order].tolist()))


# ------------------------------------------------------------------ streams and values across the boundary
def _export_uniform(draws: Draws) -> tuple[np.ndarray, np.ndarray]:
    u = draws._uniform
    block = np.zeros(BLOCK)
    filled = len(u.block)
    block[:filled] = u.block
    return block, np.array([u.position, filled], dtype=np.int64)


def _export(draws: Draws, betas: list[tuple[float, float]]) -> tuple:
    ub, us = _export_uniform(draws)
    nb = max(len(betas), 1)
    bb, bs = np.zeros((nb, BLOCK)), np.zeros((nb, 2), dtype=np.int64)
    for j, key in enumerate(betas):
        stream = draws._beta[key]
        bb[j, :len(stream.block)] = stream.block
        bs[j] = (stream.position, len(stream.block))
    params = np.array(betas or [(1.0, 1.0)], dtype=np.float64)
    return ub, us, bb, bs, params


def _import_uniform(draws: Draws, block: np.ndarray, state: np.ndarray) -> None:
    from rdsl.runtime.draws import _Stream

    rng = draws.rng
    if state[1] == 0:
        return
    draws._uniform = _Stream(lambda: rng.random(BLOCK).tolist(), block[:state[1]].tolist(), int(state[0]))
    draws.random = draws._uniform.next


def _import_betas(draws: Draws, betas, blocks: np.ndarray, states: np.ndarray) -> None:
    from rdsl.runtime.draws import _beta_fill, _Stream

    rng = draws.rng
    for j, (a, b) in enumerate(betas):
        if states[j, 1] == 0:
            continue
        draws._beta[(a, b)] = _Stream(_beta_fill(rng, a, b), blocks[j, :states[j, 1]].tolist(), int(states[j, 0]))


def _home(state: int, mask: int) -> int:
    """`support._home` in Python integers (numpy scalars would warn of the product's intended wrap-around)."""
    return (((state * int(support.GOLDEN)) % 2**64) >> 32) & mask


def _table_arrays(layout: Layout, space, states: np.ndarray, q: np.ndarray):
    """A policy table (`QAgent.table`: state ids, values with NaN where an act is masked) as the kernel's
    hash table, value rows and row count, built without a QAgent: rows in the table's order."""
    n, width = len(states), layout.width
    size = 1024
    while size < 4 * n:
        size *= 2
    keys, rows = np.full(size, -1, dtype=np.int64), np.zeros(size, dtype=np.int64)
    support.h_insert_all(keys, rows, np.ascontiguousarray(states, dtype=np.int64))
    qval = np.zeros((max(2 * n, 1024), width))
    if n:
        forms = space.forms_of(states)
        al_start, al_n, al_acts = (layout.tables[k] for k in ("AL_START", "AL_N", "AL_ACTS"))
        k = np.arange(width)
        valid = k[None, :] < al_n[forms][:, None]
        acts = al_acts[np.minimum(al_start[forms][:, None] + k[None, :], len(al_acts) - 1)]
        qval[:n] = np.where(valid, q[np.arange(n)[:, None], acts], 0.0)
    return keys, rows, qval, np.array([n], dtype=np.int64)


def _export_q(agent: QAgent, width: int):
    """QAgent's values as the kernel's hash table (keys, rows), value rows and row count."""
    size = 1024
    while size < 4 * len(agent.q):
        size *= 2
    keys, rows = np.full(size, -1, dtype=np.int64), np.zeros(size, dtype=np.int64)
    qval = np.zeros((max(2 * len(agent.q), 1024), width))
    mask = size - 1
    for row, (state, values) in enumerate(agent.q.items()):
        i = _home(state, mask)
        while keys[i] != -1:
            i = (i + 1) & mask
        keys[i], rows[i] = state, row
        qval[row, :len(values)] = values
    return keys, rows, qval, np.array([len(agent.q)], dtype=np.int64)
