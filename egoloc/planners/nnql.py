"""Nearest-neighbour Q-learning (Shah & Xie 2018) over per-action bag-of-words indexes (§3.3).

State. A particle filter's per-class score vector s (K,) is read as visual words: its top-M
classes of positive score, with reciprocal-rank weights 1/(rank+1) (rank 0 = best, ties to the
lower class index). A class of score 0 holds no particle and is no word: a state with fewer than
M scored classes has fewer words (stored as -1 past its last word), so states with few
hypotheses never share made-up words.

Similarity. sim(x, y) = sum over shared words of w_x * w_y (dot product of the sparse RR vectors).
It is computed exactly in integers: rank r weighs L // (r+1) with L = lcm(1..M), and the float
returned is that integer / L^2, so the frequent ties of RR weights are true ties, broken by the
lower item id, here and in any brute-force reference alike.

Database. Triplets (s, a, q) are stored as a struct of arrays that doubles when full: words
(N, M) int32 (the word at each rank; the weight follows from the rank), action (N,) int32 and
q (N,) float64. Item ids are global, in insertion order.

Bounded inverted index. One index per action: for each (action, word) a ring buffer of fixed
capacity P (`posting_cap`) holding (item id, rank of the word in that item) for the P most
recent items of that action containing the word; older entries are overwritten. A query scans
the M postings of its words, at most M * P entries, accumulating sim per item in a temporary
open-addressing hash table of fixed size (the paper's "temporary hash table that maps score
values to items"), then keeps the k best: O(M * P) whatever the database size. While no posting
of the query's words has overflowed the result equals brute force exactly; past that, an item
counts only the words under which it is still indexed, which biases retrieval towards recent
items, whose q values are the fresher.

Q estimate. Q(s, a) = mean q of the k = 4 most similar items of action a; the mean of fewer
when fewer share a word with s; `q_init` (0.0) when none does.

Update. target = r + gamma * max_p Q(s', p) (just r when done); with Q_hat = Q(s, a),
the new triplet (s, a, Q_hat + alpha (target - Q_hat)) is appended to action a's index, and each
of the k neighbours that made Q_hat moves q <- q + alpha (target - q), as NNQL updates its
neighbours. The second rule matters: similarity ties go to the lower (older) id, so an often
retrieved old item would otherwise keep its first value forever. After an update the new item's q
equals the mean of its updated neighbours' q.

Exploration. Episodes are counted from 0; episodes 0..24 (`n_random_episodes`) act uniformly at
random, later ones are epsilon-greedy with epsilon = 1 / (0.1 (episode + 1) + 1). Greedy ties
(equal Q, e.g. every action at `q_init` when no item shares a word with the state) are broken
uniformly at random, never by action index, from the planner's tie stream of the episode
(``egoloc.streams`` "planner_ties", keyed by the episode index and restarted by
``begin_episode``), so an episode replays alike whichever episodes the planner played before.

This is the paper's planner ("nnql" in ``egoloc.planners``). Why M = 8 and P = 16, with the measurements: docs/design/planner.md.
The kernels share the planner's scratch buffers: one planner must not be queried from two
threads at once.
"""
import math
from typing import NamedTuple

import numpy as np
from numba import njit

from egoloc import streams
from egoloc.fileio import ArtifactError, read_npz, write_npz
from egoloc.planners.base import greedy_action

FORMAT_VERSION = 3   # 2: a checksummed egoloc.fileio artifact; 3: -1 past an item's last word
_MAX_M = 20  # M * lcm(1..M)^2 must fit in int64


def int_weights(m):
    """Integer RR weights L // (r+1) for ranks 0..m-1, L = lcm(1..m); also returns L."""
    lcm = math.lcm(*range(1, m + 1))
    return lcm // np.arange(1, m + 1, dtype=np.int64), lcm


def epsilon(episode, n_random_episodes=25):
    """Exploration rate of an episode (counted from 0): 1 before `n_random_episodes`, then the paper's."""
    if episode < n_random_episodes:
        return 1.0
    return 1.0 / (0.1 * (episode + 1) + 1.0)


