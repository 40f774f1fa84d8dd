"""TANDEM3D's learner: the PointNet++ networks, their checkpoints, the recognition episode that a
discriminator ends, and synthetic touches for its warm start.  Imports the env helpers only."""
