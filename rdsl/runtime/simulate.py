"""Simulated dialogues printed like the paper's Table 2: agent, state, act, utterance, what was heard."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from rdsl.compiler.game import CompiledGame
from rdsl.diagnostics import visible
from rdsl.runtime.agent import QAgent
from rdsl.runtime.env import FALSE_ALARM, DialogueEnv, TurnRecord
from rdsl.runtime.train import streams
from rdsl.semantics.templates import render, template_names


def utterance(env: DialogueEnv, side: str, index: int) -> str:
    """The act's template rendered with the values it names (only those are worked out)."""
    m = env.model
    act = (m.system_acts if side == "system" else m.user_acts)[index]
    if act.template is None:
        return ""
    names = template_names(act.template)
    if not names:
        return act.template
    ctx = env.ctx
    assert ctx is not None  # a dialogue's acts are rendered after env.reset(), which makes its context
    values = {k: v for k, v in m.consts if k in names}
    values.update((k, v) for k, v in ctx.vars.items() if k in names)
    for p in m.predicates:
        if p.name in names:
            vals = [m.fields[i].domain.value(ctx.fields[i]) for i in p.fields]
            values[p.name] = vals[0] if len(vals) == 1 else tuple(vals)
    for name, tracker in ctx.beliefs.items():
        if name in names:
            values[name] = " ".join(map(str, tracker.estimate()))
    for param, arg in zip(act.params, act.args):
        if param:
            values[param] = arg
    try:
        return render(act.template, values)
    except Exception as e:  # a template the checker let through but values cannot fill
        return f"<{act.label}: {e}>"


def dialogue_rows(game: CompiledGame, agent: QAgent | None, seed: int, channels: str = "joint",
                  max_turns: int | None = None) -> Iterator[dict]:
    """One dialogue as rows: robot turns, user turns with recognitions, and the belief after each."""
    env = DialogueEnv(game, channels, max_turns=max_turns, trace=True)
    env_rng, agent_rng = streams(seed)
    state = env.reset(env_rng)
    m = game.model
    done = False
    while not done:
        form = env.form
        if agent is None:
            acts = env.allowed()
            act = int(acts[agent_rng.integers(len(acts))])
        else:
            act = agent.choose(state, form, agent_rng, explore=False)
        text = utterance(env, "system", act)
        state, reward, done = env.step(act)
        rec = env.history[-1]
        yield {"agent": "Robot", "form": m.forms[form].name, "state": rec.state, "act": m.system_acts[act].label,
               "utterance": text, "reward": reward}
        yield _user_row(env, rec)
    yield {"agent": "End", "turns": env.turns, "truncated": env.truncated,
           "reward": float(sum(r.reward for r in env.history))}


def _user_row(env: DialogueEnv, rec: TurnRecord, subgames: tuple[str, ...] = ()) -> dict:
    """A user turn: what was said, what each channel heard (and an ended invocation's `after` evidence), the
    beliefs after it."""
    m = env.model
    heard: list[list[str]] = [[] for _ in rec.said]
    alarms: list[str] = []  # what a channel heard that nobody said
    for r in rec.recognitions:
        text = f"{m.channels[r.channel].name}: {m.user_acts[r.heard].label} ({r.confidence:.2f})"
        (alarms if r.said == FALSE_ALARM else heard[r.position]).append(text)
    afters = [f"after {subgames[g]}: {value}" for g, _, value in rec.afters]
    assert env.ctx is not None  # made by env.reset()
    beliefs = {name: _belief_text(t) for name, t in env.ctx.beliefs.items()}
    return {"agent": "User", "acts": [m.user_acts[u].label for u in rec.said],
            "utterances": [utterance(env, "user", u) for u in rec.said], "heard": heard, "missed": _missed(env, rec),
            "false_alarms": alarms, "afters": afters,
            "perceived": [m.user_acts[u].label for u in rec.perceived], "beliefs": beliefs}


