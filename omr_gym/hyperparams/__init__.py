"""rl-zoo3 hyperparameter files for ``OMRPathFollow-v0``, shipped with the package.

One file per recipe, named as rl-zoo3 names them (``ppo.yml``, ``sac.yml``, and
``<algo>_<variant>.yml`` beside them, such as ``ppo_guarded.yml``: :func:`recipes`): :func:`recipe` gives a
file's path for rl-zoo3's ``--conf-file``, :func:`algorithm` the ``--algo`` it trains;
:func:`sb3` reads the same file into what Stable-Baselines3 takes without rl-zoo3 (the
model's keyword arguments, the budget, the training env: a :class:`Recipe`).  docs/tuning.md describes the recipes.

Importing this package loads neither PyYAML, torch nor SB3: :func:`sb3` imports them.
"""

from __future__ import annotations

from omr_gym.hyperparams.recipes import ALGORITHMS, Recipe, algorithm, entry, recipe, recipes, sb3

__all__ = ["ALGORITHMS", "Recipe", "algorithm", "entry", "recipe", "recipes", "sb3"]
