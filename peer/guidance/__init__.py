"""Guidance planner (paper 3.1-3.3): supporting sets, next point from SOFA, the guidance session API."""