class Index(NamedTuple):
    """Per-action ring buffers, shape (n_actions, K, posting_cap), and their fill counts."""
    post_ids: np.ndarray     # int32 item ids
    post_rank: np.ndarray    # int8 rank of the word in that item
    post_count: np.ndarray   # (n_actions, K) int64 items ever pushed


class Scratch(NamedTuple):
    """A query's temporary hash table and its k-best result."""
    keys: np.ndarray         # int32 item ids, -1 where free
    vals: np.ndarray         # int64 accumulated integer similarity
    used: np.ndarray         # int32 slots touched by this query
    out_ids: np.ndarray      # (k,) int64 best items
    out_sims: np.ndarray     # (k,) int64 their integer similarities
    scanned: np.ndarray      # (1,) int64 posting entries the last query read


# ----------------------------------------------------------------------------------- kernels
@njit(cache=True)
def _top_words(scores, m):
    """Classes of the m highest positive scores, best first, ties to the lower class index;
    -1 fills the ranks past the last positive score."""
    top = np.full(m, -1, np.int64)
    val = np.empty(m, np.float64)
    n = 0
    for c in range(scores.shape[0]):
        x = scores[c]
        if not x > 0.0 or (n == m and not x > val[m - 1]):
            continue
        j = n if n < m else m - 1
        while j > 0 and val[j - 1] < x:
            top[j] = top[j - 1]
            val[j] = val[j - 1]
            j -= 1
        top[j] = c
        val[j] = x
        if n < m:
            n += 1
    return top


@njit(cache=True)
def _top_words_rows(states, m):
    out = np.empty((states.shape[0], m), np.int32)
    for i in range(states.shape[0]):
        out[i] = _top_words(states[i], m)
    return out


@njit(cache=True)
def _push(item, words, a, index):
    """Append `item` to the ring buffers of its words in action a's index."""
    post_ids, post_rank, post_count = index
    cap = post_ids.shape[2]
    for r in range(words.shape[0]):
        w = words[r]
        if w < 0:                            # past the state's last word
            break
        slot = post_count[a, w] % cap
        post_ids[a, w, slot] = item
        post_rank[a, w, slot] = r
        post_count[a, w] += 1


@njit(cache=True)
def _push_many(words, actions, start, index):
    for i in range(words.shape[0]):
        _push(start + i, words[i], actions[i], index)


@njit(cache=True)
def _knn(words, a, k, wint, index, scratch):
    """k most similar items of action a; fills scratch's out_ids/out_sims, returns how many."""
    post_ids, post_rank, post_count = index
    keys, vals, used, out_ids, out_sims, scanned = scratch
    cap = post_ids.shape[2]
    mask = keys.shape[0] - 1
    shift = 32
    t = keys.shape[0]
    while t > 1:
        t >>= 1
        shift -= 1
    n_used = 0
    scanned[0] = 0
    for i in range(words.shape[0]):
        w = words[i]
        if w < 0:
            break
        wq = wint[i]
        for j in range(min(post_count[a, w], cap)):
            scanned[0] += 1
            item = post_ids[a, w, j]
            h = ((item * 2654435761) & 0xFFFFFFFF) >> shift
            key = keys[h]
            while key != item and key != -1:   # linear probing; the table is <= 1/8 full
                h = (h + 1) & mask
                key = keys[h]
            keys[h] = item                       # branch-free insert: vals stay 0 when free
            used[n_used] = h
            n_used += key == -1
            vals[h] += wq * wint[post_rank[a, w, j]]
    n = 0
    for u in range(n_used):
        h = used[u]
        item = keys[h]
        sim = vals[h]
        keys[h], vals[h] = -1, 0
        if n == k and (sim < out_sims[k - 1] or (sim == out_sims[k - 1] and item > out_ids[k - 1])):
            continue
        j = n if n < k else k - 1
        while j > 0 and (out_sims[j - 1] < sim or (out_sims[j - 1] == sim and out_ids[j - 1] > item)):
            out_ids[j] = out_ids[j - 1]
            out_sims[j] = out_sims[j - 1]
            j -= 1
        out_ids[j] = item
        out_sims[j] = sim
        if n < k:
            n += 1
    return n


