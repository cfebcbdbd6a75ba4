"""Both layers trained together: one jitted chunk rolls out the full env (renderer included), the CNN-LSTM
driver acting every decision and the pit MLP at each pass of the decision point, and updates both.

Two trajectory streams come out of one rollout:
- the driver's per-step transitions (jaxrace.learn.driver: recurrent PPO with the behaviour-cloning anchor);
- the strategist's macro transitions, recorded in place on the same (T, B) grid: at a decision step the
  strategist's observation, call, log-prob and value; every step its reward, -(race clock elapsed) / scale, so a
  macro transition's reward is the clock from its call to the next one, the 15 s of a stop included; running
  dry or crashing costs `dnf_cost_s` more. `macro_gae` discounts by gamma^k over the k steps a call lasted and
  bootstraps a call still open at the rollout's end from the strategist's value of the last state.

The link runs both ways: the driver reads the box state (DriverConfig.box_input) and is not charged for the
stop's 15 s (the strategist is); the strategist reads the driver's measured fuel and wear per lap and its last
lap time (jaxrace.sim.observe.strategist_obs, 6 numbers).

    trainer = JointTrainer(JointConfig())
    runner = trainer.init(key, driver_params, pit_params)   # warm start: exports of the layers trained apart
    chunk = trainer.make_chunk()                            # K updates of both, compiled once
"""

from __future__ import annotations

from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from flax.training.train_state import TrainState

from jaxrace.errors import ConfigError
from jaxrace.learn import ppo
from jaxrace.learn.distributions import categorical
from jaxrace.learn.driver import DriverConfig, DriverTrainer, Runner, env_shardings
from jaxrace.learn.networks import PitMLP
from jaxrace.sim.observe import LAP_REFERENCE_SPEED, observe_levels

PIT_OBS_DIM = 6


def _joint_driver() -> DriverConfig:
    # 10-lap races from full tanks (the strategist's problem), long enough a limit that a race ends by itself;
    # no imitation (warm start), no random box calls (the strategist makes them); the BC anchor at its floor.
    # The driver export holds the actor only: its critic starts fresh and fits alone for the first updates.
    # PPO alone has made this driver faster and riskier (the driver's own run: its PPO result finished fewer
    # races than its DAgger start), so the anchor to the expert's labels stays strong and the rate low.
    return DriverConfig(num_laps=10, max_decisions=8000, start_fuel=None, start_tire=None, box_request_rate=0.0,
                        box_input=True, pit_time_in_reward=False, imitation_updates=0, critic_warmup_updates=10,
                        bc_coef=2.0, bc_floor=2.0, num_updates=150,
                        ppo=ppo.PPOConfig(learning_rate=1e-5, anneal_lr=False, num_epochs=2, num_minibatches=4,
                                          ent_coef=0.0, gamma=0.99))


@dataclass(frozen=True)
class JointConfig:
    """Static settings of a joint run (hashable). The driver's part is a DriverConfig."""

    driver: DriverConfig = field(default_factory=_joint_driver)
    pit_hidden: tuple[int, ...] = (32, 32)  # the strategist MLP's widths (its warm start's)
    # gamma is per driver decision: a call that lasted k decisions is discounted gamma^k (a lap ~ 400: 0.92)
    pit_ppo: ppo.PPOConfig = ppo.PPOConfig(learning_rate=1e-4, anneal_lr=False, gamma=0.9998, gae_lambda=0.95,
                                           ent_coef=0.003, num_epochs=4, num_minibatches=1)
    reward_scale_s: float = 10.0  # the strategist's reward is race clock / 10 s, as on the lap-level env
    dnf_cost_s: float = 300.0  # race clock charged once for running dry or crashing
    pit_updates_start: int = 10  # updates before the strategist's policy moves (its critic fits meanwhile)

    def __post_init__(self):
        if self.reward_scale_s <= 0 or self.dnf_cost_s < 0:
            raise ConfigError("JointConfig.reward_scale_s must be > 0 and dnf_cost_s >= 0")
        if not self.driver.box_input:
            raise ConfigError("joint training feeds the box state to the driver: driver.box_input must be True")


