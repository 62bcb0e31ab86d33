"""The CAN driver against simulated devices on python-can's `virtual` bus, in one process.

What the driver did is read off the bus by a third node that records every frame (the way a
bus logger would), and off the simulated device's own state. Bad input is made for real: a
scripted sender puts corrupted, repeated and error frames on the bus.
"""

from __future__ import annotations

import contextlib
import itertools
import threading
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import can
import pytest

from hilmesh.components import registry
from hilmesh.emulators.can.device import CanDevice
from hilmesh.errors import ConfigError
from hilmesh.stations.drivers import DriverError, driver_for_url
from hilmesh.stations.drivers.can.driver import CanDriver
from hilmesh.stations.drivers.can.frames import FrameCodec
from hilmesh.stations.drivers.can.mapping import load_map
from tests.conftest import wait_until

pytestmark = pytest.mark.timeout(30)
MOTOR, BATTERY = "induction-35kw", "odyssey-pc680"


class Recorder(can.Listener):
    """Every frame on the bus, decoded with the map, with its arrival time."""

    def __init__(self, canmap: Any) -> None:
        self.map = canmap
        self.frames: list[tuple[float, str, dict[str, Any], bytes]] = []
        self.lock = threading.Lock()

    def on_message_received(self, msg: can.Message) -> None:
        if msg.is_error_frame:
            return
        try:
            message = self.map.db.get_message_by_frame_id(msg.arbitration_id)
        except KeyError:
            return
        decoded = message.decode(bytes(msg.data), decode_choices=False)
        with self.lock:
            self.frames.append((time.monotonic(), message.name, decoded, bytes(msg.data)))

    def of(self, name: str) -> list[dict[str, Any]]:
        with self.lock:
            return [d for _, n, d, _ in self.frames if n == name]


@dataclass
class Bench:
    channel: str
    device: CanDevice | None
    recorder: Recorder
    buses: list[can.BusABC] = field(default_factory=list)

    def url(self, map_name: str = "motor-inverter", extra: str = "") -> str:
        return f"can+virtual://{self.channel}?map={map_name}{extra}"

    def driver(self, map_name: str = "motor-inverter", extra: str = "") -> CanDriver:
        driver = driver_for_url(self.url(map_name, extra))
        assert isinstance(driver, CanDriver)
        return driver

    def bus(self) -> can.BusABC:
        bus = can.Bus(interface="virtual", channel=self.channel)
        self.buses.append(bus)
        return bus


@contextlib.contextmanager
def bench(map_name: str, rating: str | None, **device: Any) -> Iterator[Bench]:
    channel = f"test-{uuid.uuid4().hex[:8]}"
    canmap = load_map(map_name)
    dev_bus = can.Bus(interface="virtual", channel=channel)
    rec_bus = can.Bus(interface="virtual", channel=channel)
    recorder = Recorder(canmap)
    notifier = can.Notifier(rec_bus, [recorder], timeout=0.05)
    dev = None
    if rating is not None:
        dev = CanDevice(dev_bus, canmap, registry.model(registry.rating(rating)), **device)
        dev.start()
    b = Bench(channel, dev, recorder, [dev_bus, rec_bus])
    try:
        yield b
    finally:
        if dev is not None:
            dev.stop()
        notifier.stop()
        for bus in b.buses:
            bus.shutdown()


@pytest.fixture
def motor() -> Iterator[Bench]:
    # The inverter's command timeout at 1 s, not its 0.1 s default: on a loaded machine the
    # driver's sending thread can pause longer than 0.1 s between two tests' steps, and a test
    # that is not about the timeout would see it latch.
    with bench("motor-inverter", MOTOR, cmd_timeout=1.0) as b:
        yield b


@pytest.fixture
def battery() -> Iterator[Bench]:
    with bench("bms-battery", BATTERY, conditions={"SOC": 0.8}) as b:
        yield b


