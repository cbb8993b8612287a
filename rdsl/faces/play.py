"""`rdsl play FILE`: the person at the terminal is the user, the robot follows a policy.

Each robot turn prints the rendered utterance and the act; the person answers with
the user acts of their turn, by number from the menu or in words, several at once:

    you> move right arm up, move left arm up, your turn
    you> 4 6 1
    you> yes

A line ending with a comma goes on to the next line (one act per line, say), and an
empty line ends such a turn; an empty line on its own says nothing (the game's silence).
Words match act labels and the acts' utterances, ignoring case, spaces and punctuation,
and any unique prefix will do. `?` lists the acts. Ctrl-D ends the game, Ctrl-C too.

Without `--noise` the robot perceives the acts exactly (every channel that carries an
act hears it right, with confidence 1); with it they pass through the game's channels
as in simulation. Nothing here knows a game: acts, forms and beliefs all come from the
compiled tables.
"""

from __future__ import annotations

import contextlib
import difflib
import json
import re
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

import numpy as np

from rdsl.errors import RdslUserError

EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130



SHOWN = 60  # the most of an input line a message repeats
MAX_MATCHED = 200  # the most of it compared with the acts' phrases


def _cut(text: str) -> str:
    """What a message repeats of a line typed: printable, and at most SHOWN characters."""
    text = "".join(c if c.isprintable() else " " for c in text)
    return text if len(text) <= SHOWN else text[:SHOWN] + "…"

class InputError(RdslUserError):
    """A line that names no act (or names one ambiguously): its one-line help is the message."""


def _compact(text: str) -> str:
    return re.sub(r"[^0-9a-z]+", "", text.lower())


def _words(text: str) -> str:
    """An utterance as words to type: bracketed stage directions and punctuation dropped."""
    text = re.sub(r"\[[^\]]*\]", " ", text)
    return " ".join(re.sub(r"[^\w']+", " ", text).split()).lower()


@dataclass
class Matcher:
    """Turns a typed line into user act indices: menu numbers, labels, utterances, unique prefixes."""

    labels: list[str]
    keys: dict[str, set[int]]  # compact key -> acts
    strong: dict[str, set[int]]  # compact label -> act: an exact label beats an utterance
    phrases: dict[str, str]  # what to suggest, lower case -> as shown
    names: list[str]

    @classmethod
    def build(cls, labels: list[str], names: list[str], args: list[tuple], utterances: list[str]) -> Matcher:
        keys: dict[str, set[int]] = {}
        strong: dict[str, set[int]] = {}
        phrases: dict[str, str] = {}

        def add(key: str, i: int, table: dict) -> None:
            if key:
                table.setdefault(key, set()).add(i)

        for i, (label, name, a, text) in enumerate(zip(labels, names, args, utterances)):
            add(_compact(label), i, strong)
            add(_compact(label), i, keys)
            spoken = " ".join([name.lower(), *map(str, a)])
            phrases[spoken.lower()] = spoken
            if a:
                add(_compact(" ".join(map(str, a))), i, keys)
            words = _words(text)
            add(_compact(words), i, keys)
            add(_compact(text), i, keys)
            if words:
                phrases[words] = words
        for name in names:
            phrases.setdefault(name.lower(), name.lower())
        return cls(list(labels), keys, strong, phrases, list(dict.fromkeys(n.lower() for n in names)))

    def act(self, part: str) -> int:
        """One act typed in words."""
        key = _compact(part)
        if not key:
            raise InputError(f"unknown act {_cut(part)!r}; type ? for the list")
        for table in (self.strong, self.keys):
            hit = table.get(key)
            if hit and len(hit) == 1:
                return next(iter(hit))
            if hit:
                raise InputError(f"{_cut(part)!r} is ambiguous: {self._some(hit)}; type more of it, or ? for the list")
        hit = {i for k, acts in self.keys.items() if k.startswith(key) for i in acts}
        if len(hit) == 1:
            return next(iter(hit))
        if hit:
            raise InputError(f"{_cut(part)!r} is ambiguous: {self._some(hit)}; type more of it, or ? for the list")
        return self._unknown(part)

    def _some(self, acts: set[int]) -> str:
        shown = [self.labels[i] for i in sorted(acts)]
        return ", ".join(shown[:6]) + (", …" if len(shown) > 6 else "")

    def _unknown(self, part: str) -> int:
        text = " ".join(part.lower().split())[:MAX_MATCHED]  # difflib is quadratic: a pasted page would stall it
        close = [self.phrases[c] for c in difflib.get_close_matches(text, list(self.phrases), n=1, cutoff=0.6)]
        if not close and " " in text:  # a misspelt first word
            close = difflib.get_close_matches(text.split()[0], self.names, n=1, cutoff=0.6)
        hint = f"; did you mean '{close[0]}'?" if close else ";"
        raise InputError(f"unknown act {_cut(part.strip())!r}{hint} type ? for the list")

    def line(self, text: str) -> list[int]:
        """A line's acts in order: comma-separated parts, each words or menu numbers (`3 3 5`)."""
        out: list[int] = []
        for part in re.split(r"[,;]", text):
            part = part.strip()
            if not part:
                continue
            tokens = part.split()
            if all(t.isdigit() for t in tokens):
                for t in tokens:
                    n = int(t)
                    if not 1 <= n <= len(self.labels):
                        raise InputError(f"no act number {n}: the acts are 1 to {len(self.labels)}; "
                                         "type ? for the list")
                    out.append(n - 1)
            else:
                out.append(self.act(part))
        return out


