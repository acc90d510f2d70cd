"""Guidance planner (paper 3.1-3.3): supporting sets, next point from SOFA, the guidance session API."""

from peer.config import GuidanceConfig
from peer.guidance.planner import NO_OVERLAP, NO_SUPPORT, StepPlanner, StepResult
from peer.guidance.session import TOO_MANY_STEPS, UNCONFIRMED, GuidanceSession

__all__ = ["GuidanceConfig", "GuidanceSession", "StepPlanner", "StepResult", "NO_OVERLAP", "NO_SUPPORT",
           "TOO_MANY_STEPS", "UNCONFIRMED"]
