"""Channels closer to real recognisers (docs/language.md, section 12): misses, false alarms, confusion rows,
rates and confidences that depend on the state. Frequencies are checked against the declared probabilities
within 5 binomial standard deviations (a test that fails by chance about once in 1.7 million runs)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from rdsl.compiler.compile import compile_file
from rdsl.runtime.agent import Settings
from rdsl.runtime.env import FALSE_ALARM, DialogueEnv
from rdsl.runtime.evaluate import GameRuntimeError
from rdsl.runtime.train import train

ROOT = Path(__file__).resolve().parent.parent

GAME = """
game stats
domain Colour = {red, orange, pink, blue}
domain Noise = {quiet, noisy}
predicate Stage = {asking, never}
l01 := Stage(asking)
l02 := Stage(never)
goal l02
system Ask() "Which colour?"
user Say(c: Colour) "{{ c }}."
user Hum() "Hm."
user Quiet() "…"
allow l01: Ask()
var room: Noise = quiet
user model {
    silence Quiet()
    otherwise { say Say(red) }
}
channel speech {
    error if room == noisy then 0.5 else 0
    miss MISS
    false alarm ALARM Hum(), Say(blue)
    confuse Say(red) as Say(orange) 0.3, Say(pink) 0.1
    confidence Fixed(0.9) right, Fixed(0.2) wrong
    confidence Fixed(0.7) right, Fixed(0.4) wrong when room == noisy
    carries Say(_), Hum()
}
BELIEF
learning { max_turns 50 }
"""

BELIEF = """
belief heard: Colour[1] {
    slots 1
    node Said: Colour = uniform
    observe Said from speech Say(c)
    estimate Said
}
"""


def _game(tmp_path: Path, miss="0.2", alarm="0.1", belief=""):
    path = tmp_path / "stats.rdl"
    path.write_text(GAME.replace("MISS", miss).replace("ALARM", alarm).replace("BELIEF", belief))
    return compile_file(path)[0]


def _turns(game, said: str, n: int, room: str = "quiet", seed: int = 7):
    """n turns in which the user says `said` (a label, or nothing), each turn's TurnRecord."""
    env = DialogueEnv(game)
    labels = [a.label for a in game.model.user_acts]
    acts = [labels.index(said)] if said else []
    out = []
    env.reset(seed)
    while len(out) < n:
        if env.done:
            env.reset()
        env.ctx.vars["room"] = room
        env.step(0, user_acts=acts)
        out.append(env.history[-1])
    return out, labels


def _near(count: int, n: int, p: float) -> bool:
    """Whether count/n is within 5 binomial standard deviations of p."""
    return abs(count / n - p) <= 5 * math.sqrt(p * (1 - p) / n)


def test_misses_false_alarms_and_a_confusion_row_at_their_rates(tmp_path):
    game = _game(tmp_path)
    n = 20_000
    turns, labels = _turns(game, "Say(red)", n)
    said = [[r for r in t.recognitions if r.said != FALSE_ALARM] for t in turns]
    alarms = [[r for r in t.recognitions if r.said == FALSE_ALARM] for t in turns]
    missed = sum(not s for s in said)
    assert _near(missed, n, 0.2), missed / n
    heard = [s[0] for s in said if s]
    for label, p in (("Say(orange)", 0.3), ("Say(pink)", 0.1), ("Say(red)", 0.6)):
        k = sum(labels[r.heard] == label for r in heard)
        assert _near(k, len(heard), p), (label, k / len(heard))
    assert not any(labels[r.heard] == "Say(blue)" for r in heard)  # the row replaces `error`: blue is not in it
    assert all(r.confidence == (0.9 if labels[r.heard] == "Say(red)" else 0.2) for r in heard)
    fired = [a for a in alarms if a]
    assert all(len(a) == 1 for a in fired)  # at most one per channel and turn
    assert _near(len(fired), n, 0.1), len(fired) / n
    hums = sum(labels[a[0].heard] == "Hum()" for a in fired)
    assert _near(hums, len(fired), 0.5)
    assert {labels[a[0].heard] for a in fired} == {"Hum()", "Say(blue)"}
    assert all(a[0].confidence == 0.2 for a in fired)  # a false alarm is a wrong recognition


def test_what_is_perceived(tmp_path):
    game = _game(tmp_path)
    turns, labels = _turns(game, "Say(red)", 3_000)
    for t in turns:
        heard = [r for r in t.recognitions if r.said != FALSE_ALARM]
        alarms = [r for r in t.recognitions if r.said == FALSE_ALARM]
        expected = [r.heard for r in heard] + [r.heard for r in alarms]  # the said act's, then the false alarm
        assert t.perceived == (expected or [labels.index("Quiet()")])  # nothing heard at all: the silence act
        assert all(r.position == 1 for r in alarms)  # after the one said act
    assert any(not t.recognitions for t in turns)  # missed, and no false alarm: silence
    assert any(len(t.perceived) == 2 for t in turns)


