"""Dynamixel X-series servos on a pseudo-terminal: the far end of the servo bus.

:class:`ServoBusEmulator` opens a pty and serves it from one thread, speaking
Protocol 2.0 (framing in :mod:`sim.protocol2`) as a chain of X-series servos
whose registers come from the shared control table in
:mod:`gonio.servo_table`.  The real driver, through the real ``dynamixel_sdk``,
opens :attr:`ServoBusEmulator.port` as it would open ``/dev/ttyUSB0``.  The
emulator is stateful: positions move with time, errors latch, EEPROM is locked
while torque is on, so tests say what a servo *does*.

What it models, and what it decided
-----------------------------------
* Instructions: PING, READ, WRITE, REG_WRITE + ACTION, FACTORY_RESET, REBOOT,
  SYNC_READ, FAST_SYNC_READ, SYNC_WRITE, BULK_READ, BULK_WRITE.  Broadcast ID
  0xFE: every servo executes, only PING and the read instructions are answered.
  Status Return Level (68): 0 answers PING only, 1 also reads, 2 everything.
  Return Delay Time (9) is slept (wall-clock, 2 us per count) before each reply.
* Errors in the status byte: CRC error for a packet that fails its CRC,
  instruction error for an unknown instruction or ACTION with nothing
  registered, data length error for a short parameter block or a write that
  covers part of a register, access error for reading or writing outside the
  table, writing a read-only register or EEPROM with torque on, data limit
  error for a value outside its register's range or a goal outside the
  position limits (single-turn position mode), result fail for torque-on
  while a hardware error is latched.  The alert bit (0x80) is set in every
  status packet while Hardware Error Status is non-zero.
* Baud rate: a servo hears the line only when the client's configured speed
  (read from the pty's termios) equals its Baud Rate (8) register, as a real
  servo only decodes bytes at its own rate.
* Motion (position and extended position modes): the trapezoid of
  :func:`gonio.servo_table.profile_position`, started from the present position
  at rest when a goal is accepted with torque on, in emulator time
  (``time_scale`` simulated seconds per wall-clock second).  After the profile
  the position loop settles for ``settle_s`` with decaying noise of
  ``settle_noise_pulses`` (Moving stays 1), then sits exactly on the goal.
  ``backlash_pulses`` of play in the transmission after the servo: the output
  (what the camera sees, :attr:`ServoState.output_position`) trails the
  encoder by half the backlash against the last direction of motion; Present
  Position reports the encoder.  Drive Mode bit 0 (reverse) and Homing Offset
  map the shaft to the register as ``present = s * shaft + homing_offset``
  with ``s = -1`` when reversed.  Torque off stops the shaft where it is;
  torque on holds the present position (Goal Position := Present Position).
* A hardware error (from :mod:`sim.faults`) strikes halfway through a move:
  Hardware Error Status gets the bit; where the bit is in Shutdown (63) torque
  drops and the shaft stops there.  Only REBOOT clears it.  A rebooting servo
  answers nothing for ``reboot_s`` (emulator time), then comes back with RAM
  at factory values and torque off; EEPROM and position survive.
* FAST_SYNC_READ answers with one packet: after the instruction byte, for each
  servo ``error, ID, data, CRC``, where each CRC but the last covers the
  unstuffed packet so far and the last is the packet's CRC.  If a listed servo
  is missing the chain stops there, and the client receives a short packet.
"""

from __future__ import annotations

import contextlib
import math
import os
import random
import select
import termios
import threading
import time
from collections import Counter
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from gonio.servo_table import (
    ALERT_BIT,
    BAUD_CODES,
    DRIVE_REVERSE,
    DRIVE_TIME_BASED,
    MODELS,
    OPERATING_MODES,
    VELOCITY_UNIT_RPM,
    ControlTable,
    Entry,
    MoveProfile,
    move_time,
    profile_position,
    profile_shape,
)
from sim.faults import Fault, FaultInjector
from sim.protocol2 import (
    BROADCAST_ID,
    HEADER,
    STATUS,
    BadPacket,
    Packet,
    PacketParser,
    build_packet,
    crc16,
    stuff,
)
from sim.pty_device import PtyDevice

