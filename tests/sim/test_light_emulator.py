"""The light-controller emulator, spoken to line by line with a plain pyserial client."""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest
import serial

from sim.faults import Fault
from sim.light import FIRMWARE, LightControllerEmulator, checksum, frame

# generous: a loaded 2-core CI machine schedules the emulator late at times
PATIENT = 1.0


@pytest.fixture
def emulator() -> Iterator[LightControllerEmulator]:
    with LightControllerEmulator(time_scale=1000.0) as emu:
        yield emu


@pytest.fixture
def line(emulator: LightControllerEmulator) -> Iterator[serial.Serial]:
    with serial.Serial(emulator.port, 115200, timeout=PATIENT) as port:
        yield port


def ask(port: serial.Serial, seq: int, body: str) -> bytes:
    port.write(frame(seq, body))
    return port.readline()


def reply(seq: int, body: str) -> bytes:
    return frame(seq, body)


def test_the_checksum_is_the_xor_of_the_bytes_before_the_star() -> None:
    assert checksum("1 ON") == f"{ord('1') ^ ord(' ') ^ ord('O') ^ ord('N'):02X}"
    assert frame(1, "ON") == f"1 ON*{checksum('1 ON')}\n".encode()


def test_it_identifies_itself_and_answers_with_the_sequence_number(line: serial.Serial) -> None:
    assert ask(line, 17, "ID?") == reply(17, f"OK {FIRMWARE}")


def test_on_and_level_set_the_true_output_the_camera_reads(
    emulator: LightControllerEmulator, line: serial.Serial
) -> None:
    assert emulator.output == 0.0  # it powers up dark
    assert ask(line, 1, "LEVEL 0.25") == reply(1, "OK")
    assert emulator.output == 0.0  # a level alone does not switch it on
    assert ask(line, 2, "ON") == reply(2, "OK")
    assert emulator.output == 0.25
    assert ask(line, 3, "OFF") == reply(3, "OK")
    assert emulator.output == 0.0


def test_status_reports_the_power_up_reset_until_cleared(line: serial.Serial) -> None:
    status = ask(line, 5, "STATUS?").decode()
    assert status.startswith("5 OK OFF 1.000 ")
    assert status.split("*")[0].endswith(" 01")  # RESET flag: it has just booted
    assert ask(line, 6, "CLEAR") == reply(6, "OK")
    assert ask(line, 7, "STATUS?").decode().split("*")[0].endswith(" 00")


def test_refusals_carry_a_code_and_the_sequence_number(line: serial.Serial) -> None:
    assert ask(line, 8, "LEVEL 1.5") == reply(8, "ERR 3 LEVEL takes one number in [0, 1]")
    assert ask(line, 9, "LEVEL half") == reply(9, "ERR 3 LEVEL takes one number in [0, 1]")
    assert ask(line, 10, "BLINK") == reply(10, "ERR 2 unknown command BLINK")
    line.write(b"11 ON*00\n")
    assert line.readline() == reply(11, "ERR 1 bad checksum")


def test_a_line_without_framing_is_ignored(
    emulator: LightControllerEmulator, line: serial.Serial
) -> None:
    line.write(b"ON\n")
    assert ask(line, 12, "ID?") == reply(12, f"OK {FIRMWARE}")  # the next reply is ID?'s
    assert emulator.output == 0.0
    assert emulator.commands["?"] == 1


def test_the_temperature_rises_with_the_level_and_falls_when_off(
    emulator: LightControllerEmulator, line: serial.Serial
) -> None:
    start = emulator.state().temperature_c
    ask(line, 1, "ON")
    time.sleep(0.05)  # 50 emulator seconds: most of a time constant
    hot = emulator.state().temperature_c
    assert hot > start + 1.0
    reported = float(ask(line, 2, "TEMP?").decode().split("*")[0].split()[2])
    assert reported >= round(hot, 1)
    ask(line, 3, "OFF")
    time.sleep(0.05)
    assert emulator.state().temperature_c < reported


def test_an_overheated_led_is_switched_off_and_refuses_on_until_cleared() -> None:
    with (
        LightControllerEmulator(time_scale=1e5, overtemp_c=40.0, tau_s=1.0) as emu,
        serial.Serial(emu.port, 115200, timeout=PATIENT) as port,
    ):
        ask(port, 1, "ON")
        time.sleep(0.01)  # 1000 emulator seconds: at its steady 55 degC, past the limit
        state = emu.state()
        assert (state.on, state.output, state.flags & 0x02) == (False, 0.0, 0x02)
        assert ask(port, 2, "ON") == reply(2, "ERR 4 over temperature; send CLEAR when cool")
        time.sleep(0.01)  # cooled back to ambient
        ask(port, 3, "CLEAR")
        assert ask(port, 4, "ON") == reply(4, "OK")


def test_a_dropped_reply_is_never_sent(
    emulator: LightControllerEmulator, line: serial.Serial
) -> None:
    emulator.inject(Fault("drop"))
    line.write(frame(1, "ON"))
    assert ask(line, 2, "ID?") == reply(2, f"OK {FIRMWARE}")  # 1's reply never came
    assert emulator.output == 1.0  # the command itself was carried out


def test_a_corrupt_reply_fails_its_checksum(
    emulator: LightControllerEmulator, line: serial.Serial
) -> None:
    emulator.inject(Fault("corrupt"))
    got = ask(line, 3, "ID?").decode().strip()
    body, _, given = got.rpartition("*")
    assert body.startswith("3 ")
    assert given != checksum(body)


def test_garbage_comes_as_a_line_of_noise_before_the_reply(
    emulator: LightControllerEmulator, line: serial.Serial
) -> None:
    emulator.inject(Fault("garbage"))
    line.write(frame(4, "ID?"))
    noise, answer = line.readline(), line.readline()
    assert noise.endswith(b"\n")
    assert noise != answer
    assert answer == reply(4, f"OK {FIRMWARE}")


def test_a_delayed_reply_comes_late_after_a_later_command_was_sent(
    emulator: LightControllerEmulator, line: serial.Serial
) -> None:
    emulator.inject(Fault("delay", delay_s=0.2))
    line.write(frame(5, "ID?"))
    line.write(frame(6, "ID?"))
    assert line.readline() == reply(5, f"OK {FIRMWARE}")
    assert line.readline() == reply(6, f"OK {FIRMWARE}")


def test_a_reset_loses_the_command_turns_the_light_off_and_announces_itself(
    emulator: LightControllerEmulator, line: serial.Serial
) -> None:
    ask(line, 1, "LEVEL 0.5")
    ask(line, 2, "ON")
    ask(line, 3, "CLEAR")
    emulator.inject(Fault("reset"))
    line.write(frame(4, "TEMP?"))
    assert line.readline() == reply(0, f"BOOT {FIRMWARE}")  # no answer to 4
    state = emulator.state()
    assert (state.on, state.level, state.output, state.flags, state.resets) == (
        False,
        1.0,
        0.0,
        0x01,
        1,
    )


def test_a_reset_between_commands_is_announced_too(
    emulator: LightControllerEmulator, line: serial.Serial
) -> None:
    ask(line, 1, "ON")
    emulator.reset()
    assert line.readline() == reply(0, f"BOOT {FIRMWARE}")
    assert emulator.output == 0.0
    assert ask(line, 2, "STATUS?").decode().split("*")[0].endswith(" 01")


def test_close_is_idempotent_and_frees_the_thread() -> None:
    emu = LightControllerEmulator()
    emu.close()
    emu.close()
    assert not emu._thread.is_alive()
