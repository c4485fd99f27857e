"""``egoloc soak``: one robot for a million actions, checked as it goes and timed against a
fresh process doing the same cycles at the same moments; the Gymnasium env under
stable-baselines3's SubprocVecEnv; egoloc processes sharing the cores.

The robot (part ``robot``): the long-term walk's action set (turns and drives) and dead-end
escape, the planner (the paper's NNQL) learning on ``warmup_episodes`` episodes of L = 4 and
then frozen, so that nothing the robot keeps grows by design. Then ``n_actions`` actions in
segments of ``segment_views`` viewpoints, the filter restarted at each segment's start;
segments alternate random and planned (greedy) actions, and at view ``kidnap_at`` of every
segment the robot is carried to a random free pose without telling the filter. Every
``check_every`` actions: the robot and every live particle on free raster cells, no
particle's last drive through an occupied cell (``CHECK_POINTS`` points along it), every
particle coordinate and class score finite. At ``n_moments`` moments, evenly spaced in
actions: resident memory, and the probe: ``probe_episodes`` episodes (half planned, half
random, each from its own start and stream, a fresh filter of the same seed), timed here,
then in a fresh process (spawned: the same code and planner, warmed up by one probe first),
then here again. The fresh process's probe must give the same outcomes as this one's (the
same cycles); the ratio of the two times separates the long-running process from the
machine, whose speed both share at that moment.

The env (part ``env``): ``env_workers`` SubprocVecEnv workers of Table 1's env for
``env_steps`` steps of random actions: every observation finite and in the observation
space, workers' resident memory and steps per second by tenths of the run, and at the end a
fresh SubprocVecEnv timing as many steps as the last tenth. Throughput of 1 (in-process),
2 and ``env_workers`` workers for ``throughput_steps`` steps each.

Cores (part ``cores``): the probe as its own egoloc command (``egoloc soak --part probe``),
one alone, then ``cores()`` of them started at once; with the entry point's thread limits
(egoloc.jobs.limit_threads) and without them (EGOLOC_THREADS = the core count).

Written to runs/soak/WS/: metrics.json, moments.csv, soak.md, soak.png.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from dataclasses import asdict, dataclass

import numpy as np
from tqdm import tqdm

from egoloc import locks
from egoloc.experiments.common import claim_output, stream
from egoloc.fileio import write_csv, write_json, write_text

CHECK_POINTS = 8          # points along a particle's drive checked for an occupied cell
PARTS = ("robot", "env", "cores")
MEMORY_LIMIT_MB = 50.0    # resident growth allowed after the first moment
TIME_LIMIT = 1.10         # last tenth: long-running probe / fresh probe at most this
CORES_LIMIT = 1.30        # processes at once: each probe within this of one alone
CORES_SECONDS = 8.0       # the cores part: each probe process's timed window (s)
CORES_PROBE_EPISODES = 60 # and the episodes of each of its repetitions


@dataclass(frozen=True)
class SoakConfig:
    workspace: str = "ws806"
    classifier: str = "gcn"
    filter: str = "rrpf"
    n_actions: int = 1_000_000
    n_particles: int = 10_000
    warmup_episodes: int = 2_000
    segment_views: int = 40
    kidnap_at: int = 20           # 0: no kidnappings
    check_every: int = 100
    n_moments: int = 20
    probe_episodes: int = 250
    env_steps: int = 100_000
    env_workers: int = 8
    throughput_steps: int = 4_000
    seed: int = 0

    def __post_init__(self):
        if self.n_actions < self.n_moments or self.n_moments < 2:
            raise ValueError(f"need n_moments >= 2 and n_actions >= n_moments, got "
                             f"{self.n_moments} / {self.n_actions}")
        if not 0 <= self.kidnap_at < self.segment_views:
            raise ValueError(f"kidnap_at must lie in 0..{self.segment_views - 1}, "
                             f"got {self.kidnap_at}")
        if min(self.check_every, self.probe_episodes, self.env_workers, self.env_steps,
               self.throughput_steps, self.segment_views) < 1 or self.warmup_episodes < 0:
            raise ValueError("counts must be >= 1 (warmup_episodes >= 0)")


def resident_mb(pid="self"):
    """Resident memory of a process (MB), from /proc."""
    with open(f"/proc/{pid}/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2 ** 20


def robot_of(cfg, runs_root, planner=None):
    """The soak's robot: the long-term walk's actions and escape, L = 4 episodes."""
    from egoloc.episode import LONGTERM_ACTIONS
    from egoloc.experiments.common import make_robot
    return make_robot(cfg.workspace, cfg.classifier, LONGTERM_ACTIONS, cfg.n_particles, 4,
                      cfg.seed, runs_root, planner=planner, unstick=True, filter=cfg.filter)


def _fresh_filter(robot, cfg):
    """A new filter of the robot's kind and seed (the probe's, the same in every process)."""
    pf = robot.pf
    return type(pf)(robot.ws, robot.places, cfg.n_particles, seed=cfg.seed,
                    **({"temperature": pf.temperature} if hasattr(pf, "temperature") else {}))


def probe(robot, cfg):
    """The timed cycles: ``probe_episodes`` episodes, even ones planned (greedy), odd ones
    random, episode i from start pose i and stream ("soak_probe", i), with a fresh filter.
    Returns (seconds per viewpoint, the outcomes as a string of 0/1). The robot's filter and
    dead-end state are put back."""
    from egoloc.episode import Robot
    starts = robot.ws.sample_free_poses(cfg.probe_episodes, stream(cfg.seed, "soak_probe"))
    timed = Robot(robot.ws, robot.places, robot.classifier, _fresh_filter(robot, cfg),
                  robot.planner, robot.noise, robot.actions, robot.n_cycles, unstick=True)
    views, outcomes = 0, []
    t0 = time.perf_counter()
    for i, pose in enumerate(starts):
        res = timed.episode(pose, "passive" if i % 2 else "active",
                            stream(cfg.seed, "soak_probe", i), episode_index=i, greedy=True)
        views += len(res.cycles)
        outcomes.append("1" if res.success else "0")
    return (time.perf_counter() - t0) / views, "".join(outcomes)


def _control(cfg, runs_root, planner_file, conn):
    """A fresh process's probe (the target of a spawned process): the same robot and frozen
    planner, warmed up by one probe; sends what ``probe`` returns through ``conn``."""
    from egoloc.jobs import limit_threads
    from egoloc.planners import NNQPlanner
    limit_threads()
    robot = robot_of(cfg, runs_root, NNQPlanner.load(planner_file))
    probe(robot, cfg)
    conn.send(probe(robot, cfg))
    conn.close()


def fresh_probe(cfg, runs_root, planner_file):
    """``probe`` in a new spawned process, which ends before this returns (nothing of it runs
    beside this process's own probes)."""
    import multiprocessing
    ctx = multiprocessing.get_context("spawn")
    receive, send = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_control, args=(cfg, runs_root, planner_file, send))
    proc.start()
    send.close()
    try:
        result = receive.recv()
    except EOFError:
        raise RuntimeError(f"the soak's fresh probe process died (exit {proc.exitcode})") \
            from None
    finally:
        proc.join()
    return result


