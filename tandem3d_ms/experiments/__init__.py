"""Experiments: the methods of Table I as runnable specs, evaluation summaries, the table and the plots.
Imports everything below it (env helpers, learner, baselines); the trainer (``train/``) and the CLI import it."""
