"""The relational state space of a game: forms, their bound fields and the most specific form.

A *field* is one state variable with values ``0 .. size-1``; a *form* is a logical form
already lowered to DNF plus the fields it keeps in the relational state. The space is
described arithmetically: nothing is ever allocated per propositional or relational state
(the propositional space has billions of assignments), only per form, term and constrained
value set. Exact set reasoning (coverage, shadowing, ties) is done on *boxes*: a box gives
each field an allowed set or leaves it unconstrained, and the difference of two boxes is a
union of at most (#constrained fields) disjoint boxes.
"""

from __future__ import annotations

import math
import operator
from bisect import bisect_right
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rdsl.errors import RdslUserError

__all__ = [
    "MAX_BOXES",
    "FieldSpec",
    "FormSpec",
    "StateSpace",
    "StateSpaceError",
    "StateSpaceTooLarge",
]

#: Default cap on the boxes of one working set; beyond it the forms are too tangled to
#: analyse exactly and we would rather say so than hang.
MAX_BOXES = 200_000


@dataclass(frozen=True)
class FieldSpec:
    """One state variable: a name for messages and the number of values it can take."""

    name: str
    size: int

    def __post_init__(self) -> None:
        if isinstance(self.size, bool) or not isinstance(self.size, int) or self.size < 1:
            raise ValueError(f"field {self.name!r}: size must be a positive int, got {self.size!r}")


@dataclass(frozen=True)
class FormSpec:
    """A logical form in DNF: ``terms`` is a disjunction, each term a conjunction of
    ``(field_index, allowed value indices)``; unmentioned fields are unconstrained.
    ``bound`` lists the fields kept in the relational state, in encoding order."""

    name: str
    terms: tuple[tuple[tuple[int, tuple[int, ...]], ...], ...]
    bound: tuple[int, ...] = ()


class StateSpaceError(RdslUserError):
    """The forms cannot be turned into a state space (e.g. too complex to analyse)."""


class StateSpaceTooLarge(StateSpaceError):
    """More relational states than the budget allows; raised before anything is allocated."""

    def __init__(self, count: int, budget: int) -> None:
        super().__init__(f"relational state space has {count} states, over the budget of {budget}")
        self.count = count
        self.budget = budget


# --------------------------------------------------------------------------- boxes
# A value set is (negated, values): (False, S) allows S, (True, E) allows all but E.
# The complement form keeps "everything except one value" as small as the one value.
# A box is a dict {field: value set} over its constrained fields only.

_VSet = tuple[bool, frozenset[int]]
_Box = dict[int, _VSet]
_ALL: _VSet = (True, frozenset())


def _vs_and(a: _VSet, b: _VSet) -> _VSet:
    an, av = a
    bn, bv = b
    if an:
        return (True, av | bv) if bn else (False, bv - av)
    return (False, av - bv) if bn else (False, av & bv)


def _vs_minus(a: _VSet, b: _VSet) -> _VSet:
    return _vs_and(a, (not b[0], b[1]))


def _vs_count(a: _VSet, size: int) -> int:
    return size - len(a[1]) if a[0] else len(a[1])


MAX_AMBIGUOUS = 100  # ties reported: each is an error, and a file of copies would have n² of them