def _check(robot, before):
    """Counts of what must never happen, after a move from particle state ``before``."""
    ws, pf = robot.ws, robot.pf
    x, y, c, s = pf._particles[:4]
    alive = pf._cls >= 0
    off_free = int((~ws.is_free(x[alive], y[alive])).sum())
    t = np.linspace(0.0, 1.0, CHECK_POINTS)[:, None]
    bx, by = before[0][alive], before[1][alive]
    through = ~ws.is_free(bx + t * (x[alive] - bx), by + t * (y[alive] - by))
    scores = pf.class_scores()
    return {"particles_off_free": off_free,
            "drives_through_walls": int(through.any(axis=0).sum()),
            "not_finite": int((~np.isfinite(pf._particles[:4])).sum()
                              + (~np.isfinite(scores)).sum()),
            "dead_filters": int(not alive.any())}


def warm_up(robot, cfg, rng):
    """The planner learns on ``warmup_episodes`` episodes of one walk, then acts greedily."""
    pose = robot.ws.sample_free_poses(1, rng)[0]
    for i in tqdm(range(cfg.warmup_episodes), desc="soak warm-up", leave=False):
        res = robot.episode(pose, "active", rng, episode_index=i, learn=True,
                            continue_walk=True)
        pose = res.cycles[-1].pose
    return pose


