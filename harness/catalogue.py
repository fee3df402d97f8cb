"""The agents ``evaluate.py`` knows by name, and how each one and its env are built.

====== =========================================================== ===============
name   policy                                                      saturation
====== =========================================================== ===============
NC     constant u_R = u_ref (``ConstantSpeedAgent``)               none
VC     constant u_ref                                              clip (Eq. 13)
VS     constant u_ref                                              scale (Alg. 1)
TP25   constant u_ref                                              priority, 0.25
TP50   constant u_ref                                              priority, 0.5
TP<p>  constant u_ref                                              priority, p/100
MPC3   ``MPCAgent.from_env(env, horizon=3)``                       clip
MPC15  ``MPCAgent.from_env(env, horizon=15)``                      clip
MPC<h> MPC with horizon h                                          clip
FS     ``FeasibleSpeedAgent`` (largest feasible u_R, capped)       clip
PPO    ``PolicyAgent.load(models/ppo_omr.zip)``                    clip
BC     ``PolicyAgent.load(models/bc_omr.zip)``                     clip
PPO-DR ``PolicyAgent.load(models/ppo_dr_omr.zip)``: PPO trained     clip
       with domain randomisation over the perturbations; its env
       observes the last D commands sent (``agent.wrap_env``)
PPO-DR ``PolicyAgent.load(models/ppo_dr_mem_omr.zip)``: PPO-DR        clip
-MEM   with memory (the errors of the last 4 instants), cloned
       from the oracle MPC; not in the default columns
====== =========================================================== ===============

``MPC<h>-oracle`` and ``MPC<h>-robust`` (clip) are ``agents.mpc_plant.PlantMPCAgent``, the
MPC whose horizon predicts through a plant model: the oracle is handed each episode's true
plant (``agents.oracle.OracleAgent``, an upper bound), the robust one the known delay and
motor lag, nominal traction and L_w and a tightened wheel limit (docs/mpc.md, "The
plant-aware MPC").  On the nominal robot both are ``MPC<h>`` exactly.

The constant-speed columns are *defined* by their saturation strategy; a saturation
override (:func:`parse_saturation`) applies to the agents whose strategy is a setting
rather than their definition: MPC, FS, PPO, BC and the user's own agents.

Beyond the catalogue, a spec may name any Stable-Baselines3 zip (kind ``"policy"`` with its
``model`` file; a zip without the project's metadata carries the ``observation`` variant its
spaces give) or any Python controller (kind ``"controller"``: an ``entry_point``
``"module:callable"``, :mod:`harness.controllers`).  A spec with ``guarded`` runs its agent
behind the wheel-limit guard (:class:`omr_gym.guard.GuardedAgent`).
"""

from __future__ import annotations

import importlib.util
import math
import os
import re
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any

import gymnasium as gym

from agents.constant import ConstantSpeedAgent, FeasibleSpeedAgent
from harness.controllers import build_controller, load_entry_point
from omr_gym import ENV_ID
from omr_gym.config import Observation
from omr_gym.controller import Controller
from omr_gym.saturation import Saturation

__all__ = [
    "AGENT_CHOICES",
    "DEFAULT_AGENTS",
    "DEFAULT_POLICIES",
    "PAPER_AGENTS",
    "POLICY_MODELS",
    "AgentKind",
    "AgentSpec",
    "UnknownAgentError",
    "agent_spec",
    "load_policy",
    "make_agent",
    "make_env",
    "module_available",
    "parse_saturation",
]

