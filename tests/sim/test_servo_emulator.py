"""The servo emulator, driven by the real dynamixel_sdk over its pty."""

from __future__ import annotations

import math
from collections.abc import Iterator

import dynamixel_sdk as sdk
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from support.sdk_port import open_port, wait_until

from gonio.servo_table import MODELS, MoveProfile, move_time
from sim.faults import Fault
from sim.servo_emulator import ServoBusEmulator

PH = sdk.PacketHandler(2.0)
TABLE = MODELS["XM430-W350"]
A = {e.name: e.address for e in TABLE.entries}


@pytest.fixture
def emulator() -> Iterator[ServoBusEmulator]:
    with ServoBusEmulator(time_scale=20.0) as emu:
        yield emu


@pytest.fixture
def port(emulator: ServoBusEmulator) -> Iterator[sdk.PortHandler]:
    handler = open_port(emulator.port)
    yield handler
    handler.closePort()


def write(port: sdk.PortHandler, servo: int, name: str, value: int) -> int:
    """Write a register by name; the status error number (0 = accepted)."""
    entry = TABLE[name]
    result, error = PH.writeTxRx(port, servo, entry.address, entry.size, list(entry.encode(value)))
    assert result == sdk.COMM_SUCCESS
    return int(error)


def read(port: sdk.PortHandler, servo: int, name: str) -> int:
    entry = TABLE[name]
    data, result, error = PH.readTxRx(port, servo, entry.address, entry.size)
    assert (result, error) == (sdk.COMM_SUCCESS, 0)
    return entry.decode(data)


def test_ping_answers_the_xm430_model_number(port: sdk.PortHandler) -> None:
    for servo in (1, 2, 3, 4):
        assert PH.ping(port, servo)[:2] == (1020, sdk.COMM_SUCCESS)


def test_ping_of_an_absent_id_times_out(port: sdk.PortHandler) -> None:
    assert PH.ping(port, 9)[1] == sdk.COMM_RX_TIMEOUT


def test_factory_defaults_apply_at_start(port: sdk.PortHandler) -> None:
    for entry in TABLE.entries:
        if entry.area == "EEPROM" and entry.name not in ("id", "model_information"):
            assert read(port, 2, entry.name) == entry.default, entry.name
    assert read(port, 2, "id") == 2
    assert read(port, 2, "present_position") == 2048


def test_broadcast_ping_finds_every_servo(port: sdk.PortHandler) -> None:
    found, result = PH.broadcastPing(port)
    assert result == sdk.COMM_SUCCESS
    assert sorted(found) == [1, 2, 3, 4]


def test_write_then_read_back_a_ram_register(port: sdk.PortHandler) -> None:
    assert write(port, 3, "profile_velocity", 321) == 0
    assert read(port, 3, "profile_velocity") == 321


def test_byte_stuffing_survives_both_ways(
    port: sdk.PortHandler, emulator: ServoBusEmulator
) -> None:
    # -131073 is FF FF FD FF little-endian: the write and the reply both need stuffing
    assert TABLE["homing_offset"].encode(-131073) == b"\xff\xff\xfd\xff"
    assert write(port, 1, "homing_offset", -131073) == 0
    assert read(port, 1, "homing_offset") == -131073
    assert emulator.servo(1).registers[A["homing_offset"] : A["homing_offset"] + 4] == (
        b"\xff\xff\xfd\xff"
    )


def test_eeprom_is_locked_while_torque_is_on(port: sdk.PortHandler) -> None:
    assert write(port, 2, "torque_enable", 1) == 0
    assert write(port, 2, "operating_mode", 4) == 7  # access error
    assert read(port, 2, "operating_mode") == 3
    assert write(port, 2, "torque_enable", 0) == 0
    assert write(port, 2, "operating_mode", 4) == 0


def test_range_and_position_limits_are_data_limit_errors(port: sdk.PortHandler) -> None:
    assert write(port, 1, "return_delay_time", 255) == 6
    assert write(port, 1, "operating_mode", 2) == 6  # not a mode
    assert write(port, 1, "max_position_limit", 3000) == 0
    assert write(port, 1, "torque_enable", 1) == 0
    assert write(port, 1, "goal_position", 3001) == 6
    assert write(port, 1, "goal_position", 3000) == 0


def test_partial_and_read_only_writes_are_refused(port: sdk.PortHandler) -> None:
    address = A["goal_position"]
    assert PH.writeTxRx(port, 1, address, 2, [0, 8]) == (sdk.COMM_SUCCESS, 5)  # data length
    assert write(port, 1, "present_position", 5) == 7  # access error
    assert PH.writeTxRx(port, 1, 14, 1, [0]) == (sdk.COMM_SUCCESS, 7)  # reserved address