def soak_robot(cfg, runs_root, out, progress=True):
    """Part ``robot``: returns (metrics, moments rows)."""
    robot = robot_of(cfg, runs_root)
    ws = robot.ws
    pose = warm_up(robot, cfg, stream(cfg.seed, "soak", 0))
    planner_file = os.path.join(out, "planner.npz")
    robot.planner.save(planner_file)
    probe(robot, cfg)                          # warmed up as the fresh process's is
    rng = stream(cfg.seed, "soak", 1)
    marks = np.linspace(0, cfg.n_actions, cfg.n_moments).astype(int)
    counts = dict.fromkeys(("particles_off_free", "drives_through_walls", "not_finite",
                            "dead_filters", "robot_off_free"), 0)
    moments, n_checks, kidnaps, segment = [], 0, 0, 0
    actions, right, views = 0, 0, 0
    bar = tqdm(total=cfg.n_actions, desc=f"soak {cfg.workspace}", disable=not progress)
    t_window, actions_window = time.perf_counter(), 0
    while True:
        if len(moments) < len(marks) and actions >= marks[len(moments)]:
            t_probe = time.perf_counter()
            first = probe(robot, cfg)
            fresh = fresh_probe(cfg, runs_root, planner_file)
            second = probe(robot, cfg)
            moments.append({
                "moment": len(moments), "actions": actions,
                "resident_mb": round(resident_mb(), 2),
                "probe_ms": round(500.0 * (first[0] + second[0]), 4),
                "fresh_probe_ms": round(1000.0 * fresh[0], 4),
                "same_outcomes": int(first[1] == second[1] == fresh[1]),
                "soak_ms_per_action": round(1000.0 * (t_probe - t_window)
                                            / actions_window, 4) if actions_window else "",
                "top1_since_last": round(100.0 * right / views, 2) if views else ""})
            right = views = actions_window = 0
            t_window = time.perf_counter()
            if len(moments) == len(marks):
                break
        robot.pf.reset(rng)
        robot.planner.begin_episode(segment)
        planned = segment % 2 == 1
        for v in range(cfg.segment_views):
            if cfg.kidnap_at and v == cfg.kidnap_at:
                pose = ws.sample_free_poses(1, rng)[0]
                kidnaps += 1
            _, _, state, top1 = robot.sense(pose, rng)
            right += top1 == int(robot.places.classify(pose)[0])
            views += 1
            if planned:
                action = robot.planner.act(state, segment, greedy=True)
            else:
                action = int(rng.integers(len(robot.actions)))
            if robot.blocked and robot.turns:
                action = robot.turns[int(rng.integers(len(robot.turns)))]
            check = (actions + 1) % cfg.check_every == 0
            before = robot.pf._particles[:2].copy() if check else None
            pose, _ = robot.move(pose, action, rng)
            actions += 1
            actions_window += 1
            if check:
                n_checks += 1
                for k, n in _check(robot, before).items():
                    counts[k] += n
                counts["robot_off_free"] += int(not ws.is_free(pose[0], pose[1]))
                counts["not_finite"] += int(not np.isfinite(pose).all())
            if actions >= cfg.n_actions or (len(moments) < len(marks)
                                           and actions >= marks[len(moments)]):
                break
        bar.update(actions - bar.n)
        segment += 1
    bar.close()
    os.remove(planner_file)
    mem = [m["resident_mb"] for m in moments]
    ratios = [m["probe_ms"] / m["fresh_probe_ms"] for m in moments]
    metrics = {"n_actions": actions, "n_checks": n_checks, "kidnappings": kidnaps,
               "segments": segment, **counts,
               "resident_first_mb": mem[0], "resident_growth_mb": round(max(mem) - mem[0], 2),
               "probe_over_fresh": [round(r, 4) for r in ratios],
               "probe_over_fresh_last_tenth": round(float(np.mean(
                   ratios[-max(1, len(ratios) // 10):])), 4),
               "same_outcomes_every_moment": all(m["same_outcomes"] for m in moments)}
    return metrics, moments


def _env_factory(cfg, runs_root, rank):
    """A picklable maker of worker ``rank``'s env (SubprocVecEnv spawns its workers)."""
    from functools import partial
    from egoloc.env import ActiveLocalizationEnv
    return partial(ActiveLocalizationEnv, workspace=cfg.workspace, classifier=cfg.classifier,
                   runs_root=runs_root, n_particles=cfg.n_particles, seed=cfg.seed + rank,
                   obs_dtype=np.float32)


def _vec_env(cfg, runs_root, workers):
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv
    makers = [_env_factory(cfg, runs_root, r) for r in range(workers)]
    venv = (SubprocVecEnv(makers, start_method="spawn") if workers > 1
            else DummyVecEnv(makers))
    venv.seed(cfg.seed)
    return venv


def _run_env(venv, steps, rng, tenths=None, progress=False, desc=""):
    """``steps`` env steps (all workers together) of random actions; returns (seconds,
    observations not finite or outside the space, per-tenth rows when ``tenths``)."""
    n = venv.num_envs
    space = venv.observation_space
    bad, rows = 0, []
    obs = venv.reset()
    per_tenth = max(1, steps // n // 10)
    t0 = t_tenth = time.perf_counter()
    bar = tqdm(total=steps, desc=desc, disable=not progress, leave=False)
    for i in range(max(1, steps // n)):
        obs, _, _, _ = venv.step(rng.integers(venv.action_space.n, size=n))
        bad += int((~np.isfinite(obs)).any(axis=1).sum()
                   + sum(not space.contains(o) for o in obs))
        bar.update(n)
        if tenths is not None and (i + 1) % per_tenth == 0:
            now = time.perf_counter()
            pids = [p.pid for p in getattr(venv, "processes", [])]
            rows.append({"tenth": len(rows), "steps": (i + 1) * n,
                         "steps_per_s": round(per_tenth * n / (now - t_tenth), 2),
                         "workers_resident_mb": round(sum(resident_mb(p) for p in pids), 1)})
            t_tenth = now
    bar.close()
    return time.perf_counter() - t0, bad, rows


def soak_env(cfg, runs_root, progress=True):
    """Part ``env``: returns metrics."""
    venv = _vec_env(cfg, runs_root, cfg.env_workers)
    try:
        wall, bad, tenths = _run_env(venv, cfg.env_steps, stream(cfg.seed, "soak_env", 0),
                                     tenths=True, progress=progress,
                                     desc=f"env x{cfg.env_workers}")
    finally:
        venv.close()
    last = tenths[-1]
    fresh = _vec_env(cfg, runs_root, cfg.env_workers)
    try:
        _run_env(fresh, cfg.env_workers * 20, stream(cfg.seed, "soak_env", 1))   # warm up
        s, _, _ = _run_env(fresh, last["steps"] - tenths[-2]["steps"],
                           stream(cfg.seed, "soak_env", 2))
    finally:
        fresh.close()
    fresh_rate = (last["steps"] - tenths[-2]["steps"]) / s
    throughput = {}
    for w in sorted({1, 2, cfg.env_workers}):
        venv = _vec_env(cfg, runs_root, w)
        try:
            _run_env(venv, w * 20, stream(cfg.seed, "soak_env", 3))                 # warm up
            s, _, _ = _run_env(venv, cfg.throughput_steps, stream(cfg.seed, "soak_env", 4))
        finally:
            venv.close()
        throughput[str(w)] = round(cfg.throughput_steps / s, 2)
    mem = [t["workers_resident_mb"] for t in tenths]
    return {"steps": cfg.env_steps, "workers": cfg.env_workers, "wall_s": round(wall, 1),
            "observations_bad": bad, "tenths": tenths,
            "workers_resident_growth_mb": round(max(mem) - mem[0], 1),
            "last_tenth_steps_per_s": last["steps_per_s"],
            "fresh_steps_per_s": round(fresh_rate, 2),
            "fresh_over_last_tenth": round(fresh_rate / last["steps_per_s"], 4),
            "throughput_steps_per_s": throughput}


def _probe_command(cfg, runs_root, threads):
    return ([sys.executable, "-m", "egoloc", "soak", cfg.workspace, "--part", "probe",
             "--runs", runs_root, "--classifier", cfg.classifier,
             "--probe-episodes", str(CORES_PROBE_EPISODES), "--seed", str(cfg.seed)],
            {**os.environ, "EGOLOC_THREADS": str(threads)})


def probe_command(cfg, runs_root, seconds=CORES_SECONDS):
    """``egoloc soak --part probe``: the robot (a fresh NNQL planner) warmed up by one probe
    says "ready" and waits for a line on stdin, then repeats the probe for ``seconds``;
    returns one JSON line, each repetition's wall-clock start and end (``time.time``) and ms
    per viewpoint."""
    robot = robot_of(cfg, runs_root)
    probe(robot, cfg)
    print("ready", flush=True)
    sys.stdin.readline()
    reps, until = [], time.time() + seconds
    while time.time() < until:
        t0 = time.time()
        ms, _ = probe(robot, cfg)
        reps.append((t0, time.time(), 1000.0 * ms))
    return json.dumps({"reps": reps, "pid": os.getpid()})


def _probe_round(cmd, env, n):
    """``n`` probe commands started together, told to go once all are ready: each one's mean
    ms per viewpoint over its repetitions that lie wholly inside the window where all ran."""
    procs = [subprocess.Popen(cmd, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                              stderr=subprocess.DEVNULL, text=True) for _ in range(n)]
    try:
        for p in procs:
            if p.stdout.readline().strip() != "ready":
                raise RuntimeError(f"a probe process failed before its probe: {cmd}")
        for p in procs:
            p.stdin.write("go\n")
            p.stdin.flush()
        reps = [json.loads(p.communicate()[0].strip().splitlines()[-1])["reps"] for p in procs]
    finally:
        for p in procs:
            p.kill() if p.poll() is None else None
    if any(p.returncode for p in procs):
        raise RuntimeError(f"a probe process failed: {cmd}")
    lo, hi = max(r[0][0] for r in reps), min(r[-1][1] for r in reps)
    inside = [[ms for a, b, ms in r if a >= lo and b <= hi] or [r[0][2]] for r in reps]
    return [float(np.mean(x)) for x in inside]


def soak_cores(cfg, runs_root):
    """Part ``cores``: the probe command's ms per viewpoint with ``cores()`` of them at once,
    against one alone just before and just after (their mean), with the thread limits (1)
    and without them (one per core)."""
    from egoloc.jobs import cores
    n = cores()
    result = {"cores": n, "seconds": CORES_SECONDS, "probe_episodes": CORES_PROBE_EPISODES}
    for label, threads in (("limited", 1), ("unlimited", n)):
        cmd, env = _probe_command(cfg, runs_root, threads)
        before = _probe_round(cmd, env, 1)[0]
        together = _probe_round(cmd, env, n)
        after = _probe_round(cmd, env, 1)[0]
        alone = (before + after) / 2
        result[label] = {"threads": threads, "alone_ms": round(alone, 4),
                         "alone_before_after_ms": [round(before, 4), round(after, 4)],
                         "together_ms": [round(t, 4) for t in together],
                         "worst_ratio": round(max(together) / alone, 4)}
    return result


def default_out(cfg):
    from egoloc.workspace.frames import key
    return os.path.join("runs", "soak", key(cfg.workspace))


@locks.scope()
def run(cfg=SoakConfig(), parts=PARTS, out=None, runs_root="runs/train", progress=True,
        force=False):
    """The parts asked for; each part's metrics are kept in metrics.json as it finishes (a
    rerun of the same settings skips the parts done). Returns the metrics."""
    from egoloc import workspace
    from egoloc.experiments import train
    out = out or default_out(cfg)
    workspace.load(cfg.workspace)
    claim_output(out, cfg, force)
    train.ensure(cfg.workspace, cfg.classifier, cfg.seed, runs_root)
    path = os.path.join(out, "metrics.json")
    metrics = {}
    if os.path.exists(path) and not force:
        with open(path) as f:
            metrics = json.load(f)
    write_json(os.path.join(out, "config.json"), asdict(cfg))
    for part in parts:
        if part in metrics:
            continue
        if part == "robot":
            metrics["robot"], moments = soak_robot(cfg, runs_root, out, progress)
            write_csv(os.path.join(out, "moments.csv"), moments)
        elif part == "env":
            metrics["env"] = soak_env(cfg, runs_root, progress)
        else:
            metrics["cores"] = soak_cores(cfg, runs_root)
        write_json(path, metrics)
    write_text(os.path.join(out, "soak.md"), markdown(metrics, cfg))
    if "robot" in metrics:
        _plot(os.path.join(out, "moments.csv"), os.path.join(out, "soak.png"))
    return metrics


def verdicts(metrics):
    """{limit: held?} for the parts measured."""
    v = {}
    r = metrics.get("robot")
    if r:
        v["nothing through walls, no NaN"] = not any(r[k] for k in (
            "particles_off_free", "drives_through_walls", "not_finite", "robot_off_free"))
        v[f"resident growth < {MEMORY_LIMIT_MB:g} MB"] = r["resident_growth_mb"] < MEMORY_LIMIT_MB
        v[f"last tenth within {TIME_LIMIT:g}x of a fresh process"] = \
            r["probe_over_fresh_last_tenth"] <= TIME_LIMIT
        v["the same cycles in both processes"] = r["same_outcomes_every_moment"]
    e = metrics.get("env")
    if e:
        v["env: observations finite and in the space"] = e["observations_bad"] == 0
        v[f"env: worker memory growth < {MEMORY_LIMIT_MB:g} MB"] = \
            e["workers_resident_growth_mb"] < MEMORY_LIMIT_MB
        v[f"env: last tenth within {TIME_LIMIT:g}x of fresh workers"] = \
            e["fresh_over_last_tenth"] <= TIME_LIMIT
    c = metrics.get("cores")
    if c:
        v[f"processes at once within {CORES_LIMIT:g}x of one alone (limited threads)"] = \
            c["limited"]["worst_ratio"] <= CORES_LIMIT
    return v


def markdown(metrics, cfg):
    lines = [f"# Soak on {cfg.workspace} ({cfg.classifier}, {cfg.filter})", ""]
    lines += ["| limit | held |", "|---|---|"]
    lines += [f"| {k} | {'yes' if ok else '**no**'} |" for k, ok in verdicts(metrics).items()]
    r = metrics.get("robot")
    if r:
        ratios = r["probe_over_fresh"]
        lines += ["", f"Robot: {r['n_actions']} actions in {r['segments']} segments, "
                  f"{r['kidnappings']} kidnappings, {r['n_checks']} checks.", "",
                  "| count | value |", "|---|---|"]
        lines += [f"| {k} | {r[k]} |" for k in ("particles_off_free", "drives_through_walls",
                                                "not_finite", "robot_off_free", "dead_filters")]
        lines += [f"| resident memory at the first moment (MB) | {r['resident_first_mb']} |",
                  f"| resident growth after it (MB) | {r['resident_growth_mb']} |",
                  f"| probe / fresh process, last tenth | {r['probe_over_fresh_last_tenth']} |",
                  f"| probe / fresh process, every moment: median (least, greatest) | "
                  f"{np.median(ratios):.3f} ({min(ratios):.3f}, {max(ratios):.3f}) |",
                  "", "Every moment: [moments.csv](moments.csv); picture: soak.png."]
    e = metrics.get("env")
    if e:
        lines += ["", f"Env: SubprocVecEnv, {e['workers']} workers, {e['steps']} steps in "
                  f"{e['wall_s']} s; observations bad: {e['observations_bad']}; workers' "
                  f"resident growth {e['workers_resident_growth_mb']} MB; last tenth "
                  f"{e['last_tenth_steps_per_s']} steps/s, fresh workers "
                  f"{e['fresh_steps_per_s']} steps/s.", "",
                  "| workers | steps/s |", "|---|---|"]
        lines += [f"| {w} | {s} |" for w, s in e["throughput_steps_per_s"].items()]
    c = metrics.get("cores")
    if c:
        lines += ["", f"Cores: {c['cores']}; probe ms per viewpoint.", "",
                  "| threads per pool | alone | at once | worst ratio |", "|---|---|---|---|"]
        for label in ("limited", "unlimited"):
            x = c[label]
            lines.append(f"| {x['threads']} ({label}) | {x['alone_ms']} | "
                         f"{', '.join(map(str, x['together_ms']))} | {x['worst_ratio']} |")
    return "\n".join(lines) + "\n"


def _plot(moments_csv, png):
    import csv
    import matplotlib.pyplot as plt
    from egoloc import viz
    with open(moments_csv) as f:
        rows = list(csv.DictReader(f))
    a = np.array([float(r["actions"]) for r in rows]) / 1e3
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.6))
    ax1.plot(a, [float(r["probe_ms"]) for r in rows], "o-", label="this process")
    ax1.plot(a, [float(r["fresh_probe_ms"]) for r in rows], "s--", label="a fresh process")
    ax1.set(xlabel="actions (thousands)", ylabel="probe ms per viewpoint")
    ax1.legend()
    ax2.plot(a, [float(r["resident_mb"]) for r in rows], "o-")
    ax2.set(xlabel="actions (thousands)", ylabel="resident memory (MB)")
    fig.tight_layout()
    viz.save(fig, png, dpi=110)


def main(cfg, parts=PARTS, runs_root="runs/train", out=None, force=False):
    """``egoloc soak``: ``run``, then the limits held, one a line."""
    if parts == ("probe",):
        return probe_command(cfg, runs_root)
    out = out or default_out(cfg)
    m = run(cfg, parts, out, runs_root, force=force)
    return "\n".join(f"{'ok ' if ok else 'NO '} {k}" for k, ok in verdicts(m).items()) \
        + f"\n-> {out}/soak.md"
