"""Perturbations: settings and presets, the plant's physics, seeding, lockstep and the truth key."""

from __future__ import annotations

import ast
import itertools
import math
import pathlib

import gymnasium as gym
import numpy as np
import pytest
from conftest import lockstep, uniform_actions
from gymnasium.vector import AutoresetMode

from omr_gym import ENV_ID
from omr_gym.config import make_config
from omr_gym.control_law import LawOutput
from omr_gym.dynamics import Drive, Integrator, State, advance
from omr_gym.info import RESET_KEYS, STATE_KEYS, STEP_KEYS, TRUTH_FIELDS, TRUTH_KEY
from omr_gym.perturbation import (
    PRESETS,
    Perturbation,
    PerturbationPreset,
    lag_factors,
    make_perturbation,
)
from omr_gym.saturation import saturation_function
from omr_gym.vector_env import OMRPathFollowVectorEnv

ROOT = pathlib.Path(__file__).resolve().parents[1]
PRESET_NAMES = [p.value for p in PerturbationPreset]
U = np.array([0.2], np.float32)


def _run(env: gym.Env, actions, seed: int = 3):
    """Observations, rewards and infos of an episode driven by ``actions``."""
    obs, info = env.reset(seed=seed)
    out = [(obs, 0.0, info)]
    for a in actions:
        obs, r, te, tr, info = env.step(np.array([a], np.float32))
        out.append((obs, r, info))
        if te or tr:
            break
    return out


