"""The simulated rig for the calibration tests: sped up, with its own ledger."""

from __future__ import annotations

from pathlib import Path

from calib.session import Session

REPO = Path(__file__).resolve().parents[2]
SCENES = REPO / "configs" / "scenes"
SIM_RIG = REPO / "configs" / "rigs" / "sim.toml"


def fast_rig(folder: Path, extra: str = "") -> Path:
    """The default simulated rig with its emulator running 40x faster than the wall clock."""
    text = SIM_RIG.read_text().replace("time_scale = 10.0", "time_scale = 40.0")
    assert "time_scale = 40.0" in text
    path = folder / "rig.toml"
    path.write_text(text + extra)
    return path


def open_session(folder: Path, scene: str | Path = "gold.toml") -> Session:
    """A calibration session on the simulated rig photographing ``scene``."""
    folder.mkdir(parents=True, exist_ok=True)
    scene_path = scene if isinstance(scene, Path) else SCENES / scene
    return Session.open(
        fast_rig(folder), scene_path, folder / "session", ledger=folder / "ledger.sqlite"
    )
