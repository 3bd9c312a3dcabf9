"""``gonio report``: the page, its plots and its JSON, on a small simulated run built once."""

from __future__ import annotations

import contextlib
import io
import json
import math
import re
import shutil
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread

from gonio import acquire, brdf
from gonio import report as report_module
from gonio.capture import ShutterLedger
from gonio.report import parse_model, read_facts, split_models
from gonio.store import PoseRecord, RunStore

REPO = Path(__file__).resolve().parents[2]
SCENE = REPO / "configs" / "scenes" / "plastic.toml"
SIM_RIG = REPO / "configs" / "rigs" / "sim.toml"

# Two incidences swept in the plane, one pose out of it, and two pairs the rig cannot
# reach (camera 10 deg from the light; exact retroreflection at the pole).
PLAN = """
[plan]
name = "report-test"
description = "two incidences in the plane, one pose out of it"
[sampling]
scheme = "list"
pairs_deg = [
    [30.0, 0.0, 10.0, 180.0],
    [30.0, 0.0, 30.0, 180.0],
    [30.0, 0.0, 50.0, 180.0],
    [30.0, 0.0, 40.0, 0.0],
    [60.0, 0.0, 40.0, 180.0],
    [60.0, 0.0, 60.0, 180.0],
    [60.0, 0.0, 75.0, 180.0],
    [45.0, 0.0, 45.0, 90.0],
    [0.0, 0.0, 0.0, 0.0],
]
[timing]
settle_s = 0.1
exposure_s = 0.01
frames_per_pose = 1
frame_overhead_s = 0.1
"""


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    """``gonio ARGS`` in this process: (exit code, stdout, stderr), as main() ends it."""
    from gonio import cli

    stdout, stderr = io.StringIO(), io.StringIO()
    code = 0
    with (
        pytest.MonkeyPatch.context() as mp,
        contextlib.redirect_stdout(stdout),
        contextlib.redirect_stderr(stderr),
    ):
        mp.setattr(sys, "argv", ["gonio", *args])
        mp.setenv("COLUMNS", "200")
        try:
            cli.main()
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    return subprocess.CompletedProcess(args, code, stdout.getvalue(), stderr.getvalue())


class _Page(HTMLParser):
    """The parts of the page a test reads: image links, table rows, visible text."""

    def __init__(self) -> None:
        super().__init__()
        self.images: list[str] = []
        self.rows: list[list[str]] = []
        self.text: list[str] = []
        self._cell: list[str] | None = None
        self._skip = False

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        if tag == "img":
            self.images.append(dict(attrs)["src"] or "")
        elif tag == "tr":
            self.rows.append([])
        elif tag in ("td", "th"):
            self._cell = []
        elif tag == "style":
            self._skip = True

    def handle_endtag(self, tag: str) -> None:
        if tag in ("td", "th") and self._cell is not None:
            self.rows[-1].append("".join(self._cell).strip())
            self._cell = None
        elif tag == "style":
            self._skip = False

    def handle_data(self, data: str) -> None:
        if self._skip:
            return
        self.text.append(data)
        if self._cell is not None:
            self._cell.append(data)


def read_page(path: Path) -> _Page:
    page = _Page()
    page.feed(path.read_text(encoding="utf-8"))
    return page


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """A small simulated run of the plastic scene (one frame lost: a failed pose) and its report."""
    tmp = tmp_path_factory.mktemp("report")
    rig_text = SIM_RIG.read_text().replace("time_scale = 10.0", "time_scale = 40.0")
    rig_text = rig_text.replace(
        '[camera]\nkind = "sim"',
        '[camera]\nkind = "sim"\nretries = 0\nfaults = [{ kind = "no_file", after = 2 }]',
    )
    assert "time_scale = 40.0" in rig_text
    assert "no_file" in rig_text
    (tmp / "rig.toml").write_text(rig_text)
    (tmp / "plan.toml").write_text(PLAN)
    ledger = tmp / "ledger.sqlite"
    outcome = acquire.start(
        rig_path=tmp / "rig.toml",
        plan_path=tmp / "plan.toml",
        out=tmp / "run",
        scene_path=SCENE,
        ledger=ledger,
        prior="scene",
    )
    assert outcome.poses_failed == 1
    assert outcome.poses_unreachable == 2
    result = run_cli("report", str(outcome.run), "--json")
    assert result.returncode == 0, result.stderr
    with RunStore.open(outcome.run, readonly=True) as store:
        samples = store.samples()
        captures = store.captures()
        run_id = store.meta["run_id"]
    with ShutterLedger(ledger) as book:
        actuations = len(book.run_actuations(run_id))
    return {
        "tmp": tmp,
        "run": outcome.run,
        "ledger": ledger,
        "json": result,
        "payload": json.loads(result.stdout),
        "samples": samples,
        "captures": len(captures),
        "actuations": actuations,
    }


