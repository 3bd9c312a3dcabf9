"""The real driver, through the real dynamixel_sdk, against the servo emulator on a pty."""

from __future__ import annotations

import math
import signal
from collections.abc import Iterator
from pathlib import Path
from types import FrameType

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.dynamixel import DynamixelBus
from gonio.config import JointSpec
from gonio.errors import CommError, ConfigError, ServoHardwareError, Unreachable
from gonio.servo_table import MODELS, joint_to_pulses, profile_for_joint
from sim.faults import Fault
from sim.protocol2 import build_packet
from sim.servo_emulator import ServoBusEmulator

TABLE = MODELS["XM430-W350"]
WRITE, SYNC_READ, SYNC_WRITE = 0x03, 0x82, 0x83
BAUD = 1_000_000
# generous reply allowance: a loaded 2-core CI machine schedules the emulator late at times
PATIENT = 0.25


def joint(name: str, servo_id: int, lo: float, hi: float, **kw: float) -> JointSpec:
    return JointSpec(
        name=name,
        servo_id=servo_id,
        axis="z",
        limits=(math.radians(lo), math.radians(hi)),
        gear_ratio=kw.get("gear_ratio", 1.0),
        direction=int(kw.get("direction", 1)),
        zero_offset=math.radians(kw.get("zero_offset_deg", 0.0)),
        max_velocity=math.radians(kw.get("velocity", 60.0)),
        max_acceleration=math.radians(kw.get("acceleration", 240.0)),
    )


JOINTS = (
    joint("sample_yaw", 1, -170, 170),
    joint("light_pitch", 2, 0, 85, direction=-1),
    joint("camera_yaw", 3, -175, 175, zero_offset_deg=-5.0),
    joint("camera_pitch", 4, 0, 85, gear_ratio=1.5),
)


def register(emulator: ServoBusEmulator, servo_id: int, name: str) -> int:
    entry = TABLE[name]
    regs = emulator.servo(servo_id).registers
    return entry.decode(regs[entry.address : entry.end])


def connect(emulator: ServoBusEmulator, joints=JOINTS, **kw: object) -> DynamixelBus:
    kw.setdefault("timeout_s", PATIENT)
    return DynamixelBus(joints, emulator.port, baudrate=BAUD, **kw)  # type: ignore[arg-type]


@pytest.fixture
def emulator() -> Iterator[ServoBusEmulator]:
    with ServoBusEmulator(time_scale=25.0, baudrate=BAUD) as emu:
        yield emu


@pytest.fixture
def bus(emulator: ServoBusEmulator) -> Iterator[DynamixelBus]:
    with connect(emulator) as b:
        yield b


def goals(**deg: float) -> dict[str, float]:
    return {name: math.radians(value) for name, value in deg.items()}


def test_connect_writes_modes_limits_and_profiles_into_the_servos(
    bus: DynamixelBus, emulator: ServoBusEmulator
) -> None:
    for spec in JOINTS:
        sid = spec.servo_id
        ends = joint_to_pulses(
            spec.limits,
            gear_ratio=spec.gear_ratio,
            direction=spec.direction,
            zero_offset=spec.zero_offset,
        )
        assert register(emulator, sid, "operating_mode") == 3
        assert register(emulator, sid, "min_position_limit") == math.ceil(min(ends))
        assert register(emulator, sid, "max_position_limit") == math.floor(max(ends))
        assert register(emulator, sid, "return_delay_time") == 0
        profile = profile_for_joint(spec.max_velocity, spec.max_acceleration, spec.gear_ratio)
        assert register(emulator, sid, "profile_velocity") == profile.velocity
        assert register(emulator, sid, "profile_acceleration") == profile.acceleration
        assert bus.profile(spec.name) == profile


def test_reconnecting_leaves_matching_eeprom_alone(emulator: ServoBusEmulator) -> None:
    connect(emulator).close()
    before = emulator.instructions[WRITE]
    connect(emulator).close()
    # only RAM (status return level, profile) is written the second time: two per servo
    assert emulator.instructions[WRITE] - before == 2 * len(JOINTS)


def test_a_servo_of_another_model_is_refused() -> None:
    with (
        ServoBusEmulator(model="XL430-W250", baudrate=BAUD) as emu,
        pytest.raises(ConfigError) as err,
    ):
        connect(emu)
    assert "servo 1 (joint sample_yaw)" in str(err.value)
    assert "1060 (XL430-W250)" in str(err.value)
    assert "XM430-W350" in str(err.value)


def test_a_missing_servo_is_named_with_its_joint_and_port() -> None:
    with ServoBusEmulator(ids=(1, 2, 3), baudrate=BAUD) as emu, pytest.raises(CommError) as err:
        connect(emu, retries=1)
    message = str(err.value)
    assert message.startswith(f"{emu.port}: servo 4 (joint camera_pitch): PING failed")
    assert "no reply after 2 attempts" in message


