"""Templates (`list`, `for … in LIST { … }`, `if S.last`, `all`/`any` folds; rdsl/syntax/expand.py).

The wayfinding game is written with them; tests/fixtures/wayfinding_flat.rdl is the same game as it
was written out before, slot by slot. They compile to the same game and train to the same bytes.
"Same game" is what a turn can observe. The program's fields, domains, acts, channels, beliefs, form
index, learning settings and action mask are equal. For every act, the rules, responses and reward
items that answer it are equal, in the same order. The rest of the rewrite is names and layout:

- the forms are named for what they are (asking_Time, not l05);
- the Inform rules' pattern variable is x in every slot (it was p, h and a);
- rules and responses that answer different acts are grouped by slot, not by kind;
- the first slot answers Provide(Greeting) and Request(Destination) with two responses, not one
  response to both patterns.

(tests/test_templates.py is about the utterance templates, a different thing.)
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from rdsl.cli import main
from rdsl.compiler.compile import compile_file, compile_with
from rdsl.compiler.parameters import find, parameters, rewrite
from rdsl.diagnostics import RdslError, render
from rdsl.runtime.agent import Settings
from rdsl.runtime.train import train
from rdsl.semantics import ir as I
from rdsl.syntax import ast as A
from rdsl.syntax.expand import expand
from rdsl.syntax.format import format_text
from rdsl.syntax.parser import load_program, parse_text

ROOT = Path(__file__).resolve().parent.parent
GAME = ROOT / "games" / "wayfinding.rdl"
FLAT = ROOT / "tests" / "fixtures" / "wayfinding_flat.rdl"
SLOTS = ("Destination", "Time", "Mode")
FORM_NAMES = ["greeting", *(f"{k}_{s}" for s in SLOTS for k in ("asking", "deciding", "confirming")), "routing", "done"]


@pytest.fixture(scope="module")
def games():
    return compile_file(GAME)[0], compile_file(FLAT)[0]


# ------------------------------------------------------------ wayfinding: the same game
def _renamed(x, names: dict[str, str]):
    """An IR tree with its pattern variables renamed."""
    if isinstance(x, tuple):
        return tuple(_renamed(v, names) for v in x)
    if isinstance(x, I.Local):
        return dataclasses.replace(x, name=names.get(x.name, x.name))
    if isinstance(x, I.Node):
        return dataclasses.replace(x, **{f.name: _renamed(getattr(x, f.name), names)
                                         for f in dataclasses.fields(x) if f.name != "span"})
    return x


def _answers(handlers, n_acts: int) -> list[list]:
    """For each act, what answers it in order: (guard, body, bound values), pattern variables renamed #0, #1, …"""
    per: list[list] = [[] for _ in range(n_acts)]
    for h in handlers:
        for act, bind in zip(h.acts, h.binds):
            names = {name: f"#{k}" for k, (name, _) in enumerate(bind)}
            per[act].append((_renamed(h.when, names), _renamed(h.body, names), tuple(v for _, v in bind)))
    return per


def test_wayfinding_compiles_to_the_game_it_was_written_out_as(games):
    new, old = games
    pn, po = new.program, old.program
    for part in ("fields", "domains", "system_acts", "user_acts", "channels", "beliefs", "forms", "learning",
                 "max_turns"):
        assert getattr(pn, part) == getattr(po, part), part
    assert sorted(pn.variables, key=lambda v: v.name) == sorted(po.variables, key=lambda v: v.name)
    np.testing.assert_array_equal(new.mask, old.mask)
    ns, nu = len(pn.system_acts), len(pn.user_acts)
    for new_handlers, old_handlers, n in ((pn.rules.on_system, po.rules.on_system, ns),
                                          (pn.rules.on_user, po.rules.on_user, nu),
                                          (pn.user.responses, po.user.responses, ns),
                                          (pn.user.notices, po.user.notices, ns)):
        assert _answers(new_handlers, n) == _answers(old_handlers, n)
    assert _answers(pn.rules.on_turn, 1) == _answers(po.rules.on_turn, 1)
    user = ("coherence", "silence", "otherwise", "on_start")
    assert [getattr(pn.user, k) for k in user] == [getattr(po.user, k) for k in user]
    assert (pn.reward.turn, pn.reward.goal, pn.reward.acts, pn.reward.becomes) == \
           (po.reward.turn, po.reward.goal, po.reward.acts, po.reward.becomes)
    mn, mo = new.model, old.model
    assert [(f.terms, f.bound) for f in mn.forms] == [(f.terms, f.bound) for f in mo.forms]
    assert [f.name for f in mo.forms] == [f"l{i:02d}" for i in range(1, 13)]
    assert [f.name for f in mn.forms] == FORM_NAMES
    for part in ("name", "title", "predicates", "goal", "allowed", "consts", "references"):
        assert getattr(mn, part) == getattr(mo, part), part
    # and the rewrite is what the module docstring says: the Inform rules bind x where they bound p, h, a
    assert sorted({b[0][0] for h in po.rules.on_user for b in h.binds if b}) == ["a", "h", "p"]
    assert {b[0][0] for h in pn.rules.on_user for b in h.binds if b} == {"x"}


