"""A scripted PX4 SITL flight: start an instance, set the vehicle, take off, fly somewhere, Hold, weaken a motor.

Everything goes over the GCS link (:mod:`companion.sitl.gcs`); ground truth comes from SIH's
HIL_STATE_QUATERNION. The fault is set through the SIH parameters of the lab build (``SIH_MOT_EFFn``,
``SIH_MOT_MODE``, ``SIH_ESC_EN``); stock SIH has none of them, which :meth:`SitlSession.can_degrade_motors`
tells before anything is flown.
"""

from __future__ import annotations

import enum
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from companion.errors import InputError, LinkError
from companion.frames import local_ned_to_geodetic
from companion.profile import Vehicle
from companion.sitl.gcs import MAV_FRAME_GLOBAL, GcsLink, TruthOrigin
from companion.sitl.params import sitl_params
from companion.sitl.process import Px4Build, Px4Process, gcs_port
from companion.sitl.recording import TruthSample

log = logging.getLogger(__name__)

# MAVLink message ids requested on the GCS link
MSG_HOME_POSITION = 242
MSG_HIL_STATE_QUATERNION = 115
MSG_ACTUATOR_OUTPUT_STATUS = 375
MSG_ESC_STATUS = 291
MSG_EXTENDED_SYS_STATE = 245
MSG_ESTIMATOR_STATUS = 230
TRUTH_RATE_HZ = 100.0
OUTPUTS_RATE_HZ = 50.0
LANDED_RATE_HZ = 20.0
# commands
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_REPOSITION = 192
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_DO_REPOSITION_FLAGS_CHANGE_MODE = 1
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_LANDED_STATE_ON_GROUND = 1

CONNECT_TIMEOUT_S = 30.0
READY_TIMEOUT_S = 60.0
ARM_RETRY_S = 1.0
TAKEOFF_TIMEOUT_S = 40.0
TAKEOFF_REACHED_M = 0.7  # within this of the takeoff altitude counts as there
REPOSITION_SPEED_MPS = 10.0
ARRIVED_M = 1.5
SETTLED_SPEED_MPS = 0.3
REPOSITION_TIMEOUT_S = 60.0
MOTOR_PARAMS = ("SIH_MOT_EFF1", "SIH_MOT_MODE", "SIH_ESC_EN")
STOCK_SIH = "stock SIH: no per-motor degradation (SIH_MOT_EFFn / SIH_MOT_MODE / SIH_ESC_EN missing)"
# PX4's yaw gains the service relaxes (restored after disarm)
YAW_PARAMS = ("MC_YAWRATE_P", "MC_YAWRATE_I", "MC_YAWRATE_D", "MC_YAW_P", "MC_YR_INT_LIM", "MC_YAWRATE_FF")
YAW_FEEDBACK_PARAMS = ("MC_YAWRATE_P", "MC_YAWRATE_I", "MC_YAWRATE_D", "MC_YAW_P", "MC_YR_INT_LIM")


class Px4Mode(enum.Enum):
    """PX4 custom modes as HEARTBEAT.custom_mode (main << 16 | sub << 24) and DO_SET_MODE params."""

    POSCTL = (3, 0)
    OFFBOARD = (6, 0)
    TAKEOFF = (4, 2)
    HOLD = (4, 3)
    LAND = (4, 6)

    @property
    def custom_mode(self) -> int:
        main, sub = self.value
        return (main << 16) | (sub << 24)


class FaultLaw(enum.IntEnum):
    CAP = 0  # thrust fraction min(u, e^2): a speed cap
    SCALE = 1  # thrust fraction e^2 * u


@dataclass(frozen=True)
class Fault:
    motor: int  # PX4 numbering, 1..4
    efficiency: float  # rotor-speed fraction e
    law: FaultLaw = FaultLaw.CAP
    esc_telemetry: bool = True  # False: SIH_ESC_EN 0, actuator outputs only

    def __post_init__(self) -> None:
        if not 1 <= self.motor <= 4:
            raise InputError(f"fault motor {self.motor} is not in 1..4")
        if not 0.0 <= self.efficiency <= 1.0:
            raise InputError(f"fault efficiency {self.efficiency} is not in [0, 1]")


