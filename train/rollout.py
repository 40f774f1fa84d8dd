"""PPO's rollouts, played inside the env workers: each worker holds a copy of the explorer and runs its
``num_steps`` moves on its own, so the workers step and choose moves side by side, with no round trip to the
main process per move.  The main process sends the explorer's weights once an iteration and gets back the
whole rollout: per step the explorer's points, the move, its log-probability and value, the reward and the
episode starts; the finished episodes, the seeds begun, and the labelled clouds for the discriminator.

With a ``BeliefCritic`` the value also reads the discriminator's belief before each move (its confidence and
whether its guess is right), which the worker records per step: the time left in an episode is mostly how
soon the discriminator becomes sure, which the explorer's points show only through a second network.  The
actor never reads the belief, so the exported explorer is the same kind of network.

A move's log-probability and value are those the main process would compute on the same points (the same
network, float32), and moves are drawn from a generator seeded by the iteration and the worker's episode
seed, so a run is the same on worker processes and on Ray actors.
"""
from __future__ import annotations

import time

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from tandem3d_ms.learner.models import Explorer
from tandem3d_ms.learner.recognition import explorer_batch, readings_batch

ROTATIONS = slice(6, 12)  # moves 6-11 turn the finger (``tasks.ACTION_NAMES``)


class BeliefCritic(nn.Module):
    """A value added to the explorer's critic from the discriminator's belief (B, 2: confidence, guess right);
    its last layer starts at zero, so at first the value is the explorer's critic's alone."""

    def __init__(self, hidden: int = 64):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(3, hidden), nn.Tanh(), nn.Linear(hidden, hidden), nn.Tanh(),
                                 nn.Linear(hidden, 1))
        nn.init.zeros_(self.net[-1].weight)
        nn.init.zeros_(self.net[-1].bias)

    def forward(self, belief: torch.Tensor) -> torch.Tensor:
        confidence, right = belief[..., 0].float(), belief[..., 1].float()
        # -ln(1 - confidence) / 9.21 (= -ln(1 - 0.9999)): 0 at 0, 1 at 0.9999, spreading out those near the threshold
        surprise = -torch.log1p(-confidence.clamp(max=0.9999)) / 9.21
        return self.net(torch.stack([confidence, right, surprise], -1)).squeeze(-1)


def belief_of(info: dict) -> tuple[float, float]:
    """(confidence, 1.0 if the discriminator's guess is the object else 0.0) from a recognition env's info."""
    return float(info["confidence"]), float(int(info["prediction"]) == int(info["object_id"]))


def policy(explorer, points, mask, detach_critic: bool, mask_rotations: bool, belief_critic=None, belief=None):
    """(logits, value) of the explorer; the critic's gradient stops at the encoder with `detach_critic`; with
    a `belief_critic` the value adds its reading of `belief` (B, 2)."""
    feature = explorer.encoder(points[..., :explorer.point_channels], mask)
    if explorer.counters:
        feature = torch.cat([feature, points[:, 0, explorer.point_channels:]], dim=-1)
    logits = explorer.actor(feature)
    if mask_rotations:
        logits = logits.clone()
        logits[:, ROTATIONS] = -1e9
    value = explorer.critic(feature.detach() if detach_critic else feature).squeeze(-1)
    if belief_critic is not None:
        value = value + belief_critic(belief)
    return logits.float(), value.float()  # float32 even under bf16 autocast: log-ratios need its precision


