"""Both layers trained together on the stint race (sim.stints: compounds, fuel load, safety cars): the joint loop
of jaxrace.learn.joint with the stint strategist's wider action.

What changes from the lap-table joint run:
- the strategist is the stint race's MLP (13 inputs, 16 actions: stay out, or box with a compound and a fill),
  reading the car through a pit wall per env (sim.pit_wall's bookkeeping: tyre age, compounds used, the
  track's fuel a lap), whose state starts again with every episode;
- its call goes to the env as the service columns (sim.env: the compound to fit, the level to fill to);
- every episode opens with the grid decision (the start set and load), taken on the first step of the new
  episode: the car's compound and fuel are set then, so the frame the driver sees on that one step still shows
  the reset's (a medium set, a full tank);
- the safety car comes out at the fitted race's rate (the env's own draw at every reset), the driver keeps
  to its delta (the frame's HUD shows the flag and the delta, and the compound);
- an episode is the whole race (StintConfig.race_laps), the stop priced as the fitted race prices it.

The strategist's reward is the race clock, as in the lap-table joint run: a call's return is the time to the
next call (the stop's seconds included), a retirement costs StintConfig.dnf_penalty_s and a race without two
compounds (when the rule is on) dq_penalty_s.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
from flax import struct
from flax.training.train_state import TrainState

from jaxrace.errors import ConfigError
from jaxrace.learn import ppo
from jaxrace.learn.distributions import categorical
from jaxrace.learn.driver import Runner, env_shardings
from jaxrace.learn.joint import JointConfig, JointTrainer, widen_inputs
from jaxrace.learn.networks import PitMLP
from jaxrace.sim import pit_wall
from jaxrace.sim.env import validate_params
from jaxrace.sim.observe import LAP_REFERENCE_SPEED
from jaxrace.sim.stints import StintConfig, popcount3

# The warm-started stint strategist is near its race's optimum, and a rollout holds a handful of its calls: at the
# lap-table joint run's rate (and its entropy bonus) it drifts away from that optimum on the same driver
# (experiments/results/joint_stints/). A tenth of the rate, no bonus.
STRATEGIST_LR = 1e-5


@dataclass(frozen=True)
class StintJointConfig(JointConfig):
    """A joint run on the stint race. race_fields: the full env's RaceParams of the race, as (name, value) pairs
    (race.stint_report.env_race: the stop's price, the safety car, the tank sized per lap)."""

    stint: StintConfig = field(default_factory=StintConfig)
    race_fields: tuple = ()

    def __post_init__(self):
        super().__post_init__()
        if self.driver.num_laps != self.stint.race_laps:
            raise ConfigError(f"a joint stint run's episode is the race: driver.num_laps ({self.driver.num_laps}) "
                              f"must be stint.race_laps ({self.stint.race_laps})")


def stint_joint_config(stint: StintConfig, base_lap_s: float, race_fields: dict,
                       base: JointConfig | None = None) -> StintJointConfig:
    """`base` (the joint preset) on the stint race: 25-lap episodes with the race's allowance on track
    (pit_wall.max_decisions), a retirement priced as the stint race prices it, and
    the strategist's calls undiscounted (its returns are a race's seconds, as on the lap-level env), its steps
    small (STRATEGIST_LR)."""
    base = base or JointConfig()
    decisions = pit_wall.max_decisions(stint.race_laps, base_lap_s, base.driver.action_repeat)
    driver = dataclasses.replace(base.driver, num_laps=stint.race_laps, max_decisions=decisions,
                                 random_compounds=False, safety_car_share=0.0)
    fields = {f.name: getattr(base, f.name) for f in dataclasses.fields(JointConfig)}
    fields.update(driver=driver, dnf_cost_s=stint.dnf_penalty_s,
                  pit_ppo=dataclasses.replace(base.pit_ppo, gamma=1.0, learning_rate=STRATEGIST_LR, ent_coef=0.0))
    return StintJointConfig(**fields, stint=stint, race_fields=tuple(sorted(race_fields.items())))


@struct.dataclass
class StintSide:
    """What rides along in Runner.side: the stint strategist's train state and each env's pit wall."""

    train_state: TrainState
    due: jax.Array  # (B,) the car passed its decision point in the last step: a call is due now
    fresh: jax.Array  # (B,) a new episode: the grid call (start set and load) is due
    wall: pit_wall.Wall  # fields (B, 1): per env, its one car
    service: jax.Array  # (B, 2) the stop's compound and fuel level, sent with every action (latched at a call)


class StintJointTrainer(JointTrainer):
    def __init__(self, config: StintJointConfig):
        if not isinstance(config, StintJointConfig):
            raise ConfigError("StintJointTrainer needs a StintJointConfig (learn.joint_stints.stint_joint_config)")
        super().__init__(config)
        self.stint = config.stint
        self.pit_net = PitMLP(hidden=config.pit_hidden, n_actions=config.stint.num_actions)
        race = self.base_params.race.replace(**dict(config.race_fields))
        self.base_params = validate_params(self.base_params.replace(race=race))

    def _new_side(self, key, runner: Runner, pit_params) -> StintSide:
        fresh = self.pit_net.init(key, jnp.zeros((self.stint.obs_dim,), jnp.float32))
        pit = fresh if pit_params is None else widen_inputs(pit_params, fresh)
        n = self.config.num_envs
        return StintSide(
            train_state=TrainState.create(apply_fn=None, params=pit, tx=ppo.make_optimizer(self.joint.pit_ppo)),
            due=jnp.zeros((n,), bool), fresh=jnp.ones((n,), bool),
            wall=jax.vmap(lambda res: pit_wall.start(res, self.stint))(runner.env_state.res),
            service=jnp.tile(jnp.asarray([[-1.0, 1.0]], jnp.float32), (n, 1)))

    def shard(self, runner: Runner, devices) -> Runner:
        runner = super(JointTrainer, self).shard(runner, devices)
        if len(devices) == 1:
            return runner
        batch, replicated = env_shardings(devices)
        side = runner.side
        per_env = jax.device_put((side.due, side.fresh, side.wall, side.service), batch)
        return runner.replace(side=StintSide(jax.device_put(side.train_state, replicated), *per_env))

    # ----------------------------------------------------------------------------------------- the wall
    def _lap_obs(self, env_state, wall):
        return jax.vmap(lambda st, w: pit_wall.view(st, w, self.stint)[0])(env_state, wall)[:, 0]

    def _bootstrap_obs(self, side, env_state):
        return self._lap_obs(env_state, side.wall)

    def decide(self, side: StintSide, env_state, key):
        stint = self.stint
        grid_obs = jax.vmap(lambda st: pit_wall.grid_view(st, stint)[0])(env_state)[:, 0]
        fresh = side.fresh
        obs = jnp.where(fresh[:, None], grid_obs, self._lap_obs(env_state, side.wall))
        logits, value = self.pit_net.apply(side.train_state.params, obs)
        keys = jax.random.split(key, obs.shape[0])
        action = jax.vmap(lambda row, k: categorical(row).sample(seed=k))(logits, keys)
        log_prob = categorical(logits).log_prob(action)
        # the grid call: the start set and load (the model's laps of fuel: none of this track's is measured yet)
        _, grid_compound, grid_fill = pit_wall.service(action, stint)
        res = env_state.res
        res = res.replace(compound=jnp.where(fresh[:, None], grid_compound[:, None], res.compound),
                          fuel=jnp.where(fresh[:, None], grid_fill[:, None].astype(res.fuel.dtype), res.fuel))
        env_state = env_state.replace(res=res)
        started = jax.vmap(lambda r: pit_wall.start(r, stint))(res)
        wall = jax.tree_util.tree_map(lambda a, b: jnp.where(_rows(fresh, a), a, b), started, side.wall)
        # a lap's call: box with a compound and a fill in this track's laps of fuel
        wants, compound, fill = pit_wall.service(action[:, None], stint, wall)
        box = side.due & wants[:, 0]
        service = jnp.where(box[:, None], jnp.stack([compound[:, 0].astype(jnp.float32), fill[:, 0]], -1),
                            side.service)
        decided = side.due | fresh
        lap_reference = env_state.track.length / LAP_REFERENCE_SPEED
        record = {"pit_obs": obs, "pit_action": action, "pit_log_prob": log_prob, "pit_value": value,
                  "decided": decided, "pit_boxed": box, "pit_grid": fresh,
                  "pit_credit": jnp.where(decided, lap_reference, 0.0)}
        side = side.replace(due=jnp.zeros_like(side.due), fresh=jnp.zeros_like(fresh), wall=wall, service=service)
        return box.astype(jnp.float32), service, side, record, env_state

    def observe(self, side: StintSide, before, after, info, done):
        cfg, stint = self.joint, self.stint
        clock = info["race_time"][:, 0] - before.race.race_time[:, 0]
        out = done & (info["crashed"][:, 0] | info["stalled"][:, 0])
        seconds = clock + cfg.dnf_cost_s * out
        if stint.require_two_compounds:  # the compounds of every lap, the last one's included
            used = side.wall.used[:, 0] | (1 << side.wall.lap_compound[:, 0])
            dq = done & info["finished"][:, 0] & (popcount3(used) < 2)
            seconds = seconds + stint.dq_penalty_s * dq
        # V of (one decision before) the episode's last state, for truncation: `after` is the next episode's
        _, final_value = self.pit_net.apply(side.train_state.params, self._lap_obs(before, side.wall))
        live = ~done
        laps = {k: info[k] for k in ("pit_served", "lap_completed")}
        wall = jax.vmap(pit_wall.update)(side.wall, after, laps, live[:, None])
        service = jnp.where(done[:, None], jnp.asarray([-1.0, 1.0], jnp.float32), side.service)
        due = info["decision_point"][:, 0] & live
        record = {"pit_seconds": seconds, "pit_final_value": final_value, "pit_dnf": out,
                  "pit_terminated": info["terminated"], "pit_truncated": info["truncated"]}
        return side.replace(due=due, fresh=done, wall=wall, service=service), record

    def _pit_metrics(self, stream):
        return {"pit_grid_calls": stream["pit_grid"].sum()}


def _rows(mask, x):
    """mask (B,) broadcast against x's (B, ...) leaves."""
    return mask.reshape(mask.shape + (1,) * (x.ndim - 1))
