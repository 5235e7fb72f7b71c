"""Byte transports under the MAVLink vehicle layer.

Every transport is a small file-like object: ``write(data)`` sends bytes,
``read(timeout_s)`` returns whatever bytes arrived (``b""`` after the timeout),
``close()``. One pymavlink ``MAVLink`` encoder/parser sits on top of any of
them (see ``vehicle.py``), so the bridge and a direct link share every line
of protocol code.

- ``bridge``: through the sensors process and the ESP32 receiver. Outgoing
  bytes are published as ``MavlinkBytes`` on ``mavlink_tx`` (the sensors
  process writes them to the serial link as type 0x02 frames); incoming
  MAVLink arrives as ``Telemetry`` on ``telemetry``, one message per
  ``Telemetry`` with its bytes in ``raw``.
- anything else: a pymavlink ``mavutil.mavlink_connection`` URL
  (``udpout:host:port``, ``udpin:host:port``, ``tcp:host:port``, a serial
  device such as ``/dev/ttyACM0`` at ``mavlink.baud``). Only its byte I/O is
  used; parsing stays in the vehicle layer.
"""

from __future__ import annotations

import logging
import os
import select
import time
from typing import Any, Callable

from .. import endpoints
from ..settings import MavlinkSettings

log = logging.getLogger("dronesem.vehicle")

# pymavlink picks its dialect module from the environment at import time;
# ArduPilot speaks MAVLink 2 with the ardupilotmega dialect.
os.environ.setdefault("MAVLINK20", "1")
os.environ.setdefault("MAVLINK_DIALECT", "ardupilotmega")


class TransportError(OSError):
    """The link cannot be opened or has failed; the message says which and how to fix it."""


class Transport:
    """Interface; ``describe`` is a short label for logs and health."""

    describe = "transport"

    def write(self, data: bytes) -> int:  # pragma: no cover - interface
        raise NotImplementedError

    def read(self, timeout_s: float) -> bytes:  # pragma: no cover - interface
        raise NotImplementedError

    def close(self) -> None:  # pragma: no cover - interface
        pass

    # Fields of Telemetry messages that carried no raw bytes (a bridge that
    # decoded MAVLink itself); the vehicle applies them directly.
    def take_decoded(self) -> list[tuple[str, dict[str, Any]]]:
        return []


class BridgeTransport(Transport):
    """MAVLink through the sensor bridge: ``mavlink_tx`` out, ``telemetry`` in.

    The vehicle layer is the single publisher of ``mavlink_tx`` (it binds the
    topic's port), so only one process may own the vehicle in bridge mode.
    """

    def __init__(self, config: dict, ctx=None, publisher=None, subscriber=None):
        from .. import messages
        from ..bus import Publisher, Subscriber

        self._messages = messages
        self._pub = publisher if publisher is not None else Publisher("mavlink_tx", config, ctx)
        self._sub = subscriber if subscriber is not None else Subscriber("telemetry", config, ctx)
        self._decoded: list[tuple[str, dict[str, Any]]] = []
        self.describe = f"bridge (tx {self._pub.address}, rx {self._sub.address})"

    def write(self, data: bytes) -> int:
        self._pub.send(self._messages.MavlinkBytes(data=bytes(data)))
        return len(data)

    def read(self, timeout_s: float) -> bytes:
        first = self._sub.recv(max(1, int(timeout_s * 1000)))
        if first is None:
            return b""
        out = bytearray()
        for msg in [first, *self._sub.drain()]:
            if msg.raw:
                out += msg.raw
            elif msg.msg_type:
                self._decoded.append((msg.msg_type, dict(msg.fields)))
        return bytes(out)

    def take_decoded(self) -> list[tuple[str, dict[str, Any]]]:
        got, self._decoded = self._decoded, []
        return got

    def close(self) -> None:
        self._pub.close()
        self._sub.close()


class MavutilTransport(Transport):
    """Byte I/O of a pymavlink ``mavlink_connection`` (UDP, TCP, serial)."""

    def __init__(self, url: str, baud: int = 57600, source_system: int = 255,
                 source_component: int = 190):
        from pymavlink import mavutil

        self.url = url
        self.describe = url
        try:
            self.conn = mavutil.mavlink_connection(
                url, baud=baud, source_system=source_system,
                source_component=source_component, autoreconnect=True,
            )
        except Exception as e:  # serial.SerialException, OSError, ValueError
            raise TransportError(
                f"cannot open MAVLink link {url!r}: {e}; set mavlink.url to 'bridge', "
                "'udpout:HOST:PORT', 'udpin:HOST:PORT', 'tcp:HOST:PORT' or a serial device"
            ) from None
        self._fd = getattr(self.conn, "fd", None)

    def write(self, data: bytes) -> int:
        try:
            self.conn.write(bytes(data))
        except OSError as e:
            # udpin has nowhere to send before the first packet arrives;
            # a refused udpout just means nobody listens yet.
            log.debug("MAVLink write on %s failed: %s", self.url, e)
            return 0
        return len(data)

    def read(self, timeout_s: float) -> bytes:
        if self._fd is not None:
            try:
                ready, _, _ = select.select([self._fd], [], [], timeout_s)
            except (OSError, ValueError):
                ready = [self._fd]
            if not ready:
                return b""
        try:
            data = self.conn.recv(4096)
        except OSError as e:
            log.debug("MAVLink read on %s failed: %s", self.url, e)
            data = b""
        if not data:
            if self._fd is None:
                time.sleep(min(timeout_s, 0.01))
            return b""
        return bytes(data)

    def close(self) -> None:
        try:
            self.conn.close()
        except Exception:  # closing a dead link must never raise
            pass


def open_transport(config: dict, url: str | None = None, ctx=None,
                   factory: Callable[..., Transport] | None = None) -> Transport:
    """The transport for ``url`` (default ``mavlink.url``)."""
    m = MavlinkSettings.from_config(config)
    # The simulated flight controller's address follows bus.port_offset, so must a URL naming it.
    url = endpoints.mavlink_url(config, url)
    if not url:
        raise TransportError("mavlink.url is empty; set it to 'bridge' or a pymavlink URL such as 'udpout:127.0.0.1:14550'")
    if factory is not None:
        return factory(config, url)
    if url == "bridge":
        return BridgeTransport(config, ctx)
    return MavutilTransport(url, m.baud, m.source_system, m.source_component)