class RolloutWorker(gym.Wrapper):
    """The outermost wrapper of a co-training worker's recognition env (``vector.EpisodeSeeds`` inside it):
    ``rollout`` plays the next `num_steps` moves with the explorer last sent by ``set_explorer``, going on
    from where the last rollout stopped and resetting finished episodes itself, as the vector env's same-step
    autoreset would."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.explorer, self.belief_critic = None, None
        self._obs, self._seed, self._done, self._belief = None, None, 0.0, (0.0, 0.0)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._obs, self._seed, self._done, self._belief = obs, info.get("episode_seed"), 0.0, belief_of(info)
        return obs, info

    def set_explorer(self, config: dict, state: dict, belief_critic: dict | None = None) -> None:
        """Explorer weights (and ``Explorer``'s settings: num_actions, recency, counters) for the next rollouts,
        and a ``BeliefCritic``'s weights (None: the explorer's critic alone)."""
        if self.explorer is None or self._config != config:
            self.explorer, self._config = Explorer(**config).eval(), dict(config)
        self.explorer.load_state_dict(state)
        if belief_critic is None:
            self.belief_critic = None
        else:
            if self.belief_critic is None:
                self.belief_critic = BeliefCritic().eval()
            self.belief_critic.load_state_dict(belief_critic)

    def _inputs(self, obs: dict, max_points: int, recency: bool, counters: bool):
        batched = {k: np.asarray(v)[None] for k, v in obs.items()}
        return explorer_batch(batched, max_points, width=max_points, recency=recency, counters=counters)

    def rollout(self, num_steps: int, iteration: int, max_points: int, gamma: float, mask_rotations: bool) -> dict:
        explorer = self.explorer
        if explorer is None or self._obs is None:
            raise RuntimeError("rollout before set_explorer and reset")
        flags = dict(max_points=max_points, recency=explorer.recency, counters=explorer.counters)
        seed = int(np.random.SeedSequence([iteration, self._seed]).generate_state(1)[0])
        generator = torch.Generator().manual_seed(seed)
        points = torch.zeros(num_steps, max_points + 1, explorer.channels)
        mask = torch.zeros(num_steps, max_points + 1, dtype=torch.bool)
        actions = torch.zeros(num_steps, dtype=torch.long)
        logprobs, values, rewards, dones = (torch.zeros(num_steps) for _ in range(4))
        beliefs = torch.zeros(num_steps, 2)
        episodes, started, clouds, inference = [], [], [], 0.0
        obs, critic = self._obs, self.belief_critic
        for step in range(num_steps):
            points[step], mask[step] = (x[0] for x in self._inputs(obs, **flags))
            dones[step], beliefs[step] = self._done, torch.tensor(self._belief)
            t0 = time.perf_counter()
            with torch.inference_mode():
                logits, value = policy(explorer, points[step:step + 1], mask[step:step + 1], True, mask_rotations,
                                       critic, beliefs[step:step + 1])
                logp = torch.log_softmax(logits[0], -1)
                action = torch.multinomial(logp.exp(), 1, generator=generator)[0]
            actions[step], logprobs[step], values[step] = action, logp[action], value[0]
            inference += time.perf_counter() - t0
            obs, reward, terminated, truncated, info = self.env.step(int(action))
            reward = float(reward)  # the paper's: 1 at the end
            self._belief = belief_of(info)
            if truncated and not terminated:  # a cut episode goes on: bootstrapped from its last observation
                with torch.inference_mode():
                    reward += gamma * float(policy(explorer, *self._inputs(obs, **flags), True, mask_rotations,
                                                   critic, torch.tensor([self._belief]))[1][0])
            rewards[step] = reward
            done = bool(terminated or truncated)
            count = int(obs["num_readings"])
            if count and (bool(info.get("touched_object", False)) or done):  # a labelled cloud for the discriminator
                window, window_mask = readings_batch(obs["readings"][None], np.array([count]), max_points)
                clouds.append((step, window[0], window_mask[0], int(info["object_id"])))
            if done:
                episodes.append(dict(success=bool(info["success"]), length=int(info["count_steps"]),
                                     points=count))
                obs, reset_info = self.env.reset()
                self._seed, self._belief = reset_info.get("episode_seed"), belief_of(reset_info)
                started.append(self._seed)
            self._done = float(done)
        self._obs = obs
        with torch.inference_mode():
            next_value = float(policy(explorer, *self._inputs(obs, **flags), True, mask_rotations, critic,
                                      torch.tensor([self._belief]))[1][0])
        return dict(points=points, mask=mask, actions=actions, logprobs=logprobs, values=values, rewards=rewards,
                    dones=dones, beliefs=beliefs, next_value=next_value, next_done=self._done, episodes=episodes,
                    started=started, clouds=clouds, inference_s=inference)
