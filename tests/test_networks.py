"""Tests for rdsl.compiler.networks: checks, pgmpy reference, fast inference, templates."""

from __future__ import annotations

import subprocess
import sys
import warnings

import numpy as np
import pytest

from rdsl.compiler.networks import (
    CompiledNetwork,
    NetworkError,
    NetworkSpec,
    NodeSpec,
    chain,
    check_network,
    confusion_cpt,
    to_pgmpy,
    validate_with_pgmpy,
    virtual_evidence,
)

MOVES = ("Nothing", "LeftArmUp", "LeftArmDown", "RightArmUp", "RightArmDown")
TOL = 1e-9


def slot_network(prior=None) -> NetworkSpec:
    """Fig. 3, one movement slot: hidden Move, noisy Speech (0.8) and Gesture (0.7)."""
    prior = np.full((5, 1), 0.2) if prior is None else np.asarray(prior, float).reshape(5, 1)
    return NetworkSpec(
        "slot",
        (
            NodeSpec("Move", MOVES, (), prior),
            NodeSpec("Speech", MOVES, ("Move",), confusion_cpt(5, 0.8)),
            NodeSpec("Gesture", MOVES, ("Move",), confusion_cpt(5, 0.7)),
        ),
    )


def transition_matrix() -> np.ndarray:
    """p(Move[i] | Move[i-1]): repeating the previous movement is less likely."""
    t = np.full((5, 5), 0.8 / 4)
    np.fill_diagonal(t, 0.2)
    return t


def chain7() -> NetworkSpec:
    prior = np.array([0.1, 0.3, 0.2, 0.25, 0.15])
    return chain(slot_network(prior), 7, {"Move": "Move"}, {"Move": transition_matrix()})


# --------------------------------------------------------------------------- pgmpy reference


@pytest.fixture(scope="module")
def pgmpy_inference():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from pgmpy.factors.discrete import TabularCPD
        from pgmpy.inference import BeliefPropagation, VariableElimination
    return TabularCPD, VariableElimination, BeliefPropagation


def pgmpy_posteriors(spec, query, likelihoods, pgmpy_inference):
    """(VE, BP) posteriors of ``query`` from pgmpy, virtual evidence as TabularCPDs.

    pgmpy's query() adds the virtual-evidence nodes to the inference object's model in
    place, so each query gets a fresh inference object.  pgmpy needs entries in [0, 1]."""
    TabularCPD, VariableElimination, BeliefPropagation = pgmpy_inference
    model = to_pgmpy(spec)
    states = {n.name: list(n.states) for n in spec.nodes}
    out = []
    for algo in (VariableElimination, BeliefPropagation):
        vev = [
            TabularCPD(nm, len(lik), np.asarray(lik).reshape(-1, 1), state_names={nm: states[nm]})
            for nm, lik in likelihoods.items()
        ]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            inf = algo(model.copy())
            kwargs = {"show_progress": False} if algo is VariableElimination else {}
            res = inf.query([query], virtual_evidence=vev or None, **kwargs)
        assert list(res.state_names[query]) == states[query]
        out.append(np.asarray(res.values, dtype=float))
    return out


def assert_matches_pgmpy(spec, likelihoods, pgmpy_inference, queries=None):
    net = CompiledNetwork.from_spec(spec)
    every = net.posterior_all(likelihoods)
    for q in queries or [n.name for n in spec.nodes]:
        ours = net.posterior(q, likelihoods)
        ve, bp = pgmpy_posteriors(spec, q, likelihoods, pgmpy_inference)
        np.testing.assert_allclose(ours, ve, rtol=0, atol=TOL, err_msg=f"VE, query {q}")
        np.testing.assert_allclose(ours, bp, rtol=0, atol=TOL, err_msg=f"BP, query {q}")
        np.testing.assert_allclose(every[q], ve, rtol=0, atol=TOL, err_msg=f"posterior_all, query {q}")


def test_slot_network_matches_pgmpy(pgmpy_inference):
    spec = slot_network()
    lik = {"Speech": virtual_evidence(5, 1, 0.6), "Gesture": virtual_evidence(5, 2, 0.9)}
    assert_matches_pgmpy(spec, lik, pgmpy_inference)
    # The two channels disagree; gesture is the more confident report, so it wins.
    post = CompiledNetwork.from_spec(spec).posterior("Move", lik)
    assert post.argmax() == 2