def png_size(path: Path) -> tuple[int, int]:
    """(width, height) from the IHDR chunk, after checking the signature."""
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n", f"{path.name} is not a PNG"
    assert head[12:16] == b"IHDR"
    return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")


# --------------------------------------------------------------------------- the page


def test_the_report_goes_into_the_run_folder_by_default(built: dict) -> None:
    run = built["run"]
    assert built["payload"]["report"] == str(run / "report.html")
    assert (run / "report.html").is_file()
    assert (run / "report").is_dir()
    assert not [p.name for p in run.iterdir() if p.name.startswith(".")], "temporary left over"


def test_every_linked_plot_exists_and_is_a_valid_png_of_sensible_size(built: dict) -> None:
    run = built["run"]
    page = read_page(run / "report.html")
    assert len(page.images) >= 6
    for src in page.images:
        assert not src.startswith(("/", "http")), f"{src}: links must be relative"
        path = run / src
        assert path.is_file(), f"{src} is linked but missing"
        width, height = png_size(path)
        assert 400 <= width <= 3000, (src, width)
        assert 250 <= height <= 3000, (src, height)
        pixels = imread(path)  # decodes the whole file
        assert pixels.shape[:2] == (height, width)
        assert float(pixels[..., :3].std()) > 0.01, f"{src} is blank"
    linked = {(run / src).resolve() for src in page.images}
    assert linked == {p.resolve() for p in (run / "report").iterdir()}, "a PNG nobody links"


def test_the_page_names_the_model_and_the_numbers_that_matter(built: dict) -> None:
    page = read_page(built["run"] / "report.html")
    text = " ".join(page.text)
    glance = {row[0]: row[1] for row in page.rows if len(row) == 2}
    n = len(built["samples"])
    assert glance["BRDF samples"].startswith(f"{n:,} in 3 channels")
    # the ledger's count, which includes the frame that never arrived
    assert built["actuations"] == built["captures"] + 1
    assert glance["shutter actuations"] == f"{built['actuations']:,}"
    assert glance["frames stored"] == f"{built['captures']:,}"
    assert glance["poses failed"].startswith("1;")
    assert "light-hides-camera: 1" in glance["pairs out of reach"]
    assert glance["status"] == "interrupted"
    assert glance["plan"].startswith("report-test")
    assert glance["sample"].startswith("plastic")
    assert "rated 100,000" in glance["camera"]
    assert "lambert+ggx(fresnel=schlick)" in text
    assert "the simulation's truth" in text
    assert "gonio acquire --resume" in text  # an interrupted run says how to finish it


def test_the_parameter_table_holds_each_fitted_value_with_its_truth(built: dict) -> None:
    page = read_page(built["run"] / "report.html")
    table = {row[0]: row for row in page.rows if len(row) == 5}
    assert set(table) >= {"rho[r]", "rho[g]", "rho[b]", "alpha", "f0[r]", "f0[g]", "f0[b]"}
    params = built["payload"]["params"]
    value, sigma = table["alpha"][2].split(" \u00b1 ")
    assert float(value) == pytest.approx(params["alpha"], rel=1e-3)
    assert float(sigma) == pytest.approx(built["payload"]["uncertainty"]["alpha"], rel=0.05)
    assert float(table["alpha"][3]) == 0.1  # the scene's truth
    assert float(table["rho[r]"][3]) == 0.6


def test_no_nan_or_infinity_reaches_the_page(built: dict) -> None:
    text = (built["run"] / "report.html").read_text(encoding="utf-8")
    assert re.search(r"\bnan\b", text, re.IGNORECASE) is None
    assert re.search(r"\binf(inity)?\b", text, re.IGNORECASE) is None


# --------------------------------------------------------------------------- the JSON


