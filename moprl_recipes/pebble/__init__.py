"""The PEBBLE baseline recipe (``python -m moprl_recipes.pebble``)."""
