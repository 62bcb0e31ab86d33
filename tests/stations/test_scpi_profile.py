"""Command profiles: the built-ins load, broken files give one ConfigError naming the key, and a
lab's own profile file (different spellings, no code) drives the simulator through the driver.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from hilmesh.errors import ConfigError
from hilmesh.stations.drivers import driver_for_url
from hilmesh.stations.drivers.scpi import ScpiDriver
from hilmesh.stations.drivers.scpi_settings import resolve
from hilmesh.stations.links.scpi_profile import builtin_profiles, load_profile
from tests.conftest import Spawner

MINIMAL = """
[profile]
name = "lab"
[commands]
identify = "*IDN?"
error = "SYST:ERR?"
output_on = "OUTP ON"
output_off = "OUTP OFF"
measure_voltage = "MEAS:VOLT?"
measure_current = "MEAS:CURR?"
"""


def write(tmp_path: Path, text: str) -> str:
    path = tmp_path / "lab.toml"
    path.write_text(text)
    return str(path)


def test_builtins_load_and_format() -> None:
    assert {"generic", "ea"} <= set(builtin_profiles())
    ea = load_profile("ea")
    assert ea.setpoints["sink_current"].set.format(value=ea.format(7.25)) == "SINK:CURR 7.250"
    assert ea.number.fullmatch("12.350 V") and not ea.number.fullmatch("12.350 mV")
    generic = load_profile("generic")
    assert generic.command("step", 0.01) == "SIM:STEP 0.01"
    assert generic.close_enough(12.5, 12.5000000001) and not generic.close_enough(12.5, 12.51)
    for text in ("nan", "inf", "1e", "0x1F", " 1 2", "1.5.2", ""):
        assert not generic.number.fullmatch(text), text


@pytest.mark.parametrize(
    ("extra", "variable", "problem"),
    [
        ("[setpoints]\nsink_current = 'SINK:CURR {value}'", "setpoints.sink_current", "read-back"),
        (
            "[setpoints]\nsink_current = ['SINK:CURR', 'SINK:CURR?']",
            "setpoints.sink_current",
            "{value}",
        ),
        (
            "[setpoints]\nsink_current = ['SINK:CURR {value}', 'SINK:CURR? {value}']",
            "setpoints.sink_current",
            "no {value}",
        ),
        ("[setpoints]\ncharge = ['X {value}', 'X?']", "setpoints.charge", "unknown entry"),
        ("[replies]\nnumber = '([0-9'", "replies.number", "not a regular expression"),
        ("[replies]\nnumber = '[0-9]+'", "replies.number", "capture group"),
        ("[replies]\nabs_tolerance = -1", "replies.abs_tolerance", ">= 0"),
        ("[instrument]\nmax_current = 0", "instrument.max_current", "must be > 0"),
        ("[settings]\nbaudrate = 9600", "settings.baudrate", "unknown setting"),
    ],
)
def test_broken_profiles_name_the_key(
    tmp_path: Path, extra: str, variable: str, problem: str
) -> None:
    path = write(tmp_path, MINIMAL + extra)
    with pytest.raises(ConfigError) as info:
        resolve("scpi+serial:///dev/null", {"profile": path})
    assert info.value.variable == variable and problem in info.value.problem
    assert info.value.where == path


def test_missing_commands_and_bad_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="missing required commands: measure_current"):
        load_profile(write(tmp_path, MINIMAL.replace('measure_current = "MEAS:CURR?"', "")))
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_profile(write(tmp_path, "[profile\n"))
    with pytest.raises(ConfigError, match="cannot read profile"):
        load_profile(str(tmp_path / "absent.toml"))
    with pytest.raises(ConfigError, match="one line of printable ASCII"):
        load_profile(write(tmp_path, MINIMAL.replace('"OUTP ON"', '"OUTP ON\\nOUTP OFF"')))
    with pytest.raises(ConfigError, match="has no `step` command"):
        resolve(
            "scpi+serial:///dev/null", {"profile": write(tmp_path, MINIMAL), "clock": "command"}
        )
    with pytest.raises(ConfigError, match="cannot set it"):
        resolve("scpi+serial:///dev/null", {"profile": write(tmp_path, MINIMAL), "ovp": "15"})


# A lab's instrument whose manual spells everything long-form and whose current readings are
# positive while it sinks: only a file, and the real driver runs it (against the simulator,
# which parses any SCPI spelling).
LONG_FORM = """
[profile]
name = "lab-longform"
value_format = ".6f"
measured_current = "source_positive"
[commands]
identify = "*IDN?"
clear = "*CLS"
output_on = "OUTPut:STATe ON"
output_off = "OUTPut:STATe OFF"
output = "OUTPut:STATe?"
error = "SYSTem:ERRor:NEXT?"
measure_voltage = "MEASure:SCALar:VOLTage:DC?"
measure_current = "MEASure:SCALar:CURRent:DC?"
contactor_open = "OUTPut:CONTactor OFF"
contactor_close = "OUTPut:CONTactor ON"
[setpoints]
voltage = ["SOURce:VOLTage:LEVel:IMMediate:AMPLitude {value}", "SOURce:VOLTage?"]
source_current = ["SOURce:CURRent:LEVel {value}", "SOURce:CURRent?"]
sink_current = ["SINK:CURRent:LEVel {value}", "SINK:CURRent?"]
ovp = ["SOURce:VOLTage:PROTection:LEVel {value}", "SOURce:VOLTage:PROTection?"]
[replies]
abs_tolerance = 1e-6
[settings]
spacing = "1 ms"
timeout = 0.5
"""


@pytest.mark.timeout(30)
def test_a_lab_profile_file_drives_the_instrument(tmp_path: Path, spawn: Spawner) -> None:
    path = write(tmp_path, LONG_FORM)
    proc = spawn.python(
        "-m",
        "hilmesh.cli.instrument_sim",
        "--model",
        "battery",
        "--rating",
        "odyssey-pc680",
        "--pty",
        "--trace",
    )
    pty = proc.wait_line(r"^hilmesh instrument-sim: pty ", timeout=20).split()[-1]
    driver = driver_for_url(f"scpi+serial://{pty}?profile={path}&ovp=14.9&vmax=14.4")
    assert isinstance(driver, ScpiDriver)
    assert driver.settings.spacing == pytest.approx(0.001) and driver.settings.timeout == 0.5
    with driver:
        assert driver.info()["protections"] == {"ovp": 14.9}
        driver.apply({"I": 3.5}, 0.0)
        assert driver.measure()["I"] == 3.5
        driver.apply({"I": -2.0}, 0.1)
        assert driver.measure()["I"] == -2.0
    proc.wait_line(r"^> OUTPut:CONTactor OFF$", stream="stderr", timeout=10)  # safe-state extra
    lines = proc.lines("stderr")
    assert "> SINK:CURRent:LEVel 3.500000" in lines
    assert lines.index("> OUTPut:CONTactor ON") < lines.index("> OUTPut:STATe ON")
