"""The compiled backend's generic kernels: random streams, sequences, star beliefs, forms, the agent.

Every function here mirrors one piece of the interpreter (`rdsl/runtime/draws.py`,
`evaluate.py`, `beliefs.py`, `env.py`, `agent.py`) operation for operation, so that
the floats come out equal: the same draws in the same order, the same products and
sums in the same order, `math.pow` where Python computes `float ** int`.

Values: numbers, booleans and enumeration values (as symbol ids, sorted as their
names sort) are float64; a sequence is a 1-D float64 array.
"""

from __future__ import annotations

import math
import threading

import numpy as np
from numba import njit, objmode

from rdsl.runtime.draws import BLOCK
from rdsl.runtime.evaluate import GameRuntimeError

TINY = 2.0 ** -256  # rdsl.runtime.beliefs.TINY: a slot's evidence is rescaled below it
EXACT = 2.0 ** 53  # rdsl.runtime.evaluate.EXACT: arithmetic results stay finite and within ±EXACT

# ------------------------------------------------------------------ random streams
# A stream is a block and its state: s[0] the position, s[1] how much of the block is filled.
# The generated loop takes numbers in place; these refill a block with numba's Generator, which
# gives numpy's numbers bit for bit (tests/test_backends.py). numpy itself, called in object
# mode, draws a block faster, but object mode takes the GIL, and learners side by side in
# threads then wait on each other: 30 arm runs on 2 threads took 8.5 s that way, 7.8 s this way.


@njit(cache=True)
def uniform_block(rng, block):
    for i in range(BLOCK):
        block[i] = rng.random()


@njit(cache=True)
def beta_block(rng, block, a, b):
    for i in range(BLOCK):
        block[i] = rng.beta(a, b)


_STOP = threading.local()  # per thread (learners run side by side): the running train()'s should_stop


def _ask_stop() -> bool:
    ask = getattr(_STOP, "ask", None)
    return ask is not None and bool(ask())


@njit(cache=True)
def stop_requested():
    """`should_stop()` of the run, called from the loop before each dialogue (as the interpreter asks)."""
    with objmode(answer="boolean"):
        answer = _ask_stop()
    return answer


# ------------------------------------------------------------------ numbers
@njit(cache=True)
def snap(v, low, step, size):
    """RangeDomain.snap: the index of the nearest value, clamped (round half to even, as Python)."""
    i = int(np.rint((v - low) / step))
    return min(max(i, 0), size - 1)


@njit(cache=True)
def range_index(v, low, step, size):
    """RangeDomain.index, -1 where the interpreter raises."""
    k = (v - low) / step
    if not math.isfinite(k):
        return -1
    i = int(np.rint(k))
    if abs(k - i) > 1e-9 or not 0 <= i < size:
        return -1
    return i


@njit(cache=True)
def divide(a, b):
    if b == 0:
        raise GameRuntimeError("division by zero")
    return a / b


@njit(cache=True)
def modulo(a, b):
    """Python's float %: the sign of the divisor."""
    if b == 0:
        raise GameRuntimeError("modulo by zero")
    r = np.fmod(a, b)
    if r != 0.0:
        if (b < 0) != (r < 0):
            r += b
    else:
        r = math.copysign(0.0, b)
    return r


@njit(cache=True)
def vmax(a, b):
    return b if b > a else a


@njit(cache=True)
def vmin(a, b):
    return b if b < a else a


# ------------------------------------------------------------------ sequences
@njit(cache=True)
def cat(a, b):
    out = np.empty(len(a) + len(b))
    out[:len(a)] = a
    out[len(a):] = b
    return out


@njit(cache=True)
def cat_item(a, x):
    out = np.empty(len(a) + 1)
    out[:len(a)] = a
    out[len(a)] = x
    return out


@njit(cache=True)
def item_cat(x, b):
    out = np.empty(len(b) + 1)
    out[0] = x
    out[1:] = b
    return out


