"""The simulated SCPI instrument with the electrochemical battery on its terminals: the same
model whether time comes from the wall clock or from SIM:STEP, a CV point found on a nonlinear
V(I), and a unit that cannot carry the current tripping the output instead of the simulator."""

from __future__ import annotations

import pytest

pytest.importorskip("pybamm")

from hilmesh.components import registry
from hilmesh.emulators.instrument import Instrument, plant_for
from hilmesh.plants import plant_model
from hilmesh.stations.links.scpi_profile import load_profile


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def make(clock: str, soc: float = 0.5) -> tuple[Instrument, Clock]:
    now = Clock()
    prof = load_profile("generic")
    model = plant_model(registry.rating("odyssey-pc680"), "pybamm", "loqs")  # the bare plant
    inst = Instrument(
        plant_for(model, SOC=soc),
        prof.emulation,
        measured_current=prof.measured_current,
        clock=clock,
        now=now,
    )
    return inst, now


def state(inst: Instrument) -> dict[str, float]:
    reply = inst.handle("SIM:STAT?")
    assert reply is not None
    return {k: float(v) for k, v in (item.split("=") for item in reply.split(","))}


def errors(inst: Instrument) -> list[str]:
    out = []
    while (reply := inst.handle("SYST:ERR?")) != '0,"No error"':
        assert reply is not None
        out.append(reply)
    return out


def test_the_wall_clock_and_sim_step_move_the_battery_alike() -> None:
    wall, now = make("wall")
    stepped, _ = make("command")
    for inst in (wall, stepped):
        inst.handle("SOUR:VOLT 6;:SINK:CURR 13.6;:OUTP ON")
    now.t += 60.0
    wall.poll()  # 60 s of wall time, integrated in 50 ms pieces
    stepped.handle("SIM:STEP 60")
    a, b = state(wall), state(stepped)
    assert a["SOC"] < 0.5
    assert a["SOC"] == pytest.approx(b["SOC"], abs=1e-6)
    va, vb = wall.handle("MEAS:VOLT?"), stepped.handle("MEAS:VOLT?")
    assert va is not None and vb is not None
    assert float(va) == pytest.approx(float(vb), abs=1e-4)
    assert errors(wall) == [] and errors(stepped) == []


def test_the_cv_limit_holds_the_voltage_on_a_nonlinear_battery() -> None:
    inst, _ = make("command")
    inst.handle("SOUR:VOLT 11.5;:SINK:CURR 150;:OUTP ON")  # 150 A would pull it below 11.5 V
    volts, amps = inst.handle("MEAS:VOLT?"), inst.handle("MEAS:CURR?")
    assert volts is not None and amps is not None
    assert float(volts) == pytest.approx(11.5, abs=1e-6)
    assert 0.0 < -float(amps) < 150.0  # sinking less than asked: constant voltage
    inst.handle("SINK:CURR 2")  # 2 A keeps it above 11.5 V: constant current
    amps = inst.handle("MEAS:CURR?")
    assert amps is not None and float(amps) == pytest.approx(-2.0)
    assert errors(inst) == []


@pytest.mark.parametrize("clock", ["command", "wall"])
def test_a_current_it_cannot_carry_trips_the_output_not_the_simulator(clock: str) -> None:
    inst, now = make(clock, soc=0.2)
    inst.handle("SOUR:VOLT 0.5;:SINK:CURR 199;:OUTP ON")
    # 199 A from SOC 0.2 trips it about 40 s in; 60 s also runs the model on past the trip (the
    # wall clock integrates in 50 ms pieces: 1200 of them, where 600 s took 12000).
    if clock == "command":
        assert inst.handle("SIM:STEP 60") is None
    else:
        now.t += 60.0
        assert inst.poll() is None  # output off: nothing left to poll for
    assert inst.handle("OUTP?") == "0" and inst.alarm == "plant"
    (err,) = errors(inst)
    assert err.startswith('205,"Battery protection tripped: odyssey-pc680:'), err
    after = state(inst)
    assert 0.0 < after["SOC"] < 0.05  # it ran until its limit, then stopped there
    inst.handle("OUTP ON")  # latched until cleared, as a cycler's protection
    assert inst.handle("OUTP?") == "0" and errors(inst) == ['-221,"Settings conflict"']
    inst.handle("OUTP:PROT:CLE;:SINK:CURR 0.5;:OUTP ON")
    volts = inst.handle("MEAS:VOLT?")
    assert inst.handle("OUTP?") == "1" and volts is not None and float(volts) > 6.0
