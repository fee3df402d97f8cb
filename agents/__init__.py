"""Agents that choose the forward velocity u_R for ``OMRPathFollow-v0``."""

from agents.base import Agent
from agents.constant import ConstantSpeedAgent, FeasibleSpeedAgent

__all__ = ["Agent", "ConstantSpeedAgent", "FeasibleSpeedAgent"]
