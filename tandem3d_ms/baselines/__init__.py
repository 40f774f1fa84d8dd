"""The paper's scripted explorers (random walk, not-go-back, info-gain, edge-follower, the contour expert)
and ICP recognition.  Imports the env helpers and the learner."""
