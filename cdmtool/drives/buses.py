"""Opening the CAN buses with python-can, by python-can's conventions.

The interface comes from the command line, else ``bus.interface``, else python-can's own
configuration (``CAN_INTERFACE``, ``CAN_CONFIG``, its config file ``~/.canrc``, read with
``can.util.load_config``), which may also give interface-specific keys (a socketcand host and
port, a serial port's baud rate…). The channels (one per bus) and the bitrate always come from
the command line or the config: python-can's single ``CAN_CHANNEL`` cannot name three buses, and
the C610 needs ``bus.bitrate``. Every failure is a :class:`~cdmtool.errors.BusError` with one
line, raised after shutting down the buses already open.

Nothing here uses ``send_periodic``: python-can's socketcan runs it in the kernel, which would
keep sending the last currents if the process hung (DESIGN §2).
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import socket
from collections.abc import Iterator, Sequence
from typing import Any

import can

from cdmtool.drives.busmap import BusSettings, _rate
from cdmtool.errors import BusError, ConfigError, InputError


def with_overrides(settings: BusSettings, *, interface: str | None = None,
                   channels: Sequence[str] | None = None,
                   bitrate: int | None = None) -> BusSettings:
    """``settings`` with the command line's values (None: keep the config's), validated again;
    a bad value is an :class:`InputError` naming the option (``--channel``…)."""
    if isinstance(channels, str):
        raise TypeError(f"channels must be a sequence of names, one per bus (got {channels!r})")
    changes: dict[str, Any] = {}
    if interface is not None:
        changes["interface"] = interface
    if channels is not None:
        changes["channels"] = tuple(channels)
    if bitrate is not None:
        changes["bitrate"] = bitrate
    if not changes:
        return settings
    try:
        return dataclasses.replace(settings, **changes)
    except (ConfigError, InputError) as e:
        message = str(e)
        for key, option in (("channels", "--channel"), ("bitrate", "--bitrate")):
            if key in changes:
                message = message.replace(f"bus.{key}", option)
        raise InputError(message) from None


def _valid_interfaces() -> str:
    return ", ".join(sorted(can.interfaces.VALID_INTERFACES))


def _configured_interface(context: str | None) -> tuple[str | None, str]:
    """The interface python-can's own sources name, first found first (as in
    ``can.util.load_config``), and which source it is."""
    env = "CAN_INTERFACE" + (f"_{context}" if context else "")
    sources: list[tuple[dict[str, Any], str]] = [(can.rc, "can.rc")]
    if context:
        sources.append((can.util.load_environment_config(context), f"{env} or CAN_CONFIG"))
    sources.append((can.util.load_environment_config(), "CAN_INTERFACE or CAN_CONFIG"))
    for section in ([context] if context else []) + ["default"]:
        sources.append((can.util.load_file_config(None, section), "python-can's config file"))
    for source, label in sources:
        name = source.get("interface") or source.get("bustype")
        if name:
            return str(name), label
    return None, ""


def bus_configs(settings: BusSettings, *, interface: str | None = None,
                channels: Sequence[str] | None = None, bitrate: int | None = None,
                config_context: str | None = None, **kwargs: Any) -> list[dict[str, Any]]:
    """The python-can configuration of each bus (``interface``, ``channel``, ``bitrate`` and
    any other key), resolved as :func:`open_buses` opens them; :class:`BusError` if there is no
    interface or python-can does not know it."""
    settings = with_overrides(settings, interface=interface, channels=channels, bitrate=bitrate)
    given: dict[str, Any] = {k: v for k, v in kwargs.items() if v is not None}
    given["bitrate"] = settings.bitrate
    if interface:
        name, source = interface, "--interface"
    elif settings.interface:
        name, source = settings.interface, "bus.interface"
    else:
        name, source = _configured_interface(config_context)
    if not name:
        raise BusError("no CAN interface: set bus.interface in the config, pass --interface, or "
                       f"set CAN_INTERFACE (python-can knows: {_valid_interfaces()})")
    if name not in can.interfaces.VALID_INTERFACES:
        raise BusError(f"unknown CAN interface {name!r} (from {source}); python-can knows: "
                       f"{_valid_interfaces()}")
    given["interface"] = name
    configs = []
    for channel in settings.channels:
        try:
            config = can.util.load_config(config={**given, "channel": channel},
                                          context=config_context)
        except (can.CanError, ValueError, TypeError) as e:
            raise BusError(f"python-can's configuration for channel {channel!r}: "
                           f"{_one_line(e)}") from e
        if name == "socketcand":
            if not (config.get("host") and config.get("port")):
                raise BusError("the socketcand interface needs the server's host and port "
                               "(host= and port= in python-can's config file or CAN_CONFIG, "
                               "or given with the interface)")
            # TCP_NODELAY: without it Nagle's algorithm holds back each 1 ms frame
            config.setdefault("tcp_tune", True)
        configs.append(dict(config))
    return configs


def _probe_socketcand(host: str, port: int, timeout: float = 2.0) -> None:
    """:class:`BusError` at once if nothing listens at host:port (python-can's client retries
    for 10 s at full CPU, logging a warning per attempt)."""
    try:
        with socket.create_connection((host, int(port)), timeout=timeout):
            pass
    except (OSError, ValueError) as e:
        raise BusError(f"no socketcand server at {host}:{port}: {_one_line(e)}") from e


def _one_line(e: BaseException) -> str:
    text = (e.strerror if isinstance(e, OSError) and e.strerror else str(e)) or type(e).__name__
    return " ".join(text.split())


def open_buses(settings: BusSettings, *, interface: str | None = None,
               channels: Sequence[str] | None = None, bitrate: int | None = None,
               **kwargs: Any) -> list[can.BusABC]:
    """One python-can bus per channel, bus 0 first.

    The command line's ``interface``, ``channels`` and ``bitrate`` override the config's, which
    override python-can's configuration; ``kwargs`` go to every bus (``host=``, ``port=`` for
    socketcand, ``receive_own_messages=``…). An unknown interface, a channel that does not
    exist, a driver that is missing: :class:`BusError` with one line, after the buses already
    open are shut down.
    """
    configs = bus_configs(settings, interface=interface, channels=channels, bitrate=bitrate,
                          **kwargs)
    for address in sorted({(c["host"], c["port"]) for c in configs
                           if c["interface"] == "socketcand"}):
        _probe_socketcand(*address)
        # python-can's socketcand client logs a WARNING each time a read ends inside a frame
        # (hundreds a run at 1 kHz); it is not an error: the rest comes with the next read
        logging.getLogger("can.interfaces.socketcand.socketcand").setLevel(logging.ERROR)
    buses: list[can.BusABC] = []
    try:
        for index, config in enumerate(configs):
            config = dict(config)
            name, channel = config.pop("interface"), config.pop("channel")
            try:
                buses.append(can.Bus(channel, name, ignore_config=True, **config))
            except Exception as e:  # drivers raise anything: OSError, NameError…
                reason = _one_line(e)
                if not isinstance(e, (can.CanError, OSError)):
                    reason = f"{type(e).__name__}: {reason}"
                raise BusError(f"cannot open CAN bus {index} ({name} channel {channel!r}): "
                               f"{reason}") from e
    except BaseException:
        shutdown_buses(buses)
        raise
    return buses


def shutdown_buses(buses: Sequence[can.BusABC]) -> list[str]:
    """Shut every bus down, the last opened first, even if one fails; the failures, one line
    each (empty if none)."""
    failures = []
    for index in reversed(range(len(buses))):
        try:
            buses[index].shutdown()
        except Exception as e:  # noqa: BLE001 (said, and the other buses still shut down)
            failures.append(f"cannot shut down CAN bus {index} "
                            f"({buses[index].channel_info}): {_one_line(e)}")
    return failures


@contextlib.contextmanager
def buses_open(settings: BusSettings, *, interface: str | None = None,
               channels: Sequence[str] | None = None, bitrate: int | None = None,
               **kwargs: Any) -> Iterator[list[can.BusABC]]:
    """:func:`open_buses` as a context manager: every bus is shut down on exit, even if one
    shutdown fails. A failed shutdown is a :class:`BusError` after a clean exit; after an
    exception, that exception is what propagates."""
    buses = open_buses(settings, interface=interface, channels=channels, bitrate=bitrate,
                       **kwargs)
    try:
        yield buses
    except BaseException:
        shutdown_buses(buses)
        raise
    failures = shutdown_buses(buses)
    if failures:
        raise BusError("; ".join(failures))


def bus_description(settings: BusSettings, *, interface: str | None = None,
                    channels: Sequence[str] | None = None, bitrate: int | None = None,
                    **kwargs: Any) -> str:
    """``socketcan can0, can1, can2 at 1 Mbit/s`` (``… on 127.0.0.1:29536`` for socketcand),
    for messages; never raises on a bad interface (it says so instead)."""
    try:
        configs = bus_configs(settings, interface=interface, channels=channels,
                              bitrate=bitrate, **kwargs)
    except BusError as e:
        settings = with_overrides(settings, interface=interface, channels=channels,
                                  bitrate=bitrate)
        return (f"{', '.join(settings.channels)} at {_rate(settings.bitrate)} "
                f"({_one_line(e)})")
    first = configs[0]
    where = ""
    if first.get("host") is not None:
        where = f" on {first['host']}" + (f":{first['port']}" if first.get("port") else "")
    return (f"{first['interface']} {', '.join(str(c['channel']) for c in configs)}{where} at "
            f"{_rate(first['bitrate'])}")
