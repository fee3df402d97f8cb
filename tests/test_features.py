"""agents.features: the log-scaled error inputs, in torch and in the NumPy forward pass."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

import omr_gym  # noqa: F401  (registers the env)
from agents.features import ErrorLogFeatures, log_errors
from agents.mlp import forward, ppo_layers, ppo_reference
from agents.policy import PolicyAgent, save_policy


def _ppo(env, **features_kwargs):
    from stable_baselines3 import PPO

    kwargs = {"features_extractor_class": ErrorLogFeatures, "features_extractor_kwargs": features_kwargs}
    return PPO("MlpPolicy", env, n_steps=64, batch_size=64, policy_kwargs={"net_arch": [8], **kwargs}, seed=0)


def test_log_errors_is_linear_below_the_scale_logarithmic_above_and_odd():
    e = np.array([1e-6, 1e-4, 1e-3, 1e-2, 1.0])
    f = log_errors(e, 1e-3, np)
    assert f[0] == pytest.approx(1e-3, rel=1e-3)  # ~ e / scale
    assert f[2] == pytest.approx(np.log(2.0))
    assert f[4] - f[3] == pytest.approx(np.log(1001.0 / 11.0))  # a decade is about log(10) apart
    assert np.all(np.diff(f) > 0)
    np.testing.assert_array_equal(log_errors(-e, 1e-3, np), -f)
    assert log_errors(np.zeros(1), 1e-3, np)[0] == 0.0


def test_the_magnitudes_are_the_signed_features_without_the_sign():
    e = np.array([-0.3, -1e-3, 0.0, 2e-4, 0.05])
    m = log_errors(e, 1e-3, np, magnitude=True)
    np.testing.assert_array_equal(m, np.abs(log_errors(e, 1e-3, np)))
    np.testing.assert_array_equal(m, log_errors(-e, 1e-3, np, magnitude=True))  # even
    assert np.all(m >= 0.0) and m[2] == 0.0


@pytest.mark.parametrize("magnitude", [False, True])
def test_the_torch_and_numpy_formula_agree(magnitude):
    e = np.random.default_rng(0).normal(0.0, 0.1, (5, 3))
    ours = log_errors(e, 2e-3, np, magnitude)
    theirs = log_errors(torch.as_tensor(e), 2e-3, torch, magnitude).numpy()
    np.testing.assert_allclose(ours, theirs, rtol=1e-12)


def test_the_extractor_appends_the_log_of_the_leading_values():
    space = gym.make("OMRPathFollow-v0", observation="extended").observation_space
    extractor = ErrorLogFeatures(space, scale=1e-3, count=2, gain=0.5)
    assert extractor.features_dim == 12
    obs = torch.as_tensor(np.random.default_rng(1).uniform(-0.01, 0.01, (4, 10)), dtype=torch.float32)
    out = extractor(obs)
    assert out.shape == (4, 12)
    torch.testing.assert_close(out[:, :10], obs)
    torch.testing.assert_close(out[:, 10:], 0.5 * torch.sign(obs[:, :2]) * torch.log1p(obs[:, :2].abs() / 1e-3))
    magnitudes = ErrorLogFeatures(space, scale=1e-3, count=2, gain=0.5, magnitude=True)(obs)
    torch.testing.assert_close(magnitudes[:, 10:], 0.5 * torch.log1p(obs[:, :2].abs() / 1e-3))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"scale": 0.0}, "scale must be positive"),
        ({"scale": float("nan")}, "scale must be finite"),
        ({"scale": True}, "scale must be a number"),
        ({"gain": -1.0}, "gain must be positive"),
        ({"count": 0}, "count must be a positive integer"),
        ({"count": 4}, "count must be at most the observation size 3"),
        ({"count": 2.0}, "count must be an integer"),
        ({"magnitude": 1}, "magnitude must be"),
    ],
)
def test_bad_settings_raise_one_line_value_errors(kwargs, match):
    space = gym.make("OMRPathFollow-v0").observation_space
    with pytest.raises(ValueError, match=match):
        ErrorLogFeatures(space, **kwargs)


def test_a_space_that_is_not_a_flat_box_is_refused():
    with pytest.raises(ValueError, match="observation_space must be a 1-D Box"):
        ErrorLogFeatures(gym.spaces.Discrete(3))


@pytest.mark.parametrize(("magnitude", "kind"), [(False, "log_errors"), (True, "log_magnitudes")])
def test_the_numpy_copy_of_a_ppo_with_the_extractor_reproduces_torch(magnitude, kind):
    model = _ppo(gym.make("OMRPathFollow-v0", observation="extended"), scale=1e-3, gain=0.2, magnitude=magnitude)
    layers = ppo_layers(model)
    assert layers[0][2] == kind
    scales = np.array([1.0, 1e-2, 1e-3, 1, 1, 1, 1, 1, 1, 1])  # small errors: where the log matters
    probe = np.random.default_rng(2).uniform(-1.0, 1.0, (16, 10)) * scales
    np.testing.assert_allclose(forward(layers, probe), ppo_reference(model, probe), rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("magnitude", [False, True])
def test_a_saved_policy_with_the_extractor_loads_and_acts_like_the_model(tmp_path, magnitude):
    env = gym.make("OMRPathFollow-v0", observation="extended", action_scale="unit")
    model = _ppo(env, scale=1e-3, magnitude=magnitude)
    path = save_policy(model, tmp_path / "log.zip", "extended", guard=False)
    agent = PolicyAgent.load(path)
    obs, info = env.reset(seed=0)
    expected = (float(model.predict(obs, deterministic=True)[0][0]) + 1.0) * 0.2  # unit action onto [0, 0.4] m/s
    assert agent.act(obs, info) == pytest.approx(expected, abs=1e-5)
