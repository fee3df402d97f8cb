"""rl-zoo3 on ``OMRPathFollow-v0``: entry points, the recipes as rl-zoo3 reads them, loading its runs.

The shipped recipes are ``omr_gym/hyperparams/*.yml`` (:func:`omr_gym.hyperparams.recipes`: ``ppo``, ``sac``,
``ppo_guarded``, ``sac_guarded``; :func:`omr_gym.hyperparams.recipe`).
rl-zoo3's ``train`` and ``enjoy`` take ``--gym-packages omr_gym``, which imports the package
and so registers the env; its ``record_video`` script has no such flag, so::

    python -m harness.zoo record-video --algo sac --env OMRPathFollow-v0 -f logs -n 1200

imports ``omr_gym`` and then runs rl-zoo3's ``record_video`` with the remaining arguments
and the run's saved ``env_kwargs`` (rl-zoo3's record_video reads only ``--env-kwargs`` from
the command, not the recipe's, and would build the default env).  ``train`` and ``enjoy``
are passed through the same way, so ``--gym-packages`` becomes optional there.
``python -m harness.zoo`` with no arguments prints this help.

rl-zoo3's ``enjoy`` builds the env with ``render_mode="human"`` and renders every step unless
given ``--no-render``; on a machine without a display each frame is still drawn off-screen
(minutes for 1200 steps).  ``python -m harness.zoo enjoy`` adds
``--no-render`` where there is no display (``DISPLAY`` / ``WAYLAND_DISPLAY`` unset).

``--env omr_gym:OMRPathFollow-v0`` (Gymnasium's "module:id" form, which ``gym.make``
accepts) fails in rl-zoo3: its ``train`` looks the id up in ``gym.envs.registry`` as given,
before anything imports ``omr_gym``, and the registry's key is ``OMRPathFollow-v0``; the
recipe files are keyed by that plain id too.  Use ``--env OMRPathFollow-v0 --gym-packages
omr_gym``.

rl-zoo3 2.9 builds its evaluation env (``--eval-freq`` during training, every trial of
``-optimize``) from the command line's ``--env-kwargs`` only, not from the recipe's
``env_kwargs``: without ``--eval-env-kwargs`` it evaluates on the default env (3 errors,
actions in m/s), and the policy, trained on the recipe's 10-value observation, fails there
("Unexpected observation shape").  Pass the recipe's env_kwargs again,
``--eval-env-kwargs action_scale:"'unit'" observation:"'extended'"
path:"['eight','circle','random']" max_episode_steps:300``
(:func:`eval_env_kwargs_args` writes them); ``python -m harness.zoo train`` adds them when
the command has a ``--conf-file`` and no ``--eval-env-kwargs``.

Tuning objective.  ``-optimize`` maximises rl-zoo3's ``TrialEvalCallback``'s last mean
evaluation return: the deterministic policy's mean return over ``--eval-episodes`` episodes of
the evaluation env (the recipe's ``env_kwargs``, random starts on random curves), evaluated
``--n-evaluations`` times during the trial's ``-n`` steps, the last value being the trial's.
The return is minus the episode cost (the paper's stage costs summed over at most 1200
steps), so the study maximises minus the cost; the reward is never normalised in the
evaluation env.  The search space is rl-zoo3's built-in sampler of the algorithm
(``rl_zoo3.hyperparams_opt.HYPERPARAMS_SAMPLER``); docs/tuning.md lists what each samples.
"""

from __future__ import annotations

import os
import runpy
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from omr_gym import ENV_ID
from omr_gym.render import _display_available

__all__ = [
    "ENTRY_POINTS",
    "ObservationNormalizedAgent",
    "eval_env_kwargs_args",
    "feasible_speed_reading",
    "load_agent",
    "main",
    "recipe_hyperparams",
    "run_directory",
    "trains_behind_guard",
    "untrained_model",
]

#: The rl-zoo3 scripts :func:`main` runs, by subcommand.
ENTRY_POINTS: dict[str, str] = {
    "train": "rl_zoo3.train",
    "enjoy": "rl_zoo3.enjoy",
    "record-video": "rl_zoo3.record_video",
}


