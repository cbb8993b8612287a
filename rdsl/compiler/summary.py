"""What `rdsl compile` reports about a compiled game: one dict, and its text form."""

from __future__ import annotations

from rdsl.compiler.compile import DEFAULT_STATE_BUDGET
from rdsl.compiler.game import CompiledGame
from rdsl.compiler.hierarchy import agents, contexts, flat_counts
from rdsl.diagnostics import visible
from rdsl.semantics import domains as D


def _domain_text(dom: D.Domain) -> str:
    if isinstance(dom, D.EnumDomain):
        return "{" + ", ".join(dom.values) + "}"
    if isinstance(dom, D.RangeDomain):
        return dom.describe()
    if dom.min_length == dom.max_length:
        lengths = f"{dom.max_length}"
    else:
        lengths = f"{dom.min_length}..{dom.max_length}" if dom.min_length else f"..{dom.max_length}"
    return f"{dom.element.name}[{lengths}]"


def summary(game: CompiledGame, program=None, budget: int = DEFAULT_STATE_BUDGET) -> dict:
    """The report; with the game's syntax `program` (rdsl.syntax.parser.Program), also its numbers by
    name, as --set and rdsl fit call them. For a root of a hierarchy, also its agents, the flat equivalent's
    counts against `budget` and what each act invokes (docs/design/hierarchy.md, section 4.1)."""
    m, space = game.model, game.space
    shadowed = set(space.shadowed) - {m.goal}
    predicates = [
        {"name": p.name, "fields": [
            {"name": m.fields[i].name, "domain": _domain_text(m.fields[i].domain), "size": m.fields[i].domain.size}
            for i in p.fields]}
        for p in m.predicates
    ]
    forms = [
        {"name": f.name, "coverage": space.coverage[i], "states": space.sizes[i], "first_state": space.offsets[i],
         "bound": [m.fields[b].label for b in f.bound], "allowed": [m.system_acts[a].label for a in m.allowed[i]],
         "shadowed": i in shadowed, "goal": i == m.goal}
        for i, f in enumerate(m.forms)
    ]
    networks = [
        {"belief": b.name, "slots": b.slots, "estimate": b.estimate,
         "nodes": [{"name": n.name, "states": list(n.states), "parents": list(n.parents)} for n in b.nodes],
         "observes": [{"node": o.node, "channel": m.channels[o.channel].name, "acts": len(o.acts)} for o in b.observes]}
        for b in m.beliefs
    ]
    info = {
        "game": m.name,
        "title": m.title,
        "source_hash": game.source_hash,
        "structure_hash": game.structure_hash,
        "predicates": predicates,
        "forms": forms,
        "goal": m.forms[m.goal].name if m.goal is not None else None,
        "system_acts": list(game.system_acts),
        "user_acts": list(game.user_acts),
        "channels": [_channel(c) for c in m.channels],
        "networks": networks,
        "relational_states": space.n_states,
        "propositional_states": space.propositional,
        "counts": {"predicates": len(m.predicates), "forms": len(m.forms), "system_acts": len(m.system_acts),
                   "user_acts": len(m.user_acts), "shadowed_forms": len(shadowed)},
        "warnings": [f"{w['file']}:{w['line']}:{w['column']}: {w['message']}"
                     for _, g in agents(game) for w in g.warnings],  # a hierarchy's: every game's, in pre-order
        "work": _work(game),
        "references": _references(game),
    }
    if game.children:
        info.update(hierarchy(game, program.path if program is not None else "", budget))
    if program is not None:
        from rdsl.compiler.parameters import parameters

        info["parameters"] = [{"name": p.name, "kind": p.kind, "value": p.text, "where": str(p.span),
                               "simulator": p.simulator, "settable": p.literal}
                              for p in parameters(program.items, program.sources.texts)]
    return info