def model_out(theta: float, omega: float, v: float) -> dict[str, float]:
    model = registry.model(registry.rating(MOTOR))
    return model.step(None, {"theta": theta, "Omega": omega, "V": v}, 0.0)[1]


def test_handshake_steps_and_safe_state_on_the_bus(motor: Bench) -> None:
    driver = motor.driver(extra="&wait=next")
    driver.open()
    assert driver.info()["state"] == "STANDBY"
    got = driver.exchange({"theta": 0.5, "Omega": 100.0, "V": 300.0}, 0.0)
    assert driver.info()["state"] == "RUN"
    want = model_out(0.5, 100.0, 300.0)
    assert got["T"] == pytest.approx(want["T"], abs=0.01)  # 0.01 N*m per bit
    assert got["I"] == pytest.approx(want["I"], abs=0.01)
    assert got["V"] == pytest.approx(300.0) and got["Omega"] == pytest.approx(100.0, abs=0.06)
    driver.close()
    assert motor.device is not None and motor.device.observe()["mode"] == 0.0
    commands = motor.recorder.of("INV_Command")
    modes = [int(d["INV_ModeRequest"]) for d in commands]
    assert modes[0] == 0 and modes[-1] == 0
    assert [m for i, m in enumerate(modes) if i == 0 or m != modes[i - 1]] == [0, 1, 2, 0]
    first_run = modes.index(2)

    def state_changes() -> list[int]:
        states = [int(d["INV_State"]) for d in motor.recorder.of("INV_Status")]
        return [s for i, s in enumerate(states) if i == 0 or s != states[i - 1]]

    # The logger's thread may hear the inverter's last status a moment after the close.
    wait_until(lambda: state_changes()[-1:] == [0] and len(state_changes()) > 1, 5.0)
    assert state_changes() == [0, 1, 2, 0]
    # The safe sequence: torque request 0 while still in RUN, then the standby request.
    after = commands[first_run:]
    zero = next(i for i, d in enumerate(after) if d["INV_TorqueRequest"] == 0.0 and i > 0)
    assert all(int(d["INV_ModeRequest"]) == 2 for d in after[:zero])
    assert int(after[-1]["INV_ModeRequest"]) == 0 and after[-1]["INV_TorqueRequest"] == 0.0
    # Every frame the driver sent advanced its counter by one and carries a valid CRC.
    check = FrameCodec(
        load_map("motor-inverter").db, load_map("motor-inverter").commands["INV_Command"]
    )
    raw = [data for _, name, _, data in motor.recorder.frames if name == "INV_Command"]
    assert all(check.check(data)[0] is None for data in raw)
    counters = [int(d["INV_CmdCounter"]) for d in commands]
    assert all((b - a) % 16 == 1 for a, b in itertools.pairwise(counters))


def test_wait_next_answers_each_step_after_its_command(motor: Bench) -> None:
    with motor.driver(extra="&wait=next&timeout=0.2") as driver:  # a loaded machine
        for k in range(12):
            theta = 0.2 if k % 2 else 0.6
            got = driver.exchange({"theta": theta, "Omega": 150.0, "V": 280.0}, k * 0.01)
            assert got["T"] == pytest.approx(model_out(theta, 150.0, 280.0)["T"], abs=0.01), k


def test_latest_is_fast_and_within_its_timeout(motor: Bench) -> None:
    with motor.driver() as driver:
        driver.exchange({"theta": 0.3, "Omega": 100.0, "V": 300.0}, 0.0)
        t0 = time.monotonic()
        for k in range(50):
            driver.exchange({"theta": 0.3, "Omega": 100.0, "V": 300.0}, k * 0.001)
        assert time.monotonic() - t0 < 0.5  # never waits a cycle per step
        assert driver.min_step() == pytest.approx(0.01)
    assert motor.driver(extra="&wait=next").min_step() == pytest.approx(0.02)