#: Table 1's columns, in the paper's order.
PAPER_AGENTS = ("NC", "VC", "VS", "TP25", "TP50", "MPC3", "MPC15")
#: What ``evaluate.py`` runs without ``--agents`` (plus PPO / BC when their zips exist).
DEFAULT_AGENTS = (*PAPER_AGENTS, "FS")
#: The trained policies and their zip files in the models folder.
POLICY_MODELS = {
    "PPO": "ppo_omr.zip",
    "BC": "bc_omr.zip",
    "PPO-DR": "ppo_dr_omr.zip",
    "PPO-DR-MEM": "ppo_dr_mem_omr.zip",
}
#: The policies the default evaluation adds when their zips exist (Table 1's learned columns).
DEFAULT_POLICIES = ("PPO", "BC", "PPO-DR")
AGENT_CHOICES = (
    "NC, VC, VS, TP25, TP50 (or TP<percent>), MPC3, MPC15 (or MPC<horizon>), "
    "MPC15-oracle, MPC15-robust (or MPC<horizon>-oracle/-robust), FS, PPO, BC, PPO-DR, PPO-DR-MEM"
)
SATURATION_CHOICES = "none, clip, scale, priority, priority:<share in [0, 1]>"
#: The observation variant that appends the commands sent (a policy's zip records D).
HISTORY = Observation.EXTENDED_HISTORY.value

_CONSTANT_SATURATION = {"NC": "none", "VC": "clip", "VS": "scale"}


class UnknownAgentError(ValueError):
    """A name or saturation outside the catalogue; the message names the valid choices."""


class AgentKind(str, Enum):
    """How an agent is built."""

    CONSTANT = "constant"  # u_R = u_ref (agents.constant.ConstantSpeedAgent)
    FEASIBLE = "feasible"  # largest feasible u_R (agents.constant.FeasibleSpeedAgent)
    MPC = "mpc"  # agents.mpc.MPCAgent
    POLICY = "policy"  # a trained zip (agents.policy.PolicyAgent)
    CONTROLLER = "controller"  # a user's factory "module:callable" (harness.controllers)


@dataclass(frozen=True)
class AgentSpec:
    """How to build one agent and its env.

    Attributes:
        name: the column name (``NC``, ``MPC15``, ...).
        kind: ``"constant"``, ``"feasible"``, ``"mpc"`` or ``"policy"``.
        saturation: the env's saturation strategy.
        priority_share: the TP share of the capacity (used by ``"priority"`` only).
        horizon: MPC prediction horizon in steps.
        model: the policy's zip file.
        plant: the MPC's prediction model: None (the nominal robot), ``"oracle"`` (the
            episode's true plant) or ``"robust"`` (what the robot knows, docs/mpc.md).
        observation: a policy zip without the project's metadata: its observation variant
            (None: the metadata's); a controller: its env's observation variant.
        entry_point: a controller's factory, ``"module:callable"``.
        factory: a controller's factory passed from Python (in-process runs only).
        guarded: run the agent behind the wheel-limit guard.
        feasible: a policy trained behind :class:`omr_gym.guard.FeasibleSpeedAction`: its
            action is read relative to the largest feasible speed, by
            :class:`omr_gym.guard.FeasibleSpeedAgent` with these ``(centre, u_ref)``
            (:func:`harness.zoo.feasible_speed_reading`); None: on the env's action scale.
    """

    name: str
    kind: str
    saturation: str
    priority_share: float = 0.5
    horizon: int | None = None
    model: str | None = None
    plant: str | None = None
    observation: str | None = None
    entry_point: str | None = None
    factory: Any = None
    guarded: bool = False
    feasible: tuple[str, float] | None = None

    @property
    def label(self) -> str:
        """The name, with ``" (guarded)"`` when the agent runs behind the wheel-limit guard."""
        return f"{self.name} (guarded)" if self.guarded else self.name

    @property
    def source(self) -> str | None:
        """Where a user's agent comes from: its zip or its entry point (None for built-in agents)."""
        if self.kind == AgentKind.CONTROLLER:
            return self.entry_point or f"a {type(self.factory).__name__} passed from Python"
        return self.model if self.kind == AgentKind.POLICY and self.name not in POLICY_MODELS else None

    @property
    def saturation_label(self) -> str:
        """The saturation strategy as text, with the TP share (``"priority 0.25"``)."""
        return f"priority {self.priority_share:g}" if self.saturation == "priority" else self.saturation