def test_reading_past_the_table_is_an_access_error(port: sdk.PortHandler) -> None:
    _, result, error = PH.readTxRx(port, 1, TABLE.size - 2, 4)
    assert (result, error) == (sdk.COMM_SUCCESS, 7)


def test_sync_write_and_sync_read_of_four_servos(
    port: sdk.PortHandler, emulator: ServoBusEmulator
) -> None:
    writer = sdk.GroupSyncWrite(port, PH, A["profile_velocity"], 4)
    for servo in (1, 2, 3, 4):
        assert writer.addParam(servo, list(TABLE["profile_velocity"].encode(100 * servo)))
    assert writer.txPacket() == sdk.COMM_SUCCESS
    reader = sdk.GroupSyncRead(port, PH, A["profile_velocity"], 4)
    for servo in (1, 2, 3, 4):
        reader.addParam(servo)
    assert reader.txRxPacket() == sdk.COMM_SUCCESS
    assert [reader.getData(s, A["profile_velocity"], 4) for s in (1, 2, 3, 4)] == [
        100,
        200,
        300,
        400,
    ]
    assert reader.fastSyncRead() == sdk.COMM_SUCCESS
    assert [reader.getData(s, A["profile_velocity"], 4) for s in (1, 2, 3, 4)] == [
        100,
        200,
        300,
        400,
    ]
    assert emulator.instructions[0x83] == 1  # one SYNC_WRITE
    assert emulator.instructions[0x82] == 1
    assert emulator.instructions[0x8A] == 1


def test_fast_sync_read_with_a_missing_servo_is_a_corrupt_reply(port: sdk.PortHandler) -> None:
    reader = sdk.GroupSyncRead(port, PH, A["present_position"], 4)
    for servo in (1, 7, 3):
        reader.addParam(servo)
    assert reader.fastSyncRead() in (sdk.COMM_RX_CORRUPT, sdk.COMM_RX_TIMEOUT)


def test_bulk_write_and_bulk_read_address_each_servo_separately(port: sdk.PortHandler) -> None:
    writer = sdk.GroupBulkWrite(port, PH)
    assert writer.addParam(1, A["led"], 1, [1])
    assert writer.addParam(
        2, A["profile_acceleration"], 4, list(TABLE["profile_acceleration"].encode(77))
    )
    assert writer.txPacket() == sdk.COMM_SUCCESS
    reader = sdk.GroupBulkRead(port, PH)
    assert reader.addParam(1, A["led"], 1)
    assert reader.addParam(2, A["profile_acceleration"], 4)
    assert reader.txRxPacket() == sdk.COMM_SUCCESS
    assert reader.getData(1, A["led"], 1) == 1
    assert reader.getData(2, A["profile_acceleration"], 4) == 77


def test_reg_write_waits_for_action(port: sdk.PortHandler) -> None:
    entry = TABLE["led"]
    assert PH.regWriteTxRx(port, 4, entry.address, 1, [1]) == (sdk.COMM_SUCCESS, 0)
    assert read(port, 4, "led") == 0
    assert read(port, 4, "registered_instruction") == 1
    PH.action(port, sdk.BROADCAST_ID)
    assert read(port, 4, "led") == 1
    assert read(port, 4, "registered_instruction") == 0


def test_action_without_reg_write_is_an_instruction_error(port: sdk.PortHandler) -> None:
    packet = [0] * 10
    packet[4], packet[5], packet[7] = 1, 3, 0x05
    # the SDK does not wait for a reply to ACTION, so read the status ourselves
    assert PH.txPacket(port, packet) == sdk.COMM_SUCCESS
    port.setPacketTimeout(11)
    reply, result = PH.rxPacket(port, False)
    assert result == sdk.COMM_SUCCESS
    assert reply[8] == 2  # instruction error


def test_broadcast_write_is_executed_by_all_and_answered_by_none(port: sdk.PortHandler) -> None:
    assert PH.write1ByteTxRx(port, sdk.BROADCAST_ID, A["led"], 1)[0] == sdk.COMM_SUCCESS
    assert [read(port, s, "led") for s in (1, 2, 3, 4)] == [1, 1, 1, 1]


def test_status_return_level_zero_answers_only_ping(port: sdk.PortHandler) -> None:
    PH.write1ByteTxOnly(port, 2, A["status_return_level"], 0)  # no reply at level 0
    assert PH.read1ByteTxRx(port, 2, A["led"])[1] == sdk.COMM_RX_TIMEOUT
    assert PH.ping(port, 2)[1] == sdk.COMM_SUCCESS