__all__ = ["ServoBusEmulator", "ServoState"]

PING, READ, WRITE, REG_WRITE, ACTION, FACTORY_RESET, REBOOT = (
    0x01,
    0x02,
    0x03,
    0x04,
    0x05,
    0x06,
    0x08,
)
SYNC_READ, FAST_SYNC_READ, SYNC_WRITE, BULK_READ, BULK_WRITE = 0x82, 0x8A, 0x83, 0x92, 0x93
_READS = {PING, READ, SYNC_READ, FAST_SYNC_READ, BULK_READ}

ERR_RESULT, ERR_INSTRUCTION, ERR_CRC, ERR_RANGE, ERR_LENGTH, ERR_LIMIT, ERR_ACCESS = range(1, 8)

#: Wall-clock seconds with no new byte after which a truncated packet is dropped.
PACKET_TIMEOUT_S = 0.02

_TERMIOS_BAUD = {
    getattr(termios, f"B{rate}"): rate
    for rate in BAUD_CODES.values()
    if hasattr(termios, f"B{rate}")
}


@dataclass(frozen=True)
class ServoState:
    """One servo's true state, read in-process (for the simulated camera and tests).

    Attributes
    ----------
    servo_id:
        Its ID register now.
    present_position:
        What Present Position (132) reports, in pulses.
    shaft_position:
        The encoder's physical position in pulses (before drive mode and homing offset).
    output_position:
        Where the transmission's output really is, in pulses of the shaft:
        ``shaft_position`` less half the backlash against the last motion.
    moving:
        The Moving (122) flag.
    torque:
        Torque Enable (64).
    hardware_error:
        Hardware Error Status (70) bits.
    rebooting:
        Whether the servo is booting and deaf.
    registers:
        A copy of the whole register space.
    time:
        Emulator time of this snapshot, seconds.
    """

    servo_id: int
    present_position: int
    shaft_position: float
    output_position: float
    moving: bool
    torque: bool
    hardware_error: int
    rebooting: bool
    registers: bytes
    time: float


@dataclass
class _Motion:
    t0: float
    start: float
    distance: float
    profile: MoveProfile
    duration: float
    fault_bit: int = 0


class _Clock:
    """Emulator time: ``time_scale`` simulated seconds per wall-clock second."""

    def __init__(self, time_scale: float) -> None:
        if not (time_scale > 0 and math.isfinite(time_scale)):
            raise ValueError(f"time_scale must be a finite number > 0, got {time_scale}")
        self.scale = time_scale
        self._wall0 = time.monotonic()

    def now(self) -> float:
        return (time.monotonic() - self._wall0) * self.scale


