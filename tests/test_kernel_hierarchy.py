"""The compiled backend on a game with sub-games (docs/design/hierarchy.md §5.1, K3).

The root's kernel calls each child's own kernel for one dialogue at an invoking act. The reference is the
interpreter's HSMQ run (rdsl.runtime.hsmq.train_hierarchy over HierarchyEnv), and §3.5's hand numbers.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from rdsl.compiler.compile import compile_file
from rdsl.runtime.agent import Settings
from rdsl.runtime.hsmq import train_hierarchy
from rdsl.runtime.train import write_outputs

pytest.importorskip("numba")
ROOT = Path(__file__).resolve().parent.parent
H_ROOT = ROOT / "tests" / "games" / "h_root.rdl"
OUTPUTS = ("policy.npz", "curve.csv", "summary.json", "policy_usage.npz")


@pytest.fixture(scope="module")
def h_root():
    return compile_file(H_ROOT)[0]


@pytest.fixture(scope="module")
def kernel(h_root):
    from rdsl.runtime.native.kernel import load

    return load(h_root)


def test_two_sessions_give_the_design_s_hand_numbers(h_root, kernel):
    """§3.5: Q_r(s0, Play) 1.885 then 3.192, Q_r(s1, Close) 1.0 then 1.5, Q_c(c_start, Long) 1.25 then 1.875."""
    one = kernel.sessions(Settings.from_game(h_root, dialogues=1), 0)
    assert one.rewards.tolist() == [7.0] and one.turns.tolist() == [4] and one.goals.tolist() == [True]
    assert one.agents[0].q == {0: [1.8849999999999998, 0.0], 1: [1.0, 0.0]}
    assert one.agents[1].q == {0: [1.25, 0.0]}
    two = kernel.sessions(Settings.from_game(h_root, dialogues=2), 0)
    assert two.agents[0].q == {0: [3.1919999999999997, 0.0], 1: [1.5, 0.0]}
    assert two.agents[1].q == {0: [1.875, 0.0]} and two.episodes == [2, 2]


def _same(a, b, tmp_path: Path, game) -> None:
    assert a.rewards.tolist() == b.rewards.tolist() and a.turns.tolist() == b.turns.tolist()
    assert a.goals.tolist() == b.goals.tolist()
    assert {k: v.q for k, v in a.agents.items()} == {k: v.q for k, v in b.agents.items()}
    assert a.episodes == b.episodes and a.agent_rewards == b.agent_rewards
    assert {k: v.tolist() for k, v in a.by_agent.items()} == {k: v.tolist() for k, v in b.by_agent.items()}
    for label, t in a.traces.items():
        u = b.traces[label]
        assert (t.states.tolist(), t.codes.tolist(), t.ends.tolist()) == (u.states.tolist(), u.codes.tolist(),
                                                                          u.ends.tolist()), label
    assert [d.state() for d in a.streams] == [d.state() for d in b.streams]
    write_outputs(tmp_path / "interp", game, a, window=50)
    write_outputs(tmp_path / "compiled", game, b, window=50)
    for name in OUTPUTS:
        assert (tmp_path / "interp" / name).read_bytes() == (tmp_path / "compiled" / name).read_bytes(), name


def test_the_kernel_trains_the_interpreter_s_bytes(h_root, kernel, tmp_path):
    settings = Settings.from_game(h_root, dialogues=300, epsilon=0.5)  # exploring: both acts at both levels
    a = train_hierarchy(h_root, settings, seed=4)
    b = kernel.train(settings, seed=4)
    _same(a, b, tmp_path, h_root)
    assert 0 < a.episodes["h_child"] < 300 and 0.0 not in a.agents["h_root"].q[0]  # Play and Skip both taken


def test_editing_a_child_gives_the_root_a_new_kernel(tmp_path):
    """Design R11: the children's keys are in the root's text, so a stale child kernel is never linked."""
    from rdsl.runtime.native.kernel import load

    for name in ("h_root.rdl", "h_child.rdl"):
        (tmp_path / name).write_text((ROOT / "tests" / "games" / name).read_text())
    first = load(compile_file(tmp_path / "h_root.rdl")[0])
    child = tmp_path / "h_child.rdl"
    child.write_text(child.read_text().replace("on system Short() 2", "on system Short() 3"))
    second = load(compile_file(tmp_path / "h_root.rdl")[0])
    assert first.children[0].folder != second.children[0].folder
    assert first.folder != second.folder
    assert second.children[0].module.__name__ in (second.folder / "kernel.py").read_text()
    assert first.children[0].module.__name__ not in (second.folder / "kernel.py").read_text()


def test_an_error_in_a_child_names_the_child(tmp_path):
    """A GameRuntimeError inside an invoked dialogue is the child's, as the interpreter reports it."""
    from rdsl.runtime.evaluate import GameRuntimeError
    from rdsl.runtime.native.kernel import load

    (tmp_path / "h_root.rdl").write_text(H_ROOT.read_text())
    (tmp_path / "h_child.rdl").write_text((ROOT / "tests" / "games" / "h_child.rdl").read_text().replace(
        "on system Finish() { Step := done }", "on system Finish() { Step := done  bonus_seen := 1 / (bonus - 2) }")
        .replace("param bonus: 0 .. 5 = 0", "param bonus: 0 .. 5 = 0\nvar bonus_seen: 0 .. 1 = 0"))
    game = compile_file(tmp_path / "h_root.rdl")[0]
    settings = Settings.from_game(game, dialogues=5)
    with pytest.raises(GameRuntimeError) as interp:
        train_hierarchy(game, settings, seed=0)
    with pytest.raises(GameRuntimeError) as compiled:
        load(game).train(settings, seed=0)
    assert str(compiled.value) == str(interp.value) and "division by zero" in str(compiled.value)
    assert compiled.value.span == interp.value.span
    assert (compiled.value.dialogue, compiled.value.turn) == (interp.value.dialogue, interp.value.turn)


