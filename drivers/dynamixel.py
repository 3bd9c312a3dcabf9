"""The rig's servo bus: Dynamixel X-series servos over Protocol 2.0 through ``dynamixel_sdk``.

:class:`DynamixelBus` implements :class:`gonio.devices.ServoBus` for the joints
of a rig.  The same class drives a U2D2 on ``/dev/ttyUSB0`` in the lab and the
servo emulator's pty in every simulated run.

Decisions
---------
* Connecting pings every joint's servo and checks its model number, then
  configures it: Operating Mode (position mode, or extended position mode
  when the joint's pulse range does not fit one turn), Return Delay Time,
  Drive Mode bits 0 and 2 cleared (the rig's ``direction`` does the
  reversing, and the profile is velocity-based, as the planner assumes), the
  joint limits written into the servo's own position limits as a second safety
  layer, and the integer Profile Velocity / Profile Acceleration of
  :func:`gonio.servo_table.profile_for_joint`.  EEPROM registers are read first
  and written only when they differ (EEPROM wears), with torque off.
* One SYNC_WRITE per move (goal positions of every joint moved), one
  SYNC_READ (or FAST_SYNC_READ) of Moving .. Present Position (addresses
  122..135) per state poll.  A missing reply is a :class:`CommError` naming the
  servo, never a dropped value.  The alert bit of a status packet means a
  hardware error; only then is Hardware Error Status read.
* Timeouts and corrupt replies are retried ``retries`` times, after waiting
  out the reply allowance and flushing the line: a status packet does not say
  which instruction it answers, so a late reply must not be taken for the
  answer to the retry.  A goal that a servo lost (idle, off target) is
  re-sent, also at most ``retries`` times.
* Hardware errors: with ``on_hardware_error = "reboot"`` an overload or an
  input-voltage error is recovered by the documented sequence (read the
  status, REBOOT, wait for the servo to answer, restore its configuration,
  re-enable torque, re-send the goal), once per move.  Overheating, encoder and
  electrical-shock errors are never recovered automatically: a hot motor must
  cool and a damaged one needs a person.  Otherwise the bus stops: torque off
  on every joint (broadcast), then :class:`ServoHardwareError` with the bits.
* The bus owns its port lock, and the SDK's ``is_using`` flag is cleared in a
  ``finally`` after every transaction, so a Ctrl-C between transmit and receive
  cannot leave the port "busy".
* A goal outside the joint limits raises :class:`gonio.errors.Unreachable`
  (``joint-limit``) before anything is sent.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import dynamixel_sdk as sdk
import serial

from gonio.config import DynamixelServosConfig, JointSpec, RigConfig, SimServosConfig
from gonio.devices import JointState
from gonio.errors import CommError, ConfigError, ServoHardwareError, Unreachable
from gonio.servo_table import (
    ALERT_BIT,
    MODELS,
    PULSES_PER_REV,
    ControlTable,
    MoveProfile,
    decode_hardware_error,
    decode_status_error,
    joint_to_pulses,
    profile_for_joint,
    pulses_to_joint,
)

__all__ = ["BusStats", "DynamixelBus"]

log = logging.getLogger(__name__)

T = TypeVar("T")

#: Hardware errors a reboot may clear (overload, input voltage); the rest need a person.
REBOOTABLE = 0x20 | 0x01
_TRANSIENT = (sdk.COMM_RX_TIMEOUT, sdk.COMM_RX_CORRUPT)
_STATE_START, _STATE_LENGTH = 122, 14  # Moving .. Present Position
_EXTENDED_RANGE = 1_048_575
#: Seconds between state polls while waiting for a move to settle.
POLL_S = 0.01


@dataclass(frozen=True)
class BusStats:
    """What went over the wire.

    Attributes
    ----------
    transactions:
        Instruction packets sent.
    tx_bytes, rx_bytes:
        Bytes written to and read from the port.
    retries:
        Transactions repeated after a timeout or a corrupt reply, and goals re-sent.
    recoveries:
        Hardware errors recovered by REBOOT.
    """

    transactions: int = 0
    tx_bytes: int = 0
    rx_bytes: int = 0
    retries: int = 0
    recoveries: int = 0


class _Port(sdk.PortHandler):  # type: ignore[misc]
    """The SDK's port handler, counting bytes, with the bus's reply allowance."""

    def __init__(self, name: str, allowance_ms: float) -> None:
        super().__init__(name)
        self.allowance_ms = allowance_ms
        self.transactions = 0
        self.tx_bytes = 0
        self.rx_bytes = 0

    def writePort(self, packet: Any) -> int:
        self.transactions += 1
        written = int(super().writePort(packet))
        self.tx_bytes += written
        return written

    def readPort(self, length: int) -> Any:
        data = super().readPort(length)
        self.rx_bytes += len(data)
        return data

    def setPacketTimeout(self, packet_length: int) -> None:
        self.packet_start_time = self.getCurrentTime()
        self.packet_timeout = self.tx_time_per_byte * packet_length + self.allowance_ms


@dataclass
class _Joint:
    spec: JointSpec
    mode: int
    limits: tuple[int, int]  # servo pulses, inclusive
    profile: MoveProfile
    goal: int | None = None
    torque: bool = False
    resent: int = 0


class DynamixelBus:
    """A :class:`gonio.devices.ServoBus` of Dynamixel X-series servos.

    Parameters
    ----------
    joints:
        The rig's joints (SI units), one servo each.
    port:
        Serial port path (``/dev/ttyUSB0``, or an emulator's pty).
    baudrate:
        Bus speed in bit/s; every servo must be set to it.
    model:
        The servo model every joint must answer PING with.
    retries:
        Repeats of a timed-out or corrupt transaction, and re-sends of a lost goal.
    sync_read:
        ``"sync"`` (SYNC_READ) or ``"fast"`` (FAST_SYNC_READ).
    on_hardware_error:
        ``"stop"`` or ``"reboot"`` (see the module docstring).
    settle_tolerance:
        Largest |position - goal| of a settled joint, radians at the joint.
    timeout_s:
        Seconds a reply may take beyond its own transmission time.
    return_delay_us:
        Return Delay Time to configure, microseconds (even, 0..508).
    reboot_wait_s:
        Longest wait for a rebooted servo to answer again, seconds.
    """

    def __init__(
        self,
        joints: Sequence[JointSpec],
        port: str,
        *,
        baudrate: int = 57600,
        model: str = "XM430-W350",
        retries: int = 3,
        sync_read: str = "sync",
        on_hardware_error: str = "stop",
        settle_tolerance: float = math.radians(0.2),
        timeout_s: float = 0.05,
        return_delay_us: int = 0,
        reboot_wait_s: float = 3.0,
    ) -> None:
        if sync_read not in ("sync", "fast"):
            raise ConfigError(f"sync_read: expected 'sync' or 'fast' (got {sync_read!r})")
        if on_hardware_error not in ("stop", "reboot"):
            raise ConfigError(
                f"on_hardware_error: expected 'stop' or 'reboot' (got {on_hardware_error!r})"
            )
        if model not in MODELS:
            raise ConfigError(f"servo model {model!r} unknown; accepted: {', '.join(MODELS)}")
        self.port_name = port
        self.baudrate = baudrate
        self.table: ControlTable = MODELS[model]
        self.retries = retries
        self.fast = sync_read == "fast"
        self.on_hardware_error = on_hardware_error
        self.settle_tolerance = settle_tolerance
        self.return_delay_us = return_delay_us
        self.reboot_wait_s = reboot_wait_s
        self._lock = threading.Lock()
        self._ph = sdk.PacketHandler(2.0)
        self._port = _Port(port, timeout_s * 1000.0)
        self._retries = 0
        self._recoveries = 0
        self._recovered_this_move: set[int] = set()
        self._closed = False
        self._joints: dict[str, _Joint] = {}
        self._by_id: dict[int, _Joint] = {}
        for spec in joints:
            joint = self._plan_joint(spec)
            self._joints[spec.name] = joint
            self._by_id[spec.servo_id] = joint
        self._open()
        try:
            for joint in self._joints.values():
                self._configure(joint)
        except BaseException:
            self.close()
            raise

    @classmethod
    def from_rig(cls, rig: RigConfig, port: str | None = None) -> DynamixelBus:
        """The bus of ``rig``, on its configured port (or ``port``, e.g. an emulator's pty)."""
        servos = rig.servos
        if not isinstance(servos, DynamixelServosConfig | SimServosConfig):
            raise ConfigError(f"{rig.source}: servos.kind: expected 'dynamixel' or 'sim'")
        if port is None:
            if not isinstance(servos, DynamixelServosConfig):
                raise ConfigError(f"{rig.source}: servos.port: a simulated bus needs its pty")
            port = servos.port
        return cls(
            rig.joints,
            port,
            baudrate=servos.baudrate,
            model=servos.model,
            retries=servos.retries,
            sync_read=servos.sync_read,
            on_hardware_error=servos.on_hardware_error,
            settle_tolerance=math.radians(servos.settle_tolerance_deg),
            timeout_s=servos.timeout_s,
            return_delay_us=servos.return_delay_us,
        )

    # ------------------------------------------------------------------ the ServoBus protocol
    def move(self, goals: Mapping[str, float]) -> None:
        """Send every goal (joint name -> radians at the joint) in one SYNC_WRITE.

        Raises
        ------
        ConfigError
            An unknown joint name.
        Unreachable
            A goal outside its joint's limits (``reason = "joint-limit"``); nothing is sent.
        """
        self._check_open()
        targets: list[tuple[_Joint, int]] = []
        for name, angle in goals.items():
            joint = self._joint(name)
            lower, upper = joint.spec.limits
            if not (math.isfinite(angle) and lower - 1e-12 <= angle <= upper + 1e-12):
                raise Unreachable(
                    "joint-limit",
                    f"{self.port_name}: joint {name} (servo {joint.spec.servo_id}): goal "
                    f"{math.degrees(angle):.4g} deg is outside its limits "
                    f"[{math.degrees(lower):g}, {math.degrees(upper):g}] deg; nothing was sent",
                )
            targets.append((joint, self._to_pulses(joint, angle)))
        for joint, _ in targets:
            if not joint.torque:
                self._write(joint, "torque_enable", 1)
                joint.torque = True
        params: list[int] = []
        for joint, pulses in targets:
            params.append(joint.spec.servo_id)
            params.extend(self.table["goal_position"].encode(pulses))
            joint.goal = pulses
            joint.resent = 0
        self._recovered_this_move = set()
        if params:
            self._transact(
                None,
                "SYNC_WRITE of goal positions",
                lambda: (
                    self._ph.syncWriteTxOnly(self._port, 116, 4, params, len(params)),
                    0,
                ),
                retry=False,
            )

    def state(self) -> Mapping[str, JointState]:
        """Every joint's position (radians), Moving flag and hardware error bits."""
        self._check_open()
        raw = self._read_state()
        out: dict[str, JointState] = {}
        for servo_id, (error, data) in raw.items():
            joint = self._by_id[servo_id]
            self._status(joint, "state read", error)
            bits = 0
            if error & ALERT_BIT:
                bits = self._read(joint, "hardware_error_status")
            position = self.table["present_position"].decode(data[10:14])
            out[joint.spec.name] = JointState(
                position=float(self._to_angle(joint, position)),
                moving=bool(data[0]),
                hardware_error=bits,
            )
        return out

    def wait_settled(self, timeout_s: float) -> Mapping[str, JointState]:
        """Poll until every joint has stopped within tolerance of its goal.

        Raises
        ------
        ServoHardwareError
            A hardware error that the policy does not recover (torque is then
            off on every joint), or a joint that did not settle within
            ``timeout_s`` seconds (named, with where it is).
        """
        self._check_open()
        deadline = time.monotonic() + timeout_s
        while True:
            states = self.state()
            settled = True
            for name, st in states.items():
                joint = self._joints[name]
                if st.hardware_error:
                    self._hardware_error(joint, st.hardware_error)
                    settled = False
                    continue
                if joint.goal is None:
                    continue
                off = abs(st.position - self._to_angle(joint, joint.goal))
                if st.moving or off > self.settle_tolerance:
                    settled = False
                if not st.moving and off > self.settle_tolerance:
                    self._resend_goal(joint, st)
            if settled:
                return states
            if time.monotonic() > deadline:
                name, st = self._worst(states)
                joint = self._joints[name]
                goal = self._to_angle(joint, joint.goal) if joint.goal is not None else st.position
                raise ServoHardwareError(
                    f"{self.port_name}: joint {name} (servo {joint.spec.servo_id}) did not settle "
                    f"within {timeout_s:g} s: at {math.degrees(st.position):.3f} deg, goal "
                    f"{math.degrees(goal):.3f} deg{', still moving' if st.moving else ''}"
                )
            time.sleep(POLL_S)

    def torque(self, on: bool) -> None:
        """Enable or disable torque on every joint (each servo confirms)."""
        self._check_open()
        for joint in self._joints.values():
            self._write(joint, "torque_enable", int(on))
            joint.torque = on

    def close(self) -> None:
        """Close the port (idempotent); torque is left as it is."""
        if self._closed:
            return
        self._closed = True
        with contextlib.suppress(Exception):
            if self._port.is_open:
                self._port.closePort()

    def __enter__(self) -> DynamixelBus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ extras
    @property
    def stats(self) -> BusStats:
        """Counts of what went over the wire so far."""
        return BusStats(
            self._port.transactions,
            self._port.tx_bytes,
            self._port.rx_bytes,
            self._retries,
            self._recoveries,
        )

    @property
    def joint_names(self) -> tuple[str, ...]:
        """The joints in rig order."""
        return tuple(self._joints)

    def profile(self, name: str) -> MoveProfile:
        """The profile registers written to a joint's servo."""
        return self._joint(name).profile

    def read_register(self, joint: str, register: str) -> int:
        """One register of a joint's servo (one READ), by its control-table name."""
        self._check_open()
        if register not in self.table:
            raise ConfigError(f"no register named {register!r} in the {self.table.model} table")
        return self._read(self._joint(joint), register)

    def read_block(self, joint: str, address: int, length: int) -> bytes:
        """``length`` bytes of a joint's servo from ``address`` (one READ)."""
        self._check_open()
        target = self._joint(joint)

        def call() -> tuple[tuple[list[int], int], int]:
            data, result, error = self._ph.readTxRx(
                self._port, target.spec.servo_id, address, length
            )
            return (data, error), result

        (data, error), _ = self._transact(target, f"READ of {length} bytes at {address}", call)
        self._status(target, f"READ at {address}", error)
        return bytes(data)

    def write_register(self, joint: str, register: str, value: int) -> None:
        """Write one register of a joint's servo (one confirmed WRITE); goals go by :meth:`move`."""
        self._check_open()
        if register == "goal_position":
            raise ConfigError("goal_position is written by move(), which checks the joint limits")
        if register not in self.table:
            raise ConfigError(f"no register named {register!r} in the {self.table.model} table")
        self._write(self._joint(joint), register, value)

    # ------------------------------------------------------------------ setup
    def _plan_joint(self, spec: JointSpec) -> _Joint:
        ends = joint_to_pulses(
            spec.limits,
            gear_ratio=spec.gear_ratio,
            direction=spec.direction,
            zero_offset=spec.zero_offset,
        )
        lo, hi = math.ceil(min(ends) - 1e-9), math.floor(max(ends) + 1e-9)
        if lo >= 0 and hi <= PULSES_PER_REV - 1:
            mode = 3
        elif lo >= -_EXTENDED_RANGE and hi <= _EXTENDED_RANGE:
            mode = 4
            log.warning(
                "joint %s spans servo pulses %d..%d, beyond one turn: extended position mode, "
                "in which the servo does not enforce position limits (gonio still does)",
                spec.name,
                lo,
                hi,
            )
        else:
            raise ConfigError(
                f"joint {spec.name}: its limits span servo pulses {lo}..{hi}; expected within "
                f"+-{_EXTENDED_RANGE} (256 servo turns)"
            )
        profile = profile_for_joint(
            spec.max_velocity,
            spec.max_acceleration,
            spec.gear_ratio,
            velocity_limit=self.table["velocity_limit"].default,
            joint=spec.name,
        )
        return _Joint(spec, mode, (lo, hi), profile)

    def _open(self) -> None:
        try:
            opened = self._port.openPort()
        except (serial.SerialException, OSError) as exc:
            raise CommError(
                f"cannot open servo port {self.port_name}: {exc}; check [servos] port in the rig "
                "file, that the adapter is plugged in, and that you may use it (dialout group)"
            ) from None
        if not opened or not self._port.setBaudRate(self.baudrate):
            raise CommError(
                f"{self.port_name}: dynamixel_sdk cannot set {self.baudrate} bit/s; accepted: "
                "9600, 57600, 115200, 1000000, 2000000, 3000000, 4000000"
            )
        self._check_latency_timer()

    def _check_latency_timer(self) -> None:
        name = Path(self.port_name).resolve().name
        timer = Path("/sys/bus/usb-serial/devices") / name / "latency_timer"
        with contextlib.suppress(OSError, ValueError):
            value = int(timer.read_text())
            if value > 1:
                log.warning(
                    "%s: USB latency timer is %d ms; set it to 1 ms for fast polling (README)",
                    self.port_name,
                    value,
                )

    def _configure(self, joint: _Joint) -> None:
        spec = joint.spec
        number = self._ping(joint)
        if number != self.table.model_number:
            names = {t.model_number: t.model for t in MODELS.values()}
            raise ConfigError(
                f"{self.port_name}: servo {spec.servo_id} (joint {spec.name}) is model number "
                f"{number} ({names.get(number, 'unknown')}); the rig expects {self.table.model} "
                f"({self.table.model_number})"
            )
        bits = self._read(joint, "hardware_error_status")
        if bits:
            self._hardware_error(joint, bits)
        velocity_limit = self._read(joint, "velocity_limit")
        joint.profile = profile_for_joint(
            spec.max_velocity,
            spec.max_acceleration,
            spec.gear_ratio,
            velocity_limit=velocity_limit,
            joint=spec.name,
        )
        drive = self._read(joint, "drive_mode")
        wanted = {
            "operating_mode": joint.mode,
            "return_delay_time": self.return_delay_us // 2,
            "drive_mode": drive & ~0x05,
        }
        if joint.mode == 3:
            wanted["min_position_limit"], wanted["max_position_limit"] = joint.limits
        changes = {n: v for n, v in wanted.items() if self._read(joint, n) != v}
        if changes:
            if self._read(joint, "torque_enable"):
                self._write(joint, "torque_enable", 0)
            # limits: write the wider one first so min <= max holds at every step
            for name in sorted(changes, key=lambda n: n != "max_position_limit"):
                self._write(joint, name, changes[name])
            log.info("servo %d (%s): EEPROM set %s", spec.servo_id, spec.name, changes)
        self._write_profile(joint)
        joint.torque = bool(self._read(joint, "torque_enable"))

    def _write_profile(self, joint: _Joint) -> None:
        self._write(joint, "status_return_level", 2)
        data = self.table["profile_acceleration"].encode(joint.profile.acceleration)
        data += self.table["profile_velocity"].encode(joint.profile.velocity)
        self._write_raw(joint, self.table["profile_acceleration"].address, data, "profile")

    # ------------------------------------------------------------------ transactions
    def _transact(
        self,
        joint: _Joint | Callable[[], _Joint | None] | None,
        what: str,
        call: Callable[[], tuple[T, int]],
        *,
        retry: bool = True,
    ) -> tuple[T, int]:
        """Run one SDK call under the port lock; retry transient failures.

        ``call`` returns (value, result) where result is the SDK's COMM_* code;
        the caller inspects status error bytes itself.
        """
        attempts = self.retries + 1 if retry else 1
        result = sdk.COMM_TX_FAIL
        for attempt in range(attempts):
            with self._lock:
                try:
                    value, result = call()
                except (IndexError, ValueError, TypeError):
                    # the SDK indexes into replies it has not length-checked: a malformed
                    # (but CRC-valid) status packet is a corrupt reply, not a crash
                    value, result = None, sdk.COMM_RX_CORRUPT  # type: ignore[assignment]
                finally:
                    self._port.is_using = False
            if result == sdk.COMM_SUCCESS:
                return value, result  # type: ignore[return-value]  # a success has its value
            if result not in _TRANSIENT:
                break
            if attempt + 1 < attempts:
                self._retries += 1
                self._drain()
        who = joint() if callable(joint) else joint
        raise CommError(f"{self._where(who)}: {what} failed: {self._result_text(result, attempts)}")

    def _drain(self) -> None:
        """Let a late reply arrive, then discard it.

        Status packets do not say which instruction they answer, so a reply that
        comes after its timeout could be taken for the answer to the retry.
        """
        time.sleep(min(self._port.allowance_ms / 1000.0, 0.1))
        with self._lock, contextlib.suppress(Exception):
            self._port.clearPort()

    def _result_text(self, result: int, attempts: int) -> str:
        text = str(self._ph.getTxRxResult(result)).removeprefix("[TxRxResult] ")
        tries = f" after {attempts} attempts" if attempts > 1 else ""
        if result == sdk.COMM_RX_TIMEOUT:
            text += f" (no reply{tries}; check power, cabling, ID and baud rate {self.baudrate})"
        elif tries:
            text += tries
        return f"{text} (SDK result {result})"

    def _where(self, joint: _Joint | None) -> str:
        if joint is None:
            return self.port_name
        return f"{self.port_name}: servo {joint.spec.servo_id} (joint {joint.spec.name})"

    def _status(self, joint: _Joint, what: str, error: int) -> None:
        """Raise for a status error other than the alert bit (which is handled by the caller)."""
        if error & 0x7F:
            raise CommError(f"{self._where(joint)}: {what} refused: {decode_status_error(error)}")

    def _ping(self, joint: _Joint) -> int:
        def call() -> tuple[tuple[int, int], int]:
            number, result, error = self._ph.ping(self._port, joint.spec.servo_id)
            return (number, error), result

        (number, error), _ = self._transact(joint, "PING", call)
        self._status(joint, "PING", error)
        return int(number)

    def _read(self, joint: _Joint, name: str) -> int:
        entry = self.table[name]

        def call() -> tuple[tuple[list[int], int], int]:
            data, result, error = self._ph.readTxRx(
                self._port, joint.spec.servo_id, entry.address, entry.size
            )
            if result == sdk.COMM_SUCCESS and error & 0x7F == 3:  # the servo saw a bad CRC
                return (data, error), sdk.COMM_RX_CORRUPT
            if result == sdk.COMM_SUCCESS and not error & 0x7F and len(data) != entry.size:
                return (data, error), sdk.COMM_RX_CORRUPT  # a short reply
            return (data, error), result

        (data, error), _ = self._transact(joint, f"READ of {name}", call)
        self._status(joint, f"READ of {name}", error)
        return entry.decode(data[: entry.size])

    def _write(self, joint: _Joint, name: str, value: int) -> None:
        entry = self.table[name]
        self._write_raw(joint, entry.address, entry.encode(value), f"{name} = {value}")

    def _write_raw(self, joint: _Joint, address: int, data: bytes, what: str) -> None:
        def call() -> tuple[int, int]:
            result, error = self._ph.writeTxRx(
                self._port, joint.spec.servo_id, address, len(data), list(data)
            )
            if result == sdk.COMM_SUCCESS and error & 0x7F == 3:
                return error, sdk.COMM_RX_CORRUPT
            return error, result

        error, _ = self._transact(joint, f"WRITE of {what}", call)
        self._status(joint, f"WRITE of {what}", error)

    def _read_state(self) -> dict[int, tuple[int, bytes]]:
        ids = list(self._by_id)
        missing: list[int] = []

        def call() -> tuple[dict[int, tuple[int, bytes]], int]:
            missing.clear()
            result = self._ph.syncReadTx(
                self._port, _STATE_START, _STATE_LENGTH, ids, len(ids), self.fast
            )
            if result != sdk.COMM_SUCCESS:
                return {}, result
            if self.fast:
                return self._fast_rx(ids, missing)
            out: dict[int, tuple[int, bytes]] = {}
            for servo_id in ids:
                data, result, error = self._ph.readRx(self._port, servo_id, _STATE_LENGTH)
                if result == sdk.COMM_SUCCESS and len(data) != _STATE_LENGTH:
                    result = sdk.COMM_RX_CORRUPT  # a short reply
                if result != sdk.COMM_SUCCESS:
                    missing.append(servo_id)
                    return out, result
                out[servo_id] = (error, bytes(data))
            return out, sdk.COMM_SUCCESS

        def who() -> _Joint | None:
            return self._by_id[missing[0]] if missing else None

        name = "FAST_SYNC_READ" if self.fast else "SYNC_READ"
        out, _ = self._transact(who, f"{name} of the joint states", call)
        return out

    def _fast_rx(
        self, ids: list[int], missing: list[int]
    ) -> tuple[dict[int, tuple[int, bytes]], int]:
        packet, result = self._ph.rxPacket(self._port, True)
        if result != sdk.COMM_SUCCESS:
            missing.append(ids[0])
            return {}, result
        # The SDK leaves byte stuffing in fast replies; undo it as for any status packet.
        packet = self._ph.removeStuffing(list(packet))
        length = packet[5] | packet[6] << 8
        body = packet[
            8 : 7 + length
        ]  # error, ID, data, CRC per servo; the last CRC is the packet's
        step = _STATE_LENGTH + 4
        out: dict[int, tuple[int, bytes]] = {}
        for k, servo_id in enumerate(ids):
            section = body[k * step : (k + 1) * step]
            if len(section) < step or section[1] != servo_id:
                missing.append(servo_id)
                return out, sdk.COMM_RX_CORRUPT
            out[servo_id] = (section[0], bytes(section[2 : 2 + _STATE_LENGTH]))
        return out, sdk.COMM_SUCCESS

    # ------------------------------------------------------------------ recovery
    def _resend_goal(self, joint: _Joint, st: JointState) -> None:
        if joint.goal is None:
            return
        if joint.resent >= self.retries:
            raise ServoHardwareError(
                f"{self._where(joint)}: stopped at {math.degrees(st.position):.3f} deg, short of "
                f"its goal {math.degrees(self._to_angle(joint, joint.goal)):.3f} deg, after "
                f"{joint.resent} re-sent goals"
            )
        joint.resent += 1
        self._retries += 1
        self._write(joint, "goal_position", joint.goal)

    def _hardware_error(self, joint: _Joint, bits: int) -> None:
        names = ", ".join(decode_hardware_error(bits))
        where = self._where(joint)
        recovered = self._recovered_this_move
        allowed = (
            self.on_hardware_error == "reboot"
            and not bits & ~REBOOTABLE
            and joint.spec.servo_id not in recovered
        )
        if not allowed:
            self._stop_all()
            why = (
                "policy is 'stop'"
                if self.on_hardware_error == "stop"
                else "not recoverable by reboot"
                if bits & ~REBOOTABLE
                else "second error in one move"
            )
            raise ServoHardwareError(
                f"{where}: hardware error {names} (0x{bits:02x}); torque is off on every joint "
                f"({why})"
            )
        log.warning("%s: hardware error %s; rebooting it", where, names)
        recovered.add(joint.spec.servo_id)
        self._reboot(joint)
        self._recoveries += 1

    def _reboot(self, joint: _Joint) -> None:
        def call() -> tuple[int, int]:
            result, error = self._ph.reboot(self._port, joint.spec.servo_id)
            return error, result

        with contextlib.suppress(CommError):  # the reply may be lost as it goes down
            self._transact(joint, "REBOOT", call, retry=False)
        deadline = time.monotonic() + self.reboot_wait_s
        while True:
            time.sleep(0.02)
            try:
                self._ping(joint)
                break
            except CommError:
                if time.monotonic() > deadline:
                    self._stop_all()
                    raise ServoHardwareError(
                        f"{self._where(joint)}: did not answer within {self.reboot_wait_s:g} s "
                        "of REBOOT; torque is off on every joint"
                    ) from None
        bits = self._read(joint, "hardware_error_status")
        if bits:
            self._stop_all()
            raise ServoHardwareError(
                f"{self._where(joint)}: hardware error "
                f"{', '.join(decode_hardware_error(bits))} persists after REBOOT; torque is off "
                "on every joint"
            )
        self._write_profile(joint)
        self._write(joint, "torque_enable", 1)
        joint.torque = True
        if joint.goal is not None:
            self._write(joint, "goal_position", joint.goal)

    def _stop_all(self) -> None:
        """Torque off everywhere: broadcast first (needs no replies), then each servo."""
        entry = self.table["torque_enable"]
        with self._lock:
            try:
                self._ph.writeTxOnly(self._port, sdk.BROADCAST_ID, entry.address, 1, [0])
            finally:
                self._port.is_using = False
        for joint in self._joints.values():
            joint.torque = False
            with contextlib.suppress(CommError):
                self._write(joint, "torque_enable", 0)

    # ------------------------------------------------------------------ helpers
    def _check_open(self) -> None:
        if self._closed:
            raise CommError(f"{self.port_name}: the servo bus is closed")

    def _joint(self, name: str) -> _Joint:
        try:
            return self._joints[name]
        except KeyError:
            raise ConfigError(
                f"no joint named {name!r} on this bus; accepted: {', '.join(self._joints)}"
            ) from None

    def _to_pulses(self, joint: _Joint, angle: float) -> int:
        spec = joint.spec
        pulses = joint_to_pulses(
            angle,
            gear_ratio=spec.gear_ratio,
            direction=spec.direction,
            zero_offset=spec.zero_offset,
        )
        lo, hi = joint.limits
        return min(max(round(float(pulses)), lo), hi)

    def _to_angle(self, joint: _Joint, pulses: float) -> float:
        spec = joint.spec
        return float(
            pulses_to_joint(
                pulses,
                gear_ratio=spec.gear_ratio,
                direction=spec.direction,
                zero_offset=spec.zero_offset,
            )
        )

    def _worst(self, states: Mapping[str, JointState]) -> tuple[str, JointState]:
        def miss(item: tuple[str, JointState]) -> float:
            joint = self._joints[item[0]]
            if joint.goal is None:
                return -1.0
            return abs(item[1].position - self._to_angle(joint, joint.goal)) + item[1].moving

        return max(states.items(), key=miss)