@struct.dataclass
class Strategist:
    """What rides along in Runner.side: the strategist's train state and per-env bookkeeping."""

    train_state: TrainState
    due: jax.Array  # (B,) the car passed its decision point in the last step: a call is due now
    reference: tuple  # ((B,) fuel, tire, progress) where the lap's rates are measured from


def macro_gae(rewards, values, decided, terminated, truncated, final_values, last_values, *, gamma: float,
              lam: float):
    """GAE over decisions recorded on a (T, B) grid of env steps; returns (advantages, returns), 0 off decisions.

    rewards[t]: the strategist's reward of step t (it belongs to the call in force at t); decided[t]: a call
    was made at step t, with value values[t]; terminated / truncated[t]: the episode ended after step t
    (final_values[t] = V of its last state, used on truncation); last_values: V of the state after the
    rollout, bootstrapping calls still open. A call at t whose next call is at t + k (or whose episode or the
    rollout ends k steps later) has delta = sum_{i<k} gamma^i r_{t+i} + gamma^k V_next - V_t, and its
    advantage adds (gamma^k lam) times the next call's advantage (none across an episode end or rollout end).
    """
    terminated = terminated.astype(rewards.dtype)
    truncated = truncated.astype(rewards.dtype)
    decided = decided.astype(bool)

    def backward(carry, step):
        ret, k, next_value, next_adv = carry  # discounted reward to the next boundary, steps to it, V, A there
        r, v, d, term, trunc, final = step
        ended = jnp.maximum(term, trunc)
        ret = jnp.where(ended > 0, r, r + gamma * ret)
        k = jnp.where(ended > 0, 1.0, k + 1.0)
        next_value = jnp.where(ended > 0, (1.0 - term) * final, next_value)
        next_adv = jnp.where(ended > 0, 0.0, next_adv)
        discount = gamma ** k
        adv = ret + discount * next_value - v + discount * lam * next_adv
        carry = (jnp.where(d, 0.0, ret), jnp.where(d, 0.0, k), jnp.where(d, v, next_value),
                 jnp.where(d, adv, next_adv))
        return carry, jnp.where(d, adv, 0.0)

    zeros = jnp.zeros_like(rewards[0])
    _, advantages = jax.lax.scan(backward, (zeros, zeros, last_values, zeros),
                                 (rewards, values, decided, terminated, truncated, final_values), reverse=True)
    returns = jnp.where(decided, advantages + values, 0.0)
    return advantages, returns