def test_wayfinding_trains_to_the_same_bytes(games, tmp_path):
    new, old = games
    for seed, dialogues in ((0, 10_000), (1, 600), (2, 600)):  # seed 0 with the game's own 10,000: docs/wayfinding.md
        settings = Settings.from_game(new, dialogues=dialogues)
        a, b = train(new, settings, seed=seed, backend="interp"), train(old, settings, seed=seed, backend="interp")
        np.testing.assert_array_equal(a.rewards, b.rewards)
        assert a.agent.q == b.agent.q
    for path, out in ((GAME, tmp_path / "new"), (FLAT, tmp_path / "old")):
        assert main(["train", str(path), "--dialogues", "300", "--seed", "1", "--backend", "interp",
                     "--out", str(out), "--json"]) == 0
    assert (tmp_path / "new" / "curve.csv").read_bytes() == (tmp_path / "old" / "curve.csv").read_bytes()
    with np.load(tmp_path / "new" / "policy.npz") as p, np.load(tmp_path / "old" / "policy.npz") as q:
        np.testing.assert_array_equal(p["states"], q["states"])
        np.testing.assert_array_equal(p["q"], q["q"])


def test_wayfinding_is_in_canonical_form_and_formats_as_written():
    text = GAME.read_text(encoding="utf-8")
    assert format_text(text, str(GAME)) == text
    assert "for S, D, s in Slots {" in text and "l05" not in text  # printed as written, not expanded


# ------------------------------------------------------------ the construct, on a small game
TEMPLATED = """\
game t
domain Place = {a, b}
domain Hour = {x, y, z}
domain Status = {unfilled, filled, grounded}
list Slots = [(Dest, Place, place), (Time, Hour, hour)]
predicate G = {no, yes}
for S, D, s in Slots {
    predicate S(status: Status)
    var heard_{s}: D
    ask_{S} := G(yes) ∧ (all P in Slots before S: P(grounded)) ∧ S(unfilled)
    allow ask_{S}: Request(S)
    if not S.last { allow ask_{S}: Request({S.next}) }
}
begin := G(no)
done := G(yes) ∧ (all S in Slots: S(grounded))
goal done
allow begin: Hello()
system Hello()
for S in Slots { system Request(S) "Which {S}? {{ heard_place }}" }
for S, D in Slots { user Inform{S}(v: D) }
on system Hello() { G := yes }
for S, D, s in Slots {
    if S.first {
        on system Request(S) { S.status := grounded }
    } else {
        on system Request(S) when {S.prev}.status == grounded { S.status := grounded }
    }
    on user Inform{S}(v: D) | any T in Slots except S: Inform{T}(_) { heard_{s} := heard_{s} }
}
user model {
    on start {
        for S, D, s in Slots { heard_{s} := draw(D) }
        for m in [1, 2] { heard_place := a }
    }
    for S, D, s in Slots { respond Request(S) { say Inform{S}(heard_{s}) } }
}
channel speech { carries all S in Slots except Dest: Inform{S}(_), InformDest(_) }
reward {
    turn -1
    goal if all S, D, s in Slots: heard_{s} == heard_{s} then 1 else 0
    for S, D, s in Slots { becomes S.status == grounded: 1 }
}
"""

