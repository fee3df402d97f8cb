"""omr-gym: path following of a three-wheeled omnidirectional robot under wheel-speed limits.

Importing the package registers ``OMRPathFollow-v0`` with Gymnasium.
"""

from gymnasium.envs.registration import register, registry

from omr_gym.control_law import ControlGains
from omr_gym.env import EnvConfig, OMRPathFollowEnv
from omr_gym.metrics import EpisodeMetrics, EpisodeRecorder, compute_metrics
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
    make_path,
    random_closed_curve,
)
from omr_gym.robot import RobotParams
from omr_gym.saturation import Saturation

__version__ = "0.1.0"

ENV_ID = "OMRPathFollow-v0"
EPISODE_STEPS = 1200  # 60 s at Delta = 0.05 s

if ENV_ID not in registry:
    register(
        id=ENV_ID,
        entry_point="omr_gym.env:OMRPathFollowEnv",
        vector_entry_point="omr_gym.vector_env:OMRPathFollowVectorEnv",
        max_episode_steps=EPISODE_STEPS,
    )

__all__ = [
    "ENV_ID",
    "EPISODE_STEPS",
    "Circle",
    "ConstantOrientation",
    "ControlGains",
    "EnvConfig",
    "EpisodeMetrics",
    "EpisodeRecorder",
    "FigureEight",
    "FunctionOrientation",
    "Line",
    "OMRPathFollowEnv",
    "Path",
    "RobotParams",
    "Saturation",
    "StarCurve",
    "TangentOrientation",
    "WaypointPath",
    "compute_metrics",
    "make_path",
    "random_closed_curve",
]