def summary_text(info: dict) -> str:
    c = info["counts"]
    lines = [
        f"game {info['game']}: {visible(info['title'])}",
        f"  predicates          {c['predicates']}",
        f"  logical forms       {c['forms']} ({'goal ' + info['goal'] if info['goal'] else 'no goal'}; "
        f"{c['shadowed_forms']} never current)",
        f"  system acts         {c['system_acts']}",
        f"  user acts           {c['user_acts']}",
        f"  channels            {', '.join(_channel_text(ch) for ch in info['channels']) or 'none'}",
        f"  belief networks     {', '.join(n['belief'] + ' ×' + str(n['slots']) for n in info['networks']) or 'none'}",
        f"  relational states   {info['relational_states']:,}",
        f"  propositional states {info['propositional_states']:,}",
    ]
    if info["relational_states"] and info["propositional_states"]:
        share = 100.0 * info["relational_states"] / info["propositional_states"]
        lines.append(f"  relational/propositional {share:.4f}%")
    if "work" in info:
        w = info["work"]
        lines.append(f"  work                at most {w['turn']:,} statements a turn; {w['dialogue']:,} a dialogue of "
                     f"{w['max_turns']:,} turns (limits {w['limits']['turn']:,} and {w['limits']['dialogue']:,})")
    for ref in info.get("references", ()):
        figures = "; ".join(f"{f['pair']} = {f['figure']:+g}" for f in ref["figures"])
        lines.append(f"  {'reference ' + ref['name']:<19} {visible(ref['source'])}: {figures}")
    if "parameters" in info:
        sim = sum(1 for p in info["parameters"] if p["simulator"])
        lines.append(f"  numbers by name     {len(info['parameters'])} ({sim} of the simulator; --json lists them)")
    if "agents" in info:
        lines += hierarchy_text(info)
    lines.append(f"  warnings            {len(info['warnings'])}")
    for w in info.get("written", []):
        lines.append(f"  wrote {w}")
    return "\n".join(lines)


def _references(game: CompiledGame) -> list[dict]:
    """The published results the game declares (`reference` blocks), each figure with its pair as written."""
    from rdsl.semantics.references import pair_text

    return [{"name": r.name, "source": r.source,
             "figures": [{"pair": pair_text(f), "figure": f.figure, "note": f.note} for f in r.figures]}
            for r in game.references]


def _work(game) -> dict:
    """What one turn and one dialogue may compute (rdsl.semantics.work), beside the limits."""
    from rdsl.semantics.work import DIALOGUE_LIMIT, TURN_LIMIT

    w, max_turns = game.work, game.program.max_turns
    return {**w.to_json(), "max_turns": max_turns, "dialogue": w.dialogue(max_turns),
            "max_turns_within_limit": w.max_turns_within(), "limits": {"turn": TURN_LIMIT, "dialogue": DIALOGUE_LIMIT}}


def _channel(c) -> dict:
    """A channel in the summary: its rates (None for one that depends on the state, listed in
    `state_dependent`), how many acts it carries, and its confusion rows and false alarm acts."""
    rates = {"error": (c.error, c.error_expr), "miss": (c.miss, c.miss_expr),
             "false_alarm": (c.false_alarm, c.false_alarm_expr)}
    out: dict = {"name": c.name, **{k: None if e is not None else v for k, (v, e) in rates.items()},
                 "carries": len(c.carries)}
    out["state_dependent"] = [k for k, (_, e) in rates.items() if e is not None] + \
        (["confidence"] if c.confidences else [])
    out["confusion_rows"] = len(c.confusions)
    out["false_alarm_acts"] = len(c.false_alarms)
    return out


def _channel_text(ch: dict) -> str:
    """`speech`, or `speech (misses, false alarms, 2 confusion rows; error, miss depend on the state)`."""
    parts = [word for key, word in (("miss", "misses"), ("false_alarm", "false alarms"))
             if ch[key] is None or ch[key] > 0]
    if ch["confusion_rows"]:
        parts.append(f"{ch['confusion_rows']} confusion row{'s' if ch['confusion_rows'] != 1 else ''}")
    text = ", ".join(parts)
    if ch["state_dependent"]:
        verb = "depends" if len(ch["state_dependent"]) == 1 else "depend"
        text += ("; " if text else "") + f"{', '.join(ch['state_dependent']).replace('_', ' ')} {verb} on the state"
    return f"{ch['name']} ({text})" if text else ch["name"]


