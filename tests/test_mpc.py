"""The MPC expert (agents/mpc.py and its modules): model = simulator, wheel limit kept, Table 1 ordering, failures."""

from __future__ import annotations

import math

import casadi as ca
import gymnasium as gym
import numpy as np
import pytest
from conftest import drive

import omr_gym  # noqa: F401  (registers the env)
from agents.constant import ConstantSpeedAgent
from agents.mpc import MPC_PRESETS, MPCAgent, MPCSettings, reference_nlp
from omr_gym.guard import guard_speed
from omr_gym.metrics import EpisodeRecorder
from omr_gym.paths import FunctionOrientation

WAYPOINTS = np.array([[0.0, 0.0], [1.0, 0.4], [2.0, -0.2], [3.0, 0.5], [4.0, 0.0], [5.0, 0.6], [6.0, 0.1]])
# FunctionOrientation is documented with NumPy ufuncs (np.sin) that CasADi maps onto its own;
# CasADi 3.8 announces a future change of that mapping.
FUNCTION_ORIENTATION_WARNING = "ignore:.*numpy function was called on a casadi value:FutureWarning"
STAT_KEYS = ("solve_ms_median", "solve_ms_p99", "solve_ms_max", "iterations_mean", "failures", "steps")


def run(env, agent, steps: int, reset_options=None, seed=None):
    """Roll out ``steps`` steps; returns the recorder, the actions and the reset infos."""
    obs, info = env.reset(seed=seed, options=reset_options)
    cfg = env.unwrapped.config
    rec = EpisodeRecorder(cfg.u_ref)
    rec.reset(info)
    agent.reset()
    actions = []
    for _ in range(steps):
        u = agent.act(obs, info)
        actions.append((u, info["max_feasible_speed"]))
        obs, reward, terminated, truncated, info = env.step(u)
        rec.step(info["action"], reward, info, cfg.dt)
        if terminated or truncated:
            break
    return rec, np.array(actions)


def assert_within_wheel_limit(rec, env):
    q_max = env.unwrapped.config.robot.q_max
    assert not any(rec.saturated)
    assert np.max(np.abs(np.array(rec.wheels_commanded))) <= q_max * (1.0 + 1e-9)


# ------------------------------------------------------------------------------ settings


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"horizon": 0}, r"MPCSettings.horizon \(steps\) must be a positive integer, got 0"),
        ({"horizon": 2.5}, r"MPCSettings.horizon \(steps\) must be an integer, got 2.5"),
        ({"horizon": True}, r"MPCSettings.horizon \(steps\) must be an integer, got True"),
        ({"Q": (1.0, 2.0)}, "Q must be three non-negative"),
        ({"Q": (1.0, -1.0, 0.1)}, "MPCSettings.Q must be non-negative, got -1.0"),
        ({"R": -0.01}, "MPCSettings.R must be non-negative"),
        ({"R": math.nan}, "MPCSettings.R must be finite"),
        ({"u_min": -0.1}, "MPCSettings.u_min must be non-negative"),
        ({"u_max": 0.0}, r"MPCSettings.u_max \(m/s\) must be positive"),
        ({"u_min": 0.3, "u_max": 0.2}, r"u_min \(0.3\) must not exceed u_max \(0.2\)"),
        ({"solver": "snopt"}, "solver must be one of"),
        ({"tol": 0.0}, "MPCSettings.tol must be positive"),
        ({"feasibility_tol": -1e-9}, "MPCSettings.feasibility_tol must be positive"),
        ({"max_iter": -1}, "MPCSettings.max_iter must be a non-negative integer"),
        ({"jit": "yes"}, "jit must be True or False"),
        ({"jit_flags": ("-O1", 2)}, "jit_flags must be a sequence of strings"),
        ({"solver_options": ["tol"]}, "solver_options must be a dict"),
        ({"terminal_weight": -1.0}, "MPCSettings.terminal_weight must be non-negative"),
        ({"terminal_weight": math.inf}, "MPCSettings.terminal_weight must be finite"),
        ({"progress_speed": -0.1}, "MPCSettings.progress_speed must be non-negative"),
        ({"progress_speed": math.nan}, "MPCSettings.progress_speed must be finite"),
    ],
)
def test_bad_settings_raise(changes, match):
    with pytest.raises(ValueError, match=match):
        MPCSettings(**changes)


