"""The shipped rl-zoo3 recipes as Stable-Baselines3 objects, without rl-zoo3.

A recipe is an rl-zoo3 hyperparameter file (``omr_gym/hyperparams/<name>.yml``, keyed by
``OMRPathFollow-v0``).  :func:`sb3` reads it as rl-zoo3 2.9's ``ExperimentManager`` does and
returns a :class:`Recipe`: the model's keyword arguments (schedules as callables,
``policy_kwargs`` with real classes, action noise), the budget, the number of envs, the
normalisation and the env wrappers, and :meth:`Recipe.make_env`, which builds the training
env rl-zoo3 would build::

    from stable_baselines3 import PPO
    from omr_gym.hyperparams import sb3

    recipe = sb3("ppo")
    model = PPO(env=recipe.make_env(seed=0), seed=0, **recipe.model_kwargs)
    model.learn(recipe.n_timesteps)

The values are read from the YAML file, never copied here (the file is what rl-zoo3 reads
too).  What rl-zoo3 does with each key, and so what :func:`sb3` does:

- ``env_kwargs``, ``n_envs``, ``n_timesteps``: the env's keyword arguments (for
  ``gym.make``, so ``max_episode_steps`` is the time limit), the number of envs, the budget.
- ``learning_rate``, ``clip_range``, ``clip_range_vf``, ``delta_std``: ``"lin_<x>"`` is a
  linear decay from x to 0 over the budget (``progress_remaining * x``), a number a constant
  (a negative number is left as it is).
- ``normalize``: ``True``, a dict or a string of Python (``"{'norm_obs': False, ...}"``) are
  ``VecNormalize``'s keyword arguments, with the algorithm's ``gamma`` when the recipe has one.
- ``policy_kwargs``, ``replay_buffer_class``, ``replay_buffer_kwargs``: a string is Python,
  evaluated with ``nn`` (``torch.nn``), ``th`` (``torch``) and ``importlib`` in scope (rl-zoo3's
  module imports all three; ``importlib.import_module('agents.features').ErrorLogFeatures``
  names a class outside torch).
- ``env_wrapper``, ``vec_env_wrapper``: a dotted class name, ``{name: kwargs}``, or a list of
  those, applied in order (each env, then the vectorised env).
- ``noise_type`` (``normal``, ``ornstein-uhlenbeck``), ``noise_std``: the ``action_noise``.
- ``train_freq`` as a list becomes a tuple; ``policy`` with a dot is imported; every other key
  goes to the model's constructor as it is.

rl-zoo3's ``frame_stack``, ``callback`` and ``monitor_kwargs`` are refused: no recipe of this
env needs them.  ``tests/test_recipes.py`` compares :func:`sb3` with rl-zoo3's own reading of
every shipped file.
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from omr_gym import ENV_ID
from omr_gym.validation import boolean, positive_int

__all__ = ["ALGORITHMS", "LinearDecay", "Recipe", "algorithm", "entry", "recipe", "recipes", "sb3"]

#: rl-zoo3's algorithm names that Stable-Baselines3 itself provides, with their class names.
ALGORITHMS: dict[str, str] = {"a2c": "A2C", "ddpg": "DDPG", "dqn": "DQN", "ppo": "PPO", "sac": "SAC", "td3": "TD3"}
#: Keys whose value is a schedule: ``"lin_<x>"`` or a number (rl-zoo3's ``_preprocess_schedules``).
SCHEDULE_KEYS = ("learning_rate", "clip_range", "clip_range_vf", "delta_std")
#: Keys whose string value is Python, evaluated (rl-zoo3's ``_preprocess_hyperparams``).
PYTHON_KEYS = ("policy_kwargs", "replay_buffer_class", "replay_buffer_kwargs")
#: rl-zoo3 keys that no recipe of this env uses and :func:`sb3` does not support.
UNSUPPORTED_KEYS = ("frame_stack", "callback", "monitor_kwargs")
#: Action-noise types (rl-zoo3's ``noise_type``) and their SB3 classes.
NOISE_TYPES: dict[str, str] = {"normal": "NormalActionNoise", "ornstein-uhlenbeck": "OrnsteinUhlenbeckActionNoise"}

#: A wrapper as a recipe names it, resolved: (class, keyword arguments).
Wrapper = tuple[Any, dict[str, Any]]


def recipes() -> list[str]:
    """The names of the shipped recipes (their file names without ``.yml``), sorted."""
    return sorted(p.stem for p in Path(__file__).parent.glob("*.yml"))


def recipe(algo: str) -> Path:
    """The path of the shipped rl-zoo3 hyperparameter file ``algo`` (``"ppo"``, ``"sac"``, ``"ppo_guarded"``, ...).

    Args:
        algo: A recipe name, one of :func:`recipes` (case-insensitive).

    Returns:
        The YAML file, for rl-zoo3's ``--conf-file``.

    Raises:
        ValueError: No shipped recipe of that name (the message lists the shipped ones).
    """
    path = Path(__file__).with_name(f"{str(algo).lower()}.yml")
    if not path.is_file():
        raise ValueError(f"no shipped recipe for {algo!r}; shipped: {', '.join(recipes()) or 'none'}")
    return path


def _recipe_file(name: str | os.PathLike[str]) -> Path:
    """A shipped recipe's file, or ``name`` itself when it is a path to a YAML file."""
    if isinstance(name, os.PathLike) or str(name).endswith((".yml", ".yaml")):
        path = Path(name)
        if not path.is_file():
            raise ValueError(f"recipe file {str(path)!r} does not exist")
        return path
    if not isinstance(name, str):
        raise ValueError(f"recipe must be a recipe name ({', '.join(recipes())}) or a YAML file, got {name!r}")
    return recipe(name)


