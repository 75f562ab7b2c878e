"""The service on real PX4: one scripted case from start-up to disarm, judged on SIH's ground truth.

Per case: start PX4 SITL, set SIH to the vehicle profile, take off to 20 m, fly to (100 N, 100 E) (141 m from
home), Hold 10 s, start ``companion run`` as its own process (landing site at home, its flight record in the
run folder), wait until it monitors and let it watch 5 s of healthy flight, weaken a motor through SIH's
parameters, follow the truth until PX4 disarms (or a time limit), stop the service with SIGINT, and measure.
Cases without the service measure what PX4 does alone.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from companion.errors import LinkError
from companion.profile import Vehicle
from companion.sitl import analysis
from companion.sitl.process import Px4Build, onboard_remote_port, system_id
from companion.sitl.session import STOCK_SIH, YAW_PARAMS, Fault, FaultLaw, SitlSession

log = logging.getLogger(__name__)

START_ALTITUDE_M = 20.0
START_NORTH_M = 100.0
START_EAST_M = 100.0
HOLD_BEFORE_SERVICE_S = 10.0
MONITOR_WAIT_S = 15.0  # the service's record shows "preflight" when it starts monitoring; give up after this
MONITOR_GRACE_S = 5.0  # without that record, assume it monitors after this long
# healthy flight the service watches before the fault: a fault in its first second meets a detector without
# history (the first baseline injected at the "preflight" record and detected 0.8-1.0 s late)
MONITOR_SETTLE_S = 5.0
FOLLOW_S = 90.0  # after the fault: until disarm or this long
AFTER_CONTACT_S = 15.0  # PX4 alone: stop following this long after the truth contact
SERVICE_STOP_S = 20.0  # SIGINT, then SIGKILL after this
SERVICE_EXIT_WAIT_S = 15.0  # after PX4 disarmed: the service's own exit (restore parameters, print the outcome)
PARAM_RESTORE_TOL = 1e-4
CONTACT_LOOKBACK_S = 0.05  # PX4's estimate error is read this long before the truth contact
DRY_RUN_CONFIG = "dry_run = true\n"


@dataclass(frozen=True)
class Case:
    name: str
    fault: Fault | None
    service: bool = True
    dry_run: bool = False
    instance: int | None = None  # None: the instance the runner was given
    hover_s: float = 0.0  # healthy: how long to watch the service over a hovering vehicle
    site_required: bool = True  # the landing must be within SITE_TOLERANCE_M of the site
    monitor_settle_s: float = MONITOR_SETTLE_S  # healthy monitoring before the fault


@dataclass
class CaseResult:
    name: str
    instance: int
    system_id: int | None = None
    skipped: str | None = None
    error: str | None = None
    fault_s: float | None = None  # wall clock
    detected_s: float | None = None  # the rest: seconds after the fault
    engaged_s: float | None = None
    service_touchdown_s: float | None = None
    contact_s: float | None = None  # truth: height 0
    stopped_s: float | None = None  # truth: SIH's ground held the vehicle (analysis.first_stop)
    vertical_mps: float | None = None
    horizontal_mps: float | None = None
    site_distance_m: float | None = None
    truth_height_at_service_touchdown_m: float | None = None
    px4_altitude_error_at_contact_m: float | None = None  # PX4's estimate minus the truth, just before contact
    max_tilt_deg: float | None = None
    max_spin_dps: float | None = None
    disarmed_s: float | None = None
    service_outcome: str | None = None
    service_exit: int | None = None
    states: list[str] = field(default_factory=list)
    yaw_params_changed: list[str] = field(default_factory=list)
    yaw_params_restored: bool | None = None
    false_alarm: bool | None = None

    @property
    def noticed_after_stop_s(self) -> float | None:
        """How long after SIH's ground stopped the vehicle the service said TOUCHDOWN (negative: before)."""
        if self.service_touchdown_s is None or self.stopped_s is None:
            return None
        return self.service_touchdown_s - self.stopped_s

    def soft(self, limit_mps: float) -> bool:
        return (self.vertical_mps is not None and self.horizontal_mps is not None
                and self.vertical_mps <= limit_mps and self.horizontal_mps <= limit_mps)

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "noticed_after_stop_s": self.noticed_after_stop_s}


