"""Render the README picture: the finger touching an object, with its readings so far as markers.

usage: python docs/render_figure.py [--out docs/images/touch.png]   (objects from $TANDEM3D_OBJECT_DIR or ManiSkill)
"""
import argparse

import gymnasium as gym
import imageio.v3 as iio
from mani_skill.utils.wrappers.gymnasium import CPUGymWrapper

import tandem3d_ms  # noqa: F401
from tandem3d_ms.baselines.explorers import TouchSeekingExplorer
from tandem3d_ms.env.wrappers import FlatObservations

if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", default="docs/images/touch.png")
    parser.add_argument("--object", default="019_pitcher_base")
    parser.add_argument("--steps", type=int, default=70)
    args = parser.parse_args()
    env = FlatObservations(CPUGymWrapper(gym.make("TactileRecognize-v0", render_mode="rgb_array",
                                                  human_render_camera_configs=dict(width=640, height=480))))
    obs, _ = env.reset(seed=2, options={"object_name": args.object})
    explorer = TouchSeekingExplorer(seed=2)
    for _ in range(args.steps):
        obs, _, _, _, info = env.step(explorer.act(obs))
    iio.imwrite(args.out, env.render())
    print(f"{args.out}: {int(obs['num_readings'])} readings after {args.steps} steps")