@njit(cache=True)
def _q_of_words(words, a, k, q_init, wint, index, scratch, item_q):
    n = _knn(words, a, k, wint, index, scratch)
    if n == 0:
        return q_init
    out_ids = scratch.out_ids
    total = 0.0
    for j in range(n):
        total += item_q[out_ids[j]]
    return total / n


@njit(cache=True)
def _q_action(scores, a, k, q_init, wint, index, scratch, item_q):
    return _q_of_words(_top_words(scores, wint.shape[0]), a, k, q_init, wint, index, scratch, item_q)


@njit(cache=True)
def _q_all(scores, k, q_init, wint, index, scratch, item_q):
    words = _top_words(scores, wint.shape[0])
    n_actions = index.post_count.shape[0]
    q = np.empty(n_actions, np.float64)
    for a in range(n_actions):
        q[a] = _q_of_words(words, a, k, q_init, wint, index, scratch, item_q)
    return q


@njit(cache=True)
def _update(s, a, r, s_next, done, alpha, gamma, q_init, k, wint, index, scratch,
            item_words, item_action, item_q, n_items):
    """One NNQL step (see module docstring); appends item `n_items` and returns its q."""
    target = r
    if not done:
        target += gamma * np.max(_q_all(s_next, k, q_init, wint, index, scratch, item_q))
    words = _top_words(s, wint.shape[0])
    n = _knn(words, a, k, wint, index, scratch)
    q_hat = q_init
    if n > 0:
        out_ids = scratch.out_ids
        q_hat = 0.0
        for j in range(n):
            q_hat += item_q[out_ids[j]]
        q_hat /= n
        for j in range(n):
            item_q[out_ids[j]] += alpha * (target - item_q[out_ids[j]])
    q_new = q_hat + alpha * (target - q_hat)
    item_words[n_items] = words
    item_action[n_items] = a
    item_q[n_items] = q_new
    _push(n_items, words, a, index)
    return q_new


# -------------------------------------------------------------------------------- public API
def state_words(scores, m):
    """The words of state `scores` (K,): its top-m classes of positive score, best first, ties
    to the lower index, and their reciprocal-rank weights 1/(rank+1): (word_ids int64 (n,),
    weights float64 (n,)), n <= m the number of positive scores."""
    scores = np.asarray(scores, dtype=np.float64)
    if not 1 <= m <= scores.shape[0]:
        raise ValueError(f"m={m} must be in 1..{scores.shape[0]}")
    words = _top_words(scores, m)
    words = words[words >= 0]
    return words, 1.0 / np.arange(1, len(words) + 1)