def test_status_return_level_one_answers_reads_not_writes(port: sdk.PortHandler) -> None:
    PH.write1ByteTxOnly(port, 2, A["status_return_level"], 1)
    assert PH.read1ByteTxRx(port, 2, A["led"])[1] == sdk.COMM_SUCCESS
    assert PH.write1ByteTxRx(port, 2, A["led"], 1)[0] == sdk.COMM_RX_TIMEOUT


def test_a_servo_at_another_baud_rate_hears_nothing(port: sdk.PortHandler) -> None:
    assert write(port, 3, "baud_rate", 3) == 0  # 1 Mbit/s from now on
    assert PH.ping(port, 3)[1] == sdk.COMM_RX_TIMEOUT
    assert port.setBaudRate(1_000_000)
    assert PH.ping(port, 3)[1] == sdk.COMM_SUCCESS
    assert PH.ping(port, 1)[1] == sdk.COMM_RX_TIMEOUT


def trapezoid(t_ms: float, d: float, v_counts: int, a_counts: int) -> float:
    """Pulses travelled at t ms: the e-Manual's velocity-based profile, written out."""
    v, a = v_counts / 64.0, a_counts / 4096.0
    t1 = 64.0 * v_counts / a_counts
    t2 = 64.0 * d / v_counts
    if t2 >= t1:
        total = t1 + t2
        if t_ms < t1:
            return 0.5 * a * t_ms**2
        if t_ms < t2:
            return 0.5 * a * t1**2 + v * (t_ms - t1)
        return d - 0.5 * a * max(total - t_ms, 0.0) ** 2
    half = math.sqrt(d / a)
    if t_ms < half:
        return 0.5 * a * t_ms**2
    return d - 0.5 * a * max(2 * half - t_ms, 0.0) ** 2


@pytest.fixture
def slow_emulator() -> Iterator[ServoBusEmulator]:
    """Emulator time at twice real time: a loaded machine cannot miss a whole move."""
    with ServoBusEmulator(time_scale=2.0) as emu:
        yield emu


@pytest.mark.parametrize(("distance", "shape"), [(1500, "trapezoid"), (120, "triangle")])
def test_a_move_follows_the_manuals_profile_and_ends_on_the_goal(
    slow_emulator: ServoBusEmulator, distance: int, shape: str
) -> None:
    emulator = slow_emulator
    port = open_port(emulator.port)
    try:
        _move_and_check(port, emulator, distance, shape)
    finally:
        port.closePort()


def _move_and_check(
    port: sdk.PortHandler, emulator: ServoBusEmulator, distance: int, shape: str
) -> None:
    v_counts, a_counts = 100, 20
    t1, t2 = 64.0 * v_counts / a_counts, 64.0 * distance / v_counts
    assert (t2 >= t1) == (shape == "trapezoid")
    expected_ms = t1 + t2 if t2 >= t1 else 2 * math.sqrt(distance * 4096.0 / a_counts)
    assert write(port, 2, "profile_velocity", v_counts) == 0
    assert write(port, 2, "profile_acceleration", a_counts) == 0
    assert write(port, 2, "torque_enable", 1) == 0
    assert write(port, 2, "goal_position", 2048 + distance) == 0
    start = emulator.servo(2)
    assert start.moving
    samples = [start]
    while samples[-1].moving:
        samples.append(emulator.servo(2))
        assert samples[-1].time - start.time < 60.0, "the move never ended"
    # when did the move start? invert the manual's profile at the first sample
    t0 = samples[0].time - _time_into_move(
        samples[0].shaft_position - 2048, distance, v_counts, a_counts
    )
    for state in samples[:-1]:
        travelled = trapezoid((state.time - t0) * 1000.0, distance, v_counts, a_counts)
        assert state.shaft_position - 2048 == pytest.approx(travelled, abs=0.5)
    last_moving, stopped = samples[-2], samples[-1]
    assert (last_moving.time - t0) * 1000.0 <= expected_ms <= (stopped.time - t0) * 1000.0 + 1e-6
    assert stopped.present_position == 2048 + distance
    assert read(port, 2, "present_position") == 2048 + distance
    # Moving Status says which profile ran (bits 4-5: 3 trapezoid, 2 triangle)
    assert start.registers[A["moving_status"]] >> 4 == (3 if shape == "trapezoid" else 2)


def _time_into_move(travelled: float, d: float, v_counts: int, a_counts: int) -> float:
    """Seconds since the start at which the profile has covered ``travelled`` (< half the move)."""
    lo, hi = 0.0, 1e5
    for _ in range(100):
        mid = (lo + hi) / 2
        if trapezoid(mid, d, v_counts, a_counts) < travelled:
            lo = mid
        else:
            hi = mid
    return lo / 1000.0