def test_slot_network_hard_and_partial_evidence(pgmpy_inference):
    spec = slot_network([0.4, 0.15, 0.15, 0.15, 0.15])
    hard = np.eye(5)[3]
    for lik in (
        {"Speech": hard},
        {"Gesture": virtual_evidence(5, 4, 0.55)},
        {"Move": virtual_evidence(5, 0, 0.3), "Speech": hard},
        {},
    ):
        assert_matches_pgmpy(spec, lik, pgmpy_inference)


def test_seven_slot_chain_matches_pgmpy(pgmpy_inference):
    spec = chain7()
    rng = np.random.default_rng(7)
    lik = {
        f"{obs}[{i}]": virtual_evidence(5, int(rng.integers(5)), float(rng.uniform(0.2, 1.0)))
        for i in range(7)
        for obs in ("Speech", "Gesture")
        if rng.random() < 0.8
    }
    assert_matches_pgmpy(spec, lik, pgmpy_inference, queries=[f"Move[{i}]" for i in range(7)] + ["Speech[3]"])


def random_network(rng: np.random.Generator, name: str) -> NetworkSpec:
    n = int(rng.integers(2, 7))
    cards = [int(rng.integers(2, 5)) for _ in range(n)]
    names = [f"X{i}" for i in range(n)]
    nodes = []
    for i in range(n):
        # At least one parent after the first node: pgmpy's BeliefPropagation needs a
        # connected graph (its junction tree fails on disconnected ones).
        k = int(rng.integers(1, min(i, 3) + 1)) if i else 0
        parents = tuple(names[j] for j in sorted(rng.choice(i, size=k, replace=False))) if k else ()
        cols = int(np.prod([cards[names.index(p)] for p in parents])) if parents else 1
        cpt = rng.dirichlet(np.full(cards[i], 0.7), size=cols).T
        states = tuple(f"s{j}" for j in range(cards[i]))
        nodes.append(NodeSpec(names[i], states, parents, cpt))
    order = rng.permutation(n)  # specs list nodes in any order
    return NetworkSpec(name, tuple(nodes[i] for i in order))


@pytest.mark.parametrize("seed", range(40))
def test_random_dags_match_pgmpy(seed, pgmpy_inference):
    rng = np.random.default_rng(1000 + seed)
    spec = random_network(rng, f"random{seed}")
    assert check_network(spec) == []
    lik = {}
    for node in spec.nodes:
        u = rng.random()
        if u < 0.25:
            lik[node.name] = np.eye(node.cardinality)[rng.integers(node.cardinality)]
        elif u < 0.6:
            lik[node.name] = rng.uniform(0.0, 1.0, node.cardinality)
    assert_matches_pgmpy(spec, lik, pgmpy_inference)


# --------------------------------------------------------------------------- inference details


def test_posterior_against_brute_force_joint():
    rng = np.random.default_rng(3)
    for _ in range(20):
        spec = random_network(rng, "brute")
        net = CompiledNetwork.from_spec(spec)
        # The joint from the CPT definition p(Y) = prod p(Y_j | pa(Y_j)), by enumeration.
        letters = {nm: chr(97 + k) for k, nm in enumerate(net.names)}
        subs = ",".join(letters[nm] + "".join(letters[p] for p in net.parents[nm]) for nm in net.names)
        joint = np.einsum(subs + "->" + "".join(letters[nm] for nm in net.names), *net.factors)
        lik = {nm: rng.uniform(0.1, 1.0, net.cards[nm]) for nm in net.names if rng.random() < 0.5}
        for k, nm in enumerate(net.names):
            weighted = joint.copy()
            for e, vec in lik.items():
                shape = [1] * joint.ndim
                shape[net.index[e]] = -1
                weighted = weighted * vec.reshape(shape)
            expect = weighted.sum(axis=tuple(a for a in range(joint.ndim) if a != k))
            np.testing.assert_allclose(net.posterior(nm, lik), expect / expect.sum(), atol=TOL)
        np.testing.assert_allclose(net.joint(lik), weighted / weighted.sum(), atol=TOL)


