"""The MoP-RL recipe (``python -m moprl_recipes.mop_rl``)."""