def test_json_prints_one_object_with_the_contract(built: dict) -> None:
    result, payload = built["json"], built["payload"]
    assert result.stdout.count("\n") == 1  # one object, one line
    assert {"report", "plots", "model", "params", "errors", "n_samples"} <= set(payload)
    assert payload["model"] == "lambert+ggx(fresnel=schlick)"  # the scene's own family
    assert payload["n_samples"] == len(built["samples"])
    page = read_page(Path(payload["report"]))
    linked = [(built["run"] / src).resolve() for src in page.images]
    assert [Path(p).resolve() for p in payload["plots"]] == linked
    names = {s.name for s in brdf.get("lambert+ggx").param_spec}
    assert set(payload["params"]) == names
    for value in payload["params"].values():
        values = value if isinstance(value, list) else [value]
        assert all(isinstance(v, float) and math.isfinite(v) for v in values)
    assert payload["errors"]
    assert all(math.isfinite(v) for v in payload["errors"].values())
    # the simulation's truth is recovered (a check on what the page will show)
    assert payload["params"]["alpha"] == pytest.approx(0.1, rel=0.05)


def test_compare_ranks_the_models_and_the_page_shows_the_best(built: dict, tmp_path: Path) -> None:
    out = tmp_path / "compared.html"
    result = run_cli(
        "report", str(built["run"]), "--compare", "lambert,lambert+ggx", "--out", str(out), "--json"
    )
    assert result.returncode == 0, result.stderr
    payload = json.loads(result.stdout)
    best = brdf.get("lambert+ggx").label
    assert payload["model"] == best
    assert [r["model"] for r in payload["ranking"]] == [best, "lambert"]
    assert payload["ranking"][1]["delta_bic"] > 10.0
    assert (tmp_path / "compared" / "compare.png").is_file()
    assert str(tmp_path / "compared" / "compare.png") in payload["plots"]
    text = " ".join(read_page(out).text)
    assert "of the 2 models compared it has the lowest BIC" in text


# --------------------------------------------------------------------------- bad inputs


def one_error_line(result: subprocess.CompletedProcess[str]) -> str:
    assert result.returncode == 2, result
    assert result.stdout == ""
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("gonio: error: ")
    return lines[0]


def empty_run(folder: Path) -> Path:
    store = RunStore.create(
        folder,
        rig_text=SIM_RIG.read_text(),
        plan_text=PLAN,
        poses=[PoseRecord(0, (0.0, 0.0, 1.0), (math.sin(0.5), 0.0, math.cos(0.5)))],
    )
    store.close()
    return folder


@pytest.mark.parametrize(
    ("case", "expect"),
    [
        ("not a run folder", "not a gonio run folder"),
        ("no such folder", "no such run folder"),
        ("a run with no samples", "holds no BRDF samples"),
        ("an unknown model", "unknown BRDF model 'glitter'"),
        ("a malformed option", "should read name=value"),
        ("an --out folder that does not exist", "does not exist"),
        ("an --out that is not .html", "ending in .html"),
    ],
)
def test_bad_input_gives_one_line_exit_2_and_writes_nothing(
    built: dict, tmp_path: Path, case: str, expect: str
) -> None:
    run = built["run"]
    args = {
        "not a run folder": [str(tmp_path)],
        "no such folder": [str(tmp_path / "nowhere")],
        "a run with no samples": [str(empty_run(tmp_path / "empty"))],
        "an unknown model": [str(run), "--model", "glitter", "--out", str(tmp_path / "r.html")],
        "a malformed option": [
            str(run),
            "--model",
            "ggx(fresnel)",
            "--out",
            str(tmp_path / "r.html"),
        ],
        "an --out folder that does not exist": [str(run), "--out", str(tmp_path / "no" / "r.html")],
        "an --out that is not .html": [str(run), "--out", str(tmp_path / "r.txt")],
    }[case]
    before = written(tmp_path)
    line = one_error_line(run_cli("report", *args))
    assert expect in line
    assert written(tmp_path) == before


def written(folder: Path) -> list[str]:
    """Every file under ``folder``, but SQLite's own -wal/-shm files (any reader makes them)."""
    return sorted(str(p) for p in folder.rglob("*") if not p.name.endswith(("-wal", "-shm")))


def test_a_png_folder_holding_other_files_is_refused_not_replaced(
    built: dict, tmp_path: Path
) -> None:
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep me")
    line = one_error_line(
        run_cli("report", str(built["run"]), "--out", str(tmp_path / "mine.html"))
    )
    assert "holds files other than PNGs" in line
    assert (tmp_path / "mine" / "notes.txt").read_text() == "keep me"
    assert not (tmp_path / "mine.html").exists()


