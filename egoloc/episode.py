"""Active localization episodes: L sense-plan-act cycles, reward at the last viewpoint.

One cycle, as the robot runs it::

    view -> (segmentation noise) -> parse -> classifier scores -> pf.observe (RRPF: reciprocal
         ranks -> RRPF.update; BayesPF: tempered softmax likelihood) -> state = pf.class_scores
         (RRPF: per-class max-pooled particle scores; BayesPF: class posterior) -> planner
         -> action -> ws.step -> pf.predict(commanded action, bump report)

Modes: ``active`` (the planner chooses; learns when training), ``passive`` (random actions),
``single`` (stop after the first viewpoint). The reward is +1 when the filter's top-1 class at
the last viewpoint is the robot's true class, else -1. The last viewpoint (every viewpoint of a
recorded episode) also records the filter's metric pose estimate (``RRPF.pose_estimate``) and
its position and heading error.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from egoloc.scene_graph import parse
from egoloc.workspace.motion import angle_gap

MODES = ("active", "passive", "single")

# Table 1 action set: (rotate deg, forward m). Not the paper's: the paper gives only its
# long-term set below. Ours has four turns in place, four turn-and-drive moves and a plain
# drive, so the robot can both look around and change its viewpoint (docs/design/episode.md).
TABLE1_ACTIONS = ((0.0, 1.0), (30.0, 0.0), (-30.0, 0.0), (90.0, 0.0), (-90.0, 0.0),
                  (180.0, 0.0), (45.0, 0.5), (-45.0, 0.5), (0.0, 0.5))
# The paper's long-term action set (§4), tuned to avoid getting stuck.
LONGTERM_ACTIONS = ((0.0, 0.5), (0.0, 1.5), (30.0, 0.3), (-35.0, 0.3), (80.0, 1.0),
                    (-85.0, 1.0), (140.0, 0.0), (-145.0, 0.0), (180.0, 0.0))

STUCK_M = 0.05   # m: a drive that an obstacle stopped this short leaves the robot stuck
PARTS = ("render", "noise", "A_preprocess", "B_filter", "C_plan", "D_retrain")


@dataclass
class Cycle:
    """What happened at one viewpoint."""
    pose: np.ndarray
    top1: int
    true_class: int
    action: int = -1             # index into the action set; -1 at the last viewpoint
    view: np.ndarray | None = None
    emap: object = None
    particles: np.ndarray | None = None
    times: dict = field(default_factory=dict)   # seconds per part of the cycle
    forward: float = 0.0         # metres driven by this cycle's action
    collided: bool = False       # the action's drive was cut short by an obstacle
    unstuck: bool = False        # the planner's action was replaced by a turn in place
    estimate: tuple = ()         # the filter's pose estimate (x m, y m, theta rad) here: at
    #                              the last viewpoint, or at every one of a recorded episode

    @property
    def position_error(self):
        """Metres between the filter's pose estimate and the true position."""
        x, y, _ = self._estimate()
        return float(np.hypot(x - self.pose[0], y - self.pose[1]))

    @property
    def heading_error(self):
        """Degrees (0..180) between the estimated and the true heading."""
        return float(np.degrees(angle_gap(self._estimate()[2], self.pose[2])))

    def _estimate(self):
        if not self.estimate:
            raise ValueError("no pose estimate at this viewpoint: an episode estimates the pose "
                             "at its last viewpoint, or at every one with record=True")
        return self.estimate


@dataclass
class EpisodeResult:
    cycles: list
    reward: float

    @property
    def success(self):
        return self.reward > 0


