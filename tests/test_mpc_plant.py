"""The plant-aware MPC (agents/mpc_plant.py) and the oracle (agents/oracle.py).

The prediction through a plant model equals the perturbed env's rollout step for step; the
oracle is MPC15 on the nominal robot; the robust margin keeps the commanded wheels under the
limit; the queue of commands in flight survives resets; bad inputs are refused clearly.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from conftest import drive

import omr_gym  # noqa: F401  (registers the env)
from agents.mpc import MPCAgent
from agents.mpc_plant import ROBUST_MARGINS, PlantModel, PlantMPCAgent, robust_margin, robust_plant
from agents.oracle import OracleAgent, true_plant
from harness.catalogue import UnknownAgentError, agent_spec, make_agent
from omr_gym import ENV_ID
from omr_gym.info import TRUTH_KEY
from omr_gym.perturbation import PRESETS, PerturbationPreset

#: One perturbation at a time, then all together (noise off: the prediction can be exact).
PLANTS = {
    "delay": {"delay_steps": 2},
    "lag": {"motor_time_constant": 0.05},
    "traction": {"slip": 0.2},
    "battery": {"battery_sag": 0.2},
    "geometry": {"geometry_error": 0.05},
    "all": {"delay_steps": 2, "motor_time_constant": 0.1, "slip": 0.2, "battery_sag": 0.2, "geometry_error": 0.05},
}


def oracle_for(env, horizon: int = 6) -> OracleAgent:
    return OracleAgent(PlantMPCAgent.from_env(env, horizon=horizon, jit=False), env)


# ------------------------------------------------------------------------------ prediction


@pytest.mark.parametrize("integrator", ["euler", "exact"])
@pytest.mark.parametrize("name", sorted(PLANTS))
def test_the_prediction_is_the_perturbed_env_step_for_step(name, integrator):
    env = gym.make(ENV_ID, perturbation=PLANTS[name], integrator=integrator)
    oracle = oracle_for(env)
    _, _, info = drive(env, oracle, 7, seed=3)  # commands in flight and the motors moving
    agent = oracle.agent
    if name in ("delay", "all"):
        assert len(agent.in_flight) == 2 and all(u > 0 for u in agent.in_flight)
    truth = info[TRUTH_KEY]
    if name in ("lag", "all"):  # the agent's own motor estimate is the plant's motor state
        np.testing.assert_allclose(agent.motor_estimate, truth["wheel_speeds_motor"], rtol=0, atol=1e-14)
    u = np.linspace(0.08, 0.14, agent.n_inputs)  # within the true limit: no saturation
    predicted = agent.predict(info["pose"], info["s"], u)
    states, motors, commanded = [np.r_[truth["pose"], info["s"]]], [truth["wheel_speeds_motor"]], []
    for k in range(agent.horizon):
        _, _, _, _, info = env.step(np.array([u[k] if k < len(u) else 0.0]))
        states.append(np.r_[info[TRUTH_KEY]["pose"], info["s"]])
        motors.append(info[TRUTH_KEY]["wheel_speeds_motor"])
        commanded.append(info["wheel_speeds_commanded"])
        assert not info[TRUTH_KEY]["saturated"]
    np.testing.assert_allclose(predicted["states"], np.array(states), rtol=0, atol=1e-12)
    d = agent.plant.delay_steps
    np.testing.assert_allclose(predicted["wheel_speeds"], np.array(commanded)[d:], rtol=0, atol=1e-12)
    if "motors" in predicted:
        np.testing.assert_allclose(predicted["motors"], np.array(motors), rtol=0, atol=1e-12)


def test_the_oracle_reads_the_episode_plant_from_the_truth():
    env = gym.make(ENV_ID, perturbation=PLANTS["all"])
    oracle = oracle_for(env)
    for seed in (0, 1):
        _, info = env.reset(seed=seed)
        oracle.reset()
        oracle.act(None, info)
        truth, plant = info[TRUTH_KEY], oracle.agent.plant
        assert plant.traction == tuple(truth["traction"])
        assert plant.q_max == truth["q_max"] < env.unwrapped.config.robot.q_max
        assert plant.wheel_distance == truth["wheel_distance"]
        assert (plant.delay_steps, plant.motor_time_constant) == (2, 0.1)
    assert oracle.stats()["steps"] == 1  # the wrapped MPC's statistics, per episode


# ------------------------------------------------------------------------------ nominal


def test_the_oracle_is_the_nominal_mpc_on_the_nominal_robot():
    env = gym.make(ENV_ID)
    a, _, info_a = drive(env, oracle_for(env, horizon=4), 120, seed=5)
    b, _, info_b = drive(env, MPCAgent.from_env(env, horizon=4, jit=False), 120, seed=5)
    assert np.array_equal(a, b)
    assert np.array_equal(info_a["pose"], info_b["pose"])


def test_mpc15_oracle_and_robust_are_mpc15_bit_for_bit_on_the_nominal_preset():
    env = gym.make(ENV_ID, path="eight")
    cfg = env.unwrapped.config
    agents = {  # as harness.catalogue builds them, without the JIT (the same maths, faster to build)
        "MPC15": MPCAgent.from_env(env, horizon=15, jit=False),
        "oracle": oracle_for(env, horizon=15),
        "robust": PlantMPCAgent.from_env(env, horizon=15, plant=robust_plant(cfg.plant, cfg.robot), jit=False),
    }
    runs = {name: drive(env, agent, 150, seed=2)[0] for name, agent in agents.items()}
    assert np.array_equal(runs["MPC15"], runs["oracle"])
    assert np.array_equal(runs["MPC15"], runs["robust"])


# ------------------------------------------------------------------------------ the wheel limit


def test_the_robust_margin_keeps_the_commanded_wheels_under_the_true_limit():
    sag = {"delay_steps": 1, "motor_time_constant": 0.05, "battery_sag": 0.12}
    env = gym.make(ENV_ID, perturbation=sag)
    q_max = env.unwrapped.config.robot.q_max
    counts = {}
    for name, margin in (("nominal", None), ("robust", 0.12)):
        cfg = env.unwrapped.config
        plant = PlantModel(1, 0.05) if margin is None else robust_plant(cfg.plant, cfg.robot, margin)
        agent = PlantMPCAgent.from_env(env, horizon=5, plant=plant, jit=False)
        obs, info = env.reset(seed=4)
        agent.reset()
        counts[name], peak = 0, 0.0
        for _ in range(300):
            obs, _, terminated, truncated, info = env.step(np.array([agent.act(obs, info)]))
            counts[name] += bool(info[TRUTH_KEY]["saturated"])
            peak = max(peak, float(np.max(np.abs(info["wheel_speeds_commanded"]))))
            if terminated or truncated:
                break
        if margin is not None:  # the believed limit holds (the model is exact here) ...
            assert peak <= q_max * (1 - margin) * (1 + 1e-9)
    assert counts["robust"] == 0  # ... so the sagged true limit does too
    assert counts["nominal"] > 0  # the nominal limit alone does not


def test_robust_margins_per_preset_and_in_between():
    assert robust_margin(PRESETS[PerturbationPreset.NOMINAL]) == 0.0
    for preset, margin in ROBUST_MARGINS.items():
        assert robust_margin(PRESETS[preset]) == margin
        assert 0.0 <= margin <= PRESETS[preset].battery_sag  # never below the worst true limit
    realistic = PRESETS[PerturbationPreset.REALISTIC]
    half = robust_margin(realistic.scaled(0.5))
    assert ROBUST_MARGINS[PerturbationPreset.NOMINAL] <= half <= ROBUST_MARGINS[PerturbationPreset.REALISTIC]
    robot = gym.make(ENV_ID).unwrapped.config.robot
    plant = robust_plant(realistic, robot)
    assert (plant.delay_steps, plant.motor_time_constant, plant.traction, plant.wheel_distance) == (
        1,
        0.05,
        (1.0, 1.0, 1.0),
        None,
    )
    assert plant.q_max == pytest.approx(robot.q_max * (1 - ROBUST_MARGINS[PerturbationPreset.REALISTIC]))
    assert robust_plant(PRESETS[PerturbationPreset.NOMINAL], robot).is_nominal(robot)


# ------------------------------------------------------------------------------ the queue


def test_the_queue_and_motor_estimate_restart_at_reset():
    env = gym.make(ENV_ID, perturbation=PLANTS["all"])
    reused = oracle_for(env, horizon=5)
    drive(env, reused, 30, seed=1)
    assert any(reused.agent.in_flight) and any(reused.agent.motor_estimate)
    reused.reset()
    assert reused.agent.in_flight == (0.0, 0.0) and reused.agent.motor_estimate == (0.0, 0.0, 0.0)
    again, _, _ = drive(env, reused, 40, seed=2)
    fresh, _, _ = drive(env, oracle_for(env, horizon=5), 40, seed=2)
    assert np.array_equal(again, fresh)


def test_the_queue_holds_what_was_sent():
    env = gym.make(ENV_ID, perturbation={"delay_steps": 2})
    agent = PlantMPCAgent.from_env(env, horizon=5, plant=PlantModel(delay_steps=2), jit=False)
    obs, info = env.reset(seed=0)
    agent.reset()
    sent = []
    for _ in range(4):
        sent.append(agent.act(obs, info))
        obs, _, _, _, info = env.step(np.array([sent[-1]]))
        assert agent.in_flight == tuple([0.0, 0.0, *sent][-2:])
    assert info["action"] == sent[-1]


# ------------------------------------------------------------------------------ bad inputs


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"delay_steps": -1}, r"delay_steps \(steps\) must be a non-negative integer"),
        ({"delay_steps": True}, r"delay_steps \(steps\) must be an integer, got True"),
        ({"delay_steps": 1.5}, r"delay_steps \(steps\) must be an integer, got 1.5"),
        ({"motor_time_constant": -0.1}, r"motor_time_constant \(s\) must be non-negative"),
        ({"motor_time_constant": float("nan")}, r"motor_time_constant \(s\) must be finite"),
        ({"traction": (1.0, 1.0)}, "traction must be three positive finite"),
        ({"traction": (1.0, 0.0, 1.0)}, "PlantModel.traction must be positive, got 0.0"),
        ({"traction": "abc"}, "traction must be three positive finite"),
        ({"q_max": 0.0}, r"PlantModel.q_max \(m/s; or None\) must be positive"),
        ({"wheel_distance": float("inf")}, r"PlantModel.wheel_distance \(m; or None\) must be finite"),
    ],
)
def test_bad_plant_models_are_refused(changes, match):
    with pytest.raises(ValueError, match=match):
        PlantModel(**changes)


def test_bad_uses_of_the_agent_are_refused():
    env = gym.make(ENV_ID, perturbation={"delay_steps": 2})
    with pytest.raises(ValueError, match=r"delay .* must be shorter than the horizon"):
        PlantMPCAgent.from_env(env, horizon=2, plant=PlantModel(delay_steps=2))
    with pytest.raises(ValueError, match=r"needs MPCSettings\.solver 'sqp'"):
        PlantMPCAgent.from_env(env, horizon=4, plant=PlantModel(delay_steps=1), solver="ipopt")
    with pytest.raises(ValueError, match="unknown MPC settings"):
        PlantMPCAgent.from_env(env, horizon=4, horizn=3)
    agent = PlantMPCAgent.from_env(env, horizon=4, jit=False)
    with pytest.raises(ValueError, match="must be a PlantModel"):
        agent.set_plant({"delay_steps": 1})  # type: ignore[arg-type]
    agent.set_plant(PlantModel(delay_steps=2))
    obs, info = env.reset(seed=0)
    agent.act(obs, info)
    with pytest.raises(RuntimeError, match="between reset\\(\\) and the first act\\(\\)"):
        agent.set_plant(PlantModel())
    with pytest.raises(ValueError, match="the 2 chosen inputs"):
        agent.predict(info["pose"], info["s"], [0.1, 0.1, 0.1, 0.1])
    with pytest.raises(ValueError, match="info\\['pose'\\] is missing"):
        agent.act(obs, {"s": 0.0, "max_feasible_speed": 0.3})
    with pytest.raises(ValueError, match="margin must lie in \\[0, 1\\)"):
        robust_plant(env.unwrapped.config.plant, env.unwrapped.config.robot, margin=1.0)
    with pytest.raises(ValueError, match="needs info\\['truth'\\]"):
        true_plant({"pose": info["pose"]}, env.unwrapped.config)
    with pytest.raises(ValueError, match="wraps a PlantMPCAgent"):
        OracleAgent(MPCAgent.from_env(env, horizon=4), env)  # type: ignore[arg-type]


def test_the_catalogue_names_the_plant_aware_mpcs():
    spec = agent_spec("MPC15-ORACLE", None, "models")
    assert (spec.name, spec.kind, spec.horizon, spec.plant) == ("MPC15-oracle", "mpc", 15, "oracle")
    assert agent_spec("MPC8-ROBUST", None, "models").name == "MPC8-robust"
    assert agent_spec("MPC15", None, "models").plant is None
    with pytest.raises(UnknownAgentError, match="MPC15-oracle"):
        agent_spec("MPC15-PSYCHIC", None, "models")
    env = gym.make(ENV_ID, perturbation="realistic")
    oracle = make_agent(spec, env)
    robust = make_agent(agent_spec("MPC15-ROBUST", None, "models"), env)
    assert isinstance(oracle, OracleAgent) and isinstance(robust, PlantMPCAgent)
    assert robust.plant == robust_plant(PRESETS[PerturbationPreset.REALISTIC], env.unwrapped.config.robot)


def test_solve_and_with_settings_keep_the_plant_model():
    env = gym.make(ENV_ID, perturbation=PLANTS["all"])
    _, info = env.reset(seed=0)
    plant = true_plant(info, env.unwrapped.config)
    agent = PlantMPCAgent.from_env(env, horizon=5, plant=plant, jit=False).with_settings(horizon=6)
    assert agent.plant == plant and agent.horizon == 6 and agent.n_inputs == 4
    sol = agent.solve(info["pose"], info["s"])
    assert sol.success and sol.u.shape == (4,)
    wheels = agent.predict(info["pose"], info["s"], sol.u)["wheel_speeds"]
    assert np.max(np.abs(wheels)) <= plant.q_max * (1 + 1e-9)  # the believed (here: true) limit
