"""Exact references and baselines for `stints.StintEnv`.

- `expectimax`: backward induction over the whole lattice (lap, fuel quanta, tyre age, compound, compounds used,
  SC age), the expectation over the SC process, the min over actions, then the grid decision. Exact: the
  state space is finite and is the env's own (see the stints module doc).
- `hindsight`: the same backup knowing the race's SC laps: the least T_total any strategy could get on that
  race, a lower bound per race (vmap over races).
- Baselines on the same sampled races: the best fixed threshold rule, the best open-loop plan, and the
  open-loop plan that brings a stop forward to a SC lap.
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxrace.sim import stints as S


# ------------------------------------------------------------------------------------------- the backup
def _terminal(config: S.StintConfig, j: int) -> jax.Array:
    """(F, A, C, U, j) value after the flag: the DQ penalty where fewer than two compounds were driven."""
    shape = (config.fuel_quanta + 1, config.max_age + 1, len(S.COMPOUNDS), config.used_states, j)
    if not config.require_two_compounds:
        return jnp.zeros(shape, jnp.float32)
    dq = jnp.where(S.popcount3(jnp.arange(config.used_states)) < 2, config.dq_penalty_s, 0.0)
    return jnp.broadcast_to(dq[None, None, None, :, None], shape).astype(jnp.float32)


def _backup(params: S.StintParams, config: S.StintConfig, cont: jax.Array, sc: jax.Array):
    """One lap of backward induction.

    cont (F, A, C, U, J): for each SC state j of this lap, the expected value at the start of the next lap of
    each post-decision state (fuel quanta, age, compound, used). sc (J,): whether this lap is under a SC.
    Returns (value, action), both (F, A, C, U, J): the least expected time from the start of this lap, and the
    decision at its pit entry (ties stay out).
    """
    f_n, a_n, c_n, u_n, j_n = cont.shape
    fuel, age, comp = jnp.arange(f_n), jnp.arange(a_n), jnp.arange(c_n)
    used, sc_state = jnp.arange(u_n), jnp.arange(j_n)
    options = jnp.asarray(config.option_quanta)
    n_fill = options.shape[0]
    bit = (1 << comp) if config.require_two_compounds else jnp.zeros_like(comp)

    # A stop at fuel f' (entry) puts the car at (max(f', fill), age 0, new compound, same used).
    filled = jnp.maximum(fuel[:, None], options[None, :])  # (F, nF)
    after = cont[:, 0][filled]  # (F, nF, C, U, J)
    cost = S.stop_cost_s(fuel[:, None, None, None, None], options[None, :, None, None, None], sc, params, config)
    box = (after + cost).transpose(0, 3, 4, 2, 1).reshape(f_n, u_n, j_n, c_n * n_fill)  # (F, U, J, C * nF)
    box_value, box_action = jnp.min(box, -1), 1 + jnp.argmin(box, -1)  # (F, U, J): action 1 + c * nF + f

    need = S.lap_need(sc)  # (J,)
    f_post = jnp.clip(fuel[:, None] - need, 0, f_n - 1)[:, None, None, None, :]
    a_post = jnp.clip(age[:, None] + need, 0, a_n - 1)[None, :, None, None, :]
    u_post = (used[None, :] | bit[:, None])[None, None, :, :, None]
    c_idx, j_idx = comp[None, None, :, None, None], sc_state[None, None, None, None, :]
    stay = cont[f_post, a_post, c_idx, u_post, j_idx]
    pit = box_value[f_post, u_post, j_idx]
    lap_s = jnp.where(sc, params.sc_lap_s,
                      S.green_lap_s(fuel[:, None, None], age[None, :, None], comp[None, None, :], params,
                                    config)[..., None, None])
    dnf = (fuel[:, None] < need)[:, None, None, None, :]
    value = jnp.where(dnf, config.dnf_penalty_s, lap_s + jnp.minimum(stay, pit))
    action = jnp.where(~dnf & (pit < stay), box_action[f_post, u_post, j_idx], S.STAY_OUT)
    return value, action


def _grid(value0: jax.Array, config: S.StintConfig):
    """(value, action) of the grid decision from the lap-0 values (F, A, C, U) (lap 0 is always green)."""
    options = jnp.asarray(config.option_quanta)
    starts = value0[options, 0, :, 0].T.reshape(-1)  # (C * nF): action 1 + c * nF + f
    default = value0[config.fuel_quanta, 0, S.MEDIUM, 0]
    candidates = jnp.concatenate([default[None], starts])
    return jnp.min(candidates), jnp.argmin(candidates)


# --------------------------------------------------------------------------------------------- expectimax
@struct.dataclass
class Expectimax:
    value: jax.Array  # the least expected T_total from the grid (s)
    grid_action: jax.Array
    actions: jax.Array  # (N, F, A, C, U, J) int8: the decision at lap k's pit entry, by the state at lap start
    values: jax.Array  # (N, F, A, C, U, J): the least expected time from the start of lap k


def expectimax(params: S.StintParams, config: S.StintConfig) -> Expectimax:
    """The optimal strategy against the SC process (jit-able; config static)."""
    S.validate_if_concrete(params)
    j_n = config.sc_length[1] + 1
    sc = jnp.arange(j_n) > 0

    def lap(value_next, k):
        # the next lap's SC state is drawn given this lap's: cont[..., i] = sum_j P[i, j] V_{k+1}[..., j]
        cont = jnp.einsum("facuj,ij->facui", value_next, S.sc_transition(params.sc_rate, k + 1, config))
        value, action = _backup(params, config, cont, sc)
        return value, (value, action.astype(jnp.int8))

    laps = jnp.arange(config.race_laps)[::-1]
    value0, (values, actions) = jax.lax.scan(lap, _terminal(config, j_n), laps)
    value, grid_action = _grid(value0[..., 0], config)
    return Expectimax(value=value, grid_action=grid_action, actions=actions[::-1], values=values[::-1])


def table_policy(result: Expectimax, config: S.StintConfig):
    """The expectimax strategy as `policy(obs, state) -> action` (it reads the state's lattice point)."""

    def policy(obs, state):
        k = jnp.clip(state.lap, 0, config.race_laps - 1)
        used = state.used if config.require_two_compounds else 0
        action = result.actions[k, jnp.clip(state.fuel, 0, config.fuel_quanta), jnp.clip(state.age, 0, config.max_age),
                                state.compound, used, jnp.clip(state.sc_laps[k], 0, config.sc_length[1])]
        return jnp.where(state.on_grid, result.grid_action, action.astype(jnp.int32))

    return policy


def hindsight(params: S.StintParams, config: S.StintConfig, sc_mask: jax.Array) -> jax.Array:
    """Least T_total on the race with these SC laps (race_laps,) bool, known in advance (vmap over races)."""

    def lap(value_next, sc):
        value, _ = _backup(params, config, value_next, sc[None])
        return value, None

    value0, _ = jax.lax.scan(lap, _terminal(config, 1), jnp.asarray(sc_mask, bool)[::-1])
    return _grid(value0[..., 0], config)[0]


# ----------------------------------------------------------------------------------------- fixed rules
@struct.dataclass
class FixedRule:
    """Box when the tyre level at the pit entry is below theta (not with fewer than end_guard laps to go) or
    the fuel will not last the next green lap; start on start_compound filled to fuel_options[start_fill];
    stop for stop_compound, filled to fuel_options[stop_fill] or the smallest option covering the remaining
    green laps, whichever is less. Ignores safety cars (beyond what they save in fuel and wear)."""

    theta: jax.Array
    end_guard: jax.Array
    start_compound: jax.Array
    start_fill: jax.Array
    stop_compound: jax.Array
    stop_fill: jax.Array


def fixed_rule_policy(rule: FixedRule, params: S.StintParams, config: S.StintConfig):
    n_fill = len(config.fuel_options)

    def policy(obs, state):
        sc = state.sc_mask[jnp.clip(state.lap, 0, config.race_laps - 1)]
        need = S.lap_need(sc)
        fuel = state.fuel - need
        tyre = S.tyre_level(fuel, state.age + need, state.compound, params, config)
        laps_after = config.race_laps - 1 - state.lap
        box = ((fuel < 2) | ((tyre < rule.theta) & (laps_after >= rule.end_guard))) & (laps_after >= 1)
        cover, _ = S.cover_fill(2 * laps_after, config)  # fill-to level for the rest
        fill = jnp.minimum(rule.stop_fill, cover)
        stop = 1 + rule.stop_compound * n_fill + fill
        start = 1 + rule.start_compound * n_fill + rule.start_fill
        return jnp.where(state.on_grid, start, jnp.where(box, stop, S.STAY_OUT))

    return policy


def fixed_rule_grid(config: S.StintConfig, thetas=None, end_guards=(0, 2, 4), fill_caps: bool = True) -> FixedRule:
    """Every rule of the family on a grid (a FixedRule of (M,) arrays). fill_caps=False: the plain family
    (start full; at a stop the smallest option covering the rest of the race, else the largest)."""
    thetas = np.round(np.arange(0.0, 0.61, 0.05), 3) if thetas is None else np.asarray(thetas)
    c = range(len(S.COMPOUNDS))
    f = range(len(config.fuel_options)) if fill_caps else [len(config.fuel_options) - 1]
    rows = np.array(list(itertools.product(thetas, end_guards, c, f, c, f)), np.float64)
    return FixedRule(theta=jnp.asarray(rows[:, 0], jnp.float32),
                     **{name: jnp.asarray(rows[:, i + 1], jnp.int32) for i, name in
                        enumerate(("end_guard", "start_compound", "start_fill", "stop_compound", "stop_fill"))})


def best_fixed_rule(params, config, sc_laps, rules: FixedRule | None = None, search_races: int = 128, top: int = 16):
    """Best rule by mean T_total on the races (R, N) of SC ages: every rule on the first search_races races,
    the `top` best of those on all. Returns (rule, its RaceStats on all races, rules searched)."""
    rules = fixed_rule_grid(config) if rules is None else rules
    count = rules.theta.shape[0]

    def mean_on(rule, races):
        return S.evaluate_sc(fixed_rule_policy(rule, params, config), params, config, races).mean_t_total

    search = jax.lax.map(lambda rule: mean_on(rule, sc_laps[:search_races]), rules, batch_size=64)
    shortlist = jax.tree_util.tree_map(lambda x: x[jnp.argsort(search)[:top]], rules)
    full = jax.lax.map(lambda rule: mean_on(rule, sc_laps), shortlist)
    best = jax.tree_util.tree_map(lambda x: x[jnp.argmin(full)], shortlist)
    return best, S.evaluate_sc(fixed_rule_policy(best, params, config), params, config, sc_laps), count


# ------------------------------------------------------------------------------------------ open-loop plans
MAX_STOPS = 4  # the default 8-lap tank needs 3 stops in 25 laps: plans up to one more than that


@struct.dataclass
class Plan:
    """A race engineer's plan: stop laps (decided at the pit entry of lap k, 0-based; race_laps = none),
    the compound and the fill option of each stint (stint 0 = the grid's)."""

    stop_laps: jax.Array  # (MAX_STOPS,) int32 ascending
    compounds: jax.Array  # (MAX_STOPS + 1,)
    fills: jax.Array  # (MAX_STOPS + 1,)


def plan_policy(plan: Plan, config: S.StintConfig, sc_window: int = 0):
    """Race the plan whatever happens. With sc_window > 0: on a SC lap, the next planned stop, if due within
    sc_window laps, is brought forward to now, filled to cover the longer stint (only if an option covers it);
    the plan's later stops stay where they were. The plan's progress is read from state.stops."""
    n, n_fill = config.race_laps, len(config.fuel_options)

    def planned(i):
        return jnp.where(i < MAX_STOPS, plan.stop_laps[jnp.clip(i, 0, MAX_STOPS - 1)], n)

    def policy(obs, state):
        i, lap = state.stops, state.lap
        due = planned(i)
        sc = state.sc_mask[jnp.clip(lap, 0, n - 1)]
        stint = jnp.minimum(planned(i + 1), n - 1) - lap  # green laps to the stop after, if boxing now
        early_fill, covered = S.cover_fill(2 * stint, config)
        early = sc & (due > lap) & (due < n) & (due - lap <= sc_window) & covered  # due == n: no stop left
        fill = jnp.where(early, early_fill, plan.fills[jnp.clip(i + 1, 0, MAX_STOPS)])
        stop = 1 + plan.compounds[jnp.clip(i + 1, 0, MAX_STOPS)] * n_fill + fill
        start = 1 + plan.compounds[0] * n_fill + plan.fills[0]
        return jnp.where(state.on_grid, start, jnp.where((lap == due) | early, stop, S.STAY_OUT))

    return policy


def enumerate_plans(params: S.StintParams, config: S.StintConfig, max_stops: int = MAX_STOPS):
    """Every plan with 0..max_stops stops (stop laps 0..N-2, any compound per stint), each stint filled to the
    smallest option covering its green laps (carrying more only costs mass and refuel time when no SC
    comes; a plan no option can fuel is left out). Returns (Plan of (P,) arrays, cliff laps (P,), stops (P,),
    shortest stint (P,)): cliff laps = green laps started below the compound's cliff level when no SC comes."""
    n = config.race_laps
    options = np.asarray(config.option_quanta)
    wear, cliff = np.asarray(params.wear_per_lap, np.float64), np.asarray(params.cliff, np.float64)
    heavy, q = float(params.wear_fuel), config.fuel_quanta
    # below[L, c, f]: green laps of an L-lap stint on c filled to option f started below the cliff. Lap t starts
    # at age 2t with F - 2t quanta, so at level 1 - wear * t * (1 + wear_fuel * (F - t) / fuel_quanta) (S.tyre_level)
    t = np.arange(n)[None, :, None]
    level = 1 - wear[:, None, None] * t * (1 + heavy * (options[None, None, :] - t) / q)  # (C, t, nF)
    under = (level < cliff[:, None, None] - 1e-9).astype(np.int64)
    below = np.concatenate([np.zeros_like(under[:, :1]), np.cumsum(under, 1)], 1).transpose(1, 0, 2)  # (L, C, nF)
    stops_l, comps_l, fills_l, cliffs_l, count_l, short_l = [], [], [], [], [], []
    for s in range(max_stops + 1):
        combos = list(itertools.combinations(range(n - 1), s))
        laps = np.array(combos, np.int64).reshape(len(combos), s)
        bounds = np.concatenate([np.full((len(laps), 1), -1), laps, np.full((len(laps), 1), n - 1)], 1)
        lengths = np.diff(bounds, axis=1)  # (L, s + 1) laps per stint
        fill = np.argmax(options[None, None, :] >= 2 * lengths[..., None], -1)
        ok = np.all(options.max() >= 2 * lengths, 1)
        laps, lengths, fill = laps[ok], lengths[ok], fill[ok]
        comps = np.array(list(itertools.product(range(len(S.COMPOUNDS)), repeat=s + 1)), np.int64)
        i, j = np.meshgrid(np.arange(len(laps)), np.arange(len(comps)), indexing="ij")
        i, j = i.ravel(), j.ravel()
        c = comps[j]
        cliffs_l.append(below[lengths[i], c, fill[i]].sum(1))
        pad = MAX_STOPS - s
        stops_l.append(np.concatenate([laps[i], np.full((len(i), pad), n)], 1))
        comps_l.append(np.concatenate([c, np.repeat(c[:, -1:], pad, 1)], 1))
        fills_l.append(np.concatenate([fill[i], np.zeros((len(i), pad), np.int64)], 1))
        count_l.append(np.full(len(i), s))
        short_l.append(lengths[i].min(1))
    plans = Plan(*(jnp.asarray(np.concatenate(x), jnp.int32) for x in (stops_l, comps_l, fills_l)))
    return plans, np.concatenate(cliffs_l), np.concatenate(count_l), np.concatenate(short_l)


def plans_t_total(plans: Plan, params, config, sc_laps, sc_window: int = 0, batch_size: int = 64):
    """(P, R) T_total of each plan on each race (R, N)."""

    def one(plan):
        return S.evaluate_sc(plan_policy(plan, config, sc_window), params, config, sc_laps).t_total

    return jax.lax.map(one, plans, batch_size=batch_size)


def take(tree, index):
    return jax.tree_util.tree_map(lambda x: x[index], tree)


@struct.dataclass
class OpenLoopSearch:
    best: Plan  # best open-loop plan by mean T_total on the races
    best_t: jax.Array  # (R,)
    sc_best: Plan  # best plan + SC box (over the shortlist x windows)
    sc_window: int = struct.field(pytree_node=False)
    sc_best_t: jax.Array  # (R,)
    worst: Plan  # worst sensible plan
    worst_t: jax.Array  # (R,)
    searched: int = struct.field(pytree_node=False, default=0)


def search_open_loop(params, config, sc_laps, top: int = 256, windows=(1, 2, 3, 4), max_stops: int = MAX_STOPS,
                     min_stint: int = 3):
    """Every plan of enumerate_plans is raced with no SC; the `top` best of those (and the `top` worst
    sensible ones: 1 to max_stops stops, at most one lap below the cliff, no stint shorter than min_stint laps, no DQ)
    are raced on all races (R, N); the best and worst by mean T_total are reported, and the best of the top
    plans with the SC box for each window."""
    plans, cliff_laps, stop_count, shortest = enumerate_plans(params, config, max_stops)
    green = jnp.zeros((1, config.race_laps), jnp.int32)
    nominal = np.asarray(plans_t_total(plans, params, config, green, batch_size=4096)[:, 0])
    sensible = ((stop_count >= 1) & (cliff_laps <= 1) & (shortest >= min_stint)
                & (nominal < min(config.dnf_penalty_s, config.dq_penalty_s)))
    order = np.argsort(nominal, kind="stable")
    shortlist = take(plans, order[:top])
    worst_ids = np.flatnonzero(sensible)[np.argsort(-nominal[sensible], kind="stable")[:top]]
    if not len(worst_ids):  # a race too short for any sensible plan: the worst of the best ones stands in
        worst_ids = order[:top][-1:]
    worst_list = take(plans, worst_ids)

    times = plans_t_total(shortlist, params, config, sc_laps)
    b = int(jnp.argmin(times.mean(1)))
    worst_times = plans_t_total(worst_list, params, config, sc_laps)
    w = int(jnp.argmax(worst_times.mean(1)))
    sc_means, sc_times = [], []
    for window in windows:
        t = plans_t_total(shortlist, params, config, sc_laps, sc_window=window)
        sc_times.append(t)
        sc_means.append(t.mean(1))
    sc_means = jnp.stack(sc_means)
    wi, si = np.unravel_index(int(jnp.argmin(sc_means)), sc_means.shape)
    return OpenLoopSearch(best=take(shortlist, b), best_t=times[b], sc_best=take(shortlist, int(si)),
                          sc_window=int(windows[wi]), sc_best_t=sc_times[wi][si], worst=take(worst_list, w),
                          worst_t=worst_times[w], searched=int(len(nominal)))


def describe_plan(plan: Plan, config: S.StintConfig) -> str:
    """'medium 1/2 -> L9 soft 2/3 -> ...': each stint's compound and fill, with the lap (1-based) it starts."""
    parts = []
    stops = [int(x) for x in np.asarray(plan.stop_laps) if int(x) < config.race_laps]
    for i in range(len(stops) + 1):
        c = S.COMPOUNDS[int(plan.compounds[i])]
        fill = config.fuel_options[int(plan.fills[i])]
        start = "grid" if i == 0 else f"box L{stops[i - 1] + 1}"
        parts.append(f"{start}: {c} fill {fill:.3g}")
    return " | ".join(parts)
