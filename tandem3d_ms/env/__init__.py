"""Env helpers under the task (``tasks/``) and the finger (``agents/``): the objects and their meshes, the
noise models, seeds, gymnasium wrappers, vector envs (worker processes or Ray actors) and trajectory replay.
Nothing here imports the learner, the baselines or the experiments."""
