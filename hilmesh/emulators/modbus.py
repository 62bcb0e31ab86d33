"""A Modbus TCP server simulating the sub-device of a fuel-cell bench: H2 valve, temperature.

A fuel-cell bench is driven through its electronic load (SCPI) and a Modbus sub-device;
this is that sub-device, so the `fc+tcp` driver runs end to end without
hardware. The wire side is a minimal Modbus TCP (MBAP) server written against the protocol
specification, so the driver's client (pymodbus) is checked against an independent
implementation. Function codes 1 (read coils), 3 (read holding), 4 (read input), 5 (write coil)
and 6 (write register); anything else is exception 1, an address outside the map exception 2,
another unit id exception 11 (gateway target did not respond).

Register map (unit `unit`, default 1): hilmesh.stations.drivers.fcbench_map, the table the
`fc+tcp` driver reads too: coil 0 the H2 valve, coil 1 "temperature follows the ratio feed";
holding (and input) 0 the stack temperature (0.1 degC), 1 the H2 pressure after the valve
(0.01 bar), 10 the load power feed (10 W, written by a harness; `--load` polls an instrument),
11 the model's temperature ratio feed (1e-4); 20-21 the test block of physical faults (the
kinds taken and those active, one bit each, hilmesh.stations.drivers.physical_wire): `starve`
is a failed H2 supply, the valve reads closed whatever is written and the pressure is 0.

The temperature either follows the ratio feed, T = T_amb + ratio * (T_hot - T_amb), or warms
first-order (time constant tau) toward T_amb + (T_hot - T_amb) * min(1, P / P_full) while the
valve is open and power is drawn, and cools toward T_amb otherwise.

`python -m hilmesh.emulators.modbus --port 0 [--load 127.0.0.1:PORT]` prints
`hilmesh modbus-sim: tcp 127.0.0.1:PORT` when it serves, and stops on SIGTERM/SIGINT.
"""

from __future__ import annotations

import argparse
import math
import signal
import socket
import socketserver
import struct
import sys
import threading
import time
from dataclasses import dataclass

from hilmesh.stations.drivers import fcbench_map as regmap
from hilmesh.stations.drivers.physical_wire import mask, unmask

VALVE, FOLLOW = regmap.VALVE.address, regmap.FOLLOW.address
TEMPERATURE, PRESSURE = regmap.TEMPERATURE.address, regmap.PRESSURE.address
LOAD_FEED, RATIO_FEED = regmap.LOAD_FEED.address, regmap.RATIO_FEED.address
WRITABLE, N_COILS, N_REGISTERS = regmap.WRITABLE, regmap.N_COILS, regmap.N_REGISTERS
FAULT_ACTIVE = regmap.FAULT_ACTIVE.address
KINDS = ("starve",)
"""The physical faults the bench takes (its test block)."""


@dataclass
class Thermal:
    """The bench's simple physics (degC, bar, W, s)."""

    T_amb: float = 25.0
    T_hot: float = 70.0
    tau: float = 20.0
    P_full: float = 5000.0
    p_supply: float = 3.0
    droop: float = 0.1  # fraction of supply pressure lost at P_full


