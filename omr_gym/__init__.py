"""omr-gym: path following of a three-wheeled omnidirectional robot under wheel-speed limits.

Importing the package registers ``OMRPathFollow-v0`` with Gymnasium.
"""

from gymnasium.envs.registration import register, registry

from omr_gym.config import EPISODE_SECONDS, PAPER, EnvConfig, make_config
from omr_gym.control_law import ControlGains
from omr_gym.controller import Controller
from omr_gym.env import OMRPathFollowEnv
from omr_gym.guard import GuardedAgent, WheelLimitGuard, guard_speed
from omr_gym.info import INFO_KEYS
from omr_gym.metrics import EpisodeMetrics, EpisodeRecorder, compute_metrics
from omr_gym.path_spec import PathSpec, make_path, parse_path_spec
from omr_gym.paths import (
    Circle,
    ConstantOrientation,
    FigureEight,
    FunctionOrientation,
    Line,
    Path,
    StarCurve,
    TangentOrientation,
    WaypointPath,
    random_closed_curve,
)
from omr_gym.robot import RobotParams
from omr_gym.rollout import Episode, rollout
from omr_gym.saturation import Saturation

__version__ = "0.1.0"

ENV_ID = "OMRPathFollow-v0"
EPISODE_STEPS = round(EPISODE_SECONDS / PAPER.dt)  # 1200: 60 s at Delta = 0.05 s

if ENV_ID not in registry:
    register(
        id=ENV_ID,
        entry_point="omr_gym.env:OMRPathFollowEnv",
        vector_entry_point="omr_gym.vector_env:OMRPathFollowVectorEnv",
        max_episode_steps=EPISODE_STEPS,
    )

__all__ = [
    "ENV_ID",
    "EPISODE_SECONDS",
    "EPISODE_STEPS",
    "INFO_KEYS",
    "PAPER",
    "Circle",
    "ConstantOrientation",
    "ControlGains",
    "Controller",
    "EnvConfig",
    "Episode",
    "EpisodeMetrics",
    "EpisodeRecorder",
    "FigureEight",
    "FunctionOrientation",
    "GuardedAgent",
    "Line",
    "OMRPathFollowEnv",
    "Path",
    "PathSpec",
    "RobotParams",
    "Saturation",
    "StarCurve",
    "TangentOrientation",
    "WaypointPath",
    "WheelLimitGuard",
    "compute_metrics",
    "guard_speed",
    "make_config",
    "make_path",
    "parse_path_spec",
    "random_closed_curve",
    "rollout",
]