def algorithm(name: str | os.PathLike[str]) -> str:
    """The algorithm a recipe trains, rl-zoo3's ``--algo``: its name up to the first ``_``.

    Args:
        name: A shipped recipe's name (:func:`recipes`: ``"ppo"``, ``"ppo_guarded"``, ...) or
            the path of an rl-zoo3 YAML file named so.

    Returns:
        A key of :data:`ALGORITHMS` (``"ppo"``, ``"sac"``, ``"td3"``, ...).

    Raises:
        ValueError: No such recipe, or a name whose first word is no algorithm.
    """
    return _algorithm(_recipe_file(name).stem, explicit=False)


def entry(name: str | os.PathLike[str]) -> dict[str, Any]:
    """A recipe's ``OMRPathFollow-v0`` entry as the YAML file holds it (nothing evaluated).

    Args:
        name: A shipped recipe's name (:func:`recipes`) or the path of an rl-zoo3 YAML file.

    Returns:
        The hyperparameters, a new dict (strings such as ``policy_kwargs`` not yet evaluated).

    Raises:
        ValueError: No such recipe, or a file without an ``OMRPathFollow-v0`` entry.
    """
    import yaml  # PyYAML: only the recipe files are YAML

    path = _recipe_file(name)
    data = yaml.safe_load(path.read_text())
    if not isinstance(data, dict) or not isinstance(data.get(ENV_ID), dict):
        raise ValueError(f"recipe file {str(path)!r} has no {ENV_ID} entry")
    return dict(data[ENV_ID])


