"""A profile's commands over a line transport: setpoints written only when they change and
read back, numbers parsed strictly, the error queue drained, compound replies split. The protocol
layer under the SCPI driver (scpi.py), which adds the Driver lifecycle and the step."""

from __future__ import annotations

import math

from hilmesh.stations.errors import DriverError
from hilmesh.stations.links import scpi_line
from hilmesh.stations.links.line import LineLink
from hilmesh.stations.links.scpi_profile import Profile

MAX_ERRORS = 32  # error-queue entries read before the queue counts as stuck


class ScpiSession:
    """The command helpers of one SCPI instrument; `link` is None while closed."""

    url: str
    profile: Profile
    link: LineLink | None
    _written: dict[str, float]

    def read_number(self, operation: str) -> float:
        """Query an operation of the profile and parse the one number of its reply."""
        return self._read(self.profile.commands[operation])

    def _fields(self, line: str, expected: int, retry: str | None = None) -> list[str]:
        link = self._link()
        reply = link.query(line, retry=retry if retry != line else None)
        fields = scpi_line.responses(reply)
        if len(fields) != expected:
            link.garbage += 1
            raise DriverError(
                f"{self.url}: {len(fields)} replies to {expected} queries of {line!r}: "
                f"{reply[:80]!r}{self._why()}"
            )
        return fields

    def _signed(self, signal: str, value: float) -> float:
        if signal == "I" and self.profile.measured_current == "source_positive":
            return 0.0 - value  # battery convention: + = discharge = the instrument sinks
        return value

    def _link(self) -> LineLink:
        if self.link is None:
            raise DriverError(f"{self.url}: not open")
        return self.link

    def _send(self, operation: str, value: float | None = None) -> None:
        self._link().send(self.profile.command(operation, value))

    def _read(self, line: str) -> float:
        return self._number(self._link().query(line), line)

    def _number(self, reply: str, line: str) -> float:
        match = self.profile.number.fullmatch(reply)
        value = float(match.group(1)) if match else math.nan
        if not math.isfinite(value):
            self._link().garbage += 1
            raise DriverError(f"{self.url}: garbage reply to {line!r}: {reply[:60]!r}")
        return value

    def _set(self, name: str, value: float) -> float:
        """Write a setpoint unless the instrument already holds it; read it back; return that."""
        setpoint = self.profile.setpoints.get(name)
        if setpoint is None:
            raise DriverError(f"{self.url}: profile {self.profile.name} has no {name} setpoint")
        text = self.profile.format(value)
        sent = float(text)
        if self._written.get(name) == sent:
            return sent
        self._written.pop(name, None)
        self._link().send(setpoint.set.format(value=text))
        read = self._read(setpoint.get)
        if not self.profile.close_enough(sent, read):
            raise DriverError(f"{self.url}: {name} set to {text}, reads back {read:g}{self._why()}")
        self._written[name] = sent
        return read

    def _confirm_output(self, on: bool) -> None:
        if "output" not in self.profile.commands:
            return
        reply = self._link().query(self.profile.commands["output"])
        pattern = self.profile.on if on else self.profile.off
        if not pattern.fullmatch(reply):
            other = self.profile.off if on else self.profile.on
            if not other.fullmatch(reply):
                self._link().garbage += 1
            raise DriverError(
                f"{self.url}: output did not turn {'on' if on else 'off'}: "
                f"{reply[:60]!r}{self._why()}"
            )

    def _entries(self, reply: str) -> list[str]:
        """An error-queue reply read in a compound line, and when it is not 0 the rest of the
        queue: every entry found (none when the queue was empty)."""
        match = self.profile.error.fullmatch(reply)
        if match is None:
            self._link().garbage += 1
            raise DriverError(f"{self.url}: garbage error-queue reply: {reply[:60]!r}")
        if int(match.group(1)) == 0:
            return []
        return [f"{match.group(1)} {match.group(2)}", *self._drain_errors()]

    def _drain_errors(self) -> list[str]:
        """Read the error queue until it reports no error; the entries found."""
        link = self._link()
        found: list[str] = []
        for _ in range(MAX_ERRORS):
            reply = link.query(self.profile.commands["error"])
            match = self.profile.error.fullmatch(reply)
            if match is None:
                link.garbage += 1
                raise DriverError(f"{self.url}: garbage error-queue reply: {reply[:60]!r}")
            if int(match.group(1)) == 0:
                return found
            found.append(f"{match.group(1)} {match.group(2)}")
        raise DriverError(f"{self.url}: error queue does not empty: {'; '.join(found[-3:])}")

    def _why(self) -> str:
        """` (instrument: ...)` with what the error queue holds, for a refusal's message."""
        errors = self._drain_errors()
        return f" (instrument: {'; '.join(errors)})" if errors else ""

    def _check_errors(self, after: str) -> None:
        errors = self._drain_errors()
        if errors:
            raise DriverError(f"{self.url}: instrument reports after {after}: {'; '.join(errors)}")
