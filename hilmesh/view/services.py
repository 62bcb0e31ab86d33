"""The `ctl` verbs as Foxglove services: switch, online, offline, arm, reset.

Each request is JSON (`{"binding": NAME}`, plus `"to": "hardware" | "model"` for switch) and
goes to the coordinator's `coordinator/ctl` queryable, exactly as `hilmesh ctl` sends it. A
refused or malformed request fails the call with one sentence, which Foxglove shows.
"""

from __future__ import annotations

import difflib
import json
from collections.abc import Callable, Sequence
from typing import Any

from hilmesh.display.schemas import request_schema
from hilmesh.errors import HilmeshError
from hilmesh.mesh.vocab import Source

OPS: tuple[str, ...] = ("switch", "online", "offline", "arm", "reset")


class RequestError(HilmeshError):
    """A service request that is not one the coordinator could act on."""


def service_name(rig: str, op: str) -> str:
    return f"/hil/{rig}/ctl/{op}"


def did_you_mean(name: str, known: Sequence[str]) -> str:
    """`; did you mean 'x'?` when a known name is close, else ``."""
    close = difflib.get_close_matches(name, list(known), n=1)
    return f"; did you mean {close[0]!r}?" if close else ""


def parse_request(op: str, payload: bytes, encoding: str, bindings: Sequence[str]) -> dict:
    """The coordinator request of one service call, or RequestError saying what is wrong."""
    if op not in OPS:
        raise RequestError(f"unknown service {op!r} (services: {', '.join(OPS)})")
    if encoding != "json":
        raise RequestError(f"requests are JSON, got encoding {encoding!r}")
    try:
        body = json.loads(payload.decode("utf-8")) if payload.strip() else {}
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RequestError(f"request is not JSON ({exc})") from None
    if not isinstance(body, dict):
        raise RequestError(f"request must be a JSON object, got {type(body).__name__}")
    binding = body.get("binding")
    if not isinstance(binding, str) or not binding:
        raise RequestError(f'request needs "binding" (bindings: {", ".join(bindings)})')
    if binding not in bindings:
        raise RequestError(
            f"unknown binding {binding!r} (bindings: {', '.join(bindings)})"
            + did_you_mean(binding, bindings)
        )
    req: dict[str, Any] = {"op": op, "binding": binding}
    if op == "switch":
        to = body.get("to")
        if to not in (Source.HARDWARE, Source.MODEL):
            raise RequestError(
                f'switch needs "to": "{Source.HARDWARE}" or "{Source.MODEL}", got {to!r}'
            )
        req["to"] = to
    extra = sorted(set(body) - {"binding", "to"})
    if extra:
        raise RequestError(f"unexpected field(s) {', '.join(extra)}")
    return req


def make_services(
    rig: str,
    bindings: Sequence[str],
    call: Callable[[dict[str, Any]], dict[str, Any]],
    note: Callable[[str], None] = lambda line: None,
) -> list[Any]:
    """foxglove Services, one per verb; `call(req)` asks the coordinator and returns its reply."""
    import foxglove
    from foxglove.websocket import Service, ServiceSchema

    services = []
    for op in OPS:

        def handler(request: Any, op: str = op) -> bytes:
            try:
                req = parse_request(op, bytes(request.payload), request.encoding, bindings)
                reply = call(req)
            except HilmeshError as exc:
                note(f"refused {op} from client {request.client_id}: {exc}")
                raise RequestError(str(exc)) from None
            if not reply.get("ok", False):
                why = str(reply.get("error", "refused"))
                note(f"coordinator refused {op} {req['binding']}: {why}")
                raise RequestError(why)
            note(
                f"{op} {req['binding']}{' to ' + req['to'] if 'to' in req else ''} "
                f"(client {request.client_id}): source {reply.get('source')}, "
                f"state {reply.get('state')}"
            )
            return json.dumps(reply, default=str).encode()

        schema = request_schema(op)
        services.append(
            Service(
                service_name(rig, op),
                schema=ServiceSchema(
                    f"hilmesh.ctl.{op}",
                    request=foxglove.MessageSchema(
                        encoding="json",
                        schema=foxglove.Schema(
                            name=f"hilmesh.ctl.{op}.request",
                            encoding="jsonschema",
                            data=json.dumps(schema).encode(),
                        ),
                    ),
                ),
                handler=handler,
            )
        )
    return services