def test_factors_and_topological_order():
    spec = NetworkSpec("t", (
        NodeSpec("C", ("c0", "c1"), ("A", "B"),
                 np.array([[0.1, 0.2, 0.3, 0.4, 0.5, 0.6], [0.9, 0.8, 0.7, 0.6, 0.5, 0.4]])),
        NodeSpec("B", ("b0", "b1", "b2"), ("A",), np.array([[0.2, 0.5], [0.3, 0.25], [0.5, 0.25]])),
        NodeSpec("A", ("a0", "a1"), (), np.array([[0.6], [0.4]])),
    ))
    net = CompiledNetwork.from_spec(spec)
    assert net.names == ("A", "B", "C")
    f = net.factors[net.index["C"]]
    assert f.shape == (2, 2, 3)
    # TabularCPD layout: column index = a * 3 + b (last parent fastest).
    assert f[0, 1, 2] == 0.6 and f[1, 0, 1] == 0.8
    assert not f.flags.writeable


def test_plans_are_cached_and_results_fresh():
    net = CompiledNetwork.from_spec(slot_network())
    lik = {"Speech": virtual_evidence(5, 0, 0.9)}
    a = net.posterior("Move", lik)
    assert len(net._plans) == 1
    a[:] = 0  # mutating a result must not corrupt the next one
    b = net.posterior("Move", {"Speech": virtual_evidence(5, 0, 0.9)})
    assert len(net._plans) == 1
    assert b.sum() == pytest.approx(1.0) and b.argmax() == 0
    assert lik["Speech"][0] == 0.9  # inputs untouched


def test_prior_query_without_evidence_is_constant():
    net = CompiledNetwork.from_spec(chain7())
    p = net.posterior("Move[2]", {})
    t = transition_matrix()
    expect = t @ (t @ np.array([0.1, 0.3, 0.2, 0.25, 0.15]))
    np.testing.assert_allclose(p, expect, atol=TOL)


def test_impossible_evidence_raises():
    spec = NetworkSpec("hard", (
        NodeSpec("A", ("a0", "a1"), (), np.array([[1.0], [0.0]])),
        NodeSpec("B", ("b0", "b1"), ("A",), np.array([[1.0, 0.5], [0.0, 0.5]])),
    ))
    net = CompiledNetwork.from_spec(spec)
    with pytest.raises(NetworkError, match="probability 0"):
        net.posterior("A", {"B": np.array([0.0, 1.0])})
    with pytest.raises(NetworkError, match="probability 0"):
        net.posterior("A", {"B": np.zeros(2)})


def test_bad_likelihoods_raise():
    net = CompiledNetwork.from_spec(slot_network())
    with pytest.raises(NetworkError, match=r"likelihood for 'Speech' has shape \(4,\), expected \(5,\)"):
        net.posterior("Move", {"Speech": np.ones(4)})
    with pytest.raises(NetworkError, match="shape"):
        net.posterior("Move", {"Speech": np.ones(1)})  # would broadcast silently in einsum
    with pytest.raises(NetworkError, match="shape"):
        net.posterior("Move", {"Speech": np.ones((5, 5))})
    with pytest.raises(NetworkError, match="no node 'Nope'"):
        net.posterior("Move", {"Nope": np.ones(5)})
    with pytest.raises(NetworkError, match="no node 'Nope'"):
        net.posterior("Nope", {})
    with pytest.raises(NetworkError, match="non-negative"):
        net.check_likelihoods({"Speech": -np.ones(5)})
    # Lists are accepted as likelihoods.
    np.testing.assert_allclose(
        net.posterior("Move", {"Speech": [0.1, 0.9, 0.1, 0.1, 0.1]}),
        net.posterior("Move", {"Speech": np.array([0.1, 0.9, 0.1, 0.1, 0.1])}),
    )


def test_from_spec_rejects_bad_network():
    spec = NetworkSpec("bad", (NodeSpec("A", ("x", "y"), ("Z",), np.ones((2, 1))),))
    with pytest.raises(NetworkError, match="unknown parent 'Z'"):
        CompiledNetwork.from_spec(spec)