WEAK_MOTOR = 2
HEALTHY_HOVER_S = 60.0
OTHER_INSTANCE = 3
# The cases of the issue; the instance-3 case checks that the ids come from discovery (MAV_SYS_ID 4).
CASES: tuple[Case, ...] = (
    Case("healthy", None, hover_s=HEALTHY_HOVER_S),
    Case("cap 0.6", Fault(WEAK_MOTOR, 0.6)),
    Case("cap 0.5", Fault(WEAK_MOTOR, 0.5)),
    Case("cap 0.4", Fault(WEAK_MOTOR, 0.4), site_required=False),
    Case("scale 0.8", Fault(WEAK_MOTOR, 0.8, FaultLaw.SCALE)),
    # without rpm the weak motor's limit is known only from below (0.5): too thin an envelope for a plan
    Case("outputs-only cap 0.6", Fault(WEAK_MOTOR, 0.6, esc_telemetry=False), site_required=False),
    Case("instance 3 cap 0.6", Fault(WEAK_MOTOR, 0.6), instance=OTHER_INSTANCE),
    Case("dry-run cap 0.6", Fault(WEAK_MOTOR, 0.6), dry_run=True),
    Case("PX4 alone cap 0.6", Fault(WEAK_MOTOR, 0.6), service=False),
    Case("PX4 alone cap 0.4", Fault(WEAK_MOTOR, 0.4), service=False),
)


def case_named(name: str) -> Case:
    for c in CASES:
        if c.name == name:
            return c
    raise KeyError(name)


def companion_command() -> list[str]:
    """The installed console script beside this interpreter (a venv), else on PATH, else ``python -m``."""
    beside = Path(sys.executable).with_name("companion")
    if beside.exists():
        return [str(beside)]
    found = shutil.which("companion")
    return [found] if found else [sys.executable, "-m", "companion"]


def service_config(profile: Path, instance: int, record: Path, dry_run: bool) -> str:
    return (
        f'profile = "{profile}"\n'
        + (DRY_RUN_CONFIG if dry_run else "")
        + f'\n[connection]\nurl = "udpin://0.0.0.0:{onboard_remote_port(instance)}"\n'
        + f'\n[record]\npath = "{record}"\n'
        + '\n[[landing_sites]]\nname = "home"\nnorth_m = 0.0\neast_m = 0.0\ndown_m = 0.0\n'
    )


def read_record(path: Path) -> list[dict[str, Any]]:
    """The service's JSONL record (a torn last line is skipped)."""
    out: list[dict[str, Any]] = []
    if not path.exists():
        return out
    for line in path.read_text(encoding="utf-8").splitlines():
        with contextlib.suppress(json.JSONDecodeError):
            out.append(json.loads(line))
    return out


def wall_offset_s(record: list[dict[str, Any]]) -> float | None:
    """Offset to add to the record's ``t_s`` to get wall-clock time (its ``start`` event)."""
    for r in record:
        if r.get("type") == "event" and r.get("what") == "start":
            return float(r["wall_time_s"])
    return None


def state_times(record: list[dict[str, Any]]) -> list[tuple[float, str, str]]:
    """(wall time, new state, reason) of every transition in the record."""
    offset = wall_offset_s(record)
    if offset is None:
        return []
    return [(float(r["t_s"]) + offset, str(r["new"]), str(r.get("reason", ""))) for r in record
            if r.get("type") == "state"]