def recipe_hyperparams(algo: str) -> dict[str, Any]:
    """The shipped recipe of ``algo`` for ``OMRPathFollow-v0``, as the YAML file holds it.

    Args:
        algo: The recipe's name, any of :func:`omr_gym.hyperparams.recipes`: ``"ppo"``, ``"sac"``
            or ``<algorithm>_<variant>`` (``"ppo_guarded"``).

    Returns:
        The hyperparameters (strings such as ``policy_kwargs`` not yet evaluated;
        :func:`omr_gym.hyperparams.sb3` evaluates them as rl-zoo3 does).

    Raises:
        ValueError: No recipe for ``algo``, or one without an ``OMRPathFollow-v0`` entry.
    """
    from omr_gym.hyperparams import entry

    return entry(algo)


def eval_env_kwargs_args(algo: str) -> list[str]:
    """``["--eval-env-kwargs", "key:repr(value)", ...]``: the recipe's env_kwargs for rl-zoo3's eval env.

    Args:
        algo: The recipe's name (:func:`recipe_hyperparams`).

    Returns:
        The arguments to append to an ``rl_zoo3.train`` command (the module docstring says why).
    """
    kwargs = recipe_hyperparams(algo).get("env_kwargs") or {}
    return ["--eval-env-kwargs", *(f"{key}:{value!r}" for key, value in kwargs.items())] if kwargs else []


def _wrappers(wrappers: Any) -> list[tuple[Any, dict[str, Any]]]:
    """(class, keyword arguments) of each wrapper of an rl-zoo3 ``env_wrapper`` value.

    The value is an import path, a list of them, or of one-key dicts ``{path: kwargs}``.
    """
    import importlib

    entries = wrappers if isinstance(wrappers, list) else [wrappers] if wrappers else []
    out = []
    for entry in entries:
        key, kwargs = next(iter(entry.items())) if isinstance(entry, dict) else (entry, None)
        module, _, name = str(key).rpartition(".")
        out.append((getattr(importlib.import_module(module), name), dict(kwargs or {})))
    return out


def _wrapper_kwargs(wrappers: Any, base: type) -> dict[str, Any] | None:
    """The keyword arguments of the first wrapper that is ``base`` (or a subclass), or None."""
    for cls, kwargs in _wrappers(wrappers):
        if isinstance(cls, type) and issubclass(cls, base):
            return kwargs
    return None


def _has_wrapper(wrappers: Any, base: type) -> bool:
    return _wrapper_kwargs(wrappers, base) is not None


def feasible_speed_reading(model: str | os.PathLike[str]) -> dict[str, Any] | None:
    """How an rl-zoo3 run trained behind :class:`omr_gym.guard.FeasibleSpeedAction` reads its action, or None.

    rl-zoo3 saves the run's settings beside its zips (``<run>/OMRPathFollow-v0/config.yml``);
    the run trained so when the saved ``env_wrapper`` holds that wrapper.  The result is the
    keyword arguments of :class:`omr_gym.guard.FeasibleSpeedAgent` that act as the training
    env did: the wrapper's ``centre`` and the training env's ``u_ref``.  A zip outside an
    rl-zoo3 run folder says nothing (None).
    """
    path = Path(model)
    config = (path if path.is_dir() else path.parent) / ENV_ID / "config.yml"
    if not config.is_file():
        return None
    import yaml  # PyYAML: only rl-zoo3's files are YAML

    from omr_gym.config import make_config
    from omr_gym.guard import FeasibleSpeedAction

    saved = dict(yaml.load(config.read_text(), Loader=yaml.UnsafeLoader))
    kwargs = _wrapper_kwargs(saved.get("env_wrapper"), FeasibleSpeedAction)
    if kwargs is None:
        return None
    env_kwargs = saved.get("env_kwargs") or {}
    u_ref = make_config(**{k: v for k, v in env_kwargs.items() if k == "u_ref"}).u_ref
    return {"centre": kwargs.get("centre", "half"), "u_ref": u_ref}


def trains_behind_guard(algo: str) -> bool:
    """Whether the recipe trains behind the wheel-limit guard (its ``env_wrapper`` holds it).

    rl-zoo3's ``env_wrapper`` is a wrapper's import path, a list of them, or of one-key dicts
    ``{path: kwargs}``; the recipe trains behind the guard when one of them is
    :class:`omr_gym.guard.WheelLimitGuard` (or a subclass).  Such a policy has learned what
    the guarded robot does, so it is evaluated behind the same guard
    (``load_agent(..., guard=True)``).  A recipe behind
    :class:`omr_gym.guard.FeasibleSpeedAction` keeps the limit by its action space;
    :func:`load_agent` reads that from the run itself.

    Args:
        algo: The recipe's name (:func:`recipe_hyperparams`).

    Returns:
        True if the recipe's envs are wrapped in the guard.
    """
    from omr_gym.guard import WheelLimitGuard

    return _has_wrapper(recipe_hyperparams(algo).get("env_wrapper"), WheelLimitGuard)


