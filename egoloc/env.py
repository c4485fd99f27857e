"""Gymnasium environment: active localization as an episodic MDP, for planners other than NNQL.

``ActiveLocalizationEnv`` wraps the robot of ``egoloc.episode`` (workspace, segmentation noise,
classifier, RRPF). An episode is the paper's: L viewpoints; ``reset`` senses the first, each
``step(a)`` executes action a of the action set, senses the next viewpoint and fuses it. The
observation is the filter's class-score vector (the NNQL planner's state): float64 of shape
(K,), in [0, L] since each view adds a reciprocal rank of at most 1 to a particle's score.
The reward is +1 or -1 at the last viewpoint (top-1 right or wrong), 0 before; the episode
then terminates (never truncates). ``info`` holds the true class, the top-1, the filter's pose
estimate and its position (m) and heading (deg) errors.

Registered as ``egoloc/ActiveLocalization-v0`` (keywords: workspace, classifier, runs_root,
n_particles, n_cycles) when this module is imported.
"""
from __future__ import annotations

import math

import gymnasium
import numpy as np
from gymnasium import spaces

from egoloc.episode import TABLE1_ACTIONS

ENV_ID = "egoloc/ActiveLocalization-v0"


class ActiveLocalizationEnv(gymnasium.Env):
    """One Table 1 style episode per reset. ``robot``: an ``egoloc.episode.Robot`` (its
    planner is not used); None builds Table 1's robot for ``workspace`` and ``classifier``
    from the classifiers trained under ``runs_root``.

    reset(options) accepts {"pose": (x, y, theta)} to start there and {"rng": Generator} to
    draw the episode's noise from that generator (as ``Robot.episode`` does, so a planner run
    through the env replays the direct path exactly); by default both come from the env's
    seeded ``np_random``."""

    metadata = {"render_modes": []}

    def __init__(self, workspace="ws806", classifier="gcn", runs_root="runs/train",
                 n_particles=10_000, n_cycles=4, actions=TABLE1_ACTIONS, robot=None, seed=0):
        if robot is None:
            from egoloc.experiments.common import make_robot
            robot = make_robot(workspace, classifier, actions, n_particles, n_cycles, seed,
                               runs_root)
        if robot.n_cycles < 2:
            raise ValueError(f"an env episode needs at least 2 viewpoints, got {robot.n_cycles}")
        self.robot = robot
        k = robot.places.n_classes
        self.observation_space = spaces.Box(0.0, float(robot.n_cycles), (k,), np.float64)
        self.action_space = spaces.Discrete(len(robot.actions))
        self._pose, self._rng, self._t = None, None, 0

    def _observe(self):
        _, _, state, top1 = self.robot.sense(self._pose, self._rng)
        truth = int(self.robot.places.classify(self._pose)[0])
        x, y, theta = self.robot.pf.pose_estimate()
        dtheta = (theta - self._pose[2] + math.pi) % (2 * math.pi) - math.pi
        info = {"true_class": truth, "top1": top1, "pose": self._pose.copy(),
                "pose_estimate": (x, y, theta),
                "position_error_m": math.hypot(x - self._pose[0], y - self._pose[1]),
                "heading_error_deg": abs(math.degrees(dtheta))}
        return state, info

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        options = options or {}
        self._rng = options.get("rng", self.np_random)
        pose = options.get("pose")
        if pose is None:
            pose = self.robot.ws.sample_free_poses(1, self.np_random)[0]
        self._pose, self._t = np.asarray(pose, np.float64), 0
        self.robot.pf.reset(self._rng)
        self.robot.blocked = False
        return self._observe()

    def step(self, action):
        if self._pose is None:
            raise RuntimeError("call reset() before step()")
        if not self.action_space.contains(action):
            raise ValueError(f"action must be an integer in 0..{self.action_space.n - 1}, "
                             f"got {action!r}")
        self._pose, _ = self.robot.move(self._pose, int(action), self._rng)
        self._t += 1
        obs, info = self._observe()
        terminated = self._t == self.robot.n_cycles - 1
        reward = (1.0 if info["top1"] == info["true_class"] else -1.0) if terminated else 0.0
        if terminated:
            self._pose = None
        return obs, reward, terminated, False, info


if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="egoloc.env:ActiveLocalizationEnv")
