"""The real light driver, over pyserial, against the light-controller emulator on a pty."""

from __future__ import annotations

import dataclasses
import logging
import os
import pty
import time
import tty
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from drivers.serial_light import SerialLight, checksum, frame, parse
from gonio import acquire
from gonio.config import SerialLightConfig, load_rig
from gonio.connect import SimulatedLight, open_devices, open_light
from gonio.errors import CommError, ConfigError
from gonio.rig import Rig
from sim.faults import Fault
from sim.light import LightControllerEmulator

REPO = Path(__file__).resolve().parents[2]
SIM_RIG = REPO / "configs" / "rigs" / "sim.toml"
SCENES = REPO / "configs" / "scenes"
# generous reply allowance: a loaded 2-core CI machine schedules the emulator late at times
PATIENT = 0.5


def wait_for(condition: Callable[[], bool], polls: int = 5000) -> None:
    """Poll the emulator's in-process state (bounded, so a broken emulator fails, not hangs)."""
    for _ in range(polls):
        if condition():
            return
        time.sleep(0.001)
    raise AssertionError("the emulator never reached the expected state")


@pytest.fixture
def emulator() -> Iterator[LightControllerEmulator]:
    with LightControllerEmulator(time_scale=100.0) as emu:
        yield emu


@pytest.fixture
def light(emulator: LightControllerEmulator) -> Iterator[SerialLight]:
    with SerialLight(emulator.port, timeout_s=PATIENT) as driver:
        yield driver


def test_the_driver_frames_as_the_emulator_does() -> None:
    from sim.light import frame as sim_frame

    assert frame(42, "LEVEL 0.500") == sim_frame(42, "LEVEL 0.500")
    assert parse(frame(42, "OK 31.5")) == (42, "OK 31.5")
    assert parse(b"42 OK 31.5*00") is None
    assert parse(b"OK*" + checksum("OK").encode()) is None  # no sequence number


def test_the_firmware_readmes_example_exchange_is_well_framed() -> None:
    text = (REPO / "drivers" / "firmware" / "README.md").read_text()
    lines = [ln[2:] for ln in text.splitlines() if ln.startswith(("> ", "< "))]
    assert len(lines) == 7
    assert all(parse(ln.encode()) is not None for ln in lines)


def test_connecting_identifies_the_controller_and_leaves_it_off_and_cleared(
    emulator: LightControllerEmulator, light: SerialLight
) -> None:
    assert light.firmware.startswith("GONIO-LED")
    state = emulator.state()
    assert (state.on, state.output, state.flags) == (False, 0.0, 0)
    assert light.stats.resets == 0  # the power-up reset is expected, not a fault


def test_set_switches_the_true_output(
    emulator: LightControllerEmulator, light: SerialLight
) -> None:
    light.set(True, 0.5)
    assert emulator.output == 0.5
    light.set(True)
    assert emulator.output == 1.0
    light.set(False, 0.3)
    assert emulator.output == 0.0


def test_a_level_outside_0_1_is_refused_before_anything_is_sent(
    emulator: LightControllerEmulator, light: SerialLight
) -> None:
    sent = light.stats.commands
    for bad in (1.5, -0.1, float("nan")):
        with pytest.raises(ValueError, match=r"in \[0, 1\]"):
            light.set(True, bad)
    assert light.stats.commands == sent
    assert emulator.output == 0.0


def test_temperature_and_status_read_the_controller(
    emulator: LightControllerEmulator, light: SerialLight
) -> None:
    light.set(True, 0.75)
    status = light.status()
    assert (status.on, status.level, status.reset, status.overtemp) == (True, 0.75, False, False)
    assert light.temperature() >= status.temperature_c >= 25.0


@pytest.mark.parametrize("kind", ["drop", "corrupt", "garbage", "delay"])
def test_a_lost_or_garbled_reply_is_retried_and_the_light_is_set(
    emulator: LightControllerEmulator, light: SerialLight, kind: str
) -> None:
    # a delay longer than the timeout: the retry is answered after the late reply
    emulator.inject(Fault(kind, delay_s=PATIENT * 1.2))
    light.set(True, 0.4)
    assert emulator.output == 0.4
    if kind == "delay":  # a loaded machine may time the retry out too
        assert light.stats.retries >= 1
        assert light.stats.discarded >= 1  # the late reply, not taken for the retry's
    else:
        assert light.stats.retries == (0 if kind == "garbage" else 1)
    light.set(False)  # a late reply to the first attempt is not taken for a later answer
    assert emulator.output == 0.0
    assert light.temperature() > 0.0


def test_noise_before_a_reply_is_discarded_without_a_retry(
    emulator: LightControllerEmulator, light: SerialLight
) -> None:
    emulator.inject(Fault("garbage"))
    light.set(True, 0.4)
    assert light.stats.discarded >= 1
    assert light.stats.retries == 0


