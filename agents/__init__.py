"""Agents that choose the forward velocity u_R for ``OMRPathFollow-v0``."""

from agents.constant import ConstantSpeedAgent, FeasibleSpeedAgent
from omr_gym.controller import Controller as Agent  # the controller protocol, under the name agents use

__all__ = ["Agent", "ConstantSpeedAgent", "FeasibleSpeedAgent", "MPCAgent", "MPCSettings"]


def __getattr__(name: str):
    # The MPC imports CasADi and builds nothing at import, but is loaded only when asked for.
    if name in ("MPCAgent", "MPCSettings"):
        from agents import mpc

        return getattr(mpc, name)
    raise AttributeError(f"module 'agents' has no attribute {name!r}")
