"""PPO's rollouts, played inside the env workers: each worker holds a copy of the explorer and runs its
``num_steps`` moves on its own, so the workers step and choose moves side by side, with no round trip to the
main process per move.  The main process sends the explorer's weights once an iteration and gets back the
whole rollout: per step the explorer's points, the move, its log-probability and value, the reward and the
episode starts; the finished episodes, the seeds begun, and the labelled clouds for the discriminator.

A move's log-probability and value are those the main process would compute on the same points (the same
network, float32), and moves are drawn from a generator seeded by the iteration and the worker's episode
seed, so a run is the same on worker processes and on Ray actors.
"""
from __future__ import annotations

import time

import gymnasium as gym
import numpy as np
import torch

from tandem3d_ms.learner.models import Explorer
from tandem3d_ms.learner.recognition import explorer_batch, readings_batch

ROTATIONS = slice(6, 12)  # moves 6-11 turn the finger (``tasks.ACTION_NAMES``)


def policy(explorer, points, mask, detach_critic: bool, mask_rotations: bool):
    """(logits, value) of the explorer; the critic's gradient stops at the encoder with `detach_critic`."""
    feature = explorer.encoder(points[..., :explorer.point_channels], mask)
    if explorer.counters:
        feature = torch.cat([feature, points[:, 0, explorer.point_channels:]], dim=-1)
    logits = explorer.actor(feature)
    if mask_rotations:
        logits = logits.clone()
        logits[:, ROTATIONS] = -1e9
    value = explorer.critic(feature.detach() if detach_critic else feature).squeeze(-1)
    return logits.float(), value.float()  # float32 even under bf16 autocast: log-ratios need its precision


class RolloutWorker(gym.Wrapper):
    """The outermost wrapper of a co-training worker's recognition env (``vector.EpisodeSeeds`` inside it):
    ``rollout`` plays the next `num_steps` moves with the explorer last sent by ``set_explorer``, going on
    from where the last rollout stopped and resetting finished episodes itself, as the vector env's same-step
    autoreset would."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.explorer = None
        self._obs, self._seed, self._done = None, None, 0.0

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._obs, self._seed, self._done = obs, info.get("episode_seed"), 0.0
        return obs, info

    def set_explorer(self, config: dict, state: dict) -> None:
        """Explorer weights (and ``Explorer``'s settings: num_actions, recency, counters) for the next rollouts."""
        if self.explorer is None or self._config != config:
            self.explorer, self._config = Explorer(**config).eval(), dict(config)
        self.explorer.load_state_dict(state)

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
        episodes, started, clouds, inference = [], [], [], 0.0
        obs = self._obs
        for step in range(num_steps):
            points[step], mask[step] = (x[0] for x in self._inputs(obs, **flags))
            dones[step] = self._done
            t0 = time.perf_counter()
            with torch.inference_mode():
                logits, value = policy(explorer, points[step:step + 1], mask[step:step + 1], True, mask_rotations)
                logp = torch.log_softmax(logits[0], -1)
                action = torch.multinomial(logp.exp(), 1, generator=generator)[0]
            actions[step], logprobs[step], values[step] = action, logp[action], value[0]
            inference += time.perf_counter() - t0
            obs, reward, terminated, truncated, info = self.env.step(int(action))
            reward = float(reward)  # the paper's: 1 at the end
            if truncated and not terminated:  # a cut episode goes on: bootstrapped from its last observation
                with torch.inference_mode():
                    reward += gamma * float(policy(explorer, *self._inputs(obs, **flags), True, mask_rotations)[1][0])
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
                self._seed = reset_info.get("episode_seed")
                started.append(self._seed)
            self._done = float(done)
        self._obs = obs
        with torch.inference_mode():
            next_value = float(policy(explorer, *self._inputs(obs, **flags), True, mask_rotations)[1][0])
        return dict(points=points, mask=mask, actions=actions, logprobs=logprobs, values=values, rewards=rewards,
                    dones=dones, next_value=next_value, next_done=self._done, episodes=episodes, started=started,
                    clouds=clouds, inference_s=inference)