def test_a_failure_while_drawing_leaves_the_previous_report_as_it_was(
    built: dict, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "r.html"  # an earlier report, distinguishable from what a new one draws
    shutil.copytree(built["run"] / "report", tmp_path / "r")
    for png in (tmp_path / "r").iterdir():
        png.write_bytes(png.read_bytes() + b"earlier")
    out.write_text("<p>the earlier report</p>", encoding="utf-8")
    before = {p.name: p.read_bytes() for p in (tmp_path / "r").iterdir()}
    page = out.read_bytes()

    def broken(*_args: object, **_kwargs: object) -> None:
        raise RuntimeError("the plotting library fell over")

    monkeypatch.setattr(report_module, "_residuals_png", broken)
    with pytest.raises(RuntimeError, match="fell over"):
        report_module.write_report(built["run"], out=out)
    assert out.read_bytes() == page
    assert {p.name: p.read_bytes() for p in (tmp_path / "r").iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r", "r.html"]


# --------------------------------------------------------------------------- pieces


def test_a_report_never_creates_a_shutter_ledger_and_says_where_counts_came_from(
    built: dict, tmp_path: Path
) -> None:
    missing = tmp_path / "elsewhere.sqlite"
    with RunStore.open(built["run"], readonly=True) as store:
        facts = read_facts(store, store.poses(), ledger=missing)
        from_ledger = read_facts(store, store.poses(), ledger=built["ledger"])
    assert not missing.exists()
    assert facts.actuations_source == "captures"
    assert facts.actuations == built["captures"]  # a lower bound: the lost frame is not there
    assert "is not there" in facts.ledger_note
    assert from_ledger.actuations_source == "ledger"
    assert from_ledger.actuations == built["actuations"]
    assert from_ledger.body_actuations is not None
    assert from_ledger.body_actuations >= built["actuations"]


def test_wall_time_is_the_time_spent_running(built: dict) -> None:
    with RunStore.open(built["run"], readonly=True) as store:
        history = store.status_history()
        facts = read_facts(store, store.poses())
    assert [h.status for h in history] == ["running", "interrupted"]
    expected = (history[1].time - history[0].time).total_seconds()
    assert facts.wall_s == pytest.approx(expected)


@pytest.mark.parametrize(
    "label",
    [
        "lambert",
        "ggx(fresnel=conductor)",
        "lambert+ggx(fresnel=dielectric)",
        "lambert+beckmann(fresnel=schlick, g1=walter)",
        "lambert+retro",
    ],
)
def test_a_model_label_as_gonio_prints_it_builds_that_model(label: str) -> None:
    assert parse_model(label).label == parse_model(parse_model(label).label).label
    assert parse_model(label).label.replace(" ", "") == brdf_label(label).replace(" ", "")


def brdf_label(label: str) -> str:
    """The label gonio.brdf gives the same model built its own way."""
    name = re.sub(r"\([^)]*\)", "", label)
    options = dict(re.findall(r"(\w+)=(\w+)", label))
    return brdf.get(name, **options).label


def test_model_lists_split_at_commas_outside_parentheses() -> None:
    assert split_models("ggx(fresnel=schlick, g1=walter),lambert") == [
        "ggx(fresnel=schlick, g1=walter)",
        "lambert",
    ]


def test_the_plane_of_incidence_keeps_samples_in_the_plane_only() -> None:
    wi = np.array([[math.sin(0.5), 0.0, math.cos(0.5)]] * 3)
    wo = np.array(
        [
            [-math.sin(0.4), 0.0, math.cos(0.4)],  # mirror side, in the plane
            [0.0, math.sin(0.4), math.cos(0.4)],  # 90 deg out of it
            [math.sin(0.2), 0.0, math.cos(0.2)],  # the light's side
        ]
    )
    out = report_module._out_of_plane(wi, wo)
    assert out[0] == pytest.approx(0.0, abs=1e-12)
    assert out[1] == pytest.approx(math.sin(0.4))
    signed = report_module._signed_view(wi, wo)
    assert signed[0] == pytest.approx(math.degrees(0.4))
    assert signed[2] == pytest.approx(-math.degrees(0.2))