def test_from_env_rejects_unknown_settings_and_u_min_above_env_u_max():
    env = gym.make("OMRPathFollow-v0")
    with pytest.raises(ValueError, match=r"unknown MPC settings \['horizn'\]"):
        MPCAgent.from_env(env, horizon=3, horizn=4)
    with pytest.raises(ValueError, match=r"u_min \(0.5\) exceeds u_max \(0.4\)"):
        MPCAgent.from_env(env, horizon=3, u_min=0.5)


def test_presets_are_the_papers_horizons():
    assert MPC_PRESETS["MPC3"].horizon == 3 and MPC_PRESETS["MPC15"].horizon == 15


# ------------------------------------------------------------------------------ model


@pytest.mark.parametrize(
    ("make_kwargs", "sx"),
    [
        ({"path": "eight"}, True),
        ({"path": "circle", "theta_d": "tangent", "integrator": "exact"}, True),
        ({"path": WAYPOINTS}, False),
        (
            {"path": WAYPOINTS, "theta_d": FunctionOrientation(lambda s: 0.3 * np.sin(s), lambda s: 0.3 * np.cos(s))},
            False,
        ),
    ],
)
@pytest.mark.filterwarnings(FUNCTION_ORIENTATION_WARNING)
def test_prediction_equals_the_env_rollout(make_kwargs, sx):
    env = gym.make("OMRPathFollow-v0", saturation="none", **make_kwargs)
    N = 12
    agent = MPCAgent.from_env(env, horizon=N, jit=False)
    _, info = env.reset(seed=3)
    assert env.unwrapped.path.supports_sx is sx
    u_seq = np.random.default_rng(0).uniform(0.05, 0.35, N)
    pred = agent.predict(info["pose"], info["s"], u_seq)
    for k, u in enumerate(u_seq):
        _, _, terminated, _, info = env.step(u)
        np.testing.assert_allclose(pred["wheel_speeds"][k], info["wheel_speeds_commanded"], rtol=0, atol=1e-9)
        np.testing.assert_allclose(pred["states"][k + 1], [*info["pose"], info["s"]], rtol=0, atol=1e-9)
        np.testing.assert_allclose(pred["errors"][k + 1], info["tracking_errors"], rtol=0, atol=1e-9)
        assert not terminated


def test_model_jacobians_match_finite_differences_and_the_plain_nlp():
    env = gym.make("OMRPathFollow-v0")
    N = 6
    agent = MPCAgent.from_env(env, horizon=N, jit=False)
    _, info = env.reset(options={"scenario": "paper"})
    model = agent.model
    state = np.array([*info["pose"], info["s"]])
    model.p[:] = state
    u = np.linspace(0.12, 0.3, N)
    cost, _ = model._evaluate(u)
    jr, jc = model.jr.copy(), model.jc.copy()
    h = 1e-6
    for j in range(N):
        du = np.zeros(N)
        du[j] = h
        model._evaluate(u + du)
        r_p, c_p = model.r.copy(), model.c.copy()
        model._evaluate(u - du)
        np.testing.assert_allclose((r_p - model.r) / (2 * h), jr[:, j], atol=1e-6)
        np.testing.assert_allclose((c_p - model.c) / (2 * h), jc[:, j], atol=1e-6)
    model._evaluate(u)
    nlp = reference_nlp(env, N, sym=ca.SX)
    ref = ca.Function("ref", [nlp["x"], nlp["p"]], [nlp["f"], nlp["g"]])
    f_ref, g_ref = ref(u, state)
    assert cost == pytest.approx(float(f_ref), rel=1e-12)
    np.testing.assert_allclose(model.c, np.array(g_ref).ravel(), atol=1e-13)