class _Servo:
    def __init__(
        self,
        servo_id: int,
        table: ControlTable,
        *,
        baud_code: int,
        position: float,
        rng: random.Random,
        backlash: float,
        settle_noise: float,
        settle_s: float,
    ) -> None:
        self.table = table
        self.regs = bytearray(table.size)
        for entry in table.entries:
            self._put(entry, entry.default)
        self.set("id", servo_id)
        self.set("baud_rate", baud_code)
        self.shaft = float(position)
        self.output_lag = 0.0  # signed backlash offset of the output
        self.motion: _Motion | None = None
        self.rng = rng
        self.backlash = backlash
        self.settle_noise = settle_noise
        self.settle_s = settle_s
        self.silent = False
        self.offline_until = -math.inf
        self.registered: tuple[int, bytes] | None = None
        self._refresh_present(0.0)

    # ------------------------------------------------------------ registers
    def _put(self, entry: Entry, value: int) -> None:
        self.regs[entry.address : entry.end] = entry.encode(value)

    def get(self, name: str) -> int:
        entry = self.table[name]
        return entry.decode(self.regs[entry.address : entry.end])

    def set(self, name: str, value: int) -> None:
        self._put(self.table[name], value)

    @property
    def servo_id(self) -> int:
        return self.get("id")

    @property
    def sign(self) -> int:
        return -1 if self.get("drive_mode") & DRIVE_REVERSE else 1

    def to_register(self, shaft: float) -> float:
        return self.sign * shaft + self.get("homing_offset")

    def to_shaft(self, register: float) -> float:
        return self.sign * (register - self.get("homing_offset"))

    def error_byte(self) -> int:
        return ALERT_BIT if self.get("hardware_error_status") else 0

    # ------------------------------------------------------------ time
    def update(self, now: float) -> None:
        motion = self.motion
        if motion is not None:
            t = now - motion.t0
            if motion.fault_bit and t >= motion.duration / 2:
                offset, _ = profile_position(motion.duration / 2, motion.distance, motion.profile)
                self.shaft = motion.start + offset
                self._hardware_error(motion.fault_bit)
                motion.fault_bit = 0
            elif t < motion.duration:
                offset, velocity = profile_position(t, motion.distance, motion.profile)
                self.shaft = motion.start + offset
                self.set("moving", 1)
                shape = profile_shape(motion.distance, motion.profile)
                self.set("moving_status", 0x02 | (shape << 4))
                self.set("present_velocity", round(velocity * 60.0 / 4096.0 / VELOCITY_UNIT_RPM))
            elif t < motion.duration + self.settle_s:
                left = 1.0 - (t - motion.duration) / self.settle_s
                jitter = self.rng.gauss(0.0, self.settle_noise) * left if self.settle_noise else 0.0
                self.shaft = motion.start + motion.distance + jitter
                self.set("moving", 1)
                self.set("moving_status", 0x00)
                self.set("present_velocity", 0)
            else:
                self.shaft = motion.start + motion.distance
                self.motion = None
        if self.motion is None:
            self.set("moving", 0)
            self.set("present_velocity", 0)
            in_position = abs(self.to_register(self.shaft) - self.get("goal_position")) <= 1
            self.set("moving_status", 0x01 if in_position and self.get("torque_enable") else 0)
        self._refresh_present(now)

    def _refresh_present(self, now: float) -> None:
        self.set("present_position", round(self.to_register(self.shaft)))
        self.set("position_trajectory", round(self.to_register(self.shaft)))
        self.set("realtime_tick", int(now * 1000.0) % 32768)

    def _hardware_error(self, bit: int) -> None:
        self.set("hardware_error_status", self.get("hardware_error_status") | bit)
        if bit & self.get("shutdown"):
            self.set("torque_enable", 0)
            self.motion = None

    # ------------------------------------------------------------ access
    def read(self, address: int, length: int) -> tuple[int, bytes]:
        if length < 0 or address < 0 or address + length > len(self.regs):
            return ERR_ACCESS, b""
        return 0, bytes(self.regs[address : address + length])

    def check_write(self, address: int, data: bytes) -> int:
        """The status error a write would get (0 = accepted); changes nothing."""
        end = address + len(data)
        if not data or address < 0 or end > len(self.regs):
            return ERR_ACCESS
        scratch = bytearray(self.regs)
        scratch[address:end] = data
        a = address
        while a < end:
            entry = self.table.covering(a)
            if entry is None:
                return ERR_ACCESS
            if entry.address < address or entry.end > end:
                return ERR_LENGTH
            if entry.access == "R":
                return ERR_ACCESS
            if entry.area == "EEPROM" and self.get("torque_enable"):
                return ERR_ACCESS
            value = entry.decode(scratch[entry.address : entry.end])
            if not entry.minimum <= value <= entry.maximum:
                return ERR_LIMIT
            if entry.name == "operating_mode" and value not in OPERATING_MODES.values():
                return ERR_LIMIT
            if entry.name == "torque_enable" and value and self.get("hardware_error_status"):
                return ERR_RESULT
            if entry.name == "goal_position" and self.get("operating_mode") == 3:
                lo, hi = self.get("min_position_limit"), self.get("max_position_limit")
                if not lo <= value <= hi:
                    return ERR_LIMIT
            a = entry.end
        return 0

    def write(self, address: int, data: bytes, now: float, faults: FaultInjector) -> int:
        error = self.check_write(address, data)
        if error:
            return error
        self.update(now)
        end = address + len(data)
        torque_before = self.get("torque_enable")
        self.regs[address:end] = data
        touched = {e.name for e in self.table.entries if address <= e.address < end}
        if "torque_enable" in touched:
            if torque_before and not self.get("torque_enable"):
                self.motion = None
            elif not torque_before and self.get("torque_enable") and "goal_position" not in touched:
                self.set("goal_position", round(self.to_register(self.shaft)))
        if "goal_position" in touched and self.get("torque_enable"):
            self._start_move(now, faults)
        self.update(now)
        return 0

    def _start_move(self, now: float, faults: FaultInjector) -> None:
        if self.get("operating_mode") not in (3, 4, 5):
            return
        target = self.to_shaft(self.get("goal_position"))
        distance = target - self.shaft
        profile = MoveProfile(
            velocity=self.get("profile_velocity"),
            acceleration=self.get("profile_acceleration"),
            velocity_limit=self.get("velocity_limit"),
            time_based=bool(self.get("drive_mode") & DRIVE_TIME_BASED),
        )
        if profile.velocity == 0 and profile.velocity_limit == 0 and not profile.time_based:
            return  # nothing can move this servo
        duration = float(move_time(abs(distance), profile))
        fault = faults.fire("hardware", self.servo_id)
        if distance:
            self.output_lag = -math.copysign(self.backlash / 2.0, distance)
        self.motion = _Motion(
            now, self.shaft, distance, profile, duration, fault.bit if fault else 0
        )

    def reset(self, option: int) -> None:
        """FACTORY_RESET: 0xFF everything, 0x01 all but ID, 0x02 all but ID and baud rate."""
        keep_id, keep_baud = self.servo_id, self.get("baud_rate")
        for entry in self.table.entries:
            self._put(entry, entry.default)
        if option in (0x01, 0x02):
            self.set("id", keep_id)
        if option == 0x02:
            self.set("baud_rate", keep_baud)
        self.motion = None
        self.registered = None

    def reboot(self) -> None:
        """REBOOT: RAM back to factory values, error cleared, torque off."""
        for entry in self.table.entries:
            if entry.area == "RAM":
                self._put(entry, entry.default)
        self.motion = None
        self.registered = None

    def snapshot(self, now: float) -> ServoState:
        self.update(now)
        return ServoState(
            servo_id=self.servo_id,
            present_position=self.get("present_position"),
            shaft_position=self.shaft,
            output_position=self.shaft + self.output_lag,
            moving=bool(self.get("moving")),
            torque=bool(self.get("torque_enable")),
            hardware_error=self.get("hardware_error_status"),
            rebooting=now < self.offline_until,
            registers=bytes(self.regs),
            time=now,
        )