def _conf_env_kwargs(conf_file: str) -> dict[str, Any]:
    from omr_gym.hyperparams import entry

    try:
        return dict(entry(Path(conf_file)).get("env_kwargs") or {})
    except ValueError:  # no such file or no OMRPathFollow-v0 entry: rl-zoo3 says so itself
        return {}


def untrained_model(
    algo: str,
    seed: int = 0,
    log_folder: str | os.PathLike[str] | None = None,
    hyperparams: Mapping[str, Any] | None = None,
) -> Any:
    """The model rl-zoo3 would start training from with the shipped recipe, before any step.

    It is built by rl-zoo3's own ``ExperimentManager`` from the shipped file (its parsing of
    ``policy_kwargs``, ``normalize``, ``noise_type`` and ``env_kwargs``), as ``rl_zoo3.train``
    builds it.

    Args:
        algo: The recipe's name (:func:`recipe_hyperparams`).
        seed: The seed passed as ``--seed``.
        log_folder: rl-zoo3's ``-f`` (it writes its config there); a temporary folder if None.
        hyperparams: Overrides of the recipe's entries, as rl-zoo3's ``-params`` (or a tuning
            trial's converted parameters, ``ExperimentManager.load_trial``).

    Returns:
        The SB3 model, with its (possibly VecNormalize-wrapped) training env.
    """
    import argparse
    import tempfile

    from rl_zoo3.exp_manager import ExperimentManager

    from omr_gym.hyperparams import algorithm, recipe

    folder = str(log_folder) if log_folder is not None else tempfile.mkdtemp(prefix="omr-zoo-")
    manager = ExperimentManager(
        argparse.Namespace(),
        algorithm(algo),
        ENV_ID,
        folder,
        eval_freq=-1,
        hyperparams=dict(hyperparams) if hyperparams is not None else None,
        seed=seed,
        device="cpu",
        config=str(recipe(algo)),
        verbose=0,
    )
    result = manager.setup_experiment()
    if result is None:  # only with -optimize
        raise RuntimeError("rl-zoo3 built no model")
    return result[0]


def run_directory(log_folder: str | os.PathLike[str], algo: str, exp_id: int = 0) -> Path:
    """The folder of an rl-zoo3 run: ``<log_folder>/<algo>/OMRPathFollow-v0_<id>``.

    Args:
        log_folder: rl-zoo3's ``-f`` (default ``logs``).
        algo: The algorithm.
        exp_id: The run's number; 0 for the latest, as rl-zoo3's ``--exp-id``.

    Returns:
        The folder.

    Raises:
        FileNotFoundError: No such run.
    """
    root = Path(log_folder) / algo
    runs = sorted(
        (int(p.name.rsplit("_", 1)[1]), p) for p in root.glob(f"{ENV_ID}_*") if p.name.rsplit("_", 1)[1].isdigit()
    )
    if exp_id == 0 and runs:
        return runs[-1][1]
    for number, path in runs:
        if number == exp_id:
            return path
    raise FileNotFoundError(f"no rl-zoo3 run {algo}/{ENV_ID}_{exp_id or '*'} under {log_folder}")


