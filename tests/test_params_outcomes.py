"""`param` and `outcome` in a single game (docs/design/hierarchy.md §2.3, L2).

A parameter is a read-only variable whose initial value is its default: a game compiled alone runs as if
it were a variable, on both backends. An outcome is checked and lowered (Model.outcomes, Program.outcomes)
and read only when the game is invoked. The errors have their fixtures in tests/bad/ (param_*, outcome_*).
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest

from rdsl.compiler.compile import compile_file
from rdsl.compiler.game import CompiledGame
from rdsl.runtime.agent import Settings
from rdsl.runtime.env import DialogueEnv
from rdsl.runtime.simulate import utterance
from rdsl.runtime.train import train
from rdsl.semantics import domains as D
from rdsl.semantics import ir as I

ROOT = Path(__file__).resolve().parent.parent
ARM = ROOT / "tests" / "fixtures" / "arm_imitation_v1.rdl"  # the arm game as it was before parameters
CONST = "const max_length = 7\n"
PARAM = "param max_length: 3 .. 7 step 2 = 7\n"

SMALL = """\
game small "A small game with parameters and outcomes"

param rounds: 1 .. 3 = 2
param mood: {calm, lively} = lively

predicate Points = 0 .. 3
predicate Over   = {no, yes}

playing  := Over(no)
finished := Over(yes)

goal finished

system Point() "Point {{ rounds }}"
system Stop()  "Stop."
user Nod()
user Shrug()

allow playing: Point(), Stop()

on system Point() {
    Points := Points + 1
    if Points >= rounds { Over := yes }
}
on system Stop() { if mood == calm { Over := yes } }

user model {
    param engagement: 0 .. 10 = 10
    respond Point() {
        maybe 0.8 { if engagement > 3 { say Nod() } else { say Shrug() } } else { say Shrug() }
    }
    otherwise { say Shrug() }
}

outcome won: {no, yes} = if Points >= rounds then yes else no
outcome points: 0 .. 3 = Points

reward {
    turn -1
    goal 5
    on user Nod() 1
}

learning { max_turns 10 }
"""
# the same game with variables where it has parameters, and without its outcomes
VARS = (SMALL.replace("param rounds", "var rounds").replace("param mood", "var mood")
        .replace("param engagement", "var engagement").split("outcome won")[0]
        + SMALL.split("points: 0 .. 3 = Points\n")[1])


@functools.cache
def _arm_pair() -> tuple[CompiledGame, CompiledGame]:
    text = ARM.read_text(encoding="utf-8")
    assert text.count(CONST) == 1 and text.count("    slots max_length\n") == 1
    param = text.replace(CONST, PARAM).replace("    slots max_length\n", "")
    return compile_file(ARM, text=text)[0], compile_file(ARM, text=param)[0]


def _curve(game: CompiledGame, backend: str, dialogues: int, seed: int = 11) -> bytes:
    result = train(game, Settings.from_game(game, dialogues=dialogues), seed=seed, backend=backend)
    return np.asarray(result.rewards, dtype=np.float64).tobytes() + np.asarray(result.turns, np.int64).tobytes()


@functools.cache
def _small(text: str = SMALL) -> CompiledGame:
    return compile_file("small.rdl", text=text)[0]


def test_a_parameter_is_a_read_only_variable_at_its_default():
    m = _small().model
    by = {v.name: v for v in m.variables}
    assert [(v.name, v.owner, v.role) for v in m.variables] == [
        ("rounds", "game", "param"), ("mood", "game", "param"), ("engagement", "user", "param")]
    assert (by["rounds"].init, by["mood"].init, by["engagement"].init) == (2, "lively", 10)
    assert _small().program.params == ("rounds", "mood", "engagement")


def test_a_parameter_without_a_default_starts_at_its_domain_s_first_value():
    game = _small(SMALL.replace("param mood: {calm, lively} = lively", "param mood: {calm, lively}"))
    assert next(v for v in game.model.variables if v.name == "mood").init == "calm"


def test_outcomes_are_checked_and_lowered_in_order():
    game = _small()
    assert [(o.name, o.domain) for o in game.model.outcomes] == [
        ("won", D.EnumDomain("won", ("no", "yes"))), ("points", D.RangeDomain("points", 0, 3, 1))]
    (won, w), (points, p) = game.program.outcomes
    assert (won, points) == ("won", "points")
    assert isinstance(w, I.Cond) and isinstance(p, I.FieldValue)


def test_game_json_keeps_params_and_outcomes(tmp_path):
    game = _small()
    game.save(tmp_path)
    back = CompiledGame.load(tmp_path)
    assert back == game
    assert back.model.outcomes == game.model.outcomes and back.program.outcomes == game.program.outcomes
    assert back.program.params == game.program.params


def test_a_game_with_parameters_trains_as_the_game_with_variables():
    """The parameters at their defaults and the outcomes (never read alone) change nothing a dialogue does."""
    params, variables = _small(), _small(VARS)
    assert not variables.model.outcomes and all(v.role == "var" for v in variables.model.variables)
    assert _curve(params, "interp", 300) == _curve(variables, "interp", 300)


def test_the_kernel_of_a_game_with_parameters_is_that_of_the_game_with_variables(monkeypatch):
    """But for the parameters' writes (from P, when a parent invokes it) and its outcomes (into outc)."""
    pytest.importorskip("numba")
    from rdsl.runtime.native.codegen import Generator
    from rdsl.runtime.native.kernel import Layout, source

    full, _ = source(Layout(_small()))
    assert "P[0]" in full and "P[2]" in full and "outc[1] = " in full  # rounds, mood, engagement; won, points
    monkeypatch.setattr(Generator, "params", lambda self: None)
    monkeypatch.setattr(Generator, "outcomes", lambda self: None)
    (text, tables), (text_vars, tables_vars) = source(Layout(_small())), source(Layout(_small(VARS)))
    assert text == text_vars and sorted(tables) == sorted(tables_vars)
    for name, table in tables.items():
        np.testing.assert_array_equal(table, tables_vars[name])