@njit(cache=True)
def seq_eq(a, b):
    if len(a) != len(b):
        return False
    for i in range(len(a)):
        if a[i] != b[i]:
            return False
    return True


@njit(cache=True)
def seq_has(a, x):
    for i in range(len(a)):
        if a[i] == x:
            return True
    return False


@njit(cache=True)
def seq_item(a, i, errv):
    n = len(a)
    k = int(i)
    if k < 0:
        k += n
    if not 0 <= k < n:
        errv[0] = i
        errv[1] = n
        raise GameRuntimeError("@index")
    return a[k]


@njit(cache=True)
def _bound(i, n):
    k = int(i)
    if k < 0:
        k += n
        if k < 0:
            k = 0
    elif k > n:
        k = n
    return k


@njit(cache=True)
def seq_slice(a, lo, hi, has_lo, has_hi):
    """a[lo:hi] with Python's bounds (negative from the end, clamped)."""
    n = len(a)
    i = _bound(lo, n) if has_lo else 0
    j = _bound(hi, n) if has_hi else n
    if j < i:
        j = i
    return a[i:j]


@njit(cache=True)
def seq_max(a, largest):
    if len(a) == 0:
        raise ValueError("max() or min() of an empty sequence")
    best = a[0]
    for i in range(1, len(a)):
        if (a[i] > best) if largest else (a[i] < best):
            best = a[i]
    return best


@njit(cache=True)
def seq_decode(code, min_length, k, values):
    """SeqDomain.value: element values (symbol ids or numbers) of a sequence's index."""
    n = min_length
    while code >= k ** n:
        code -= k ** n
        n += 1
    out = np.empty(n)
    for j in range(n - 1, -1, -1):
        d = code % k
        code //= k
        out[j] = values[d]
    return out


@njit(cache=True)
def seq_encode(a, min_length, max_length, k, offsets, to_index, low, step, is_enum):
    """SeqDomain.index; -1 where the interpreter raises (a length or an element outside the domain)."""
    n = len(a)
    if not min_length <= n <= max_length:
        return -1
    code = 0
    for j in range(n):
        if is_enum:
            s = int(a[j])
            d = to_index[s] if 0 <= s < len(to_index) and a[j] == s else -1
        else:
            d = range_index(a[j], low, step, k)
        if d < 0:
            return -1
        code = code * k + d
    return offsets[n - min_length] + code


@njit(cache=True)
def seq_problem(a, min_length, max_length, k, to_index, low, step, is_enum, errv):
    """Why SeqDomain.index refuses a sequence: 0 it does not, 1 its length (errv[0]), 2 its first bad
    element (errv[0])."""
    n = len(a)
    if not min_length <= n <= max_length:
        errv[0] = n
        return 1
    for j in range(n):
        if is_enum:
            s = int(a[j])
            ok = 0 <= s < len(to_index) and a[j] == s and to_index[s] >= 0
        else:
            ok = range_index(a[j], low, step, k) >= 0
        if not ok:
            errv[0] = a[j]
            return 2
    return 0


# ------------------------------------------------------------------ star beliefs
@njit(cache=True)
def row_sum(p, k):
    """Σ p[:k] as `rdsl.runtime.beliefs._row_sum`: in order below 8 states, numpy's pairwise sum from 8."""
    if k < 8:
        z = p[0]
        for i in range(1, k):
            z += p[i]
        return z
    return _pairwise(p, 0, k)


MAX_STATES = 128  # numpy sums longer rows by recursion, which numba's cache cannot hold


