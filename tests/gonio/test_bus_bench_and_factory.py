"""The device factory and ``gonio bench bus``, on the shipped simulated rig."""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from gonio.bench_bus import min_bytes
from gonio.config import DynamixelServosConfig, load_rig
from gonio.connect import SimulatedServoBus, open_servo_bus
from gonio.errors import CommError

REPO = Path(__file__).resolve().parents[2]
SIM_RIG = REPO / "configs" / "rigs" / "sim.toml"


def test_a_sim_rig_runs_the_real_driver_against_the_emulator() -> None:
    rig = load_rig(SIM_RIG)
    bus = open_servo_bus(rig)
    try:
        assert isinstance(bus, SimulatedServoBus)
        assert type(bus.driver).__module__ == "drivers.dynamixel"
        assert bus.driver.port_name == bus.emulator.port
        states = bus.state()
        assert set(states) == set(rig.joint_names)
        # every joint starts at zero, or at the limit nearest zero
        for joint in rig.joints:
            rest = min(max(0.0, joint.limits[0]), joint.limits[1])
            assert states[joint.name].position == pytest.approx(rest, abs=math.radians(0.1))
    finally:
        bus.close()
    with pytest.raises(KeyError):
        bus.emulator.servo(rig.joints[0].servo_id + 1000)
    assert bus.emulator._stop.is_set()  # closing the bus stopped the emulator


def test_a_dynamixel_rig_on_a_missing_port_is_one_clear_error(tmp_path: Path) -> None:
    port = tmp_path / "ttyUSB9"
    servos = DynamixelServosConfig(kind="dynamixel", port=str(port))
    rig = dataclasses.replace(load_rig(SIM_RIG), servos=servos)
    with pytest.raises(CommError, match=r"cannot open servo port .*ttyUSB9"):
        open_servo_bus(rig)


def test_min_bytes_is_what_the_emulator_counts_for_one_sync_read() -> None:
    bus = open_servo_bus(load_rig(SIM_RIG))
    try:
        assert isinstance(bus, SimulatedServoBus)
        n = len(bus.driver.joint_names)
        before_in, before_out = bus.emulator.bytes_in, bus.emulator.bytes_out
        bus.state()
        bus.state()  # the second reply proves the first one has been counted
        counted = (bus.emulator.bytes_in - before_in) + (bus.emulator.bytes_out - before_out)
        assert counted == 2 * min_bytes("sync_read", n)
    finally:
        bus.close()


def test_bench_bus_json_reports_every_operation_against_its_baseline() -> None:
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "gonio.cli",
            "bench",
            "bus",
            "--rig",
            str(SIM_RIG),
            "--repeat",
            "5",
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert run.returncode == 0, run.stderr
    payload = json.loads(run.stdout)
    rows = {row["operation"]: row for row in payload["rows"]}
    assert set(rows) == {"sync_read", "fast_sync_read", "sync_write"}
    for row in rows.values():
        assert row["transactions"] == 1
        assert row["bytes"] >= row["min_bytes"]
        assert row["baseline_ms"] > 0
        assert row["ratio"] == pytest.approx(row["median_ms"] / row["baseline_ms"])
    assert rows["fast_sync_read"]["min_bytes"] < rows["sync_read"]["min_bytes"]
    assert payload["pose_move"]["transactions"] >= 2  # a SYNC_WRITE, then polls until settled


def test_bench_bus_with_a_missing_rig_file_is_exit_2_and_one_line(tmp_path: Path) -> None:
    run = subprocess.run(
        [sys.executable, "-m", "gonio.cli", "bench", "bus", "--rig", str(tmp_path / "nope.toml")],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert run.returncode == 2
    assert run.stderr.count("\n") == 1
    assert "nope.toml" in run.stderr
