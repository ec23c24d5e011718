"""Recipes built on the library: the release run and the loss ablation (the Flax examples keep theirs beside their mains)."""
