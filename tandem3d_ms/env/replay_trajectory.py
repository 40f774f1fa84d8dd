"""ManiSkill's trajectory replay (``mani_skill.trajectory.replay_trajectory``) with TactileRecognize-v0
registered: ``python -m tandem3d_ms.env.replay_trajectory --traj-path T.h5 [its options]``.

ManiSkill's own ``python -m mani_skill.trajectory.replay_trajectory`` looks the recorded env id up in
gymnasium's registry before anything imports this package (gymnasium 1.x loads no env plugins), so it
does not find the id.  Replays run in this process: keep ``--num-procs 1``, the default.
"""
from __future__ import annotations

import multiprocessing as mp

from mani_skill.trajectory.replay_trajectory import main, parse_args

if __name__ == "__main__":
    mp.set_start_method("spawn")  # as ManiSkill's own entry point does
    main(parse_args())