class SitlSession:
    """A PX4 instance plus its GCS link; a context manager that always stops PX4."""

    def __init__(self, build: Px4Build, instance: int, run_dir: Path | None = None) -> None:
        self.px4 = Px4Process(build, instance, run_dir)
        self.instance = instance
        self._link: GcsLink | None = None
        self.fault_time_s: float | None = None

    @property
    def link(self) -> GcsLink:
        if self._link is None:
            raise LinkError("session not started")
        return self._link

    def __enter__(self) -> SitlSession:
        try:
            self.start()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._link is not None:
            self._link.close()
            self._link = None
        self.px4.stop()

    def start(self) -> None:
        """Start PX4, connect, fix the truth origin (home, SIH_LOC_H0) and request the recorded streams."""
        self.px4.start()
        self._link = GcsLink(gcs_port(self.instance)).__enter__()
        link = self._link
        deadline = time.monotonic() + CONNECT_TIMEOUT_S
        while link.target_system is None:
            self.px4.check_alive()
            if time.monotonic() > deadline:
                raise LinkError(f"no heartbeat from PX4 instance {self.instance} in {CONNECT_TIMEOUT_S:.0f} s")
            time.sleep(0.2)
        ground_m = link.get_param("SIH_LOC_H0")
        while link.home is None:
            self.px4.check_alive()
            if time.monotonic() > deadline:
                raise LinkError("PX4 sent no HOME_POSITION")
            link.request_message(MSG_HOME_POSITION)
            time.sleep(0.5)
        lat, lon, _ = link.home
        link.origin = TruthOrigin(lat, lon, ground_m)
        link.set_message_rate(MSG_HIL_STATE_QUATERNION, TRUTH_RATE_HZ)
        link.set_message_rate(MSG_ACTUATOR_OUTPUT_STATUS, OUTPUTS_RATE_HZ)
        link.set_message_rate(MSG_EXTENDED_SYS_STATE, LANDED_RATE_HZ)
        log.info("instance %d: system %d, home %.7f %.7f, ground %.2f m AMSL", self.instance, link.sysid, lat, lon,
                 ground_m)

    # ---------------------------------------------------------------------------------------- setup
    def can_degrade_motors(self) -> bool:
        return all(self.link.param_info(name) is not None for name in MOTOR_PARAMS)

    def configure(self, vehicle: Vehicle, extra: dict[str, float] | None = None) -> None:
        """Set SIH to the vehicle profile, plus the session settings (COM_OBL_RC_ACT, SYS_FAILURE_EN, ...)."""
        params: dict[str, float] = dict(sitl_params(vehicle))
        params.update(extra or {})
        self.link.set_params(params)

    def truth(self) -> TruthSample:
        got = self.link.recording.truth.latest()
        if got is None:
            raise LinkError("no ground truth (HIL_STATE_QUATERNION) received")
        return got

    def wait_truth(self, predicate: Callable[[TruthSample], bool], timeout_s: float, what: str) -> TruthSample:
        """Poll the latest truth sample until ``predicate(sample)`` holds; LinkError on timeout or PX4 exit."""
        deadline = time.monotonic() + timeout_s
        while True:
            self.px4.check_alive()
            got = self.link.recording.truth.latest()
            if got is not None and predicate(got):
                return got
            if time.monotonic() > deadline:
                raise LinkError(f"timed out after {timeout_s:.0f} s waiting for {what}")
            time.sleep(0.05)

    def mode(self) -> tuple[int, bool] | None:
        got = self.link.recording.status.latest()
        return None if got is None else (got.custom_mode, got.armed)

    def wait_mode(self, mode: Px4Mode, timeout_s: float) -> float:
        """Wait for a heartbeat in ``mode``; return its receive time."""
        deadline = time.monotonic() + timeout_s
        seen = len(self.link.recording.status)
        while True:
            self.px4.check_alive()
            samples = self.link.recording.status.snapshot()
            for s in samples[max(seen - 1, 0):]:
                if s.custom_mode == mode.custom_mode:
                    return s.t_s
            if time.monotonic() > deadline:
                raise LinkError(f"PX4 not in {mode.name} after {timeout_s:.0f} s")
            time.sleep(0.02)

    # ---------------------------------------------------------------------------------------- flight
    def arm(self, timeout_s: float = READY_TIMEOUT_S) -> None:
        """Arm as soon as PX4's preflight checks pass (EKF converged, home set): retried until accepted."""
        deadline = time.monotonic() + timeout_s
        while True:
            self.px4.check_alive()
            if self.link.command(MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == 0:
                return
            if time.monotonic() > deadline:
                raise LinkError(f"PX4 refused to arm for {timeout_s:.0f} s:\n{self.px4.log_tail()}")
            time.sleep(ARM_RETRY_S)

    def takeoff(self, altitude_m: float) -> None:
        """NAV_TAKEOFF to ``altitude_m`` (MIS_TAKEOFF_ALT), then wait on the truth; PX4 holds there after."""
        self.link.set_param("MIS_TAKEOFF_ALT", altitude_m)
        self.link.command_ok(MAV_CMD_NAV_TAKEOFF, -1.0, 0.0, 0.0, math.nan, math.nan, math.nan, math.nan)
        self.wait_truth(lambda s: -s.position_ned_m[2] > altitude_m - TAKEOFF_REACHED_M, TAKEOFF_TIMEOUT_S,
                        f"the takeoff to {altitude_m} m")

    def goto(self, north_m: float, east_m: float, altitude_m: float, speed_mps: float = REPOSITION_SPEED_MPS) -> None:
        """DO_REPOSITION to a point about home (PX4 flies there and holds); wait until there and settled."""
        origin = self.link.origin
        assert origin is not None
        lat, lon = local_ned_to_geodetic(north_m, east_m, origin.lat_deg, origin.lon_deg)
        self.link.command_int(MAV_CMD_DO_REPOSITION, MAV_FRAME_GLOBAL,
                              (speed_mps, MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0.0, math.nan),
                              float(lat), float(lon), origin.ground_amsl_m + altitude_m)

        def there(s: TruthSample) -> bool:
            n, e, d = s.position_ned_m
            off_m = math.dist((n, e, -d), (north_m, east_m, altitude_m))
            return off_m < ARRIVED_M and math.hypot(*s.velocity_ned_mps) < SETTLED_SPEED_MPS

        self.wait_truth(there, REPOSITION_TIMEOUT_S, f"arrival at ({north_m}, {east_m}, {altitude_m})")

    def set_mode(self, mode: Px4Mode) -> float:
        """DO_SET_MODE; return the time the command was sent (accepted, else LinkError)."""
        main, sub = mode.value
        t_s = time.time()
        self.link.command_ok(MAV_CMD_DO_SET_MODE, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)
        return t_s

    def flying(self, takeoff_altitude_m: float, north_m: float, east_m: float) -> None:
        """Arm, take off to the altitude, fly to the point at that altitude, and Hold there."""
        self.arm()
        self.takeoff(takeoff_altitude_m)
        self.goto(north_m, east_m, takeoff_altitude_m)
        self.set_mode(Px4Mode.HOLD)

    # ---------------------------------------------------------------------------------------- faults
    def inject(self, fault: Fault) -> float:
        """Weaken a motor; return the fault time (the read-back of SIH_MOT_EFFn: SIH applies it the next step)."""
        if not self.can_degrade_motors():
            raise LinkError(STOCK_SIH)
        self.link.set_param("SIH_MOT_MODE", int(fault.law))
        self.link.set_param("SIH_ESC_EN", int(fault.esc_telemetry))
        self.link.set_param(f"SIH_MOT_EFF{fault.motor}", fault.efficiency)
        self.fault_time_s = time.time()
        log.info("fault: motor %d e=%.2f %s esc=%s", fault.motor, fault.efficiency, fault.law.name,
                 fault.esc_telemetry)
        return self.fault_time_s

    def read_params(self, names: tuple[str, ...]) -> dict[str, float]:
        return {name: self.link.get_param(name) for name in names}

    def wait_disarmed(self, after_s: float, timeout_s: float) -> float | None:
        """Wait for a disarmed heartbeat received after ``after_s``; its time, or None on timeout (still armed)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.px4.check_alive()
            got = self.link.recording.status.latest()
            if got is not None and not got.armed and got.t_s > after_s:
                return got.t_s
            time.sleep(0.05)
        return None
