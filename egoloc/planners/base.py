"""The interface every planner offers the robot, and what planners share."""
from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Planner(Protocol):
    """What the robot asks of a planner: ``begin_episode(index)`` before each episode, then an
    action index for each state (K,) of class scores. A learning planner also has
    ``update(s, a, r, s_next, done)``."""

    def begin_episode(self, episode: int) -> None: ...

    def act(self, scores, episode: int, greedy: bool = False) -> int: ...


def greedy_action(q, rng):
    """argmax of ``q`` (n_actions,); a tie is drawn uniformly with ``rng``, which is only
    drawn from when there is a tie."""
    best = np.flatnonzero(q == q.max())
    return int(best[0]) if len(best) == 1 else int(best[rng.integers(len(best))])