# --------------------------------------------------------------------------- check_network


def good_pair(cpt_b=None) -> list[NodeSpec]:
    return [
        NodeSpec("A", ("a0", "a1"), (), np.array([[0.3], [0.7]])),
        NodeSpec("B", ("b0", "b1", "b2"), ("A",),
                 np.array([[0.2, 0.5], [0.3, 0.25], [0.5, 0.25]]) if cpt_b is None else cpt_b),
    ]


def test_check_accepts_good_networks():
    assert check_network(NetworkSpec("ok", tuple(good_pair()))) == []
    assert check_network(slot_network()) == []
    assert check_network(chain7()) == []


def test_check_unknown_parent():
    spec = NetworkSpec("n", (NodeSpec("A", ("x", "y"), ("Ghost",), np.ones((2, 1)) / 2),))
    (msg,) = check_network(spec)
    assert "network 'n'" in msg and "node 'A'" in msg and "unknown parent 'Ghost'" in msg


def test_check_duplicate_node():
    nodes = good_pair() + [NodeSpec("A", ("a0", "a1"), (), np.array([[0.5], [0.5]]))]
    msgs = check_network(NetworkSpec("n", tuple(nodes)))
    assert msgs == ["network 'n': duplicate node 'A' (defined 2 times)"]


def test_check_cycle_is_named():
    nodes = (
        NodeSpec("A", ("a0", "a1"), ("B",), np.full((2, 2), 0.5)),
        NodeSpec("B", ("b0", "b1"), ("A",), np.full((2, 2), 0.5)),
        NodeSpec("C", ("c0", "c1"), ("A",), np.full((2, 2), 0.5)),
    )
    assert check_network(NetworkSpec("n", nodes)) == ["network 'n': cycle A -> B -> A"]
    longer = (
        NodeSpec("P", ("0", "1"), ("R",), np.full((2, 2), 0.5)),
        NodeSpec("Q", ("0", "1"), ("P",), np.full((2, 2), 0.5)),
        NodeSpec("R", ("0", "1"), ("Q",), np.full((2, 2), 0.5)),
        NodeSpec("S", ("0", "1"), ("S",), np.full((2, 2), 0.5)),
    )
    assert sorted(check_network(NetworkSpec("m", longer))) == [
        "network 'm': cycle P -> Q -> R -> P",
        "network 'm': cycle S -> S",
    ]


def test_check_cpt_shape():
    (msg,) = check_network(NetworkSpec("n", tuple(good_pair(np.full((3, 3), 1 / 3)))))
    assert "node 'B'" in msg and "shape (3, 3)" in msg and "expected (3, 2)" in msg and "A:2" in msg
    root = NetworkSpec("r", (NodeSpec("A", ("a0", "a1"), (), np.array([0.5, 0.5])),))
    (msg,) = check_network(root)
    assert "shape (2,)" in msg and "expected (2, 1)" in msg


def test_check_column_sum_names_parent_values():
    bad = np.array([[0.2, 0.5], [0.3, 0.25], [0.5, 0.2]])  # column A=a1 sums to 0.95
    (msg,) = check_network(NetworkSpec("n", tuple(good_pair(bad))))
    assert "node 'B'" in msg and "A=a1 sums to 0.95" in msg and "A=a0" not in msg
    # Two parents: the message names both values.
    nodes = (
        NodeSpec("X", ("x0", "x1"), (), np.array([[0.5], [0.5]])),
        NodeSpec("Y", ("y0", "y1"), (), np.array([[0.5], [0.5]])),
        NodeSpec("Z", ("z0", "z1"), ("X", "Y"), np.array([[0.5, 0.5, 0.5, 0.5], [0.5, 0.5, 0.5 + 1e-6, 0.5]])),
    )
    (msg,) = check_network(NetworkSpec("n", nodes))
    assert "X=x1, Y=y0" in msg
    # Within 1e-9 is fine.
    nodes = nodes[:2] + (NodeSpec("Z", ("z0", "z1"), ("X", "Y"), np.array([[0.5] * 4, [0.5 + 1e-12] * 4])),)
    assert check_network(NetworkSpec("n", nodes)) == []
    (msg,) = check_network(NetworkSpec("r", (NodeSpec("A", ("a", "b"), (), np.array([[0.3], [0.3]])),)))
    assert "its prior sums to 0.6" in msg