def test_open_again_after_close(motor: Bench) -> None:
    driver = motor.driver()
    for _ in range(2):
        driver.open()
        assert "T" in driver.exchange({"theta": 0.1, "Omega": 50.0, "V": 250.0}, 0.0)
        driver.check()
        driver.close()
    assert driver.info()["fault"] is None


def test_measurement_timeout_when_the_device_goes(motor: Bench) -> None:
    driver = motor.driver()
    driver.open()
    try:
        driver.exchange({"theta": 0.1, "Omega": 50.0, "V": 250.0}, 0.0)
        assert motor.device is not None
        motor.device.stop()
        time.sleep(0.06)
        t0 = time.monotonic()
        with pytest.raises(DriverError, match=r"no fresh INV_\w+ \(\w+\) within 50 ms"):
            driver.exchange({"theta": 0.1, "Omega": 50.0, "V": 250.0}, 0.1)
        assert time.monotonic() - t0 < 1.0
        with pytest.raises(DriverError, match=r"no INV_\w+ for \d+ ms \(timeout 50 ms\)"):
            driver.check()
    finally:
        driver.close()  # the standby read-back fails: recorded, never raised
    assert driver.safe_errors and "STANDBY" in driver.safe_errors[-1]


def test_device_fault_latches_until_an_operator_resets_it(motor: Bench) -> None:
    driver = motor.driver()
    driver.open()
    driver.exchange({"theta": 0.2, "Omega": 80.0, "V": 300.0}, 0.0)
    assert driver.outbox is not None
    driver.outbox.stop()  # the commands stop: the inverter's command timeout trips
    assert motor.device is not None
    wait_until(lambda: motor.device is not None and motor.device.fault is not None, 5.0)
    with pytest.raises(DriverError, match=r"device (fault COMMAND_TIMEOUT|reports state FAULT)"):
        for _ in range(100):
            driver.check()
            time.sleep(0.01)
    driver.close()
    with pytest.raises(DriverError, match="an operator must reset it"):
        driver.open()  # still latched
    driver.reset_fault()  # on a bus of its own, the driver being closed
    assert motor.device.fault is None
    driver = motor.driver(extra="&wait=next")
    with driver:
        assert driver.exchange({"theta": 0.2, "Omega": 80.0, "V": 300.0}, 0.0)["T"] > 0


def test_multiplexed_bms_pages_and_charge(battery: Bench) -> None:
    with battery.driver("bms-battery", "&wait=next&timeout=0.2") as driver:
        first = driver.exchange({"I": 20.0}, 0.0)
        assert battery.device is not None
        assert set(first) == {"V", "I", "SOC"} and first["I"] == pytest.approx(20.0, abs=0.05)
        t0, soc0 = time.monotonic(), first["SOC"]
        while time.monotonic() - t0 < 0.5:
            got = driver.exchange({"I": 20.0}, time.monotonic() - t0)
        assert got["SOC"] < soc0  # discharging, read from page 1 of BMS_Pack
        assert got["V"] < first["V"] + 0.01
        model_soc = battery.device.observe()["SOC"]
        assert got["SOC"] == pytest.approx(model_soc, abs=2e-4)  # 0.01 % per bit
    pages = {int(d["BMS_PackMux"]) for d in battery.recorder.of("BMS_Pack")}
    assert pages == {0, 1}
    assert battery.device.observe()["mode"] == 0.0  # contactors open again


def test_bad_frames_are_counted_then_a_fault() -> None:
    with bench("motor-inverter", None) as b:
        canmap = load_map("motor-inverter")
        sender = FakeInverter(b.bus(), canmap)
        sender.start()
        try:
            driver = b.driver(extra="&bad_limit=3")
            driver.open()
            sender.mode = "crc"  # one corrupted frame, then good ones: counted, no fault
            sender.send_bad(1)
            counted = driver.info
            wait_until(lambda: counted()["counters"]["wrong checksum"] == 1, 5.0)
            driver.check()
            sender.send_bad(3)  # three in a row: latched
            with pytest.raises(DriverError, match="3 frames of INV_Status in a row with a wrong"):
                for _ in range(200):
                    driver.check()
                    time.sleep(0.005)
            driver.close()
            driver.open()  # a new session starts clean
            sender.mode = "counter"
            sender.send_bad(4)  # the same counter value again and again
            with pytest.raises(DriverError, match="in a row with a stale alive counter"):
                for _ in range(200):
                    driver.check()
                    time.sleep(0.005)
            assert driver.info()["counters"]["stale alive counter"] >= 3
            driver.close()
        finally:
            sender.stop()