def test_a_controller_that_stops_answering_is_one_error_naming_port_and_command(
    emulator: LightControllerEmulator,
) -> None:
    with SerialLight(emulator.port, timeout_s=0.05, retries=2) as light:
        emulator.inject(Fault("drop", count=None))
        with pytest.raises(CommError) as err:
            light.set(True)
        assert light.stats.retries == 2
    message = str(err.value)
    assert emulator.port in message
    assert "'LEVEL 1.000'" in message
    assert "after 3 attempts" in message
    assert "\n" not in message


def test_a_reset_mid_run_is_recovered_and_reported(
    emulator: LightControllerEmulator, light: SerialLight, caplog: pytest.LogCaptureFixture
) -> None:
    light.set(True, 0.6)
    emulator.inject(Fault("reset"))
    with caplog.at_level(logging.WARNING, logger="drivers.serial_light"):
        light.set(True, 0.6)  # the reset eats this LEVEL; the driver re-applies it
    state = emulator.state()
    assert (state.resets, state.on, state.level, state.flags) == (1, True, 0.6, 0)
    assert light.stats.resets == light.resets == 1
    assert "reset" in caplog.text
    assert "on at level 0.600" in caplog.text


def test_a_reset_while_a_query_waits_restores_the_light_first(
    emulator: LightControllerEmulator, light: SerialLight
) -> None:
    light.set(True, 0.2)
    emulator.inject(Fault("reset"))
    assert light.temperature() > 0.0
    assert emulator.output == 0.2
    assert light.resets == 1


def test_a_reset_between_commands_is_found_by_the_next_check(
    emulator: LightControllerEmulator, light: SerialLight
) -> None:
    light.set(True, 0.9)
    emulator.reset()
    wait_for(lambda: emulator.state().resets == 1 and not emulator.state().booting)
    assert emulator.output == 0.0  # the light went out
    status = light.check()
    assert (status.on, status.level, status.reset) == (True, 0.9, False)
    assert emulator.output == 0.9
    assert light.resets == 1


def test_a_reset_whose_boot_line_was_lost_is_found_by_its_status_flag(
    emulator: LightControllerEmulator, light: SerialLight, caplog: pytest.LogCaptureFixture
) -> None:
    light.set(True, 0.7)
    emulator.reset()
    wait_for(lambda: emulator.state().resets == 1 and not emulator.state().booting)
    time.sleep(0.05)  # let the BOOT line reach the port, then lose it
    light._serial.reset_input_buffer()
    with caplog.at_level(logging.WARNING, logger="drivers.serial_light"):
        status = light.status()
    assert "the RESET flag in STATUS?" in caplog.text
    assert (status.on, status.level, status.reset) == (True, 0.7, False)
    assert emulator.output == 0.7
    assert light.resets == 1


def test_a_controller_that_resets_while_recovering_is_an_error(
    emulator: LightControllerEmulator, light: SerialLight
) -> None:
    emulator.inject(Fault("reset", count=2))
    with pytest.raises(CommError, match=r"reset again while recovering.*power supply"):
        light.set(True)


def test_a_refusal_is_an_error_with_the_controllers_text() -> None:
    with (
        LightControllerEmulator(time_scale=1e5, overtemp_c=40.0, tau_s=1.0) as emu,
        SerialLight(emu.port, timeout_s=PATIENT) as light,
    ):
        light.set(True)
        wait_for(lambda: bool(emu.state().flags & 0x02))  # it heats past its limit, cuts out
        assert light.status().overtemp
        with pytest.raises(CommError, match=r"refused 'ON': ERR 4 over temperature"):
            light.set(True)


def test_a_missing_port_is_one_clear_error(tmp_path: Path) -> None:
    port = tmp_path / "ttyACM9"
    with pytest.raises(CommError) as err:
        SerialLight(str(port))
    message = str(err.value)
    assert message.startswith(f"cannot open light port {port}: ")
    assert "dialout" in message
    assert "\n" not in message


def test_a_controller_booting_as_the_port_opens_is_waited_for() -> None:
    with LightControllerEmulator(boot_s=0.3) as emu:
        emu.reset()
        wait_for(lambda: emu.state().booting)
        with SerialLight(emu.port, timeout_s=0.1, connect_s=3.0) as light:
            assert light.firmware.startswith("GONIO-LED")
            # ID? lost to the boot, ID? after the BOOT line, CLEAR, OFF: no retry storm
            assert light.stats.commands == 4
            assert light.resets == 0  # a boot at connection is expected, not a fault
            assert emu.state().flags == 0


