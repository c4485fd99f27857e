"""``egoloc fusion WS``: the particle-free fusion of an episode's views, a plain reference
that any filter of the same views should match (validation episodes, never test episodes).

Under a policy that only turns in place the robot's place class moves almost
deterministically: the same cell, the heading bin shifted by the commanded turn (the turn's
actuation noise moves the true bin one further now and then). So the views of an episode can
be fused along the commanded shift without particles: the final class (cell, bin) scores the
sum over viewpoints t of view t's evidence for (cell, bin - shift x (L - 1 - t)). By the
paper's rule the evidence is the view's reciprocal ranks; by Bayes it is the log-softmax of
the classifier's scores at a temperature T, fit by the negative log-likelihood of the true
class on the single views of the other half of the episodes (two folds). The paper's filter
(RRPF) and the Bayesian particle filter (``egoloc.bayes``, each fold at the other fold's T)
run on the very same views, so each episode pairs. Their calibration is measured at every
viewpoint: the Bayesian filter's class posterior, the RRPF's class scores through a softmax at
a temperature fit on the other fold's episodes (its scores are no probabilities), and the
RRPF's particle mass per class. With ``policy="random"`` the episodes take random actions of
Table 1's set instead (passive mode); the particle-free fusion needs a turn in place, so
only the two filters are compared then. Writes runs/fusion/WS[-CLASSIFIER][-random]/
(config.json, fusion.json, fusion.md, reliability.png).
"""
from __future__ import annotations

import os
from dataclasses import asdict, dataclass

import numpy as np

from egoloc.episode import TABLE1_ACTIONS
from egoloc.experiments.common import mcnemar_p, start_poses, stream, wilson
from egoloc.fileio import write_json, write_text


@dataclass(frozen=True)
class FusionConfig:
    """One preset's fusion check: ``action`` (index into Table 1's actions, a turn in place)
    taken at every decision of ``n_episodes`` validation episodes (the trained planner's
    check streams ``check_starts`` / ``check_episode``) with Table 1's robot."""
    workspace: str = "ws806"
    classifier: str = "gcn"
    action: int = 3                    # +90 degrees in place
    n_episodes: int = 1_000
    policy: str = "fixed"              # or "random": random actions (passive mode)
    variants: bool = False             # also the RRPF_VARIANTS on the same views

    def __post_init__(self):
        if self.policy not in POLICIES:
            raise ValueError(f"policy must be one of {', '.join(POLICIES)}, got "
                             f"{self.policy!r}")


POLICIES = ("fixed", "random")
# RRPF options that keep the paper's fusion rule (each particle's score, the sum of its
# views' reciprocal ranks) and change how it resamples: candidates for a remedy, chosen on
# the even episodes and reported on the odd ones (``egoloc fusion --variants``)
RRPF_VARIANTS = {"paper": {}, "score squared": {"weight": "square"},
                 "exp, tau 0.3": {"weight": "exp", "tau": 0.3},
                 "exp, tau 1": {"weight": "exp", "tau": 1.0},
                 "ESS below 0.5": {"min_ess": 0.5},
                 "ESS below 0.5, exp, tau 1": {"min_ess": 0.5, "weight": "exp", "tau": 1.0}}
READINGS = ("RRPF, tempered softmax of its class scores", "RRPF, particle mass",
            "Bayesian particle filter")


# The RRPF's class estimate at the last viewpoint read other ways from its particles (the
# paper's is the highest score of any particle in the class): candidates for a remedy.
POOLINGS = ("particle mass", "score sum")


def pooled_top1(cls, score, n_classes, pooling):
    """The class of most particles ('particle mass') or of the largest summed score ('score
    sum'); ties to the lowest class id; particles outside every class (-1) left out."""
    inside = cls >= 0
    weights = None if pooling == "particle mass" else score[inside]
    return int(np.argmax(np.bincount(cls[inside], weights=weights, minlength=n_classes)))


