"""companion: lands a PX4 quadrotor with degraded motors, beside the autopilot."""

__version__ = "0.1.0"