def module_available(name: str) -> bool:
    """Whether module ``name`` can be imported (without importing it)."""
    try:
        return importlib.util.find_spec(name) is not None
    except (ImportError, ValueError):
        return False


def parse_saturation(text: str) -> tuple[str, float]:
    """``"clip"`` or ``"priority:0.3"`` as (strategy, priority share; 0.5 unless given).

    Raises:
        UnknownAgentError: an unknown strategy, or a share that is not in [0, 1] or is
            given to a strategy other than priority.
    """
    name, _, share = text.partition(":")
    try:
        strategy = Saturation.parse(name).value
    except ValueError:
        raise UnknownAgentError(f"unknown saturation {text!r}; valid choices: {SATURATION_CHOICES}") from None
    if not share:
        return strategy, 0.5
    try:
        p = float(share)
    except ValueError:
        p = math.nan
    if strategy != "priority" or not (0.0 <= p <= 1.0):
        raise UnknownAgentError(f"bad saturation {text!r}; valid choices: {SATURATION_CHOICES}")
    return strategy, p


def agent_spec(name: str, override: tuple[str, float] | None, models_dir: str | os.PathLike[str]) -> AgentSpec:
    """The :class:`AgentSpec` of column ``name``.

    Args:
        name: a catalogue name (upper case).
        override: (strategy, share) for the agents whose saturation is a setting, or None
            for clip.
        models_dir: where the policies' zips are.

    Raises:
        UnknownAgentError: ``name`` is not in the catalogue.
    """
    sat, share = override if override is not None else ("clip", 0.5)
    if name in _CONSTANT_SATURATION:
        return AgentSpec(name, AgentKind.CONSTANT.value, _CONSTANT_SATURATION[name])
    if m := re.fullmatch(r"TP(\d{1,3})", name):
        if int(m.group(1)) <= 100:
            return AgentSpec(name, AgentKind.CONSTANT.value, "priority", priority_share=int(m.group(1)) / 100.0)
    elif m := re.fullmatch(r"MPC(\d{1,4})(?:-(ORACLE|ROBUST))?", name.upper()):
        if int(m.group(1)) >= 1:
            plant = m.group(2).lower() if m.group(2) else None
            column = f"MPC{m.group(1)}-{plant}" if plant else name
            return AgentSpec(column, AgentKind.MPC.value, sat, share, horizon=int(m.group(1)), plant=plant)
    elif name == "FS":
        return AgentSpec(name, AgentKind.FEASIBLE.value, sat, share)
    elif name in POLICY_MODELS:
        model = str(Path(models_dir) / POLICY_MODELS[name])
        return AgentSpec(name, AgentKind.POLICY.value, sat, share, model=model)
    raise UnknownAgentError(f"unknown agent {name!r}; valid choices: {AGENT_CHOICES}")


def make_env(spec: AgentSpec, path: Any, steps: int, observation: str = "errors", **env_kwargs: Any) -> gym.Env:
    """The ``OMRPathFollow-v0`` env for ``spec`` on ``path`` with a time limit of ``steps``.

    Args:
        spec: the agent (its saturation strategy and share).
        path: the env's ``path`` argument (a name or an N x 2 waypoint array in m).
        steps: the episode's length in control steps.
        observation: the observation variant the agent expects; ``"extended+history"`` (a
            policy's zip records its history length D): the extended observation behind
            :class:`omr_gym.history.CommandHistory` (the last D commands sent, and the
            past errors and the plant's design constants if the zip records
            ``error_history`` and ``design_context``), whatever the env's delay up to D.
        **env_kwargs: more env arguments (``perturbation``, ``perturbation_scale``, ...).
    """
    history, design, errors = _history_of(spec) if observation == HISTORY else (0, False, 0)
    env = gym.make(
        ENV_ID,
        path=path,
        saturation=spec.saturation,
        priority_share=spec.priority_share,
        observation="extended" if history else observation,
        max_episode_steps=steps,
        **env_kwargs,
    )
    if history:
        from omr_gym.history import CommandHistory

        env = CommandHistory(env, history, design, errors)
    return env


