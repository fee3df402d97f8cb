"""Training starts near the path: a share of episodes that begin where the path is almost reached.

A controller that follows the path well drives two regimes: the start transient, where the
errors are large and the cost is paid for closing them (as fast as the wheels allow), and
the rest of the episode on the path, where the only cost left is the speed term
R (u_R - u_ref)^2 and the best speed is u_ref.  The held-out evaluation's 1200-step
episodes are mostly the second regime, but short training episodes from the env's start
distribution (errors up to 0.4 m, 0.7 m, pi/2) are mostly the first: there the second is
worth a fraction of a percent of the return, and a policy trained on them drives at the
limit throughout (docs/baselines.md, "Learning the on-path switch").

:class:`NearPathStarts` is the field's plain means for that (a reset distribution that
covers the states the task visits): in a share of resets the start's lateral and heading
errors are drawn on a log scale, from the env's full range down to a small fraction of it,
so that training sees the path reached and almost reached as often as the far starts.  The
longitudinal error x_e keeps the env's full range (on the path it decays by itself, Eq. 9).
The env, its reward and its evaluation are unchanged: only where a training episode starts.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np

from omr_gym.config import EnvConfig
from omr_gym.scenarios import RANDOM_START
from omr_gym.validation import finite_float

__all__ = ["NearPathStarts", "near_path_errors"]


def near_path_errors(rng: np.random.Generator, smallest: float) -> tuple[float, float, float]:
    """A start error (x_e, y_e, theta_e) in m, m, rad near the path.

    x_e uniform within the env's random start (|x_e| <= 0.4 m); y_e and theta_e uniform
    within the env's half-widths (0.7 m, pi/2) times one factor f, log-uniform in
    [``smallest``, 1]: f = 1 is the env's own start, f = 1e-3 leaves 0.7 mm and 1.6 mrad.

    Args:
        rng: The generator to draw from (four draws).
        smallest: The smallest factor f, in (0, 1].

    Returns:
        The error, as floats.
    """
    x_w, y_w, theta_w = RANDOM_START.values()
    f = math.exp(math.log(smallest) * float(rng.uniform()))
    x_e, y_e, theta_e = rng.uniform(-1.0, 1.0, 3)
    return float(x_e) * x_w, float(y_e) * y_w * f, float(theta_e) * theta_w * f


class NearPathStarts(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """A Gymnasium wrapper that starts a share of the episodes near the path (module docstring).

    At each reset without a start of the caller's own (reset options ``"scenario"``,
    ``"pose"`` or ``"errors"``), with probability ``share`` the start error is
    :func:`near_path_errors` (given to the env as ``options["errors"]``; s0 is drawn by the
    env as usual).  The draws come from the wrapper's own generator, seeded from the reset's
    seed (a seeded run is reproducible; the env's own stream is the one it would be without
    the wrapper).  Steps, rewards and infos are the env's.

    Args:
        env: An ``OMRPathFollow-v0`` env (possibly wrapped).
        share: The probability that a reset starts near the path, in [0, 1].
        smallest: The smallest factor on the lateral and heading errors, in (0, 1].

    Raises:
        ValueError: ``env`` is not ``OMRPathFollow-v0``, or ``share`` or ``smallest`` is out of range.
    """

    def __init__(self, env: gym.Env, share: float = 0.5, smallest: float = 1e-3) -> None:
        if not isinstance(getattr(env.unwrapped, "config", None), EnvConfig):
            raise ValueError(f"NearPathStarts starts OMRPathFollow-v0 episodes, got {env.unwrapped!r}")
        share = finite_float("share", share)
        smallest = finite_float("smallest", smallest)
        if not 0.0 <= share <= 1.0:
            raise ValueError(f"share must lie in [0, 1], got {share!r}")
        if not 0.0 < smallest <= 1.0:
            raise ValueError(f"smallest must lie in (0, 1], got {smallest!r}")
        self.share, self.smallest = share, smallest
        # The spec records them, so that gym.make(env.spec) rebuilds the wrapped env.
        gym.utils.RecordConstructorArgs.__init__(self, share=share, smallest=smallest)
        super().__init__(env)
        self._rng = np.random.default_rng()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        """Reset the env, near the path in a share of the resets (the class docstring)."""
        if seed is not None:
            # A stream of its own (the seed and a tag), not the env's: the same seed gives both.
            self._rng = np.random.default_rng((int(seed), 0x5EED))
        options = None if options is None else dict(options)
        own = options is not None and any(options.get(key) is not None for key in ("scenario", "pose", "errors"))
        if not own and self.share > 0.0 and float(self._rng.uniform()) < self.share:
            options = {**(options or {}), "errors": near_path_errors(self._rng, self.smallest)}
        return self.env.reset(seed=seed, options=options)
