"""The two layers together in the full env (jaxrace.race.full_race): strategist calls, pit service, the lap log and
T_total bookkeeping, on the scripted expert (no frames, so it is cheap)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxrace.learn.networks import PitMLP
from jaxrace.race import evaluate, full_race
from jaxrace.race import report as race_eval
from jaxrace.race.full_race import PitStrategy
from jaxrace.sim import strategy
from jaxrace.sim.env import EnvConfig, RaceEnv
from jaxrace.sim.track import TrackConfig

LAPS = 3
ENV = RaceEnv(EnvConfig(num_cars=1))
PARAMS = ENV.default_params()
TRACK = evaluate.held_out_track(1001, TrackConfig())


@pytest.fixture(scope="module")
def expert_races():
    race = full_race.make_race(ENV, ("expert",), laps=LAPS, repeat=2, max_decisions=3000, trace_every=5)
    strategies = full_race.stack([
        PitStrategy.fixed_plan([0, 1, 0]),  # box on lap 2
        PitStrategy.never(LAPS),
        PitStrategy.threshold(1.01, LAPS),  # always below: box every lap
        PitStrategy.threshold(0.0, LAPS),  # never below: never box
    ])
    run = jax.jit(jax.vmap(lambda s: race(TRACK, PARAMS, jax.tree_util.tree_map(lambda x: x[None], s))))
    return jax.tree_util.tree_map(np.asarray, run(strategies))


def test_plan_boxes_on_its_lap_and_the_clock_adds_up(expert_races):
    log = jax.tree_util.tree_map(lambda x: x[0], expert_races)
    assert log.finished[0] and not log.crashed[0] and log.laps_done[0] == LAPS
    assert log.box_called[0].tolist() == [False, True, False]
    assert log.pitted[0].tolist() == [False, True, False] and log.stops[0] == 1
    assert log.pit_time[0] == pytest.approx(float(PARAMS.race.pit_time))
    # T_total = sum of the lap times (the clock starts at the line), and the stop lap carries the 15 s
    assert log.race_time[0] == pytest.approx(log.lap_time[0].sum(), abs=1e-3)
    assert log.lap_time[0, 1] > log.lap_time[0, 2] + float(PARAMS.race.pit_time)
    # refilled at the stop: the lap-2 line reads near full, lap 1 and 3 lower
    assert log.fuel_at_line[0, 1] > 0.95 and log.tire_at_line[0, 1] > 0.95
    assert log.fuel_at_line[0, 0] < 0.9 and log.fuel_at_line[0, 2] < 0.9


def test_thresholds_and_never(expert_races):
    plan, never, always, zero = (jax.tree_util.tree_map(lambda x, i=i: x[i], expert_races) for i in range(4))
    assert never.stops[0] == 0 and zero.stops[0] == 0 and not never.pitted.any()
    assert always.stops[0] == LAPS and always.box_called[0].all()
    assert never.race_time[0] == pytest.approx(zero.race_time[0])
    # one stop costs about the pit time plus the pit lane, no more (lap 1 is identical up to the call)
    extra = plan.race_time[0] - never.race_time[0]
    assert float(PARAMS.race.pit_time) < extra < float(PARAMS.race.pit_time) + 8.0
    # the trace sampled fuel going down and the refill
    n = int(plan.trace["chunks"])
    fuel = plan.trace["fuel"][:n, 0]
    assert n > 10 and plan.trace["pit_served"][:n, 0].sum() == 1 and np.max(np.diff(fuel)) > 0.1


def test_a_crawling_car_is_timed_out_after_its_first_lap_s_share_of_the_allowance():
    # the expert at a tenth of its pace cannot complete a lap in 200 decisions (the lap's share of 600): the race
    # ends there, not after all 600
    race = full_race.make_race(ENV, ("expert",), laps=3, repeat=2, max_decisions=600, trace_every=5, expert_pace=0.1)
    log = jax.jit(lambda: race(TRACK, PARAMS, jax.tree_util.tree_map(lambda x: x[None], PitStrategy.never(3))))()
    assert race_eval.outcome(jax.tree_util.tree_map(lambda x: np.asarray(x)[None, None], log), 0, 0) == "timed out"
    assert int(log.laps_done[0]) == 0 and 200 <= int(log.decisions) < 205
    assert float(log.progress[0]) > 10.0  # it was moving


def test_box_decision_per_kind():
    net = PitMLP(hidden=(8,))
    params = net.init(jax.random.PRNGKey(0), jnp.zeros((3,)))
    obs = jnp.array([[0.9, 0.8, 1.0], [0.1, 0.5, 0.5], [0.6, 0.2, 0.3]])
    laps_done = jnp.array([0, 1, 2])
    kinds = [
        (PitStrategy.threshold(0.3, 3), [False, True, True]),
        (PitStrategy.fixed_plan([1, 0, 1]), [True, False, True]),
        (PitStrategy.never(3), [False, False, False]),
    ]
    for single, expected in kinds:
        strat = jax.tree_util.tree_map(lambda x: jnp.stack([x] * 3), single)
        assert full_race.box_decision(strat, obs, laps_done, net, params).tolist() == expected
    learned = jax.tree_util.tree_map(lambda x: jnp.stack([x] * 3), PitStrategy.learned(3))
    logits, _ = net.apply(params, obs)
    assert full_race.box_decision(learned, obs, laps_done, net, params).tolist() == \
        (jnp.argmax(logits, -1) == 1).tolist()


def test_make_race_rejects_bad_drivers():
    with pytest.raises(ValueError, match="drivers"):
        full_race.make_race(ENV, ("expert", "expert"), laps=2, repeat=1, max_decisions=10)
    with pytest.raises(ValueError, match="frames"):
        full_race.make_race(ENV, ("learned",), laps=2, repeat=1, max_decisions=10, actor=object())


def test_lineup_uses_the_tables_plans():
    table = strategy.default_lap_table()
    entries = race_eval.lineup(10, table, table, learned_pit=True, thresholds=(0.2, 0.3))
    names = [e.name for e in entries]
    assert names[0] == race_eval.HIERARCHICAL and sum(e.sweep for e in entries) == 2
    assert entries[0].kind == race_eval.Kind.HIERARCHICAL and len({e.name for e in entries}) == len(entries)
    dp = strategy.dp_optimum(table, strategy.StrategyConfig())
    plan = next(e for e in entries if e.kind == race_eval.Kind.DP_PLAN).strategy.plan
    assert plan.tolist() == np.asarray(dp.plan).astype(bool).tolist()


def test_mean_ci95_and_paired():
    mean, ci = race_eval.mean_ci95([1.0, 2.0, 3.0])
    assert mean == 2.0 and ci == pytest.approx(4.303 * 1.0 / np.sqrt(3), rel=1e-6)
    assert race_eval.mean_ci95([None]) == (None, None) and race_eval.mean_ci95([5.0]) == (5.0, None)
    def entry(totals):
        races = tuple(race_eval.RaceRecord(seed=i, outcome="finished" if t else "crashed", t_total_s=t,
                                           t_drive_s=t, t_pit_s=0.0, stops=0, laps_done=1, race_time_s=t or 0.0,
                                           laps=()) for i, t in enumerate(totals))
        return race_eval.EntryResult(kind=race_eval.Kind.THRESHOLD, name="x", driver="learned", note="",
                                     sweep=False, finished=sum(t is not None for t in totals),
                                     dnf=sum(t is None for t in totals), t_total_mean_s=None, t_total_ci95_s=None,
                                     stops_mean=0.0, races=races)

    p = race_eval.paired(entry([100.0, 110.0, None]), entry([102.0, None, 90.0]))
    assert p.tracks == 1 and p.mean_diff_s == pytest.approx(2.0) and p.pct == pytest.approx(2.0)
    assert p.dnf_a == 1 and p.dnf_b == 1 and p.to_dict()["tracks"] == 1


def test_behind_the_safety_car_the_lap_table_strategist_reads_the_last_green_lap():
    """The lap-table strategist reads a lap's fuel, wear and pace as the car's: behind the safety car they are
    the field's crawl, so the last green lap's stand in until it goes in."""
    from types import SimpleNamespace

    green = jnp.asarray([[0.5, 0.6, 0.3, 0.10, 0.08, 1.0]])
    crawl = jnp.asarray([[0.45, 0.57, 0.2, 0.04, 0.03, 1.6]])
    held = jnp.zeros((1, 3))
    race = lambda lap: SimpleNamespace(laps_done=jnp.asarray([lap]), sc_start=jnp.asarray([3]),  # noqa: E731
                                       sc_end=jnp.asarray([5]))
    obs, held = full_race.green_rates(green, held, race(2), jnp.asarray([True]))
    np.testing.assert_allclose(obs, green)
    obs, held = full_race.green_rates(crawl, held, race(3), jnp.asarray([True]))
    np.testing.assert_allclose(obs[0, :3], crawl[0, :3])  # the levels are the car's own
    np.testing.assert_allclose(obs[0, 3:], green[0, 3:])  # the lap's rates and pace: the last green lap's
    obs, _ = full_race.green_rates(crawl, held, race(5), jnp.asarray([True]))  # it has gone in
    np.testing.assert_allclose(obs, crawl)
