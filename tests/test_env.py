"""OMRPathFollow-v0: API conformance, determinism, bad inputs, long rollouts."""

import math
import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from numpy.testing import assert_allclose

import omr_gym
from omr_gym import ENV_ID, OMRPathFollowEnv

INFO_KEYS = {
    "s",
    "pose",
    "tracking_errors",
    "max_feasible_speed",
    "wheel_speeds_commanded",
    "wheel_speeds_applied",
    "saturated",
    "speed",
    "virtual_vehicle_speed",
    "body_velocity",
    "cost_tracking",
    "cost_speed",
    "cost_wheel",
    "off_path",
    "path_end",
}
WAYPOINTS = np.array([[0.0, 0.0], [1.0, 0.6], [2.0, 0.0], [3.0, -0.6], [4.0, 0.0], [5.0, 0.5]])
PATHS = ["eight", "circle", "line", "random", WAYPOINTS]
PATH_IDS = ["eight", "circle", "line", "random", "waypoints"]


def test_registered_with_a_60_second_limit():
    spec = gym.spec(ENV_ID)
    assert spec.max_episode_steps == 1200 == omr_gym.EPISODE_STEPS
    env = gym.make(ENV_ID)
    env.reset(seed=0, options={"scenario": "paper"})
    for k in range(1200):
        _, _, terminated, truncated, _ = env.step(np.array([0.2], np.float32))
        assert not terminated
        assert truncated == (k == 1199)


@pytest.mark.parametrize(
    "kwargs",
    [
        {},
        {"observation": "extended"},
        {"path": "random", "saturation": "priority"},
        {"path": "line", "integrator": "exact"},
    ],
)
def test_gymnasium_env_checker(kwargs):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(gym.make(ENV_ID, **kwargs).unwrapped, skip_render_check=True)
    assert [str(w.message) for w in caught] == []


@pytest.mark.filterwarnings("ignore:render_mode='human' without a display")  # headless machine: expected
def test_gymnasium_env_checker_with_rendering():
    check_env(gym.make(ENV_ID, render_mode="rgb_array").unwrapped)


def test_sb3_env_checker():
    """The only warning SB3 gives: the action box [0, u_max] is not the normalised [-1, 1].

    It is kept on purpose: u_R in m/s is the paper's input, and the box's lower bound 0 is
    the law's requirement u_R > 0; agents that want [-1, 1] wrap the env with RescaleAction.
    """
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_check_env(OMRPathFollowEnv())
    messages = [str(w.message) for w in caught]
    assert len(messages) == 1 and "symmetric and normalized Box action space" in messages[0]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_check_env(gym.wrappers.RescaleAction(OMRPathFollowEnv(), np.float32(-1.0), np.float32(1.0)))
    assert [str(w.message) for w in caught] == []


def test_spaces_and_info():
    env = gym.make(ENV_ID)
    obs, info = env.reset(seed=3)
    assert env.observation_space.shape == (3,) and env.observation_space.dtype == np.float32
    assert np.all(np.isfinite(env.observation_space.low)) and np.all(np.isfinite(env.observation_space.high))
    assert env.action_space.low[0] == 0.0 and env.action_space.high[0] == pytest.approx(0.4)
    assert obs in env.observation_space
    assert {"s", "pose", "tracking_errors", "max_feasible_speed", "path"} <= set(info)
    obs, reward, terminated, truncated, info = env.step(np.array([0.25], np.float32))
    assert INFO_KEYS <= set(info)
    assert isinstance(reward, float) and type(terminated) is bool and type(truncated) is bool
    assert reward == pytest.approx(-(info["cost_tracking"] + info["cost_speed"] + info["cost_wheel"]), abs=1e-15)
    assert_allclose(obs, info["tracking_errors"], rtol=1e-6, atol=1e-7)
    assert info["wheel_speeds_commanded"].shape == (3,) == info["wheel_speeds_applied"].shape


