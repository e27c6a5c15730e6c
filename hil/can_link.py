"""CAN through python-can: any interface by name (``virtual``, ``slcan``, ``socketcan``,
``udp_multicast``, ``pcan``, …).

``slcan`` is opened with ``sleep_after_open=0`` (python-can waits 2 s by default
for USB adapters that reset on open; a pty or a CDC adapter does not need it).
A receive error is a disconnect (:class:`LinkError`); failed sends are counted.
"""

from __future__ import annotations

from typing import Any

from pluto.hil.link import Link, LinkSettings, SendGuard
from pluto.hil.protocol import Frame
from pluto.runtime.errors import LinkError

# interfaces whose bitrate is set outside python-can (ip link, the network) or not at all
_NO_BITRATE = {"virtual", "socketcan", "udp_multicast", "socketcand"}


class CanLink(Link):
    """A python-can bus behind the :class:`Link` interface."""

    def __init__(self, settings: LinkSettings) -> None:
        super().__init__()
        import can

        self._can = can
        self.settings = settings
        kwargs: dict[str, Any] = {}
        if settings.interface not in _NO_BITRATE:
            kwargs["bitrate"] = settings.bitrate
        if settings.interface == "slcan":
            kwargs["sleep_after_open"] = 0
        if settings.interface == "udp_multicast":
            kwargs["receive_own_messages"] = False
        self._where = f"{settings.interface} channel {settings.channel}"
        try:
            self.bus = can.Bus(interface=settings.interface, channel=settings.channel, **kwargs)
        except (can.CanError, OSError, ValueError, ImportError) as exc:
            raise LinkError(f"{self._where}: cannot open ({_one_line(exc)})") from None
        self._guard = SendGuard(self, settings.max_send_errors, self._where)

    def send(self, frame: Frame) -> bool:
        msg = self._can.Message(arbitration_id=frame.arbitration_id, data=frame.data,
                                is_extended_id=frame.is_extended_id)
        try:
            self.bus.send(msg, timeout=self.settings.send_timeout_s)
        except (self._can.CanError, OSError) as exc:
            return self._guard.failed(_one_line(exc))
        return self._guard.ok()

    def recv(self, timeout_s: float) -> Frame | None:
        try:
            msg = self.bus.recv(timeout=timeout_s)
        except (self._can.CanError, OSError, ValueError) as exc:
            raise LinkError(f"{self._where}: receive failed, link lost ({_one_line(exc)}); "
                            f"sent {self.sent}, received {self.received}") from None
        if msg is None:
            return None
        if msg.is_error_frame:
            self.errors["error_frame"] += 1
            return None
        self.received += 1
        return Frame(msg.arbitration_id, bytes(msg.data), msg.is_extended_id, msg.timestamp)

    def _close_transport(self) -> None:
        try:
            self.bus.shutdown()
        except (self._can.CanError, OSError):
            pass  # closing a link that is already gone


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__
