"""Adapters for the study's hardware (DIGIT sensors, RealSense cameras, Franka FR3)."""
