"""Errors from instruments and cameras; the message is one line naming the problem and the fix."""

from __future__ import annotations


class DriverError(Exception):
    """Base of every driver error; built from a problem and an optional fix, printed as one line."""

    def __init__(self, problem: str, fix: str | None = None) -> None:
        self.problem = problem
        self.fix = fix
        super().__init__(f"{problem} — {fix}" if fix else problem)


class LinkError(DriverError):
    """The link to an instrument failed: nothing answered, or the answer never came."""


class ConnectionFailed(LinkError):
    """The instrument could not be reached, or the connection dropped and could not be restored."""


class InstrumentTimeout(LinkError):
    """The instrument did not reply within the timeout."""


class SCPIError(DriverError):
    """The instrument queued one or more errors after a command; `errors` holds every (code, message)."""

    def __init__(self, command: str, errors: list[tuple[int, str]], resource: str = "") -> None:
        self.command = command
        self.errors = list(errors)
        self.code, self.message = self.errors[0]
        listed = "; ".join(f'{code},"{text}"' for code, text in self.errors)
        where = f" on {resource}" if resource else ""
        super().__init__(
            f"instrument{where} reported {listed} after {command!r}",
            _fix_for(self.code),
        )


class InstrumentError(SCPIError):
    """The instrument refused a command (it queued an error and sent no reply): not a link problem."""

    def __init__(self, command: str, errors: list[tuple[int, str]], who: str, resource: str = "") -> None:
        super().__init__(command, errors, resource)
        listed = "; ".join(f"{code} {text}" for code, text in self.errors)
        self.problem = f"{who} refused {command!r}: {listed}"
        self.args = (f"{self.problem} — {self.fix}",)

    def __str__(self) -> str:
        return self.args[0]


def _fix_for(code: int) -> str:
    """Advice for the commonest SCPI error classes (-1xx command, -2xx execution, -3xx device)."""
    if code == -222:
        return ("the value is outside the instrument's range for the present settings (it was clipped); "
                "use a value within the limits")
    if code == -221:
        return "the setting conflicts with another one (function, load or unit); change that setting first"
    if -199 <= code <= -100:
        return "the command is not understood by this instrument; check its spelling against the manual"
    if code == -350:
        return "too many errors piled up unread; clear the instrument (*CLS) and retry"
    return "check the command and value against the instrument manual, then retry"


class WrongInstrument(DriverError):
    """The instrument at the resource is not the model the driver is for."""


class LimitExceeded(DriverError):
    """A requested value lies outside an instrument or safety limit; nothing was sent."""


class ReadbackMismatch(DriverError):
    """The value read back after a setting differs from the value set by more than the resolution."""


class BadReply(DriverError):
    """The instrument's reply could not be parsed as the expected type."""