class _Overlaps:
    """Which forms' boxes may meet a given box: an index on one field (the one most boxes pin to a few
    values), so that forms over distinct values of it are never compared. Boxes that do not pin the
    field may meet anything and are always returned; the algebra then decides exactly."""

    def __init__(self, all_boxes: Sequence[Sequence[_Box]], count) -> None:
        self.all_boxes = all_boxes
        # every box once, biggest first (as any_left wants them), each with its form
        ranked = sorted(((count(b), k, t) for k, boxes in enumerate(all_boxes) for t, b in enumerate(boxes)),
                        key=lambda x: -x[0])
        self.place = {(k, t): r for r, (_, k, t) in enumerate(ranked)}
        pinned: dict[int, int] = {}
        for boxes in all_boxes:
            for box in boxes:
                for f, (neg, _) in box.items():
                    if not neg:
                        pinned[f] = pinned.get(f, 0) + 1
        self.field = max(pinned, key=lambda f: (pinned[f], -f)) if pinned else None
        self.by_value: dict[int, set[int]] = {}
        self.wide: set[int] = set()
        for k, boxes in enumerate(all_boxes):
            for box in boxes:
                vs = box.get(self.field) if self.field is not None else None
                if vs is None or vs[0]:
                    self.wide.add(k)
                else:
                    for v in vs[1]:
                        self.by_value.setdefault(v, set()).add(k)

    def near(self, boxes: Sequence[_Box]) -> set[int]:
        """The forms with a box that may meet one of `boxes`."""
        out = set(self.wide)
        for box in boxes:
            vs = box.get(self.field) if self.field is not None else None
            if vs is None or vs[0]:
                return set(range(len(self.all_boxes)))
            for v in vs[1]:
                out |= self.by_value.get(v, set())
        return out

    def boxes_of(self, forms: set[int], keep) -> list[_Box]:
        """The boxes of those `forms` that `keep` keeps, biggest first."""
        picked = [(self.place[(k, t)], b) for k in forms if keep(k) for t, b in enumerate(self.all_boxes[k])]
        picked.sort(key=lambda x: x[0])
        return [b for _, b in picked]


def _key(boxes: Sequence[_Box]):
    """A form's boxes as a hashable value: equal for forms written alike."""
    return tuple(tuple(sorted(box.items())) for box in boxes)


class _Boxes:
    """Box algebra over fixed field sizes, with the box cap enforced on every working set."""

    def __init__(self, sizes: Sequence[int], max_boxes: int) -> None:
        self.sizes = tuple(sizes)
        self.max_boxes = max_boxes
        self.total = math.prod(self.sizes)

    def _norm(self, f: int, vs: _VSet) -> _VSet | None:
        """Canonical set, or None when it allows every value (so the field is dropped)."""
        n = _vs_count(vs, self.sizes[f])
        if n == self.sizes[f]:
            return None
        return vs

    def empty_set(self, f: int, vs: _VSet) -> bool:
        return _vs_count(vs, self.sizes[f]) == 0

    def from_term(self, term: Sequence[tuple[int, frozenset[int]]]) -> _Box | None:
        """Box of a conjunction (a field may repeat: its sets intersect); None if empty."""
        box: _Box = {}
        for f, vals in term:
            vs = _vs_and(box.get(f, _ALL), (False, vals))
            if self.empty_set(f, vs):
                return None
            box[f] = vs
        return {f: vs for f, vs in box.items() if self._norm(f, vs) is not None}

    def intersect(self, a: _Box, b: _Box) -> _Box | None:
        if len(b) > len(a):
            a, b = b, a
        out = dict(a)
        for f, bs in b.items():
            r = _vs_and(a.get(f, _ALL), bs)
            if self.empty_set(f, r):
                return None
            out[f] = r
        return out

    def meets(self, a: _Box, b: _Box) -> bool:
        for f, bs in b.items():
            if f in a and self.empty_set(f, _vs_and(a[f], bs)):
                return False
        return True

    def subtract(self, a: _Box, b: _Box) -> list[_Box]:
        """``a \\ b`` as disjoint boxes: peel off, field by field, the part outside ``b``."""
        if not self.meets(a, b):
            return [a]
        pieces: list[_Box] = []
        cur = dict(a)
        for f, bs in b.items():
            af = cur.get(f, _ALL)
            rest = _vs_minus(af, bs)
            if not self.empty_set(f, rest):
                piece = dict(cur)
                piece[f] = rest
                pieces.append(piece)
            cur[f] = _vs_and(af, bs)
        return pieces

    def subtract_all(self, boxes: list[_Box], others: Sequence[_Box], what: str) -> list[_Box]:
        for d in others:
            if not boxes:
                break
            out: list[_Box] = []
            for p in boxes:
                out.extend(self.subtract(p, d))
            if len(out) > self.max_boxes:
                raise StateSpaceError(
                    f"{what}: more than {self.max_boxes} boxes needed to analyse the forms exactly;"
                    " simplify the forms or raise max_boxes"
                )
            boxes = out
        return boxes

    def any_left(self, boxes: Sequence[_Box], others: Sequence[_Box], what: str, presorted: bool = False) -> bool:
        """Whether ``∪ boxes \\ ∪ others`` is non-empty, depth first so that the usual
        answer (yes) comes after a single path instead of the whole difference. `others` go
        biggest first (less splitting); `presorted` says they already do."""
        return self.witness(boxes, others, what, presorted) is not None

    def witness(self, boxes: Sequence[_Box], others: Sequence[_Box], what: str,
                presorted: bool = False) -> _Box | None:
        """A box of ``∪ boxes \\ ∪ others`` (`any_left`'s first find), or None when it is empty."""
        if not presorted:
            others = sorted(others, key=self.count, reverse=True)
        stack: list[tuple[_Box, int]] = [(b, 0) for b in boxes]
        made = 0
        while stack:
            box, k = stack.pop()
            while k < len(others) and not self.meets(box, others[k]):
                k += 1
            if k == len(others):
                return box
            pieces = self.subtract(box, others[k])
            made += len(pieces)
            if made > self.max_boxes:
                raise StateSpaceError(
                    f"{what}: more than {self.max_boxes} boxes needed to analyse the forms exactly;"
                    " simplify the forms or raise max_boxes"
                )
            stack.extend((p, k + 1) for p in pieces)
        return None

    def count(self, box: _Box) -> int:
        n = self.total
        for f, vs in box.items():
            n = n // self.sizes[f] * _vs_count(vs, self.sizes[f])
        return n