def load_agent(model: str | os.PathLike[str], guard: bool = False, u_max: float | None = None) -> Any:
    """A :class:`agents.policy.PolicyAgent` for an rl-zoo3 model zip or run folder.

    The observation variant is read from the run's saved ``env_kwargs``
    (``<run>/OMRPathFollow-v0/config.yml``), else from the policy's observation size.  A run
    that normalised observations (``normalize`` with ``norm_obs``) gives an
    :class:`ObservationNormalizedAgent` with the statistics rl-zoo3 saved at the end of the
    training (``<run>/OMRPathFollow-v0/vecnormalize.pkl``), for the run's final model only:
    rl-zoo3 keeps no statistics of a checkpoint's or of ``best_model.zip``'s time.  Reward
    normalisation only shapes training and is ignored.  A run trained behind
    :class:`omr_gym.guard.FeasibleSpeedAction` (its saved ``env_wrapper``) gives a
    :class:`omr_gym.guard.FeasibleSpeedAgent`, which reads the policy's action relative to
    the feasible speed as the training env did (within the limit by construction; ``guard``
    then wraps it in :class:`omr_gym.guard.GuardedAgent`, which changes nothing).

    Args:
        model: A zip (the run's ``OMRPathFollow-v0.zip``, ``best_model.zip`` or a checkpoint
            ``rl_model_<n>_steps.zip``) or a run folder (its final model).
        guard: Act through the wheel-limit guard (off: the raw network).
        u_max: The env's u_max in m/s (default the env's default, 0.4).

    Returns:
        The agent; evaluate it with :func:`omr_gym.rollout` on an env of its observation.

    Raises:
        FileNotFoundError: No model there.
        ValueError: A checkpoint of a run that normalised observations, or a model that does
            not fit the env.
    """
    import yaml  # PyYAML: only rl-zoo3's files are YAML

    from agents.loading import OBSERVATION_SIZES
    from agents.policy import PolicyAgent

    path = Path(model)
    run = path if path.is_dir() else path.parent
    if path.is_dir():
        path = path / f"{ENV_ID}.zip"
    observation = None
    feasible = feasible_speed_reading(run)
    config = run / ENV_ID / "config.yml"
    if config.is_file():
        saved = dict(yaml.load(config.read_text(), Loader=yaml.UnsafeLoader))
        kwargs = saved.get("env_kwargs") or {}
        observation = kwargs.get("observation", "errors")
        normalize = saved.get("normalize", False)
        if isinstance(normalize, str):
            normalize = eval(normalize)
        normalized = normalize is True or (isinstance(normalize, dict) and normalize.get("norm_obs", True))
    else:
        normalized = False
    if observation not in (None, *OBSERVATION_SIZES):
        raise ValueError(f"{config}: unknown observation {observation!r}")
    if normalized and path.name != f"{ENV_ID}.zip":
        raise ValueError(
            f"{path}: the run normalised observations (VecNormalize) and rl-zoo3 saved their statistics "
            f"for its final model {ENV_ID}.zip only"
        )
    # A policy trained behind FeasibleSpeedAction acts on the feasible speed (its actions keep
    # the limit by construction); the guard, asked for, goes outside that mapping.
    agent: Any = PolicyAgent.load(
        path, guard=guard and feasible is None, observation=observation or _observation_of(path), u_max=u_max
    )
    if normalized:
        agent = ObservationNormalizedAgent.load(agent, run / ENV_ID / "vecnormalize.pkl")
    if feasible is not None:
        from omr_gym.guard import FeasibleSpeedAgent, GuardedAgent

        agent = FeasibleSpeedAgent(agent, agent.u_max, **feasible)
        agent = GuardedAgent(agent) if guard else agent
    return agent


class ObservationNormalizedAgent:
    """A policy trained on VecNormalize's normalised observations, acting on the env's raw ones.

    :meth:`act` gives the policy ``clip((obs - mean) / sqrt(var + epsilon), -clip_obs,
    clip_obs)`` as float32, VecNormalize's own transformation with the statistics frozen;
    every other attribute (``env_observation``, ``guard``, ...) is the policy's.

    Args:
        agent: The policy (:class:`agents.policy.PolicyAgent`).
        mean: The observation's running mean, one value per entry.
        var: Its running variance.
        clip_obs: VecNormalize's ``clip_obs``.
        epsilon: VecNormalize's ``epsilon``.
    """

    def __init__(self, agent: Any, mean: Any, var: Any, clip_obs: float, epsilon: float) -> None:
        import numpy as np

        self.agent = agent
        self.mean = np.asarray(mean, dtype=float)
        self.scale = np.sqrt(np.asarray(var, dtype=float) + epsilon)
        self.clip_obs = float(clip_obs)

    @classmethod
    def load(cls, agent: Any, statistics: str | os.PathLike[str]) -> ObservationNormalizedAgent:
        """``agent`` behind the statistics of a ``vecnormalize.pkl`` (rl-zoo3 saves it beside ``config.yml``).

        Raises:
            ValueError: No such file.
        """
        import pickle

        path = Path(statistics)
        if not path.is_file():
            raise ValueError(f"{path}: no VecNormalize statistics for a run that normalised observations")
        with path.open("rb") as f:
            saved = pickle.load(f)  # VecNormalize pickles without its envs
        return cls(agent, saved.obs_rms.mean, saved.obs_rms.var, saved.clip_obs, saved.epsilon)

    def __getattr__(self, name: str) -> Any:
        if "agent" not in self.__dict__:  # during copy or unpickling, before __init__'s attributes
            raise AttributeError(name)
        return getattr(self.__dict__["agent"], name)

    def reset(self) -> None:
        """The policy's reset."""
        self.agent.reset()

    def normalize(self, observation: Any) -> Any:
        """The observation as the policy saw it in training (float32)."""
        import numpy as np

        scaled = (np.asarray(observation, dtype=float) - self.mean) / self.scale
        return np.clip(scaled, -self.clip_obs, self.clip_obs).astype(np.float32)

    def act(self, observation: Any, info: Mapping[str, Any]) -> float:
        """u_R in m/s: the policy's :meth:`~agents.policy.PolicyAgent.act` on the normalised observation."""
        return float(self.agent.act(self.normalize(observation), info))


