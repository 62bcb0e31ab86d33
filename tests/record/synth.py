"""Small logs written through McapLog, with known content, for the record tests."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

from hilmesh.mesh.codec import Message, encode, encode_obj, make_event
from hilmesh.record.mcaplog import McapLog

T0 = 1_700_000_000_000_000_000  # a fixed log-time origin (ns), so tests do not depend on the clock
STEP_NS = 10_000_000  # 10 ms


def step_payload(k: int, signals: dict[str, float], src: str = "") -> bytes:
    return encode(Message(k, k * 0.01, signals, src))


def write_log(
    out_dir: Path,
    messages: Iterable[tuple[str, bytes, int, int]],
    prefix: str = "test",
    **kw: object,
) -> Path:
    """Write (topic, payload, log_time, publish_time) tuples; return the file's path."""
    log = McapLog(out_dir, prefix, **kw)  # type: ignore[arg-type]
    path = log.start()
    for topic, payload, log_time, publish_time in messages:
        log.put(topic, payload, log_time, publish_time)
    stats = log.close()
    assert stats.error == "", stats.error
    return path


def battery_run(
    n: int,
    hardware_until: int | None = None,
    rig: str = "demo",
    offset: float = 0.0,
) -> list[tuple[str, bytes, int, int]]:
    """A battery binding over n steps: sim/battery/in, station meas, sim/battery/out (source
    "hardware" until `hardware_until`, then "model"), the shadow model sim/battery/model, and an
    event every 100 steps. V_hw = V_model + offset + 0.1*sin-like ripple."""
    out = []
    for k in range(n):
        t = T0 + k * STEP_NS
        model_v = 372.5 - 0.01 * k
        ripple = 0.1 if k % 2 else -0.1
        hw_v = model_v + offset + ripple
        src = "hardware" if hardware_until is None or k < hardware_until else "model"
        out_v = hw_v if src == "hardware" else model_v
        out.append(
            (f"hil/{rig}/sim/battery/in", step_payload(k, {"I": 10.0 + k % 7}, "simhost"), t, t)
        )
        out.append(
            (
                f"hil/{rig}/station/cycler/meas",
                step_payload(k, {"V": hw_v / 30}, "cycler"),
                t + 1000,
                t + 500,
            )
        )
        out.append(
            (f"hil/{rig}/sim/battery/out", step_payload(k, {"V": out_v}, src), t + 2000, t + 1500)
        )
        out.append(
            (
                f"hil/{rig}/sim/battery/model",
                step_payload(k, {"V": model_v}, "model"),
                t + 2000,
                t + 1500,
            )
        )
        if k % 100 == 0:
            kind = "deadline_miss" if k % 200 else "transfer"
            ev = encode_obj(make_event(kind, "coordinator", k=k, binding="battery"))
            out.append((f"hil/{rig}/event/coordinator", ev, t + 3000, t + 3000))
    return out
