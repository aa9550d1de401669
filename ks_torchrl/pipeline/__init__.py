"""The pipeline over the agents: recipes (config), checkpoints, the run folder, training and evaluation."""