def test_a_silent_device_is_not_taken_for_a_controller() -> None:
    master, slave = pty.openpty()
    tty.setraw(slave)
    try:
        with pytest.raises(CommError, match=r"no light controller answered ID\? within 0.2 s"):
            SerialLight(os.ttyname(slave), timeout_s=0.05, connect_s=0.2)
    finally:
        os.close(master)
        os.close(slave)


def test_a_closed_light_says_so() -> None:
    with LightControllerEmulator() as emu:
        light = SerialLight(emu.port, timeout_s=PATIENT)
        light.close()
        light.close()
        with pytest.raises(CommError, match="port is closed"):
            light.set(True)


# ---------------------------------------------------------------------- the factory
def test_a_sim_rig_runs_the_real_light_driver_against_the_emulator() -> None:
    light = open_light(load_rig(SIM_RIG))
    try:
        assert isinstance(light, SimulatedLight)
        assert type(light.driver).__module__ == "drivers.serial_light"
        assert light.driver.port_name == light.emulator.port
        light.set(True, 0.5)
        assert light.output == light.emulator.output == 0.5
    finally:
        light.close()
    assert light.emulator._stop.is_set()  # closing the light stopped the emulator


def test_a_serial_rig_on_a_missing_port_is_one_clear_error(tmp_path: Path) -> None:
    config = SerialLightConfig(kind="serial", port=str(tmp_path / "ttyACM7"))
    rig = dataclasses.replace(load_rig(SIM_RIG), light=config)
    with pytest.raises(CommError, match=r"cannot open light port .*ttyACM7"):
        open_light(rig)


def test_a_serial_rig_opens_the_driver_on_its_port() -> None:
    with LightControllerEmulator() as emu:
        config = SerialLightConfig(kind="serial", port=emu.port, timeout_s=PATIENT)
        light = open_light(dataclasses.replace(load_rig(SIM_RIG), light=config))
        assert isinstance(light, SerialLight)
        light.set(True, 0.125)
        assert emu.output == 0.125
        light.close()


def test_open_devices_gives_a_gphoto2_camera_no_scene(tmp_path: Path) -> None:
    # the tethered camera itself is tested in tests/drivers/test_gphoto2.py
    text = SIM_RIG.read_text().replace(
        '[camera]\nkind = "sim"', '[camera]\nkind = "gphoto2"\nmodel = "D1"'
    )
    path = tmp_path / "rig.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=r"--scene .*kind = 'gphoto2'.*real sample"):
        open_devices(Rig.from_toml(path), SCENES / "plastic.toml", tmp_path)


def test_open_devices_refuses_a_serial_light_with_the_simulated_camera(tmp_path: Path) -> None:
    text = SIM_RIG.read_text().replace(
        '[light]\nkind = "sim"', '[light]\nkind = "serial"\nport = "/dev/ttyACM0"'
    )
    path = tmp_path / "rig.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=r"light kind 'serial'.*renders with the simulated"):
        open_devices(Rig.from_toml(path), SCENES / "plastic.toml", tmp_path)


def test_a_simulated_acquisition_recovers_a_light_reset_and_completes(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    # connecting sends ID?, CLEAR, OFF; the run's light.set(True) then loses its LEVEL to a reset
    faults = (
        '[{ kind = "reset", after = 3 }, { kind = "drop", after = 4 }, '
        '{ kind = "corrupt", after = 5 }]'
    )
    text = SIM_RIG.read_text().replace("time_scale = 10.0", "time_scale = 40.0")
    text = text.replace('[light]\nkind = "sim"', f'[light]\nkind = "sim"\nfaults = {faults}')
    assert 'faults = [{ kind = "reset"' in text
    rig = tmp_path / "rig.toml"
    rig.write_text(text)
    plan = tmp_path / "plan.toml"
    plan.write_text(
        '[plan]\nname = "light"\n[sampling]\nscheme = "list"\n'
        "pairs_deg = [[30.0, 0.0, 30.0, 180.0], [45.0, 0.0, 20.0, 180.0]]\n"
        "[timing]\nsettle_s = 0.1\nexposure_s = 0.001\nframes_per_pose = 1\n"
        "frame_overhead_s = 0.1\n"
    )
    with caplog.at_level(logging.WARNING, logger="drivers.serial_light"):
        outcome = acquire.start(
            rig_path=rig,
            plan_path=plan,
            out=tmp_path / "run",
            scene_path=SCENES / "plastic.toml",
            ledger=tmp_path / "ledger.sqlite",
        )
    assert "the light controller reset (BOOT line); re-applying: on at level 1.000" in caplog.text
    assert outcome.status == "complete"
    assert outcome.poses_done == outcome.poses_total == 2
    assert outcome.samples > 0  # lit frames: a dark one has no usable patch