class BenchSim:
    """The sub-device's state, one lock; `tick(dt)` moves the temperature and pressure on."""

    def __init__(self, unit: int = 1, thermal: Thermal | None = None) -> None:
        self.unit = unit
        self.thermal = thermal or Thermal()
        self.lock = threading.Lock()
        self.coils = [False] * N_COILS
        self.registers = [0] * N_REGISTERS
        self.temperature = self.thermal.T_amb
        self.requests = 0
        self.registers[regmap.FAULT_KINDS.address] = mask(KINDS)
        self._publish()

    @property
    def faults(self) -> tuple[str, ...]:
        """The physical faults active now (written to the test block)."""
        return unmask(self.registers[regmap.FAULT_ACTIVE.address] & mask(KINDS))

    def valve_open(self) -> bool:
        """The valve as it is: a starved supply keeps it closed whatever was written."""
        return self.coils[VALVE] and "starve" not in self.faults

    # -- physics -----------------------------------------------------------------------------
    def tick(self, dt: float) -> None:
        with self.lock:
            th = self.thermal
            power = regmap.LOAD_FEED.value(self.registers[LOAD_FEED])
            if self.coils[FOLLOW]:
                ratio = min(1.0, regmap.RATIO_FEED.value(self.registers[RATIO_FEED]))
                self.temperature = th.T_amb + ratio * (th.T_hot - th.T_amb)
            else:
                drawn = self.valve_open() and power > 0
                share = min(1.0, power / th.P_full) if drawn else 0.0
                target = th.T_amb + (th.T_hot - th.T_amb) * share
                self.temperature = target + (self.temperature - target) * math.exp(-dt / th.tau)
            self._publish()

    def _publish(self) -> None:
        th = self.thermal
        share = min(1.0, regmap.LOAD_FEED.value(self.registers[LOAD_FEED]) / th.P_full)
        pressure = th.p_supply * (1.0 - th.droop * share) if self.valve_open() else 0.0
        self.registers[TEMPERATURE] = regmap.TEMPERATURE.word(self.temperature)
        self.registers[PRESSURE] = regmap.PRESSURE.word(pressure)

    def feed_power(self, watts: float) -> None:
        with self.lock:
            self.registers[LOAD_FEED] = regmap.LOAD_FEED.word(max(0.0, watts))

    # -- protocol ----------------------------------------------------------------------------
    def handle(self, unit: int, pdu: bytes) -> bytes:
        """The response PDU to one request PDU."""
        fc = pdu[0] if pdu else 0
        if unit != self.unit:
            return bytes((fc | 0x80, 0x0B))
        if fc not in (1, 3, 4, 5, 6) or len(pdu) != 5:
            return bytes((fc | 0x80, 0x01))
        address, value = struct.unpack(">HH", pdu[1:5])
        with self.lock:
            self.requests += 1
            if fc == 1:
                if value < 1 or address + value > N_COILS:
                    return bytes((fc | 0x80, 0x02))
                coils = [*self.coils]
                coils[VALVE] = self.valve_open()
                bits = sum(1 << i for i in range(value) if coils[address + i])
                data = bits.to_bytes((value + 7) // 8, "little")
                return bytes((fc, len(data))) + data
            if fc in (3, 4):
                if value < 1 or address + value > N_REGISTERS:
                    return bytes((fc | 0x80, 0x02))
                regs = self.registers[address : address + value]
                return bytes((fc, 2 * value)) + struct.pack(f">{value}H", *regs)
            if fc == 5:
                if address >= N_COILS or value not in (0x0000, 0xFF00):
                    return bytes((fc | 0x80, 0x02 if address >= N_COILS else 0x03))
                self.coils[address] = value == 0xFF00
                self._publish()
                return pdu
            if address not in WRITABLE:
                return bytes((fc | 0x80, 0x02))
            if address == FAULT_ACTIVE and value & ~mask(KINDS):
                return bytes((fc | 0x80, 0x03))  # a fault this bench cannot have
            self.registers[address] = value
            self._publish()
            return pdu


class _Handler(socketserver.BaseRequestHandler):
    def handle(self) -> None:
        sock: socket.socket = self.request
        sim: BenchSim = self.server.sim  # type: ignore[attr-defined]
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        while True:
            header = _recv_exact(sock, 7)
            if header is None:
                return
            tid, proto, length, unit = struct.unpack(">HHHB", header)
            if proto != 0 or not 2 <= length <= 254:
                return  # not Modbus TCP: drop the connection, as devices do
            pdu = _recv_exact(sock, length - 1)
            if pdu is None:
                return
            reply = sim.handle(unit, pdu)
            sock.sendall(struct.pack(">HHHB", tid, 0, len(reply) + 1, unit) + reply)


def _recv_exact(sock: socket.socket, n: int) -> bytes | None:
    data = b""
    while len(data) < n:
        try:
            chunk = sock.recv(n - len(data))
        except OSError:
            return None
        if not chunk:
            return None
        data += chunk
    return data


class _TcpServer(socketserver.ThreadingTCPServer):
    daemon_threads = True
    allow_reuse_address = True


class ModbusSim:
    """BenchSim served on 127.0.0.1:port with a ticking thread; a context manager."""

    def __init__(
        self,
        port: int = 0,
        unit: int = 1,
        thermal: Thermal | None = None,
        period: float = 0.02,
        load: str | None = None,
    ) -> None:
        self.bench = BenchSim(unit, thermal)
        self.period = period
        self.load = load
        self.server = _TcpServer(("127.0.0.1", port), _Handler)
        self.server.sim = self.bench  # type: ignore[attr-defined]
        self.port = int(self.server.server_address[1])
        self._stop = threading.Event()
        self._threads = [
            threading.Thread(target=self.server.serve_forever, args=(0.05,), daemon=True),
            threading.Thread(target=self._ticker, daemon=True),
        ]

    def start(self) -> ModbusSim:
        for thread in self._threads:
            thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self.server.shutdown()
        self.server.server_close()
        for thread in self._threads:
            thread.join(timeout=2.0)

    def __enter__(self) -> ModbusSim:
        return self.start()

    def __exit__(self, *_: object) -> None:
        self.stop()

    def _ticker(self) -> None:
        poller = _LoadPoller(self.load) if self.load else None
        last = time.monotonic()
        while not self._stop.wait(self.period):
            now = time.monotonic()
            if poller is not None:
                watts = poller.power()
                if watts is not None:
                    self.bench.feed_power(watts)
            self.bench.tick(now - last)
            last = now
        if poller is not None:
            poller.close()


class _LoadPoller:
    """Reads the power an instrument-sim load draws (`MEAS:POW?`), reconnecting when needed."""

    def __init__(self, address: str) -> None:
        host, _, port = address.rpartition(":")
        self.address = (host or "127.0.0.1", int(port))
        self.sock: socket.socket | None = None

    def power(self) -> float | None:
        try:
            if self.sock is None:
                self.sock = socket.create_connection(self.address, timeout=0.5)
            self.sock.sendall(b"MEAS:POW?\n")
            reply = b""
            while not reply.endswith(b"\n"):
                chunk = self.sock.recv(256)
                if not chunk:
                    raise OSError("closed")
                reply += chunk
            return abs(float(reply.decode("ascii")))
        except (OSError, ValueError):
            self.close()
            return None

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hilmesh.emulators.modbus")
    parser.add_argument("--port", type=int, default=0, help="TCP port on 127.0.0.1 (0: any)")
    parser.add_argument("--unit", type=int, default=1, help="Modbus unit id (default 1)")
    parser.add_argument("--load", metavar="HOST:PORT", help="instrument-sim load to poll for P")
    parser.add_argument("--t-hot", type=float, default=70.0, help="hot stack temperature, degC")
    parser.add_argument("--tau", type=float, default=20.0, help="warm-up time constant, s")
    args = parser.parse_args(argv)
    thermal = Thermal(T_hot=args.t_hot, tau=args.tau)
    sim = ModbusSim(args.port, args.unit, thermal, load=args.load)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    with sim:
        print(f"hilmesh modbus-sim: tcp 127.0.0.1:{sim.port}", flush=True)
        while not stop.wait(0.5):
            pass
    print(f"hilmesh modbus-sim: stopped after {sim.bench.requests} requests", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