def test_reward_is_the_paper_stage_cost():
    env = gym.make(ENV_ID, wheel_penalty=0.0)
    _, info0 = env.reset(options={"scenario": "paper"})
    x_e, y_e, theta_e = info0["tracking_errors"]
    _, reward, _, _, info = env.step(np.array([0.3], np.float32))
    expected = 0.1 * x_e**2 + 1.0 * y_e**2 + 0.1 * theta_e**2 + 0.01 * (float(np.float32(0.3)) - 0.2) ** 2
    assert -reward == pytest.approx(expected, rel=1e-12)


def test_wheel_penalty_counts_the_excess():
    env = gym.make(ENV_ID, wheel_penalty=5.0, saturation="none")
    env.reset(options={"scenario": "paper"})
    _, _, _, _, info = env.step(np.array([0.4], np.float32))
    excess = np.maximum(np.abs(info["wheel_speeds_commanded"]) - 0.3, 0.0)
    assert info["saturated"] and info["cost_wheel"] == pytest.approx(5.0 * excess @ excess) and info["cost_wheel"] > 0


@pytest.mark.parametrize("saturation", ["clip", "scale", "priority"])
def test_applied_wheel_speeds_respect_the_limit(saturation):
    env = gym.make(ENV_ID, saturation=saturation, priority_share=0.25)
    env.reset(options={"scenario": "paper-literal"})
    saturated = 0
    for _ in range(200):
        _, _, _, _, info = env.step(np.array([0.4], np.float32))
        assert np.max(np.abs(info["wheel_speeds_applied"])) <= 0.3 + 1e-12
        saturated += info["saturated"]
    assert saturated > 0


def test_virtual_vehicle_uses_commanded_speed_and_robot_applied_speed():
    env = gym.make(ENV_ID, saturation="clip")
    _, info0 = env.reset(options={"scenario": "paper-literal"})
    _, _, _, _, info = env.step(np.array([0.4], np.float32))
    assert info["saturated"]
    assert info["s"] - info0["s"] == pytest.approx(0.05 * info["virtual_vehicle_speed"], rel=1e-12)
    moved = np.hypot(*(info["pose"][:2] - info0["pose"][:2]))
    assert moved == pytest.approx(0.05 * info["speed"], rel=1e-12)
    assert info["speed"] < 0.4


def test_seeded_determinism():
    def rollout(seed):
        env = gym.make(ENV_ID, path="random")
        obs, info = env.reset(seed=seed)
        out = [obs]
        rng = np.random.default_rng(0)
        for _ in range(300):
            obs, *_ = env.step(rng.uniform(0, 0.4, size=1).astype(np.float32))
            out.append(obs)
        return np.array(out), info["path"].length

    a, la = rollout(7)
    b, lb = rollout(7)
    c, lc = rollout(8)
    assert_allclose(a, b, rtol=0, atol=0)
    assert la == lb
    assert not np.allclose(a, c) and la != lc


def test_pickling_preserves_the_state():
    env = gym.make(ENV_ID, path="random")
    env.reset(seed=1)
    for _ in range(10):
        env.step(np.array([0.2], np.float32))
    clone = pickle.loads(pickle.dumps(env))
    for _ in range(20):
        a = env.step(np.array([0.25], np.float32))
        b = clone.step(np.array([0.25], np.float32))
        assert_allclose(a[0], b[0], rtol=0, atol=0)
        assert a[1] == b[1]


def test_waypoint_env_pickles():
    env = gym.make(ENV_ID, path=WAYPOINTS)
    env.reset(seed=0)
    clone = pickle.loads(pickle.dumps(env))
    assert_allclose(env.step(np.array([0.2], np.float32))[0], clone.step(np.array([0.2], np.float32))[0])


def test_subproc_vec_env():
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import SubprocVecEnv

    # "module:id" makes each worker import omr_gym (and so register the env) itself
    vec = make_vec_env("omr_gym:" + ENV_ID, n_envs=2, seed=0, vec_env_cls=SubprocVecEnv)
    try:
        obs = vec.reset()
        assert obs.shape == (2, 3)
        for _ in range(20):
            obs, rewards, dones, infos = vec.step(np.full((2, 1), 0.2, np.float32))
        assert np.all(np.isfinite(obs)) and rewards.shape == (2,) and "s" in infos[0]
        assert not np.allclose(obs[0], obs[1])  # differently seeded starts
    finally:
        vec.close()


