"""MAVSDK's C++ core prints every debug line to stderr; this sends them to Python logging
(logger ``mavsdk``) instead, so a command's own output stays readable and ``-v`` or a log
handler can still show them."""

from __future__ import annotations

import logging

__all__ = ["route_mavsdk_logs"]


_routed = False


def route_mavsdk_logs() -> None:
    """Once per process: subscribing again frees the ctypes callback the C core may be
    calling from another thread at that moment (seen: a TypeError inside mavsdk_create)."""
    global _routed
    if _routed:
        return
    try:
        from mavsdk.logging import LogLevel, log_subscribe
    except ImportError:  # pragma: no cover - older bindings
        return
    mavsdk_log = logging.getLogger("mavsdk")
    levels = {LogLevel.DEBUG: logging.DEBUG, LogLevel.INFO: logging.INFO, LogLevel.WARN: logging.WARNING, LogLevel.ERROR: logging.ERROR}

    def handler(level, message, _file, _line) -> bool:
        mavsdk_log.log(levels.get(level, logging.INFO), "%s", message)
        return True

    log_subscribe(handler)
    _routed = True
