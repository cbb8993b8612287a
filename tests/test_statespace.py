"""StateSpace against brute force on tiny spaces, and by arithmetic on the paper-sized one."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from rdsl.compiler.statespace import (
    FieldSpec,
    FormSpec,
    StateSpace,
    StateSpaceError,
    StateSpaceTooLarge,
    _Boxes,
)

# ----------------------------------------------------------------- brute force (test only)


def bf_holds(form: FormSpec, a: tuple[int, ...]) -> bool:
    return any(all(a[f] in vals for f, vals in term) for term in form.terms)


def brute(fields: list[FieldSpec], forms: list[FormSpec]) -> dict:
    assignments = list(itertools.product(*(range(f.size) for f in fields)))
    truth = [[bf_holds(fm, a) for fm in forms] for a in assignments]
    coverage = [sum(t[i] for t in truth) for i in range(len(forms))]
    order = sorted(range(len(forms)), key=lambda i: (coverage[i], i))
    current = [next((i for i in order if t[i]), -1) for t in truth]
    shadowed = tuple(i for i in range(len(forms)) if i not in current)
    ambiguous = []
    for i, j in itertools.combinations(range(len(forms)), 2):
        if coverage[i] != coverage[j]:
            continue
        if any(
            t[i] and t[j] and not any(t[k] for k in range(len(forms)) if coverage[k] < coverage[i])
            for t in truth
        ):
            ambiguous.append((i, j))
    outside = {
        (i, avoid): any(c == i and not t[avoid] for c, t in zip(current, truth))
        for i in range(len(forms))
        for avoid in range(len(forms))
    }
    return dict(
        assignments=assignments,
        coverage=tuple(coverage),
        order=tuple(order),
        current=current,
        shadowed=shadowed,
        ambiguous=tuple(ambiguous),
        outside=outside,
    )


def check_against_brute(fields: list[FieldSpec], forms: list[FormSpec]) -> StateSpace:
    sp = StateSpace.build(fields, forms)
    bf = brute(fields, forms)
    assert sp.propositional == len(bf["assignments"])
    assert sp.coverage == bf["coverage"]
    assert sp.order == bf["order"]
    assert sp.shadowed == bf["shadowed"]
    assert sp.ambiguous == bf["ambiguous"]
    for i in range(len(forms)):
        assert sp.current_outside(i, None) == (i in bf["current"])
        for avoid in range(len(forms)):
            assert sp.current_outside(i, avoid) == bf["outside"][(i, avoid)], (i, avoid)
            example = sp.current_example(i, avoid)
            assert (example is not None) == bf["outside"][(i, avoid)], (i, avoid)
            if example is not None:  # every completion of the example makes i current, outside avoid
                free = [f for f in range(len(fields)) if f not in example]
                for rest in itertools.product(*(range(fields[f].size) for f in free)):
                    a = [0] * len(fields)
                    for f, v in {**example, **dict(zip(free, rest))}.items():
                        a[f] = v
                    k = bf["assignments"].index(tuple(a))
                    assert bf["current"][k] == i and not bf_holds(forms[avoid], tuple(a)), (i, avoid, a)
    for a, cur in zip(bf["assignments"], bf["current"]):
        for i, fm in enumerate(forms):
            assert sp.holds(i, a) == bf_holds(fm, a)
        form, sid = sp.classify(a)
        assert form == cur
        if cur == -1:
            assert sid == -1
        else:
            assert sp.decode(sid) == (cur, tuple(a[b] for b in forms[cur].bound))
    arr = np.array(bf["assignments"], dtype=np.int64)
    forms_v, ids_v = sp.classify_many(arr)
    assert forms_v.tolist() == bf["current"]
    assert ids_v.tolist() == [sp.classify(a)[1] for a in bf["assignments"]]
    return sp


# ----------------------------------------------------------------- tiny hand-written spaces

TINY = [FieldSpec("A", 2), FieldSpec("B", 3), FieldSpec("C", 4)]


def F(name: str, *terms: dict[int, tuple[int, ...]], bound: tuple[int, ...] = ()) -> FormSpec:
    return FormSpec(name, tuple(tuple(sorted(t.items())) for t in terms), bound)


HAND_SETS = {
    "nested": [
        F("top", {}),  # always true
        F("a0", {0: (0,)}, bound=(1,)),
        F("a0b1", {0: (0,), 1: (1,)}, bound=(2,)),
        F("a0b1c23", {0: (0,), 1: (1,), 2: (2, 3)}, bound=(0, 1, 2)),
    ],
    "shadowed by a union": [
        F("x", {0: (0,), 1: (0, 1)}),
        F("y", {0: (1,), 1: (0, 1)}),
        F("b01", {1: (0, 1)}, bound=(2,)),  # = x ∨ y, both smaller: never current
        F("all", {}),
    ],
    "ties": [
        F("c0", {2: (0,)}, bound=(0,)),  # 6 assignments
        F("c1", {2: (1,)}),  # 6, disjoint from c0: fine
        F("a0c01", {0: (0,), 2: (0, 1)}),  # 6, overlaps c0 and c1: ambiguous, and shadowed
        F("twin", {2: (1,)}),  # identical to c1: ambiguous and shadowed
    ],
    "tie hidden by smaller": [
        F("c0", {2: (0,)}),  # 6
        F("a0c0", {0: (0,), 2: (0,)}),  # 3, smaller
        F("a0_or_c0", {0: (0,), 2: (0,)}, {0: (0,), 1: (0,)}),  # 3+4-1 = 6, ties with c0
        F("b0c0", {1: (0,), 2: (0,)}),
    ],
    "overlapping terms, empty sets, repeats": [
        F("dnf", {0: (0,)}, {1: (1, 2)}, {2: (3,)}, bound=(2, 0)),
        F("never", {1: ()}),  # empty allowed set: false
        F("noterms"),  # empty disjunction: false
        F("repeat", {}, bound=(1,)),
        FormSpec("dup field", (((1, (0, 1)), (1, (1, 2)), (2, (0,))),), (0,)),  # B ∈ {1}
    ],
    "all-but sets cut again": [  # top is shadowed; needs "B not in {1,2}" ∩ "B in {0,1}" = {0}
        F("x0", {1: (0, 1), 2: (0, 2)}),
        F("x1", {1: (1, 2)}),
        F("x2", {0: (1,)}),
        F("x3", {0: (0,), 1: (0,)}),
        F("top", {}),
    ],
    "nothing holds somewhere": [
        F("a1", {0: (1,)}, bound=(1, 2)),
        F("b2c3", {1: (2,), 2: (3,)}),
    ],
}


@pytest.mark.parametrize("name", sorted(HAND_SETS))
def test_hand_written_forms_match_brute_force(name: str) -> None:
    check_against_brute(TINY, HAND_SETS[name])


def test_hand_written_expectations() -> None:
    """A few figures spelled out, so a consistent error in brute() would still be caught."""
    sp = StateSpace.build(TINY, HAND_SETS["shadowed by a union"])
    assert sp.coverage == (8, 8, 16, 24)
    assert sp.shadowed == (2,)
    sp = StateSpace.build(TINY, HAND_SETS["ties"])
    assert sp.coverage == (6, 6, 6, 6)
    assert sp.ambiguous == ((0, 2), (1, 2), (1, 3), (2, 3))
    assert sp.shadowed == (2, 3)  # a0c01 lies inside c0 ∨ c1, which come first in order
    sp = StateSpace.build(TINY, HAND_SETS["tie hidden by smaller"])
    assert sp.coverage == (6, 3, 6, 2)
    assert sp.ambiguous == ()  # c0 and a0_or_c0 meet only inside a0c0
    sp = StateSpace.build(TINY, HAND_SETS["overlapping terms, empty sets, repeats"])
    # A=0 or B∈{1,2} or C=3: complement is A=1,B=0,C∈{0,1,2} -> 24-3
    assert sp.coverage[0] == 21
    assert sp.coverage[1:] == (0, 0, 24, 2)  # dup field: B ∈ {0,1} ∩ {1,2}, C = 0
    assert set(sp.shadowed) >= {1, 2}
    assert sp.classify((1, 0, 0)) == (3, sp.encode(3, (0,)))
    assert sp.classify((1, 1, 0)) == (4, sp.encode(4, (1,)))
    sp = StateSpace.build(TINY, HAND_SETS["nothing holds somewhere"])
    assert sp.classify((0, 0, 0)) == (-1, -1)


# ----------------------------------------------------------------- random small forms

field_sizes = st.lists(st.integers(1, 4), min_size=1, max_size=3)


@st.composite
def spaces(draw):
    sizes = draw(field_sizes)
    fields = [FieldSpec(f"f{k}", s) for k, s in enumerate(sizes)]
    n_forms = draw(st.integers(1, 5))
    forms = []
    for n in range(n_forms):
        terms = []
        for _ in range(draw(st.integers(0, 3))):
            constrained = draw(st.lists(st.integers(0, len(sizes) - 1), max_size=len(sizes) + 1))
            term = []
            for f in constrained:  # repeats allowed: they intersect
                vals = draw(st.sets(st.integers(0, sizes[f] - 1)))
                term.append((f, tuple(sorted(vals))))
            terms.append(tuple(term))
        bound = draw(st.permutations(range(len(sizes))))
        bound = tuple(bound[: draw(st.integers(0, len(sizes)))])
        forms.append(FormSpec(f"l{n}", tuple(terms), bound))
    return fields, forms


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(spaces())
def test_random_forms_match_brute_force(space) -> None:
    fields, forms = space
    sp = check_against_brute(fields, forms)
    assert sp.n_states == sum(math.prod(fields[b].size for b in fm.bound) for fm in forms)


# ----------------------------------------------------------------- the box algebra itself


@settings(max_examples=300, deadline=None)
@given(st.data())
def test_box_differences_are_exact_and_disjoint(data) -> None:
    """Chained differences produce "all but" sets; check them against brute force."""
    sizes = data.draw(st.lists(st.integers(1, 4), min_size=1, max_size=4))
    alg = _Boxes(sizes, 10_000)

    def box():
        term = [
            (f, frozenset(data.draw(st.sets(st.integers(0, sizes[f] - 1), min_size=1))))
            for f in data.draw(st.lists(st.integers(0, len(sizes) - 1), max_size=len(sizes)))
        ]
        return alg.from_term(term)

    def inside(b, a):
        return all((a[f] in vals) != neg for f, (neg, vals) in b.items())

    start = box()
    others = [b for _ in range(data.draw(st.integers(0, 5))) if (b := box()) is not None]
    assume(start is not None)  # a repeated field can intersect to nothing
    pieces = alg.subtract_all([start], others, "test")
    points = list(itertools.product(*(range(s) for s in sizes)))
    want = [a for a in points if inside(start, a) and not any(inside(o, a) for o in others)]
    got = [a for a in points for p in pieces if inside(p, a)]
    assert sorted(got) == want  # each point of the difference in exactly one piece
    assert sum(alg.count(p) for p in pieces) == len(want)
    assert alg.any_left([start], others, "test") == bool(want)


def test_box_difference_recuts_an_all_but_set() -> None:
    alg = _Boxes([4, 2], 100)
    a0b0 = {0: (False, frozenset({0})), 1: (False, frozenset({0}))}
    a01b1 = {0: (False, frozenset({0, 1})), 1: (False, frozenset({1}))}
    pieces = alg.subtract_all([{}], [a0b0, a01b1], "test")
    # left: A in {2,3} (any B), and A = 1, B = 0; not A = 0, B = 0
    assert sum(alg.count(p) for p in pieces) == 5
    assert sorted(pieces, key=len) == [
        {0: (True, frozenset({0, 1}))},
        {0: (False, frozenset({1})), 1: (True, frozenset({1}))},
    ]


# ----------------------------------------------------------------- encode / decode


def test_encode_decode_round_trip_and_errors() -> None:
    forms = [
        F("none", {}),
        F("ab", {0: (0,)}, bound=(0, 1)),
        F("cba", {1: (0,)}, bound=(2, 1, 0)),
    ]
    sp = StateSpace.build(TINY, forms)
    assert sp.sizes == (1, 6, 24)
    assert sp.offsets == (0, 1, 7)
    assert sp.n_states == 31
    seen = set()
    for i, fm in enumerate(forms):
        for b in itertools.product(*(range(TINY[f].size) for f in fm.bound)):
            sid = sp.encode(i, b)
            assert sp.decode(sid) == (i, b)
            seen.add(sid)
    assert seen == set(range(31))
    assert sp.encode(2, (3, 2, 1)) == 30  # last id of last form
    assert sp.decode(30) == (2, (3, 2, 1))
    assert sp.decode(np.int64(7)) == (2, (0, 0, 0))
    assert sp.encode(1, (1, 0)) == 1 + 3  # first bound field most significant
    for bad in (-1, 31):
        with pytest.raises(ValueError):
            sp.decode(bad)
    with pytest.raises(ValueError):
        sp.encode(3, ())
    with pytest.raises(ValueError):
        sp.encode(-1, ())
    with pytest.raises(ValueError):
        sp.encode(1, (0,))  # wrong arity
    with pytest.raises(ValueError):
        sp.encode(1, (2, 0))  # A has 2 values
    with pytest.raises(ValueError):
        sp.encode(2, (0, -1, 0))
    with pytest.raises(ValueError):
        sp.classify((0, 3, 0))
    with pytest.raises(ValueError):
        sp.classify((0, 0))
    with pytest.raises(ValueError):
        sp.classify_many(np.zeros((2, 2), dtype=np.int64))
    with pytest.raises(ValueError):
        sp.classify_many(np.array([[0, 0, 4]]))


def test_bad_specs_rejected() -> None:
    with pytest.raises(ValueError):
        FieldSpec("x", 0)
    with pytest.raises(ValueError):
        StateSpace.build(TINY, [F("f", {3: (0,)})])
    with pytest.raises(ValueError):
        StateSpace.build(TINY, [F("f", {0: (2,)})])
    with pytest.raises(ValueError):
        StateSpace.build(TINY, [F("f", {}, bound=(1, 1))])
    with pytest.raises(ValueError):
        StateSpace.build(TINY, [F("f", {}, bound=(5,))])
    with pytest.raises(ValueError):
        StateSpace.build(TINY, [F("f", {})], goal=1)


# ----------------------------------------------------------------- budget and box cap


def test_too_large_reports_count_before_any_analysis() -> None:
    forms = [F("abc", {}, bound=(0, 1, 2)), F("c", {0: (0,)}, bound=(2,))]
    sp = StateSpace.build(TINY, forms, budget=28)
    assert sp.n_states == 28
    with pytest.raises(StateSpaceTooLarge) as err:
        StateSpace.build(TINY, forms, budget=27)
    assert err.value.count == 28 and err.value.budget == 27
    assert isinstance(err.value, StateSpaceError)
    # the budget is checked first: a space that would also exceed the box cap still
    # reports its size, i.e. no box analysis ran
    with pytest.raises(StateSpaceTooLarge):
        StateSpace.build(TINY, forms, budget=27, max_boxes=0)


def test_box_cap_raises_clear_error() -> None:
    # all minus the box A=0,B=0,C=0 splits into three boxes
    forms = [F("corner", {0: (0,), 1: (0,), 2: (0,)}), F("all", {})]
    StateSpace.build(TINY, forms, max_boxes=3)
    with pytest.raises(StateSpaceError, match="boxes"):
        StateSpace.build(TINY, forms, max_boxes=2)
    # the same split inside one form, while making its terms disjoint for the coverage
    one = [F("corner or all", {0: (0,), 1: (0,), 2: (0,)}, {})]
    assert StateSpace.build(TINY, one, max_boxes=3).coverage == (24,)
    with pytest.raises(StateSpaceError, match="coverage"):
        StateSpace.build(TINY, one, max_boxes=2)


# ----------------------------------------------------------------- the paper-sized space

PAPER_SIZES = [2, 4, 5, 16384, 10, 2, 3, 4, 2, 4, 6, 2, 2]
P = math.prod(PAPER_SIZES)
STATUS, TURN, PHASE, SEQ, SCORE, OVER, GREETED, SPEECH, CONFIRMED, LAST, ROUND, READY, REPEAT = range(13)
GOAL = 24


def paper_space(idle_status: int = 0):
    """28 forms shaped like the arm game's: four keep (sequence, score), the rest are small.

    ``idle_status=1`` moves ``idle`` off the region where ``bigscore`` and ``goal`` meet,
    which makes that tie ambiguous."""
    fields = [FieldSpec(f"p{k}", s) for k, s in enumerate(PAPER_SIZES)]
    forms = [F(f"gest{k}", {STATUS: (1,), TURN: (k,)}, bound=(SEQ, SCORE)) for k in range(4)]  # 0-3
    forms += [F(f"phase{p}", {PHASE: (p,)}, bound=(GREETED,)) for p in range(4)]  # 4-7
    forms += [F(f"round{r}", {ROUND: (r,), READY: (1,)}, bound=(REPEAT,)) for r in range(6)]  # 8-13
    forms += [
        F("gameover", {OVER: (1,)}),  # 14
        F("over_or_confirmed", {OVER: (1,)}, {SPEECH: (0,), CONFIRMED: (1,)}, bound=(CONFIRMED,)),  # 15
        F("greeted", {GREETED: (1, 2), LAST: (0,)}, bound=(SPEECH, CONFIRMED)),  # 16
        F("speech", {SPEECH: (1, 2, 3)}, bound=(LAST,)),  # 17
    ]
    forms += [F(f"last{k}", {LAST: (k,), REPEAT: (0,), READY: (0,)}, bound=(LAST,)) for k in range(4)]  # 18-21
    forms += [
        F("bigscore", {SCORE: tuple(range(5, 10)), STATUS: (0,)}, bound=(SCORE,)),  # 22
        F("deep", {STATUS: (1,), TURN: (0,), SCORE: (9,), SEQ: tuple(range(0, 16384, 2))}),  # 23
        F("goal", {OVER: (1,), CONFIRMED: (1,)}),  # 24
        F("idle", {PHASE: (4,), STATUS: (idle_status,)}, bound=(TURN,)),  # 25
        F("win", {OVER: (1,), CONFIRMED: (1,), READY: (0,), REPEAT: (1,), GREETED: (0,)}),  # 26
        F("top", {}),  # 27
    ]
    return fields, forms


def test_paper_sized_space_figures() -> None:
    fields, forms = paper_space()
    sp = StateSpace.build(fields, forms, goal=GOAL)
    assert len(forms) == 28 and sp.goal == GOAL
    assert sp.propositional == P == 30_198_988_800
    assert sp.sizes[:4] == (163_840,) * 4
    assert sp.n_states == sum(math.prod(PAPER_SIZES[b] for b in fm.bound) for fm in forms)
    assert sp.n_states == 4 * 163_840 + 73 == 655_433
    assert sp.offsets[4] == 4 * 163_840 and sp.offsets[-1] == sp.n_states - 1
    expected_cov = (
        [P // 8] * 4 + [P // 5] * 4 + [P // 12] * 6
        + [P // 2, P * 9 // 16, P // 6, P * 3 // 4]
        + [P // 16] * 4
        + [P // 4, P // 160, P // 4, P // 10, P // 48, P]
    )
    assert sp.coverage == tuple(expected_cov)
    assert sp.order[:2] == (23, 26)
    # phase0..3, the gesture forms (status 1, every turn) and idle (phase 4, status 0)
    # cover everything, so every form broader than a phase form is never current
    assert sp.shadowed == (14, 15, 17, 22, 24, 27)
    # ties: gest*, phase*, round*, last* are pairwise disjoint; bigscore/goal meet only
    # inside phase* ∪ idle, which are smaller
    assert sp.ambiguous == ()
    assert sp.describe(0) == "gest0 (coverage 3.8e9, 163840 states)"
    assert sp.describe(23) == "deep (coverage 1.9e8, 1 states)"
    # win is current, but only inside the goal; idle is current outside it
    assert sp.current_outside(26, None) and not sp.current_outside(26, GOAL)
    assert sp.current_outside(25, GOAL) and not sp.current_outside(25, 25)
    assert not sp.current_outside(27, None)

    a = [1, 2, 0, 12345, 7, 0, 0, 0, 0, 1, 0, 0, 1]
    assert sp.classify(a) == (2, sp.offsets[2] + 12345 * 10 + 7)
    assert sp.decode(sp.classify(a)[1]) == (2, (12345, 7))
    a = [1, 0, 0, 12344, 9, 0, 0, 0, 0, 1, 0, 0, 1]
    assert sp.classify(a) == (23, sp.offsets[23])
    a[SEQ] = 16383  # odd: deep no longer holds
    assert sp.classify(a) == (0, sp.offsets[0] + 16383 * 10 + 9)
    last = sp.encode(3, (16383, 9))
    assert last == sp.offsets[4] - 1 and sp.decode(last) == (3, (16383, 9))


def test_paper_sized_space_tie_made_ambiguous() -> None:
    fields, forms = paper_space(idle_status=1)
    sp = StateSpace.build(fields, forms, goal=GOAL)
    assert sp.coverage[22] == sp.coverage[24] == P // 4
    assert sp.ambiguous == ((22, 24),)
    assert 22 not in sp.shadowed  # bigscore is now current at phase 4, status 0


def test_classify_many_agrees_with_classify_on_random_assignments() -> None:
    fields, forms = paper_space()
    sp = StateSpace.build(fields, forms)
    rng = np.random.default_rng(7)
    arr = np.stack([rng.integers(0, s, size=2000) for s in PAPER_SIZES], axis=1)
    arr[:500, 0] = 1  # make the gesture forms show up often
    forms_v, ids_v = sp.classify_many(arr)
    expected = [sp.classify(row) for row in arr.tolist()]
    assert forms_v.tolist() == [f for f, _ in expected]
    assert ids_v.tolist() == [i for _, i in expected]
    assert set(forms_v[:500].tolist()) & {0, 1, 2, 3}
    empty_f, empty_i = sp.classify_many(np.zeros((0, len(PAPER_SIZES)), dtype=np.int64))
    assert empty_f.shape == empty_i.shape == (0,)