class Robot:
    """The sense-plan-act loop around a workspace, a classifier, a filter and a planner."""

    def __init__(self, ws, places, classifier, pf, planner=None, noise=None,
                 actions=TABLE1_ACTIONS, n_cycles=4, unstick=False):
        """unstick: after a drive that an obstacle stopped within STUCK_M, replace the next
        action by a random turn in place (the long-term walk's dead-end escape)."""
        if n_cycles < 1:
            raise ValueError(f"an episode needs at least one cycle, got {n_cycles}")
        self.ws, self.places, self.classifier = ws, places, classifier
        self.pf, self.planner, self.noise = pf, planner, noise
        self.actions = tuple(actions)
        self.turns = [i for i, a in enumerate(self.actions) if a[1] == 0.0]
        self.n_cycles = n_cycles
        self.unstick = unstick
        self.blocked = False          # the last drive hit an obstacle almost at once
        self.trace = None             # called as trace(scores, state) at every viewpoint

    def episode(self, start_pose, mode, rng, episode_index=0, learn=False, record=False,
                continue_walk=False, greedy=None):
        """Run one episode from ``start_pose``; ``rng`` drives the filter's particles,
        perception noise, actuation noise and random actions, so the same rng replays the
        same episode. With ``learn`` the planner is updated incrementally after each
        transition; ``greedy``: the planner acts greedily (default: unless it learns);
        ``continue_walk`` keeps the dead-end state of the previous episode."""
        greedy = not learn if greedy is None else greedy
        if mode not in MODES:
            raise ValueError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
        if mode == "active" and self.planner is None:
            raise ValueError("active mode needs a planner")
        clock = time.perf_counter
        pose = np.asarray(start_pose, np.float64)
        self.pf.reset(rng)
        if mode == "active":
            self.planner.begin_episode(episode_index)
        self.blocked = self.blocked and continue_walk
        n = 1 if mode == "single" else self.n_cycles
        cycles, prev = [], None
        for t in range(n):
            times = {}
            view, emap, state, top1 = self.sense(pose, rng, times)
            last = t == n - 1
            if learn and prev is not None:
                t5 = clock()
                reward = self._reward(top1, pose) if last else 0.0
                self.planner.update(prev[0], prev[1], reward, state, last)
                times["D_retrain"] = clock() - t5
            action, unstuck = -1, False
            if not last:
                t6 = clock()
                if mode == "active":
                    action = self.planner.act(state, episode_index, greedy=greedy)
                else:
                    action = int(rng.integers(len(self.actions)))
                times["C_plan"] = clock() - t6
                if self.unstick and self.blocked and self.turns:
                    action, unstuck = self.turns[int(rng.integers(len(self.turns)))], True
            cycle = Cycle(pose.copy(), top1, int(self.places.classify(pose)[0]), action,
                          view if record else None, emap if record else None,
                          self.pf.poses() if record else None, times, unstuck=unstuck,
                          estimate=self.pf.pose_estimate(top1) if last or record else ())
            cycles.append(cycle)
            if last:
                break
            prev = (state, action)
            pose, info = self.move(pose, action, rng, times)
            cycle.forward, cycle.collided = info["forward"], info["collided"]
        return EpisodeResult(cycles, self._reward(cycles[-1].top1, cycles[-1].pose))

    def sense(self, pose, rng, times=None):
        """One viewpoint: render ``pose``, segmentation noise (from ``rng``), parse, classify,
        fuse the classifier's scores into the filter (``pf.observe``: the RRPF fuses their
        reciprocal ranks, ``BayesPF`` their tempered softmax). Returns (perceived view,
        EgoMap, the filter's class scores (the planner's state), its top-1); ``times`` (a
        dict) receives the seconds of render, noise, A_preprocess and B_filter (which now
        includes the reciprocal ranks)."""
        clock = time.perf_counter
        t0 = clock()
        clean, ids = self.ws.render_with_ids(*pose)
        t1 = clock()
        view = clean if self.noise is None else self.noise(clean, rng, ids)
        t2 = clock()
        emap = parse(view)
        scores = self.classifier.scores(emap)
        t3 = clock()
        self.pf.observe(scores)
        state = self.pf.class_scores()
        top1 = self.pf.top1()
        t4 = clock()
        if self.trace is not None:
            self.trace(scores, state)
        if times is not None:
            times.update(render=t1 - t0, noise=t2 - t1, A_preprocess=t3 - t2, B_filter=t4 - t3)
        return view, emap, state, top1

    def move(self, pose, action, rng, times=None):
        """Execute action index ``action`` from ``pose`` (actuation noise from ``rng``) and
        tell the filter what the robot knows: the command and its bump sensor, never the
        executed motion (info's rotation and forward are the simulator's ground truth).
        Returns (new pose, ws.step's info); the filter's seconds are added to
        times['B_filter']."""
        pose, info = self.ws.step(pose, self.actions[action], rng)
        self.blocked = info["collided"] and info["forward"] < STUCK_M
        t0 = time.perf_counter()
        self.pf.predict(self.actions[action], bumped=info["collided"])
        if times is not None:
            times["B_filter"] = times.get("B_filter", 0.0) + time.perf_counter() - t0
        return pose, info

    def _reward(self, top1, pose):
        return 1.0 if top1 == int(self.places.classify(pose)[0]) else -1.0