def _observation_of(zip_path: Path) -> str:
    """The observation variant of a plain SB3 zip, from its observation space's size."""
    from agents.loading import observation_size, spaces_of_data, variant_of_size
    from agents.model_files import read_zip

    return variant_of_size(observation_size(spaces_of_data(read_zip(zip_path)[0])[0]))


def _option(args: Sequence[str], names: tuple[str, ...], default: str) -> str:
    for name in names:
        if name in args and args.index(name) + 1 < len(args):
            return args[args.index(name) + 1]
    return default


def _saved_env_kwargs_args(args: Sequence[str]) -> list[str]:
    """``--env-kwargs`` from the run's saved config: rl-zoo3's record_video reads only the command's."""
    import yaml  # PyYAML: only rl-zoo3's files are YAML

    try:
        run = run_directory(
            _option(args, ("-f", "--folder"), "rl-trained-agents"),
            _option(args, ("--algo",), "ppo"),
            int(_option(args, ("--exp-id",), "0")),
        )
    except (FileNotFoundError, ValueError):
        return []
    config = run / ENV_ID / "config.yml"
    if not config.is_file():
        return []
    kwargs = dict(yaml.load(config.read_text(), Loader=yaml.UnsafeLoader)).get("env_kwargs") or {}
    return ["--env-kwargs", *(f"{k}:{v!r}" for k, v in kwargs.items())] if kwargs else []


def main(argv: Sequence[str] | None = None) -> int:
    """Run an rl-zoo3 script with ``omr_gym`` imported: ``train``, ``enjoy`` or ``record-video``.

    Args:
        argv: ``[subcommand, *rl-zoo3 arguments]``; default ``sys.argv[1:]``.

    Returns:
        The exit status (2 for an unknown subcommand).
    """
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] not in ENTRY_POINTS:
        print(__doc__)
        print(f"usage: python -m harness.zoo {{{','.join(ENTRY_POINTS)}}} [rl-zoo3 arguments]")
        return 0 if not args or args[0] in ("-h", "--help") else 2
    import omr_gym  # noqa: F401 - registers OMRPathFollow-v0 in this process

    command, rest = args[0], args[1:]
    module = ENTRY_POINTS[command]
    if command == "train" and "--eval-env-kwargs" not in rest:
        for flag in ("--conf-file", "-conf"):
            if flag in rest and rest.index(flag) + 1 < len(rest):
                conf = rest[rest.index(flag) + 1]
                if conf.endswith((".yml", ".yaml")):
                    kwargs = _conf_env_kwargs(conf)
                    if kwargs:
                        rest = [*rest, "--eval-env-kwargs", *(f"{k}:{v!r}" for k, v in kwargs.items())]
                break
    if command == "record-video" and "--env-kwargs" not in rest:
        rest = [*rest, *_saved_env_kwargs_args(rest)]
    if command == "enjoy" and "--no-render" not in rest and not _display_available():
        # rl-zoo3's enjoy makes the env with render_mode="human" and renders every step: with no
        # display each frame is drawn off-screen for nothing (minutes for 1200 steps here).
        print("harness.zoo enjoy: no display, adding --no-render", file=sys.stderr)
        rest = [*rest, "--no-render"]
    sys.argv = [module, *rest]
    runpy.run_module(module, run_name="__main__", alter_sys=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