class NNQPlanner:
    """NNQL action planner; states are per-class score vectors (K,) (see module docstring).

    n_actions, n_classes: |A| and K.  k: neighbours averaged per Q estimate.  m: words per state
    (<= 20).  alpha, gamma: learning rate and discount.  q_init: Q where no stored item shares a
    word.  posting_cap: ring-buffer length P per (action, word); a query scans <= m * P entries.
    n_random_episodes: episodes acting at random before epsilon-greedy.  seed: of the planner's
    own streams (``egoloc.streams``: "planner" for exploration, "planner_ties" for ties).
    """

    def __init__(self, n_actions, n_classes, k=4, m=8, alpha=0.1, gamma=0.9, q_init=0.0,
                 posting_cap=16, n_random_episodes=25, seed=0):
        if not 1 <= m <= min(n_classes, _MAX_M):
            raise ValueError(f"m={m} must be in 1..{min(n_classes, _MAX_M)}")
        if min(k, posting_cap, n_actions) < 1:
            raise ValueError("k, posting_cap and n_actions must be positive")
        self.n_actions, self.n_classes, self.k, self.m = int(n_actions), int(n_classes), int(k), int(m)
        self.alpha, self.gamma, self.q_init = float(alpha), float(gamma), float(q_init)
        self.posting_cap, self.n_random_episodes = int(posting_cap), int(n_random_episodes)
        self.seed = int(seed)
        self._rng = streams.generator(seed, "planner")
        self._ties = streams.generator(seed, "planner_ties", 0)
        self.word_weights, lcm = int_weights(self.m)
        self.sim_scale = float(lcm * lcm)
        shape = (self.n_actions, self.n_classes)
        self._index = Index(np.zeros(shape + (self.posting_cap,), np.int32),
                            np.zeros(shape + (self.posting_cap,), np.int8),
                            np.zeros(shape, np.int64))
        table = 1 << (8 * self.m * self.posting_cap - 1).bit_length()
        self._scratch = Scratch(np.full(table, -1, np.int32), np.zeros(table, np.int64),
                                np.zeros(table, np.int32), np.zeros(self.k, np.int64),
                                np.zeros(self.k, np.int64), np.zeros(1, np.int64))
        self._n = 0
        self._words = np.zeros((1024, self.m), np.int32)
        self._action = np.zeros(1024, np.int32)
        self._q = np.zeros(1024, np.float64)

    def get_params(self):
        """Constructor arguments, as a dict."""
        return dict(n_actions=self.n_actions, n_classes=self.n_classes, k=self.k, m=self.m,
                    alpha=self.alpha, gamma=self.gamma, q_init=self.q_init, posting_cap=self.posting_cap,
                    n_random_episodes=self.n_random_episodes, seed=self.seed)

    @property
    def n_items(self):
        """Stored (state, action, q) triplets, all actions together."""
        return self._n

    def _reserve(self, extra):
        need = self._n + extra
        if need > self._q.shape[0]:
            size = 1 << (need - 1).bit_length()
            self._words = np.resize(self._words, (size, self.m))
            self._action = np.resize(self._action, size)
            self._q = np.resize(self._q, size)

    def _scores(self, scores):
        scores = np.asarray(scores, dtype=np.float64)
        if scores.shape != (self.n_classes,):
            raise ValueError(f"scores must have shape ({self.n_classes},), got {scores.shape}")
        return scores

    def item_words(self, ids):
        """(len(ids), m) int32 copy of stored items' words, best rank first, -1 past an
        item's last word."""
        ids = np.asarray(ids, np.int64)
        if ids.size and not (0 <= ids.min() and ids.max() < self._n):
            raise ValueError(f"item ids must be in 0..{self._n - 1}")
        return self._words[ids].copy()

    def add_items(self, words, actions, q):
        """Bulk insert: words (n, m) int32 (word per rank, -1 past an item's last word),
        actions (n,), q (n,)."""
        words = np.ascontiguousarray(words, dtype=np.int32)
        actions = np.ascontiguousarray(actions, dtype=np.int32)
        q = np.ascontiguousarray(q, dtype=np.float64)
        n = words.shape[0]
        if words.shape != (n, self.m) or actions.shape != (n,) or q.shape != (n,):
            raise ValueError("words must be (n, m), actions and q (n,)")
        if n and not (0 <= actions.min() and actions.max() < self.n_actions
                      and -1 <= words.min() and words.max() < self.n_classes):
            raise ValueError("action or word id out of range")
        if n and ((words[:, 1:] >= 0) & (words[:, :-1] < 0)).any():
            raise ValueError("a word follows a -1 (no word) in an item")
        self._reserve(n)
        s = slice(self._n, self._n + n)
        self._words[s], self._action[s], self._q[s] = words, actions, q
        _push_many(words, actions, self._n, self._index)
        self._n += n

    def add_triplets(self, states, actions, q):
        """Store triplets directly: states (n, K) scores, actions (n,) ints, q (n,) values."""
        states = np.ascontiguousarray(states, dtype=np.float64)
        if states.ndim != 2 or states.shape[1] != self.n_classes:
            raise ValueError(f"states must have shape (n, {self.n_classes})")
        self.add_items(_top_words_rows(states, self.m), actions, q)
        return self

    def _action_id(self, action):
        if not 0 <= action < self.n_actions:  # the kernels do not check bounds
            raise ValueError(f"action {action} out of range 0..{self.n_actions - 1}")
        return int(action)

    def neighbours(self, scores, action):
        """Shortlist of action's index for state `scores`: (item ids int64, sims float64), best first."""
        n = _knn(_top_words(self._scores(scores), self.m), self._action_id(action), self.k, self.word_weights,
                 self._index, self._scratch)
        return self._scratch.out_ids[:n].copy(), self._scratch.out_sims[:n] / self.sim_scale

    def q_value(self, scores, action):
        """Q(s, a): mean q of the shortlist, q_init when it is empty."""
        return _q_action(self._scores(scores), self._action_id(action), self.k, self.q_init, self.word_weights,
                         self._index, self._scratch, self._q)

    def q_values(self, scores):
        """Q(s, a) for every action, (n_actions,) float64."""
        return _q_all(self._scores(scores), self.k, self.q_init, self.word_weights, self._index,
                      self._scratch, self._q)

    def act(self, scores, episode, greedy=False):
        """Action for state `scores`: random with probability epsilon(episode), else argmax Q,
        ties drawn uniformly from the planner's stream."""
        if not greedy and self._rng.random() < epsilon(episode, self.n_random_episodes):
            return int(self._rng.integers(self.n_actions))
        return greedy_action(self.q_values(scores), self._ties)

    def begin_episode(self, episode):
        """Restart the tie stream at that of episode ``episode``."""
        self._ties = streams.generator(self.seed, "planner_ties", episode)

    def update(self, s, a, r, s_next, done):
        """One NNQL step for transition (s, a, r, s_next, done); s_next is unused when done.
        Returns the q stored with the new triplet."""
        a = self._action_id(a)
        s = self._scores(s)
        s_next = s if done else self._scores(s_next)
        self._reserve(1)
        q_new = _update(s, a, float(r), s_next, bool(done), self.alpha, self.gamma, self.q_init,
                        self.k, self.word_weights, self._index, self._scratch,
                        self._words, self._action, self._q, self._n)
        self._n += 1
        return q_new

    def learn(self, transitions):
        """Apply `update` to each (s, a, r, s_next, done) in the given order; returns self."""
        for s, a, r, s_next, done in transitions:
            self.update(s, a, r, s_next, done)
        return self

    def first_items(self, n):
        """A new planner (same parameters) holding this one's first n triplets: the index as it
        stood after n updates, rebuilt by re-insertion as `load` does."""
        planner = type(self)(**self.get_params())
        planner.add_items(self._words[:n], self._action[:n], self._q[:n])
        return planner

    @property
    def entries_scanned(self):
        """Posting entries the last Q(s, a) query read (at most m * posting_cap)."""
        return int(self._scratch.scanned[0])

    def posting_lengths(self):
        """(n_actions, K) int64: entries a query scans in each (action, word) posting."""
        return np.minimum(self._index.post_count, self.posting_cap)

    def save(self, path, provenance=None):
        """Write the planner (params, triplets, RNG state) as a checksummed artifact; the
        ``provenance`` dict (e.g. the classifier's checksum) is stored with it and can be
        required at ``load``. Returns the file's checksum."""
        n = self._n
        config = {"params": self.get_params(), "rng_state": self._rng.bit_generator.state,
                  **(provenance or {})}
        return write_npz(path, "planner", FORMAT_VERSION, config,
                         {"words": self._words[:n], "actions": self._action[:n],
                          "q": self._q[:n]})

    @classmethod
    def load(cls, path, expect=None, rebuild="make reproduce"):
        """Planner saved by `save`, verified (``expect``: provenance values it must carry);
        the index is rebuilt by re-inserting items in id order."""
        remedy = f"rebuild it with `{rebuild}`"
        arrays, meta = read_npz(path, "planner", FORMAT_VERSION, remedy, expect)
        config = meta["config"]
        try:
            planner = cls(**config["params"])
            planner.add_items(arrays["words"], arrays["actions"], arrays["q"])
            planner._rng.bit_generator.state = config["rng_state"]
        except (KeyError, TypeError, ValueError) as e:
            raise ArtifactError(f"{path} holds an inconsistent planner ({e}); "
                                f"{remedy}") from None
        planner.checksum_ = meta["checksum"]
        return planner