class ServiceProcess:
    """``companion run --config FILE`` in the background, its output in a log file; stopped with SIGINT."""

    def __init__(self, config_path: Path, log_path: Path) -> None:
        self.config_path = config_path
        self.log_path = log_path
        self._proc: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        with open(self.log_path, "wb") as out:
            self._proc = subprocess.Popen([*companion_command(), "run", "--config", str(self.config_path)],
                                          stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                                          start_new_session=True)

    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def wait_exit(self, timeout_s: float) -> bool:
        """Wait for the service to exit on its own; True if it did."""
        if self._proc is None:
            return True
        try:
            self._proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            return False
        return True

    def stop(self) -> int | None:
        """SIGINT (the service lands a flying vehicle, restores parameters, exits), SIGKILL if it hangs."""
        proc, self._proc = self._proc, None
        if proc is None:
            return None
        if proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGINT)
            try:
                proc.wait(SERVICE_STOP_S)
            except subprocess.TimeoutExpired:
                log.warning("service did not stop within %.0f s: killed", SERVICE_STOP_S)
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        return proc.returncode

    def outcome(self) -> str | None:
        """The ``outcome: ...`` line the service prints at exit."""
        try:
            lines = self.log_path.read_text(errors="replace").splitlines()
        except OSError:
            return None
        for line in reversed(lines):
            if line.startswith("outcome: "):
                return line.removeprefix("outcome: ")
        return None

    def log_tail(self, lines: int = 20) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""


def _wait_monitoring(svc: ServiceProcess, record_path: Path) -> None:
    deadline = time.monotonic() + MONITOR_WAIT_S
    while time.monotonic() < deadline:
        if not svc.running():
            raise LinkError(f"companion run exited before monitoring:\n{svc.log_tail()}")
        if any(r.get("type") == "event" and r.get("what") == "preflight" for r in read_record(record_path)):
            return
        time.sleep(0.2)
    log.warning("no preflight record after %.0f s; assuming the service monitors", MONITOR_WAIT_S)
    time.sleep(MONITOR_GRACE_S)


def _follow(session: SitlSession, after_s: float) -> None:
    """Until PX4 disarms (after ``after_s``), AFTER_CONTACT_S after the truth contact, or FOLLOW_S passes."""
    deadline = time.monotonic() + FOLLOW_S
    rec = session.link.recording
    while time.monotonic() < deadline:
        session.px4.check_alive()
        if analysis.first_disarmed(rec.status.snapshot(), after_s) is not None:
            return
        contact = analysis.first_contact(rec.truth.snapshot(), after_s)
        if contact is not None and time.time() > contact.t_s + AFTER_CONTACT_S:
            return
        time.sleep(0.1)


def _measure(result: CaseResult, session: SitlSession, t_fault: float, states: list[tuple[float, str, str]]) -> None:
    rec = session.link.recording
    truth = rec.truth.snapshot()
    result.fault_s = t_fault
    result.states = [f"{t - t_fault:+.2f} {s} ({why})" for t, s, why in states]
    for t, s, _ in states:
        if s == "DEGRADED" and result.detected_s is None:
            result.detected_s = t - t_fault
        if s == "TRACK" and result.engaged_s is None:
            result.engaged_s = t - t_fault
        if s == "TOUCHDOWN" and result.service_touchdown_s is None:
            result.service_touchdown_s = t - t_fault
    contact = analysis.first_contact(truth, t_fault)
    end_s = time.time()
    if contact is not None:
        result.contact_s = contact.t_s - t_fault
        result.vertical_mps = contact.vertical_mps
        result.horizontal_mps = contact.horizontal_mps
        result.site_distance_m = math.hypot(contact.north_m, contact.east_m)
        end_s = contact.t_s
        stopped = analysis.first_stop(truth, contact.t_s)
        result.stopped_s = None if stopped is None else stopped - t_fault
        result.px4_altitude_error_at_contact_m = analysis.altitude_error_at(rec, contact.t_s - CONTACT_LOOKBACK_S)
    if result.service_touchdown_s is not None:
        at_touchdown = analysis.at(truth, t_fault + result.service_touchdown_s)
        result.truth_height_at_service_touchdown_m = None if at_touchdown is None else analysis.height_m(at_touchdown)
    result.max_tilt_deg = math.degrees(analysis.max_tilt_rad(truth, t_fault, end_s))
    result.max_spin_dps = math.degrees(analysis.max_yaw_rate_radps(truth, t_fault, end_s))
    disarmed = analysis.first_disarmed(rec.status.snapshot(), t_fault)
    result.disarmed_s = None if disarmed is None else disarmed - t_fault


