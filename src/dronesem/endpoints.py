"""Where a system listens besides its bus: the status API, the simulated flight
controller's UDP port, the simulated receiver's serial link, and the MAVLink
URL that reaches that flight controller. All follow ``bus.port_offset``, as the
bus ports do (``bus.port_of``), so two systems side by side on one machine
differ in that one setting (and their run folders). A port of 0 means "any
free port" and stays 0.
"""

from __future__ import annotations

from pathlib import Path

from .config import ConfigError, resolve_path


def port_offset(config: dict) -> int:
    return int(config.get("bus", {}).get("port_offset", 0))


def shifted(port: int, config: dict, key: str) -> int:
    """port + bus.port_offset (0 stays 0); a ConfigError naming key when out of range."""
    port = int(port)
    if port == 0:
        return 0
    p = port + port_offset(config)
    if not 0 < p < 65536:
        raise ConfigError(f"{key} {port} + bus.port_offset {port_offset(config)} = {p} is not a port (1..65535)")
    return p


def split_hostport(s: str, key: str) -> tuple[str, int]:
    host, sep, port = str(s).strip().rpartition(":")
    if not sep or not host or not port.isdigit():
        raise ConfigError(f"{key} must be host:port (e.g. 127.0.0.1:14551), got {s!r}")
    return host.strip("[]"), int(port)


def api_port(config: dict) -> int:
    """The port the status API serves on: api.port + bus.port_offset."""
    return shifted(config["api"]["port"], config, "api.port")


def sim_mavlink_udp(config: dict) -> tuple[str, int]:
    """(host, port) the simulated flight controller listens on: sim.mavlink_udp,
    its port + bus.port_offset."""
    host, port = split_hostport(config["sim"]["mavlink_udp"], "sim.mavlink_udp")
    return host, shifted(port, config, "sim.mavlink_udp")


def serial_link(config: dict) -> Path:
    """The simulated receiver's serial link (sim.serial_link); ``{port_offset}`` in
    it becomes bus.port_offset, so each system has its own by default."""
    return resolve_path(str(config["sim"]["serial_link"]).replace("{port_offset}", str(port_offset(config))))


_UDP = ("udp:", "udpin:", "udpout:", "udpbcast:")


def mavlink_url(config: dict, url: str | None = None) -> str:
    """The pymavlink URL to use for ``url`` (default mavlink.url): one that names
    the simulated flight controller's configured address (sim.mavlink_udp, e.g.
    ``udpout:127.0.0.1:14551``) gets its port shifted as that flight controller's
    is; any other URL (SITL, a serial device, bridge) is used as it is."""
    url = (config["mavlink"]["url"] if url is None else url).strip()
    if not port_offset(config) or not url.startswith(_UDP):
        return url
    sim_udp = config.get("sim", {}).get("mavlink_udp")
    scheme, _, rest = url.partition(":")
    try:
        host, port = split_hostport(rest, "mavlink.url")
        sim_host, sim_port = split_hostport(sim_udp, "sim.mavlink_udp")
    except ConfigError:
        return url
    if port != sim_port or port == 0 or _loopback(host) != _loopback(sim_host) or (
            not _loopback(host) and host != sim_host):
        return url
    return f"{scheme}:{host}:{shifted(port, config, 'mavlink.url')}"


def _loopback(host: str) -> bool:
    return host in ("127.0.0.1", "localhost", "::1", "0.0.0.0", "")
