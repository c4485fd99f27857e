"""Gymnasium environment: active localization as an episodic MDP, for planners other than NNQL.

``ActiveLocalizationEnv`` wraps the robot of ``egoloc.episode`` (workspace, segmentation noise,
classifier, RRPF). An episode is the paper's: L viewpoints; ``reset`` senses the first, each
``step(a)`` executes action a of the action set, senses the next viewpoint and fuses it. The
observation is the filter's class-score vector (the NNQL planner's state): float64 of shape
(K,), in [0, L] since each view adds a reciprocal rank of at most 1 to a particle's score.
The reward is +1 or -1 at the last viewpoint (top-1 right or wrong), 0 before; the episode
then terminates (never truncates). ``info`` holds the true class, the top-1, the filter's pose
estimate and its position (m) and heading (deg) errors.

Registered as ``egoloc/ActiveLocalization-v0`` by ``import egoloc`` (``gymnasium.make`` keywords:
workspace, classifier, runs_root, n_particles, n_cycles, obs_dtype, render_mode).
``obs_dtype=np.float32`` gives float32 observations (what most RL libraries expect);
``render_mode="rgb_array"``: ``render()`` returns the picture of the current viewpoint, its
perceived view and parsed graph beside the map with the particles (egoloc.viz).

Building the env limits this process's torch, BLAS and OpenMP pools to ``EGOLOC_THREADS``
threads (default 1; ``egoloc.jobs.limit_threads``), so that SubprocVecEnv workers on shared
cores do not spin against each other.

Vectorised, e.g. four copies in one process for stable-baselines3:

    from stable_baselines3.common.env_util import make_vec_env
    import egoloc
    venv = make_vec_env(egoloc.ENV_ID, n_envs=4, seed=0,
                        env_kwargs={"workspace": "ws806", "obs_dtype": np.float32})
"""
from __future__ import annotations

import math

import gymnasium
import numpy as np
from gymnasium import spaces

from egoloc import ENV_ID
from egoloc.episode import TABLE1_ACTIONS


class ActiveLocalizationEnv(gymnasium.Env):
    """One Table 1 style episode per reset. ``robot``: an ``egoloc.episode.Robot`` (its
    planner is not used); None builds Table 1's robot for ``workspace`` and ``classifier``
    from the classifiers trained under ``runs_root``.

    reset(options) accepts {"pose": (x, y, theta)} to start there and {"rng": Generator} to
    draw the episode's noise from that generator (as ``Robot.episode`` does, so a planner run
    through the env replays the direct path exactly); by default both come from the env's
    seeded ``np_random``."""

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, workspace="ws806", classifier="gcn", runs_root="runs/train",
                 n_particles=10_000, n_cycles=4, actions=TABLE1_ACTIONS, robot=None, seed=0,
                 obs_dtype=np.float64, render_mode=None):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if np.dtype(obs_dtype) not in (np.float32, np.float64):
            raise ValueError(f"obs_dtype must be float32 or float64, got {obs_dtype!r}")
        self.render_mode, self.obs_dtype = render_mode, np.dtype(obs_dtype)
        from egoloc.jobs import limit_threads
        limit_threads()                  # a vectorised env's worker is an egoloc process too
        if robot is None:
            from egoloc.experiments.common import make_robot
            robot = make_robot(workspace, classifier, actions, n_particles, n_cycles, seed,
                               runs_root)
        if robot.n_cycles < 2:
            raise ValueError(f"an env episode needs at least 2 viewpoints, got {robot.n_cycles}")
        self.robot = robot
        k = robot.places.n_classes
        self.observation_space = spaces.Box(0.0, float(robot.n_cycles), (k,), self.obs_dtype)
        self.action_space = spaces.Discrete(len(robot.actions))
        self._pose, self._rng, self._t = None, None, 0
        self._last = None                        # (pose, view, emap, top1) for render

    def _observe(self):
        view, emap, state, top1 = self.robot.sense(self._pose, self._rng)
        self._last = (self._pose.copy(), view, emap, top1)
        truth = int(self.robot.places.classify(self._pose)[0])
        x, y, theta = self.robot.pf.pose_estimate()
        dtheta = (theta - self._pose[2] + math.pi) % (2 * math.pi) - math.pi
        info = {"true_class": truth, "top1": top1, "pose": self._pose.copy(),
                "pose_estimate": (x, y, theta),
                "position_error_m": math.hypot(x - self._pose[0], y - self._pose[1]),
                "heading_error_deg": abs(math.degrees(dtheta))}
        return state.astype(self.obs_dtype, copy=False), info

    def render(self):
        """(H, W, 3) uint8: the last viewpoint's perceived view with its graph beside the map
        with the particles, the robot (red) and the top-1 place class (blue); None without
        ``render_mode="rgb_array"`` or before ``reset``."""
        if self.render_mode != "rgb_array" or self._last is None:
            return None
        from egoloc import viz
        pose, view, emap, top1 = self._last
        return viz.viewpoint_image(self.robot.ws, self.robot.places, pose, view, emap,
                                   self.robot.pf.poses(), top1)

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