class JointTrainer(DriverTrainer):
    def __init__(self, config: JointConfig):
        super().__init__(config.driver)
        self.joint = config
        self.pit_net = PitMLP(hidden=config.pit_hidden)
        self.laps = config.driver.num_laps

    # ----------------------------------------------------------------------------------------- set-up
    def shard(self, runner: Runner, devices) -> Runner:
        """As the driver's, with the strategist's state: its parameters replicated, its per-env records split."""
        runner = super().shard(runner, devices)
        if len(devices) == 1:
            return runner
        batch, replicated = env_shardings(devices)
        side = runner.side
        return runner.replace(side=side.replace(train_state=jax.device_put(side.train_state, replicated),
                                                due=jax.device_put(side.due, batch),
                                                reference=jax.device_put(side.reference, batch)))

    def init(self, key, env_params=None, driver_params=None, pit_params=None) -> Runner:
        """A runner with both layers; driver_params {"actor", "critic"} and pit_params (the PitMLP's) warm
        start them (each may be None: fresh). An actor or strategist exported with fewer inputs is widened
        (zero weights for the new inputs, so it starts as it was)."""
        k_driver, k_pit = jax.random.split(key)
        runner = super().init(k_driver, env_params)
        params = runner.train_state.params
        if driver_params is not None:
            actor = widen_inputs(driver_params["actor"], params["actor"])
            # An imitated actor's log std is still its initial one (wide): PPO explores close to the exported
            # mode instead, as after imitation in the driver's own training (post_imitation_log_std).
            inner = actor["params"]
            log_std = jnp.minimum(inner["log_std"], self.config.post_imitation_log_std)
            actor = {**actor, "params": {**inner, "log_std": log_std}}
            params = {"actor": actor, "critic": driver_params.get("critic", params["critic"])}
        runner = self.with_optimizer(runner.replace(train_state=runner.train_state.replace(params=params)), False)
        return runner.replace(side=self._new_side(k_pit, runner, pit_params))

    def _new_side(self, key, runner: Runner, pit_params) -> Strategist:
        """The strategist's state at the start (pit_params: a warm start, widened; None: fresh)."""
        fresh = self.pit_net.init(key, jnp.zeros((PIT_OBS_DIM,), jnp.float32))
        pit = fresh if pit_params is None else widen_inputs(pit_params, fresh)
        tx = ppo.make_optimizer(self.joint.pit_ppo)
        res, race = runner.env_state.res, runner.env_state.race
        return Strategist(
            train_state=TrainState.create(apply_fn=None, params=pit, tx=tx),
            due=jnp.zeros((self.config.num_envs,), bool),
            reference=(res.fuel[:, 0], res.tire[:, 0], race.progress[:, 0]),
        )

    # ----------------------------------------------------------------------------------------- strategist
    def _pit_obs(self, env_state, reference):
        res, race = env_state.res, env_state.race
        return observe_levels(res.fuel[:, 0], res.tire[:, 0], race.laps_done[:, 0], race.progress[:, 0],
                              race.last_lap_time[:, 0], env_state.track.length, self.laps, reference)

    def decide(self, side: Strategist, env_state, key):
        obs = self._pit_obs(env_state, side.reference)
        logits, value = self.pit_net.apply(side.train_state.params, obs)
        keys = jax.random.split(key, obs.shape[0])
        action = jax.vmap(lambda row, k: categorical(row).sample(seed=k))(logits, keys)
        log_prob = categorical(logits).log_prob(action)
        box = side.due & (action == 1)
        now = (env_state.res.fuel[:, 0], env_state.res.tire[:, 0], env_state.race.progress[:, 0])
        reference = tuple(jnp.where(side.due, a, b) for a, b in zip(now, side.reference))
        # a macro step's reward carries one reference lap's clock back: returns stay O(1) per call
        lap_reference = env_state.track.length / LAP_REFERENCE_SPEED
        record = {"pit_obs": obs, "pit_action": action, "pit_log_prob": log_prob, "pit_value": value,
                  "decided": side.due, "pit_boxed": box, "pit_credit": jnp.where(side.due, lap_reference, 0.0)}
        side = side.replace(due=jnp.zeros_like(side.due), reference=reference)
        return box.astype(jnp.float32), None, side, record, env_state

    def observe(self, side: Strategist, before, after, info, done):
        cfg = self.joint
        clock = info["race_time"][:, 0] - before.race.race_time[:, 0]
        out = done & (info["crashed"][:, 0] | info["stalled"][:, 0])
        seconds = clock + cfg.dnf_cost_s * out
        # V of the episode's real last state, for truncation (after an auto-reset `after` is the new episode)
        final_obs = observe_levels(info["fuel"][:, 0], info["tire"][:, 0], info["lap"][:, 0],
                                   info["progress"][:, 0], info["lap_time"][:, 0], before.track.length,
                                   self.laps, side.reference)
        _, final_value = self.pit_net.apply(side.train_state.params, final_obs)
        # the next lap's rates are measured from a stop (full again) or, after a reset, from the new start
        now = (after.res.fuel[:, 0], after.res.tire[:, 0], after.race.progress[:, 0])
        moved = info["pit_served"][:, 0] | done
        reference = tuple(jnp.where(moved, a, b) for a, b in zip(now, side.reference))
        due = info["decision_point"][:, 0] & ~done
        record = {"pit_seconds": seconds, "pit_final_value": final_value, "pit_dnf": out,
                  "pit_terminated": info["terminated"], "pit_truncated": info["truncated"]}
        return side.replace(due=due, reference=reference), record

    # ----------------------------------------------------------------------------------------- update
    def _bootstrap_obs(self, side, env_state):
        """The strategist's observation of the state after the rollout (its value bootstraps open calls)."""
        return self._pit_obs(env_state, side.reference)

    def _pit_update(self, side, last_env_state, stream, update_index):
        """num_epochs full-batch PPO steps on the rollout's calls (a few dozen: no minibatches)."""
        cfg = self.joint
        params = side.train_state.params
        _, last_value = self.pit_net.apply(params, self._bootstrap_obs(side, last_env_state))
        rewards = -(stream["pit_seconds"] - stream["pit_credit"]) / cfg.reward_scale_s
        advantages, returns = macro_gae(
            rewards, stream["pit_value"], stream["decided"], stream["pit_terminated"], stream["pit_truncated"],
            stream["pit_final_value"], last_value, gamma=cfg.pit_ppo.gamma, lam=cfg.pit_ppo.gae_lambda)
        mask = stream["decided"]
        policy_on = update_index >= cfg.pit_updates_start

        def loss_fn(p):
            logits, value = self.pit_net.apply(p, stream["pit_obs"])
            dist = categorical(logits)
            loss, metrics = ppo.ppo_loss(dist.log_prob(stream["pit_action"]), stream["pit_log_prob"], advantages,
                                         value, stream["pit_value"], returns, dist.entropy(), cfg.pit_ppo,
                                         mask=mask)
            critic_only = cfg.pit_ppo.vf_coef * metrics["value_loss"]
            return jnp.where(policy_on, loss, critic_only), {f"pit_{k}": v for k, v in metrics.items()}

        grad_fn = jax.value_and_grad(loss_fn, has_aux=True)
        any_decision = jnp.any(mask)

        def epoch(state, _):
            (_, metrics), grads = grad_fn(state.params)
            new = state.apply_gradients(grads=grads)
            # no call in this rollout: no step (Adam would still move on its momentum)
            state = jax.tree_util.tree_map(lambda a, b: jnp.where(any_decision, a, b), new, state)
            return state, metrics

        state, metrics = jax.lax.scan(epoch, side.train_state, None, cfg.pit_ppo.num_epochs)
        metrics = jax.tree_util.tree_map(jnp.mean, metrics)
        decisions = mask.sum()
        metrics.update({
            "pit_decisions": decisions,
            "pit_box_rate": jnp.sum(mask & stream["pit_boxed"]) / jnp.maximum(decisions, 1),
            "pit_dnfs": stream["pit_dnf"].sum(),
            **self._pit_metrics(stream),
        })
        return side.replace(train_state=state), metrics

    def _pit_metrics(self, stream) -> dict:
        """A strategist's own counts beside the shared ones (none here)."""
        return {}

    def make_chunk(self, imitation: bool = False):
        """Jitted `updates_per_chunk` updates of both layers: (runner, env_params, profiles, chunk_index) ->
        (runner, metrics). Each update: one rollout, then the driver's PPO step and the strategist's."""
        if imitation:
            raise ConfigError("joint training has no imitation phase (warm start from the driver's export)")
        cfg = self.config

        def chunk(runner, env_params, profiles, chunk_index):
            def body(runner, _):
                before = runner
                runner, traj, stats, stream = self._rollout(runner, env_params, profiles, jnp.zeros(()), False,
                                                            strategist=self)
                batch = self._batch(before, runner, traj)
                key, k_driver = jax.random.split(runner.key)
                train_state, metrics = ppo.update(runner.train_state, batch, k_driver, self._ppo_loss, cfg.ppo)
                side, pit_metrics = self._pit_update(runner.side, runner.env_state, stream, runner.update)
                runner = runner.replace(train_state=train_state, side=side, key=key, update=runner.update + 1)
                return runner, {**stats, **metrics, **pit_metrics}

            return jax.lax.scan(body, runner, None, cfg.updates_per_chunk)

        return jax.jit(chunk)


def widen_inputs(saved, fresh):
    """`saved` params laid onto the shapes of `fresh`: where a first-layer kernel of `fresh` has more input
    rows (new inputs), the saved rows go first and the new rows are zero, so the network computes what it
    computed. Every other leaf must match."""
    def merge(a, b):
        a = jnp.asarray(a)
        if a.shape == b.shape:
            return a.astype(b.dtype)
        if a.ndim == 2 and b.ndim == 2 and a.shape[1] == b.shape[1] and a.shape[0] < b.shape[0]:
            return jnp.zeros_like(b).at[: a.shape[0]].set(a.astype(b.dtype))
        raise ConfigError(f"cannot warm start: saved shape {a.shape}, network shape {b.shape}")

    return jax.tree_util.tree_map(merge, saved, fresh)


def leaves_finite(tree) -> bool:
    return all(bool(np.all(np.isfinite(np.asarray(x)))) for x in jax.tree_util.tree_leaves(tree))
