"""Vectorised envs over worker processes."""
from __future__ import annotations

import numpy as np
import pytest

from conftest import requires_objects
from tandem3d_ms.env.vector import make_vec_env

pytestmark = requires_objects


@pytest.mark.slow
def test_async_vector_env_steps_and_autoresets_on_the_same_step():
    envs = make_vec_env(2, object_ids=["025_mug", "024_bowl"], max_episode_steps=5)
    obs, info = envs.reset(seed=[0, 1])
    assert obs["readings"].shape == (2, 512, 6)
    assert set(info["object_id"]) <= {0, 1}
    for step in range(5):
        obs, _, terminated, truncated, info = envs.step(np.array([5, 5]))
    assert truncated.all() and not terminated.any()
    assert "final_obs" in info and info["final_obs"][0]["tip_pos"][2] < 0.30
    np.testing.assert_allclose(obs["tip_pos"][:, 2], 0.30, atol=1e-6)  # already reset
    envs.close()


def test_vector_env_rejects_a_bad_count():
    with pytest.raises(ValueError, match="num_envs"):
        make_vec_env(0)


@pytest.mark.slow
def test_unseeded_workers_play_different_episodes():
    """ManiSkill seeds every env it makes alike; the vector env's workers must still differ, after an
    autoreset too."""
    envs = make_vec_env(2, object_ids=["025_mug", "024_bowl"], max_episode_steps=2)
    envs.reset()
    first = envs.get_attr("table_shift")
    assert first[0] != first[1]
    for _ in range(2):
        envs.step(np.array([5, 5]))
    again = envs.get_attr("table_shift")  # both autoreset at the second step
    assert again[0] != again[1] and not set(again) & set(first)
    envs.close()