def run_case(case: Case, build: Px4Build, vehicle: Vehicle, profile_path: Path, instance: int,
             keep_dir: Path | None = None, px4_params: dict[str, float] | None = None) -> CaseResult:
    """Fly one case; never raises for a vehicle or link problem (the result's ``error`` says what happened).

    ``px4_params``: PX4 parameters set after the vehicle's (an experiment's, e.g. EKF2 noise tuned to SIH's IMU)."""
    inst = case.instance if case.instance is not None else instance
    result = CaseResult(case.name, inst)
    with tempfile.TemporaryDirectory(prefix=f"sitl-case-{inst}-") as tmp:
        run_dir = keep_dir / case.name.replace(" ", "_") if keep_dir is not None else Path(tmp)
        run_dir.mkdir(parents=True, exist_ok=True)
        svc: ServiceProcess | None = None
        record_path = run_dir / "flight.jsonl"
        try:
            with SitlSession(build, inst, run_dir / "px4") as session:
                result.system_id = session.link.sysid
                if result.system_id != system_id(inst):
                    log.info("instance %d is system %d", inst, result.system_id)
                if case.fault is not None and not session.can_degrade_motors():
                    result.skipped = STOCK_SIH
                    return result
                session.configure(vehicle, px4_params)
                if case.fault is not None and not case.fault.esc_telemetry:
                    # a vehicle without ESC telemetry never had it: off before the service starts watching
                    session.link.set_param("SIH_ESC_EN", 0)
                yaw_before = session.read_params(YAW_PARAMS)
                session.flying(START_ALTITUDE_M, START_NORTH_M, START_EAST_M)
                time.sleep(HOLD_BEFORE_SERVICE_S)
                if case.service:
                    config_path = run_dir / "companion.toml"
                    config_path.write_text(service_config(profile_path, inst, record_path, case.dry_run))
                    svc = ServiceProcess(config_path, run_dir / "companion.log")
                    svc.start()
                    _wait_monitoring(svc, record_path)
                    time.sleep(case.monitor_settle_s)
                if case.fault is None:
                    t_fault = time.time()
                    time.sleep(case.hover_s)
                else:
                    t_fault = session.inject(case.fault)
                    _follow(session, t_fault)
                if svc is not None:
                    # after a landing the service restores PX4's parameters and exits by itself: let it
                    if analysis.first_disarmed(session.link.recording.status.snapshot(), t_fault) is not None:
                        svc.wait_exit(SERVICE_EXIT_WAIT_S)
                    result.service_exit = svc.stop()
                    result.service_outcome = svc.outcome()
                states = state_times(read_record(record_path))
                _measure(result, session, t_fault, states)
                result.false_alarm = case.fault is None and any(s == "DEGRADED" for _, s, _ in states)
                yaw_after = session.read_params(YAW_PARAMS)
                result.yaw_params_changed = sorted(
                    {str(r["name"]) for r in read_record(record_path) if r.get("type") == "param"})
                result.yaw_params_restored = all(
                    math.isclose(yaw_after[k], yaw_before[k], abs_tol=PARAM_RESTORE_TOL) for k in YAW_PARAMS)
        except Exception as e:  # a case that cannot finish is a result, not a crash of the whole run
            log.exception("case %s failed", case.name)
            result.error = f"{type(e).__name__}: {e}"
            if svc is not None:
                result.error += f"\nservice log:\n{svc.log_tail()}"
        finally:
            if svc is not None:
                svc.stop()
            if keep_dir is not None:
                (run_dir / "result.json").write_text(json.dumps(result.to_dict(), indent=1) + "\n")
    return result
