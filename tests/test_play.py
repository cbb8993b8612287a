"""`rdsl play`: a person (here a pexpect script) is the user of the arm game.

The scripted person answers the robot's prompts as a child who knows the game does,
typing the acts in words; the robot is the random policy with a fixed seed, so the
dialogue is the same on every run.
"""

from __future__ import annotations

import re
import sys

import pytest

from rdsl.compiler.compile import compile_file
from rdsl.faces.play import InputError, Matcher
from rdsl.runtime.env import DialogueEnv

from runtime_helpers import ROOT, game, sys_act, user_act

pexpect = pytest.importorskip("pexpect", reason="pexpect is in the test extra: pip install -e '.[test]'")

ARM = ROOT / "games" / "arm_imitation.rdl"
ROBOT = re.compile(r"robot: .*\[(\w+\([^)\]]*\))\]\r?\n")
GOAL = re.compile(r"goal reached \((\w+)\): (\d+) turns, reward (-?\d+\.\d)")
CUT = re.compile(r"cut at the turn limit")
NEW = ["RightArmUp", "LeftArmUp", "RightArmDown", "LeftArmDown"]  # the person's own additions, in turn


def spawn(*args: str, timeout: int = 20):
    return pexpect.spawn(sys.executable, ["-m", "rdsl.cli", "play", str(ARM), *args], cwd=str(ROOT),
                         encoding="utf-8", timeout=timeout, dimensions=(50, 400))


class Child:
    """Knows the game: performs the sequence so far (adding one when it is their turn), then gives the turn."""

    def __init__(self):
        self.seq: list[str] = []  # what the child performs
        self.memory: list[str] = []  # what the robot has accepted or added
        self.added = 0

    def perform(self) -> str:
        return ", ".join(f"move {m}" for m in self.seq) + ", your turn"

    def reply(self, act: str) -> str:
        if act in ("Provide(GameInstructions)", "Request(ContinuePlaying)", "Apology(ContinuePlaying)"):
            return "yes"
        if act in ("Request(Movement)", "Provide(YourTurn)"):
            if len(self.seq) == len(self.memory) and len(self.seq) < 7:
                self.seq.append(NEW[self.added % len(NEW)])
                self.added += 1
            return self.perform()
        if act in ("Request(RepeatSequence)", "Apology(GestureSequence)"):
            return self.perform()
        if act == "Request(LastMovement)":
            return f"move {self.seq[-1]}"
        if act == "Move(NodYes)":
            self.memory = list(self.seq)
        elif m := re.fullmatch(r"Move\((\w+ArmUp|\w+ArmDown)\)", act):
            self.memory.append(m.group(1))
            self.seq.append(m.group(1))
        return ""  # say nothing


def test_a_whole_arm_game_to_the_goal():
    child, acts = Child(), []
    p = spawn("--seed", "4", "--trace")
    p.expect("your acts")
    p.expect(ROBOT)
    first = p.match.group(1)
    assert first == "Provide(GameInstructions)"
    # a typo gets a one-line help and the same prompt again
    p.sendline("mvoe RightArmUp")
    p.expect_exact("unknown act 'mvoe RightArmUp'; did you mean 'move RightArmUp'? type ? for the list")
    p.sendline("?")
    p.expect_exact("Confirm(ContinuePlaying)")
    act, multiline = first, True
    while True:
        acts.append(act)
        answer = child.reply(act)
        if multiline and answer.endswith("your turn"):  # one act per line, ended by an empty line
            for part in answer.split(", "):
                p.sendline(part + ",")
            p.sendline("")
            multiline = False
        else:
            p.sendline(answer)
        i = p.expect([ROBOT, GOAL, CUT])
        assert i != 2, f"cut at the turn limit after {acts}"
        if i == 1:
            break
        act = p.match.group(1)
        assert len(acts) < 80
    form, turns, reward = p.match.group(1), int(p.match.group(2)), float(p.match.group(3))
    p.expect(pexpect.EOF)
    p.close()
    assert p.exitstatus == 0
    assert form == "l27" and turns == len(acts)
    assert acts[-1] == "Provide(GamePerformance)"  # the whole game, not 'maybe another time'
    assert len(child.memory) == 7
    assert reward == -turns  # the turn costs; the points need the simulated child's intentions (docs/runtime.md)
    assert "Traceback" not in p.before


def test_trace_explains_the_form():
    p = spawn("--seed", "4", "--trace")
    p.expect(ROBOT)
    p.sendline("yes")
    p.expect(ROBOT)
    p.sendline("")
    p.expect(ROBOT)
    assert p.match.group(1) == "Request(Movement)"
    p.sendline("move LeftArmUp, your turn")
    p.expect_exact("robot perceived: Move(LeftArmUp) (speech 1.00, gesture 1.00), Provide(YourTurn) (speech 1.00)")
    p.expect(r"· state #(\d+)  form l11  \(Gestures\.sequence=\[LeftArmUp\], Gestures\.score=1\.0\)")
    p.expect(r"· belief heard: 1:LeftArmUp 0\.\d\d  score 0\.\d+")
    p.expect_exact("· acts: Request(RepeatSequence), Move(NodYes) (no policy: the robot picks at random)")
    p.expect(r"· why l11: the most specific form that holds \(coverage [\d.e]+\)")
    p.expect(r"· shadowed: l10 \(coverage [\d.e]+\), l06 \(coverage [\d.e]+\) \(they hold too, but are less specific\)")
    p.expect("you> ")  # Ctrl-D counts at the prompt, as at a terminal
    p.sendeof()
    p.expect("goodbye")
    p.expect(pexpect.EOF)
    p.close()
    assert p.exitstatus == 0