def _zip_reading(spec: AgentSpec) -> dict[str, Any]:
    """How a spec's zip is read: its metadata's variant, or the one recorded in the spec.

    A zip without metadata whose variant is ``"extended+history"`` observes the commands
    sent only (the design constants need the metadata that says so).
    """
    return {"observation": spec.observation, "design_context": False if spec.observation == HISTORY else None}


def _history_of(spec: AgentSpec) -> tuple[int, bool, int]:
    """D, the design flag and K of an ``"extended+history"`` policy's zip (:func:`agents.policy.history_spec`)."""
    from agents.loading import history_spec  # SB3 and torch: imported only when a policy runs

    if spec.model is None:
        raise ValueError(f"{spec.name} has no model file, so its history length is not known")
    return history_spec(spec.model, **_zip_reading(spec))


def make_agent(spec: AgentSpec, env: gym.Env) -> Controller:
    """Build the agent named by ``spec`` for ``env`` (policies: :func:`load_policy`)."""
    if spec.kind == AgentKind.CONSTANT:
        return ConstantSpeedAgent.from_env(env)
    if spec.kind == AgentKind.FEASIBLE:
        return FeasibleSpeedAgent.from_env(env)
    if spec.kind == AgentKind.MPC and spec.horizon is not None and spec.plant is not None:
        return _plant_mpc(spec.plant, spec.horizon, env)
    if spec.kind == AgentKind.MPC and spec.horizon is not None:
        from agents.mpc import MPCAgent  # CasADi: imported only when an MPC column runs

        return MPCAgent.from_env(env, horizon=spec.horizon)
    if spec.kind == AgentKind.CONTROLLER:
        factory = spec.factory if spec.entry_point is None else load_entry_point(spec.entry_point)
        return build_controller(factory, env, spec.source or spec.name)
    raise ValueError(f"make_agent cannot build {spec!r}; policies are loaded with load_policy, MPCs need a horizon")


def _plant_mpc(plant: str, horizon: int, env: gym.Env) -> Controller:
    """The plant-aware MPC: ``"oracle"`` (true plant each episode) or ``"robust"`` (design values).

    The robust model takes the delay and motor time constant of ``env.unwrapped.config.plant``:
    design constants of the control loop and the drive, the same in every episode, not the
    per-episode truth.
    """
    from agents.mpc_plant import PlantMPCAgent, robust_plant  # CasADi: only when an MPC column runs

    if plant == "oracle":
        from agents.oracle import OracleAgent

        return OracleAgent(PlantMPCAgent.from_env(env, horizon=horizon), env)
    if plant == "robust":
        cfg = env.unwrapped.config  # type: ignore[attr-defined]
        return PlantMPCAgent.from_env(env, horizon=horizon, plant=robust_plant(cfg.plant, cfg.robot))
    raise ValueError(f"unknown MPC plant model {plant!r}; valid: oracle, robust")


def load_policy(spec: AgentSpec) -> Controller:
    """The trained policy of a ``"policy"`` spec, from its zip (it knows its observation)."""
    from agents.policy import PolicyAgent  # SB3 and torch: imported only when a policy runs

    if spec.model is None:
        raise ValueError(f"{spec.name} has no model file")
    agent = PolicyAgent.load(spec.model, **_zip_reading(spec))
    if spec.feasible is not None:
        from omr_gym.guard import FeasibleSpeedAgent

        centre, u_ref = spec.feasible
        return FeasibleSpeedAgent(agent, agent.u_max, centre=centre, u_ref=u_ref)
    return agent
