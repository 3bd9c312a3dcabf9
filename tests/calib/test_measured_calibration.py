"""The whole chain on the simulated rig: calibrate as a lab would, then measure gold with it.

``gonio calib geometric``, ``kinematic`` and ``radiometric`` (in that order, into one
file) measure the calibration of the gold scene's rig; the same small plan is then
acquired twice, once with that file and once with the scene's true calibration, and
GGX (conductor Fresnel) is fitted to each.  The frames' noise is drawn from the scene's
seed and the file names, so both runs see the same noise: what differs is the
calibration alone.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest
from support.calib_rig import SCENES, fast_rig

from calib.commands import run_geometric, run_kinematic, run_radiometric
from gonio import acquire, brdf
from gonio.calibration import load_calibration
from gonio.fit import fit
from gonio.store import RunStore

GOLD = SCENES / "gold.toml"
ALPHA = 0.2  # the gold scene's

#: Around the gold lobe in and out of the plane of incidence: the poses that tell alpha.
PLAN = """
[plan]
name = "lobe"
[sampling]
scheme = "list"
pairs_deg = [
    [30.0, 0.0, 10.0, 180.0],
    [30.0, 0.0, 20.0, 180.0],
    [30.0, 0.0, 30.0, 180.0],
    [30.0, 0.0, 40.0, 180.0],
    [30.0, 0.0, 55.0, 180.0],
    [30.0, 0.0, 30.0, 150.0],
    [50.0, 0.0, 30.0, 180.0],
    [50.0, 0.0, 45.0, 180.0],
    [50.0, 0.0, 50.0, 180.0],
    [50.0, 0.0, 60.0, 180.0],
    [50.0, 0.0, 50.0, 210.0],
    [15.0, 0.0, 15.0, 180.0],
]
[timing]
settle_s = 0.1
exposure_s = 0.001
frames_per_pose = 2
frame_overhead_s = 0.1
"""


@dataclass(frozen=True)
class Fitted:
    alpha: float
    sigma: float
    f0: tuple[float, ...]  # reflectance at normal incidence per channel, from eta and k


@dataclass(frozen=True)
class Chain:
    measured: Fitted
    true: Fitted
    calibration: Path
    payloads: dict[str, dict]


def _fit(run: Path) -> Fitted:
    with RunStore.open(run, readonly=True) as store:
        samples = store.samples()
    result = fit(samples, brdf.get("ggx", fresnel="conductor"))
    return Fitted(
        float(result.params["alpha"]),
        float(result.uncertainty["alpha"]),
        tuple(
            ((n - 1.0) ** 2 + k**2) / ((n + 1.0) ** 2 + k**2)
            for n, k in zip(result.params["eta"], result.params["k"], strict=True)
        ),
    )


@pytest.fixture(scope="module")
def chain(tmp_path_factory: pytest.TempPathFactory) -> Chain:
    folder = tmp_path_factory.mktemp("chain")
    rig = fast_rig(folder)
    ledger = folder / "ledger.sqlite"
    out = folder / "calibration.toml"
    payloads = {
        "geometric": run_geometric(rig, GOLD, out, ledger=ledger),
        "kinematic": run_kinematic(rig, GOLD, out, ledger=ledger),
        "radiometric": run_radiometric(rig, GOLD, out, ledger=ledger),
    }
    plan = folder / "plan.toml"
    plan.write_text(PLAN)
    fits = {}
    for name, calibration in (("measured", out), ("true", None)):
        outcome = acquire.start(
            rig_path=rig,
            plan_path=plan,
            out=folder / name,
            scene_path=GOLD,
            calibration_path=calibration,
            ledger=ledger,
        )
        assert outcome.status == "complete", outcome
        fits[name] = _fit(outcome.run)
    return Chain(fits["measured"], fits["true"], out, payloads)


def test_every_procedure_of_the_chain_passes_its_own_thresholds(chain: Chain) -> None:
    for name, payload in chain.payloads.items():
        assert payload["passes"] is True, (name, payload.get("problems"))
    calibration = load_calibration(chain.calibration)
    assert calibration.source == "gonio calib geometric + kinematic + radiometric"
    assert any(abs(x) > 0 for x in calibration.camera_mount)


def test_a_narrow_lens_holds_k2_and_k1_carries_the_radial_distortion(chain: Chain) -> None:
    geometric = chain.payloads["geometric"]
    assert any(note.startswith("k2 held at 0") for note in geometric["notes"])
    assert geometric["distortion"][1] == 0.0
    assert "k2" not in geometric["sigma"]
    assert geometric["distortion"][0] == pytest.approx(-0.05, rel=0.03)  # the scene's k1


def test_the_measured_calibration_fits_golds_alpha_within_half_a_percent(chain: Chain) -> None:
    assert abs(chain.measured.alpha / ALPHA - 1.0) < 0.005


def test_the_measured_calibration_is_no_worse_than_one_and_a_half_times_the_truth(
    chain: Chain,
) -> None:
    """An acquisition's error is taken as at least its fit's own standard uncertainty.

    With the true calibration the error is the noise's, and a noise draw can land
    arbitrarily close to the truth; no calibration can be held to beat that draw.
    """
    true_error = max(abs(chain.true.alpha - ALPHA), chain.true.sigma)
    assert abs(chain.measured.alpha - ALPHA) <= 1.5 * true_error, (chain.measured, chain.true)


def test_the_measured_calibration_recovers_golds_reflectance_as_well(chain: Chain) -> None:
    """The white reference sets the scale: gold reflects 95 % of red at normal incidence, and
    a -0.25 % error in E_ref (the holder's edge in the target's outer patches) moved the fitted
    eta by 10 %; F0 is what that scale measures."""
    for measured, true in zip(chain.measured.f0, chain.true.f0, strict=True):
        assert abs(measured / true - 1.0) < 1e-3, (chain.measured, chain.true)