def hierarchy_rows(game: CompiledGame, agents: dict[str, QAgent] | None, seed: int, channels: str = "joint",
                   max_turns: int | None = None) -> Iterator[dict]:
    """One session of a hierarchy as rows (design §4.3), each with its `depth`: a child's dialogue framed by a
    Start row (its robot-side arguments; the simulator's are what the robot cannot know) and a Return row (its
    outcomes, and R over τ). Each agent greedy from `agents` (by label), else random among the allowed acts."""
    from rdsl.runtime.hierarchy import Decision, End, HierarchyEnv, Start, Step

    henv = HierarchyEnv(game, channels, trace=True, max_turns=max_turns)
    env_rng, agent_rng = streams(seed)
    henv.reset(env_rng)
    gen = henv.session()
    ev = next(gen)
    try:
        while True:
            answer = None
            node = henv.nodes[ev.node]
            env = henv.envs[ev.node]
            if isinstance(ev, Decision):
                agent = (agents or {}).get(node.label)
                answer = _act(env, agent, ev.state, ev.form, agent_rng)
                yield {"agent": "Robot", "depth": node.depth, "form": env.model.forms[ev.form].name,
                       "state": ev.state, "act": env.model.system_acts[answer].label,
                       "utterance": utterance(env, "system", answer)}
            elif isinstance(ev, Start) and node.depth:
                yield {"agent": "Start", "depth": node.depth, "game": node.name, "params": _shown(node.game, ev.params)}
            elif isinstance(ev, Step):
                yield from _step_rows(henv, ev)
            elif isinstance(ev, End):
                yield {"agent": "End", "depth": node.depth, "turns": ev.invocation.turns,
                       "truncated": ev.invocation.ended == "limit", "reward": ev.invocation.total}
            ev = gen.send(answer)
    except StopIteration:
        return


def _act(env: DialogueEnv, agent: QAgent | None, state: int, form: int, rng) -> int:
    if agent is None:
        acts = env.allowed()
        return int(acts[rng.integers(len(acts))])
    return agent.choose(state, form, rng, explore=False)


def _shown(game: CompiledGame, params) -> dict:
    """The robot-side parameters of an invocation (the simulator-side ones are hidden from the robot)."""
    robot = {v.name for v in game.model.variables if v.role == "param" and v.owner != "user"}
    return {k: v for k, v in (params or {}).items() if k in robot}


def _step_rows(henv, ev) -> Iterator[dict]:
    node = henv.nodes[ev.node]
    if ev.invocation is not None:
        child = henv.nodes[node.invokes[ev.act]]
        yield {"agent": "Return", "depth": child.depth, "game": child.name, "parent": node.label,
               "outcomes": {f"{child.name}.{k}": v for k, v in ev.invocation.outcomes.items()},
               "turns": ev.invocation.turns, "R": ev.reward, "tau": ev.duration}
    if ev.record is not None:
        row = _user_row(henv.envs[ev.node], ev.record, tuple(n.name for n in henv.nodes if n.parent == ev.node))
        row["depth"] = node.depth
        yield row


def dialogue_log(game: CompiledGame, agent: QAgent | None, seed: int, channels: str = "joint",
                 max_turns: int | None = None, name: str = "000001", policy: str | None = None) -> Iterator[dict]:
    """One simulated dialogue as log records (rdsl.runtime.dialogue_log): its header, then each turn
    with what the user said, what each channel heard with which confidence, and what the robot did."""
    from rdsl.runtime import dialogue_log as L

    env = DialogueEnv(game, channels, max_turns=max_turns, trace=True)
    env_rng, agent_rng = streams(seed)
    state = env.reset(env_rng)
    head = L.header(game, session=name, seed=seed, channels=channels or "joint", live=False, policy=policy)
    head["max_turns"] = env.max_turns
    yield head
    labels = [a.label for a in game.model.user_acts]
    done = False
    while not done:
        if agent is None:
            acts = env.allowed()
            act = int(acts[agent_rng.integers(len(acts))])
        else:
            act = agent.choose(state, env.form, agent_rng, explore=False)
        spoken = utterance(env, "system", act)
        state, _, done = env.step(act)
        rec = env.history[-1]
        yield L.turn_record(env, rec, spoken, [labels[u] for u in rec.said])


