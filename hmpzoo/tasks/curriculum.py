"""The training curricula of the phase-3 tasks: one level in [0, 1] a PPO iteration.

`hmpzoo.train.ppo` calls `task.set_curriculum(iteration)` before each iteration; evaluation never does, and
its tasks are built with `curriculum_iterations=0` (the full task).
"""

from __future__ import annotations


def curriculum_level(iteration: int, iterations: int) -> float:
    """Linear: 0 at iteration 0, 1 from `iterations` on (1 throughout when iterations is 0)."""
    return 1.0 if iterations == 0 else min(1.0, iteration / iterations)


def at_level(initial: float, final: float, level: float) -> float:
    """A setting at a curriculum level: `initial` at 0, `final` at 1, linear between."""
    return initial + level * (final - initial)
