"""The paper's recognition episode on top of TactileRecognize-v0.

After every step the discriminator reads the cloud of readings; once its confidence passes the threshold
(0.98 in the paper) the episode terminates with its prediction.  The explorer's reward is 1 when the
discriminator terminates the episode, 0 otherwise (paper, Method C).  At truncation (2,000 steps) the
last prediction is compared with the object as well.  ``info`` gains ``prediction``, ``confidence`` and,
at the end of an episode, ``success`` (prediction == object; before that, the env's own False).
"""
from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch

from tandem3d_ms.learner.models import Discriminator, explorer_counters, explorer_points
from tandem3d_ms.tasks import ACTION_NAMES, check_action

DEFAULT_THRESHOLD = 0.98
MAX_POINTS = 128  # the networks read the most recent readings, up to this many


def readings_batch(readings: np.ndarray, counts: np.ndarray, max_points: int = MAX_POINTS
                   ) -> tuple[torch.Tensor, torch.Tensor]:
    """Observation buffers (B, R, 6) with counts (B,) -> the most recent readings (B, P, 6) and a mask.

    Any per-reading buffer (B, R, C) works the same way."""
    readings = np.asarray(readings, dtype=np.float32)
    counts = np.minimum(np.asarray(counts).reshape(-1).astype(int), readings.shape[1])
    width = max(1, min(max_points, int(counts.max()) if len(counts) else 1))
    out = np.zeros((readings.shape[0], width, *readings.shape[2:]), dtype=np.float32)
    mask = np.zeros((readings.shape[0], width), dtype=bool)
    for i, n in enumerate(counts):
        take = min(n, width)
        out[i, :take] = readings[i, n - take:n]
        mask[i, :take] = True
    return torch.from_numpy(out), torch.from_numpy(mask)


class RecognitionWrapper(gym.Wrapper):
    """Wraps a ``CPUGymWrapper``-wrapped TactileRecognize-v0 (numpy, unbatched)."""

    def __init__(self, env: gym.Env, discriminator: Discriminator | None = None,
                 threshold: float = DEFAULT_THRESHOLD, max_points: int = MAX_POINTS):
        super().__init__(env)
        if not 0.0 < threshold <= 1.0:
            raise ValueError(f"threshold={threshold!r}; expected a confidence in (0, 1]")
        self.discriminator = discriminator if discriminator is not None else Discriminator()
        if isinstance(self.discriminator, torch.nn.Module):
            self.discriminator.eval()
        self.threshold, self.max_points = threshold, max_points
        self._last_count = -1
        self._belief = (0, 0.0)

    def set_discriminator_state(self, state: dict) -> None:
        """Load new discriminator weights (called in vector-env workers during co-training)."""
        self.discriminator.load_state_dict(state)
        self._last_count = -1

    def _recognise(self, obs: dict) -> tuple[int, float]:
        count = int(obs["num_readings"])
        if count != self._last_count or bool(obs["new_reading"]):  # the cloud changed
            if count == 0:
                self._belief = (0, 1.0 / self.discriminator.num_objects)
            else:
                readings, mask = readings_batch(obs["readings"][None], np.array([count]), self.max_points)
                _, prediction, confidence = self.discriminator.predict(readings, mask)
                self._belief = (int(prediction[0]), float(confidence[0]))
            self._last_count = count
        return self._belief

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._last_count = -1
        info["prediction"], info["confidence"] = self._recognise(obs)
        return obs, info

    def step(self, action):
        obs, _, terminated, truncated, info = self.env.step(action)
        prediction, confidence = self._recognise(obs)
        terminated = bool(terminated) or confidence > self.threshold
        reward = 1.0 if confidence > self.threshold else 0.0
        info["prediction"], info["confidence"] = prediction, confidence
        if terminated or truncated:
            info["success"] = prediction == int(info["object_id"])
        return obs, reward, terminated, truncated, info


def explorer_batch(obs: dict, max_points: int = MAX_POINTS, width: int | None = None, recency: bool = False,
                   counters: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """Batched observations -> explorer points (B, P + 1, 7, or 8 with `recency`, plus
    ``models.COUNTER_FEATURES`` with `counters`) and mask (finger point first).

    `width` fixes P (for rollout storage); by default it is the longest cloud in the batch.
    """
    readings, mask = readings_batch(obs["readings"], obs["num_readings"], max_points)
    ages = None
    if recency:
        # The same most-recent columns as the readings: steps since each reading came.
        steps, _ = readings_batch(np.asarray(obs["reading_steps"])[..., None], obs["num_readings"], max_points)
        ages = torch.as_tensor(np.asarray(obs["steps"], np.float32).reshape(-1, 1)) - steps[..., 0]
    if width is not None and readings.shape[1] < width:
        pad = width - readings.shape[1]
        readings = torch.cat([readings, readings.new_zeros(readings.shape[0], pad, 6)], 1)
        mask = torch.cat([mask, mask.new_zeros(mask.shape[0], pad)], 1)
        if ages is not None:
            ages = torch.cat([ages, ages.new_zeros(ages.shape[0], pad)], 1)
    tip_pos = torch.as_tensor(np.asarray(obs["tip_pos"], dtype=np.float32))
    tip_axis = torch.as_tensor(np.asarray(obs["tip_axis"], dtype=np.float32))
    counts = None
    if counters:  # over every reading in the buffer, not only the max_points the network reads
        all_readings, num, steps = (np.asarray(obs[k]) for k in ("readings", "num_readings", "reading_steps"))
        now = np.asarray(obs["steps"]).reshape(-1)
        counts = torch.from_numpy(np.stack([
            explorer_counters(all_readings[i, :int(n)], int(now[i] - steps[i, int(n) - 1]) if n else None)
            for i, n in enumerate(num.reshape(-1))]))
    return explorer_points(readings, mask, tip_pos, tip_axis, ages, counts)


class AllInOneWrapper(gym.Wrapper):
    """The paper's All-in-one episode: actions 0-11 move the finger, action 12 + k guesses object k, which ends
    the episode (reward 1 when right).  An episode truncated without a guess has prediction -1 (a failure).
    Wraps a ``CPUGymWrapper``-wrapped TactileRecognize-v0."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.num_moves = len(ACTION_NAMES)
        self.action_names = (*ACTION_NAMES, *(f"guess {name}" for name in env.unwrapped.object_names))
        self.action_space = gym.spaces.Discrete(len(self.action_names))
        self._last = None

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        info["prediction"], info["confidence"] = -1, 0.0
        self._last = (obs, info)
        return obs, info

    def step(self, action):
        action = check_action(action, self.action_names)
        if action < self.num_moves:
            obs, _, terminated, truncated, info = self.env.step(action)
            info["prediction"], info["confidence"] = -1, 0.0
            if terminated or truncated:
                info["success"] = False
            self._last = (obs, info)
            return obs, 0.0, terminated, truncated, info
        obs, info = self._last
        info = dict(info, prediction=action - self.num_moves, confidence=1.0, new_reading=False)
        for flag in ("touched_object", "touched_mount", "touched_table", "fake_reading", "blocked", "out_of_bounds"):
            if flag in info:
                info[flag] = False  # a guess moves nothing
        info["success"] = info["prediction"] == int(info["object_id"])
        return obs, float(info["success"]), True, False, info
