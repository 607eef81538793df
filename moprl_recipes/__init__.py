"""Recipes: hydra entry points that build moprl components from configs."""