def test_ctrl_d_ends_cleanly():
    p = spawn()
    p.expect("you> ")
    p.sendeof()
    p.expect(r"goodbye: ended after 0 turns, reward so far 0\.0")
    p.expect(pexpect.EOF)
    p.close()
    assert p.exitstatus == 0 and "Traceback" not in p.before


def test_ctrl_c_ends_with_130_and_a_policy_shows_its_values(tmp_path):
    from rdsl.runtime.agent import Settings
    from rdsl.runtime.train import save_policy, train

    g = compile_file(ARM)[0]
    save_policy(tmp_path / "policy.npz", g, train(g, Settings.from_game(g, dialogues=300), seed=0))
    p = spawn("--policy", str(tmp_path / "policy.npz"), "--trace", "--noise")
    p.expect(ROBOT)
    p.sendline("")  # silence after the instructions: the form where the robot must choose
    p.expect("robot perceived: Silence()")
    p.expect(r"· Q: (Apology\(ContinuePlaying\)|Acknowledgement\(NoPlay\)) -?\d+\.\d\d")
    p.expect("you> ")
    p.sendintr()
    p.expect("interrupted: goodbye")
    p.expect(pexpect.EOF)
    p.close()
    assert p.exitstatus == 130 and "Traceback" not in p.before


def test_noise_passes_the_acts_through_the_channels():
    p = spawn("--noise", "--seed", "2", "--json", timeout=20)
    p.expect('"robot": "Provide\\(GameInstructions\\)"')
    p.sendline("yes")
    p.expect(r'"said": \["Confirm\(ContinuePlaying\)"\], "perceived": \[[^]]*\], '
             r'"recognitions": \[\{"channel": "speech"')
    p.expect("you> ")
    p.sendeof()
    p.expect('"end": "eof"')
    p.expect(pexpect.EOF)
    p.close()
    assert p.exitstatus == 0


# ------------------------------------------------------------------ the parts, in process
@pytest.fixture(scope="module")
def matcher():
    m = game("arm").model
    env = DialogueEnv(game("arm"))
    env.reset(0)
    from rdsl.runtime.simulate import utterance

    return Matcher.build([a.label for a in m.user_acts], [a.name for a in m.user_acts], [a.args for a in m.user_acts],
                         [utterance(env, "user", i) for i in range(len(m.user_acts))])


def test_words_numbers_and_prefixes(matcher):
    g = game("arm")
    u = lambda label: user_act(g, label)  # noqa: E731
    assert matcher.line("move RightArmUp, move LeftArmUp, your turn") == [u("Move(RightArmUp)"), u("Move(LeftArmUp)"),
                                                                           u("Provide(YourTurn)")]
    assert matcher.line("YES") == [u("Confirm(ContinuePlaying)")]
    assert matcher.line("Move(RightArmDown); right arm up") == [u("Move(RightArmDown)"), u("Move(RightArmUp)")]
    assert matcher.line("RightArmUp, your t") == [u("Move(RightArmUp)"), u("Provide(YourTurn)")]
    assert matcher.line("1 1 3, repeat") == [0, 0, 2, u("Request(RepeatSequence)")]
    assert matcher.line("") == []
    for bad, message in [("mvoe", "unknown act 'mvoe'; did you mean 'move'? type ? for the list"),
                         ("move right", "'move right' is ambiguous: Move(RightArmUp), Move(RightArmDown)"),
                         ("99", "no act number 99"), ("zzz", "unknown act 'zzz'; type ? for the list")]:
        with pytest.raises(InputError) as e:
            matcher.line(bad)
        assert str(e.value).startswith(message)


def test_step_takes_the_users_acts_and_exact_perception():
    g = game("arm")
    env = DialogueEnv(g, noise=False)
    env.reset(1)
    env.step(sys_act(g, "Provide(GameInstructions)"), user_acts=[user_act(g, "Confirm(ContinuePlaying)")])
    rec = env.history[-1]
    assert rec.said == rec.perceived == [user_act(g, "Confirm(ContinuePlaying)")]
    assert [r.confidence for r in rec.recognitions] == [1.0]
    assert g.form_names[env.form] == "l05"
    with pytest.raises(ValueError):
        env.step(sys_act(g, "Acknowledgement(Play)"), user_acts=[len(g.user_acts)])
    env.step(sys_act(g, "Acknowledgement(Play)"), user_acts=[])  # nothing said: the game's silence
    assert env.history[-1].perceived == [user_act(g, "Silence()")]


def test_an_unknown_line_is_repeated_cut_and_printable():
    m = game("arm").model
    acts = m.user_acts
    matcher = Matcher.build([a.label for a in acts], [a.name for a in acts], [a.args for a in acts],
                            [a.template or "" for a in acts])
    pasted = "\x1b]0;owned\x07" + "jump " * 20_000  # a pasted page, with a terminal title escape
    with pytest.raises(InputError) as e:
        matcher.act(pasted)
    message = str(e.value)
    assert len(message) < 200 and "\x1b" not in message and "\x07" not in message
    assert message.startswith("unknown act '") and "…'" in message
