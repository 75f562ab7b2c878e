"""``MemoryDenyWriteExecute=yes`` in the unit: MAVSDK's ctypes telemetry callbacks still work under it.

systemd implements the option with the kernel's PR_SET_MDWE where available (Linux >= 6.3); the child process
sets the same policy on itself, proves it holds (an RWX mapping is refused), then receives telemetry from the
fake autopilot through MAVSDK callbacks.
"""

from __future__ import annotations

import asyncio
import sys
import textwrap

import pytest

from companion.profile import Vehicle
from companion.sim import FakeAutopilot, FakeConfig

CHILD = textwrap.dedent(
    """
    import asyncio, ctypes, mmap, sys
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(65, 1, 0, 0, 0) != 0:  # PR_SET_MDWE, PR_MDWE_REFUSE_EXEC_GAIN
        print("NO_MDWE"); sys.exit(0)
    try:
        mmap.mmap(-1, 4096, prot=mmap.PROT_READ | mmap.PROT_WRITE | mmap.PROT_EXEC)
        print("MDWE_NOT_ENFORCED"); sys.exit(3)
    except OSError:
        pass
    from companion.service.hub import TelemetryHub
    from companion.service.mavsdk_link import MavsdkLink
    import time

    async def main():
        hub = TelemetryHub.create(time.monotonic)
        async with MavsdkLink(sys.argv[1], hub, timeout_s=10.0) as link:
            tasks = [asyncio.create_task(c) for c in link.stream_coroutines()]
            sample = await hub.kinematics.wait_for(lambda k: True, 10.0)
            for t in tasks:
                t.cancel()
            print("TELEMETRY_OK" if sample is not None else "NO_TELEMETRY")

    asyncio.run(main())
    """
)


async def test_mavsdk_callbacks_work_with_memory_deny_write_execute(s500: Vehicle) -> None:
    async with FakeAutopilot(s500, FakeConfig(spawn_enu_m=(0.0, 0.0, 10.0))) as fa:
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-c", CHILD, fa.url, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE
        )
        out, err = await asyncio.wait_for(proc.communicate(), 60.0)
    text = out.decode()
    if "NO_MDWE" in text:
        pytest.skip("this kernel has no PR_SET_MDWE (Linux < 6.3): cannot emulate MemoryDenyWriteExecute")
    assert proc.returncode == 0, err.decode()[-2000:]
    assert "TELEMETRY_OK" in text, (text, err.decode()[-2000:])