@njit(cache=True)
def _pairwise(a, start, n):
    """numpy's pairwise_sum (numpy/core/src/umath/loops_utils.h) up to its block size, 128, as
    `np.add.reduce` sums a contiguous row."""
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[start + i]
        return res
    r0, r1, r2, r3 = a[start], a[start + 1], a[start + 2], a[start + 3]
    r4, r5, r6, r7 = a[start + 4], a[start + 5], a[start + 6], a[start + 7]
    i = 8
    while i < n - (n % 8):
        j = start + i
        r0 += a[j]
        r1 += a[j + 1]
        r2 += a[j + 2]
        r3 += a[j + 3]
        r4 += a[j + 4]
        r5 += a[j + 5]
        r6 += a[j + 6]
        r7 += a[j + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[start + i]
        i += 1
    return res


@njit(cache=True)
def star_enter(ev, has, fresh, b, slot, k_node, rows, lifted, v, c, k, against):
    """`BeliefTracker._enter_star` for one recognition: value v of a node of k_node states, confidence c
    (or, `against`, evidence against v: 1 - c on it and c on each other state)."""
    if against:
        o = c
        c = 1.0 - c
    else:
        o = (1.0 - c) / (k_node - 1) if k_node > 1 else 1.0
    if lifted:
        d = c - o
        if has[b, slot]:
            for x in range(k):
                ev[b, slot, x] = ev[b, slot, x] * (o + d * rows[v, x])
        else:
            for x in range(k):
                ev[b, slot, x] = o + d * rows[v, x]
    else:
        if has[b, slot]:
            for x in range(k):
                ev[b, slot, x] = ev[b, slot, x] * (c if x == v else o)
        else:
            for x in range(k):
                ev[b, slot, x] = c if x == v else o
    m = 0.0
    for x in range(k):
        m = max(m, ev[b, slot, x])
    if 0.0 < m < TINY:  # BeliefTracker's rescaling by an exact power of two: the product never underflows
        e = -math.frexp(m)[1]
        for x in range(k):
            ev[b, slot, x] = math.ldexp(ev[b, slot, x], e)
    has[b, slot] = True
    fresh[b, slot] = False


@njit(cache=True)
def belief_reset(b, slots, has, fresh, ok):
    for i in range(slots[b]):
        has[b, i] = False
        fresh[b, i] = False
    ok[b] = False


@njit(cache=True)
def enter_pending(pend, pconf, pdone, n, ev, has, fresh, ok, node_k, node_rows, node_lift, k):
    """Routed recognitions (belief, node, slot, value, against; confidence), node by node in order of first use
    (`BeliefTracker.enter_groups`: products of floats depend on their order)."""
    pdone[:n] = False
    for i in range(n):
        if pdone[i]:
            continue
        b, node = pend[i, 0], pend[i, 1]
        for j in range(i, n):
            if not pdone[j] and pend[j, 0] == b and pend[j, 1] == node:
                star_enter(ev, has, fresh, b, pend[j, 2], node_k[b, node], node_rows[b, node], node_lift[b, node],
                           pend[j, 3], pconf[j], k[b], pend[j, 4] != 0)
                pdone[j] = True
        ok[b] = False


@njit(cache=True)
def star_estimate(b, slots, k, prior, ev, has, fresh, top, topv, to_value, keep, est, est_n, score, ok, scratch, err,
                  errv):
    """The belief's estimate (a view of est[b]), summarised when its evidence changed."""
    if not ok[b]:
        slot = star_summarise(b, slots[b], k[b], prior, ev, has, fresh, top, topv, to_value, keep, est, est_n, score,
                              scratch)
        if slot >= 0:  # contradictory evidence: the caller raises, with the slot, the belief and the probability
            err[0] = 1
            errv[0] = slot + 1
            errv[1] = b
            errv[2] = scratch[k[b]] if len(scratch) > k[b] else 0.0
            est_n[b] = 0
        ok[b] = True
    return est[b, :est_n[b]]


@njit(cache=True)
def star_score(b, slots, k, prior, ev, has, fresh, top, topv, to_value, keep, est, est_n, score, ok, scratch, err,
               errv):
    star_estimate(b, slots, k, prior, ev, has, fresh, top, topv, to_value, keep, est, est_n, score, ok, scratch, err,
                  errv)
    return score[b]


@njit(cache=True)
def star_summarise(b, slots, k, prior, ev, has, fresh, top, topv, to_value, keep, est, est_n, score, p):
    """`BeliefTracker._summarise_star`: per slot (argmax, posterior), recomputed where evidence changed;
    the estimate (element values of the slots whose argmax is kept) and the product of their posteriors.
    -1, or the first slot whose evidence has probability 0 (or overflows), with that probability in p[k]."""
    n = 0
    prob = 1.0
    for i in range(slots):
        if not has[b, i]:
            continue
        if not fresh[b, i]:
            for x in range(k):
                p[x] = prior[b, x] * ev[b, i, x]
            z = row_sum(p, k)
            if not (0.0 < z < math.inf):
                p[k] = z
                return i
            m = p[0]
            for x in range(1, k):
                if p[x] > m:
                    m = p[x]
            best = 0
            while p[best] != m:
                best += 1
            m /= z
            if best:
                lower = p[0]
                for x in range(1, best):
                    if p[x] > lower:
                        lower = p[x]
                if lower / z == m:
                    best = 0
                    while p[best] / z != m:
                        best += 1
            top[b, i] = best
            topv[b, i] = m
            fresh[b, i] = True
        j = top[b, i]
        if keep[b, j]:
            est[b, n] = to_value[b, j]
            prob *= topv[b, i]
            n += 1
    est_n[b] = n
    score[b] = prob if n else 0.0
    return -1


# ------------------------------------------------------------------ forms
@njit(cache=True)
def holds(form, fl, term_start, lit_start, lit_field, lit_offset, lit_sets):
    """Whether a form's DNF holds: some term whose every literal has its field's value in its set."""
    for t in range(term_start[form], term_start[form + 1]):
        ok = True
        for li in range(lit_start[t], lit_start[t + 1]):
            if not lit_sets[lit_offset[li] + fl[lit_field[li]]]:
                ok = False
                break
        if ok:
            return True
    return False


@njit(cache=True)
def locate(fl, cache, key_fields, key_strides, order, goal, term_start, lit_start, lit_field, lit_offset,
           lit_sets, offsets, w_start, w_field, w_weight, out):
    """The current form, state id and whether the goal holds (out[0], out[1], out[2]); the form and the
    goal depend on the constrained fields alone, so they are cached by those fields' values.
    False when no form holds."""
    key = 0
    for j in range(len(key_fields)):
        key += fl[key_fields[j]] * key_strides[j]
    hit = cache[key] if len(cache) else -2
    if hit < 0:
        form = -1
        for i in order:
            if holds(i, fl, term_start, lit_start, lit_field, lit_offset, lit_sets):
                form = i
                break
        if form < 0:
            return False
        at_goal = goal >= 0 and holds(goal, fl, term_start, lit_start, lit_field, lit_offset, lit_sets)
        hit = form * 2 + (1 if at_goal else 0)
        if len(cache):
            cache[key] = hit
    form = hit // 2
    state = offsets[form]
    for j in range(w_start[form], w_start[form + 1]):
        state += fl[w_field[j]] * w_weight[j]
    out[0] = form
    out[1] = state
    out[2] = hit % 2
    return True


# ------------------------------------------------------------------ the agent
# QAgent's dict of values per state: an open-addressing table (keys, rows), rows in the order made.


GOLDEN = np.uint64(11400714819323198485)  # 2**64 / φ: Fibonacci hashing takes the product's high bits


@njit(cache=True)
def _home(state, mask):
    """A state id's home slot in a table of mask + 1 (a power of two, at most 2**32) slots. State ids
    are mixed-radix codes whose low bits are far from uniform; the upper half of their product with
    2**64/φ is not."""
    h = np.uint64(state) * GOLDEN
    return np.int64(h >> np.uint64(32)) & mask


@njit(cache=True)
def h_find(keys, state):
    mask = len(keys) - 1
    i = _home(state, mask)
    while keys[i] != -1:
        if keys[i] == state:
            return i
        i = (i + 1) & mask
    return -1


@njit(cache=True)
def h_insert(keys, rows, state, row):
    mask = len(keys) - 1
    i = _home(state, mask)
    while keys[i] != -1:
        i = (i + 1) & mask
    keys[i] = state
    rows[i] = row


@njit(cache=True)
def rehash(keys, rows):
    bigger = np.full(2 * len(keys), -1, dtype=np.int64)
    bigger_rows = np.zeros(2 * len(keys), dtype=np.int64)
    for i in range(len(keys)):
        if keys[i] != -1:
            h_insert(bigger, bigger_rows, keys[i], rows[i])
    return bigger, bigger_rows


@njit(cache=True)
def grow_rows(q):
    bigger = np.zeros((2 * q.shape[0], q.shape[1]))
    bigger[:q.shape[0]] = q
    return bigger


@njit(cache=True)
def q_argmax(q, row, n):
    """The first best act (`v.index(max(v))`)."""
    best = 0
    m = q[row, 0]
    for i in range(1, n):
        if q[row, i] > m:
            m = q[row, i]
            best = i
    return best


@njit(cache=True)
def q_max(q, row, n):
    m = q[row, 0]
    for i in range(1, n):
        if q[row, i] > m:
            m = q[row, i]
    return m


# ------------------------------------------------------------------ small pieces of generated code
@njit(cache=True)
def never(a, b):
    """`a == b` for values of different kinds: never equal, once both have been computed."""
    return False


@njit(cache=True)
def float_index(a, i, errv):
    """Python refuses a float index, whole or not (a TypeError, which the interpreter reports so)."""
    errv[0] = i
    errv[1] = len(a)
    raise GameRuntimeError("@float-index")


@njit(cache=True)
def table_has(present, key):
    k = int(key)
    return 0 <= k < len(present) and present[k]


@njit(cache=True)
def push(said, sn, act):
    n = sn[0]
    if n >= len(said):
        raise GameRuntimeError("the user says more than 65,536 acts in one turn")
    said[n] = act
    sn[0] = n + 1


# ------------------------------------------------------------------ batched beliefs
@njit(cache=True)
def star_posteriors(prior, ev, has, k, out):
    """The posteriors of many slots (or of one slot in many dialogues) at once: row i of `ev` is a
    slot's product of messages, and out[i] = prior · ev[i] / Σ, as `BeliefTracker.posteriors` gives
    them. Rows without evidence are left as they are; False when a row has probability 0."""
    for i in range(ev.shape[0]):
        if not has[i]:
            continue
        for x in range(k):
            out[i, x] = prior[x] * ev[i, x]
        z = row_sum(out[i], k)
        if not (0.0 < z < math.inf):
            return False
        for x in range(k):
            out[i, x] = out[i, x] / z
    return True


@njit(cache=True)
def star_messages(ev, has, slots, k_nodes, rows, values, confs, k):
    """Recognitions entered as messages on many slots at once: recognition j, on slot slots[j], is value
    values[j] of a node with k_nodes[j] states whose CPT rows are rows[j] (`BeliefTracker._enter_star`)."""
    for j in range(len(slots)):
        s = slots[j]
        c = confs[j]
        kn = k_nodes[j]
        o = (1.0 - c) / (kn - 1) if kn > 1 else 1.0
        d = c - o
        v = values[j]
        if has[s]:
            for x in range(k):
                ev[s, x] = ev[s, x] * (o + d * rows[j, v, x])
        else:
            for x in range(k):
                ev[s, x] = o + d * rows[j, v, x]
            has[s] = True
        m = 0.0
        for x in range(k):
            m = max(m, ev[s, x])
        if 0.0 < m < TINY:
            e = -math.frexp(m)[1]
            for x in range(k):
                ev[s, x] = math.ldexp(ev[s, x], e)


@njit(cache=True)
def h_insert_all(keys, rows, states):
    """Put states[i] at row i of an empty table (keys all -1), as inserting them one by one would."""
    mask = len(keys) - 1
    for r in range(len(states)):
        i = _home(states[r], mask)
        while keys[i] != -1:
            i = (i + 1) & mask
        keys[i] = states[r]
        rows[i] = r