class Quit(Exception):
    """End of input (Ctrl-D)."""


class Player:
    def __init__(self, game, agent, args, out: TextIO = sys.stdout, read: Callable[[str], str] = input):
        from rdsl.runtime.env import DialogueEnv
        from rdsl.runtime.train import streams

        self.game, self.agent, self.args = game, agent, args
        self.m = game.model
        self.env = DialogueEnv(game, args.channels, trace=True, noise=args.noise)
        self.env_rng, self.agent_rng = streams(args.seed)
        self.out = out
        self.json = args.json
        self.ui = sys.stderr if self.json else out  # prompts and menus; stdout stays JSON lines
        self.read = read
        self.total = 0.0

    # ------------------------------------------------------------ output
    def say(self, text: str = "") -> None:
        """A line to the person playing: titles and utterances come from the game file, so what a
        terminal would act on is shown escaped."""
        from rdsl.diagnostics import visible

        print(visible(text), file=self.ui, flush=True)

    def emit(self, obj: dict) -> None:
        print(json.dumps(obj), file=self.out, flush=True)

    def utterance(self, side: str, index: int) -> str:
        from rdsl.runtime.simulate import utterance

        return utterance(self.env, side, index)

    def matcher(self) -> Matcher:
        acts = self.m.user_acts
        return Matcher.build([a.label for a in acts], [a.name for a in acts], [a.args for a in acts],
                             [self.utterance("user", i) for i in range(len(acts))])

    def menu(self) -> None:
        acts = self.m.user_acts
        if not acts:
            self.say("this game has no user acts: press Enter to let each turn pass; Ctrl-D ends")
            return
        width = max(len(a.label) for a in acts)
        self.say("your acts (type numbers or words, several separated by commas; ? for this list):")
        for i, a in enumerate(acts):
            self.say(f"  {i + 1:>2}  {a.label:<{width}}  {self.utterance('user', i)}")
        silence = self.m.user.silence
        tail = f" (perceived as {acts[silence].label})" if silence is not None else ""
        self.say(f"  an empty line says nothing{tail}; a line ending with ',' goes on to the next; Ctrl-D ends")

    # ------------------------------------------------------------ the person's turn
    def ask(self) -> list[int]:
        acts: list[int] = []
        going_on = False
        while True:
            try:
                line = self.read("  ...> " if going_on else "you> ")
            except EOFError:
                raise Quit from None
            text = line.strip()
            if text == "?":
                self.menu()
                continue
            if not text:
                return acts
            try:
                got = self.matcher().line(text)
            except InputError as e:
                self.say(str(e))
                continue
            acts.extend(got)
            going_on = text.endswith(",")
            if not going_on:
                return acts

    # ------------------------------------------------------------ the robot's turn
    def choose(self) -> int:
        env = self.env
        if self.agent is None:
            acts = env.allowed()
            return int(acts[self.agent_rng.integers(len(acts))])
        return self.agent.choose(env.state, env.form, self.agent_rng, explore=False)

    # ------------------------------------------------------------ the trace
    def trace(self) -> dict:
        env, m, space = self.env, self.m, self.game.space
        ctx = env.ctx
        assert ctx is not None  # the trace is of a turn, after play() reset the environment
        fields = ctx.fields
        from rdsl.runtime.env import _short

        form = env.form
        bound = {m.fields[f].label: _short(m.fields[f].domain.value(fields[f])) for f in m.forms[form].bound}
        holding = [i for i in space.order if env.run.holds(i, fields)]
        beliefs = {}
        for name, tracker in ctx.beliefs.items():
            spec = tracker.spec
            states = next(n.states for n in spec.nodes if n.name == spec.estimate)
            slots = [(k + 1, states[int(np.argmax(p))], float(np.max(p))) for k, p in enumerate(tracker.posteriors())
                     if p is not None]
            beliefs[name] = {"slots": slots, "score": float(tracker.score())}
        allowed = [int(a) for a in env.allowed()]
        values = None
        if self.agent is not None and len(allowed) > 1:
            v = self.agent.q.get(env.state)
            values = [float(x) for x in v] if v is not None else None
        pick = None
        if self.agent is not None:
            pick = self.agent.choose(env.state, form, self.agent_rng, explore=False) if not env.done else None
        return {"state": int(env.state), "form": m.forms[form].name, "bound": bound,
                "holding": [m.forms[i].name for i in holding],
                "coverage": {m.forms[i].name: int(space.coverage[i]) for i in holding},
                "beliefs": beliefs, "allowed": [m.system_acts[a].label for a in allowed], "values": values,
                "greedy": m.system_acts[pick].label if pick is not None else None}

    def print_trace(self, t: dict) -> None:
        cov = t["coverage"]
        bound = ", ".join(f"{k}={v}" for k, v in t["bound"].items())
        self.say(f"  · state #{t['state']}  form {t['form']}" + (f"  ({bound})" if bound else ""))
        for name, b in t["beliefs"].items():
            if b["slots"]:
                slots = "  ".join(f"{k}:{v} {p:.2f}" for k, v, p in b["slots"])
                self.say(f"  · belief {name}: {slots}  score {b['score']:.3f}")
            else:
                self.say(f"  · belief {name}: no evidence (score 0)")
        if self.env.done:
            self.say("  · acts: none (the dialogue is over)")
        elif len(t["allowed"]) == 1:
            self.say(f"  · acts: {t['allowed'][0]} (the only one allowed)")
        elif self.agent is None:
            self.say(f"  · acts: {', '.join(t['allowed'])} (no policy: the robot picks at random)")
        elif t["values"] is None:
            self.say(f"  · acts: {', '.join(t['allowed'])} (no values learned for this state; greedy takes the first)")
        else:
            parts = [f"{a} {q:.2f}" + (" *" if a == t["greedy"] else "") for a, q in zip(t["allowed"], t["values"])]
            self.say(f"  · Q: {'  '.join(parts)}")
        self.say(f"  · why {t['form']}: the most specific form that holds (coverage {_num(cov[t['form']])})")
        shadowed = [f"{n} (coverage {_num(cov[n])})" for n in t["holding"][1:]]
        held = (', '.join(shadowed) + ' (they hold too, but are less specific)' if shadowed
                else 'none (no other form holds)')
        self.say(f"  · shadowed: {held}")

    # ------------------------------------------------------------ the game
    def play(self) -> int:
        env, m = self.env, self.m
        env.reset(self.env_rng)
        policy = (f"the policy {self.args.policy}" if self.agent is not None
                  else f"a random robot (seed {self.args.seed})")
        self.say(f"{m.title}: you are the user, against {policy}; "
                 f"{'noisy channels' if self.args.noise else 'exact perception'}.")
        self.menu()
        if self.args.trace:
            self.show_trace()
        try:
            while not env.done:
                self.turn()
        except Quit:
            self.say()
            self.say(f"goodbye: ended after {env.turns} turns, reward so far {self.total:.1f}")
            if self.json:
                self.emit(self.end("eof"))
            return EXIT_OK
        except KeyboardInterrupt:
            self.say()
            self.say(f"interrupted: goodbye after {env.turns} turns, reward so far {self.total:.1f}")
            if self.json:
                self.emit(self.end("interrupted"))
            return EXIT_INTERRUPTED
        if env.truncated:
            self.say(f"cut at the turn limit: {env.turns} turns, reward {self.total:.1f}")
        else:
            goal = m.forms[m.goal].name if m.goal is not None else m.forms[env.form].name
            self.say(f"goal reached ({goal}): {env.turns} turns, reward {self.total:.1f}")
        if self.json:
            self.emit(self.end("truncated" if env.truncated else "goal"))
        return EXIT_OK

    def end(self, how: str) -> dict:
        return {"end": how, "turns": self.env.turns, "reward": self.total}

    def show_trace(self) -> None:
        t = self.trace()
        if self.json:
            self.emit({"trace": t})
        self.print_trace(t)

    def turn(self) -> None:
        env, m = self.env, self.m
        form, state = env.form, env.state
        act = self.choose()
        text = self.utterance("system", act)
        label = m.system_acts[act].label
        self.say(f"robot: {text}  [{label}]" if text else f"robot: [{label}]")
        if self.json:
            self.emit({"turn": env.turns + 1, "robot": label, "utterance": text, "form": m.forms[form].name,
                       "state": int(state)})
        said = self.ask()
        _, reward, _ = env.step(act, user_acts=said)
        self.total += reward
        rec = env.history[-1]
        if self.args.noise or self.args.trace:
            heard = [[f"{m.channels[r.channel].name}{f' {m.user_acts[r.heard].label}' if r.heard != r.said else ''}"
                      f" {r.confidence:.2f}" for r in group]  # a recognition's act only where it is not what was said
                     for group in _by_perceived(env, rec)]
            parts = [m.user_acts[u].label + (f" ({', '.join(h)})" if h else "") for u, h in zip(rec.perceived, heard)]
            self.say(f"  robot perceived: {', '.join(parts) if parts else 'nothing'}")
        if self.json:
            self.emit({"turn": env.turns, "said": [m.user_acts[u].label for u in rec.said],
                       "perceived": [m.user_acts[u].label for u in rec.perceived],
                       "recognitions": [{"channel": m.channels[r.channel].name,
                                         "said": m.user_acts[r.said].label if r.said >= 0 else None,
                                         "heard": m.user_acts[r.heard].label, "confidence": r.confidence}
                                        for r in rec.recognitions],
                       "reward": reward, "done": env.done})
        if self.args.trace:
            self.show_trace()


