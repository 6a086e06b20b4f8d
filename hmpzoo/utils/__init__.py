"""Small generic helpers shared by motion, tasks and evaluation (no simulator, no robot)."""
