"""The bake: its stages in order, and the geometry cache."""