# ------------------------------------------------------------------ hierarchies


def hierarchy(game: CompiledGame, path: str, budget: int) -> dict:
    """The agents of a hierarchy (pre-order), the sum of their states, the flat equivalent's and what each
    invoking act invokes."""
    rows = []
    for name, g in agents(game):
        file = path if not name else _spec(game, name).path
        rows.append({"name": name or g.name, "path": name, "file": file, "forms": len(g.model.forms),
                     "relational_states": g.relational_states, "propositional_states": g.propositional_states,
                     "source_hash": g.source_hash})
    flat, flat_p = flat_counts(game)
    return {"agents": rows,
            "hierarchy": {"sum": sum(r["relational_states"] for r in rows), "flat_relational": flat,
                          "flat_propositional": flat_p, "budget": budget, "flat_fits": flat <= budget,
                          "why": None if flat <= budget else _over_budget(game, budget)},
            "invocations": _invocations(game)}


def _spec(game: CompiledGame, path: str):
    """The SubgameSpec of the node at `path` ("arm", "arm.x"), in its parent's model."""
    parent, spec = game, None
    for part in path.split("."):
        i = next(k for k, s in enumerate(parent.model.subgames) if s.name == part)
        spec, parent = parent.model.subgames[i], parent.children[i]
    return spec


def _over_budget(game: CompiledGame, budget: int) -> str:
    """Which child's states repeat the most (at the root's level) and under how many contexts."""
    from rdsl.compiler.hierarchy import flat_relational

    counts = contexts(game)
    if not counts:  # the root's own states are over it (a budget smaller than the one it was compiled with)
        return f"over the budget of {budget:,}: the root alone has {game.relational_states:,} states"
    c, n = max(counts.items(), key=lambda kv: kv[1] * flat_relational(game.children[kv[0]]))
    name, states = game.model.subgames[c].name, flat_relational(game.children[c])
    return (f"over the budget of {budget:,}: the {states:,} states of '{name}' repeat for each of {n:,} "
            "(state, act) contexts that invoke it")


def _invocations(game: CompiledGame) -> list[dict]:
    """Per invoking act of the root: the sub-game, the parameters given (in written order) and the limit."""
    out = []
    for a, v in enumerate(game.program.invocations):
        if v is not None:
            out.append({"act": game.system_acts[a], "subgame": game.model.subgames[v.subgame].name,
                        "parameters": [name for name, _ in v.args], "within": v.limit})
    return out


def hierarchy_text(info: dict) -> list[str]:
    rows, h = info["agents"], info["hierarchy"]
    width = max(len(r["name"]) for r in rows) + 2
    fwidth = max(len(visible(r["file"])) for r in rows) + 2
    lines = [f"  hierarchy           {len(rows)} agents",
             f"    {'agent':<{width}}{'file':<{fwidth}}{'forms':>6}{'relational':>16}{'propositional':>22}"]
    for r in rows:
        lines.append(f"    {visible(r['name']):<{width}}{visible(r['file']):<{fwidth}}{r['forms']:>6}"
                     f"{r['relational_states']:>16,}{r['propositional_states']:>22,}")
    lines.append(f"    the hierarchy (sum of its agents) {h['sum']:,} relational states")
    lines.append(f"    the flat equivalent {h['flat_relational']:,} relational, {_big(h['flat_propositional'])} "
                 "propositional")
    if h["why"]:
        lines.append(f"      {h['why']}")
    groups: dict[tuple, list[str]] = {}
    for v in info["invocations"]:
        groups.setdefault((v["subgame"], tuple(v["parameters"]), v["within"]), []).append(v["act"])
    for (sub, params, within), acts in groups.items():
        given = ", ".join(params) + "; " if params else ""
        lines.append(f"    invocations         {', '.join(acts)} -> {sub} ({given}within {within})")
    return lines


def _big(n: int) -> str:
    """An exact count, with its order of magnitude when it is long."""
    return f"{n:,}" if n < 10**15 else f"~{n:.1e} ({n:,})"