def test_a_silent_user_can_be_heard_by_a_false_alarm(tmp_path):
    game = _game(tmp_path, alarm="0.3")
    n = 5_000
    turns, labels = _turns(game, "", n)
    fired = [t for t in turns if t.recognitions]
    assert _near(len(fired), n, 0.3)
    assert all(t.perceived == [t.recognitions[0].heard] and t.recognitions[0].position == 0 for t in fired)
    assert all(t.perceived == [labels.index("Quiet()")] for t in turns if not t.recognitions)


def test_the_error_and_the_confidence_switch_with_the_state(tmp_path):
    game = _game(tmp_path, miss="0", alarm="0")
    n = 10_000
    quiet, labels = _turns(game, "Say(orange)", n, room="quiet")
    assert all(labels[t.recognitions[0].heard] == "Say(orange)" and t.recognitions[0].confidence == 0.9
               for t in quiet)  # error 0 in a quiet room: always right, with the plain confidence
    noisy, _ = _turns(game, "Say(orange)", n, room="noisy")
    first = [t.recognitions[0] for t in noisy]
    wrong = [r for r in first if labels[r.heard] != "Say(orange)"]
    assert _near(len(wrong), n, 0.5), len(wrong) / n  # error 0.5 in a noisy room
    assert {labels[r.heard] for r in wrong} == {"Say(red)", "Say(pink)", "Say(blue)"}  # acts of the same name
    assert all(r.confidence == 0.4 for r in wrong)  # the `when room == noisy` pair
    assert all(r.confidence == 0.7 for r in first if labels[r.heard] == "Say(orange)")


def test_a_miss_is_no_evidence_and_a_false_alarm_is(tmp_path):
    missed = _game(tmp_path, miss="1", alarm="0", belief=BELIEF)
    env = DialogueEnv(missed)
    env.reset(1)
    env.step(0, user_acts=[0])  # Say(red), never heard
    assert env.history[-1].recognitions == [] and env.trackers["heard"].score() == 0  # belief(heard): no evidence
    imagined = _game(tmp_path, miss="0", alarm="1", belief=BELIEF)
    env = DialogueEnv(imagined)
    env.reset(1)
    labels = [a.label for a in imagined.model.user_acts]
    for _ in range(40):  # silent turns; a false alarm of Say(blue) is evidence about blue
        env.step(0, user_acts=[])
        rec = env.history[-1]
        (alarm,) = rec.recognitions
        if labels[alarm.heard] == "Say(blue)":
            (posterior,) = env.trackers["heard"].posteriors()
            # confidence 0.2 (a wrong recognition's): 0.2 on blue, 0.8 / 3 on each other colour, from uniform
            assert posterior.tolist() == pytest.approx([0.8 / 3 / 1.0] * 3 + [0.2])
            assert env.trackers["heard"].score() > 0
            return
        env.reset()
    pytest.fail("no false alarm of Say(blue) in 40 turns")


def test_a_rate_outside_0_1_at_run_time_names_its_place_on_both_backends(tmp_path):
    path = tmp_path / "bad_rate.rdl"
    path.write_text(GAME.replace("MISS", "if room == noisy then 1.5 else 0.1").replace("ALARM", "0").replace(
        "BELIEF", "").replace("silence Quiet()", "silence Quiet()\n    on start { room := noisy }"))
    game = compile_file(path)[0]
    seen = {}
    for backend in ("interp", "compiled"):
        with pytest.raises(GameRuntimeError) as e:
            train(game, Settings.from_game(game, dialogues=5), seed=0, backend=backend)
        seen[backend] = (*e.value.where(), e.value.seed)
    assert seen["interp"] == seen["compiled"]
    message, span, rule, turn, dialogue, seed = seen["interp"]
    assert message == "the miss rate 1.5 of channel 'speech' must lie in [0, 1]"
    line = path.read_text().splitlines()[span.line - 1]
    assert line.strip().startswith("miss") and line[span.column - 1:].startswith("if room == noisy")
    assert (turn, dialogue, seed) == (1, 1, 0)


def test_zero_rates_draw_nothing(tmp_path):
    """`miss 0` and `false alarm 0` draw no number: a game with them runs as the game without them."""
    text = (ROOT / "games" / "quiz.rdl").read_text()
    assert "    error " in text
    with_zeros = tmp_path / "zeros.rdl"
    with_zeros.write_text(text.replace("    error ", "    miss 0\n    false alarm 0\n    error ", 1))
    runs = []
    for path in (ROOT / "games" / "quiz.rdl", with_zeros):
        game = compile_file(path)[0]
        assert any(c.miss == 0 for c in game.program.channels)
        result = train(game, Settings.from_game(game, dialogues=300), seed=4, backend="interp")
        runs.append((result.rewards.tolist(), result.turns.tolist(), result.streams[0].state()))
    assert runs[0] == runs[1]


