"""`gonio shutter` as a user runs it: a subprocess, its output and exit code.

Every run points GONIO_LEDGER (and the user data folders) into tmp_path, so no
test ever touches the real ledger.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from gonio.capture import ShutterLedger


def environment(tmp_path: Path, ledger: Path | None) -> dict[str, str]:
    env = dict(os.environ)
    env["HOME"] = str(tmp_path / "home")
    env["XDG_DATA_HOME"] = str(tmp_path / "home" / ".local" / "share")
    env.pop("GONIO_LEDGER", None)
    if ledger is not None:
        env["GONIO_LEDGER"] = str(ledger)
    return env


def start(tmp_path: Path, *args: str | Path, ledger: Path | None = None) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "gonio.cli", "shutter", *map(str, args)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=environment(tmp_path, ledger),
    )


def finish(proc: subprocess.Popen[str]) -> subprocess.CompletedProcess[str]:
    try:
        stdout, stderr = proc.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        raise
    return subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr)


def gonio_shutter(
    tmp_path: Path, *args: str | Path, ledger: Path | None = None
) -> subprocess.CompletedProcess[str]:
    return finish(start(tmp_path, *args, ledger=ledger))


def one_line_error(run: subprocess.CompletedProcess[str]) -> str:
    assert run.returncode == 2, (run.stdout, run.stderr)
    assert "Traceback" not in run.stderr
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1, run.stderr
    assert lines[0].startswith("gonio: error: ")
    return lines[0]


def test_shutter_json_lists_every_body_with_its_count(tmp_path: Path) -> None:
    ledger = tmp_path / "ledger.sqlite"
    with ShutterLedger(ledger) as book:
        book.register("DSLR-7", 150_000)
        book.register("SILENT-2", 500_000, "electronic")
        for frame in range(4):
            book.record("DSLR-7", "run-1", 0, frame)
            book.record("SILENT-2", "run-1", 0, frame)
    run = gonio_shutter(tmp_path, "--json", ledger=ledger)
    assert run.returncode == 0, run.stderr
    payload = json.loads(run.stdout)
    assert payload["ledger"] == str(ledger)
    bodies = {b["serial"]: b for b in payload["bodies"]}
    assert set(bodies) == {"DSLR-7", "SILENT-2"}
    for body in bodies.values():
        assert {"serial", "actuations", "rated_life", "shutter"} <= set(body)
    dslr, silent = bodies["DSLR-7"], bodies["SILENT-2"]
    assert (dslr["shutter"], dslr["actuations"], dslr["rated_life"]) == ("mechanical", 4, 150_000)
    assert dslr["remaining"] == 150_000 - 4
    assert dslr["percent_used"] == pytest.approx(100 * 4 / 150_000)
    assert (silent["shutter"], silent["actuations"], silent["recorded_electronic"]) == (
        "electronic",
        0,
        4,
    )
    assert not (tmp_path / "home").exists(), "the user's data folder is never touched"


def test_register_and_set_count_then_list_for_people(tmp_path: Path) -> None:
    ledger = tmp_path / "ledger.sqlite"
    registered = gonio_shutter(
        tmp_path, "register", "CAM-9", "--rated-life", "200000", "--json", ledger=ledger
    )
    assert registered.returncode == 0, registered.stderr
    first = json.loads(registered.stdout)
    assert first["created"] is True
    assert (first["body"]["rated_life"], first["body"]["shutter"]) == (200_000, "mechanical")

    corrected = gonio_shutter(
        tmp_path, "--ledger", ledger, "register", "CAM-9", "--rated-life", "300000"
    )
    assert corrected.returncode == 0, corrected.stderr
    assert corrected.stdout.startswith("updated CAM-9")

    set_count = gonio_shutter(
        tmp_path, "set-count", "CAM-9", "12345", "--note", "menu", "--json", ledger=ledger
    )
    assert set_count.returncode == 0, set_count.stderr
    adjusted = json.loads(set_count.stdout)
    assert adjusted["body"]["actuations"] == 12_345
    assert (adjusted["adjustment"]["before"], adjusted["adjustment"]["note"]) == (0, "menu")
    with ShutterLedger(ledger) as book:
        assert [a.reading for a in book.adjustments("CAM-9")] == [12_345]

    listing = gonio_shutter(tmp_path, ledger=ledger)
    assert listing.returncode == 0, listing.stderr
    for text in ("CAM-9", "mechanical", "12,345", "300,000", "4.1 %", "287,655"):
        assert text in listing.stdout, text


def test_the_ledger_option_wins_over_the_environment(tmp_path: Path) -> None:
    chosen, other = tmp_path / "chosen.sqlite", tmp_path / "other.sqlite"
    with ShutterLedger(chosen) as book:
        book.register("IN-CHOSEN", 1000)
    run = gonio_shutter(tmp_path, "--ledger", chosen, "--json", ledger=other)
    assert run.returncode == 0, run.stderr
    assert [b["serial"] for b in json.loads(run.stdout)["bodies"]] == ["IN-CHOSEN"]


def test_bad_input_is_one_line_and_exit_code_2(tmp_path: Path) -> None:
    ledger = tmp_path / "ledger.sqlite"
    with ShutterLedger(ledger) as book:
        book.register("CAM-1", 1000)
    not_a_ledger = tmp_path / "notes.txt"
    not_a_ledger.write_text("shutter count: lots\n" * 50, encoding="utf-8")
    cases = {
        "folder .* does not exist": ("--ledger", tmp_path / "nowhere" / "l.sqlite"),
        "not a usable gonio shutter ledger": ("--ledger", not_a_ledger, "--json"),
        "is a folder": ("--ledger", tmp_path),
        "'GHOST' is not registered": ("set-count", "GHOST", "5"),
        "set-count N: expected a whole number >= 0": ("set-count", "CAM-1", "lots"),
        "--rated-life N is required": ("register", "CAM-2"),
        "--rated-life: expected a whole number >= 1": ("register", "CAM-2", "--rated-life", "0"),
        "--shutter: accepted: mechanical, electronic": (
            "register",
            "CAM-2",
            "--rated-life",
            "5",
            "--shutter",
            "rolling",
        ),
    }
    running = {text: start(tmp_path, *args, ledger=ledger) for text, args in cases.items()}
    for text, proc in running.items():
        line = one_line_error(finish(proc))
        assert re.search(text, line), (text, line)
    with ShutterLedger(ledger) as book:
        assert [b.serial for b in book.bodies()] == ["CAM-1"], "nothing was half-registered"