class SessionPlayer(Player):
    """`rdsl play` on a game with sub-games (docs/design/hierarchy.md, section 4.5): the person is the session's
    user in every game. The session runs on `HierarchyEnv`; each game's robot turns follow its agent (greedy from
    the hierarchy's policy, else at random), and each user turn asks the person, with that game's acts. A
    sub-game's start and end are announced, and its turns indented four spaces a level, as in simulate."""

    def __init__(self, game, agents: dict[int, object], args, out: TextIO = sys.stdout,
                 read: Callable[[str], str] = input):
        from rdsl.runtime.hierarchy import HierarchyEnv
        from rdsl.runtime.train import streams

        self.root_game, self.agents, self.args = game, agents, args
        self.session = HierarchyEnv(game, args.channels, trace=True, noise=args.noise)
        self.env_rng, self.agent_rng = streams(args.seed)
        self.out, self.json, self.total = out, args.json, 0.0
        self.read = lambda prompt: read(self.indent + prompt)  # the prompt at the game's depth
        self.ui = sys.stderr if self.json else out
        self.session.user = self._person  # each game's user turn is the person's
        self.indent = ""
        self.focus(0)

    def focus(self, node: int) -> None:
        """Make `node`'s game the one the menus, the matcher and the trace are of."""
        self.node = node
        self.env = self.session.envs[node]
        self.game = self.env.game
        self.m = self.game.model
        self.agent = self.agents.get(node)
        self.indent = "    " * self.session.nodes[node].depth

    def say(self, text: str = "") -> None:
        super().say(self.indent + text if text else text)

    def _person(self, node: int, env, act: int) -> list[int]:
        """The user's acts of `node`'s turn: asked of the person, with that game's acts."""
        self.focus(node)
        return self.ask()

    def play(self) -> int:
        self.session.reset(self.env_rng)
        policy = (f"the policy {self.args.policy}" if self.agents else f"random robots (seed {self.args.seed})")
        names = ", ".join(n.label for n in self.session.nodes[1:])
        self.say(f"{self.root_game.model.title}: a session with sub-games ({names}); you are the user in each, "
                 f"against {policy}; {'noisy channels' if self.args.noise else 'exact perception'}.")
        events = self.session.session()
        try:
            event, answer = next(events), None
            while True:
                answer = self.event(event)
                event = events.send(answer)
        except StopIteration:
            pass
        except Quit:
            self.focus(0)
            self.say()
            self.say(f"goodbye: ended after {self.env.turns} turns of {self.m.name}, reward so far {self.total:.1f}")
            if self.json:
                self.emit(self.end("eof"))
            return EXIT_OK
        except KeyboardInterrupt:
            self.focus(0)
            self.say()
            self.say(f"interrupted: goodbye, reward so far {self.total:.1f}")
            if self.json:
                self.emit(self.end("interrupted"))
            return EXIT_INTERRUPTED
        self.focus(0)
        how = "truncated" if self.env.truncated else "goal"
        self.say(("cut at the turn limit" if self.env.truncated else "goal reached") +
                 f": {self.env.turns} turns of the session, reward {self.total:.1f}")
        if self.json:
            self.emit(self.end(how))
        return EXIT_OK

    def event(self, event) -> int | None:
        from rdsl.runtime.hierarchy import Decision, End, Start, Step

        if isinstance(event, Decision):
            self.focus(event.node)
            return self.robot(event.node)
        if isinstance(event, Start):
            self.focus(event.node)
            if event.node:
                shown = {k: v for k, v in (event.params or {}).items() if self._robot_side(k)}
                args = ", ".join(f"{k} = {v}" for k, v in shown.items())
                self.say(f"── {self.session.nodes[event.node].label}{f' ({args})' if args else ''} ──")
            self.menu()
        elif isinstance(event, Step):
            self.focus(event.node)
            self.total += event.own
            self.after_turn(event)
        elif isinstance(event, End) and event.node:
            self.focus(event.node)
            inv = event.invocation
            self.say(f"-- {inv.turns} turn{'s' if inv.turns != 1 else ''}, reward {inv.total:.1f} ({inv.ended})")
            node = self.session.nodes[event.node]
            self.focus(node.parent)
            told = ", ".join(f"{node.name}.{k} = {v}" for k, v in inv.outcomes.items())
            self.say(f"── back in {self.session.nodes[node.parent].label}" + (f": {told}" if told else "") + " ──")
            if self.json:
                self.emit({"game": node.label, "end": inv.ended, "turns": inv.turns, "reward": inv.total,
                           "outcomes": {k: v if isinstance(v, (int, float, str)) else str(v)
                                        for k, v in inv.outcomes.items()}})
        return None

    def _robot_side(self, name: str) -> bool:
        """Whether a sub-game's parameter is the robot's (a simulator-side one is what the robot cannot know)."""
        return any(v.name == name and v.role == "param" and v.owner == "game" for v in self.m.variables)

    def robot(self, node: int) -> int:
        env, m = self.env, self.m
        act = self.choose()
        text = self.utterance("system", act)
        label = m.system_acts[act].label
        self.say(f"robot: {text}  [{label}]" if text else f"robot: [{label}]")
        if self.json:
            self.emit({"game": self.session.nodes[node].label, "turn": env.turns + 1, "robot": label,
                       "utterance": text, "form": m.forms[env.form].name, "state": int(env.state)})
        return act

    def after_turn(self, event) -> None:
        env, m, rec = self.env, self.m, event.record
        if rec is None:
            return
        if self.args.noise or self.args.trace:
            heard = [[f"{m.channels[r.channel].name}{f' {m.user_acts[r.heard].label}' if r.heard != r.said else ''}"
                      f" {r.confidence:.2f}" for r in group] for group in _by_perceived(env, rec)]
            parts = [m.user_acts[u].label + (f" ({', '.join(h)})" if h else "") for u, h in zip(rec.perceived, heard)]
            self.say(f"  robot perceived: {', '.join(parts) if parts else 'nothing'}")
        if self.json:
            self.emit({"game": self.session.nodes[event.node].label, "turn": env.turns,
                       "said": [m.user_acts[u].label for u in rec.said],
                       "perceived": [m.user_acts[u].label for u in rec.perceived], "reward": event.own,
                       "done": event.done})
        if self.args.trace and not event.done:
            self.show_trace()

    def end(self, how: str) -> dict:
        return {"end": how, "turns": self.session.root.turns, "reward": self.total}