@pytest.mark.parametrize("path", PATHS, ids=PATH_IDS)
@pytest.mark.parametrize("saturation", ["clip", "none", "scale", "priority"])
def test_long_random_rollouts_stay_finite_and_in_the_space(path, saturation):
    env = gym.make(ENV_ID, path=path, saturation=saturation, observation="extended")
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=0)
    episodes = 0
    for _ in range(1500):
        obs, reward, terminated, truncated, info = env.step(rng.uniform(0.0, 0.4, size=1).astype(np.float32))
        assert obs in env.observation_space and math.isfinite(reward)
        assert np.all(np.isfinite(info["pose"]))
        if terminated or truncated:
            episodes += 1
            obs, _ = env.reset()
    assert obs in env.observation_space


def test_open_path_terminates_at_its_end():
    env = gym.make(ENV_ID, path="line")
    env.reset(options={"scenario": "paper"})
    for k in range(1200):
        _, _, terminated, truncated, info = env.step(np.array([0.4], np.float32))
        if terminated:
            break
    assert terminated and info["path_end"] and not info["off_path"]
    assert info["s"] >= env.unwrapped.path.length
    assert k < 1199


def test_straying_terminates():
    env = gym.make(ENV_ID, max_distance=0.5)
    _, info = env.reset(options={"pose": (2.5, 0.0, 0.0), "s": 0.0})
    _, _, terminated, truncated, info = env.step(np.array([0.2], np.float32))
    assert terminated and info["off_path"] and not truncated


def test_out_of_range_actions_are_clipped():
    a, b = gym.make(ENV_ID), gym.make(ENV_ID)
    a.reset(seed=5), b.reset(seed=5)
    oa = a.step(np.array([9.0], np.float32))
    ob = b.step(np.array([0.4], np.float32))
    assert_allclose(oa[0], ob[0], rtol=0, atol=0)
    assert oa[4]["action"] == pytest.approx(0.4)
    assert a.step(np.array([-1.0], np.float32))[4]["action"] == 0.0


@pytest.mark.parametrize(
    "action, match",
    [
        (np.array([np.nan], np.float32), "finite"),
        (np.array([np.inf]), "finite"),
        (np.zeros(2), "shape"),
        (np.zeros((1, 1)), "shape"),
        ("fast", "number"),
    ],
)
def test_bad_actions_raise_and_leave_the_state_unchanged(action, match):
    env = gym.make(ENV_ID)
    env.reset(seed=0)
    before = env.unwrapped.state
    with pytest.raises(ValueError, match=match):
        env.step(action)
    assert env.unwrapped.state == before


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"path": "spiral"}, "valid names: eight, circle, line, random"),
        ({"saturation": "soft"}, "valid choices: 'none', 'clip', 'scale', 'priority'"),
        ({"priority_share": 1.5}, "priority_share"),
        ({"integrator": "rk45"}, "valid choices: 'euler', 'exact'"),
        ({"observation": "pixels"}, "valid choices"),
        ({"render_mode": "ansi"}, "valid choices"),
        ({"u_ref": -0.1}, "u_ref"),
        ({"u_ref": 0.5}, "must not exceed u_max"),
        ({"q_max": 0.0}, "q_max"),
        ({"dt": float("nan")}, "dt"),
        ({"Q": (1.0, 2.0)}, "Q must be three"),
        ({"R": -1.0}, "R must be non-negative"),
        ({"gains": {"k9": 1.0}}, "valid fields"),
        ({"robot": {"wheel_distance": -0.2}}, "wheel_distance"),
        ({"gains": {"k2": 1.2}}, "k2"),
        ({"path": np.zeros((3, 2))}, "at least 4"),
    ],
)
@pytest.mark.filterwarnings("ignore:.*not in the possible render_modes")  # gym.make warns, then we raise
def test_bad_constructor_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make(ENV_ID, **kwargs)


