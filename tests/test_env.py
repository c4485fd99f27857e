"""The Gymnasium environment: API conformance, seeding, and planners through it replaying the
direct episode loop exactly."""
import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from egoloc import env as egoloc_env
from egoloc.episode import TABLE1_ACTIONS, Robot
from egoloc.planners import FixedAction
from egoloc.planners import NNQPlanner
from egoloc.rrpf import RRPF
from egoloc.workspace import SegmentationNoise


@pytest.fixture(scope="module")
def robot(presets, perceived_histogram):
    """ws806 with a histogram classifier fit on 400 perceived views, 1,000 particles."""
    ws = presets["ws806"]
    places, clf = perceived_histogram(ws, 400)
    return Robot(ws, places, clf, RRPF(ws, places, 1000, seed=0), None, SegmentationNoise(),
                 TABLE1_ACTIONS, 4)


def test_passes_the_gymnasium_checker(robot):
    env = egoloc_env.ActiveLocalizationEnv(robot=robot)
    check_env(env, skip_render_check=True)
    assert env.observation_space.shape == (robot.places.n_classes,)
    assert np.isfinite(env.observation_space.high).all() and env.action_space.n == 9


def test_passes_stable_baselines3s_checker_in_float32_and_renders(robot):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env
    env = egoloc_env.ActiveLocalizationEnv(robot=robot, obs_dtype=np.float32,
                                           render_mode="rgb_array")
    sb3_check_env(env, warn=True)
    obs, _ = env.reset(seed=3)
    assert obs.dtype == np.float32 and env.observation_space.contains(obs)
    image = env.render()
    assert image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3
    assert image.std() > 10                    # a picture, not a blank canvas
    with pytest.raises(ValueError, match="render_mode"):
        egoloc_env.ActiveLocalizationEnv(robot=robot, render_mode="human")


def test_import_egoloc_registers_the_env():
    import subprocess
    import sys
    code = "import gymnasium, egoloc; print(egoloc.ENV_ID in gymnasium.registry)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "True"


def test_registered_and_seeded(robot):
    assert egoloc_env.ENV_ID in gymnasium.registry
    env = egoloc_env.ActiveLocalizationEnv(robot=robot)
    runs = []
    for _ in range(2):
        obs, info = env.reset(seed=11)
        rewards = []
        for a in (3, 0, 6):
            obs, r, terminated, truncated, info = env.step(a)
            rewards.append(r)
        runs.append((obs.copy(), rewards, terminated, truncated, info["top1"]))
    assert np.array_equal(runs[0][0], runs[1][0]) and runs[0][1:] == runs[1][1:]
    assert runs[0][2] and not runs[0][3] and runs[0][1][:2] == [0.0, 0.0]
    assert runs[0][1][2] in (1.0, -1.0)
    assert env.observation_space.contains(runs[0][0])


@pytest.mark.parametrize("policy", ["nnql", "fixed"])
def test_planner_through_the_env_replays_the_direct_path(robot, policy):
    """Same start poses and random streams: the env gives the same actions, top-1 and
    rewards as Robot.episode, for an NNQL planner (briefly trained) and a fixed policy."""
    ws = robot.ws
    if policy == "nnql":
        planner = NNQPlanner(len(TABLE1_ACTIONS), robot.places.n_classes, seed=0)
        robot.planner = planner
        train = np.random.default_rng(5)
        for i, p in enumerate(ws.sample_free_poses(60, train)):
            robot.episode(p, "active", train, episode_index=i, learn=True)
    else:
        planner = robot.planner = FixedAction(4)
    env = egoloc_env.ActiveLocalizationEnv(robot=robot)
    for i, start in enumerate(ws.sample_free_poses(8, np.random.default_rng(6))):
        direct = robot.episode(start, "active", np.random.default_rng([7, i]))
        obs, info = env.reset(options={"pose": start, "rng": np.random.default_rng([7, i])})
        actions, reward, done = [], 0.0, False
        planner.begin_episode(0)
        while not done:
            a = planner.act(obs, 0, greedy=True)
            actions.append(a)
            obs, reward, done, _, info = env.step(a)
        assert actions == [c.action for c in direct.cycles[:-1]]
        assert info["top1"] == direct.cycles[-1].top1 and reward == direct.reward
        assert info["position_error_m"] >= 0 and 0 <= info["heading_error_deg"] <= 180
    robot.planner = None


def test_a_vectorised_env_trains_stable_baselines3s_ppo_a_few_steps(robot):
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    def one_env():                       # each copy its own filter: robots hold state
        own = Robot(robot.ws, robot.places, robot.classifier,
                    RRPF(robot.ws, robot.places, 1000, seed=0), None, SegmentationNoise(),
                    TABLE1_ACTIONS, 4)
        return egoloc_env.ActiveLocalizationEnv(robot=own, obs_dtype=np.float32)
    venv = make_vec_env(one_env, n_envs=2, seed=0)
    obs = venv.reset()
    assert obs.shape == (2, robot.places.n_classes) and obs.dtype == np.float32
    from egoloc.experiments.sb3_peer import silent
    model = silent(PPO("MlpPolicy", venv, n_steps=12, batch_size=12, n_epochs=1, seed=0))
    model.learn(24)
    actions, _ = model.predict(obs, deterministic=True)
    assert actions.shape == (2,) and all(0 <= a < 9 for a in actions)


def test_the_peer_adapter_acts_as_its_policy_does_in_the_env(robot):
    """SB3Planner (egoloc peer) in Robot.episode takes the actions that the PPO policy takes
    on the env's float32 observations, so the peer's Table 1 episodes are the env's."""
    from stable_baselines3 import PPO
    from egoloc.experiments.sb3_peer import SB3Planner, silent
    env = egoloc_env.ActiveLocalizationEnv(robot=robot, obs_dtype=np.float32, seed=0)
    model = silent(PPO("MlpPolicy", env, n_steps=30, batch_size=30, n_epochs=2, seed=0))
    model.learn(60)
    robot.planner = SB3Planner(model)
    for i, start in enumerate(robot.ws.sample_free_poses(6, np.random.default_rng(8))):
        direct = robot.episode(start, "active", np.random.default_rng([9, i]))
        obs, _ = env.reset(options={"pose": start, "rng": np.random.default_rng([9, i])})
        actions, done = [], False
        while not done:
            actions.append(int(model.predict(obs, deterministic=True)[0]))
            obs, _, done, _, _ = env.step(actions[-1])
        assert actions == [c.action for c in direct.cycles[:-1]]
    robot.planner = None
