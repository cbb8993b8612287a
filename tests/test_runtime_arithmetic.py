"""Run-time arithmetic (issue 15, items 3 and 4): a weight that is not a constant is checked when drawn;
`%` by zero, results beyond ±2**53, infinities and NaNs are GameRuntimeErrors at the statement that computed
them, the same on both backends, never raw Python exceptions; `%` runs on the compiled backend as in the
interpreter."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from rdsl.cli import main
from rdsl.compiler.compile import compile_file
from rdsl.runtime.agent import Settings
from rdsl.runtime.evaluate import GameRuntimeError
from rdsl.runtime.train import train

TEMPLATE = (Path(__file__).parent / "fixtures" / "arithmetic.rdl.in").read_text()
BIG = "1" + "0" * 98  # 99 digits: within the language's limit of 100
FBIG = BIG + ".0"
F4 = f"{FBIG} * {FBIG} * {FBIG} * {FBIG}"

CASES = {
    "modulo by zero": ("n := 5 % n", "0", "modulo by zero"),
    "division by zero": ("x := 1 / (n - n)", "0", "division by zero"),
    "a float beyond 2**53": (f"x := {F4}", "0", "the arithmetic gave 1e+196"),
    "infinity minus infinity": (f"x := ({F4}) - ({F4})", "0", "the arithmetic gave 1e+196"),
    "an integer beyond 2**53": ("n := big * big * big * big", "0", "the arithmetic gave 1e+196"),
    "an integer too large for a float": ("x := big * big * big * big * 1.0", "0", "the arithmetic gave 1e+196"),
    "just past 2**53": ("n := 94906267 * 94906267", "0", "the arithmetic gave 9.0072e+15"),
    "an infinite reward": ("n := 1", F4, "the arithmetic gave 1e+196"),
    "a weight above 1": ("choose { (n + 6) / 5: { n := n + 1 } 0.0: { n := n } }", "0",
                         "the probability 1.2 of branch 1 of this 'choose' must lie in [0, 1]"),
    "a negative weight": ("choose { 0.5: { n := 1 } n - 1: { n := 2 } }", "0",
                          "the probability -1 of branch 2 of this 'choose' must lie in [0, 1]"),
}


def game_of(tmp_path: Path, stmt: str, reward: str):
    path = tmp_path / "arith.rdl"
    path.write_text(TEMPLATE.replace("STMT", stmt).replace("REWARD", reward).replace("BIG", BIG))
    return path, compile_file(path)[0]


@pytest.mark.parametrize("case", sorted(CASES))
def test_arithmetic_errors_name_the_statement_alike_on_both_backends(case, tmp_path):
    stmt, reward, message = CASES[case]
    path, game = game_of(tmp_path, stmt, reward)
    where = []
    for backend in ("interp", "compiled"):
        with pytest.raises(GameRuntimeError) as e:
            train(game, Settings.from_game(game), seed=0, backend=backend)
        assert str(e.value).startswith(message)
        assert e.value.span is not None and e.value.turn == 1 and e.value.dialogue == 1
        where.append(e.value.where())
    assert where[0] == where[1]
    line = where[0][1].line
    assert (stmt if reward == "0" else reward) in path.read_text().splitlines()[line - 1]


def test_the_command_line_shows_the_place_and_no_traceback(tmp_path, capsys):
    path, _ = game_of(tmp_path, "n := 5 % n", "0")
    assert main(["train", str(path), "--json"]) == 1
    err = capsys.readouterr().err
    assert f"{path}:21:18: error: at run time: modulo by zero" in err and "Traceback" not in err


def test_results_just_inside_the_bound_are_kept(tmp_path):
    # 94906265² = 9,007,199,136,250,225 < 2**53: a product that large is exact on both backends
    path, game = game_of(tmp_path, "n := (94906265 * 94906265) % 7", "(n % 3) * 2.5 % 2")
    a = train(game, Settings.from_game(game), seed=4, backend="interp")
    b = train(game, Settings.from_game(game), seed=4, backend="compiled")
    assert a.rewards.tolist() == b.rewards.tolist() and a.agent.q == b.agent.q


def test_json_outputs_hold_only_finite_numbers(tmp_path, capsys):
    path, _ = game_of(tmp_path, "x := n / 3", "n % 2 - 0.5")
    assert main(["train", str(path), "--json", "--out", str(tmp_path / "out")]) == 0
    text = capsys.readouterr().out + (tmp_path / "out" / "summary.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    json.loads((tmp_path / "out" / "summary.json").read_text())