@dataclass(frozen=True)
class Recipe:
    """A shipped rl-zoo3 recipe, read for Stable-Baselines3 (module docstring: how each key is read).

    Attributes:
        name: The recipe's name (its file name without ``.yml``).
        algo: rl-zoo3's algorithm name (``"ppo"``, ``"sac"``, ``"td3"``, ...).
        file: The YAML file it was read from.
        env_kwargs: The env's keyword arguments, for ``gym.make("OMRPathFollow-v0", **env_kwargs)``
            (``max_episode_steps`` is the time limit, in steps).
        n_envs: The number of envs trained on at once.
        n_timesteps: The budget, in env steps (``model.learn(n_timesteps)``).
        hyperparams: The recipe's other keys, as the file holds them: the source of
            :attr:`model_kwargs`.
        normalize: ``VecNormalize``'s keyword arguments, or None for no normalisation.
        env_wrappers: The wrappers of each env, applied in order: (class, keyword arguments).
        vec_env_wrappers: The wrappers of the vectorised env, applied in order, before ``VecNormalize``.
    """

    name: str
    algo: str
    file: Path
    env_kwargs: Mapping[str, Any]
    n_envs: int
    n_timesteps: int
    hyperparams: Mapping[str, Any]
    normalize: Mapping[str, Any] | None
    env_wrappers: tuple[Wrapper, ...]
    vec_env_wrappers: tuple[Wrapper, ...]

    @property
    def algorithm(self) -> Any:
        """The Stable-Baselines3 class of :attr:`algo` (``stable_baselines3.PPO``, ...)."""
        sb3_module = importlib.import_module("stable_baselines3")
        return getattr(sb3_module, ALGORITHMS[self.algo])

    @property
    def model_kwargs(self) -> dict[str, Any]:
        """The algorithm's keyword arguments, ``policy`` included (all but ``env`` and ``seed``).

        A new dict, with new schedule and noise objects, at every access.
        """
        return _model_kwargs(self.hyperparams, self.env_kwargs)

    def make_env(self, seed: int | None = None, batched: bool = False) -> Any:
        """The training env: :attr:`n_envs` envs of :attr:`env_kwargs`, wrapped as rl-zoo3 wraps them.

        By default rl-zoo3's own construction: SB3's ``make_vec_env`` (a ``DummyVecEnv`` of
        ``gym.make`` envs, each in ``Monitor`` and then the recipe's ``env_wrapper``), the
        ``vec_env_wrapper``, then ``VecNormalize``.  With ``batched=True`` the envs are one
        batched env (:class:`omr_gym.vector_env.OMRPathFollowVectorEnv`) through
        :class:`omr_gym.sb3.SB3VecEnv`, which steps as that ``DummyVecEnv`` does (the same
        observations, rewards and episode ends, to float32 rounding), with the env wrapper
        ``omr_gym.guard.WheelLimitGuard`` as :class:`omr_gym.sb3.SB3WheelLimitGuard`.  The
        batched env is the faster one when every sub-env follows one fixed path; on a path
        choice or random curves (the shipped recipes) each sub-env is its own group and the
        ``DummyVecEnv`` is faster (docs/benchmarks.md, "The README's training snippet").

        Args:
            seed: The envs' seed (sub-env i: ``seed + i``), or None for unseeded resets.
            batched: Step the envs in one batched env.

        Returns:
            The SB3 ``VecEnv``.

        Raises:
            ValueError: ``batched=True`` with an env wrapper that has no batched equivalent.
        """
        from stable_baselines3.common.vec_env import VecNormalize  # SB3: only training needs it

        env: Any
        if boolean("batched", batched):
            from omr_gym.sb3 import SB3VecEnv  # SB3 and torch: only training needs them
            from omr_gym.vector_env import OMRPathFollowVectorEnv

            wrappers = _batched_wrappers(self.env_wrappers)
            env = SB3VecEnv(OMRPathFollowVectorEnv(num_envs=self.n_envs, autoreset_mode="same-step", **self.env_kwargs))
            env.seed(seed)
            for wrapper in wrappers:
                env = wrapper(env)
        else:
            from stable_baselines3.common.env_util import make_vec_env  # SB3: only training needs it

            env = make_vec_env(
                ENV_ID, self.n_envs, seed, env_kwargs=dict(self.env_kwargs), wrapper_class=self._wrap_env
            )
        for cls, kwargs in self.vec_env_wrappers:
            env = cls(env, **kwargs)
        if self.normalize is not None:
            env = VecNormalize(env, **self.normalize)
        return env

    def _wrap_env(self, env: Any) -> Any:
        """One ``gym.make`` env wrapped in the recipe's ``env_wrapper`` classes, in order."""
        for cls, kwargs in self.env_wrappers:
            env = cls(env, **kwargs)
        return env


