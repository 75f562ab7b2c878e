"""Fixtures for the fake-autopilot tests; they live in ``companion.sim.testing`` so other suites can reuse them."""

from companion.sim.testing import connect, fake, fake_factory, helpers, quiet_mavsdk, s500

__all__ = ["connect", "fake", "fake_factory", "helpers", "quiet_mavsdk", "s500"]