def test_optimal_cost_matches_a_tight_ipopt():
    env = gym.make("OMRPathFollow-v0")
    N = 15
    agent = MPCAgent.from_env(env, horizon=N, jit=False)
    nlp = reference_nlp(env, N)
    ipopt = ca.nlpsol(
        "ref",
        "ipopt",
        {k: nlp[k] for k in ("x", "p", "f", "g")},
        {
            "print_time": False,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.tol": 1e-12,
            "ipopt.bound_relax_factor": 0.0,
        },
    )
    bounds = {k: nlp[k] for k in ("lbx", "ubx", "lbg", "ubg")}
    obs, info = env.reset(options={"scenario": "paper"})
    checked = 0
    for step in range(60):
        if step % 12 == 0:  # the converging phase, where the wheel limit is active
            sol = agent.solve(info["pose"], info["s"])
            ref = ipopt(x0=np.full(N, 0.2), p=[*info["pose"], info["s"]], **bounds)
            assert sol.success
            assert sol.cost == pytest.approx(float(ref["f"]), rel=1e-6)
            assert np.max(np.abs(np.array(ref["g"]))) == pytest.approx(0.3, abs=1e-9)  # the limit binds
            checked += 1
        obs, *_, info = env.step(agent.act(obs, info))
    assert checked == 5


# ------------------------------------------------------------------------------ closed loop


@pytest.fixture(scope="module")
def paper_baselines():
    """Position MSE of constant u_ref = 0.2 under each saturation strategy (Table 1's columns)."""
    columns = {
        "NC": ("none", 0.5),
        "VC": ("clip", 0.5),
        "VS": ("scale", 0.5),
        "TP25": ("priority", 0.25),
        "TP50": ("priority", 0.5),
    }
    out = {}
    for name, (sat, share) in columns.items():
        env = gym.make("OMRPathFollow-v0", saturation=sat, priority_share=share)
        rec, _ = run(env, ConstantSpeedAgent(0.2), 1200, {"scenario": "paper"})
        out[name] = rec.metrics().mse_position
    return out


@pytest.mark.parametrize("horizon", [3, 15])
def test_paper_scenario_keeps_the_wheel_limit_and_beats_the_baselines(horizon, paper_baselines):
    env = gym.make("OMRPathFollow-v0", saturation="clip")
    agent = MPCAgent.from_env(env, horizon=horizon)
    rec, actions = run(env, agent, 1200, {"scenario": "paper"})
    m = rec.metrics()
    assert m.steps == 1200
    assert_within_wheel_limit(rec, env)
    assert np.all(actions[:, 0] <= actions[:, 1] * (1 + 1e-12))
    stats = agent.stats()
    assert set(STAT_KEYS) <= set(stats)
    assert stats["steps"] == 1200 and stats["failures"] == 0
    assert stats["progress_bound_steps"] == 0  # the progress bound never binds on the paper scenario
    assert 1.0 <= stats["iterations_mean"] < 4.0  # warm start: a few SQP iterations per step
    assert stats["solve_ms_median"] <= stats["solve_ms_p99"] <= stats["solve_ms_max"]
    for name, mse in paper_baselines.items():
        assert m.mse_position < mse, name
    assert m.mse_position < 0.0135 and m.mse_orientation < 0.004
    assert m.travel_distance > 11.0  # faster than u_ref early, slower in the lobes
    agent.reset()
    assert agent.stats()["steps"] == 0 and agent.stats()["failures"] == 0


#: Paper scenario (clip, 1200 steps) episode cost of the formulation without the terminal cost
#: (``terminal_weight=0`` before V_f existed); Table 1's MPC columns may not get worse by 0.5 %.
PAPER_COST_WITHOUT_TERMINAL = {3: 11.473457, 15: 11.460714}


@pytest.mark.parametrize("horizon", [3, 15])
def test_paper_scenario_actions_stay_feasible_in_float32_and_float64(horizon):
    # The MPC rides the wheel limit; float32 rounding of an exact-limit action crossed it by ~1e-8.
    env = gym.make("OMRPathFollow-v0", saturation="clip")
    agent = MPCAgent.from_env(env, horizon=horizon, jit=False)
    costs = []
    for dtype in (np.float64, np.float32):
        obs, info = env.reset(options={"scenario": "paper"})
        agent.reset()
        cost, saturated, over = 0.0, 0, 0.0
        for _ in range(1200):
            obs, reward, terminated, truncated, info = env.step(np.array([agent.act(obs, info)], dtype=dtype))
            cost -= reward
            saturated += bool(info["saturated"])
            over = max(over, float(np.max(np.abs(info["wheel_speeds_commanded"]))))
        assert not terminated and saturated == 0, dtype
        assert over <= env.unwrapped.config.robot.q_max
        assert agent.stats()["failures"] == 0
        costs.append(cost)
    assert costs[1] == pytest.approx(costs[0], rel=1e-6)
    assert costs[0] <= 1.005 * PAPER_COST_WITHOUT_TERMINAL[horizon]


