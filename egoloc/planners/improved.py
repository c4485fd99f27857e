"""A trained planner: one step of policy improvement over the best fixed action.

Base policy. The fixed action b that Table 1's "best fixed" row chose on validation episodes.

Training data (``collect``). Episodes of the robot on the training stream (``train_starts``,
``train_episode``, as the paper's planner trains) that deviate once: at decision tau, drawn
uniformly from 0..L-2, an action drawn uniformly from the action set; after tau the base
action b; before tau a random prefix (each decision b with probability PREFIX_BASE, else a
uniform action), so that the decisions the planner meets after leaving b, with their previous
actions and the headings already seen, are in the data. All draws come from the planner's
stream of the episode. Each records the filter's class scores (float64, as ``act`` reads
them) at every decision, the actions and the outcome (1 when the top-1 at the last viewpoint
is right, else 0). An episode whose actions after decision t are all b is a sample of
Q_b(x_t, a_t), the success of taking a_t at t and following b after: every episode at its
last non-base decision and after, so at decision t the base action's value learns from the
episodes that never left b or left it before t (or drew b at tau), an alternative's from those
that deviated at t. The histories differ between the two groups (a run of b after an earlier
deviation, or a random prefix); the features carry the previous action and the headings
seen, not the whole history.

Features (``features``). What generalises across place classes, from the score vector, the
actions taken and the robot's map (``PlaceTable``, built once from the workspace, its place
classes and the classifier's training poses):

- the two best classes' scores and their gap and the 5th best score, each per fused view;
  the share of classes holding a score; how many lie within half a view of the best;
- the best and second-best classes' centre poses (x, y m; cos, sin of the heading), the
  distance between them (m) and the cosine of their heading gap;
- for the best class, the share of each action's commanded drive that the map lets a robot
  complete from the class's training poses (1 for turns): whether a wall is ahead;
- which of the four quarter turns from here (0, +90, 180, -90 deg, within 45 deg) the
  episode's views already looked along;
- the previous action (none at the first decision) and the candidate action, one-hot.

Fit. One gradient-boosted tree model (scikit-learn's ``HistGradientBoostingRegressor``, one
thread, seeded) per decision index t regresses the outcome of the episodes that followed b
after t. Its trees are kept as arrays (``Trees``) and evaluated by a Numba kernel,
which gives scikit-learn's predictions (tested) at a small fraction of its per-call cost.

Act. At decision t, the action of highest Q_t, where the base action's Q gets ``margin``
added: the planner leaves b only where the model expects more than ``margin`` (a success
probability) from another action. ``margin`` is chosen on validation episodes
(docs/design/planner.md). Ties are drawn from the episode's tie stream.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from egoloc import streams
from egoloc.fileio import ArtifactError, read_npz, write_npz
from egoloc.planners.base import greedy_action

KIND = "planner/improved"
FORMAT_VERSION = 3   # 2: random prefix before the deviation, float64 scores; 3: decision t
#                      learns from every episode that follows the base action after t
MARGIN = 0.05            # success probability the base action is preferred by
PREFIX_BASE = 0.5        # chance of the base action at a decision before the deviation
MODEL_PARAMS = {"max_iter": 200, "learning_rate": 0.05, "max_leaf_nodes": 15,
                "min_samples_leaf": 40, "l2_regularization": 1.0}


class PlaceTable:
    """What the planner knows of the map per place class: its centre pose (K, 3) and, per
    action, the mean share of the commanded drive completed from the class's sample poses
    (K, A) (1.0 for turns in place)."""

    def __init__(self, centres, drive_share):
        self.centres = np.ascontiguousarray(centres, np.float64)
        self.drive_share = np.ascontiguousarray(drive_share, np.float64)
        if self.centres.ndim != 2 or self.centres.shape[1] != 3 or \
                self.drive_share.shape[0] != len(self.centres):
            raise ValueError("a place table is centres (K, 3) and drive shares (K, A)")

    @classmethod
    def build(cls, ws, places, actions, poses, per_class=16):
        """From the workspace ``ws``, its ``places`` and sample poses (n, 3) (e.g. the
        classifier's training poses): up to ``per_class`` poses of each class are driven
        through every action without noise; a class with no sample pose uses its centre."""
        centres = places.class_centres()
        poses = np.asarray(poses, np.float64)
        y = places.classify(poses)
        share = np.ones((places.n_classes, len(actions)))
        drives = [i for i, (_, f) in enumerate(actions) if f > 0]
        for c in range(places.n_classes):
            mine = poses[y == c][:per_class]
            if not len(mine):
                mine = centres[c:c + 1]
            for i in drives:
                share[c, i] = np.mean([ws.step(p, actions[i])[1]["forward"] for p in mine]) \
                    / actions[i][1]
        return cls(centres, share)


def score_features(scores, t, table):
    """(n, F) float64 features of class scores (n, K) at decision t (module docstring)."""
    scores = np.atleast_2d(np.asarray(scores, np.float64))
    n_views, rows = t + 1.0, np.arange(len(scores))
    order = np.argsort(-scores, axis=1, kind="stable")[:, :5]
    c1, c2 = order[:, 0], order[:, 1]
    best, second = scores[rows, c1], scores[rows, c2]
    p1, p2 = table.centres[c1], table.centres[c2]
    gap = p1[:, 2] - p2[:, 2]
    return np.column_stack([
        best / n_views, second / n_views, (best - second) / n_views,
        scores[rows, order[:, 4]] / n_views, np.count_nonzero(scores, axis=1) / scores.shape[1],
        np.count_nonzero(scores >= (best - 0.5)[:, None], axis=1),
        p1[:, 0], p1[:, 1], np.cos(p1[:, 2]), np.sin(p1[:, 2]), p2[:, 0], p2[:, 1],
        np.cos(p2[:, 2]), np.sin(p2[:, 2]), np.hypot(*(p1[:, :2] - p2[:, :2]).T), np.cos(gap),
        table.drive_share[c1]])


def turned_features(turns_deg):
    """(n, 4) for the headings already seen, as turns (deg) from the current heading (n, m):
    whether a view was taken within 45 deg of 0, +90, 180 and -90 deg from here."""
    turns = np.atleast_2d(np.asarray(turns_deg, np.float64))
    out = np.zeros((len(turns), 4))
    for j, centre in enumerate((0.0, 90.0, 180.0, -90.0)):
        gap = (turns - centre + 180.0) % 360.0 - 180.0
        out[:, j] = (np.abs(gap) < 45.0).any(axis=1) if turns.shape[1] else 0.0
    return out


def design(features, prev_action, n_actions, actions=None):
    """Rows (n * n_actions, F + 2 A + 1) of n decisions: features (n, F), their previous
    action (n,) (-1: none) one-hot over A + 1 slots, and a candidate action one-hot; with
    ``actions`` (n,) the row of that action alone (n rows), else every candidate in turn,
    the candidates of a decision consecutive."""
    features = np.atleast_2d(features)
    n = len(features)
    prev = np.broadcast_to(np.asarray(prev_action, np.int64), (n,)) + 1
    if actions is None:
        features, prev = np.repeat(features, n_actions, axis=0), np.repeat(prev, n_actions)
        actions = np.tile(np.arange(n_actions), n)
    rows = len(features)
    one_hot = np.zeros((rows, 2 * n_actions + 1))
    one_hot[np.arange(rows), prev] = 1.0
    one_hot[np.arange(rows), n_actions + 1 + np.asarray(actions, np.int64)] = 1.0
    return np.column_stack([features, one_hot])


class Trees:
    """A fitted ensemble of regression trees as arrays: node ``feature`` (-1 at a leaf),
    ``threshold`` (a row goes left when its feature is <= it), ``left``, ``right`` (node
    indices within the tree), ``value`` (at leaves), each tree's first node in ``start``
    (n_trees + 1,), and the ``baseline`` added to the sum of the leaves reached."""

    _ARRAYS = ("feature", "threshold", "left", "right", "value", "start")

    def __init__(self, feature, threshold, left, right, value, start, baseline):
        self.feature = np.ascontiguousarray(feature, np.int64)
        self.threshold = np.ascontiguousarray(threshold, np.float64)
        self.left = np.ascontiguousarray(left, np.int64)
        self.right = np.ascontiguousarray(right, np.int64)
        self.value = np.ascontiguousarray(value, np.float64)
        self.start = np.ascontiguousarray(start, np.int64)
        self.baseline = float(baseline)
        n = len(self.feature)
        if not all(len(getattr(self, a)) == n for a in self._ARRAYS[1:5]) or \
                self.start[-1] != n or np.any(np.diff(self.start) < 1):
            raise ValueError("the tree arrays disagree in length")

    @classmethod
    def of(cls, model):
        """The trees of a fitted ``HistGradientBoostingRegressor`` on numerical features
        (a categorical split is refused)."""
        nodes = [tree.nodes for (tree,) in model._predictors]
        if any(n["is_categorical"].any() for n in nodes):
            raise ValueError("categorical splits are not supported")
        cat = np.concatenate
        return cls(cat([np.where(n["is_leaf"], -1, n["feature_idx"]) for n in nodes]),
                   cat([n["num_threshold"] for n in nodes]),
                   cat([n["left"] for n in nodes]), cat([n["right"] for n in nodes]),
                   cat([n["value"] for n in nodes]),
                   np.cumsum([0] + [len(n) for n in nodes]),
                   np.ravel(model._baseline_prediction)[0])

    def predict(self, rows):
        """(n,) the ensemble's prediction of each row of ``rows`` (n, F)."""
        out = np.empty(len(rows))
        _predict(np.ascontiguousarray(rows, np.float64), self.feature, self.threshold,
                 self.left, self.right, self.value, self.start, self.baseline, out)
        return out


@njit(cache=True)
def _predict(rows, feature, threshold, left, right, value, start, baseline, out):
    for i in range(rows.shape[0]):
        total = baseline
        for t in range(start.shape[0] - 1):
            node = start[t]
            while feature[node] >= 0:
                f = feature[node]
                node = start[t] + (left[node] if rows[i, f] <= threshold[node]
                                   else right[node])
            total += value[node]
        out[i] = total


def seen_turns(rotations_deg, actions, t):
    """(n, t + 1) headings of views 0..t relative to view t's (deg), for episodes whose
    actions (n, >= t) turned by ``rotations_deg`` (A,) each."""
    rot = np.asarray(rotations_deg, np.float64)[np.asarray(actions, np.int64)[:, :t]]
    after = np.cumsum(rot[:, ::-1], axis=1)[:, ::-1] if t else rot
    return np.column_stack([-after, np.zeros(len(rot))])


def follows_base_after(actions, base, t):
    """(n,) bool: the episodes (actions (n, D)) that took ``base`` at every decision after t,
    whose outcome is therefore a sample of Q_b at decision t of the action taken there."""
    return np.all(np.asarray(actions)[:, t + 1:] == base, axis=1)


class _Deviation:
    """The behaviour policy of ``collect`` (module docstring): a random prefix, at decision
    tau a uniform action, then the base action; records the scores of each decision."""

    def __init__(self, n_actions, base, n_decisions, seed):
        self.n_actions, self.base, self.n_decisions, self.seed = n_actions, base, n_decisions, seed
        self.states, self.actions, self.taus = [], [], []

    def begin_episode(self, episode):
        rng = streams.generator(self.seed, "planner", episode)
        tau = int(rng.integers(self.n_decisions))
        prefix = [self.base if rng.random() < PREFIX_BASE else int(rng.integers(self.n_actions))
                  for _ in range(tau)]
        self.plan = prefix + [int(rng.integers(self.n_actions))]
        self.taus.append(tau)
        self.states.append([])
        self.actions.append([])

    def act(self, scores, episode, greedy=False):
        t = len(self.actions[-1])
        action = self.plan[t] if t < len(self.plan) else self.base
        self.states[-1].append(np.array(scores, np.float64))
        self.actions[-1].append(action)
        return action


class ImprovedPlanner:
    """Greedy over per-decision models of Q_b (module docstring). ``actions``: the robot's
    (r deg, f m) pairs; ``base``: the base action b; ``models[t]`` predicts Q of the rows of
    ``design`` at decision t; ``seed`` seeds the tie stream and the fits."""

    def __init__(self, actions, table, base, margin=MARGIN, models=(), seed=0):
        self.actions = tuple((float(r), float(f)) for r, f in actions)
        if not 0 <= int(base) < len(self.actions):
            raise ValueError(f"base action must be in 0..{len(self.actions) - 1}, got {base}")
        if not 0.0 <= margin <= 1.0:
            raise ValueError(f"margin is a success probability in [0, 1], got {margin}")
        self.rotations = np.array([r for r, _ in self.actions])
        self.table, self.base, self.margin = table, int(base), float(margin)
        self.models, self.seed = list(models), int(seed)
        self.begin_episode(0)

    @property
    def n_actions(self):
        return len(self.actions)

    def begin_episode(self, episode):
        """A new episode: decision 0, no previous action, the episode's tie stream."""
        self._taken = []
        self._ties = streams.generator(self.seed, "planner_ties", episode)

    def features(self, scores, taken):
        """(n, F) features of n decisions with class scores (n, K) after the actions
        ``taken`` (n, t); the decision index t is their count."""
        scores = np.atleast_2d(scores)
        taken = np.asarray(taken, np.int64).reshape(len(scores), -1)
        t = taken.shape[1]
        return np.column_stack([score_features(scores, t, self.table),
                                turned_features(seen_turns(self.rotations, taken, t))])

    def q_values(self, scores, taken=()):
        """(n_actions,) the models' Q_b of every action for class scores (K,) after the
        actions ``taken`` (the margin not added)."""
        t = len(taken)
        rows = design(self.features(scores, [list(taken)]), taken[-1] if t else -1,
                      self.n_actions)
        return self.models[min(t, len(self.models) - 1)].predict(rows)

    def act(self, scores, episode, greedy=True):
        """The action of highest Q, the base action's raised by ``margin`` (never explores)."""
        q = self.q_values(scores, self._taken)
        q[self.base] += self.margin
        action = greedy_action(q, self._ties)
        self._taken.append(action)
        return action

    @staticmethod
    def collect(robot, base, starts, episode_rngs, seed=0):
        """Run ``robot`` from each start pose with its generator (``episode_rngs``, one per
        start) under the deviation policy of base action ``base``; returns (states (N, D, K)
        float64, actions (N, D), success (N,) bool), D = the robot's decisions."""
        n_decisions = robot.n_cycles - 1
        if n_decisions < 1:
            raise ValueError("an improved planner needs episodes of at least 2 viewpoints")
        behaviour = _Deviation(len(robot.actions), base, n_decisions, seed)
        kept, robot.planner = robot.planner, behaviour
        try:
            success = [robot.episode(pose, "active", rng, episode_index=i).success
                       for i, (pose, rng) in enumerate(zip(starts, episode_rngs))]
        finally:
            robot.planner = kept
        return (np.array(behaviour.states, np.float64), np.array(behaviour.actions, np.int64),
                np.array(success, bool))

    def fit(self, states, actions, success):
        """Fit one model per decision on ``collect``'s episodes: decision t learns from every
        episode that took the base action after t (``follows_base_after``). Returns self."""
        from sklearn.ensemble import HistGradientBoostingRegressor
        from threadpoolctl import threadpool_limits
        states, actions = np.asarray(states, np.float64), np.asarray(actions, np.int64)
        target = np.asarray(success, np.float64)
        n, d, _ = states.shape
        if actions.shape != (n, d) or target.shape != (n,):
            raise ValueError(f"{n} episodes of {d} decisions need actions ({n}, {d}) and "
                             f"{n} outcomes, got {actions.shape} and {target.shape}")
        self.models = []
        for t in range(d):
            mine = follows_base_after(actions, self.base, t)
            x = self.features(states[mine, t], actions[mine, :t])
            prev = actions[mine, t - 1] if t else np.full(mine.sum(), -1)
            model = HistGradientBoostingRegressor(random_state=self.seed, **MODEL_PARAMS)
            with threadpool_limits(1, user_api="openmp"):
                model.fit(design(x, prev, self.n_actions, actions[mine, t]), target[mine])
            self.models.append(Trees.of(model))
        return self

    def get_params(self):
        return dict(actions=[list(a) for a in self.actions], base=self.base,
                    margin=self.margin, seed=self.seed)

    def save(self, path, provenance=None):
        """Write the planner as a checksummed artifact (its map table and each decision's
        trees); ``provenance`` as for the other planners. Returns the file's checksum."""
        arrays = {"centres": self.table.centres, "drive_share": self.table.drive_share,
                  "baselines": np.array([m.baseline for m in self.models])}
        for t, model in enumerate(self.models):
            arrays.update({f"{name}_{t}": getattr(model, name) for name in Trees._ARRAYS})
        return write_npz(path, KIND, FORMAT_VERSION,
                         {"params": self.get_params(), **(provenance or {})}, arrays)

    @classmethod
    def load(cls, path, expect=None, rebuild="make reproduce"):
        """Planner saved by ``save``, verified (``expect``: provenance values it must carry)."""
        remedy = f"rebuild it with `{rebuild}`"
        arrays, meta = read_npz(path, KIND, FORMAT_VERSION, remedy, expect)
        try:
            models = [Trees(*(arrays[f"{name}_{t}"] for name in Trees._ARRAYS), baseline)
                      for t, baseline in enumerate(arrays["baselines"])]
            planner = cls(**meta["config"]["params"], models=models,
                          table=PlaceTable(arrays["centres"], arrays["drive_share"]))
        except (KeyError, TypeError, ValueError) as e:
            raise ArtifactError(f"{path} holds an inconsistent planner ({e}); "
                                f"{remedy}") from None
        planner.checksum_ = meta["checksum"]
        return planner
