"""One link, one pilot: which peer the virtual Crazyflie serves.

A Crazyradio link reaches the one Crazyflie on its address; a UDP port is reachable from every
local socket. So the server binds its link to one peer (address and port), as a radio answers one
address: the first peer that sends a link-service source request (port 15, channel 1: what
cflib 0.1.34 sends first on a new link, ``platformservice.py`` ``_request_protocol_version``)
takes the link. Datagrams from any other peer are *foreign*: counted and ignored (no reply, no
effect) until the peer served has been silent for :data:`LINK_TIMEOUT`; then the next peer that
connects takes the link.

cflib never resends over UDP, so a connect request that arrives while the link is still held would
be lost and the new client would wait forever: a request made while the peer served is silent is
kept (the first one) and answered the moment that silence reaches the timeout. Anything the peer
served sends clears a kept request. This is how one client closes and the next opens within the
timeout (``crazympc calibrate`` then ``crazympc fly``).

The scan probe (the single byte 0xFF) is answered whoever sends it: it has no effect on the
vehicle, and the reply goes to the prober, never to the peer served.
"""

from __future__ import annotations

from dataclasses import dataclass

from crazympc.firmware import crtp
from crazympc.firmware.supervisor import WDT_SHUTDOWN_S

__all__ = ["CONNECT_HEADER", "LINK_TIMEOUT", "Address", "PeerLink"]

#: Silence of the peer served after which another may take the link, s. The firmware's commander
#: watchdog (docs/crazyflie.md; ``supervisor.c`` COMMANDER_WDT_TIMEOUT_SHUTDOWN, 2 s): a pilot
#: silent that long has lost its flight anyway (motors cut, supervisor locked), so handing the link
#: over cannot take a flight away from a pilot who still has one. cflib pings every 0.1 s while a
#: link is open (``link_statistics.py``), so an open link is never silent that long.
LINK_TIMEOUT = WDT_SHUTDOWN_S
#: Header byte of a link-service source request (port 15, channel 1), the request that takes the link.
CONNECT_HEADER = crtp.make_header(crtp.Port.LINKCTRL, 1)

Address = tuple[str, int]


@dataclass
class _Request:
    addr: Address
    data: bytes


class PeerLink:
    """Which peer is served (not thread-safe: the server locks around it).

    Args:
        timeout: :data:`LINK_TIMEOUT` unless a test asks otherwise, s.

    Attributes:
        owner: The peer served (None until one connects). It stays the owner while silent, until
            another peer takes the link.
        last_heard: Clock time of the owner's latest datagram, s.
    """

    def __init__(self, timeout: float = LINK_TIMEOUT):
        self.timeout = float(timeout)
        self.owner: Address | None = None
        self.last_heard = float("-inf")
        self._waiting: _Request | None = None

    @staticmethod
    def is_connect(data: bytes) -> bool:
        """Whether a datagram is a link-service source request (the one that takes the link)."""
        return bool(data) and data[0] == CONNECT_HEADER and len(data) <= crtp.MAX_PAYLOAD + 1

    def free(self, now: float) -> bool:
        """Whether another peer may take the link: no owner, or the owner silent for the timeout."""
        return self.owner is None or now - self.last_heard >= self.timeout

    def admit(self, addr: Address, data: bytes, now: float) -> bool:
        """Whether the datagram ``data`` from ``addr`` at clock time ``now`` (s) is served.

        The owner's datagrams are; a connect request takes a free link; anything else is foreign
        (a connect request among them is kept while the owner is silent: :meth:`take_waiting`).
        """
        if addr == self.owner:
            self.last_heard = now
            self._waiting = None
            return True
        if not self.is_connect(data):
            return False
        if self.free(now):
            self._take(addr, now)
            return True
        if self._waiting is None:
            self._waiting = _Request(addr, bytes(data))
        return False

    def take_waiting(self, now: float) -> tuple[Address, bytes] | None:
        """The kept connect request, once the link is free: its sender now owns the link."""
        waiting = self._waiting
        if waiting is None or not self.free(now):
            return None
        self._take(waiting.addr, now)
        return waiting.addr, waiting.data

    def _take(self, addr: Address, now: float) -> None:
        self.owner = addr
        self.last_heard = now
        self._waiting = None