def _noisy_logs(folder: Path, n: int) -> tuple:
    from test_fit import write_logs

    game = compile_file(ROOT / "tests" / "games" / "noisy_room.rdl")[0]
    return game, write_logs(game, folder, n)


def test_logs_mark_false_alarms_and_replay(tmp_path):
    import json

    from test_fit import write_logs

    from rdsl.runtime.session import Session

    game = _game(tmp_path, belief=BELIEF)  # its user model changes nothing the robot sees: a log replays
    paths = write_logs(game, tmp_path / "logs", 20)
    marked = 0
    for path in paths:
        for line in path.read_text().splitlines()[1:]:
            turn = json.loads(line)
            for h in turn["heard"]:
                assert h.get("false_alarm", False) == (h["position"] >= len(turn["said"]))
                marked += h.get("false_alarm", False)
        Session.resume(path, game)  # read back: a recognition's "false_alarm" mark is accepted
    assert marked > 0


def test_fit_estimates_a_declared_miss_and_false_alarm_rate(tmp_path, capsys):
    from rdsl import cli

    _, paths = _noisy_logs(tmp_path, 300)
    assert cli.main(["fit", str(ROOT / "tests" / "games" / "noisy_room.rdl"), *map(str, paths), "--json"]) == 0
    import json

    doc = json.loads(capsys.readouterr().out)
    fitted = {e["name"]: e for e in doc["fitted"]}
    for name, truth in (("channel.gesture.miss", 0.2), ("channel.gesture.false_alarm", 0.05)):
        e = fitted[name]
        assert abs(e["value"] - truth) <= 5 * math.sqrt(truth * (1 - truth) / e["n"]), (name, e)
    # a false alarm is explained by the channel's declared rate: not a recognition the annotation cannot place
    assert not [note for note in doc["notes"] if "has no act for" in note], doc["notes"]
    why = {u["name"]: u["why"] for u in doc["not_fitted"]}
    assert "written as an expression" in why["channel.speech.miss"]
    assert "confusion rows" in why["channel.speech.confuse.1.1"]
    assert "confidence … when" in why["channel.speech.confidence.right"]


def test_the_summary_shows_the_new_lines():
    from rdsl.compiler.summary import summary, summary_text

    game = compile_file(ROOT / "tests" / "games" / "noisy_room.rdl")[0]
    info = summary(game)
    assert info["channels"][1] == {"name": "gesture", "error": 0.1, "miss": 0.2, "false_alarm": 0.05, "carries": 4,
                                   "state_dependent": [], "confusion_rows": 0, "false_alarm_acts": 4}
    assert info["channels"][0]["error"] is None and info["channels"][0]["confusion_rows"] == 2
    text = summary_text(info)
    assert "speech (misses, false alarms, 2 confusion rows; error, miss, false alarm, confidence depend on the " \
           "state), gesture (misses, false alarms)" in text


def test_the_backends_game_uses_every_line():
    """tests/games/noisy_room.rdl, which test_backends trains on both backends to the same bytes, misses,
    hears false alarms, confuses by its rows and by its state-dependent error: the equality is not vacuous."""
    from rdsl.runtime.simulate import dialogue_log

    game = compile_file(ROOT / "tests" / "games" / "noisy_room.rdl")[0]
    seen = {"miss": 0, "alarm": 0, "row": 0, "error": 0}
    for seed in range(150):
        for r in list(dialogue_log(game, None, seed))[1:]:
            at = {(h["channel"], h["position"]) for h in r["heard"]}
            for pos, said in enumerate(r["said"]):
                seen["miss"] += ("speech", pos) not in at
                for h in r["heard"]:
                    if h["position"] == pos and h["channel"] == "speech" and h["act"] != said:
                        seen["row" if said in ("Say(red)", "Say(orange)") else "error"] += 1
            seen["alarm"] += sum(h.get("false_alarm", False) for h in r["heard"])
    assert all(n >= 10 for n in seen.values()), seen


def test_the_summary_says_depends_of_one_rate():
    from rdsl.compiler.summary import summary, summary_text

    text = summary_text(summary(compile_file(ROOT / "games" / "simon_says.rdl")[0]))
    assert "gesture (misses; error depends on the state)" in text


def test_simulate_names_the_channel_that_missed_an_act(tmp_path):
    from rdsl.runtime.simulate import dialogue_rows, format_rows

    for miss, expect in (("1", True), ("0", False)):
        game = _game(tmp_path, miss=miss, alarm="0")
        rows = list(dialogue_rows(game, None, seed=0))
        users = [r for r in rows if r["agent"] == "User" and r["acts"]]
        assert users
        for r in users:
            assert r["missed"] == [["speech"] if expect else [] for _ in r["acts"]]
            assert r["heard"] == [[] for _ in r["acts"]] if expect else all(r["heard"])
        text = "\n".join(format_rows(iter(rows)))
        assert ("heard: missed by speech" in text) == expect