@pytest.mark.parametrize(
    "options, match",
    [
        ({"scenario": "mars"}, "valid choices: \\['paper', 'paper-literal', 'random'\\]"),
        ({"start": 1}, "valid keys"),
        ({"pose": (1.0, 2.0)}, "three finite numbers"),
        ({"s": "x"}, "s must be a number"),
    ],
)
def test_bad_reset_options(options, match):
    env = gym.make(ENV_ID)
    with pytest.raises(ValueError, match=match):
        env.reset(options=options)


def test_step_before_reset_raises():
    with pytest.raises((RuntimeError, gym.error.ResetNeeded)):
        OMRPathFollowEnv().step(np.array([0.2], np.float32))


def test_random_starts_lie_near_the_path():
    env = gym.make(ENV_ID)
    for seed in range(30):
        _, info = env.reset(seed=seed)
        x_e, y_e, theta_e = info["tracking_errors"]
        assert abs(x_e) <= 0.4 + 1e-9 and abs(y_e) <= 0.7 + 1e-9 and abs(theta_e) <= math.pi / 2 + 1e-9


def test_random_path_changes_every_reset():
    env = gym.make(ENV_ID, path="random")
    lengths = {round(env.reset(seed=s)[1]["path"].length, 9) for s in range(5)}
    assert len(lengths) == 5


def test_extended_observation():
    env = gym.make(ENV_ID, observation="extended")
    obs, info = env.reset(options={"scenario": "paper"})
    assert obs.shape == (10,)
    assert obs[9] == pytest.approx(info["max_feasible_speed"] / 0.2, rel=1e-6)
    assert obs[3] ** 2 + obs[4] ** 2 == pytest.approx(1.0, rel=1e-6)


from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_ENVS = {}


@settings(max_examples=60, deadline=None)
@given(
    st.sampled_from(["clip", "scale", "priority"]),
    st.floats(0.0, 12.8),
    st.floats(-1.0, 1.0),
    st.floats(-1.0, 1.0),
    st.floats(-math.pi, math.pi),
    st.lists(st.floats(0.0, 0.4), min_size=1, max_size=8),
)
def test_property_applied_wheels_within_limit_from_any_state(saturation, s, dx, dy, theta, actions):
    env = _ENVS.setdefault(saturation, gym.make(ENV_ID, saturation=saturation, priority_share=0.3))
    env.reset(options={"pose": (dx, dy, theta), "s": s})
    for a in actions:
        _, _, terminated, _, info = env.step(np.array([a], np.float32))
        assert np.max(np.abs(info["wheel_speeds_applied"])) <= 0.3 * (1 + 1e-12)
        if np.max(np.abs(info["wheel_speeds_commanded"])) <= 0.3:
            assert_allclose(info["wheel_speeds_applied"], info["wheel_speeds_commanded"], rtol=0, atol=0)
        if terminated:
            break


@pytest.mark.parametrize("options", [{"pose": (1.0, 2.0)}, {"s": float("nan")}, {"scenario": "mars"}, {"start": 0}])
def test_bad_reset_options_change_nothing(options):
    env = gym.make(ENV_ID, path="random")
    env.reset(seed=3)
    env.step(np.array([0.2], np.float32))
    path, state = env.unwrapped.path, env.unwrapped.state
    draw = env.unwrapped.np_random.bit_generator.state
    with pytest.raises(ValueError):
        env.reset(seed=9, options=options)
    assert env.unwrapped.path is path and env.unwrapped.state == state
    assert env.unwrapped.np_random.bit_generator.state == draw


def test_render_trail_starts_afresh_on_reset():
    """Also when the new episode starts further along the path than the old one ended."""
    start = {"pose": (1.0, 0.5, 0.0), "s": 5.0}
    fresh = gym.make(ENV_ID, render_mode="rgb_array")
    fresh.reset(options=start)
    env = gym.make(ENV_ID, render_mode="rgb_array")
    env.reset(options={"scenario": "paper"})
    for _ in range(40):
        env.step(np.array([0.3], np.float32))
        env.render()
    env.reset(options=start)
    assert_allclose(env.render(), fresh.render())