@pytest.mark.parametrize(
    ("make_kwargs", "seed", "steps"),
    [
        ({"path": "circle"}, 0, 300),
        (
            {"path": "circle", "theta_d": FunctionOrientation(lambda s: 0.8 * np.sin(s), lambda s: 0.8 * np.cos(s))},
            1,
            300,
        ),
        ({"path": "line", "theta_d": "tangent"}, 2, 300),
        ({"path": "random"}, 3, 250),
        ({"path": "random", "theta_d": "tangent"}, 4, 250),
        ({"path": "random"}, 5, 250),
        ({"path": WAYPOINTS}, 6, 150),
    ],
)
@pytest.mark.filterwarnings(FUNCTION_ORIENTATION_WARNING)
def test_other_paths_keep_the_wheel_limit(make_kwargs, seed, steps):
    env = gym.make("OMRPathFollow-v0", saturation="clip", **make_kwargs)
    agent = MPCAgent.from_env(env, horizon=8, jit=False)
    rec, _ = run(env, agent, steps, seed=seed)
    assert len(rec.saturated) > 50
    assert_within_wheel_limit(rec, env)
    assert agent.stats()["failures"] == 0
    assert rec.metrics().mse_position < 0.2


def test_random_path_rebuilds_the_model_per_path():
    env = gym.make("OMRPathFollow-v0", path="random", saturation="clip")
    agent = MPCAgent.from_env(env, horizon=3, jit=False)
    paths = []
    for seed in (0, 1):
        obs, info = env.reset(seed=seed)
        agent.reset()
        for _ in range(5):
            obs, *_, info2 = env.step(agent.act(obs, info))
            info = info2
        assert agent.model.problem.path is env.unwrapped.path
        paths.append(env.unwrapped.path)
    assert paths[0] is not paths[1]


def _fresh_agent_commands(seed: int, horizon: int = 6, steps: int = 20) -> tuple[MPCAgent, list[float]]:
    """A new agent (as a grid builds one per episode) and its first commands from reset(seed)."""
    env = gym.make("OMRPathFollow-v0", saturation="clip")
    agent = MPCAgent.from_env(env, horizon=horizon)
    return agent, drive(env, agent, steps, seed)[0].tolist()


@pytest.mark.slow
def test_agents_of_one_process_share_a_compiled_model_and_keep_their_own_state():
    """The second agent with the same model reuses the compiled function; a different model does not."""
    import agents.jit as jit

    jit._COMPILED.clear()
    runs = []
    for seed in (0, 1):  # two agents, built one after the other
        agent, commands = _fresh_agent_commands(seed)
        runs.append(commands)
        assert agent.model.jit
    assert len(jit._COMPILED) == 1
    shared = next(iter(jit._COMPILED.values()))
    assert agent.model._model is shared
    for seed, commands in zip((0, 1), runs, strict=True):  # compiled afresh: the same commands
        jit._COMPILED.clear()
        assert _fresh_agent_commands(seed)[1] == commands
    six = next(iter(jit._COMPILED.values()))
    other, _ = _fresh_agent_commands(0, horizon=7, steps=1)  # another model: compiled anew
    assert len(jit._COMPILED) == 2 and other.model._model is not six