def _by_perceived(env, rec) -> list[list]:
    """The recognitions behind each perceived act: a said act's (none for one no channel carries; a said act
    every channel missed is not perceived), then each false alarm's; none for the silence act."""
    at: dict[int, list] = {}
    for r in rec.recognitions:
        at.setdefault(r.position, []).append(r)
    groups = [at.get(p, []) for p, u in enumerate(rec.said) if p in at or not env.run.carriers[u]]
    groups += [at[p] for p in sorted(at) if p >= len(rec.said)]
    return groups + [[] for _ in range(len(rec.perceived) - len(groups))]


def _num(c: int) -> str:
    if c < 10_000:
        return str(c)
    mant, exp = f"{c:.1e}".split("e")
    return f"{mant}e{int(exp)}"


def _compile(path: str, import_path: tuple[str, ...] = ()):
    """The compiled game, or None after printing its diagnostics (as the other commands do)."""
    from rdsl.compiler.compile import compile_file
    from rdsl.diagnostics import RdslError, render

    try:
        return compile_file(path, import_path=tuple(import_path))[0]
    except RdslError as e:
        for d in e.diagnostics:
            print(render(d, getattr(e, "sources", None)), file=sys.stderr)
        return None


class _NoPolicy(Exception):
    pass


def load_policy_or_say(path: str | None, game):
    """The QAgent of `--policy P` (None without one); a policy that cannot be loaded is said on stderr
    and raises _NoPolicy, which the commands turn into their exit code."""
    from rdsl.runtime.train import PolicyError, load_policy

    if not path:
        return None
    try:
        return load_policy(Path(path), game)[0]
    except PolicyError as e:
        print(f"rdsl: {e}", file=sys.stderr)
        raise _NoPolicy from None