@pytest.mark.parametrize(
    ("frame", "what"),
    [
        (can.Message(is_error_frame=True, arbitration_id=0x40, dlc=8), "CAN bus off"),
        (
            can.Message(is_error_frame=True, arbitration_id=0x04, data=[0, 0x10, 0, 0, 0, 0, 0, 0]),
            "CAN error passive",
        ),
    ],
)
def test_bus_off_and_error_passive_are_one_line_faults(
    motor: Bench, frame: can.Message, what: str
) -> None:
    with motor.driver() as driver:
        motor.bus().send(frame)  # what socketcan delivers when the controller leaves the bus
        with pytest.raises(DriverError, match=what) as info:
            for _ in range(100):
                driver.check()
                time.sleep(0.005)
        assert "\n" not in str(info.value)


def test_setpoints_the_dbc_cannot_carry(motor: Bench) -> None:
    driver = motor.driver()
    rating = registry.rating(MOTOR)
    driver.configure({"theta": (-1.0, 1.0), "V": (0.0, 350.0)}, rating)
    with pytest.raises(ConfigError, match=r"theta window \[-1.5, 1.5\] is wider than"):
        driver.configure({"theta": (-1.5, 1.5)}, rating)
    with driver:
        with pytest.raises(DriverError, match=r"INV_TorqueRequest = 150 outside its DBC range"):
            driver.exchange({"theta": 1.5, "Omega": 0.0, "V": 300.0}, 0.0)
        with pytest.raises(DriverError, match="no setpoint 'T'"):
            driver.exchange({"T": 1.0}, 0.0)
        with pytest.raises(DriverError, match="not finite"):
            driver.exchange({"theta": float("nan")}, 0.0)


def test_no_device_on_the_bus() -> None:
    with bench("motor-inverter", None) as b:
        driver = b.driver(extra="&handshake_timeout=0.3")
        t0 = time.monotonic()
        with pytest.raises(DriverError, match=r"no INV_Status STANDBY \(standby\) within 0.3 s"):
            driver.open()
        assert time.monotonic() - t0 < 2.0
        driver.close()  # nothing open: nothing to do
    with pytest.raises(DriverError, match="cannot open CAN interface"):
        driver_for_url("can+nosuchinterface://x?map=motor-inverter").open()


class FakeInverter:
    """A scripted INV_Status / INV_DcBus sender that can corrupt its frames on request."""

    def __init__(self, bus: can.BusABC, canmap: Any) -> None:
        self.bus = bus
        self.status = FrameCodec(canmap.db, canmap.measurements["INV_Status"])
        self.dcbus = FrameCodec(canmap.db, canmap.measurements["INV_DcBus"])
        self.mode = "good"
        self._bad = 0
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> None:
        self.thread.start()

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(5)

    def send_bad(self, n: int) -> None:
        with self._lock:
            self._bad = n

    def _run(self) -> None:
        values = {**self.status.defaults(), "INV_State": 0}
        while not self._stop.wait(0.005):
            with self._lock:
                bad, self._bad = self._bad > 0, max(0, self._bad - 1)
            frame = self.status.frame(values)
            if bad and self.mode == "crc":
                frame.data[7] ^= 0xFF
            elif bad and self.mode == "counter":
                self.status.counter = (self.status.counter - 1) % 16  # the same one next time
            self.bus.send(frame)
            self.bus.send(self.dcbus.frame(self.dcbus.defaults()))
