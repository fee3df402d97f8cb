"""A researcher's own controller, named the way Gymnasium names entry points: ``"package.module:attr"``.

``evaluate.py --agent [NAME=]module:callable`` (and :func:`harness.scores.score`) evaluates any
Python controller on the same footing as the catalogue's agents.  The callable is a *factory*:

- called with the episode's env (``factory(env)``, a Gymnasium env of ``OMRPathFollow-v0``,
  to read ``env.unwrapped.config``: u_ref, the robot, the sampling period) when it has a
  required positional parameter, else with no argument (``factory()``): a class whose
  ``__init__`` takes the env, a ``from_env`` classmethod (``mymod:MyAgent.from_env``) and a
  plain function all work;
- it returns a controller (:class:`omr_gym.controller.Controller`): ``reset()`` at the start of
  each episode, ``act(observation, info) -> u_R`` in m/s each step.

The spec string is what travels to the worker processes (and Ray tasks), which import the
module themselves: the module must be importable there (installed, or on ``PYTHONPATH``).
Each episode gets a fresh controller from the factory.
"""

from __future__ import annotations

import importlib
import inspect
import re
from collections.abc import Callable
from typing import Any

from omr_gym.controller import Controller

__all__ = ["ENTRY_POINT_GRAMMAR", "build_controller", "load_entry_point", "parse_entry_point", "split_name"]

#: What an entry point looks like, for messages.
ENTRY_POINT_GRAMMAR = "package.module:callable (a factory returning an object with reset() and act(obs, info))"
#: A column name given as ``NAME=...``.
_NAME = re.compile(r"[A-Za-z0-9_+-]+")
_DOTTED = re.compile(r"[A-Za-z_]\w*(\.[A-Za-z_]\w*)*")


def split_name(text: str) -> tuple[str | None, str]:
    """``("NAME", "rest")`` for ``"NAME=rest"``, ``(None, text)`` when there is no name.

    The part before the first ``=`` is a name only if it is letters, digits, ``_``, ``+`` and
    ``-`` (so a file name with an ``=`` in a folder, ``runs/lr=3e-4/m.zip``, stays a file name).
    """
    name, sep, rest = text.partition("=")
    if sep and _NAME.fullmatch(name.strip()):
        return name.strip(), rest.strip()
    return None, text.strip()


def parse_entry_point(text: str) -> tuple[str, str]:
    """(module, attribute path) of ``"package.module:attr"`` (``attr`` may be dotted: ``Cls.from_env``).

    Raises:
        ValueError: another shape, naming the grammar.
    """
    module, sep, attr = text.strip().partition(":")
    if not sep or not _DOTTED.fullmatch(module) or not _DOTTED.fullmatch(attr):
        raise ValueError(f"{text!r} is not an entry point: expected {ENTRY_POINT_GRAMMAR}")
    return module, attr


def load_entry_point(text: str) -> Callable[..., Any]:
    """The callable named by ``"package.module:attr"``, imported.

    Raises:
        ValueError: a malformed spec, a module that cannot be imported (naming it), a missing
            attribute, or an attribute that is not callable.
    """
    module_name, attr = parse_entry_point(text)
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        missing = exc.name or module_name
        where = f"no module named {missing!r}"
        if not (module_name == missing or module_name.startswith(missing + ".")):
            where += f" (which {module_name!r} imports)"
        raise ValueError(f"cannot import {module_name!r}: {where}; is its folder on PYTHONPATH?") from None
    except Exception as exc:  # the module's own code failed: name it and the exception
        first = str(exc).splitlines()[0] if str(exc) else ""
        raise ValueError(f"importing {module_name!r} raised {type(exc).__name__}: {first}") from None
    target: Any = module
    for part in attr.split("."):
        if not hasattr(target, part):
            raise ValueError(f"module {module_name!r} has no attribute {attr!r}")
        target = getattr(target, part)
    if not callable(target):
        raise ValueError(f"{text!r} is not callable (a {type(target).__name__} object); name a factory of a controller")
    return target


def _takes_env(factory: Callable[..., Any]) -> bool:
    """Whether ``factory`` has a required positional parameter (it is then given the env)."""
    try:
        params = inspect.signature(factory).parameters.values()
    except (TypeError, ValueError):  # a builtin without a signature: call it without arguments
        return False
    positional = (inspect.Parameter.POSITIONAL_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD)
    return any(p.kind in positional and p.default is inspect.Parameter.empty for p in params)


def build_controller(factory: Callable[..., Any], env: Any, label: str) -> Controller:
    """``factory(env)`` or ``factory()`` (the module docstring), checked to be a controller.

    Args:
        factory: the callable of an entry point (or one passed from Python).
        env: the episode's env.
        label: names the agent in messages.

    Raises:
        ValueError: the result has no callable ``reset()`` and ``act(observation, info)``.
    """
    agent = factory(env) if _takes_env(factory) else factory()
    missing = [m for m in ("reset", "act") if not callable(getattr(agent, m, None))]
    if missing:
        raise ValueError(
            f"{label} returned a {type(agent).__name__}, which has no {' and no '.join(f'{m}()' for m in missing)}: "
            "a controller needs reset() and act(observation, info) -> u_R in m/s"
        )
    return agent