def test_check_probability_out_of_range():
    bad = np.array([[1.2, 0.5], [-0.2, 0.25], [0.0, 0.25]])  # sums to 1 but not a distribution
    msgs = check_network(NetworkSpec("n", tuple(good_pair(bad))))
    assert len(msgs) == 1
    assert "outside [0, 1]" in msgs[0] and "p(B=b0) = 1.2" in msgs[0] and "p(B=b1) = -0.2" in msgs[0]
    assert "A=a0" in msgs[0]
    nan = np.array([[np.nan, 0.5], [0.5, 0.25], [0.5, 0.25]])
    (msg,) = check_network(NetworkSpec("n", tuple(good_pair(nan))))
    assert "outside [0, 1]" in msg and "nan" in msg


def test_check_states_and_repeated_parents():
    spec = NetworkSpec("n", (
        NodeSpec("A", ("x", "x"), (), np.array([[0.5], [0.5]])),
        NodeSpec("B", ("u", "v"), ("A", "A"), np.full((2, 4), 0.5)),
    ))
    msgs = check_network(spec)
    assert any("node 'A' lists state 'x' more than once" in m for m in msgs)
    assert any("node 'B' lists parent 'A' more than once" in m for m in msgs)


# --------------------------------------------------------------------------- pgmpy validation


def test_validate_with_pgmpy_accepts_good_networks():
    validate_with_pgmpy(slot_network())
    validate_with_pgmpy(chain7())
    model = to_pgmpy(slot_network())
    assert set(model.nodes()) == {"Move", "Speech", "Gesture"}
    cpd = model.get_cpds("Speech")
    assert cpd.state_names["Move"] == list(MOVES)
    np.testing.assert_array_equal(cpd.get_values(), confusion_cpt(5, 0.8))


def test_validate_with_pgmpy_rejects_bad_networks():
    bad = np.array([[0.1, 0.5], [0.1, 0.25], [0.3, 0.25]])  # column A=a0 sums to 0.5
    with pytest.raises(NetworkError, match="pgmpy rejected network 'n'"):
        validate_with_pgmpy(NetworkSpec("n", tuple(good_pair(bad))))
    with pytest.raises(NetworkError, match="pgmpy could not build network 'n'"):
        validate_with_pgmpy(NetworkSpec("n", tuple(good_pair(np.full((3, 3), 1 / 3)))))
    cyc = (
        NodeSpec("A", ("a0", "a1"), ("B",), np.full((2, 2), 0.5)),
        NodeSpec("B", ("b0", "b1"), ("A",), np.full((2, 2), 0.5)),
    )
    with pytest.raises(NetworkError):
        validate_with_pgmpy(NetworkSpec("n", cyc))