def fuse(evidence, shift, n_bins):
    """(L, K) per-view evidence fused along a heading-bin shift of ``shift`` bins per step:
    (K,) scores of the final class, class id = cell x n_bins + bin."""
    n_views, k = evidence.shape
    per_cell = evidence.reshape(n_views, k // n_bins, n_bins)
    total = sum(np.roll(per_cell[t], shift * (n_views - 1 - t), axis=1) for t in range(n_views))
    return total.reshape(k)


def log_softmax(scores, temperature):
    """Row-wise log-softmax of ``scores / temperature``."""
    z = scores / temperature
    z = z - z.max(axis=-1, keepdims=True)
    return z - np.log(np.exp(z).sum(axis=-1, keepdims=True))


def fit_temperature(scores, true_class):
    """T minimising the mean negative log-likelihood of ``true_class`` under
    softmax(scores / T), over log T in [-4, 4] (scipy's bounded scalar search)."""
    from scipy.optimize import minimize_scalar
    keep = true_class >= 0
    s, y = scores[keep], true_class[keep]

    def nll(log_t):
        return -float(np.mean(log_softmax(s, np.exp(log_t))[np.arange(len(y)), y]))
    return float(np.exp(minimize_scalar(nll, bounds=(-4.0, 4.0), method="bounded").x))


def fitted_views(scores, truth):
    """(n,) bool: the views a temperature fit uses, those in a place class whose true class
    the classifier scores: a class the histogram saw no training view of scores
    ``histogram.UNSEEN`` (likelihood 0 at every temperature; its NLL would drive T to the
    search's bound), and a view outside every class has no true class."""
    from egoloc.histogram import UNSEEN
    inside = truth >= 0
    true_score = np.where(inside, scores[np.arange(len(truth)), np.maximum(truth, 0)], UNSEEN)
    return inside & (true_score > UNSEEN / 2)


def fold_temperatures(scores, truth):
    """The temperature of each of the two folds (episode index mod 2), fit on the single views
    of the other fold (``fitted_views`` of them): (T of fold 0, T of fold 1)."""
    folds = np.arange(len(scores)) % 2
    temperatures = []
    for f in (0, 1):
        s = scores[folds != f].reshape(-1, scores.shape[-1])
        y = truth[folds != f].reshape(-1)
        keep = fitted_views(s, y)
        temperatures.append(fit_temperature(s[keep], y[keep]))
    return temperatures


def particle_mass(cls, n_classes):
    """(K,) share of the particles in each class (those outside every class, -1, count in
    the total)."""
    return np.bincount(cls[cls >= 0], minlength=n_classes) / len(cls)


def play(robot, cfg, indices):
    """The policy on validation episodes ``indices`` with the robot's filter: per-view scores
    (m, L, K), true classes (m, L), the filter's top-1 (m, L), its class scores (m, L, K) and
    particle mass per class (m, L, K) at every viewpoint, and the particles' (cls, score) at
    the last."""
    from tqdm import tqdm
    from egoloc.experiments.table1_config import Table1Config
    seed = Table1Config().seed
    starts = start_poses(robot.ws, cfg.n_episodes, seed, "check_starts")
    mode = "active" if cfg.policy == "fixed" else "passive"
    n_classes = robot.places.n_classes
    views, states, masses = [], [], []
    robot.trace = lambda scores, state: (views.append(np.array(scores, np.float64)),
                                         states.append(state),
                                         masses.append(particle_mass(robot.pf._cls,
                                                                     n_classes)))
    truth, top1, particles = [], [], []
    try:
        for i in tqdm(indices, desc=f"{cfg.workspace} {type(robot.pf).__name__}",
                      unit="episode"):
            res = robot.episode(starts[i], mode, stream(seed, "check_episode", i),
                                episode_index=int(i))
            truth.append([c.true_class for c in res.cycles])
            top1.append([c.top1 for c in res.cycles])
            state = robot.pf.state()
            particles.append((state["cls"], state.get("score")))   # RRPF only: the score
    finally:
        robot.trace = None
    shape = (len(indices), robot.n_cycles, n_classes)
    return (np.array(views).reshape(shape), np.array(truth), np.array(top1),
            np.array(states).reshape(shape), np.array(masses).reshape(shape), particles)


def record_episodes(cfg, runs_root="runs/train"):
    """The policy on the validation episodes with Table 1's robot, first with the RRPF and
    then, on the very same views, with the Bayesian filter (each fold's episodes at the
    temperature fit on the other fold). Returns {'scores' (n, L, K), 'truth' (n, L),
    'rrpf_top1' (n, L), 'rrpf_states' and 'rrpf_mass' (n, L, K), 'pooled' {name: (n,)},
    'bayes_top1' (n,), 'bayes_states' (n, L, K), 'temperatures', 'n_bins'}."""
    from egoloc.bayes import BayesPF
    from egoloc.experiments.table1_cells import robot_of
    from egoloc.experiments.table1_config import Table1Config
    from egoloc.planners import FixedAction
    table1 = Table1Config()
    robot = robot_of(table1, cfg.workspace, cfg.classifier, runs_root)
    robot.planner = FixedAction(cfg.action)
    everything = np.arange(cfg.n_episodes)
    scores, truth, top1, states, masses, particles = play(robot, cfg, everything)
    n_classes = robot.places.n_classes
    out = {"scores": scores, "truth": truth, "rrpf_top1": top1, "rrpf_states": states,
           "rrpf_mass": masses, "n_bins": robot.places.n_bins,
           "temperatures": fold_temperatures(scores, truth),
           "pooled": {name: np.array([pooled_top1(c, sc, n_classes, name)
                                      for c, sc in particles]) for name in POOLINGS},
           "bayes_top1": np.empty(cfg.n_episodes, np.int64),
           "bayes_states": np.empty_like(states)}
    for f, temperature in enumerate(out["temperatures"]):
        robot.pf = BayesPF(robot.ws, robot.places, table1.n_particles, seed=table1.seed,
                           temperature=temperature)
        mine = everything[everything % 2 == f]
        seen, _, b_top1, b_states, _, _ = play(robot, cfg, mine)
        if not np.array_equal(seen, scores[mine]):
            raise RuntimeError("the Bayesian filter's episodes saw other views than the RRPF's")
        out["bayes_top1"][mine], out["bayes_states"][mine] = b_top1[:, -1], b_states
    if cfg.variants:
        from egoloc.rrpf import RRPF
        out["variants_top1"] = {}
        for name, options in RRPF_VARIANTS.items():
            robot.pf = RRPF(robot.ws, robot.places, table1.n_particles, seed=table1.seed,
                            **options)
            seen, _, v_top1, _, _, _ = play(robot, cfg, everything)
            if not np.array_equal(seen, scores):
                raise RuntimeError(f"the RRPF variant {name!r} saw other views")
            out["variants_top1"][name] = v_top1[:, -1]
    return out


def choose_variant(variants_top1, final, reference):
    """The variant of highest top-1 on the even episodes; each variant's top-1 (%) on the
    even and the odd episodes, and on the odd ones the chosen variant's difference from
    ``reference`` (the paper's rule without particles, (n,) successes) in points with the
    exact McNemar p."""
    even = np.arange(len(final)) % 2 == 0
    right = {name: top == final for name, top in variants_top1.items()}
    table = {name: {"even": 100 * float(r[even].mean()), "odd": 100 * float(r[~even].mean())}
             for name, r in right.items()}
    chosen = max(table, key=lambda name: (table[name]["even"], name == "paper"))
    return {"table": table, "chosen": chosen,
            "odd_minus_reference": 100 * float(right[chosen][~even].mean()
                                               - reference[~even].mean()),
            "odd_p": mcnemar_p(reference[~even], right[chosen][~even]),
            "reference_odd": 100 * float(reference[~even].mean())}


def calibration(probabilities, true_class, floor=1e-6, n_bins=10):
    """Of class distributions (n, K) against the true classes: mean negative log-likelihood of
    the true class (its probability floored at ``floor``), mean mass on it, the top-1
    confidence's expected calibration error (``n_bins`` equal-width bins) and mean entropy
    (nats)."""
    p = np.clip(probabilities, 0.0, None)
    total = p.sum(axis=1, keepdims=True)
    p = np.where(total > 0, p / np.where(total > 0, total, 1.0), 1.0 / p.shape[1])  # none: uniform
    on_true = p[np.arange(len(p)), true_class]
    confidence, right = p.max(axis=1), p.argmax(axis=1) == true_class
    which = np.minimum((confidence * n_bins).astype(int), n_bins - 1)
    bins = [(float(confidence[which == b].mean()), float(right[which == b].mean()),
             int(np.sum(which == b))) for b in range(n_bins) if np.any(which == b)]
    ece = sum(abs(c - a) * k / len(p) for c, a, k in bins)
    with np.errstate(divide="ignore", invalid="ignore"):
        entropy = -np.nansum(np.where(p > 0, p * np.log(p), 0.0), axis=1)
    return {"nll": float(np.mean(-np.log(np.maximum(on_true, floor)))),
            "mass_on_true": float(on_true.mean()), "ece": float(ece),
            "entropy": float(entropy.mean()), "top1": float(right.mean()),
            "reliability": bins}


def calibration_by_viewpoint(r):
    """{reading: [calibration at viewpoint 1, ..., L]} over the episodes whose true pose is
    in a place at that viewpoint, for READINGS (the RRPF's tempered scores with each fold's
    temperature fit on the other fold's episodes at the same viewpoint)."""
    out = {name: [] for name in READINGS}
    for t in range(r["truth"].shape[1]):
        truth = r["truth"][:, t]
        inside = truth >= 0
        y = truth[inside]
        for name, p in zip(READINGS, (rrpf_probabilities(r["rrpf_states"][inside, t], y),
                                      r["rrpf_mass"][inside, t],
                                      r["bayes_states"][inside, t])):
            out[name].append(calibration(p, y))
    return out


def rrpf_probabilities(last, truth_final):
    """The RRPF's last class scores (n, K) as probabilities: each fold's softmax at the
    temperature fit on the other fold's last scores (its scores are no probabilities)."""
    folds = np.arange(len(last)) % 2
    out = np.empty_like(last)
    for f in (0, 1):
        t = fit_temperature(last[folds != f], truth_final[folds != f])
        out[folds == f] = np.exp(log_softmax(last[folds == f], t))
    return out


def analyse(scores, truth, rrpf_top1, shift, n_bins, pooled=None, temperatures=None,
            bayes_filter_top1=None):
    """Each estimator's success at the last viewpoint (the RRPF, its other poolings
    ``pooled`` {name: (n,) top-1}, the Bayesian filter's ``bayes_filter_top1``, the two
    particle-free fusions, Bayes' at each fold's ``temperatures``, by default fit on the other
    fold), the share of the RRPF's
    errors by kind, T of each fold, and the share of steps whose true bin moved other than by
    the commanded shift."""
    from egoloc.rrpf import reciprocal_ranks
    n = len(scores)
    final = truth[:, -1]
    rr = np.array([[reciprocal_ranks(v) for v in ep] for ep in scores])
    rule = np.array([np.argmax(fuse(rr[i], shift, n_bins)) for i in range(n)])
    temperatures = temperatures or fold_temperatures(scores, truth)
    bayes = np.array([np.argmax(fuse(log_softmax(scores[i], temperatures[i % 2]), shift,
                                     n_bins)) for i in range(n)])
    success = {"rrpf": rrpf_top1[:, -1] == final}
    success.update({f"rrpf, {name}": top == final for name, top in (pooled or {}).items()})
    if bayes_filter_top1 is not None:
        success["Bayesian particle filter"] = bayes_filter_top1 == final
    success.update({"paper's rule, no particles": rule == final,
                    "Bayes, no particles": bayes == final})
    wrong = ~success["rrpf"]
    guess, true = rrpf_top1[wrong, -1], final[wrong]
    same_cell = guess // n_bins == true // n_bins
    off = np.abs(((guess % n_bins) - (true % n_bins) + n_bins // 2) % n_bins - n_bins // 2)
    errors = {"right cell, one heading bin off": float(np.mean(same_cell & (off == 1))),
              "right cell, further off": float(np.mean(same_cell & (off > 1))),
              "another cell": float(np.mean(~same_cell))} if wrong.any() else {}
    moved = truth[:, 1:] % n_bins != (truth[:, :-1] + shift) % n_bins
    return success, errors, temperatures, float(np.mean(moved[truth[:, 1:] >= 0]))


def markdown(cfg, success, errors, temperatures, moved, by_view):
    """fusion.md's text (``errors`` and ``moved`` None: no particle-free fusion)."""
    n = len(success["rrpf"])
    policy = (f"Always action {cfg.action} {TABLE1_ACTIONS[cfg.action]}"
              if cfg.policy == "fixed" else "Random actions of Table 1's set")
    lines = [f"# Particle-free fusion against the filter ({cfg.workspace}, {cfg.classifier}, "
             f"{cfg.policy} policy)", "",
             f"{policy} on {n} validation "
             f"episodes (streams check_starts / check_episode), Table 1's robot; top-1 at the "
             f"last viewpoint with 95 % Wilson intervals; p: exact McNemar against the RRPF on "
             f"the same episodes. Bayes' temperature, fit on the other fold's single views: "
             f"{temperatures[0]:.3g} and {temperatures[1]:.3g}.", "",
             "| estimator | top-1 (%) | minus RRPF | p |", "|---|---|---|---|"]
    base = success["rrpf"]
    for name, s in success.items():
        lo, hi = wilson(int(s.sum()), n)
        diff = "" if name == "rrpf" else f"{100 * (s.mean() - base.mean()):+.1f}"
        p = "" if name == "rrpf" else f"{mcnemar_p(base, s):.2g}"
        lines.append(f"| {name} | **{100 * s.mean():.1f}** [{100 * lo:.1f}, {100 * hi:.1f}] | "
                     f"{diff} | {p} |")
    if errors is not None:
        lines += ["", "The RRPF's errors at the last viewpoint, by kind (share of its errors):",
                  "", "| kind | share (%) |", "|---|---|"]
        lines += [f"| {kind} | {100 * share:.1f} |" for kind, share in errors.items()]
        lines += ["", f"The true heading bin moved other than by the commanded shift (the "
                      f"turn's actuation noise) at {100 * moved:.1f} % of the steps."]
    lines += ["", "Calibration at each viewpoint (episodes whose true pose is in a place): "
              "negative log-likelihood of the true class (its probability floored at 1e-6), "
              "mean probability on it, expected calibration error of the top-1 confidence "
              "(10 bins), mean entropy (nats). The RRPF's class scores are made probabilities "
              "by a softmax at a temperature fit on the other fold's episodes at the same "
              "viewpoint; its particle mass is the share of particles per class. Picture: "
              "reliability.png.", "",
              "| reading | viewpoint | NLL | mass on the true class | ECE | entropy |",
              "|---|---|---|---|---|---|"]
    for name, views in by_view.items():
        lines += [f"| {name} | {t + 1} | {c['nll']:.3f} | {c['mass_on_true']:.3f} | "
                  f"{c['ece']:.3f} | {c['entropy']:.3f} |" for t, c in enumerate(views)]
    lines.append("")
    return "\n".join(lines)


def run(cfg, out=None, runs_root="runs/train"):
    """``egoloc fusion``: record, analyse and write; returns fusion.md's text."""
    r_deg, f_m = TABLE1_ACTIONS[cfg.action]
    if f_m != 0 and cfg.policy == "fixed":
        raise ValueError(f"the particle-free fusion needs a turn in place; action {cfg.action} "
                         f"is {TABLE1_ACTIONS[cfg.action]}")
    out = out or default_out(cfg)
    r = record_episodes(cfg, runs_root)
    final = r["truth"][:, -1]
    if cfg.policy == "fixed":
        shift = int(round(r_deg / (360.0 / r["n_bins"])))
        success, errors, temperatures, moved = analyse(
            r["scores"], r["truth"], r["rrpf_top1"], shift, r["n_bins"], r["pooled"],
            r["temperatures"], r["bayes_top1"])
    else:                                  # no particle-free fusion of random drives
        success = {"rrpf": r["rrpf_top1"][:, -1] == final,
                   "Bayesian particle filter": r["bayes_top1"] == final}
        errors, temperatures, moved = None, r["temperatures"], None
    by_view = calibration_by_viewpoint(r)
    text = markdown(cfg, success, errors, temperatures, moved, by_view)
    variants = None
    if cfg.variants and cfg.policy == "fixed":
        variants = choose_variant(r["variants_top1"], final,
                                  success["paper's rule, no particles"])
        text += variants_markdown(variants)
    os.makedirs(out, exist_ok=True)
    write_json(os.path.join(out, "config.json"), asdict(cfg))
    write_json(os.path.join(out, "fusion.json"), {
        "top1": {k: float(v.mean()) for k, v in success.items()},
        "p_vs_rrpf": {k: mcnemar_p(success["rrpf"], v) for k, v in success.items()
                      if k != "rrpf"},
        "rrpf_errors": errors, "temperatures": temperatures, "bin_moved_by_noise": moved,
        "calibration_last_view": {k: v[-1] for k, v in by_view.items()},
        "calibration_by_viewpoint": by_view, "rrpf_variants": variants})
    write_text(os.path.join(out, "fusion.md"), text)
    reliability_figure(by_view, cfg, os.path.join(out, "reliability.png"))
    return text


def variants_markdown(v):
    lines = ["RRPF resampling variants on the same views (the paper's fusion rule kept): "
             "top-1 (%) at the last viewpoint on the even and the odd episodes; the variant "
             "is chosen on the even ones.", "", "| variant | even | odd |", "|---|---|---|"]
    lines += [f"| {name}{' (chosen)' if name == v['chosen'] else ''} | {t['even']:.1f} | "
              f"{t['odd']:.1f} |" for name, t in v["table"].items()]
    lines += ["", f"On the odd episodes the chosen variant is {v['odd_minus_reference']:+.1f} "
              f"points from the paper's rule without particles ({v['reference_odd']:.1f} %; "
              f"exact McNemar p = {v['odd_p']:.2g}).", ""]
    return "\n".join(lines)


def default_out(cfg):
    """runs/fusion/WS[-CLASSIFIER][-random] (the GCN and the fixed turn: no suffix)."""
    from egoloc.workspace.frames import key
    return os.path.join("runs", "fusion", key(cfg.workspace)
                        + ("" if cfg.classifier == "gcn" else f"-{cfg.classifier}")
                        + ("" if cfg.policy == "fixed" else f"-{cfg.policy}"))


def reliability_figure(by_view, cfg, path):
    """Left: the reliability diagram at the last viewpoint (accuracy against top-1
    confidence, one point per confidence bin, its area the bin's episodes); right: NLL of
    the true class by viewpoint."""
    import matplotlib.pyplot as plt
    from egoloc import viz
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4.2))
    ax1.plot([0, 1], [0, 1], color="0.6", lw=1, ls="--", label="calibrated")
    for (name, views), marker in zip(by_view.items(), "o^s"):
        c, a, k = zip(*views[-1]["reliability"])
        total = sum(k)
        ax1.plot(c, a, marker=marker, lw=1, label=f"{name} (ECE {views[-1]['ece']:.3f})")
        ax1.scatter(c, a, s=[600 * n / total for n in k], alpha=0.25)
        ax2.plot(range(1, len(views) + 1), [v["nll"] for v in views], marker=marker,
                 label=name)
    ax1.set(xlim=(0, 1), ylim=(0, 1), xlabel="top-1 confidence", ylabel="top-1 accuracy",
            title=f"{cfg.workspace} {cfg.classifier}, {cfg.policy} policy: last viewpoint")
    ax1.legend(fontsize=7, loc="upper left")
    ax2.set(xlabel="viewpoint", ylabel="NLL of the true class (nats)",
            title="calibration by viewpoint")
    ax2.set_xticks(range(1, len(next(iter(by_view.values()))) + 1))
    ax2.legend(fontsize=7)
    fig.tight_layout()
    viz.save(fig, path, dpi=110)


def summary(folders, out="runs/fusion/summary.md"):
    """``egoloc fusion-summary``: one row per fusion folder (preset, classifier, policy): the
    two filters' top-1 at the last viewpoint with the exact McNemar p, and their NLL of the
    true class there (the RRPF's tempered); written to ``out``; returns the text."""
    import json
    rows = []
    for folder in folders:
        try:
            with open(os.path.join(folder, "fusion.json")) as f:
                r = json.load(f)
            with open(os.path.join(folder, "config.json")) as f:
                c = json.load(f)
        except (OSError, ValueError) as e:
            raise ValueError(f"{folder} holds no finished egoloc fusion run ({e})") from None
        cal, top = r["calibration_last_view"], r["top1"]
        free = [f"{100 * top[k]:.1f}" if k in top else ""
                for k in ("paper's rule, no particles", "Bayes, no particles")]
        rows.append((c["workspace"], c["classifier"], c.get("policy", "fixed"),
                     100 * top["rrpf"], 100 * top["Bayesian particle filter"],
                     r["p_vs_rrpf"]["Bayesian particle filter"], *free,
                     cal["RRPF, tempered softmax of its class scores"]["nll"],
                     cal["Bayesian particle filter"]["nll"]))
    lines = ["# The two filters on the same validation views", "",
             "Top-1 (%) at the last of 4 viewpoints and the exact McNemar p of the Bayesian "
             "particle filter against the RRPF; under the fixed turn also the particle-free "
             "fusions of the same views by the paper's rule and by Bayes; NLL of the true "
             "class there (the RRPF's class scores tempered on the other fold). Fixed: the "
             "classifier's best fixed action of Table 1; random: random actions of Table 1's "
             "set.", "",
             "| preset | classifier | policy | RRPF | Bayesian PF | p | paper's rule, no "
             "particles | Bayes, no particles | NLL, RRPF tempered | NLL, Bayesian PF |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    lines += [f"| {w} | {k} | {p} | {a:.1f} | {b:.1f} | {pv:.2g} | {fr} | {fb} | {na:.3f} | "
              f"{nb:.3f} |" for w, k, p, a, b, pv, fr, fb, na, nb in sorted(rows)]
    below = sum(nb < na for *_, na, nb in rows)
    lines += ["", f"The Bayesian filter's NLL is below the RRPF's in {below} of {len(rows)} "
              f"rows.", ""]
    text = "\n".join(lines)
    write_text(out, text)
    return text
