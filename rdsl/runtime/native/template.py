"""The training loop every generated module shares, with markers where the game's own code goes.

`DIALOGUE` is one dialogue from reset to end, learning; `RUN` is the loop over dialogues around
it. They are compiled as one function, `dialogues(ep0, ep1, ...)`: a training run calls it for
a chunk of dialogues, and a parent game calls it for one dialogue of its sub-game (ep1 = ep0 + 1).
One function and not a call per dialogue, because numba pays about 10 ns per array it hands to a
function that may raise (an increment and a decrement of its reference count, which numba cannot
prune in a function this large): a dialogue of ~60 arrays would pay about 0.8 µs, 40% of a
wayfinding dialogue (measured with numba 0.68 on the development machine).

`#@NAME` lines are replaced by the lines `codegen.Generator` makes for that part of the turn,
indented to the marker (`#@DIALOGUE` by `DIALOGUE`, filled first). Everything a turn does is in
this one function: numba (0.57 and later) pays tens of nanoseconds for each call to a function that
takes the Generator or that may raise, so draws are written out in place (`uniform_block` and
`beta_block` only refill a block of 2048 numbers), and the helpers the loop calls
(`rdsl/runtime/native/support.py`) neither raise nor allocate on their common paths.

Each part mirrors `rdsl/runtime/env.py` (`reset`, `step`, `_perceive`, `_locate`) and
`rdsl/runtime/agent.py` (`choose`, `observe`, `_close`), in the same order of draws and
of floating-point operations.
"""

RUN = '''
@njit(cache=True, nogil=True)
def dialogues(ep0, ep1, E, W, C, A, S, arng, aub, aus, O, ask, P, outc, invoked, pgamma, CH):
    """Dialogues ep0 .. ep1-1, learning: a chunk of a training run (`rdsl.runtime.train.train`), or one
    dialogue of a sub-game its parent invokes (ep1 = ep0 + 1, `invoked`). E is the dialogue's state, W the
    scratch arrays, C the routes, the form cache and which sub-games' `after` evidence counts, A the agent's
    tables (hkeys, hrows, qval, qn), S the settings, the trace and the baseline followed (-1: none), O where
    each dialogue's reward, primitive steps, goal and trace end go (at ep - O[4]).
    P holds the parameters' values (Program.params: an enumeration's as its index in the domain, a number
    as itself), set after the variables' initial values and before `on start`. When invoked, the declared
    outcomes (Program.outcomes, in the same form) go into outc at the end, and the turns' rewards are also
    summed discounted under the parent's gamma: disc = sum_j pgamma ** (j + 1) * r_j.
    CH holds the contexts of the sub-games this game invokes, one (E, W, C, A, S, O, P, outc, episode, its
    trace's end at each of this game's dialogues) each (empty for a game without sub-games): its invoking
    acts call their `dialogues` for one dialogue.
    Returns the next dialogue, the tables A (new arrays when they grew), the last dialogue's (total reward,
    disc, turns, primitive steps (its sub-games' included), whether it reached the goal), and the
    sub-games' tables; it stops early when a trace may not hold another dialogue, and returns
    -(next dialogue) - 1 when asked to stop."""
    #@UNPACK
    loc, perceived, confs, starts, counters, pend, gate, against_v, pconf, pdone, held = W
    route_node, route_value, fcache, after_on = C
    hkeys, hrows, qval, qn = A
    max_turns, alpha0, alpha_decay, alpha_min, gamma, eps0, eps_decay, eps_min, ts, tc, tn, scripted = S
    rewards, turns, goals, te, o0 = O
    #@CH_UNPACK
    where[3] = 1  # this game's dialogue runs (the driver names the deepest game still marked on an error)
    total = 0.0
    disc = 0.0
    n_turns = 0
    k_steps = 0
    reached_goal = False
    for ep in range(ep0, ep1):
        room = tn[0] + max_turns <= len(ts)
        #@CH_ROOM
        if not room:
            where[3] = 0
            #@CH_PACK
            return ep, (hkeys, hrows, qval, qn), total, disc, n_turns, k_steps, reached_goal, cha
        if ask and stop_requested():  # train()'s should_stop, before each dialogue
            where[3] = 0
            #@CH_PACK
            return -ep - 1, (hkeys, hrows, qval, qn), total, disc, n_turns, k_steps, reached_goal, cha
        #@DIALOGUE
        if invoked:
            where[2] = -1
            #@OUTCOMES
        rewards[ep - o0] = total
        turns[ep - o0] = k_steps
        goals[ep - o0] = reached_goal
        te[ep - o0] = tn[0]
        #@CH_ENDS
    where[3] = 0
    #@CH_PACK
    return ep1, (hkeys, hrows, qval, qn), total, disc, n_turns, k_steps, reached_goal, cha
'''