def _with_baselines(tmp_path: Path):
    """h_root with two baselines, `careful` (the first) and `other`."""
    (tmp_path / "h_child.rdl").write_text((ROOT / "tests" / "games" / "h_child.rdl").read_text())
    (tmp_path / "h_root.rdl").write_text(H_ROOT.read_text().replace("reward {", (
        "baseline careful {\n    Play() when h_child.turns == 0\n    Stay() when h_child.ended == goal\n}\n"
        "baseline other { Skip() }\nreward {")))
    return compile_file(tmp_path / "h_root.rdl")[0]


def test_a_fixed_root_follows_its_baseline_as_the_interpreter_does(tmp_path):
    """Mode fixed: the root takes its baseline's acts (guards read lazily, patterns in act order, else the first
    allowed act), draws and learns nothing, while the child learns."""
    from rdsl.runtime.native import hierarchy_kernel_for

    game = _with_baselines(tmp_path)
    assert hierarchy_kernel_for(game, "fixed")[0] is None  # a fixed run says which baseline it follows
    kernel, why = hierarchy_kernel_for(game, "fixed", baseline=None)
    assert kernel is not None, why
    settings = Settings.from_game(game, dialogues=200)
    n_acts = game.mask.shape[1]  # Play, Skip, Close, Stay; forms r_open 0, r_played 1
    # careful: Play, then Stay (the child reached its goal); other: Skip, then Close (the first allowed act)
    for name, acts in ((None, {0 * n_acts + 0, 1 * n_acts + 3}), ("other", {0 * n_acts + 1, 1 * n_acts + 2})):
        a = train_hierarchy(game, settings, seed=1, mode="fixed", baseline=name)
        b = kernel.train(settings, seed=1, mode="fixed", baseline=name)
        assert a.mode == b.mode == f"fixed:{name or 'careful'}"
        _same(a, b, tmp_path / (name or "first"), game)
        assert set(b.traces["h_root"].codes.tolist()) == acts


def test_train_runs_a_named_baseline_on_the_kernel(tmp_path, monkeypatch):
    """`rdsl train --mode fixed --baseline NAME` on the compiled backend: train() hands the name to the kernel,
    which follows that baseline (not the first), with the interpreter's bytes."""
    import rdsl.runtime.hsmq as hsmq
    from rdsl.runtime.train import train

    game = _with_baselines(tmp_path)  # the game of the test above: its kernel is cached
    settings = Settings.from_game(game, dialogues=100)
    a = train(game, settings, seed=2, backend="interp", mode="fixed", baseline="other")

    def refuse(*args, **kwargs):
        raise AssertionError("the interpreter ran a fixed root the kernel can run")

    monkeypatch.setattr(hsmq, "train_hierarchy", refuse)
    b = train(game, settings, seed=2, backend="compiled", mode="fixed", baseline="other")
    assert a.mode == b.mode == "fixed:other"
    _same(a, b, tmp_path, game)
