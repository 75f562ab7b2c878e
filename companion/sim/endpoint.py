"""One UDP socket speaking MAVLink 2 as PX4's component 1, on the asyncio loop.

Like PX4's API link it answers whoever last sent it a datagram (so ``udpout://127.0.0.1:PORT`` clients work)
and can also send to a fixed remote (so ``udpin://0.0.0.0:14540`` clients, which stay silent until they hear
something, work too). Each datagram is parsed on its own: a malformed or truncated packet cannot swallow the
next one, and anything pymavlink rejects is counted and dropped.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from typing import Any

from companion.sim.dialect import load_dialect

log = logging.getLogger(__name__)

Address = tuple[str, int]
MessageHandler = Callable[[Any, Address], None]

SYSTEM_ID = 1
COMPONENT_ID = 1  # MAV_COMP_ID_AUTOPILOT1: MAVSDK only discovers autopilots on component 1


def stamp(msg: Any, mav: Any) -> None:
    """Give ``msg`` the header ``msg.pack(mav)`` would (sequence, system and component ids) without encoding it.

    For in-process peers, which read the message object itself: packing (struct + CRC) was a quarter of the
    fake's cost per message. Field ranges are still checked on every UDP send.
    """
    header = msg.get_header()
    header.seq, header.srcSystem, header.srcComponent = mav.seq, mav.srcSystem, mav.srcComponent
    mav.seq = (mav.seq + 1) % 256


class _Writer:
    """File-like sink pymavlink's ``MAVLink.send`` writes packed messages to."""

    def __init__(self, endpoint: UdpEndpoint) -> None:
        self._endpoint = endpoint

    def write(self, data: bytes) -> None:
        self._endpoint.send_bytes(data)


class _Protocol(asyncio.DatagramProtocol):
    def __init__(self, endpoint: UdpEndpoint) -> None:
        self._endpoint = endpoint

    def datagram_received(self, data: bytes, addr: tuple[Any, ...]) -> None:
        self._endpoint.on_datagram(data, (str(addr[0]), int(addr[1])))

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable from a remote that is not listening yet: harmless on UDP
        log.debug("udp error: %s", exc)


class UdpEndpoint:
    """The socket, the peers and the MAVLink codec (tx: sequence numbers; rx: a robust per-datagram parser)."""

    def __init__(self, on_message: MessageHandler, remote: Address | None = None, system_id: int = SYSTEM_ID) -> None:
        self.mavlink = load_dialect()
        self._on_message = on_message
        self.remote = remote
        self.peer: Address | None = None
        self._transport: asyncio.DatagramTransport | None = None
        self.system_id = system_id
        self.tx = self.mavlink.MAVLink(_Writer(self), srcSystem=system_id, srcComponent=COMPONENT_ID)
        self._rx = self.mavlink.MAVLink(None, srcSystem=system_id, srcComponent=COMPONENT_ID)
        self._rx.robust_parsing = True
        self.link_up = True  # False: every datagram in and out is lost (a cut radio or cable)
        # in-process peer (companion.sim.inprocess): packed message objects go here instead of a socket
        self.local_sink: Callable[[Any], None] | None = None
        # the telemetry that peer reads (None: all); the autopilot does not build streams outside it
        self.local_reads: frozenset[str] | None = None
        self.rx_packets = 0
        self.rx_errors = 0
        self.handler_errors = 0
        self.tx_packets = 0

    async def start(self, host: str, port: int) -> int:
        """Bind and return the bound port (``port`` 0 picks a free one)."""
        loop = asyncio.get_running_loop()
        transport, _ = await loop.create_datagram_endpoint(lambda: _Protocol(self), local_addr=(host, port))
        self._transport = transport
        sockname = transport.get_extra_info("sockname")
        bound = int(sockname[1])
        log.info("MAVLink endpoint on udp %s:%d (remote %s)", host, bound, self.remote)
        return bound

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    @property
    def destinations(self) -> list[Address]:
        out: list[Address] = []
        if self.peer is not None:
            out.append(self.peer)
        if self.remote is not None and self.remote != self.peer:
            out.append(self.remote)
        return out

    def readers(self) -> frozenset[str] | None:
        """The messages somebody reads: None for all (a socket with somewhere to send to: even with the link cut,
        as the sequence numbers run on), the in-process peer's :attr:`local_reads` (none while the link is cut), or
        none at all (no socket or no peer: e.g. PX4 alone in simulated time). Unread messages need not be built."""
        if self.local_sink is not None:
            return self.local_reads if self.link_up else frozenset()
        return None if self._transport is not None and self.destinations else frozenset()

    def send_bytes(self, data: bytes) -> None:
        t = self._transport
        if t is None or not self.link_up:
            return
        for addr in self.destinations:
            t.sendto(data, addr)
        self.tx_packets += 1

    def send(self, msg: Any) -> None:
        """Pack (with the next sequence number) and send a pymavlink message to every destination."""
        sink = self.local_sink
        if sink is not None:
            if self.link_up:
                stamp(msg, self.tx)
                self.tx_packets += 1
                sink(msg)
            return
        if self._transport is None or not self.destinations:
            return
        self.tx.send(msg)

    def on_datagram(self, data: bytes, addr: Address) -> None:
        if not self.link_up:
            return
        self.peer = addr
        rx = self._rx
        # fresh parser state per datagram: UDP carries whole packets
        rx.buf = bytearray()
        rx.buf_index = 0
        rx.expected_length = self.mavlink.HEADER_LEN_V1 + 2
        try:
            msgs = rx.parse_buffer(data) or []
        except Exception as e:  # pymavlink raises assorted errors on garbage even with robust parsing
            self.rx_errors += 1
            log.debug("dropped malformed datagram from %s: %s", addr, e)
            return
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                self.rx_errors += 1
                continue
            self.rx_packets += 1
            try:
                self._on_message(msg, addr)
            except Exception:
                # a bug in one handler must not take the autopilot down; count it and log it loudly
                self.handler_errors += 1
                log.exception("error handling %s from %s", msg.get_type(), addr)
