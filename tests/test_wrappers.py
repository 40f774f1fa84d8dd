"""The env in the RL libraries people use: stable-baselines3's env checker and PPO take it."""
from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from conftest import requires_objects
from tandem3d_ms.env.wrappers import ArrayObservations, FlatObservations, make_sb3_env

sb3 = pytest.importorskip("stable_baselines3")  # in the [test] extra


@requires_objects
def test_stable_baselines3_checks_and_trains_on_the_env():
    from stable_baselines3.common.env_checker import check_env

    env = make_sb3_env(max_episode_steps=20, object_ids=["025_mug"])
    check_env(env, warn=False)  # raises on any observation that does not match its space
    obs, _ = env.reset(seed=3)
    assert obs["num_readings"].shape == (1,) and obs["new_reading"].dtype == np.bool_
    for _ in range(20):
        obs, _, terminated, truncated, _ = env.step(5)  # straight down onto the mug
        if terminated or truncated:
            break
    base = env.unwrapped
    assert obs["num_readings"][0] == min(base.num_readings, base.max_readings) and obs["steps"][0] == base.counts["steps"]
    model = sb3.PPO("MultiInputPolicy", env, n_steps=128, batch_size=64, n_epochs=1, seed=0)
    model.learn(256)
    action, _ = model.predict(env.reset(seed=4)[0], deterministic=True)
    assert env.action_space.contains(int(action))
    env.close()


@requires_objects
def test_stable_baselines3_takes_the_state_vector_as_maniskill_gives_it():
    """obs_mode="state": ManiSkill flattens the agent and extra parts; SB3's MlpPolicy takes it unwrapped."""
    from mani_skill.utils.wrappers.gymnasium import CPUGymWrapper
    from stable_baselines3.common.env_checker import check_env

    env = CPUGymWrapper(gym.make("TactileRecognize-v0", obs_mode="state", max_episode_steps=20,
                                 object_ids=["025_mug"]))
    check_env(env, warn=False)
    model = sb3.PPO("MlpPolicy", env, n_steps=128, batch_size=64, n_epochs=1, seed=0)
    model.learn(256)
    env.close()


def test_flat_observations_refuses_what_it_cannot_wrap():
    with pytest.raises(TypeError, match="FlatObservations wraps"):
        FlatObservations(gym.make("CartPole-v1"))


def test_array_observations_refuses_what_it_cannot_wrap():
    env = gym.make("CartPole-v1")
    with pytest.raises(TypeError, match="wraps a Dict observation space"):
        ArrayObservations(env)


@requires_objects
def test_the_fast_cpu_wrapper_gives_what_maniskills_gives():
    """FastCPUGymWrapper converts in one pass; values, dtypes, shapes and Python types stay ManiSkill's."""
    from mani_skill.utils.wrappers.gymnasium import CPUGymWrapper

    from tandem3d_ms.baselines.explorers import TouchSeekingExplorer
    from tandem3d_ms.env.wrappers import FastCPUGymWrapper

    def same(a, b):
        if isinstance(a, (dict, tuple, list)):
            assert type(a) is type(b) and len(a) == len(b)
            for x, y in (zip(a.values(), b.values()) if isinstance(a, dict) else zip(a, b)):
                same(x, y)
            if isinstance(a, dict):
                assert list(a) == list(b)
            return
        assert type(a) is type(b), (type(a), type(b))
        if isinstance(a, np.ndarray):
            assert a.dtype == b.dtype and a.shape == b.shape
        np.testing.assert_array_equal(a, b)

    kwargs = dict(object_ids=["025_mug"], noise="high", max_episode_steps=60)
    theirs = FlatObservations(CPUGymWrapper(gym.make("TactileRecognize-v0", **kwargs)))
    ours = FlatObservations(FastCPUGymWrapper(gym.make("TactileRecognize-v0", **kwargs)))
    assert ours.env._direct  # steps go straight to the env's step_unbatched
    rng, readings = np.random.default_rng(0), 0
    for seed in (3, 4):  # two episodes, each to its time limit: the truncation and the reset after it too
        first = theirs.reset(seed=seed)
        same(first, ours.reset(seed=seed))
        explorer, obs = TouchSeekingExplorer(seed=seed), first[0]
        for _ in range(60):
            action = explorer.act(obs) if rng.random() < 0.8 else int(rng.integers(12))
            step = theirs.step(action)
            same(step, ours.step(action))
            obs = step[0]
        assert step[3] is True  # truncated at the limit
        readings += int(obs["num_readings"])
    assert readings > 0
    theirs.close()
    ours.close()
    # another wrapper between it and the env keeps its step on the way
    wrapped = FastCPUGymWrapper(gym.Wrapper(gym.make("TactileRecognize-v0", **kwargs)))
    assert not wrapped._direct
    wrapped.close()
