"""The PEBBLE baseline recipe (``python -m recipes.pebble``)."""