def test_the_wrong_baud_rate_reads_as_no_reply() -> None:
    with (
        ServoBusEmulator(baudrate=57600) as emu,
        pytest.raises(CommError, match="baud rate 1000000"),
    ):
        connect(emu, retries=0)


def test_an_unopenable_port_is_one_clear_error(tmp_path: Path) -> None:
    with pytest.raises(CommError, match=r"cannot open servo port .*no-such-tty"):
        DynamixelBus(JOINTS, str(tmp_path / "no-such-tty"))


def test_move_then_wait_settled_reaches_every_goal(
    bus: DynamixelBus, emulator: ServoBusEmulator
) -> None:
    target = goals(sample_yaw=-30.0, light_pitch=40.0, camera_yaw=120.0, camera_pitch=15.0)
    bus.move(target)
    states = bus.wait_settled(timeout_s=20.0)
    for name, angle in target.items():
        assert states[name].position == pytest.approx(angle, abs=math.radians(0.1))
        assert not states[name].moving
    # the emulator's true shaft agrees with the rig's conversion (direction, gear, offset)
    pitch = JOINTS[3]
    expected = joint_to_pulses(
        target["camera_pitch"], gear_ratio=1.5, direction=1, zero_offset=pitch.zero_offset
    )
    assert emulator.servo(4).shaft_position == pytest.approx(float(expected), abs=0.5)
    light = joint_to_pulses(target["light_pitch"], gear_ratio=1.0, direction=-1, zero_offset=0.0)
    assert emulator.servo(2).shaft_position == pytest.approx(float(light), abs=0.5)


def test_a_move_is_one_sync_write_and_a_state_is_one_sync_read(
    bus: DynamixelBus, emulator: ServoBusEmulator
) -> None:
    bus.torque(True)
    writes, reads = emulator.instructions[SYNC_WRITE], emulator.instructions[SYNC_READ]
    bus.move(goals(sample_yaw=5.0, camera_yaw=-5.0))
    bus.state()  # its reply also proves the emulator has taken the SYNC_WRITE before it
    assert emulator.instructions[SYNC_WRITE] - writes == 1
    assert emulator.instructions[SYNC_READ] - reads == 1


def test_a_goal_outside_the_limits_is_refused_before_anything_is_sent(
    bus: DynamixelBus, emulator: ServoBusEmulator
) -> None:
    sent = emulator.bytes_in
    with pytest.raises(Unreachable) as err:
        bus.move(goals(sample_yaw=10.0, light_pitch=90.0))
    assert err.value.reason == "joint-limit"
    assert "joint light_pitch (servo 2)" in str(err.value)
    assert emulator.bytes_in == sent


def test_an_unknown_joint_lists_the_known_ones(bus: DynamixelBus) -> None:
    with pytest.raises(ConfigError, match="accepted: sample_yaw, light_pitch, camera_yaw"):
        bus.move({"elbow": 0.0})


def test_torque_off_reaches_every_servo(bus: DynamixelBus, emulator: ServoBusEmulator) -> None:
    bus.torque(True)
    assert all(emulator.servo(i).torque for i in (1, 2, 3, 4))
    bus.torque(False)
    assert not any(emulator.servo(i).torque for i in (1, 2, 3, 4))


@pytest.mark.parametrize("kind", ["drop", "corrupt", "delay"])
def test_transient_reply_faults_are_retried(
    bus: DynamixelBus, emulator: ServoBusEmulator, kind: str
) -> None:
    count = 1 if kind == "delay" else 2  # a late reply holds up the chain behind it
    emulator.inject(Fault(kind, servo=3, count=count, delay_s=0.4))
    states = bus.state()
    assert set(states) == {j.name for j in JOINTS}
    assert bus.stats.retries >= count
    assert emulator.faults.fired(kind) == count


def test_garbage_on_the_line_needs_no_retry(bus: DynamixelBus, emulator: ServoBusEmulator) -> None:
    emulator.inject(Fault("garbage", count=None))
    for _ in range(5):
        assert len(bus.state()) == 4
    assert bus.stats.retries == 0
    assert emulator.faults.fired("garbage") >= 20


def test_a_servo_that_stops_answering_is_named(
    bus: DynamixelBus, emulator: ServoBusEmulator
) -> None:
    emulator.inject(Fault("silent", servo=2))
    with pytest.raises(CommError) as err:
        bus.state()
    message = str(err.value)
    assert "servo 2 (joint light_pitch)" in message
    assert "SYNC_READ" in message
    assert "after 4 attempts" in message


def test_a_lost_sync_write_is_noticed_and_the_goal_resent(
    bus: DynamixelBus, emulator: ServoBusEmulator
) -> None:
    bus.torque(True)
    emulator.inject(Fault("lost_instruction", servo=2))
    bus.move(goals(light_pitch=20.0, camera_pitch=20.0))
    states = bus.wait_settled(timeout_s=20.0)
    assert states["light_pitch"].position == pytest.approx(math.radians(20.0), abs=1e-2)
    assert bus.stats.retries >= 1