def _agents_of(game, path: str | None) -> dict[int, object]:
    """A hierarchy's agents by node index, greedy with the values of its policy (version 2); none without one.
    A policy that cannot be loaded is said on stderr and raises _NoPolicy."""
    if not path:
        return {}
    from rdsl.runtime.agent import QAgent, Settings
    from rdsl.runtime.evaluation import policy_tables
    from rdsl.runtime.hierarchy import tree
    from rdsl.runtime.train import PolicyError

    try:
        tables, _ = policy_tables(Path(path), game)
    except PolicyError as e:
        print(f"rdsl: {e}", file=sys.stderr)
        raise _NoPolicy from None
    agents: dict[int, object] = {}
    for i, node in enumerate(tree(game)):
        if node.label in tables:
            agent = QAgent(node.game, Settings.from_game(node.game))
            agent.load_table(node.game, *tables[node.label])
            agents[i] = agent
    return agents


def _read_to_stderr(prompt: str) -> str:
    """input() for --json: the prompt goes with the menus, to stderr."""
    sys.stderr.write(prompt)
    sys.stderr.flush()
    line = sys.stdin.readline()
    if not line:
        raise EOFError
    return line.rstrip("\n")


def run(args) -> int:
    from rdsl.runtime.agent import Settings
    from rdsl.runtime.env import parse_channels

    game = _compile(args.file, args.import_path)
    if game is None:
        return EXIT_ERROR
    try:
        parse_channels(game, args.channels)
    except ValueError as e:
        print(f"rdsl: --channels: {e}", file=sys.stderr)
        return EXIT_USAGE
    try:
        agent = load_policy_or_say(args.policy, game) if not game.children else None
        agents = _agents_of(game, args.policy) if game.children else {}
    except _NoPolicy:
        return EXIT_ERROR
    if args.seed is None:
        seed = Settings.game_seed(game)
        args.seed = seed if seed is not None else 0
    if sys.stdin.isatty():
        with contextlib.suppress(ImportError):
            import readline  # noqa: F401  (line editing and history for input())
    read: Callable[[str], str] = _read_to_stderr if args.json else input
    try:
        if game.children:
            return SessionPlayer(game, agents, args, read=read).play()
        return Player(game, agent, args, read=read).play()
    except KeyboardInterrupt:  # before the game started
        print("\ninterrupted: goodbye", file=sys.stderr)
        return EXIT_INTERRUPTED