def test_reverse_drive_mode_and_homing_offset_map_the_shaft(
    port: sdk.PortHandler, emulator: ServoBusEmulator
) -> None:
    assert write(port, 4, "drive_mode", 1) == 0
    assert write(port, 4, "homing_offset", 1000) == 0
    assert read(port, 4, "present_position") == -2048 + 1000
    assert write(port, 4, "operating_mode", 4) == 0
    assert write(port, 4, "torque_enable", 1) == 0
    assert write(port, 4, "goal_position", -1048 + 48) == 0  # 48 pulses further: shaft goes back
    wait_until(lambda: not emulator.servo(4).moving, "servo 4 not moving")
    assert emulator.servo(4).shaft_position == pytest.approx(2048 - 48)
    assert read(port, 4, "present_position") == -1000


def test_torque_on_holds_the_present_position(port: sdk.PortHandler) -> None:
    assert read(port, 1, "goal_position") == 0
    assert write(port, 1, "torque_enable", 1) == 0
    assert read(port, 1, "goal_position") == 2048
    assert read(port, 1, "moving") == 0


def test_hardware_error_latches_drops_torque_until_reboot(
    port: sdk.PortHandler, emulator: ServoBusEmulator
) -> None:
    emulator.inject(Fault("hardware", servo=2, bit=0x20))
    assert write(port, 2, "torque_enable", 1) == 0
    assert write(port, 2, "goal_position", 3000) == 0
    wait_until(lambda: not emulator.servo(2).moving, "servo 2 not moving")
    state = emulator.servo(2)
    assert state.hardware_error == 0x20
    assert not state.torque
    assert 2048 < state.present_position < 3000  # stopped part way
    _, result, error = PH.read1ByteTxRx(port, 2, A["hardware_error_status"])
    assert (result, error) == (sdk.COMM_SUCCESS, 0x80)  # the alert bit
    assert write(port, 2, "torque_enable", 1) == 0x80 | 1  # refused while latched
    emulator.reboot_s = 20.0  # emulator seconds (1 s of wall time here): long enough to see
    assert PH.reboot(port, 2) == (sdk.COMM_SUCCESS, 0x80)
    assert PH.ping(port, 2)[1] == sdk.COMM_RX_TIMEOUT  # still booting
    wait_until(lambda: not emulator.servo(2).rebooting, "servo 2 not rebooting")
    assert read(port, 2, "hardware_error_status") == 0
    assert write(port, 2, "torque_enable", 1) == 0


def test_an_error_outside_shutdown_leaves_torque_on(
    port: sdk.PortHandler, emulator: ServoBusEmulator
) -> None:
    emulator.inject(Fault("hardware", servo=1, bit=0x01))  # input voltage: not in Shutdown = 52
    assert write(port, 1, "torque_enable", 1) == 0
    assert write(port, 1, "goal_position", 2100) == 0
    wait_until(lambda: not emulator.servo(1).moving, "servo 1 not moving")
    state = emulator.servo(1)
    assert state.hardware_error == 0x01
    assert state.torque
    assert state.present_position == 2100


def test_factory_reset_restores_defaults_but_can_keep_the_id(
    port: sdk.PortHandler, emulator: ServoBusEmulator
) -> None:
    assert write(port, 3, "return_delay_time", 0) == 0
    assert PH.factoryReset(port, 3, 0x01)[0] == sdk.COMM_SUCCESS
    wait_until(lambda: not emulator.servo(3).rebooting, "servo 3 not rebooting")
    assert read(port, 3, "return_delay_time") == 250


@pytest.mark.parametrize("kind", ["drop", "delay"])
def test_a_lost_or_late_reply_is_a_timeout_and_the_next_one_arrives(
    port: sdk.PortHandler, emulator: ServoBusEmulator, kind: str
) -> None:
    emulator.inject(Fault(kind, servo=1, delay_s=0.6))
    sent = emulator.bytes_out
    assert PH.ping(port, 1)[1] == sdk.COMM_RX_TIMEOUT
    if kind == "delay":
        # the late reply goes out after the timeout
        wait_until(lambda: emulator.bytes_out != sent, "the late reply")
    assert PH.ping(port, 1)[:2] == (1020, sdk.COMM_SUCCESS)


def test_corrupt_reply_fails_the_sdks_crc_check(
    port: sdk.PortHandler, emulator: ServoBusEmulator
) -> None:
    emulator.inject(Fault("corrupt", servo=4))
    assert PH.ping(port, 4)[1] == sdk.COMM_RX_CORRUPT
    assert PH.ping(port, 4)[1] == sdk.COMM_SUCCESS


