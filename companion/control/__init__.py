"""Pure control: the setpoint type, trajectory tracking, yaw relaxation and ground-contact detection.

No I/O and no asyncio: the service calls these once per tick with telemetry values and sends what they return.
"""
