"""Lines through PyVISA, for instruments pyserial cannot reach (USB-TMC, GPIB, VXI-11, HiSLIP,
`::SOCKET`): the same contract as the pyserial link, its query loop LineLink's."""

from __future__ import annotations

import logging
from typing import Any

from hilmesh.stations.errors import DriverError, LinkDown
from hilmesh.stations.links.line import LineLink

log = logging.getLogger(__name__)


class VisaLink(LineLink):
    """Lines through a PyVISA resource: spacing, consecutive timeouts make it frozen, late
    replies drained, a dead connection is LinkDown. Message-based buses end a reply with their
    own END; on raw sockets the profile's terminator ends it."""

    def __init__(
        self,
        resource: Any,
        terminator: str,
        timeout: float,
        spacing: float,
        max_timeouts: int,
        where: str,
    ) -> None:
        import pyvisa

        super().__init__(terminator, timeout, spacing, max_timeouts, where)
        self.resource = resource
        self._errors = (pyvisa.errors.VisaIOError, pyvisa.errors.InvalidSession)
        self._timeout_code = pyvisa.constants.StatusCode.error_timeout
        resource.timeout = max(1.0, timeout * 1000.0)  # ms
        resource.read_termination = terminator
        resource.write_termination = ""

    def _write(self, line: bytes) -> None:
        try:
            self.resource.write_raw(line + self.end)
        except (*self._errors, OSError) as exc:
            raise LinkDown(f"{self.where}: instrument unreachable on write: {exc}") from None

    def close(self) -> None:
        try:
            self.resource.close()
        except (*self._errors, OSError) as exc:
            log.debug("%s: close: %s", self.where, exc)

    def _read(self) -> bytes | None:
        try:
            raw = bytes(self.resource.read_raw())
        except self._errors as exc:
            if getattr(exc, "error_code", None) == self._timeout_code:
                return None
            raise LinkDown(f"{self.where}: instrument unreachable on read: {exc}") from None
        except OSError as exc:
            raise LinkDown(f"{self.where}: instrument unreachable on read: {exc}") from None
        if raw.endswith(self.end):
            raw = raw[: -len(self.end)]
        return raw.rstrip(b"\r\n")


def open_visa(url: str, resource_name: str, backend: str | None, timeout: float) -> Any:
    """A PyVISA resource (pyvisa-py with `backend=@py`, else PyVISA's default library, which is
    a vendor VISA when one is installed); DriverError names what is missing."""
    try:
        import pyvisa
    except ImportError:
        raise DriverError(f"{url}: VISA needs PyVISA (pip install pyvisa pyvisa-py)") from None
    try:
        manager = pyvisa.ResourceManager(backend) if backend else pyvisa.ResourceManager()
    except (OSError, ValueError, pyvisa.errors.Error) as exc:
        raise DriverError(f"{url}: no VISA library ({backend or 'default'}): {exc}") from None
    try:
        return manager.open_resource(resource_name, timeout=max(1.0, timeout * 1000.0))
    except (OSError, ValueError, pyvisa.errors.Error) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise DriverError(f"{url}: cannot open instrument {resource_name}: {first}") from None