# ---------------------------------------------------------------- settings and presets
def test_presets_and_their_order():
    assert PRESETS[PerturbationPreset.NOMINAL].nominal
    order = [PRESETS[PerturbationPreset(name)] for name in ("mild", "realistic", "harsh")]
    for weaker, stronger in itertools.pairwise(order):
        for field in Perturbation.__dataclass_fields__:
            assert getattr(weaker, field) <= getattr(stronger, field), field
    assert make_config().plant.nominal  # the default env is the paper's robot


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (
            {"perturbation": "hars"},
            "unknown perturbation 'hars'; valid choices: 'nominal', 'mild', 'realistic', 'harsh'",
        ),
        ({"perturbation": True}, "perturbation must be a preset name"),
        ({"perturbation": {"slip": True}}, "Perturbation.slip must be a number"),
        ({"perturbation": {"delay_steps": 1.0}}, "Perturbation.delay_steps must be an integer"),
        ({"perturbation": {"delay_steps": 21}}, "at most 20"),
        ({"perturbation": {"slip": 1.0}}, r"slip must lie in \[0, 1\)"),
        ({"perturbation": {"battery_sag": -0.1}}, "battery_sag must be non-negative"),
        ({"perturbation": {"geometry_error": 0.6}}, r"geometry_error must lie in \[0, 0.5\]"),
        ({"perturbation": {"heading_noise": math.nan}}, "heading_noise must be finite"),
        ({"perturbation": {"spin": 1}}, r"unknown perturbation fields \['spin'\]; valid fields"),
        ({"perturbation": "harsh", "perturbation_scale": 5}, "perturbation_scale 5: Perturbation.slip must lie"),
        ({"perturbation_scale": True}, "perturbation_scale must be a number"),
        ({"perturbation_scale": -1.0}, "perturbation_scale must be non-negative"),
    ],
)
def test_bad_settings_are_refused_by_name(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_config(**kwargs)
    with pytest.raises(ValueError, match=match):
        gym.make(ENV_ID, **kwargs)


def test_the_option_takes_a_name_a_dataclass_or_a_dict_and_scales():
    realistic = PRESETS[PerturbationPreset.REALISTIC]
    assert make_perturbation("realistic") is realistic
    assert make_perturbation(realistic) is realistic
    assert make_config(perturbation={"slip": 0.1}).plant == Perturbation(slip=0.1)
    half = make_config(perturbation="realistic", perturbation_scale=0.5).plant
    assert half.slip == pytest.approx(realistic.slip / 2) and half.position_noise == realistic.position_noise / 2
    assert make_config(perturbation="realistic", perturbation_scale=0).plant.nominal
    # The delay rounds half up to whole steps.
    assert [Perturbation(delay_steps=1).scaled(k).delay_steps for k in (0.49, 0.5, 1.49, 1.5, 2.0)] == [0, 1, 1, 2, 2]


# ---------------------------------------------------------------- nominal stays today's env
@pytest.mark.parametrize("kwargs", [{"perturbation": "nominal"}, {"perturbation": "harsh", "perturbation_scale": 0.0}])
def test_nominal_is_the_default_env_bit_for_bit_and_draws_nothing(kwargs):
    actions = np.random.default_rng(0).uniform(0.0, 0.4, 300)
    default, nominal = gym.make(ENV_ID), gym.make(ENV_ID, **kwargs)
    for (o1, r1, i1), (o2, r2, i2) in zip(_run(default, actions), _run(nominal, actions), strict=True):
        assert np.array_equal(o1, o2) and r1 == r2
        assert np.array_equal(i1["pose"], i2["pose"])
        assert np.array_equal(i2[TRUTH_KEY]["pose"], i2["pose"])
    fresh = gym.make(ENV_ID)
    fresh.reset(seed=3)
    for _ in range(len(actions)):
        fresh.step(U)
    assert nominal.unwrapped.np_random.bit_generator.state == fresh.unwrapped.np_random.bit_generator.state


@pytest.mark.parametrize("name", PRESET_NAMES)
def test_same_seed_same_episode_and_the_same_start_under_every_preset(name):
    actions = np.full(200, 0.25)
    a, b = (_run(gym.make(ENV_ID, perturbation=name), actions, seed=11) for _ in range(2))
    for (o1, r1, i1), (o2, r2, i2) in zip(a, b, strict=True):
        assert np.array_equal(o1, o2) and r1 == r2
        assert np.array_equal(i1[TRUTH_KEY]["pose"], i2[TRUTH_KEY]["pose"])
    _, start = gym.make(ENV_ID).reset(seed=11)
    np.testing.assert_array_equal(a[0][2][TRUTH_KEY]["pose"], start["pose"])  # drawn after the start


@pytest.mark.parametrize("name", PRESET_NAMES)
def test_the_info_schema_is_the_same_under_every_preset(name):
    env = gym.make(ENV_ID, perturbation=name)
    _, info = env.reset(seed=0)
    assert set(info) == set(STATE_KEYS) | set(RESET_KEYS)
    assert set(info[TRUTH_KEY]) == {f[0] for f in TRUTH_FIELDS}
    _, _, _, _, info = env.step(U)
    assert set(info) == set(STATE_KEYS) | set(STEP_KEYS)
    for field, shape, _, _ in TRUTH_FIELDS:
        assert np.shape(info[TRUTH_KEY][field]) == shape, field
    venv = OMRPathFollowVectorEnv(num_envs=2, perturbation=name)
    _, infos = venv.reset(seed=0)
    assert {k for k in infos[TRUTH_KEY] if not k.startswith("_")} == {f[0] for f in TRUTH_FIELDS}
    for field, shape, _, _ in TRUTH_FIELDS:
        assert np.shape(infos[TRUTH_KEY][field]) == (2, *shape), field


# ---------------------------------------------------------------- the plant's physics
def _law(q: tuple[float, float, float]) -> LawOutput:
    """A law that commands wheel speeds ``q`` per unit u_R (k_s = 1)."""
    return LawOutput(1.0, 0.0, 0.0, 0.0, *q, max(abs(v) for v in q))


def _wheels(**kwargs) -> Drive:
    values = {"motor": (0.0, 0.0, 0.0), "lag": None, "limit_ratio": 1.0, "traction": (1.0, 1.0, 1.0)}
    values["wheel_distance"] = 0.2
    values.update(kwargs)
    return Drive(**values)


def _advance(q, wheels, u_R=1.0, integrator=Integrator.EULER):
    config = make_config(integrator=integrator)
    clip = saturation_function("clip", config.robot)
    return advance(State(0.0, 0.0, 0.0, 0.0), u_R, _law(q), config, clip, wheels)


def test_motor_lag_is_the_exact_zero_order_hold_of_a_first_order_lag():
    tau, dt, target = 0.05, 0.05, (0.2, -0.1, 0.05)
    a, b = lag_factors(Perturbation(motor_time_constant=tau), dt)
    motor = (0.0, 0.0, 0.0)
    for k in range(1, 6):
        moved = _advance(target, _wheels(motor=motor, lag=(a, b)))
        motor = moved.motor
        np.testing.assert_allclose(motor, np.array(target) * (1.0 - math.exp(-k * dt / tau)), rtol=1e-12)
    # The held (mean) speed over a step from rest: the integral of the response / dt.
    t = np.linspace(0.0, dt, 200001)
    mean = np.trapezoid(target[0] * (1.0 - np.exp(-t / tau)), t) / dt
    first = _advance(target, _wheels(lag=(a, b)))
    assert first.effective[0] == pytest.approx(mean, rel=1e-9)


def test_traction_battery_and_geometry_act_on_the_wheels_and_the_body():
    q = (0.25, 0.25, 0.25)  # pure rotation
    moved = _advance(q, _wheels(traction=(0.9, 0.8, 1.0)))
    np.testing.assert_allclose(moved.effective, (0.225, 0.2, 0.25), rtol=1e-15)
    sagged = _advance((0.3, -0.3, 0.1), _wheels(limit_ratio=0.8))
    np.testing.assert_allclose(sagged.applied, (0.24, -0.24, 0.1), rtol=1e-14)  # VC at 0.8 q_max
    nominal, longer = _advance(q, _wheels()), _advance(q, _wheels(wheel_distance=0.22))
    assert nominal.body[2] == pytest.approx(0.25 / 0.2)
    assert longer.body[2] == pytest.approx(0.25 / 0.22)  # the true L_w turns the robot slower


def test_delay_shifts_the_commands_by_whole_steps_from_rest():
    d, actions = 2, np.random.default_rng(1).uniform(0.05, 0.35, 150)
    delayed = _run(gym.make(ENV_ID, perturbation={"delay_steps": d}), actions)
    shifted = _run(gym.make(ENV_ID), np.concatenate([np.zeros(d), actions])[: len(actions)])
    for k, ((_, _, i1), (_, _, i2)) in enumerate(zip(delayed, shifted, strict=True)):
        np.testing.assert_allclose(i1[TRUTH_KEY]["pose"], i2["pose"], rtol=0, atol=1e-12)
        if k:
            assert i1["action"] == pytest.approx(actions[k - 1], abs=1e-7)  # the chosen u_R
            assert i1["virtual_vehicle_speed"] == pytest.approx(i2["virtual_vehicle_speed"], abs=1e-12)
    assert np.all(delayed[1][2]["wheel_speeds_commanded"] == 0.0)  # at rest for d steps


def test_sensing_noise_the_observation_sees_it_the_reward_does_not():
    noise = {"position_noise": 0.01, "heading_noise": 0.02}
    env = gym.make(ENV_ID, perturbation=noise)
    cfg = env.unwrapped.config
    obs, info = env.reset(seed=0)
    diffs = []
    for _ in range(400):
        truth = info[TRUTH_KEY]
        diffs.append(info["pose"] - truth["pose"])
        np.testing.assert_allclose(obs, np.asarray(info["tracking_errors"], np.float32), rtol=0, atol=0)
        e = truth["tracking_errors"]
        obs, r, _, _, info = env.step(U)
        assert -r == pytest.approx(sum(w * x * x for w, x in zip(cfg.Q, e, strict=True)), rel=1e-12, abs=1e-15)
    std = np.std(diffs, axis=0)
    np.testing.assert_allclose(std, (0.01, 0.01, 0.02), rtol=0.15)


def test_episode_draws_lie_in_their_ranges_and_scale_with_common_random_numbers():
    p = PRESETS[PerturbationPreset.HARSH]
    env = gym.make(ENV_ID, perturbation=p)
    half = gym.make(ENV_ID, perturbation=p, perturbation_scale=0.5)
    env.reset(seed=0)
    half.reset(seed=0)
    for _ in range(40):
        t, th = env.reset()[1][TRUTH_KEY], half.reset()[1][TRUTH_KEY]
        assert np.all((t["traction"] >= 1 - p.slip) & (t["traction"] <= 1))
        assert (1 - p.battery_sag) * 0.3 <= t["q_max"] <= 0.3
        assert abs(t["wheel_distance"] / 0.2 - 1) <= p.geometry_error
        np.testing.assert_allclose(1 - th["traction"], (1 - t["traction"]) / 2, rtol=1e-12)


def test_the_true_limit_binds_and_is_flagged_in_the_truth_only():
    env = gym.make(ENV_ID, perturbation={"battery_sag": 0.5}, saturation="clip")
    _, info = env.reset(seed=4, options={"scenario": "paper"})
    seen_true_only = False
    for _ in range(300):
        feasible = info["max_feasible_speed"]  # at the nominal q_max and the measured state
        _, _, te, tr, info = env.step(np.array([0.3], np.float32))
        truth = info[TRUTH_KEY]
        assert np.max(np.abs(truth["wheel_speeds_applied"])) <= truth["q_max"] * (1 + 1e-12)
        seen_true_only |= bool(truth["saturated"]) and not info["saturated"]
        peak = np.max(np.abs(info["wheel_speeds_commanded"]))
        assert feasible == pytest.approx(0.3 * float(np.float32(0.3)) / peak, rel=1e-12)
        if te or tr:
            break
    assert seen_true_only


def test_the_history_observation_holds_the_commands_in_flight():
    env = gym.make(ENV_ID, perturbation="harsh", observation="extended+history")  # d = 2
    plain = gym.make(ENV_ID, perturbation="harsh", observation="extended")
    assert env.observation_space.shape == (12,)
    obs, _ = env.reset(seed=0)
    o2, _ = plain.reset(seed=0)
    np.testing.assert_array_equal(obs[:10], o2)
    np.testing.assert_array_equal(obs[10:], (0.0, 0.0))  # at rest at reset
    chosen = [0.1, 0.3, 0.25, 0.05]
    for k, u in enumerate(chosen):
        obs, *_ = env.step(np.array([u], np.float32))
        o2, *_ = plain.step(np.array([u], np.float32))
        np.testing.assert_array_equal(obs[:10], o2)
        expected = [0.0, 0.0, *chosen][k + 1 : k + 3]  # oldest first: the next to act
        np.testing.assert_allclose(obs[10:], expected, rtol=1e-7)
        assert env.observation_space.contains(obs)
    no_delay = gym.make(ENV_ID, perturbation="mild", observation="extended+history")
    assert no_delay.observation_space.shape == (10,)


# ---------------------------------------------------------------- batched = single envs
@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
@pytest.mark.parametrize(
    "kwargs",
    [
        {"perturbation": "mild"},
        {"perturbation": "realistic", "observation": "extended+history", "saturation": "priority"},
        {"perturbation": {"delay_steps": 3, "slip": 0.1}, "observation": "extended+history", "action_scale": "unit"},
        {"perturbation": "harsh", "saturation": "scale", "integrator": "exact", "path": "random"},
        {"perturbation": "harsh", "perturbation_scale": 1.5, "saturation": "none"},
    ],
)
def test_lockstep_with_sync_vector_env_under_perturbations(mode, kwargs):
    n, max_steps = 3, 40
    kwargs = {"max_distance": 0.6, **kwargs}
    batched = OMRPathFollowVectorEnv(num_envs=n, max_episode_steps=max_steps, autoreset_mode=mode, **kwargs)
    counts = lockstep(
        batched,
        lambda i: gym.make(ENV_ID, max_episode_steps=max_steps, **kwargs),
        uniform_actions(n, 150, seed=2),  # > NOISE_BLOCK steps: new noise blocks drawn mid-episode too
        seed=21,
        mode=mode,
        keys=("pose", "wheel_speeds_commanded", "wheel_speeds_applied", "action"),
        truth=True,
    )
    assert counts["ends"] >= 2 * n


def test_batched_sub_env_i_is_the_single_env_seeded_seed_plus_i():
    venv = OMRPathFollowVectorEnv(num_envs=3, perturbation="harsh", max_episode_steps=1200)
    obs, _ = venv.reset(seed=40)
    singles = [gym.make(ENV_ID, perturbation="harsh") for _ in range(3)]
    expected = [env.reset(seed=40 + i)[0] for i, env in enumerate(singles)]
    np.testing.assert_allclose(obs, np.stack(expected), rtol=0, atol=1e-12)
    for _ in range(70):
        obs, *_ = venv.step(np.full((3, 1), U[0]))
        expected = [env.step(U)[0] for env in singles]
        np.testing.assert_allclose(obs, np.stack(expected), rtol=0, atol=1e-12)


# ---------------------------------------------------------------- agents do not read the truth
def truth_reads(source: str, filename: str = "<source>") -> list[int]:
    """Lines of ``source`` that read the truth key: ``x["truth"]``, ``x.get("truth")`` or TRUTH_KEY."""
    lines = []
    for node in ast.walk(ast.parse(source, filename=filename)):
        if isinstance(node, ast.Subscript) and _is_truth(node.slice):
            lines.append(node.lineno)
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr in ("get", "pop"):
            if node.args and _is_truth(node.args[0]):
                lines.append(node.lineno)
        elif isinstance(node, ast.Name) and node.id == "TRUTH_KEY":
            lines.append(node.lineno)
        elif isinstance(node, ast.alias) and node.name == "TRUTH_KEY":
            lines.append(getattr(node, "lineno", 0))
    return sorted(lines)


def _is_truth(node: ast.AST) -> bool:
    return isinstance(node, ast.Constant) and node.value == TRUTH_KEY


def test_the_truth_checker_finds_every_kind_of_read():
    source = (
        "from omr_gym.info import TRUTH_KEY\n"
        "def act(info):\n"
        "    a = info['truth']['pose']\n"
        "    b = info.get('truth')\n"
        "    c = info[TRUTH_KEY]\n"
        "    return info['pose'], info.get('s'), 'truth'\n"
    )
    assert truth_reads(source) == [1, 3, 4, 5]
    assert truth_reads("def act(info):\n    return info['tracking_errors']\n") == []


#: The one module of agents/ allowed to read the truth: the oracle MPC (an upper bound for the
#: evaluation, handed each episode's true plant) and the delay-compensated expert (training labels
#: at the true state a command will act from).  Neither is deployable; every other agent must act
#: on what a controller on the robot can measure.
TRUTH_READERS = ("oracle.py",)


@pytest.mark.parametrize("path", sorted((ROOT / "agents").glob("*.py")), ids=lambda p: p.name)
def test_no_agent_reads_the_truth(path):
    reads = truth_reads(path.read_text(), str(path))
    if path.name in TRUTH_READERS:
        assert reads, f"{path.name} is allowed to read info[{TRUTH_KEY!r}] but no longer does: drop the exemption"
    else:
        assert reads == [], f"{path.name} reads info[{TRUTH_KEY!r}]"
