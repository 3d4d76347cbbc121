"""Typed failures of the PX4 link, each carrying the autopilot's own reason.

Why: a bare ``ActionError: COMMAND_DENIED`` tells a pilot nothing.  PX4
explains refusals in STATUSTEXT ("Arming denied: Resolve system health
failures first"), so every exception here keeps the MAVSDK result *and* the
texts the autopilot sent around the time of the failure.
"""

from __future__ import annotations

from collections.abc import Sequence


class FlightstackError(Exception):
    """Base of every error raised by :mod:`flightstack`.

    ``result`` is the MAVSDK result name (e.g. ``"COMMAND_DENIED"``) when
    MAVSDK gave one, ``status_texts`` the STATUSTEXTs PX4 sent meanwhile.
    """

    def __init__(self, message: str, *, result: str | None = None, status_texts: Sequence[str] = ()) -> None:
        self.message = message
        self.result = result
        self.status_texts = tuple(status_texts)
        super().__init__(self._render())

    def _render(self) -> str:
        text = self.message
        if self.result:
            text += f" (MAVSDK result: {self.result})"
        if self.status_texts:
            text += "; autopilot said: " + " | ".join(self.status_texts)
        return text


class ConnectionFailed(FlightstackError):
    """The connection URL was unusable or no autopilot answered in time."""


class HealthTimeout(FlightstackError):
    """The vehicle did not become ready in time; ``missing`` names what is missing."""

    def __init__(self, message: str, missing: Sequence[str], **kwargs) -> None:
        self.missing = tuple(missing)
        super().__init__(message, **kwargs)


class CommandRejected(FlightstackError):
    """An action (arm, takeoff, land...) was refused or had no effect."""


class ModeChangeRejected(CommandRejected):
    """A mode change was acknowledged but the mode never changed.

    PX4 answers DO_SET_MODE twice; MAVSDK reports the first ACK (always
    ACCEPTED), so the only proof is the flight mode seen in telemetry.
    """

    def __init__(self, message: str, *, expected: str, actual: str, **kwargs) -> None:
        self.expected = expected
        self.actual = actual
        super().__init__(message, **kwargs)


class SetpointRejected(FlightstackError):
    """A setpoint failed validation and was not sent; ``reason`` says why."""

    def __init__(self, reason: str) -> None:
        self.reason = reason
        super().__init__(f"setpoint refused: {reason}")


class OffboardSessionEnded(FlightstackError):
    """The offboard session no longer commands the vehicle; ``reason`` says why.

    Raised by :meth:`OffboardSession.set` after a pilot, GCS or failsafe
    took the vehicle out of OFFBOARD, or after a link loss.
    """

    def __init__(self, reason: str, **kwargs) -> None:
        self.reason = reason
        super().__init__(f"offboard session ended: {reason}", **kwargs)


class MissionTransferError(FlightstackError):
    """A mission upload, download, clear or start failed (``mission.errors.MissionError`` is the planner's, about the route)."""


class InvalidMission(MissionTransferError):
    """The mission items are malformed (seq gaps, non-finite values, no current item)."""


class ParameterError(FlightstackError):
    """A parameter could not be read or written; ``name`` says which."""

    def __init__(self, message: str, *, name: str, **kwargs) -> None:
        super().__init__(message, **kwargs)
        self.name = name