def test_overload_with_the_stop_policy_turns_every_joint_off(
    bus: DynamixelBus, emulator: ServoBusEmulator
) -> None:
    emulator.inject(Fault("hardware", servo=3, bit=0x20))
    bus.move(goals(camera_yaw=90.0, sample_yaw=20.0))
    with pytest.raises(ServoHardwareError) as err:
        bus.wait_settled(timeout_s=20.0)
    message = str(err.value)
    assert "servo 3 (joint camera_yaw)" in message
    assert "overload" in message
    assert "torque is off on every joint" in message
    assert not any(emulator.servo(i).torque for i in (1, 2, 3, 4))
    assert emulator.servo(3).hardware_error == 0x20  # not cleared: a person decides


def test_overload_with_the_reboot_policy_recovers_and_arrives(emulator: ServoBusEmulator) -> None:
    with connect(emulator, on_hardware_error="reboot") as bus:
        emulator.inject(Fault("hardware", servo=3, bit=0x20))
        bus.move(goals(camera_yaw=90.0))
        states = bus.wait_settled(timeout_s=30.0)
        assert states["camera_yaw"].position == pytest.approx(math.radians(90.0), abs=1e-2)
        assert bus.stats.recoveries == 1
        state = emulator.servo(3)
        assert state.hardware_error == 0
        assert state.torque
        # the reboot reset RAM; the driver restored the profile
        profile = bus.profile("camera_yaw")
        assert register(emulator, 3, "profile_velocity") == profile.velocity


def test_overheating_is_never_rebooted_away(emulator: ServoBusEmulator) -> None:
    with connect(emulator, on_hardware_error="reboot") as bus:
        emulator.inject(Fault("hardware", servo=1, bit=0x04))
        bus.move(goals(sample_yaw=60.0))
        with pytest.raises(ServoHardwareError, match=r"overheating .*not recoverable by reboot"):
            bus.wait_settled(timeout_s=20.0)
        assert bus.stats.recoveries == 0


def test_a_joint_that_cannot_settle_in_time_is_named(bus: DynamixelBus) -> None:
    bus.move(goals(sample_yaw=170.0))
    with pytest.raises(ServoHardwareError, match=r"joint sample_yaw \(servo 1\) did not settle"):
        bus.wait_settled(timeout_s=0.01)


def test_ctrl_c_between_transmit_and_receive_leaves_the_port_usable(
    bus: DynamixelBus, emulator: ServoBusEmulator
) -> None:
    emulator.inject(Fault("delay", servo=1, delay_s=0.5))

    def interrupt(signum: int, frame: FrameType | None) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGALRM, interrupt)
    try:
        signal.setitimer(signal.ITIMER_REAL, 0.1)
        with pytest.raises(KeyboardInterrupt):
            bus.state()
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
    # the SDK's busy flag was cleared: the next transaction goes through
    assert len(bus.state()) == 4


def test_fast_sync_read_agrees_with_sync_read(emulator: ServoBusEmulator) -> None:
    with connect(emulator) as slow:
        slow.move(goals(sample_yaw=12.0, camera_yaw=-40.0))
        expected = slow.wait_settled(timeout_s=20.0)
    with connect(emulator, sync_read="fast") as fast:
        assert fast.state() == expected


def test_fast_sync_read_undoes_byte_stuffing() -> None:
    # a geared joint in extended position mode, sitting at pulse -131073 = FF FF FD FF
    geared = joint("turntable", 1, -330, 10, gear_ratio=100.0, velocity=0.5, acceleration=1.0)
    with ServoBusEmulator(ids=(1,), baudrate=BAUD, positions={1: -131073}) as emu:
        with connect(emu, joints=(geared,), sync_read="fast") as bus:
            position = bus.state()["turntable"].position
        assert register(emu, 1, "operating_mode") == 4
    expected = ((-131073 - 2048) * 2 * math.pi / 4096) / 100.0
    assert position == pytest.approx(expected, abs=1e-12)


@settings(max_examples=40, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    st.one_of(
        st.binary(max_size=40),
        st.builds(
            build_packet,
            st.integers(0, 253),
            st.sampled_from([0x55, 0x55, 0x02]),
            st.binary(max_size=20),
        ),
    )
)
def test_any_reply_is_a_value_or_a_clear_comm_error(
    bus: DynamixelBus, emulator: ServoBusEmulator, reply: bytes
) -> None:
    bus.retries = 0
    bus._port.allowance_ms = 30.0  # each bad reply costs one timeout; keep the test short
    emulator.inject(Fault("replace", servo=2, payload=reply))
    try:
        states = bus.state()
    except CommError as exc:
        message = str(exc)
    else:
        assert set(states) == {j.name for j in JOINTS}
        assert all(math.isfinite(s.position) for s in states.values())
        return
    assert message.startswith(emulator.port)
    assert "\n" not in message
