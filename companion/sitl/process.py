"""One PX4 SITL instance (SIH, headless) as its own process group, in its own run folder, stopped for sure.

PX4 writes its parameters, dataman and logs into the working directory, so every instance gets a fresh
folder. Instance ``N`` listens for its GCS link on 18570+N and for the onboard (API) link on 14580+N, and
sends the onboard link to 14540+N; its MAVLink system id is N+1.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import socket
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from companion.errors import ConfigError, LinkError

log = logging.getLogger(__name__)

ENV_PX4_BIN = "COMPANION_PX4_BIN"  # path of the built ``px4`` binary (build/px4_sitl_default/bin/px4)
ENV_PX4_ETC = "COMPANION_PX4_ETC"  # its ``etc`` folder; default: ``<bin>/../etc``
SIH_MODEL = "sihsim_quadx"
GCS_PORT_BASE = 18570
ONBOARD_LISTEN_PORT_BASE = 14580
ONBOARD_REMOTE_PORT_BASE = 14540
STOP_GRACE_S = 5.0  # SIGTERM, then SIGKILL the whole group after this
MAX_INSTANCE = 9
PORT_FREE_TIMEOUT_S = 10.0  # a just-stopped instance's sockets close at once; another running one never


@dataclass(frozen=True)
class Px4Build:
    binary: Path
    etc_dir: Path

    @staticmethod
    def from_env() -> Px4Build | None:
        """The build named by $COMPANION_PX4_BIN (and optionally $COMPANION_PX4_ETC); None when unset."""
        raw = os.environ.get(ENV_PX4_BIN)
        if not raw:
            return None
        binary = Path(raw).expanduser().resolve()
        etc = Path(os.environ.get(ENV_PX4_ETC) or binary.parent.parent / "etc").expanduser().resolve()
        if not binary.is_file() or not os.access(binary, os.X_OK):
            raise ConfigError(ENV_PX4_BIN, [f"{binary} is not an executable file"])
        if not (etc / "init.d-posix").is_dir():
            raise ConfigError(ENV_PX4_ETC, [f"{etc} has no init.d-posix (not a PX4 SITL etc folder)"])
        return Px4Build(binary, etc)

    @staticmethod
    def required() -> Px4Build:
        """The build named by $COMPANION_PX4_BIN; ConfigError when unset (benchmarks cannot run without one)."""
        build = Px4Build.from_env()
        if build is None:
            raise ConfigError(ENV_PX4_BIN, ["set it to a PX4 SITL build's bin/px4"])
        return build


def gcs_port(instance: int) -> int:
    return GCS_PORT_BASE + instance


def onboard_listen_port(instance: int) -> int:
    """Where PX4 listens for the onboard link."""
    return ONBOARD_LISTEN_PORT_BASE + instance


def onboard_remote_port(instance: int) -> int:
    """Where PX4 sends the onboard link: what ``companion run`` listens on (``udpin://0.0.0.0:PORT``)."""
    return ONBOARD_REMOTE_PORT_BASE + instance


def system_id(instance: int) -> int:
    return instance + 1


class Px4Process:
    """``px4 -i N -d ETC`` in a run folder (a temporary one unless given); a context manager that stops it."""

    def __init__(self, build: Px4Build, instance: int, run_dir: Path | None = None) -> None:
        if not 0 <= instance <= MAX_INSTANCE:
            raise ConfigError("instance", [f"{instance} is not in 0..{MAX_INSTANCE}"])
        self.build = build
        self.instance = instance
        self._tmp: tempfile.TemporaryDirectory[str] | None = None
        if run_dir is None:
            self._tmp = tempfile.TemporaryDirectory(prefix=f"px4-sitl-{instance}-")
            run_dir = Path(self._tmp.name)
        self.run_dir = run_dir
        self.log_path = run_dir / "px4.log"
        self._proc: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        wait_for_port_free(gcs_port(self.instance), PORT_FREE_TIMEOUT_S)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        env = dict(os.environ, PX4_SIM_MODEL=SIH_MODEL, PX4_SIMULATOR="sihsim")
        cmd = [str(self.build.binary), "-i", str(self.instance), "-d", str(self.build.etc_dir)]
        with open(self.log_path, "wb") as out:
            self._proc = subprocess.Popen(
                cmd, cwd=self.run_dir, env=env, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                start_new_session=True,  # its own process group: stop() signals PX4 and everything it started
            )
        log.info("PX4 SITL instance %d started (pid %d) in %s", self.instance, self._proc.pid, self.run_dir)

    @property
    def pid(self) -> int | None:
        return None if self._proc is None else self._proc.pid

    def alive(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def check_alive(self) -> None:
        if not self.alive():
            raise LinkError(f"PX4 instance {self.instance} exited; see {self.log_path}:\n{self.log_tail()}")

    def log_tail(self, lines: int = 15) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""

    def stop(self) -> None:
        """SIGTERM to the process group, SIGKILL after a grace period; always reaps the process."""
        proc, self._proc = self._proc, None
        if proc is None:
            return
        pgid = proc.pid  # start_new_session: the group id is the leader's pid
        for sig, wait_s in ((signal.SIGTERM, STOP_GRACE_S), (signal.SIGKILL, STOP_GRACE_S)):
            with contextlib.suppress(ProcessLookupError):
                os.killpg(pgid, sig)
            try:
                proc.wait(wait_s)
                break
            except subprocess.TimeoutExpired:
                continue
        # children that outlived the leader (none expected) still get the group's SIGKILL
        with contextlib.suppress(ProcessLookupError):
            os.killpg(pgid, signal.SIGKILL)
        log.info("PX4 SITL instance %d stopped (exit %s)", self.instance, proc.returncode)

    def cleanup(self) -> None:
        self.stop()
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    def __enter__(self) -> Px4Process:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def wait_for_port_free(port: int, timeout_s: float) -> None:
    """Wait until nothing is bound to UDP ``port`` (a previous instance's socket); LinkError on timeout."""
    deadline = time.monotonic() + timeout_s
    while True:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.bind(("0.0.0.0", port))
            return
        except OSError:
            if time.monotonic() > deadline:
                raise LinkError(f"UDP port {port} still in use after {timeout_s:.0f} s (another PX4?)") from None
            time.sleep(0.2)
        finally:
            s.close()
