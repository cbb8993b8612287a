"""`confidence()` in `on user` rules is the perceived act's recognition confidence."""

import pytest

from rdsl.compiler.compile import compile_file
from rdsl.diagnostics import RdslError
from rdsl.runtime.env import DialogueEnv

GAME = """
game conf
predicate Heard = {nothing, sure, unsure}
a := Heard(nothing)
b := Heard(sure)
c := Heard(unsure)
goal b
system Ask() "What?"
user Say() "Hi."
user Quiet()
allow a, c: Ask()
user model { coherence 1  respond Ask() { say SAID } }
channel speech { error 0  confidence Fixed(CONF) right, Fixed(CONF) wrong  carries Say() }
on user Say() | Quiet() { Heard := if confidence() > 0.5 then sure else unsure }
"""


def run(tmp_path, conf: float, said: str = "Say()"):
    f = tmp_path / "conf.rdl"
    f.write_text(GAME.replace("CONF", str(conf)).replace("SAID", said))
    game, _, _ = compile_file(f)
    env = DialogueEnv(game)
    env.reset(0)
    env.step(0)
    return game.model.forms[env.form].name, env.done


@pytest.mark.parametrize("conf, form, done", [(0.9, "b", True), (0.4, "c", False)])
def test_confidence_decides(tmp_path, conf, form, done):
    assert run(tmp_path, conf) == (form, done)


def test_an_act_no_channel_carries_has_confidence_one(tmp_path):
    assert run(tmp_path, 0.1, said="Quiet()") == ("b", True)


def test_confidence_takes_no_arguments(tmp_path):
    f = tmp_path / "bad.rdl"
    f.write_text(GAME.replace("CONF", "0.5").replace("SAID", "Say()").replace("confidence()", "confidence(1)"))
    with pytest.raises(RdslError) as e:
        compile_file(f)
    assert "confidence() takes 0 argument(s), not 1" in e.value.diagnostics[0].message
