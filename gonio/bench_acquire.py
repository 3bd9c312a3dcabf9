"""``gonio bench acquire``: where the wall time of a pose goes on the simulated rig.

Runs a complete simulated acquisition (the real driver against the servo
emulator, the simulated camera writing DNGs, LibRaw decoding them, SQLite
committing them) into a temporary folder and splits the wall time per pose
into its stages:

* **move**: move and wait until settled, against the baseline of the servo
  profile's own time for the same moves (planned in emulator time, divided by
  the emulator's ``time_scale``): the ratio is what polling and settling
  detection add to the physics;
* **capture**: render the region of interest, add the sensor's noise, write the DNG;
* **radiometry**: decode, HDR merge, patches to BRDF samples;
* **commit**: one SQLite transaction per pose;

and reports the shutter actuations spent per BRDF sample measured.
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["AcquireBench", "bench_acquire"]

STAGES = ("move", "capture", "radiometry", "commit")


@dataclass(frozen=True)
class AcquireBench:
    """The figures of one benchmark run (seconds are wall-clock)."""

    scene: str
    plan: str
    poses: int
    actuations: int
    samples: int
    wall_s: float
    per_pose_s: dict[str, float]
    planned_move_per_pose_s: float

    @property
    def actuations_per_sample(self) -> float:
        return self.actuations / self.samples if self.samples else float("inf")

    @property
    def move_ratio(self) -> float:
        planned = self.planned_move_per_pose_s
        return self.per_pose_s["move"] / planned if planned > 0 else float("nan")

    def as_dict(self) -> dict[str, Any]:
        return {
            "benchmark": "acquire",
            "scene": self.scene,
            "plan": self.plan,
            "poses": self.poses,
            "actuations": self.actuations,
            "samples": self.samples,
            "wall_s": self.wall_s,
            "per_pose_s": self.per_pose_s,
            "planned_move_per_pose_s": self.planned_move_per_pose_s,
            "move_ratio": self.move_ratio,
            "actuations_per_sample": self.actuations_per_sample,
        }


def bench_acquire(
    rig: Path = Path("configs/rigs/sim.toml"),
    plan: Path = Path("configs/plans/quick.toml"),
    scene: Path = Path("configs/scenes/gold.toml"),
) -> AcquireBench:
    """Measure ``scene`` with ``plan`` on the simulated ``rig`` and split the time per pose."""
    from gonio import acquire

    with tempfile.TemporaryDirectory(prefix="gonio-bench-") as tmp:
        t = time.perf_counter()
        outcome = acquire.start(
            rig_path=rig,
            plan_path=plan,
            out=Path(tmp) / "run",
            scene_path=scene,
            ledger=Path(tmp) / "ledger.sqlite",
            prior="scene",
        )
        wall = time.perf_counter() - t
    n = max(outcome.poses_measured, 1)
    return AcquireBench(
        scene=str(scene),
        plan=str(plan),
        poses=outcome.poses_measured,
        actuations=outcome.actuations_run,
        samples=outcome.samples,
        wall_s=wall,
        per_pose_s={stage: outcome.timings.get(stage, 0.0) / n for stage in STAGES},
        planned_move_per_pose_s=outcome.timings.get("planned_move", 0.0) / n,
    )