def sb3(name: str | os.PathLike[str], algo: str | None = None) -> Recipe:
    """A recipe read for Stable-Baselines3, as rl-zoo3 reads it (the module docstring says how).

    Args:
        name: A shipped recipe's name, one of :func:`recipes` (``"ppo"``, ``"sac"``,
            ``"ppo_guarded"``, ...), or the path of an rl-zoo3 YAML file with an ``OMRPathFollow-v0``
            entry.
        algo: rl-zoo3's ``--algo`` (a key of :data:`ALGORITHMS`); default the name's first
            word (``"ppo_limit"`` -> ``"ppo"``).

    Returns:
        The :class:`Recipe`.

    Raises:
        ValueError: An unknown recipe (the message lists the shipped ones) or algorithm, or a
            recipe value rl-zoo3 would not read (the message names the key).
    """
    file = _recipe_file(name)
    hyperparams = entry(file)
    algorithm = _algorithm(file.stem if algo is None else algo, explicit=algo is not None)
    for key in UNSUPPORTED_KEYS:
        if key in hyperparams:
            raise ValueError(f"recipe {file.stem!r}: {key!r} is not supported outside rl-zoo3")
    env_kwargs = hyperparams.pop("env_kwargs", None) or {}
    if not isinstance(env_kwargs, dict):
        raise ValueError(f"recipe {file.stem!r}: env_kwargs must be a mapping, got {env_kwargs!r}")
    n_envs = positive_int("n_envs", hyperparams.pop("n_envs", 1))
    if "n_timesteps" not in hyperparams:
        raise ValueError(f"recipe {file.stem!r} has no n_timesteps")
    n_timesteps = positive_int("n_timesteps", int(hyperparams.pop("n_timesteps")))
    normalize = _normalize(hyperparams.pop("normalize", False), hyperparams)
    env_wrappers = _wrappers("env_wrapper", hyperparams.pop("env_wrapper", None))
    vec_env_wrappers = _wrappers("vec_env_wrapper", hyperparams.pop("vec_env_wrapper", None))
    _model_kwargs(hyperparams, env_kwargs)  # evaluates every value once, so that a bad one raises here
    return Recipe(
        name=file.stem,
        algo=algorithm,
        file=file,
        env_kwargs=env_kwargs,
        n_envs=n_envs,
        n_timesteps=n_timesteps,
        hyperparams=hyperparams,
        normalize=normalize,
        env_wrappers=env_wrappers,
        vec_env_wrappers=vec_env_wrappers,
    )


def _algorithm(name: str, explicit: bool) -> str:
    """rl-zoo3's algorithm name: ``name`` itself (explicit) or the first word of a recipe's name."""
    algo = str(name).lower() if explicit else str(name).lower().replace("-", "_").split("_")[0]
    if algo not in ALGORITHMS:
        what = "algo" if explicit else f"the algorithm of recipe {name!r} (its name's first word)"
        raise ValueError(f"unknown {what} {algo!r}; valid choices: {', '.join(ALGORITHMS)}")
    return algo


def _python(key: str, text: str) -> Any:
    """A recipe's Python string evaluated as rl-zoo3 evaluates it, with ``nn``, ``th`` and ``importlib`` in scope."""
    import torch  # torch: policy_kwargs name its classes (nn.Tanh, th.optim.Adam)
    from torch import nn

    scope = {"nn": nn, "th": torch, "torch": torch, "importlib": importlib, "dict": dict, "list": list, "tuple": tuple}
    try:
        return eval(text, {"__builtins__": {}}, scope)
    except Exception as error:
        raise ValueError(f"{key} {text!r} is not valid Python with nn, th and importlib in scope: {error}") from None


class LinearDecay:
    """rl-zoo3's ``lin_<x>`` schedule: ``progress_remaining * x``, from x at the start to 0 at the end.

    SB3 calls a schedule with the progress remaining (1 at the start of ``learn``, 0 at the
    end of the budget).  Written as rl-zoo3's ``SimpleLinearSchedule`` computes it, so that the
    values are the same to the last bit (SB3's ``LinearSchedule(x, 0, 1)`` differs by an ulp).

    Args:
        initial: The value at the start, x.
    """

    def __init__(self, initial: float) -> None:
        self.initial = float(initial)

    def __call__(self, progress_remaining: float) -> float:
        """The value at ``progress_remaining`` (1 at the start of training, 0 at the end)."""
        return progress_remaining * self.initial

    def __repr__(self) -> str:
        return f"LinearDecay({self.initial!r})"


def _schedule(key: str, value: Any) -> Any:
    """A schedule key's value as SB3 takes it (rl-zoo3's ``_preprocess_schedules``)."""
    from stable_baselines3.common.utils import ConstantSchedule  # SB3: only training needs it

    if isinstance(value, str):
        prefix, _, number = value.partition("_")
        try:
            initial = float(number)
        except ValueError:
            initial = None
        if prefix != "lin" or initial is None:
            raise ValueError(f"{key} must be a number or 'lin_<initial value>', got {value!r}")
        return LinearDecay(initial)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{key} must be a number or 'lin_<initial value>', got {value!r}")
    return value if value < 0 else ConstantSchedule(float(value))