def test_both_backends_give_the_same_bytes_for_a_game_with_parameters():
    pytest.importorskip("numba")
    from rdsl.runtime.native import kernel_for

    game = _small()
    kernel, why = kernel_for(game)
    assert kernel is not None, why
    assert _curve(game, "compiled", 300) == _curve(game, "interp", 300)


def test_the_arm_game_with_a_length_parameter_is_the_arm_game():
    const, param = _arm_pair()
    assert next(v for v in param.model.variables if v.name == "max_length").role == "param"
    assert "max_length" not in dict(param.model.consts)
    assert (param.relational_states, param.propositional_states) == (const.relational_states,
                                                                     const.propositional_states)
    np.testing.assert_array_equal(param.mask, const.mask)
    assert [b.slots for b in param.program.beliefs] == [b.slots for b in const.program.beliefs] == [7]
    assert _curve(param, "interp", 100) == _curve(const, "interp", 100)


def test_the_arm_game_s_instructions_still_name_the_length():
    _, param = _arm_pair()
    env = DialogueEnv(param)
    env.reset(3)
    index = next(i for i, a in enumerate(param.model.system_acts) if a.label == "Provide(GameInstructions)")
    assert "until a 7-long sequence" in utterance(env, "system", index)


@pytest.mark.parametrize("name", ["round.rdl", "hierarchy.rdl"])
def test_the_language_server_renames_every_name_of_params_and_outcomes(name, tmp_path):
    """Every symbol renamed at once from the index's occurrences (as tests/test_lsp.py does for the shipped
    games): the uses in parameters' defaults, outcomes, invocations, `observe … after` and baselines are found,
    so the game still compiles, to the same states."""
    import shutil

    from rdsl.faces.lsp.analysis import analyse

    folder = ROOT / "tests" / "fixtures" / "hierarchy"
    for f in folder.glob("*.rdl"):
        shutil.copy(f, tmp_path / f.name)
    path = tmp_path / name
    text = path.read_text(encoding="utf-8")
    a = analyse(str(path), text)
    assert a.game is not None and not a.index.shared
    # a root's values stay: `first.won == yes` compares with the child's value, which a rename of one file leaves
    new = {key: f"z{k}_{key[0]}" for k, key in enumerate(a.index.declared) if name == "round.rdl" or key[0] != "value"}
    assert {("var", "rounds"), ("var", "engagement")} <= set(new) or ("var", "length") in new
    lines = text.split("\n")
    spots = sorted(((o.line, o.column, o.end, new[o.key]) for o in a.index.occurrences
                    if o.key in new and o.file == str(path)), reverse=True)
    for line, column, end, word in spots:
        lines[line - 1] = lines[line - 1][: column - 1] + word + lines[line - 1][end - 1:]
    path.write_text("\n".join(lines), encoding="utf-8")
    before, after = compile_file(folder / name)[0], compile_file(path)[0]
    assert after.relational_states == before.relational_states
    assert len(after.model.outcomes) == len(before.model.outcomes)


def test_the_language_server_hovers_over_a_parameter():
    from rdsl.faces.lsp.analysis import analyse, hover

    text = SMALL
    a = analyse("small.rdl", text)
    line = next(k for k, t in enumerate(text.split("\n"), 1) if t.startswith("    if Points >= rounds"))
    occ = a.index.at("small.rdl", line, text.split("\n")[line - 1].index("rounds") + 1)
    assert occ is not None and occ.key == ("var", "rounds")
    shown = hover(a, occ)
    assert shown is not None and "param rounds: 1 .. 3 = 2" in shown and "set when the game is invoked" in shown


def test_a_parameter_s_default_is_a_number_by_name(tmp_path):
    """`--set param.NAME=V` (or `NAME=V`) sets a parameter's default, as `const.NAME` sets a constant."""
    from rdsl.compiler.compile import compile_with
    from rdsl.compiler.parameters import ParameterError, parameters
    from rdsl.diagnostics import RdslError
    from rdsl.syntax.parser import load_program

    path = tmp_path / "small.rdl"
    path.write_text(SMALL, encoding="utf-8")
    named = {p.name: p for p in parameters(load_program(path).items, {str(path): SMALL})}
    assert (named["param.rounds"].value, named["param.engagement"].value) == (2, 10)
    assert not named["param.rounds"].simulator and not named["param.mood"].literal  # a value of an enumeration
    game = compile_with(path, [("rounds", "3"), ("param.engagement", "4")])[0]
    assert {v.name: v.init for v in game.model.variables} == {"rounds": 3, "mood": "lively", "engagement": 4}
    with pytest.raises(RdslError, match="the default 5 is outside the domain of 'rounds'"):
        compile_with(path, [("rounds", "5")])
    with pytest.raises(ParameterError, match="did you mean 'rounds'"):
        compile_with(path, [("rouns", "3")])


def test_a_parameter_named_like_a_value_is_warned_about_as_a_parameter():
    text = SMALL.replace("param mood:", "param lively: 0 .. 1\nparam mood:")
    _, warnings, _ = compile_file("hidden.rdl", text=text)
    (w,) = [d for d in warnings if d.code == "hidden-value"]
    assert w.message == "the parameter 'lively' has the name of a value: in expressions 'lively' means the parameter"
