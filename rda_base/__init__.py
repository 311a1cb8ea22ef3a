"""The bottom layer: the project's errors and units. It imports nothing of the project."""