DIALOGUE = '''
# one dialogue (`ep`, the agent's episode, which its schedules read) from reset to end, learning
epsilon = max(eps_min, eps0 * math.pow(eps_decay, float(ep)))
alpha = max(alpha_min, alpha0 * math.pow(alpha_decay, float(ep)))
# DialogueEnv.reset: fields at their first values, variables at their initial values, beliefs empty
fl[:] = 0
xv[:] = XV_INIT
qv[:, :] = QV_INIT
ql[:] = QL_INIT
#@PARAMS
for b in range(N_BELIEFS):
    belief_reset(b, SLOTS, bhas, bfresh, bok)
conf = 1.0
where[0] = ep
where[1] = 0
where[2] = -1
#@ON_START
#@BECOMES_INIT
where[2] = -1
if not locate(fl, fcache, KEY_FIELDS, KEY_STRIDES, FORM_ORDER, GOAL, TERM_START, LIT_START, LIT_FIELD,
              LIT_OFFSET, LIT_SETS, FORM_OFFSET, W_START, W_FIELD, W_WEIGHT, loc):
    raise GameRuntimeError("@no-form")
state = loc[1]
form = loc[0]
p_state = 0
p_form = 0
p_act = 0
has_pending = False
acc = 0.0
steps = 0
total = 0.0
disc = 0.0
n_turns = 0
k_steps = 0  # primitive steps: this game's turns and its sub-games'
reached_goal = False
done = False
while not done:
    where[1] = n_turns + 1
    where[2] = -1
    # QAgent.choose, exploring
    n_allowed = AL_N[form]
    base = AL_START[form]
    if scripted >= 0:  # a baseline (design §2.8): it draws nothing (and the run's alpha is 0: it learns nothing)
        #@BASELINE
    elif n_allowed == 1:
        act = AL_ACTS[base]
    else:
        #@AGENT_UNIFORM
        if explore_u < epsilon:
            #@AGENT_INTEGERS
            act = AL_ACTS[base + explore_k]
        else:
            slot = h_find(hkeys, state)
            if slot < 0:
                act = AL_ACTS[base]
            else:
                act = AL_ACTS[base + q_argmax(qval, hrows[slot], n_allowed)]
    ts[tn[0]] = state
    tc[tn[0]] = form * N_SYSTEM + act
    tn[0] += 1
    # DialogueEnv.step
    reward = 0.0
    dur = 1  # the turn's duration for the semi-Markov step: 1 for a primitive act
    after_g = -1  # the sub-game whose invocation this turn ended (its `observe … after` evidence)
    #@INVOKE_INIT
    conf = 1.0
    #@SYSTEM
    #@RESPOND
    n_said = sn[0]
    # DialogueEnv._perceive: each act through every channel that carries it, then each channel's false
    # alarm (positions n_said.. : channel pos - n_said); an act every carrying channel missed is not perceived
    n_perceived = 0
    if n_said > 0 or HAS_ALARMS or after_g >= 0:
        started = False
        n_pend = 0
        for pos in range(n_said + (N_CHANNELS if HAS_ALARMS else 0)):
            if pos < n_said:
                said_u = said[pos]
                k0 = PL_START[said_u]
                k1 = PL_START[said_u + 1]
                heard_any = k0 == k1  # no channel carries it: perceived exactly
            else:
                said_u = -2
                k0 = pos - n_said
                k1 = k0 + 1 if CH_ALARM[k0] else k0
                heard_any = False
            top = said_u
            top_conf = -1.0
            for k in range(k0, k1):
                pair = -1
                if pos < n_said:
                    ci = PL_CH[k]
                    n_options = PL_OPT_START[k + 1] - PL_OPT_START[k]
                    err_p = pl_err[k]
                    if PL_DYN[k]:  # DialogueEnv._recognise
                        miss_p = pl_miss[k]
                        #@CHANNEL_MISS
                        if miss_p > 0.0:
                            #@MISS_UNIFORM
                            if miss_u < miss_p:
                                continue
                    #@PERCEIVE_UNIFORM
                    wrong = False
                    heard = said_u
                    if PL_CF_START[k + 1] > PL_CF_START[k]:  # a confusion row, walked in order
                        acc_cf = 0.0
                        for j in range(PL_CF_START[k], PL_CF_START[k + 1]):
                            acc_cf += pl_cf[j]
                            if perceive_u < acc_cf:
                                heard = PL_CF_ACT[j]
                                wrong = True
                                break
                    else:
                        if PL_DYN[k]:
                            #@CHANNEL_ERROR
                            pass
                        if perceive_u < err_p and n_options:
                            #@PERCEIVE_INTEGERS
                            heard = PL_OPT[PL_OPT_START[k] + perceive_k]
                            wrong = True
                    if PL_DYN[k]:
                        #@CHANNEL_PAIR
                        pass
                    if pair >= 0:
                        sd = 1 if wrong else 0
                        kind, ca, cb, cj = cp_k[pair, sd], cp_a[pair, sd], cp_b[pair, sd], cp_j[pair, sd]
                    elif wrong:
                        kind, ca, cb, cj = plw_k[k], plw_a[k], plw_b[k], plw_j[k]
                    else:
                        kind, ca, cb, cj = plr_k[k], plr_a[k], plr_b[k], plr_j[k]
                else:  # DialogueEnv._alarm
                    ci = k
                    fa = fa_p[ci]
                    #@ALARM_RATE
                    if not fa > 0.0:
                        continue
                    #@ALARM_UNIFORM
                    if not alarm_u < fa:
                        continue
                    n_fa = FA_START[ci + 1] - FA_START[ci]
                    #@ALARM_INTEGERS
                    heard = FA_ACT[FA_START[ci] + alarm_k]
                    pair = CH_PAIR[ci]
                    #@ALARM_PAIR
                    kind, ca, cb, cj = cp_k[pair, 1], cp_a[pair, 1], cp_b[pair, 1], cp_j[pair, 1]
                heard_any = True
                # the confidence: fixed, Beta (its own stream) or Uniform (the uniform stream)
                if kind == 1:
                    if bs[cj, 0] >= bs[cj, 1]:
                        beta_block(rng, bb[cj], bp[cj, 0], bp[cj, 1])
                        bs[cj, 1] = BLOCK
                        bs[cj, 0] = 0
                    c = bb[cj, bs[cj, 0]]
                    bs[cj, 0] += 1
                elif kind == 2:
                    #@CONFIDENCE_UNIFORM
                    c = ca + (cb - ca) * confidence_u
                else:
                    c = ca
                for b in range(N_BELIEFS):
                    node = route_node[b, ci, heard]
                    if node < 0:
                        continue
                    if not started:
                        conf = 1.0
                        #@STARTS
                        counters[:, :] = 0
                        started = True
                    ko = OBS_OF[b, ci, heard]
                    if not gate[b, ko]:  # observe … when: no evidence, and no slot taken
                        continue
                    value = route_value[b, ci, heard]
                    against = against_v[b, ko] >= 0
                    if against:
                        value = against_v[b, ko]
                    slot = starts[b] + counters[b, ci]
                    counters[b, ci] += 1
                    if 0 <= slot < SLOTS[b]:
                        if n_pend >= pend.shape[0]:
                            raise GameRuntimeError("more than 65,536 recognitions for beliefs in one turn")
                        pend[n_pend, 0] = b
                        pend[n_pend, 1] = node
                        pend[n_pend, 2] = slot
                        pend[n_pend, 3] = value
                        pend[n_pend, 4] = 1 if against else 0
                        pconf[n_pend] = c
                        n_pend += 1
                if c > top_conf:
                    top = heard
                    top_conf = c
            if heard_any:
                perceived[n_perceived] = top
                confs[n_perceived] = top_conf if top_conf >= 0 else 1.0
                n_perceived += 1
        #@AFTER
        if n_pend:
            enter_pending(pend, pconf, pdone, n_pend, bev, bhas, bfresh, bok, NODE_K, NODE_ROWS, NODE_LIFT, K)
    if n_perceived == 0 and SILENCE >= 0:
        perceived[0] = SILENCE
        confs[0] = 1.0
        n_perceived = 1
    for i in range(n_perceived):
        u = perceived[i]
        conf = confs[i]
        #@USER
    conf = 1.0
    #@END_TURN
    #@BECOMES
    n_turns += 1
    where[2] = -1
    if not locate(fl, fcache, KEY_FIELDS, KEY_STRIDES, FORM_ORDER, GOAL, TERM_START, LIT_START, LIT_FIELD,
                  LIT_OFFSET, LIT_SETS, FORM_OFFSET, W_START, W_FIELD, W_WEIGHT, loc):
        raise GameRuntimeError("@no-form")
    nxt = loc[1]
    next_form = loc[0]
    if loc[2]:
        done = True
        reached_goal = True
        #@GOAL
    elif n_turns >= max_turns:
        done = True
    # QAgent.observe
    if DECIDES[form]:
        if has_pending:
            c_state, c_form = state, form
            #@CLOSE
        p_state = state
        p_form = form
        p_act = POS[form, act]
        has_pending = True
        acc = 0.0
        steps = 0
    if has_pending:
        #@AGENT_REWARD
        acc += math.pow(gamma, float(steps)) * agent_r
        steps += dur
    if done and has_pending:
        c_state, c_form = 0, -1
        #@CLOSE
        has_pending = False
    state = nxt
    form = next_form
    total += reward
    #@TOTAL
    if invoked:
        disc += math.pow(pgamma, float(k_steps + 1)) * reward
    k_steps += dur
'''

CLOSE = '''
# QAgent._close: the semi-Markov update of the pending decision, bootstrapping from (c_state, c_form)
target = acc
if c_form >= 0:
    slot = h_find(hkeys, c_state)
    if slot >= 0:
        target += math.pow(gamma, float(steps)) * q_max(qval, hrows[slot], AL_N[c_form])
    else:
        target += math.pow(gamma, float(steps)) * 0.0
slot = h_find(hkeys, p_state)
if slot >= 0:
    row = hrows[slot]
else:
    row = qn[0]
    if row >= qval.shape[0]:
        qval = grow_rows(qval)
    if 2 * (row + 1) > len(hkeys):
        hkeys, hrows = rehash(hkeys, hrows)
    qval[row, :] = 0.0
    h_insert(hkeys, hrows, p_state, row)
    qn[0] = row + 1
qval[row, p_act] += alpha * (target - qval[row, p_act])
'''