def test_the_compiled_model_cache_drops_the_least_recently_used(monkeypatch):
    import agents.jit as jit

    monkeypatch.setattr(jit, "_COMPILED", {})
    monkeypatch.setattr(jit, "COMPILED_CACHE_SIZE", 2)
    x = ca.SX.sym("x")
    functions = {k: ca.Function(f"f{k}", [x], [x * k]) for k in (2, 3, 4)}

    def compiled(k):
        fn, ok = jit.compile_cached(functions[k], ("-O0",))
        assert ok and float(fn(1.5)) == 1.5 * k
        return fn

    two = compiled(2)
    compiled(3)
    assert compiled(2) is two  # a hit: 2 is now the most recently used
    compiled(4)  # evicts 3, not 2
    assert compiled(2) is two and len(jit._COMPILED) == 2
    keys = [key[0] for key in jit._COMPILED]
    assert functions[3].serialize() not in keys


@pytest.mark.parametrize("solver", ["ipopt", "sqpmethod"])
def test_nlpsol_backends_keep_the_wheel_limit(solver):
    env = gym.make("OMRPathFollow-v0", saturation="clip")
    agent = MPCAgent.from_env(env, horizon=3, solver=solver)
    rec, _ = run(env, agent, 40, {"scenario": "paper"})
    assert_within_wheel_limit(rec, env)
    assert agent.stats()["failures"] == 0


# ------------------------------------------------------------------------------ failures


def test_iteration_limit_zero_falls_back_to_the_safe_speed():
    env = gym.make("OMRPathFollow-v0", saturation="clip")
    agent = MPCAgent.from_env(env, horizon=3, max_iter=0, jit=False)
    rec, actions = run(env, agent, 100, {"scenario": "paper"})
    np.testing.assert_allclose(
        actions[:, 0], guard_speed(np.minimum(0.2, actions[:, 1]), actions[:, 1]), rtol=0, atol=0
    )
    assert agent.stats()["failures"] == 100 and agent.stats()["steps"] == 100
    assert_within_wheel_limit(rec, env)


def test_infeasible_lower_bound_counts_failures_and_stays_safe():
    # u_R >= 0.3 m/s cannot keep the wheels within 0.3 m/s while the robot turns to the path.
    env = gym.make("OMRPathFollow-v0", saturation="clip")
    agent = MPCAgent.from_env(env, horizon=3, u_min=0.3, jit=False)
    rec, actions = run(env, agent, 60, {"scenario": "paper"})
    assert agent.stats()["failures"] > 0
    assert_within_wheel_limit(rec, env)
    assert np.all(actions[:, 0] <= actions[:, 1] * (1 + 1e-12))


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"pose": None}, r"info\['pose'\] is missing"),
        ({"pose": np.array([np.nan, 0.0, 0.0])}, r"info\['pose'\] must be three finite numbers"),
        ({"pose": np.array([0.0, 0.0])}, r"info\['pose'\] must be three finite numbers"),
        ({"pose": "north"}, r"info\['pose'\] must be three"),
        ({"s": None}, r"info\['s'\] is missing"),
        ({"s": math.inf}, r"info\['s'\] must be a finite number"),
        ({"s": np.array([1.0, 2.0])}, r"info\['s'\] must be a finite number"),
        ({"max_feasible_speed": None}, r"info\['max_feasible_speed'\] is missing"),
        ({"max_feasible_speed": -1.0}, r"info\['max_feasible_speed'\] must be a positive speed"),
        ({"max_feasible_speed": 0.0}, r"info\['max_feasible_speed'\] must be a positive speed"),
        ({"max_feasible_speed": math.nan}, r"info\['max_feasible_speed'\] must be a finite number"),
        ({"max_feasible_speed": "fast"}, r"info\['max_feasible_speed'\] must be a finite number"),
    ],
)
def test_act_refuses_malformed_inputs_naming_the_key(changes, match):
    env = gym.make("OMRPathFollow-v0")
    agent = MPCAgent.from_env(env, horizon=3, jit=False)
    obs, info = env.reset(options={"scenario": "paper"})
    bad = {k: v for k, v in {**info, **changes}.items() if v is not None}
    with pytest.raises(ValueError, match=match):
        agent.act(obs, bad)
    assert agent.stats()["steps"] == 0 and agent.stats()["failures"] == 0
    u = agent.act(np.full(3, np.nan), info)  # the observation is not read
    assert 0.0 < u <= guard_speed(info["max_feasible_speed"], info["max_feasible_speed"])
