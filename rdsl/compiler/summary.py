"""What `rdsl compile` reports about a compiled game: one dict, and its text form."""

from __future__ import annotations

from rdsl.compiler.game import CompiledGame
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


def summary(game: CompiledGame, program=None) -> dict:
    """The report; with the game's syntax `program` (rdsl.syntax.parser.Program), also its numbers by
    name, as --set and rdsl fit call them."""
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
        "warnings": [f"{w['file']}:{w['line']}:{w['column']}: {w['message']}" for w in game.warnings],
        "work": _work(game),
        "references": _references(game),
    }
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