WRITTEN_OUT = """\
game t
domain Place = {a, b}
domain Hour = {x, y, z}
domain Status = {unfilled, filled, grounded}
predicate G = {no, yes}
predicate Dest(status: Status)
var heard_place: Place = a
ask_Dest := G(yes) ∧ Dest(unfilled)
allow ask_Dest: Request(Dest)
allow ask_Dest: Request(Time)
predicate Time(status: Status)
var heard_hour: Hour = x
ask_Time := G(yes) ∧ Dest(grounded) ∧ Time(unfilled)
allow ask_Time: Request(Time)
begin := G(no)
done := G(yes) ∧ Dest(grounded) ∧ Time(grounded)
goal done
allow begin: Hello()
system Hello()
system Request(Dest) "Which Dest? {{ heard_place }}"
system Request(Time) "Which Time? {{ heard_place }}"
user InformDest(v: Place)
user InformTime(v: Hour)
on system Hello() { G := yes }
on system Request(Dest) { Dest.status := grounded }
on user InformDest(v: Place) | InformTime(_) { heard_place := heard_place }
on system Request(Time) when Dest.status == grounded { Time.status := grounded }
on user InformTime(v: Hour) | InformDest(_) { heard_hour := heard_hour }
user model {
    on start {
        heard_place := draw(Place)
        heard_hour := draw(Hour)
        for m in [1, 2] { heard_place := a }
    }
    respond Request(Dest) { say InformDest(heard_place) }
    respond Request(Time) { say InformTime(heard_hour) }
}
channel speech { carries InformTime(_), InformDest(_) }
reward {
    turn -1
    goal if heard_place == heard_place and heard_hour == heard_hour then 1 else 0
    becomes Dest.status == grounded: 1
    becomes Time.status == grounded: 1
}
"""


def _compiled(tmp_path: Path, text: str, name: str):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return compile_file(path)[0]


def test_a_templated_game_is_the_game_written_out_instance_by_instance(tmp_path):
    """Rows in the list's order, each row's declarations in the body's order; splices in names and
    strings, neighbours, first and last, folds in formulas, expressions, alternatives and lists, a
    template among statements (a for over a list) beside a run-time for, in the user model and in a
    reward block. The models are equal field for field (only spans differ)."""
    templated = _compiled(tmp_path, TEMPLATED, "templated.rdl")
    written = _compiled(tmp_path, WRITTEN_OUT, "written.rdl")
    assert templated.model == written.model
    assert templated.program == written.program


def test_nodes_keep_their_template_span_and_name_their_instance(tmp_path):
    path = tmp_path / "t.rdl"
    path.write_text(TEMPLATED, encoding="utf-8")
    items = load_program(path).items
    time_rule = [i for i in items if isinstance(i, A.RuleDecl) and i.when is not None]
    assert len(time_rule) == 1
    span = time_rule[0].span
    assert (span.line, span.instance) == (26, "in the template instance S = Time, expanded from line 22")
    untouched = [i for i in items if isinstance(i, A.GoalDecl)][0]
    assert untouched.span.instance == ""


def test_a_diagnostic_inside_a_template_names_the_row_and_the_templates_lines(tmp_path):
    nested = "    for T in Slots { on system Request(S) when T.status == 2 { S.status := grounded } }\n"
    text = TEMPLATED.replace("    on user Inform{S}(v: D)", nested + "    on user Inform{S}(v: D)")
    path = tmp_path / "t.rdl"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(RdslError) as e:
        compile_file(path)
    messages = [d.message for d in e.value.diagnostics if d.is_error]
    assert any(m.endswith("(in the template instance S = Time, T = Dest, expanded from lines 22 and 28)")
               for m in messages), messages
    shown = render(e.value.diagnostics[0], e.value.sources)
    assert shown.startswith(f"{path}:28:") and "for T in Slots" in shown


def test_the_formatter_prints_templates_as_written():
    messy = TEMPLATED.replace("for S in Slots { system Request(S)", "for S in Slots\n{\n  system   Request( S )")
    out = format_text(messy)
    assert out == format_text(out)
    assert parse_text(out).items == parse_text(TEMPLATED).items
    assert 'for S in Slots { system Request(S) "Which {S}? {{ heard_place }}" }' in out
    assert "    if not S.last { allow ask_{S}: Request({S.next}) }" in out
    assert "done  := G(yes) ∧ (all S in Slots: S(grounded))" in out
    assert "    goal if all S, D, s in Slots: heard_{s} == heard_{s} then 1 else 0" in out