# --------------------------------------------------------------------------- space


class StateSpace:
    """Relational states of a game and the map from assignments to them.

    State ids are ``offsets[form] + mixed-radix(bindings)``, first bound field most
    significant. Build with :meth:`build`; it is cheap enough to redo on every load.
    """

    __slots__ = (
        "_algebra",
        "_boxes",
        "_field_sizes",
        "_index",
        "_masks",
        "_rank",
        "_shadowed_set",
        "_strides",
        "ambiguous",
        "budget",
        "coverage",
        "fields",
        "forms",
        "goal",
        "n_states",
        "offsets",
        "order",
        "propositional",
        "shadowed",
        "sizes",
    )

    fields: tuple[FieldSpec, ...]
    forms: tuple[FormSpec, ...]
    goal: int | None
    budget: int
    propositional: int
    coverage: tuple[int, ...]
    sizes: tuple[int, ...]
    offsets: tuple[int, ...]
    n_states: int
    order: tuple[int, ...]
    shadowed: tuple[int, ...]
    ambiguous: tuple[tuple[int, int], ...]
    _boxes: tuple[list[_Box], ...]  # per form, its terms as boxes
    _algebra: _Boxes
    _rank: tuple[int, ...]  # a form's place in order
    _index: _Overlaps
    _shadowed_set: frozenset[int]
    _strides: tuple[tuple[int, ...], ...]  # per form, the mixed-radix stride of each bound field
    _masks: tuple[tuple[tuple[tuple[int, np.ndarray], ...], ...], ...]  # per form, per term, (field, mask)
    _field_sizes: tuple[int, ...]

    @classmethod
    def build(
        cls,
        fields: Sequence[FieldSpec],
        forms: Sequence[FormSpec],
        goal: int | None = None,
        budget: int = 10_000_000,
        *,
        max_boxes: int = MAX_BOXES,
    ) -> StateSpace:
        """Validate the forms, size the space (refusing it over ``budget`` before any
        allocation), then analyse coverage, shadowing and ties exactly."""
        self = cls.__new__(cls)
        self.fields = tuple(fields)
        self.forms = tuple(forms)
        self.budget = budget
        fsizes = tuple(f.size for f in self.fields)
        self._field_sizes = fsizes
        nf = len(fsizes)

        # validation and sizes first: cheap, and nothing allocated yet
        if goal is not None and not 0 <= goal < len(self.forms):
            raise ValueError(f"goal {goal!r} is not a form index (0..{len(self.forms) - 1})")
        self.goal = goal
        sizes: list[int] = []
        strides: list[tuple[int, ...]] = []
        for form in self.forms:
            if len(set(form.bound)) != len(form.bound):
                raise ValueError(f"form {form.name!r}: a field is bound twice")
            for b in form.bound:
                if not 0 <= b < nf:
                    raise ValueError(f"form {form.name!r}: bound field {b!r} out of range")
            st = []
            acc = 1
            for b in reversed(form.bound):
                st.append(acc)
                acc *= fsizes[b]
            strides.append(tuple(reversed(st)))
            sizes.append(acc)
        n_states = sum(sizes)
        if n_states > budget:
            raise StateSpaceTooLarge(n_states, budget)
        self.sizes = tuple(sizes)
        self._strides = tuple(strides)
        offs = [0]
        for s in sizes[:-1]:
            offs.append(offs[-1] + s)
        self.offsets = tuple(offs[: len(sizes)])
        self.n_states = n_states
        self.propositional = math.prod(fsizes)

        algebra = _Boxes(fsizes, max_boxes)
        self._algebra = algebra
        all_boxes: list[list[_Box]] = []
        for form in self.forms:
            boxes = []
            for term in form.terms:
                checked = []
                for f, vals in term:
                    if not 0 <= f < nf:
                        raise ValueError(f"form {form.name!r}: field {f!r} out of range")
                    vs = frozenset(operator.index(v) for v in vals)
                    if vs and (min(vs) < 0 or max(vs) >= fsizes[f]):
                        raise ValueError(
                            f"form {form.name!r}: value out of range for field {self.fields[f].name!r}"
                        )
                    checked.append((f, vs))
                box = algebra.from_term(checked)
                if box is not None:
                    boxes.append(box)
            all_boxes.append(boxes)
        self._boxes = tuple(all_boxes)

        # coverage: make each form's terms disjoint, then count
        coverage = []
        for k, boxes in enumerate(all_boxes):
            n = 0
            for t, box in enumerate(boxes):
                pieces = algebra.subtract_all([box], boxes[:t], f"coverage of {self.forms[k].name}")
                n += sum(algebra.count(p) for p in pieces)
            coverage.append(n)
        self.coverage = tuple(coverage)
        self.order = tuple(sorted(range(len(self.forms)), key=lambda i: (coverage[i], i)))

        # a form is current where it holds and no form earlier in order does
        rank = [0] * len(self.forms)
        for r, k in enumerate(self.order):
            rank[k] = r
        self._rank = tuple(rank)
        index = _Overlaps(all_boxes, algebra.count)
        first_alike: dict = {}  # forms written alike hold in the same states: all but the first in order are shadowed
        for k in self.order:
            first_alike.setdefault(_key(all_boxes[k]), k)
        self.shadowed = tuple(
            i
            for i in range(len(self.forms))
            if first_alike[_key(all_boxes[i])] != i or not algebra.any_left(
                all_boxes[i], index.boxes_of(index.near(all_boxes[i]), lambda k, i=i: rank[k] < rank[i]),
                f"shadowing of {self.forms[i].name}", presorted=True)
        )

        # ties: two forms of equal coverage that overlap outside every smaller form; only forms that may
        # meet are compared (the index), so forms over distinct values cost nothing pairwise
        ambiguous: list[tuple[int, int]] = []
        for i in range(len(self.forms)):
            for j in sorted(k for k in index.near(all_boxes[i]) if k > i and coverage[k] == coverage[i]):
                meet = [m for p in all_boxes[i] for q in all_boxes[j] if (m := algebra.intersect(p, q)) is not None]
                if not meet:
                    continue
                smaller = index.boxes_of(index.near(meet), lambda k, i=i: coverage[k] < coverage[i])
                if algebra.any_left(meet, smaller, f"tie of {self.forms[i].name} and {self.forms[j].name}",
                                    presorted=True):
                    ambiguous.append((i, j))
                    if len(ambiguous) >= MAX_AMBIGUOUS:
                        break
            if len(ambiguous) >= MAX_AMBIGUOUS:
                break
        self.ambiguous = tuple(ambiguous)
        self._index, self._shadowed_set = index, frozenset(self.shadowed)

        # classification masks: per form, per term, (field, bool mask over its values)
        masks: list[tuple[tuple[tuple[int, np.ndarray], ...], ...]] = []
        for boxes in all_boxes:
            form_masks = []
            for box in boxes:
                term_masks = []
                for f, (neg, members) in sorted(box.items()):
                    mask = np.full(fsizes[f], neg, dtype=bool)
                    if members:
                        mask[np.fromiter(members, dtype=np.int64, count=len(members))] = not neg
                    mask.flags.writeable = False
                    term_masks.append((f, mask))
                form_masks.append(tuple(term_masks))
            masks.append(tuple(form_masks))
        self._masks = tuple(masks)
        return self

    # ------------------------------------------------------------------ queries

    def current_example(self, i: int, avoid: int | None) -> dict[int, int] | None:
        """An assignment where form ``i`` is the most specific and ``avoid`` does not hold: {field: value}
        for the fields that decide it (any value will do for the others), or None when there is none."""
        self._check_form(i)
        if i in self._shadowed_set:
            return None
        rank, index = self._rank, self._index
        others = index.boxes_of(index.near(self._boxes[i]), lambda k: rank[k] < rank[i])
        if avoid is not None:
            others = others + list(self._boxes[avoid])
        box = self._algebra.witness(self._boxes[i], others, f"an example of {self.forms[i].name}")
        if box is None:
            return None
        out = {}
        for f, (neg, vals) in sorted(box.items()):
            out[f] = min(vals) if not neg else next(v for v in range(self._field_sizes[f]) if v not in vals)
        return out

    def current_outside(self, i: int, avoid: int | None) -> bool:
        """Whether form ``i`` is the most specific at some assignment outside form ``avoid``
        (``None``: anywhere) -- e.g. a current non-goal form must allow some act."""
        self._check_form(i)
        if i in self._shadowed_set:  # current nowhere, so nowhere outside `avoid` either
            return False
        rank, index = self._rank, self._index
        others = index.boxes_of(index.near(self._boxes[i]), lambda k: rank[k] < rank[i])
        if avoid is not None:
            self._check_form(avoid)
            others = others + list(self._boxes[avoid])
        what = f"{self.forms[i].name} outside {'nothing' if avoid is None else self.forms[avoid].name}"
        return self._algebra.any_left(self._boxes[i], others, what)

    def encode(self, form: int, bindings: Sequence[int]) -> int:
        """State id of ``form`` with its bound fields set to ``bindings``."""
        self._check_form(form)
        bound = self.forms[form].bound
        if len(bindings) != len(bound):
            raise ValueError(
                f"form {self.forms[form].name!r} binds {len(bound)} fields, got {len(bindings)} values"
            )
        sid = self.offsets[form]
        for b, v, st in zip(bound, bindings, self._strides[form]):
            v = operator.index(v)
            if not 0 <= v < self._field_sizes[b]:
                raise ValueError(f"value {v} out of range for field {self.fields[b].name!r}")
            sid += v * st
        return sid

    def forms_of(self, state_ids) -> np.ndarray:
        """The form of each state id (decode's first part, for many ids at once)."""
        import numpy as np

        ids = np.asarray(state_ids, dtype=np.int64)
        if ids.size and (ids.min() < 0 or ids.max() >= self.n_states):
            raise ValueError(f"a state id out of range (0..{self.n_states - 1})")
        return np.searchsorted(np.asarray(self.offsets, dtype=np.int64), ids, side="right") - 1

    def decode(self, state_id: int) -> tuple[int, tuple[int, ...]]:
        """Inverse of :meth:`encode`."""
        sid = operator.index(state_id)
        if not 0 <= sid < self.n_states:
            raise ValueError(f"state id {sid} out of range (0..{self.n_states - 1})")
        form = bisect_right(self.offsets, sid) - 1
        rest = sid - self.offsets[form]
        out = []
        for st in self._strides[form]:
            v, rest = divmod(rest, st)
            out.append(v)
        return form, tuple(out)

    def holds(self, form: int, assignment: Sequence[int]) -> bool:
        """Whether ``form`` is true at a full assignment."""
        self._check_form(form)
        return self._holds(form, self._check_assignment(assignment))

    def classify(self, assignment: Sequence[int]) -> tuple[int, int]:
        """(most specific form, state id) of a full assignment; (-1, -1) if no form holds."""
        a = self._check_assignment(assignment)
        for form in self.order:
            if self._holds(form, a):
                sid = self.offsets[form]
                for b, st in zip(self.forms[form].bound, self._strides[form]):
                    sid += a[b] * st
                return form, sid
        return -1, -1

    def classify_many(self, assignments: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Vectorised :meth:`classify` over rows of an ``(n, n_fields)`` int array."""
        arr = np.asarray(assignments)
        if arr.ndim != 2 or arr.shape[1] != len(self.fields):
            raise ValueError(f"expected shape (n, {len(self.fields)}), got {arr.shape}")
        if arr.size and not np.issubdtype(arr.dtype, np.integer):
            raise ValueError("assignments must be integers")
        arr = arr.astype(np.int64, copy=False)
        if arr.size:
            hi = np.asarray(self._field_sizes, dtype=np.int64)
            if (arr < 0).any() or (arr >= hi).any():
                raise ValueError("assignment value out of range")
        n = arr.shape[0]
        forms = np.full(n, -1, dtype=np.int64)
        ids = np.full(n, -1, dtype=np.int64)
        rows = np.arange(n)
        for form in self.order:
            if rows.size == 0:
                break
            sub = arr[rows]
            hit = np.zeros(rows.size, dtype=bool)
            for term in self._masks[form]:
                t = np.ones(rows.size, dtype=bool)
                for f, m in term:
                    t &= m[sub[:, f]]
                hit |= t
            if not hit.any():
                continue
            got = rows[hit]
            forms[got] = form
            sid = np.full(got.size, self.offsets[form], dtype=np.int64)
            for b, st in zip(self.forms[form].bound, self._strides[form]):
                sid += sub[hit, b] * st
            ids[got] = sid
            rows = rows[~hit]
        return forms, ids

    def describe(self, i: int) -> str:
        """One line for reports, e.g. ``l10 (coverage 3.1e8, 163840 states)``."""
        self._check_form(i)
        c = self.coverage[i]
        if c < 10_000:
            cov = str(c)
        else:
            mant, exp = f"{c:.1e}".split("e")
            cov = f"{mant}e{int(exp)}"
        return f"{self.forms[i].name} (coverage {cov}, {self.sizes[i]} states)"

    def __repr__(self) -> str:
        return (
            f"StateSpace({len(self.forms)} forms, {self.n_states} relational states,"
            f" {self.propositional} assignments)"
        )

    # ------------------------------------------------------------------ helpers

    def _check_form(self, i: int) -> None:
        if not 0 <= operator.index(i) < len(self.forms):
            raise ValueError(f"form index {i!r} out of range (0..{len(self.forms) - 1})")

    def _check_assignment(self, assignment: Sequence[int]) -> tuple[int, ...]:
        a = tuple(operator.index(v) for v in assignment)
        if len(a) != len(self._field_sizes):
            raise ValueError(f"expected {len(self._field_sizes)} values, got {len(a)}")
        for v, s, fs in zip(a, self._field_sizes, self.fields):
            if not 0 <= v < s:
                raise ValueError(f"value {v} out of range for field {fs.name!r}")
        return a

    def _before(self, i: int) -> list[_Box]:
        """Boxes of the forms ahead of ``i`` in ``order``: where ``i`` cannot be current."""
        return [b for k in self.order[: self._rank[i]] for b in self._boxes[k]]

    def _holds(self, form: int, a: tuple[int, ...]) -> bool:
        for term in self._masks[form]:
            if all(m[a[f]] for f, m in term):
                return True
        return False
