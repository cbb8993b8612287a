"""The part of every generated module that is the same for all games: beliefs, perception, the training loop.

It reads the game's tables as module globals (PL_* the channel plans, SLOTS/K/PRIOR/…
the star beliefs, FORM_*/LIT_* the logical forms, AL_*/POS/DECIDES the agent's masks)
and calls the generated functions (`on_start`, `system`, `respond`, `user`, `end_turn`,
`becomes`, `goal_reward`, `belief_starts`). Each piece mirrors `rdsl/runtime/env.py`,
`beliefs.py` and `agent.py`, in the same order of draws and of floating-point operations.
"""

TEMPLATE = '''

@njit(cache=True)
def belief_reset(b, E):
    FIELDS = E
    for i in range(SLOTS[b]):
        bhas[b, i] = False
        bfresh[b, i] = False
    bok[b] = False


@njit(cache=True)
def belief_summary(b, E):
    FIELDS = E
    if not bok[b]:
        star_summarise(b, SLOTS[b], K[b], PRIOR, bev, bhas, bfresh, btop, btopv, TO_VALUE, KEEP, best, bestn,
                       bscore)
        bok[b] = True


@njit(cache=True)
def belief_estimate(b, E):
    belief_summary(b, E)
    FIELDS = E
    return best[b, :bestn[b]]


@njit(cache=True)
def belief_score(b, E):
    belief_summary(b, E)
    FIELDS = E
    return bscore[b]


@njit(cache=True)
def perceive(E, route_node, route_value, n_said, perceived, confs, starts, counters, pend, pconf, pdone):
    """`DialogueEnv._perceive`: each act through every channel that carries it; the recognitions
    that concern a belief gathered per belief and node (nodes in order of first use), then entered."""
    FIELDS = E
    if n_said == 0:
        if SILENCE >= 0:
            perceived[0] = SILENCE
            confs[0] = 1.0
            return 1
        return 0
    started = False
    n_pend = 0
    for pos in range(n_said):
        u = said[pos]
        top = u
        top_conf = -1.0
        for k in range(PL_START[u], PL_START[u + 1]):
            ci = PL_CH[k]
            n_options = PL_OPT_START[k + 1] - PL_OPT_START[k]
            if uniform(rng, ub, us) < PL_ERR[k] and n_options:
                heard = PL_OPT[PL_OPT_START[k] + integers(rng, ub, us, n_options)]
                conf = confidence(PL_WK[k], PL_WA[k], PL_WB[k], PL_WJ[k], rng, ub, us, bb, bs, bp)
            else:
                heard = u
                conf = confidence(PL_RK[k], PL_RA[k], PL_RB[k], PL_RJ[k], rng, ub, us, bb, bs, bp)
            for b in range(N_BELIEFS):
                node = route_node[b, ci, heard]
                if node < 0:
                    continue
                if not started:
                    belief_starts(E, starts)
                    counters[:, :] = 0
                    started = True
                slot = starts[b] + counters[b, ci]
                counters[b, ci] += 1
                if 0 <= slot < SLOTS[b]:
                    if n_pend >= pend.shape[0]:
                        raise GameRuntimeError("more than 65,536 recognitions for beliefs in one turn")
                    pend[n_pend, 0] = b
                    pend[n_pend, 1] = node
                    pend[n_pend, 2] = slot
                    pend[n_pend, 3] = route_value[b, ci, heard]
                    pconf[n_pend] = conf
                    n_pend += 1
            if conf > top_conf:
                top = heard
                top_conf = conf
        perceived[pos] = top
        confs[pos] = top_conf if top_conf >= 0 else 1.0
    # node by node in order of first use (products of floats depend on their order)
    pdone[:n_pend] = False
    for i in range(n_pend):
        if pdone[i]:
            continue
        b, node = pend[i, 0], pend[i, 1]
        for j in range(i, n_pend):
            if not pdone[j] and pend[j, 0] == b and pend[j, 1] == node:
                star_enter(bev, bhas, bfresh, b, pend[j, 2], NODE_K[b, node], NODE_ROWS[b, node], NODE_LIFT[b, node],
                           pend[j, 3], pconf[j], K[b])
                pdone[j] = True
        bok[b] = False
    return n_said


@njit(cache=True)
def run(ep0, ep1, E, route_node, route_value, max_turns, alpha0, alpha_decay, alpha_min, gamma, eps0, eps_decay,
        eps_min, arng, aub, aus, qkeys, qval, qn, rewards, turns, ts, tc, tn, te, te0, fcache):
    """Dialogues ep0 .. ep1-1 of a training run (`rdsl.runtime.train.train`); returns the next
    dialogue and the value table (a new array when it grew). It stops early when the trace
    may not hold another dialogue."""
    FIELDS = E
    loc = np.zeros(3, dtype=np.int64)
    perceived = np.empty(len(said), dtype=np.int64)
    confs = np.empty(len(said))
    starts = np.zeros(max(N_BELIEFS, 1), dtype=np.int64)
    counters = np.zeros((max(N_BELIEFS, 1), max(N_CHANNELS, 1)), dtype=np.int64)
    pend = np.empty((len(said), 4), dtype=np.int64)
    pconf = np.empty(len(said))
    pdone = np.empty(len(said), dtype=np.bool_)
    held = np.zeros(max(N_BECOMES, 1), dtype=np.bool_)
    for ep in range(ep0, ep1):
        if tn[0] + max_turns > len(ts):
            return ep, qval
        epsilon = max(eps_min, eps0 * math.pow(eps_decay, float(ep)))
        alpha = max(alpha_min, alpha0 * math.pow(alpha_decay, float(ep)))
        # reset: fields at their first values, variables at their initial values, beliefs empty
        fl[:] = 0
        xv[:] = XV_INIT
        qv[:, :] = QV_INIT
        ql[:] = QL_INIT
        for b in range(N_BELIEFS):
            belief_reset(b, E)
        on_start(E)
        for k in range(N_BECOMES):
            held[k] = False
        if N_BECOMES:
            becomes(E, held, False)
        locate(fl, fcache, KEY_FIELDS, KEY_STRIDES, FORM_ORDER, GOAL, TERM_START, LIT_START, LIT_FIELD, LIT_OFFSET,
               LIT_SETS, FORM_OFFSET, W_START, W_FIELD, W_WEIGHT, loc)
        state, form = loc[1], loc[0]
        pending = np.zeros(2, dtype=np.int64)
        pending_act = 0
        has_pending = False
        acc = 0.0
        steps = 0
        total = 0.0
        n_turns = 0
        done = False
        while not done:
            act = choose(state, form, epsilon, AL_START, AL_N, AL_ACTS, qkeys, qval, arng, aub, aus)
            ts[tn[0]] = state
            tc[tn[0]] = form * N_SYSTEM + act
            tn[0] += 1
            # the turn (DialogueEnv.step)
            reward = system(act, E, 0.0)
            n_said = respond(act, E)
            n_perceived = perceive(E, route_node, route_value, n_said, perceived, confs, starts, counters, pend,
                                   pconf, pdone)
            for i in range(n_perceived):
                reward = user(perceived[i], confs[i], E, reward)
            end_turn(E)
            if N_BECOMES:
                reward += becomes(E, held, True)
            n_turns += 1
            locate(fl, fcache, KEY_FIELDS, KEY_STRIDES, FORM_ORDER, GOAL, TERM_START, LIT_START, LIT_FIELD,
                   LIT_OFFSET, LIT_SETS, FORM_OFFSET, W_START, W_FIELD, W_WEIGHT, loc)
            nxt, next_form = loc[1], loc[0]
            if loc[2]:
                done = True
                reward = goal_reward(E, reward)
            elif n_turns >= max_turns:
                done = True
            # the agent (QAgent.observe)
            if DECIDES[form]:
                if has_pending:
                    qval = q_close(qkeys, qval, qn, pending_row(pending, pending_act), acc, steps, state, form, alpha,
                                 gamma, AL_N)
                pending[0] = state
                pending[1] = form
                pending_act = POS[form, act]
                has_pending = True
                acc = 0.0
                steps = 0
            if has_pending:
                acc += math.pow(gamma, float(steps)) * reward
                steps += 1
            if done and has_pending:
                qval = q_close(qkeys, qval, qn, pending_row(pending, pending_act), acc, steps, 0, -1, alpha, gamma, AL_N)
                has_pending = False
            state, form = nxt, next_form
            total += reward
        rewards[ep] = total
        turns[ep] = n_turns
        te[ep - te0] = tn[0]
    return ep1, qval


@njit(cache=True)
def pending_row(pending, act):
    out = np.empty(3, dtype=np.int64)
    out[0] = pending[0]
    out[1] = pending[1]
    out[2] = act
    return out
'''