def test_garbage_before_a_reply_is_skipped(
    port: sdk.PortHandler, emulator: ServoBusEmulator
) -> None:
    emulator.inject(Fault("garbage", servo=4, count=5))
    for _ in range(5):
        assert PH.ping(port, 4)[:2] == (1020, sdk.COMM_SUCCESS)
    assert emulator.faults.fired("garbage") == 5


def test_a_lost_instruction_gets_a_crc_error_status(
    port: sdk.PortHandler, emulator: ServoBusEmulator
) -> None:
    emulator.inject(Fault("lost_instruction", servo=2))
    assert PH.write1ByteTxRx(port, 2, A["led"], 1) == (sdk.COMM_SUCCESS, 3)
    assert read(port, 2, "led") == 0


def test_a_silent_servo_never_answers_again(
    port: sdk.PortHandler, emulator: ServoBusEmulator
) -> None:
    emulator.inject(Fault("silent", servo=3, after=1))
    assert PH.ping(port, 3)[1] == sdk.COMM_SUCCESS
    assert PH.ping(port, 3)[1] == sdk.COMM_RX_TIMEOUT
    assert PH.ping(port, 3)[1] == sdk.COMM_RX_TIMEOUT
    assert PH.ping(port, 2)[1] == sdk.COMM_SUCCESS


def test_faults_with_a_probability_are_reproducible_from_the_seed() -> None:
    def run(seed: int) -> list[int]:
        with ServoBusEmulator(
            ids=(1,), faults=[Fault("drop", probability=0.5, count=None)], seed=seed
        ) as emu:
            handler = open_port(emu.port)  # the patient allowance: a late reply is no drop
            try:
                return [PH.ping(handler, 1)[1] for _ in range(12)]
            finally:
                handler.closePort()

    first = run(7)
    assert first == run(7)
    assert sdk.COMM_RX_TIMEOUT in first
    assert sdk.COMM_SUCCESS in first


def test_settling_keeps_moving_set_then_lands_exactly_on_the_goal() -> None:
    # real time (time_scale 1): a loaded machine cannot skip past a 0.5 s settle
    with ServoBusEmulator(ids=(1,), time_scale=1.0, settle_s=0.5, settle_noise_pulses=3.0) as emu:
        port = open_port(emu.port)
        try:
            assert write(port, 1, "profile_velocity", 10) == 0  # 10/64 pulse/ms, no ramp
            assert write(port, 1, "torque_enable", 1) == 0
            assert write(port, 1, "goal_position", 2148) == 0
            samples = [emu.servo(1)]
            while samples[-1].moving:
                samples.append(emu.servo(1))
                assert samples[-1].time - samples[0].time < 60.0
        finally:
            port.closePort()
    profile_s = float(move_time(100, MoveProfile(10, 0)))
    assert profile_s == pytest.approx(0.64)
    start = samples[0].time - (samples[0].shaft_position - 2048) / (10 / 64) / 1000.0
    settling = [s for s in samples if s.moving and s.time - start > profile_s + 0.01]
    assert settling, "Moving stays set while the position loop settles"
    assert any(s.shaft_position != 2148 for s in settling)  # the noise is there
    assert max(abs(s.shaft_position - 2148) for s in settling) < 3.0 * 6
    assert samples[-1].present_position == 2148
    assert samples[-1].time - start >= profile_s + 0.5 - 1e-6


@pytest.mark.parametrize("step", [+200, -200])
def test_backlash_makes_the_output_trail_the_encoder(step: int) -> None:
    with ServoBusEmulator(ids=(1,), time_scale=20.0, backlash_pulses=6.0) as emu:
        port = open_port(emu.port)
        try:
            assert write(port, 1, "torque_enable", 1) == 0
            assert write(port, 1, "goal_position", 2048 + step) == 0
            wait_until(lambda: not emu.servo(1).moving, "the move")
        finally:
            port.closePort()
        state = emu.servo(1)
    assert state.present_position == 2048 + step  # the encoder reads the goal
    assert state.output_position == 2048 + step - math.copysign(3.0, step)


@settings(max_examples=25, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.binary(min_size=1, max_size=300))
def test_random_bytes_on_the_line_never_stop_the_emulator_answering(
    port: sdk.PortHandler, emulator: ServoBusEmulator, noise: bytes
) -> None:
    port.writePort(noise)
    assert PH.ping(port, 2)[:2] == (1020, sdk.COMM_SUCCESS)
    assert emulator.servo(2).present_position == 2048  # and nothing moved
