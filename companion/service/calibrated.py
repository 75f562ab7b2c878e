"""The vehicle the service flies: the profile, calibrated in flight (:mod:`companion.calibration`).

Feeds the calibrator from the telemetry feeds, refreshes the estimate once a second while monitoring, warns
(log and record) when the vehicle and its profile disagree, and gives the envelope, the yaw decision, the
planner and the tracker the calibrated vehicle instead of the raw profile. At a fault the pre-fault estimate
is kept and the calibrator starts over with the fault's motor limits, so that a landing whose tracking shows
less authority than planned can be replanned with what the vehicle did since (:meth:`CalibratedVehicle.
reestimate`).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable

from companion.calibration import Calibration, CalibrationConfig, Calibrator
from companion.profile import Vehicle
from companion.service.config import CalibrationSettings
from companion.service.record import FlightRecord

log = logging.getLogger(__name__)

REFRESH_S = 1.0  # the estimate is recomputed this often while monitoring
RECORD_EVERY_S = 10.0  # and written to the flight record this often (and whenever it is first available)
# a re-estimate replaces the flown vehicle only when weaker than it by this much (relative): noise must not
# make every divergence replan with a slightly different vehicle
REESTIMATE_MIN_DROP = 0.03


class CalibratedVehicle:
    """The profile and what the flight has shown of the real vehicle."""

    def __init__(
        self, profile: Vehicle, settings: CalibrationSettings, record: FlightRecord, now: Callable[[], float]
    ) -> None:
        self.profile = profile
        self._settings = settings
        self._record = record
        self._now = now
        self.calibrator = Calibrator(profile, CalibrationConfig(min_altitude_m=settings.min_altitude_m))
        self.calibration: Calibration | None = None  # the latest healthy-flight estimate
        self.flown = profile  # what envelopes and plans are computed for
        self._next_refresh_s = -math.inf
        self._recorded_s = -math.inf
        self._warned = False
        self._frozen = False

    @property
    def hover_command(self) -> float | None:
        """PX4's normalized collective that hovers the vehicle, as measured (None before an estimate)."""
        c = self.calibration
        return None if c is None or not math.isfinite(c.hover_command) else c.hover_command

    def limits(self, limits: tuple[float, ...]) -> tuple[float, ...]:
        """Per-motor speed limits to fly with: the detector's, with each propeller's measured weakness folded in."""
        c = self.calibration
        return limits if c is None or not self._settings.enabled else c.planning_limits(limits)

    def refresh(self) -> None:
        """While monitoring: a new estimate once a second (cheap), recorded, warned about once."""
        now = self._now()
        if self._frozen or not self._settings.enabled or now < self._next_refresh_s:
            return
        self._next_refresh_s = now + REFRESH_S
        est = self.calibrator.estimate(now)
        if est is None:
            return
        first = self.calibration is None
        self.calibration = est
        self.flown = est.planning_vehicle(self.profile, self._settings.plan_sigmas)
        if first:
            log.info("calibration: thrust-to-weight %.2f +- %.2f (profile %.2f, from %s), hover command %.2f",
                     est.thrust_to_weight, est.thrust_to_weight_sigma, est.profile_thrust_to_weight, est.source,
                     est.hover_command)
        if not self._warned and est.disagrees(self._settings.warn_margin):
            self._warned = True
            log.warning("vehicle and profile %s disagree: thrust-to-weight %.2f +- %.2f measured, %.2f profiled "
                        "(more than %.0f %% apart); planning with the measured vehicle", self.profile.name,
                        est.thrust_to_weight, est.thrust_to_weight_sigma, est.profile_thrust_to_weight,
                        100 * self._settings.warn_margin)
            self._record.write("event", now, what="calibration_warning", calibration=est.to_dict())
        if first or now - self._recorded_s >= RECORD_EVERY_S:
            self._recorded_s = now
            self._record.write("calibration", now, calibration=est.to_dict())

    def freeze(self, limits: tuple[float, ...]) -> Calibration | None:
        """A fault: keep the healthy estimate for the landing (the last one made before the detector suspected a
        fault: none is made from samples it doubts), learn again with the fault's motor limits."""
        self._frozen = True
        if self.calibration is not None:
            self._record.write("calibration", self._now(), calibration=self.calibration.to_dict(), frozen=True)
        elif self._settings.enabled:
            log.warning("no calibration before the fault: planning with the profile %s as it is", self.profile.name)
        self.calibrator.reset()
        self.calibrator.set_motor_limits(limits)
        return self.calibration

    def reestimate(self) -> bool:
        """After a divergence: the vehicle as it flew since the fault, if weaker than the one planned for."""
        if not self._settings.enabled:
            return False
        now = self._now()
        est = self.calibrator.estimate(now)
        if est is None:
            return False
        scale = est.planning_scale(self._settings.plan_sigmas)
        flown = self.flown.thrust_coeff / self.profile.thrust_coeff
        if scale >= flown * (1.0 - REESTIMATE_MIN_DROP):
            return False
        log.warning("the vehicle flew weaker than planned: thrust-to-weight %.2f +- %.2f since the fault (planned "
                    "with %.2f): replanning with it", est.thrust_to_weight, est.thrust_to_weight_sigma,
                    flown * est.profile_thrust_to_weight)
        self.flown = est.planning_vehicle(self.profile, self._settings.plan_sigmas)
        self._record.write("event", now, what="recalibrated", calibration=est.to_dict())
        return True