def test_render_before_reset_says_what_to_do():
    env = OMRPathFollowEnv(render_mode="rgb_array")
    with pytest.raises(RuntimeError, match="call reset\\(\\) before render\\(\\)"):
        env.render()


@pytest.mark.parametrize("dt, fps", [(0.05, 20), (0.1, 10), (0.04, 25), (0.03, 1 / 0.03)])
def test_render_fps_follows_the_sampling_period(dt, fps):
    env = gym.make(ENV_ID, dt=dt, render_mode="rgb_array")
    assert env.metadata["render_fps"] == pytest.approx(fps)
    assert OMRPathFollowEnv.metadata["render_fps"] == 20  # the class default is not changed


@pytest.mark.parametrize("action", [True, np.array([True]), np.array([1 + 1j]), "0.2"])
def test_booleans_and_non_numbers_are_not_actions(action):
    env = gym.make(ENV_ID)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action must be a"):
        env.step(action)


@pytest.mark.parametrize("kwargs", [{"q_max": True}, {"u_max": np.True_}, {"wheel_penalty": False}])
def test_booleans_are_not_settings(kwargs):
    with pytest.raises(ValueError, match="must be a number"):
        gym.make(ENV_ID, **kwargs)


@pytest.mark.parametrize(
    "options", [{"pose": (1e200, 0.0, 0.0)}, {"pose": (0.0, 0.0, -1e7)}, {"s": 1e300}, {"pose": (True, False, True)}]
)
def test_absurd_poses_are_refused_at_reset(options):
    env = gym.make(ENV_ID)
    with pytest.raises(ValueError, match=r"options\['pose'\] must|options\['s'\] must"):
        env.reset(options=options)


@pytest.mark.parametrize("path", ["circle", "circle:0.5", "line:4", WAYPOINTS.tolist()])
def test_the_spec_serialises_for_path_names_and_waypoint_lists(path):
    env = gym.make(ENV_ID, path=path, saturation="scale")
    spec = gym.envs.registration.EnvSpec.from_json(env.spec.to_json())
    remade = gym.make(spec)
    assert remade.unwrapped.path.length == pytest.approx(env.unwrapped.path.length)


def test_named_path_parameters():
    assert gym.make(ENV_ID, path="circle:0.5").unwrapped.path.radius == 0.5
    assert gym.make(ENV_ID, path="line:4").unwrapped.path.length == 4.0
    for bad in ("circle:", "circle:-1", "circle:x", "eight:2", "random:3"):
        with pytest.raises(ValueError, match=r"unknown path|must be"):
            gym.make(ENV_ID, path=bad)


def test_a_path_object_pickles_with_the_spec_but_is_not_json():
    env = gym.make(ENV_ID, path=omr_gym.Circle(0.5))
    with pytest.raises(TypeError, match="not JSON serializable"):
        env.spec.to_json()  # Gymnasium's json.dumps; docs/environment.md says to use "circle:0.5"
    assert pickle.loads(pickle.dumps(env.spec)).kwargs["path"].radius == 0.5


def test_an_arc_length_alone_draws_the_random_error_around_it():
    env = gym.make(ENV_ID)
    for seed in range(20):
        _, info = env.reset(seed=seed, options={"s": 1.0})
        assert info["s"] == 1.0
        x_e, y_e, theta_e = info["tracking_errors"]
        assert abs(x_e) <= 0.4 + 1e-9 and abs(y_e) <= 0.7 + 1e-9 and abs(theta_e) <= math.pi / 2 + 1e-9


@pytest.mark.parametrize("s", [-0.5, 2.5])
def test_an_arc_length_off_an_open_path_is_refused(s):
    env = gym.make(ENV_ID, path="line:2")
    with pytest.raises(ValueError, match=r"must lie on the open path, in \[0, 2\] m"):
        env.reset(seed=0, options={"s": s})


@pytest.mark.parametrize("options", [[1], "paper"])
def test_reset_options_must_be_a_dict(options):
    with pytest.raises(ValueError, match="reset options must be a dict"):
        gym.make(ENV_ID).reset(options=options)
