"""The MoP-RL recipe (``python -m recipes.mop_rl``)."""