COMMENTED = """\
game c
// lists
list Slots = [
    // first
    (Dest, Place),
    (Time, Hour)  // second
]
domain Place = {a, b}
domain Hour = {x, y}
predicate G = {no, yes}
for S, D in Slots {  // head
    // inside
    predicate S(status: {u, g})
    var heard_{S}: D  // end of line
    // before close
}
g := G(no)
allow g: Hello()
system Hello()
for S in Slots {
    if S.first {
        // first only
        system Ask(S)
    } else {
        // the others
        system Ask(S) "again"
        // trailing
    }
}
user model {
    for S, D in Slots {
        // respond comment
        respond Ask(S) { say Hello2() }
        // end of user template
    }
}
user Hello2()
reward {
    turn -1
    for S in Slots {
        // per slot
        becomes S.status == g: 1
    }
}
"""


def test_the_formatter_keeps_every_comment_in_a_template_where_it_was():
    out = format_text(COMMENTED)
    assert out == format_text(out)
    comments = [line.strip() for line in COMMENTED.splitlines() if "//" in line]
    assert [c[c.index("//"):] for c in comments] == [line[line.index("//"):].strip() for line in out.splitlines()
                                                     if "//" in line]
    assert "for S, D in Slots {  // head\n    // inside\n    predicate S(status: {u, g})" in out  # no blank line
    assert "        // per slot\n        becomes S.status == g: 1\n    }\n}" in out
    assert "        // respond comment\n        respond Ask(S) { say Hello2() }\n        // end of user template" in out


def test_a_game_without_templates_is_not_rebuilt():
    items = load_program(ROOT / "games" / "arm_imitation.rdl").items
    assert expand(items) is items


def test_a_variable_without_a_value_starts_at_its_domains_first(tmp_path):
    game = _compiled(tmp_path, WRITTEN_OUT.replace("var heard_hour: Hour = x", "var heard_hour: Hour"), "v.rdl")
    assert {v.name: v.init for v in game.model.variables} == {"heard_place": "a", "heard_hour": "x"}


# ------------------------------------------------------------ numbers by name in a templated game
def test_a_literal_in_a_template_is_one_number_and_set_sets_every_instance(games):
    new, old = games
    program = load_program(GAME)
    params = parameters(program.items, program.sources.texts)
    weights = [p.name for p in params if p.name.startswith("user.choose.")]
    assert len(weights) == 6  # 3 chooses of the text; the flat game has 7
    flat = load_program(FLAT)
    assert len([p for p in parameters(flat.items, flat.sources.texts) if p.name.startswith("user.choose.")]) == 14
    explicit = find(params, "user.choose.1.1")
    line = GAME.read_text(encoding="utf-8").splitlines()[explicit.span.line - 1]
    assert line.strip() == "0.5: say Confirm(No)"
    changed = rewrite(program.sources.texts, {explicit.span: "0.3", find(params, "user.choose.1.2").span: "0.7"})
    assert changed[str(GAME)].count("0.3: say Confirm(No)") == 1
    game, _, _ = compile_with(GAME, [("user.choose.1.1", "0.3"), ("user.choose.1.2", "0.7")])
    acts = [a.label for a in game.model.system_acts]
    explicits = [h for h in game.program.user.responses if acts[h.acts[0]].startswith("ExplicitConfirm")]
    assert len(explicits) == 3
    for h in explicits:
        choose = next(n for n in I.walk(h.body) if isinstance(n, I.Choose))
        assert [c.probability.value for c in choose.choices] == [0.3, 0.7]


def test_compile_json_lists_a_templated_games_numbers(capsys):
    assert main(["compile", str(GAME), "--json"]) == 0
    listed = {p["name"]: p["value"] for p in json.loads(capsys.readouterr().out)["parameters"]}
    assert listed["user.choose.2.1"] == "0.8" and listed["channel.speech.error"] == "0.25"
    assert "user.choose.4.1" not in listed