class ServoBusEmulator(PtyDevice):
    """A chain of X-series servos answering Protocol 2.0 on a pseudo-terminal.

    Parameters
    ----------
    ids:
        The servos' IDs (their ID registers at start).
    model:
        A model of :data:`gonio.servo_table.MODELS`; its control table and
        factory defaults apply at start.
    time_scale:
        Simulated seconds per wall-clock second (motion, settling, reboot).
    faults:
        Faults to inject (:class:`sim.faults.Fault` list or a ready injector).
    baudrate:
        The rate the servos were commissioned at (factory: 57600 bit/s).
    positions:
        Start positions (shaft pulses) by ID; default 2048, servo angle 0.
    backlash_pulses, settle_noise_pulses, settle_s:
        The motion's imperfections (see the module docstring).
    reboot_s:
        Emulator seconds a servo is deaf after REBOOT or FACTORY_RESET.
    seed:
        Seeds the settling noise and, for a fault list, the fault injector.
    """

    def __init__(
        self,
        ids: Iterable[int] = (1, 2, 3, 4),
        model: str = "XM430-W350",
        time_scale: float = 1.0,
        faults: Iterable[Fault] | FaultInjector | None = None,
        *,
        baudrate: int = 57600,
        positions: Mapping[int, float] | None = None,
        backlash_pulses: float = 0.0,
        settle_noise_pulses: float = 0.0,
        settle_s: float = 0.0,
        reboot_s: float = 0.3,
        seed: int = 0,
    ) -> None:
        if model not in MODELS:
            raise ValueError(f"unknown servo model {model!r}; accepted: {', '.join(MODELS)}")
        codes = {rate: code for code, rate in BAUD_CODES.items()}
        if baudrate not in codes:
            raise ValueError(
                f"baud rate {baudrate} is not an X-series rate; accepted: "
                + ", ".join(str(r) for r in codes)
            )
        self.table = MODELS[model]
        self.clock = _Clock(time_scale)
        self.faults = (
            faults if isinstance(faults, FaultInjector) else FaultInjector(faults or (), seed)
        )
        self.reboot_s = reboot_s
        rng = random.Random(seed)
        positions = dict(positions or {})
        self._servos = [
            _Servo(
                i,
                self.table,
                baud_code=codes[baudrate],
                position=positions.get(i, 2048.0),
                rng=rng,
                backlash=backlash_pulses,
                settle_noise=settle_noise_pulses,
                settle_s=settle_s,
            )
            for i in ids
        ]
        #: Instruction packets received, by instruction byte.
        self.instructions: Counter[int] = Counter()
        self.bytes_in = 0
        self.bytes_out = 0
        self._parser = PacketParser()
        self._lock = threading.RLock()
        self._start("servo-emulator")

    # ------------------------------------------------------------ public
    def now(self) -> float:
        """Emulator time in seconds."""
        return self.clock.now()

    def servo(self, servo_id: int) -> ServoState:
        """The true state of the servo whose ID register is ``servo_id``."""
        with self._lock:
            for servo in self._servos:
                if servo.servo_id == servo_id:
                    return servo.snapshot(self.now())
        raise KeyError(f"no servo with ID {servo_id} on this bus")

    @property
    def ids(self) -> tuple[int, ...]:
        """The servos' IDs now."""
        with self._lock:
            return tuple(s.servo_id for s in self._servos)

    def inject(self, fault: Fault) -> None:
        """Arm one more fault from now on."""
        self.faults.add(fault)

    # ------------------------------------------------------------ serving
    def _serve(self) -> None:
        last_byte = time.monotonic()
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._master], [], [], 0.005)
            except (OSError, ValueError):
                return
            packets: list[Packet | BadPacket] = []
            if ready:
                try:
                    data = os.read(self._master, 4096)
                except BlockingIOError:
                    continue
                except OSError:
                    time.sleep(0.005)
                    continue
                self.bytes_in += len(data)
                last_byte = time.monotonic()
                packets = self._parser.feed(data)
            elif self._parser.pending and time.monotonic() - last_byte > PACKET_TIMEOUT_S:
                packets = self._parser.expire()
            for packet in packets:
                try:
                    self._handle(packet)
                except OSError:
                    return

    def _line_baud(self) -> int | None:
        try:
            speed = termios.tcgetattr(self._slave)[4]
        except termios.error:
            return None
        return _TERMIOS_BAUD.get(speed)

    def _listeners(self, servo_id: int) -> list[_Servo]:
        """Servos that hear a packet addressed to ``servo_id`` now."""
        now = self.now()
        baud = self._line_baud()
        out = []
        for servo in self._servos:
            if servo.silent or now < servo.offline_until:
                continue
            if baud is not None and BAUD_CODES.get(servo.get("baud_rate")) != baud:
                continue
            if servo_id in (BROADCAST_ID, servo.servo_id):
                out.append(servo)
        return out

    def _handle(self, packet: Packet | BadPacket) -> None:
        replies: list[tuple[_Servo, bytes]] = []
        with self._lock:
            self.instructions[packet.instruction] += 1
            if isinstance(packet, BadPacket):
                if packet.servo_id != BROADCAST_ID:
                    for servo in self._listeners(packet.servo_id):
                        if self._answers(servo, packet.instruction):
                            replies.append((servo, self._status(servo, ERR_CRC)))
            else:
                replies = self._dispatch(packet)
        for servo, data in replies:
            self._deliver(servo, data)

    def _answers(self, servo: _Servo, instruction: int) -> bool:
        level = servo.get("status_return_level")
        return instruction == PING or level == 2 or (level == 1 and instruction in _READS)

    def _status(self, servo: _Servo, error: int = 0, params: bytes = b"") -> bytes:
        return build_packet(servo.servo_id, STATUS, bytes([error | servo.error_byte()]) + params)

    def _deliver(self, servo: _Servo, data: bytes) -> None:
        sid = servo.servo_id
        if self.faults.fire("drop", sid):
            return
        swap = self.faults.fire("replace", sid)
        if swap:
            data = swap.payload
        delay = servo.get("return_delay_time") * 2e-6
        late = self.faults.fire("delay", sid)
        if late:
            delay += late.delay_s
        if self.faults.fire("corrupt", sid):
            data = data[:-2] + bytes([data[-2] ^ 0xFF, data[-1] ^ 0xFF])
        if self.faults.fire("garbage", sid):
            data = self.faults.garbage() + data
        if delay:
            time.sleep(delay)
        with contextlib.suppress(BlockingIOError):  # a full line: nobody is listening
            self.bytes_out += os.write(self._master, data)

    def _heard(self, packet: Packet) -> list[tuple[_Servo, bool]]:
        """(servo, instruction intact) for each servo that hears ``packet``."""
        out = []
        for servo in self._listeners(packet.servo_id):
            if self.faults.fire("silent", servo.servo_id):
                servo.silent = True
                continue
            out.append((servo, not self.faults.fire("lost_instruction", servo.servo_id)))
        return out

    def _by_id(self, servo_id: int, heard: dict[int, tuple[_Servo, bool]]) -> _Servo | None:
        entry = heard.get(servo_id)
        return entry[0] if entry is not None and entry[1] else None

    def _dispatch(self, packet: Packet) -> list[tuple[_Servo, bytes]]:
        inst, params, now = packet.instruction, packet.params, self.now()
        broadcast = packet.servo_id == BROADCAST_ID
        heard = self._heard(packet)
        replies: list[tuple[_Servo, bytes]] = []

        def reply(servo: _Servo, error: int = 0, data: bytes = b"") -> None:
            if self._answers(servo, inst) and (not broadcast or inst == PING):
                replies.append((servo, self._status(servo, error, data)))

        if inst in (SYNC_READ, FAST_SYNC_READ, SYNC_WRITE, BULK_READ, BULK_WRITE):
            if broadcast:
                by_id = {s.servo_id: (s, ok) for s, ok in heard}
                return self._group(inst, params, by_id, now)
            return [(s, self._status(s, ERR_INSTRUCTION)) for s, ok in heard if ok]

        for servo, intact in sorted(heard, key=lambda h: h[0].servo_id):
            if not intact:
                if not broadcast:
                    replies.append((servo, self._status(servo, ERR_CRC)))
                continue
            servo.update(now)
            if inst == PING:
                number = servo.get("model_number")
                reply(servo, 0, bytes([number & 0xFF, number >> 8, servo.get("firmware_version")]))
            elif inst == READ:
                if len(params) != 4 or broadcast:
                    reply(servo, ERR_LENGTH if not broadcast else ERR_INSTRUCTION)
                    continue
                address, length = params[0] | params[1] << 8, params[2] | params[3] << 8
                error, data = servo.read(address, length)
                reply(servo, error, data)
            elif inst in (WRITE, REG_WRITE):
                if len(params) < 3:
                    reply(servo, ERR_LENGTH)
                    continue
                address, data = params[0] | params[1] << 8, bytes(params[2:])
                if inst == WRITE:
                    reply(servo, servo.write(address, data, now, self.faults))
                else:
                    error = servo.check_write(address, data)
                    if not error:
                        servo.registered = (address, data)
                        servo.set("registered_instruction", 1)
                    reply(servo, error)
            elif inst == ACTION:
                if servo.registered is None:
                    reply(servo, ERR_INSTRUCTION)
                    continue
                address, data = servo.registered
                servo.registered = None
                servo.set("registered_instruction", 0)
                reply(servo, servo.write(address, data, now, self.faults))
            elif inst == REBOOT:
                reply(servo)
                servo.reboot()
                servo.offline_until = now + self.reboot_s
            elif inst == FACTORY_RESET:
                option = params[0] if params else 0xFF
                if option not in (0x01, 0x02, 0xFF):
                    reply(servo, ERR_LIMIT)
                    continue
                reply(servo)
                servo.reset(option)
                servo.offline_until = now + self.reboot_s
            else:
                reply(servo, ERR_INSTRUCTION)
        return replies

    def _group(
        self, inst: int, params: bytes, heard: dict[int, tuple[_Servo, bool]], now: float
    ) -> list[tuple[_Servo, bytes]]:
        replies: list[tuple[_Servo, bytes]] = []
        if inst in (SYNC_READ, FAST_SYNC_READ, SYNC_WRITE):
            if len(params) < 4:
                return replies
            address, length = params[0] | params[1] << 8, params[2] | params[3] << 8
            rest = params[4:]
            if inst == SYNC_WRITE:
                step = 1 + length
                if length == 0 or len(rest) % step:
                    return replies
                for k in range(0, len(rest), step):
                    servo = self._by_id(rest[k], heard)
                    if servo is not None:
                        servo.write(address, bytes(rest[k + 1 : k + step]), now, self.faults)
                return replies
            if inst == SYNC_READ:
                for servo_id in rest:
                    servo = self._by_id(servo_id, heard)
                    if servo is not None and self._answers(servo, SYNC_READ):
                        servo.update(now)
                        error, data = servo.read(address, length)
                        replies.append((servo, self._status(servo, error, data)))
                return replies
            return self._fast_sync_read(address, length, bytes(rest), heard, now)
        if inst == BULK_READ:
            if len(params) % 5:
                return replies
            for k in range(0, len(params), 5):
                servo = self._by_id(params[k], heard)
                if servo is not None and self._answers(servo, BULK_READ):
                    address = params[k + 1] | params[k + 2] << 8
                    length = params[k + 3] | params[k + 4] << 8
                    servo.update(now)
                    error, data = servo.read(address, length)
                    replies.append((servo, self._status(servo, error, data)))
            return replies
        # BULK_WRITE: ID, address, length, data; repeated
        k = 0
        while k + 5 <= len(params):
            address = params[k + 1] | params[k + 2] << 8
            length = params[k + 3] | params[k + 4] << 8
            data = bytes(params[k + 5 : k + 5 + length])
            if length == 0 or len(data) != length:
                break
            servo = self._by_id(params[k], heard)
            if servo is not None:
                servo.write(address, data, now, self.faults)
            k += 5 + length
        return replies

    def _fast_sync_read(
        self,
        address: int,
        length: int,
        ids: bytes,
        heard: dict[int, tuple[_Servo, bool]],
        now: float,
    ) -> list[tuple[_Servo, bytes]]:
        sections: list[tuple[_Servo, int, bytes]] = []
        for servo_id in ids:
            servo = self._by_id(servo_id, heard)
            if servo is None or not self._answers(servo, FAST_SYNC_READ):
                break  # the chain stops at a missing servo
            servo.update(now)
            error, data = servo.read(address, length)
            sections.append((servo, error | servo.error_byte(), data.ljust(length, b"\0")))
        if not sections:
            return []
        body = bytearray([STATUS])
        head = HEADER + bytes([BROADCAST_ID, 0, 0])
        for k, (servo, error, data) in enumerate(sections):
            body += bytes([error, servo.servo_id]) + data
            if k < len(ids) - 1:
                crc = crc16(head + body)
                body += bytes([crc & 0xFF, crc >> 8])
        stuffed = stuff(body)
        # LEN as the first servo announces it for the whole chain: the instruction, then
        # error, ID, data and CRC per servo (the last CRC being the packet's), plus stuffing.
        total = 1 + len(ids) * (length + 4) + len(stuffed) - len(body)
        head = HEADER + bytes([BROADCAST_ID, total & 0xFF, total >> 8])
        packet = head + stuffed
        if len(sections) == len(ids):
            crc = crc16(packet)
            packet += bytes([crc & 0xFF, crc >> 8])
        return [(sections[0][0], packet)]