def _belief_text(tracker) -> str:
    parts = []
    for post in tracker.posteriors():
        if post is None:
            continue
        best = int(np.argmax(post))
        nodes = tracker.spec.nodes
        estimate = nodes[[n.name for n in nodes].index(tracker.spec.estimate)]
        parts.append(f"{estimate.states[best]} {post[best]:.2f}")
    if not parts:
        return "(no evidence)"
    return ", ".join(parts) + f"; b = {tracker.score():.3f}"


def format_rows(rows: Iterator[dict], form_width: int = 5) -> Iterator[str]:
    """Rows as the paper's Table 2 prints them; utterances come from the game file, so what a terminal
    would act on in them is shown escaped."""
    for line in _format_rows(rows, form_width):
        yield visible(line)


def _missed(env, rec) -> list[list[str]]:
    """Per said act, the channels that carry it and heard nothing of it (a `miss`, docs/language.md §12)."""
    channels = env.game.program.channels
    at = {(r.channel, r.position) for r in rec.recognitions if r.said != FALSE_ALARM}
    return [[ch.name for ci, ch in enumerate(channels) if u in ch.carries and (ci, pos) not in at]
            for pos, u in enumerate(rec.said)]


def _format_rows(rows: Iterator[dict], form_width: int = 5) -> Iterator[str]:
    """Each row's lines, indented four spaces a level of the hierarchy it is at."""
    for r in rows:
        indent = "    " * r.get("depth", 0)
        for line in _row_lines(r, form_width):
            yield indent + line


def _row_lines(r: dict, form_width: int) -> Iterator[str]:
    w = max(5, form_width)
    pad = " " * (w + 10)
    kind = r["agent"]
    if kind == "Robot":
        yield f"Robot  {r['form']:>{w}} #{r['state']:<7} {r['act']:28} {r['utterance']}"
    elif kind == "User":
        yield from _user_lines(r, pad)
    elif kind == "Start":
        given = ", ".join(f"{k} = {v}" for k, v in r["params"].items())
        yield f"── {r['game']}{f' ({given})' if given else ''} ──"
    elif kind == "Return":
        got = ", ".join(f"{k} = {v}" for k, v in {**r["outcomes"], f"{r['game']}.turns": r["turns"]}.items())
        yield f"── back in {r['parent']}: {got}; R = {r['R']:.1f} over τ = {r['tau']} ──"
    else:
        cut = " (cut at the turn limit)" if r["truncated"] else (" (goal)" if "depth" in r else "")
        yield f"-- {r['turns']} robot turns, reward {r['reward']:.1f}{cut}"


def _user_lines(r: dict, pad: str) -> Iterator[str]:
    if not r["acts"]:
        yield f"User   {pad}(nothing)"
    missed = r.get("missed") or [[] for _ in r["acts"]]
    for act, text, heard, lost in zip(r["acts"], r["utterances"], r["heard"], missed):
        yield f"User   {pad}{act:28} {text}"
        if heard or lost:
            by = [f"missed by {', '.join(lost)}"] if lost else []
            yield f"{'':8}{pad}heard: {'; '.join(heard + by)}"
    if r.get("false_alarms"):
        yield f"{'':8}{pad}heard, not said: {'; '.join(r['false_alarms'])}"
    if r.get("afters"):
        yield f"{'':8}{pad}known: {'; '.join(r['afters'])}"
    for name, text in r["beliefs"].items():
        if (any(r["heard"]) or r.get("false_alarms") or r.get("afters")) and text != "(no evidence)":
            yield f"{'':8}{pad}belief {name}: {text}"
