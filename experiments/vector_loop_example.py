"""A CleanRL-style rollout loop over the batched env, plain NumPy and torch: how to step `JaxRace-v0` N at a time.

    .venv/bin/python experiments/vector_loop_example.py --num-envs 8 --steps 256

The env autoresets in the same step (AutoresetMode.SAME_STEP): where an episode ended, the returned observation
is already the next episode's, and the ended one's last frame is in info["final_obs"]. A truncated (timed-out)
episode did not really end, so its reward is bootstrapped with the value of that last frame, as SB3 does.
The policy is an untrained actor-critic; the PPO update would go where the comment says.
"""

import argparse

import gymnasium as gym
import numpy as np
import torch
from torch import nn

import jaxrace.gym  # noqa: F401  (registers JaxRace-v0 and its vector entry point)


class ActorCritic(nn.Module):
    def __init__(self):
        super().__init__()
        self.body = nn.Sequential(nn.Conv2d(3, 16, 8, 4), nn.ReLU(), nn.Conv2d(16, 32, 4, 2), nn.ReLU(), nn.Flatten(),
                                  nn.LazyLinear(128), nn.ReLU())
        self.mean, self.value = nn.LazyLinear(4), nn.LazyLinear(1)
        self.log_std = nn.Parameter(torch.full((4,), -0.5))

    def forward(self, frames: np.ndarray):
        h = self.body(torch.as_tensor(frames).permute(0, 3, 1, 2).float() / 255.0)  # NHWC uint8 -> NCHW float
        return torch.distributions.Normal(self.mean(h), self.log_std.exp()), self.value(h).squeeze(-1)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num-envs", type=int, default=8)
    parser.add_argument("--steps", type=int, default=256, help="rollout length per env")
    parser.add_argument("--max-steps", type=int, default=200, help="episode time limit, steps")
    parser.add_argument("--torch-threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.torch_threads)

    envs = gym.make_vec("JaxRace-v0", num_envs=args.num_envs, vectorization_mode="vector_entry_point",
                        max_steps=args.max_steps)
    envs = gym.wrappers.vector.RecordEpisodeStatistics(envs)
    low, high = envs.single_action_space.low, envs.single_action_space.high
    agent, gamma = ActorCritic(), 0.99
    obs_buf = np.zeros((args.steps, *envs.observation_space.shape), np.uint8)
    reward_buf, done_buf = np.zeros((2, args.steps, args.num_envs), np.float32)

    obs, _ = envs.reset(seed=0)
    for t in range(args.steps):
        obs_buf[t] = obs
        with torch.no_grad():
            action = agent(obs)[0].sample().numpy()
        obs, reward, terminated, truncated, info = envs.step(np.clip(action, low, high))
        timed_out = np.flatnonzero(truncated & ~terminated)
        if timed_out.size:  # bootstrap: the time limit is not the end of the task
            with torch.no_grad():
                last_value = agent(np.stack(info["final_obs"][timed_out]))[1].numpy()
            reward[timed_out] += gamma * last_value
        reward_buf[t], done_buf[t] = reward, terminated | truncated
        if "episode" in info:
            ended = info["_episode"]
            print(f"step {t}: episodes ended {int(ended.sum())}, return {info['episode']['r'][ended].mean():.2f}")
    # ... compute advantages from reward_buf / done_buf and the values, then a PPO update on obs_buf ...
    print(f"collected {obs_buf.shape[0] * obs_buf.shape[1]} frames, mean reward {reward_buf.mean():.4f}")
    envs.close()


if __name__ == "__main__":
    main()
