"""A plain Foxglove WebSocket client for tests (`websockets`, nothing from the SDK): it offers
foxglove.sdk.v1 unless told to offer other subprotocols (foxglove.websocket.v1, ...).

Text frames are JSON with an `op`; binary frames start with an opcode: 0x01 message data
(uint32 subscription id, uint64 timestamp ns, payload), 0x03 service call response (uint32
service id, uint32 call id, uint32 encoding length, encoding, payload). A reader thread files
everything so tests can wait on conditions.
"""

from __future__ import annotations

import json
import struct
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

from websockets.sync.client import ClientConnection, connect
from websockets.typing import Subprotocol

SUBPROTOCOL = "foxglove.sdk.v1"


class FoxClient:
    def __init__(self, url: str, subprotocols: Sequence[str] = (SUBPROTOCOL,)) -> None:
        self._cm = connect(
            url,
            subprotocols=[Subprotocol(p) for p in subprotocols],
            proxy=None,
            open_timeout=10,
            max_size=None,
        )
        self.ws: ClientConnection = self._cm.__enter__()
        self.cond = threading.Condition()
        self.text: list[dict[str, Any]] = []
        self.messages: dict[int, list[tuple[int, Any]]] = {}  # subscription -> (ns, json)
        self.responses: dict[int, Any] = {}  # call id -> json reply
        self.failures: dict[int, str] = {}  # call id -> message
        self.channels: dict[str, dict[str, Any]] = {}  # topic -> advertised channel
        self.services: dict[str, dict[str, Any]] = {}  # name -> advertised service
        self._sub_ids: dict[str, int] = {}
        self._next = 1
        self.closed = False
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        try:
            for frame in self.ws:
                with self.cond:
                    self._file(frame)
                    self.cond.notify_all()
        except Exception:
            pass
        finally:
            with self.cond:
                self.closed = True
                self.cond.notify_all()

    def _file(self, frame: str | bytes) -> None:
        if isinstance(frame, str):
            msg = json.loads(frame)
            self.text.append(msg)
            if msg.get("op") == "advertise":
                for ch in msg["channels"]:
                    self.channels[ch["topic"]] = ch
            elif msg.get("op") == "advertiseServices":
                for s in msg["services"]:
                    self.services[s["name"]] = s
            elif msg.get("op") == "serviceCallFailure":
                self.failures[msg["callId"]] = msg["message"]
            return
        op = frame[0]
        if op == 0x01:
            sub, ns = struct.unpack_from("<IQ", frame, 1)
            self.messages.setdefault(sub, []).append((ns, json.loads(frame[13:])))
        elif op == 0x03:
            _service, call, n = struct.unpack_from("<III", frame, 1)
            self.responses[call] = json.loads(frame[13 + n :])

    def wait(self, pred: Callable[[], Any], timeout: float, what: str) -> Any:
        deadline = time.monotonic() + timeout
        with self.cond:
            while True:
                value = pred()
                if value:
                    return value
                left = deadline - time.monotonic()
                if left <= 0 or self.closed:
                    raise AssertionError(f"timed out after {timeout} s waiting for {what}")
                self.cond.wait(min(left, 0.1))

    def subscribe(self, *topics: str) -> dict[str, int]:
        subs = []
        for topic in topics:
            sub = self._next
            self._next += 1
            self._sub_ids[topic] = sub
            subs.append({"id": sub, "channelId": self.channels[topic]["id"]})
        self.send_text({"op": "subscribe", "subscriptions": subs})
        return {t: self._sub_ids[t] for t in topics}

    def of(self, topic: str) -> list[Any]:
        with self.cond:
            return [m for _ns, m in self.messages.get(self._sub_ids[topic], [])]

    def stamped(self, topic: str) -> list[tuple[int, Any]]:
        """(timestamp ns of the data frame, message) of every message on `topic`."""
        with self.cond:
            return list(self.messages.get(self._sub_ids[topic], []))

    def send_text(self, body: dict[str, Any] | str) -> None:
        self.ws.send(body if isinstance(body, str) else json.dumps(body))

    def send_bytes(self, data: bytes) -> None:
        self.ws.send(data)

    def call(self, service: str, request: dict[str, Any] | bytes, call_id: int) -> None:
        sid = self.services[service]["id"]
        payload = request if isinstance(request, bytes) else json.dumps(request).encode()
        enc = b"json"
        self.ws.send(b"\x02" + struct.pack("<III", sid, call_id, len(enc)) + enc + payload)

    def result(self, call_id: int, timeout: float = 10.0) -> tuple[str, Any]:
        """("ok", reply) or ("failed", message)."""

        def done() -> tuple[str, Any] | None:
            if call_id in self.responses:
                return ("ok", self.responses[call_id])
            if call_id in self.failures:
                return ("failed", self.failures[call_id])
            return None

        return self.wait(done, timeout, f"the answer to call {call_id}")

    def close(self) -> None:
        try:
            self._cm.__exit__(None, None, None)
        finally:
            self._reader.join(timeout=5)
