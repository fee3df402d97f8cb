"""The command line of ``train.py``.

Options generated from :class:`~harness.train_options.TrainOptions`, checked before any
work, then the pipeline (:mod:`harness.pipeline`).

Exit status: 0 when the run finished; 1 when the run directory could not take a file (a
full or vanished disk: one line naming the file and the folder under $TMPDIR where the
model is kept, resumable); 2 on a bad option (one line on stderr, ``train.py: error:
...``, before the run directory is created); 130 on SIGINT (Ctrl-C) and 143 on SIGTERM,
during PPO after saving a checkpoint to resume from (``train.py`` installs the handling
before its heavy imports, :func:`harness.signals.run_cli`).

Modules: :mod:`harness.train_options` (the options, their defaults, help and checks),
:mod:`harness.pipeline` (the stages, run directory, resume), :mod:`harness.callbacks`
(SB3 callbacks), :mod:`agents.model_files` (atomic model files), :mod:`harness.policy_eval`
(a policy against MPC15).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import typing
from typing import Any

from harness import signals
from harness.cli import Parser
from harness.pipeline import Resume, RunDirError, prepare_resume, resume, train
from harness.train_options import OptionsError, TrainOptions
from omr_gym.choices import Choice

__all__ = ["RESUME_OPTIONS", "build_parser", "main", "parse_args", "parse_command"]

#: The options that may be given with ``--resume`` (the others are the run's own).
RESUME_OPTIONS = frozenset({"resume", "total_timesteps", "progress"})

_DESCRIPTION = "Behaviour cloning from the MPC, then PPO, on OMRPathFollow-v0 (CPU)."
_EPILOG = (
    "Exit status 2 on a bad option, before anything is written; 130 on Ctrl-C (SIGINT) and 143 on SIGTERM "
    "(during PPO, after saving checkpoints/ppo_interrupted_<steps>_steps.zip, which --resume continues); 1 when "
    "the run directory cannot take a file (a full or vanished disk: the model is kept under $TMPDIR, resumable, "
    "in the folder the message names)."
)


def flag(name: str) -> str:
    """The command-line flag of the option ``name`` (``learning_rate`` -> ``--learning-rate``)."""
    return "--" + name.replace("_", "-")


def _argument(hint: Any) -> dict[str, Any]:
    """``add_argument`` keywords for a field's type."""
    if hint is bool:
        return {"action": argparse.BooleanOptionalAction}
    if hint is int:
        return {"type": int, "metavar": "N"}
    if hint is float:
        return {"type": float, "metavar": "X"}
    if isinstance(hint, type) and issubclass(hint, Choice):
        return {"metavar": "{" + ",".join(c.value for c in hint) + "}"}
    if hint == tuple[int, ...]:
        return {"type": int, "nargs": "+", "metavar": "N"}
    if hint == tuple[float, ...]:  # one or more numbers, also comma-separated (the field's check parses them)
        return {"nargs": "+", "metavar": "X"}
    return {"metavar": "PATH"}


def _shown(default: Any) -> str:
    if default is None:
        return "none"
    if isinstance(default, Choice):
        return default.value
    if isinstance(default, tuple):
        return " ".join(map(str, default))
    return str(default)


def build_parser() -> argparse.ArgumentParser:
    """The parser: one option per :class:`TrainOptions` field, with its help and default.

    Options not given are absent from the namespace (``argparse.SUPPRESS``), so that the
    dataclass stays the one source of the defaults and ``--resume`` sees what was given.
    """
    parser = Parser(prog="train.py", description=_DESCRIPTION, epilog=_EPILOG, argument_default=argparse.SUPPRESS)
    hints = typing.get_type_hints(TrainOptions)
    for f in dataclasses.fields(TrainOptions):
        if f.metadata.get("cli", True):
            text = f"{f.metadata['help']} (default: {_shown(f.default)})".replace("%", "%%")
            parser.add_argument(flag(f.name), help=text, **_argument(hints[f.name]))
    return parser


def _given(argv: list[str] | None) -> dict[str, Any]:
    return vars(build_parser().parse_args(argv))


def parse_args(argv: list[str] | None = None) -> TrainOptions:
    """The options of a new run from the command line (``--resume`` is kept as a field).

    Raises:
        OptionsError: a bad value.
    """
    return TrainOptions(**_given(argv))


def parse_command(argv: list[str] | None = None) -> TrainOptions | Resume:
    """The options of a new run, or a checked :class:`~harness.pipeline.Resume`.

    With ``--resume`` only the options in :data:`RESUME_OPTIONS` may be given: the run
    continues with its own options (``args.json``), which a resumed PPO model cannot change.

    Raises:
        OptionsError: a bad value, a refused option, or a checkpoint that cannot be resumed.
    """
    given = _given(argv)
    if "resume" not in given:
        return TrainOptions(**given)
    refused = sorted(set(given) - RESUME_OPTIONS)
    if refused:
        raise OptionsError(
            "resume",
            f"resume continues the run with its own options, so {', '.join(map(flag, refused))} "
            "cannot be given with it (only --total-timesteps and --progress/--no-progress)",
        )
    return prepare_resume(given["resume"], given.get("total_timesteps"), given.get("progress"))


def _message(exc: OptionsError) -> str:
    """The error with the option's flag for its field name (``gamma must ...`` -> ``--gamma must ...``)."""
    text = str(exc)
    return flag(exc.field) + text[len(exc.field) :] if text.startswith(exc.field) else text


def main(argv: list[str] | None = None) -> int:
    """``train.py``: returns the exit status (the module docstring)."""
    try:
        command = parse_command(argv)
    except OptionsError as exc:
        print(f"train.py: error: {_message(exc)}", file=sys.stderr)
        return 2
    try:
        if isinstance(command, Resume):
            resume(command)
        else:
            train(command)
    except KeyboardInterrupt as exc:  # SIGINT or SIGTERM (harness.signals)
        stop = signals.interruption(exc)
        print(f"train.py: {stop.reason}", file=sys.stderr)
        return stop.exit_status
    except RunDirError as exc:
        print(f"train.py: error: {exc}", file=sys.stderr)
        return 1
    return 0