def _model_kwargs(hyperparams: Mapping[str, Any], env_kwargs: Mapping[str, Any]) -> dict[str, Any]:
    """The algorithm's keyword arguments from the recipe's remaining keys (new objects each call)."""
    out = dict(hyperparams)
    for key in SCHEDULE_KEYS:
        if key in out:
            out[key] = _schedule(key, out[key])
    if isinstance(out.get("train_freq"), list):
        out["train_freq"] = tuple(out["train_freq"])
    for key in PYTHON_KEYS:
        if isinstance(out.get(key), str):
            out[key] = _python(key, out[key])
    if isinstance(out.get("policy"), str) and "." in out["policy"]:
        out["policy"] = _import("policy", out["policy"])
    if "noise_type" in out:
        out["action_noise"] = _action_noise(out.pop("noise_type"), out.pop("noise_std", None), _n_actions(env_kwargs))
    return out


def _action_noise(noise_type: Any, noise_std: Any, n_actions: int) -> Any:
    """rl-zoo3's action noise: ``noise_type`` with standard deviation ``noise_std`` on each action."""
    import numpy as np
    from stable_baselines3.common import noise  # SB3: only training needs it

    kind = str(noise_type).strip()
    names = [name for key, name in NOISE_TYPES.items() if key in kind]  # rl-zoo3 tests "normal" in noise_type
    if not names:
        raise ValueError(f"unknown noise_type {noise_type!r}; valid choices: {', '.join(NOISE_TYPES)}")
    if isinstance(noise_std, bool) or not isinstance(noise_std, (int, float)):
        raise ValueError(f"noise_std must be a number, got {noise_std!r}")
    return getattr(noise, names[0])(mean=np.zeros(n_actions), sigma=float(noise_std) * np.ones(n_actions))


def _n_actions(env_kwargs: Mapping[str, Any]) -> int:
    """The size of the env's action (for the action noise), from an env of ``env_kwargs``."""
    import gymnasium as gym

    env = gym.make(ENV_ID, **env_kwargs)
    try:
        return int(env.action_space.shape[0])  # type: ignore[index]
    finally:
        env.close()


def _normalize(value: Any, hyperparams: Mapping[str, Any]) -> dict[str, Any] | None:
    """``VecNormalize``'s keyword arguments (rl-zoo3's ``_preprocess_normalization``), None for none."""
    if isinstance(value, str):
        value = _python("normalize", value)
    if value is False or value is None:
        return None
    if value is True:
        value = {}
    if not isinstance(value, dict):
        raise ValueError(f"normalize must be a boolean, a dict or a string of one, got {value!r}")
    kwargs = dict(value)
    if "gamma" in hyperparams:  # rl-zoo3 discounts the normalised return with the algorithm's gamma
        kwargs["gamma"] = hyperparams["gamma"]
    return kwargs


def _import(key: str, dotted: str) -> Any:
    """The object ``module.name`` names (``omr_gym.guard.WheelLimitGuard``)."""
    module, _, attribute = dotted.rpartition(".")
    try:
        return getattr(importlib.import_module(module), attribute)
    except (ImportError, AttributeError, ValueError):
        raise ValueError(f"{key} {dotted!r} does not name an importable class") from None


def _wrappers(key: str, value: Any) -> tuple[Wrapper, ...]:
    """rl-zoo3's ``env_wrapper`` / ``vec_env_wrapper``: a name, ``{name: kwargs}`` or a list of them."""
    if value is None:
        return ()
    out = []
    for item in value if isinstance(value, list) else [value]:
        kwargs: Any = {}
        if isinstance(item, dict):
            if len(item) != 1:
                raise ValueError(f"{key} entries must be a class name or {{name: kwargs}}, got {item!r}")
            item, kwargs = next(iter(item.items()))
        if not isinstance(item, str) or not isinstance(kwargs, dict):
            raise ValueError(f"{key} entries must be a class name or {{name: kwargs}}, got {item!r}")
        out.append((_import(key, item), dict(kwargs)))
    return tuple(out)


def _batched_wrappers(wrappers: Sequence[Wrapper]) -> list[Callable[[Any], Any]]:
    """The batched-env equivalents of a recipe's env wrappers (``WheelLimitGuard``: ``SB3WheelLimitGuard``)."""
    from omr_gym.guard import WheelLimitGuard
    from omr_gym.sb3 import SB3WheelLimitGuard  # SB3 and torch: only training needs them

    equivalents = {WheelLimitGuard: SB3WheelLimitGuard}
    for cls, kwargs in wrappers:
        if cls not in equivalents or kwargs:
            raise ValueError(
                f"batched=True: env_wrapper {cls.__name__} has no batched equivalent (only WheelLimitGuard has); "
                "use batched=False"
            )
    return [equivalents[cls] for cls, _ in wrappers]
