"""``gonio bench bus``: what one pose costs on the servo bus.

Measured on the rig's own bus (the emulator's pty for a simulated rig, the
U2D2 for a lab rig) through the real driver:

* the round trip of one SYNC_READ of every joint's state, against the baseline
  of reading the same bytes with one READ per servo, in the same run;
* FAST_SYNC_READ, the same way;
* one SYNC_WRITE of every goal, against one confirmed WRITE per servo;
* the transactions and bytes one real pose move takes (goal, then polling
  until settled);
* bytes per transaction against the Protocol 2.0 minimum, and the time those
  bytes take on a wire at the configured baud rate (8N1: 10 bits per byte, plus
  each servo's Return Delay Time).  A pty moves bytes far faster than a wire,
  so the wire time is the figure that predicts the lab.
"""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

from gonio.config import RigConfig
from gonio.connect import SimulatedServoBus, open_servo_bus

__all__ = ["BusBench", "BusRow", "bench_bus", "min_bytes"]

_STATE_LENGTH = 14  # Moving .. Present Position, what the driver reads per servo


def min_bytes(operation: str, n: int, data: int = _STATE_LENGTH) -> int:
    """Fewest bytes Protocol 2.0 needs for ``operation`` on ``n`` servos (no stuffing).

    An instruction packet is 10 bytes of framing (header 4, ID, LEN 2, INST,
    CRC 2) plus its parameters; a status packet is 11 (framing and the error
    byte) plus its data.
    """
    if operation == "sync_read":  # address 2, length 2, IDs; then a status per servo
        return (10 + 4 + n) + n * (11 + data)
    if operation == "fast_sync_read":  # one status: error, ID, data, CRC per servo
        return (10 + 4 + n) + (8 + n * (data + 4))
    if operation == "sync_write":  # address, length, then ID + 4 bytes per servo
        return 10 + 4 + n * 5
    if operation == "unicast_read":
        return n * ((10 + 4) + (11 + data))
    if operation == "unicast_write":
        return n * ((10 + 2 + 4) + 11)
    raise ValueError(f"unknown operation {operation!r}")


@dataclass(frozen=True)
class BusRow:
    """One operation's figures.

    Attributes
    ----------
    operation:
        What was timed.
    median_ms, p95_ms:
        Round trip through the driver, wall-clock milliseconds.
    baseline:
        The operation it is compared with ('' for none).
    baseline_ms:
        The baseline's median, ms (NaN for none).
    transactions:
        Instruction packets per operation.
    bytes:
        Bytes on the wire per operation, both directions, as measured.
    min_bytes:
        The Protocol 2.0 minimum for it.
    wire_ms:
        Time the measured bytes take at the configured baud rate, plus return delays.
    """

    operation: str
    median_ms: float
    p95_ms: float
    baseline: str
    baseline_ms: float
    transactions: float
    bytes: float
    min_bytes: int
    wire_ms: float

    @property
    def ratio(self) -> float:
        """median / baseline median (NaN without a baseline)."""
        return self.median_ms / self.baseline_ms if self.baseline else math.nan

    def as_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["ratio"] = self.ratio
        return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in out.items()}


@dataclass(frozen=True)
class BusBench:
    """The whole benchmark: the rows, and one measured pose move."""

    port: str
    baudrate: int
    servos: int
    repeat: int
    rows: tuple[BusRow, ...]
    move_transactions: int
    move_bytes: int
    move_s: float

    def as_dict(self) -> dict[str, Any]:
        return {
            "benchmark": "bus",
            "port": self.port,
            "baudrate": self.baudrate,
            "servos": self.servos,
            "repeat": self.repeat,
            "rows": [r.as_dict() for r in self.rows],
            "pose_move": {
                "transactions": self.move_transactions,
                "bytes": self.move_bytes,
                "seconds": self.move_s,
            },
        }


def _timed(driver: Any, repeat: int, op: Callable[[], object]) -> tuple[list[float], float, float]:
    """(times in ms, transactions per call, bytes per call)."""
    before = driver.stats
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        op()
        times.append((time.perf_counter() - t) * 1000.0)
    after = driver.stats
    calls = float(repeat)
    return (
        times,
        (after.transactions - before.transactions) / calls,
        (after.tx_bytes + after.rx_bytes - before.tx_bytes - before.rx_bytes) / calls,
    )


def _p95(times: list[float]) -> float:
    return sorted(times)[min(len(times) - 1, math.ceil(0.95 * len(times)) - 1)]


def bench_bus(
    rig: RigConfig, repeat: int = 200, progress: Callable[[str], None] | None = None
) -> BusBench:
    """Time the bus operations of ``rig``'s servos (see the module docstring).

    The arms move once, by a few degrees inside their limits, and back.
    """
    say = progress or (lambda _msg: None)
    bus = open_servo_bus(rig)
    driver: Any = bus.driver if isinstance(bus, SimulatedServoBus) else bus
    try:
        names = driver.joint_names
        n = len(names)
        baud = driver.baudrate
        delay_ms = driver.return_delay_us / 1000.0

        def wire(nbytes: float, replies: int) -> float:
            return nbytes * 10.0 / baud * 1000.0 + replies * delay_ms

        rows = []
        say("unicast reads (baseline)")
        base_read, _, _ = _timed(
            driver, repeat, lambda: [driver.read_block(j, 122, _STATE_LENGTH) for j in names]
        )
        for mode, label in ((False, "sync_read"), (True, "fast_sync_read")):
            say(label)
            driver.fast = mode
            times, txn, nbytes = _timed(driver, repeat, driver.state)
            rows.append(
                BusRow(
                    label,
                    statistics.median(times),
                    _p95(times),
                    f"{n} x READ",
                    statistics.median(base_read),
                    txn,
                    nbytes,
                    min_bytes(label, n),
                    wire(nbytes, n),
                )
            )
        driver.fast = rig.servos.sync_read == "fast"

        state = driver.state()
        here = {name: st.position for name, st in state.items()}
        driver.torque(True)
        say("unicast writes (baseline)")
        base_write, _, _ = _timed(
            driver,
            repeat,
            lambda: [
                driver.write_register(j, "profile_velocity", driver.profile(j).velocity)
                for j in names
            ],
        )
        say("sync_write")
        times, txn, nbytes = _timed(driver, repeat, lambda: driver.move(here))
        rows.append(
            BusRow(
                "sync_write",
                statistics.median(times),
                _p95(times),
                f"{n} x WRITE",
                statistics.median(base_write),
                txn,
                nbytes,
                min_bytes("sync_write", n),
                wire(nbytes, 0),
            )
        )

        say("one pose move")
        target = {}
        for spec in rig.joints:
            lo, hi = spec.limits
            step = math.radians(10.0)
            goal = (
                here[spec.name] + step if here[spec.name] + step <= hi else here[spec.name] - step
            )
            target[spec.name] = min(max(goal, lo), hi)
        before = driver.stats
        t = time.perf_counter()
        driver.move(target)
        driver.wait_settled(timeout_s=60.0)
        move_s = time.perf_counter() - t
        after = driver.stats
        driver.move(here)
        driver.wait_settled(timeout_s=60.0)
        return BusBench(
            port=driver.port_name,
            baudrate=baud,
            servos=n,
            repeat=repeat,
            rows=tuple(rows),
            move_transactions=after.transactions - before.transactions,
            move_bytes=after.tx_bytes + after.rx_bytes - before.tx_bytes - before.rx_bytes,
            move_s=move_s,
        )
    finally:
        bus.close()