def test_importing_module_does_not_import_pgmpy():
    code = (
        "import sys; import rdsl.compiler.networks as n; "
        "n.CompiledNetwork.from_spec(n.NetworkSpec('x', (n.NodeSpec('A', ('a', 'b'), (), [[0.5], [0.5]]),)))"
        ".posterior('A', {}); "
        "bad = sorted(m for m in sys.modules if m == 'pgmpy' or m.startswith('pgmpy.')); "
        "print(bad); sys.exit(1 if bad else 0)"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stdout + proc.stderr


# --------------------------------------------------------------------------- helpers and data


def test_confusion_cpt():
    c = confusion_cpt(5, 0.8)
    assert c.shape == (5, 5)
    np.testing.assert_allclose(np.diag(c), 0.8)
    np.testing.assert_allclose(c[0, 1:], 0.05)
    np.testing.assert_allclose(c.sum(axis=0), 1.0)
    np.testing.assert_array_equal(confusion_cpt(1, 0.3), [[1.0]])
    with pytest.raises(ValueError):
        confusion_cpt(3, 1.5)


def test_virtual_evidence():
    v = virtual_evidence(5, 2, 0.6)
    np.testing.assert_allclose(v, [0.1, 0.1, 0.6, 0.1, 0.1])
    np.testing.assert_array_equal(virtual_evidence(4, 1, 1.0), [0, 1, 0, 0])
    # confidence 1/n carries no information: the posterior equals the prior.
    net = CompiledNetwork.from_spec(slot_network([0.4, 0.15, 0.15, 0.15, 0.15]))
    np.testing.assert_allclose(
        net.posterior("Move", {"Speech": virtual_evidence(5, 3, 0.2)}), net.posterior("Move", {}), atol=TOL
    )
    with pytest.raises(ValueError):
        virtual_evidence(5, 5, 0.5)
    with pytest.raises(ValueError):
        virtual_evidence(5, 0, -0.1)


def test_chain_structure():
    spec = chain7()
    assert spec.name == "slot[7]"
    assert len(spec.nodes) == 21
    assert spec.node("Move[0]").parents == ()
    assert spec.node("Move[3]").parents == ("Move[2]",)
    assert spec.node("Speech[3]").parents == ("Move[3]",)
    np.testing.assert_array_equal(spec.node("Move[3]").cpt, transition_matrix())
    np.testing.assert_array_equal(spec.node("Gesture[6]").cpt, confusion_cpt(5, 0.7))


def test_chain_extra_parent_comes_first():
    template = NetworkSpec("t", (
        NodeSpec("A", ("a0", "a1"), (), np.array([[0.5], [0.5]])),
        NodeSpec("B", ("b0", "b1", "b2"), ("A",), np.full((3, 2), 1 / 3)),
    ))
    trans = np.random.default_rng(0).dirichlet(np.ones(3), size=6).T  # (B, B_prev x A)
    spec = chain(template, 3, {"B": "B"}, {"B": trans}, name="c")
    assert spec.name == "c"
    assert spec.node("B[2]").parents == ("B[1]", "A[2]")
    assert check_network(spec) == []
    with pytest.raises(NetworkError, match=r"shape \(3, 3\), expected \(3, 6\)"):
        chain(template, 3, {"B": "B"}, {"B": np.full((3, 3), 1 / 3)})
    with pytest.raises(NetworkError, match="unknown"):
        chain(template, 3, {"C": "B"}, {"C": trans})
    with pytest.raises(NetworkError, match="no transition"):
        chain(template, 3, {"B": "A"}, {})


def test_specs_are_frozen_values():
    a = NodeSpec("A", ["x", "y"], [], [[0.5], [0.5]])
    b = NodeSpec("A", ("x", "y"), (), np.array([[0.5], [0.5]]))
    assert a == b and hash(a) == hash(b)
    assert a.states == ("x", "y") and a.cpt.dtype == np.float64
    assert a != NodeSpec("A", ("x", "y"), (), np.array([[0.4], [0.6]]))
    with pytest.raises(ValueError):
        a.cpt[0, 0] = 1.0
    src = np.array([[0.5], [0.5]])
    NodeSpec("A", ("x", "y"), (), src)
    src[0, 0] = 0.25  # the spec copied its input; the caller's array stays writable
    assert NetworkSpec("n", [a]) == NetworkSpec("n", (b,))
    assert hash(NetworkSpec("n", [a])) == hash(NetworkSpec("n", (b,)))


def test_disconnected_components():
    spec = NetworkSpec("two", (
        NodeSpec("A", ("a0", "a1"), (), np.array([[0.3], [0.7]])),
        NodeSpec("B", ("b0", "b1"), ("A",), np.array([[0.9, 0.2], [0.1, 0.8]])),
        NodeSpec("C", ("c0", "c1"), (), np.array([[1.0], [0.0]])),
    ))
    net = CompiledNetwork.from_spec(spec)
    np.testing.assert_allclose(net.posterior("A", {"C": np.array([0.5, 1.0])}), [0.3, 0.7], atol=TOL)
    post = net.posterior("A", {"B": np.array([1.0, 0.0]), "C": np.array([0.5, 1.0])})
    np.testing.assert_allclose(post, np.array([0.27, 0.14]) / 0.41, atol=TOL)
    with pytest.raises(NetworkError, match="probability 0"):  # impossible, even if d-separated
        net.posterior("A", {"C": np.array([0.0, 1.0])})
