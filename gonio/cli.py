"""The ``gonio`` command.

Every command that prints a result takes ``--json`` and then prints exactly one
JSON object on stdout (progress, if any, goes to stderr). A
:class:`~gonio.errors.GonioError` becomes one line on stderr and exit code 2;
any other exception is a bug and keeps its traceback.

Commands: ``demo``, ``models``, ``plan``, ``acquire``, ``export``,
``shutter``, ``fit``, ``report``, ``calib geometric|radiometric|kinematic`` and
``bench brdf|bus|plan|raw|acquire|fit``.  Each command imports what it needs inside
its function, so ``gonio --help`` stays fast.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

from gonio import __version__, brdf
from gonio.errors import GonioError

app = typer.Typer(
    name="gonio",
    help="Gonioreflectometer control, shutter-budgeted acquisition and BRDF fitting.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
bench_app = typer.Typer(help="Benchmarks: figures and ratios against a baseline in the same run.")
app.add_typer(bench_app, name="bench")

# Piped output (a log, CI) gets a width that fits the tables instead of rich's 80.
out = Console(width=None if sys.stdout.isatty() else 120)
err = Console(stderr=True)

JsonFlag = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout.")]

# The demo's materials: each registered model at representative parameters.
DEMO_MATERIALS: tuple[tuple[str, str, dict[str, str], dict[str, Any]], ...] = (
    ("matte white", "lambert", {}, {"rho": 0.9}),
    ("rough clay", "oren-nayar", {}, {"rho": 0.8, "roughness": 0.5}),
    ("plastic", "lambert+ggx", {}, {"rho": [0.6, 0.1, 0.1], "alpha": 0.1, "f0": 0.04}),
    (
        "gold",
        "ggx",
        {"fresnel": "conductor"},
        {"alpha": 0.2, "eta": [0.18, 0.42, 1.37], "k": [3.42, 2.35, 1.77]},
    ),
    ("glass, frosted", "beckmann", {"fresnel": "dielectric"}, {"alpha": 0.3, "eta": 1.5}),
    ("near mirror", "ggx", {}, {"alpha": 0.01, "f0": 0.95}),
    ("brushed metal", "ward", {}, {"rho_s": 0.8, "alpha_x": 0.05, "alpha_y": 0.3}),
    ("classic Cook-Torrance", "cook-torrance", {}, {"m": 0.3, "f0": 0.5}),
    ("Phong, normalised", "phong", {}, {"rho_d": 0.4, "rho_s": 0.5, "n": 100.0}),
    ("Phong, reciprocal", "phong-reciprocal", {}, {"k_d": 0.2, "k_s": 1.0, "n": 10.0}),
    ("Phong, original", "phong-original", {}, {"k_d": 0.1, "k_s": 1.0, "n": 10.0}),
    ("Blinn-Phong", "blinn-phong", {}, {"rho_d": 0.4, "rho_s": 0.5, "n": 100.0}),
    ("road sign", "lambert+retro", {}, {"rho": 0.3, "rho_r": 0.6, "n": 200.0}),
)
DEMO_VIEWS_DEG = (0.0, 30.0, 60.0, 80.0, 89.0)


def _view(deg: float) -> np.ndarray:
    t = math.radians(deg)
    return np.array([math.sin(t), 0.0, math.cos(t)])


def _emit(payload: dict[str, Any]) -> None:
    sys.stdout.write(json.dumps(payload) + "\n")


def _demo_materials(plot: Path | None, as_json: bool) -> None:
    """Directional albedo of a set of materials, one per model, seen from five angles.

    A material reflecting more than it receives (albedo > 1) is flagged: the
    reciprocal Phong here does; no energy-conserving model ever does.
    """
    models = [brdf.get(name, **options) for _, name, options, _ in DEMO_MATERIALS]
    rows: list[dict[str, Any]] = []
    for (label, _, _, params), model in zip(DEMO_MATERIALS, models, strict=True):
        albedos = [brdf.albedo(model, params, _view(d)) for d in DEMO_VIEWS_DEG]
        rows.append(
            {
                "material": label,
                "model": model.label,
                "reciprocal": model.reciprocal,
                "albedo": {
                    f"{d:g}": a.tolist() for d, a in zip(DEMO_VIEWS_DEG, albedos, strict=True)
                },
                "max_albedo": float(max(np.max(a) for a in albedos)),
            }
        )
    if plot is not None:
        from gonio import plots

        lobes = [
            plots.plane_of_incidence(model, params, math.radians(45), label)
            for (label, _, _, params), model in zip(DEMO_MATERIALS, models, strict=True)
        ]
        plots.write_lobes_png(lobes, plot)
    if as_json:
        payload: dict[str, Any] = {"views_deg": list(DEMO_VIEWS_DEG), "materials": rows}
        if plot is not None:
            payload["plot"] = str(plot)
        _emit(payload)
        return
    table = Table(title="Directional albedo (mean over channels) by view angle theta_o")
    table.add_column("material")
    table.add_column("model")
    for d in DEMO_VIEWS_DEG:
        table.add_column(f"{d:g} deg", justify="right")
    table.add_column("reciprocal", justify="center")
    for row in rows:
        cells = []
        for d in DEMO_VIEWS_DEG:
            a = float(np.mean(row["albedo"][f"{d:g}"]))
            cells.append(f"[bold red]{a:.3f}[/]" if a > 1.0 + 1e-9 else f"{a:.3f}")
        table.add_row(
            row["material"], row["model"], *cells, "yes" if row["reciprocal"] else "[red]no[/]"
        )
    out.print(table)
    out.print("[bold red]red[/]: reflects more energy than it receives.")
    if plot is not None:
        out.print(f"lobes in the plane of incidence, light at 45 deg: {plot}")


@app.command()
def models(as_json: JsonFlag = False) -> None:
    """List the registered BRDF models, their options and parameters."""
    entries: list[dict[str, Any]] = []
    for name, entry in brdf.MODELS.items():
        model = brdf.get(name)
        entries.append(
            {
                "name": name,
                "options": {k: list(v) for k, v in entry.options.items()},
                "reciprocal": model.reciprocal,
                "params": [
                    {
                        "name": s.name,
                        "default": s.default,
                        "lower": s.lower,
                        "upper": s.upper,
                        "scale": s.scale,
                        "per_channel": s.per_channel,
                        "optional": s.optional,
                        "unit": s.unit,
                        "doc": s.doc,
                    }
                    for s in model.param_spec
                ],
            }
        )
    if as_json:
        _emit({"models": entries})
        return
    table = Table(title="BRDF models (parameters shown for the default options)")
    table.add_column("model")
    table.add_column("options")
    table.add_column("parameters  (c) = per channel")
    for e in entries:
        params = ", ".join(
            f"{p['name']}{' (c)' if p['per_channel'] else ''}{'?' if p['optional'] else ''}"
            f" [{p['lower']:g}, {p['upper']:g}]"
            for p in e["params"]
        )
        opts = "; ".join(f"{k}: {' | '.join(v)}" for k, v in e["options"].items())
        table.add_row(e["name"], opts, params)
    out.print(table)


def _hms(seconds: float) -> str:
    s = round(seconds)
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


def _write_atomically(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file in the same folder and a rename."""
    import os
    import tempfile

    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise GonioError(f"--out {path}: cannot write there: {exc.strerror or exc}") from None
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        raise GonioError(f"--out {path}: cannot write there: {exc.strerror or exc}") from None
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


@app.command("plan")
def plan_command(
    rig: Annotated[Path, typer.Argument(help="Rig file, e.g. configs/rigs/sim.toml.")],
    plan: Annotated[Path, typer.Argument(help="Plan file, e.g. configs/plans/quick.toml.")],
    out_file: Annotated[
        Path | None,
        typer.Option("--out", help="Also write the plan as JSON to this file (atomically)."),
    ] = None,
    as_json: JsonFlag = False,
) -> None:
    """Plan a measurement: poses, reductions, unreachable pairs, time and actuations.

    The poses are ordered for the least move time; the raster order (the plan's
    own nested loop) and a lower bound on any order are printed beside it.
    """
    from gonio.plan import plan_from_files

    with err.status("planning"):
        result = plan_from_files(rig, plan)
    payload = result.as_dict()
    if out_file is not None:
        _write_atomically(out_file, json.dumps(payload, indent=1) + "\n")
    if as_json:
        _emit(payload)
        return
    t = payload["time_s"]
    counts = payload["counts"]
    summary = Table(title=f"Plan {payload['plan']!r} on rig {payload['rig']!r}", show_header=False)
    summary.add_column("what")
    summary.add_column("value", justify="right")
    summary.add_row("direction pairs in the plan", f"{counts['raw']:,}")
    for name, removed in payload["reductions"].items():
        summary.add_row(f"  removed as {name}", f"{removed:,}")
    summary.add_row("poses to measure", f"[bold]{counts['poses']:,}[/]")
    summary.add_row("unreachable", f"{counts['unreachable']:,}")
    for reason, count in payload["unreachable_by_reason"].items():
        if count:
            summary.add_row(f"  {reason}", f"{count:,}")
    summary.add_row(
        "closest approach to retroreflection", f"{payload['min_retro_separation_deg']:.2f} deg"
    )
    summary.add_row("via-points inserted", f"{payload['via_points']:,}")
    summary.add_row(
        "shutter actuations",
        f"{payload['actuations']:,} ({payload['frames_per_pose']} per pose)",
    )
    out.print(summary)
    times = Table(title="Estimated time")
    times.add_column("")
    times.add_column("s", justify="right")
    times.add_column("h:mm:ss", justify="right")
    times.add_column("vs lower bound", justify="right")
    bound = t["lower_bound"]

    def row(label: str, seconds: float | None, ratio: bool = False) -> None:
        if seconds is None:
            times.add_row(label, "-", "-", "")
            return
        vs = f"{seconds / bound:.3f}" if ratio and bound else ""
        times.add_row(label, f"{seconds:,.1f}", _hms(seconds), vs)

    row(f"moves, {payload['order']} order (move + settle)", t["ordered"], True)
    row("moves, raster order", t["raster"], True)
    row(f"lower bound on any order ({t['lower_bound_method']})", bound, True)
    row("  of which moving", t["move"])
    row("  of which settling", t["settle"])
    row("exposure", t["exposure"])
    row("frame overhead (readout, transfer)", t["frame_overhead"])
    row("[bold]total[/]", t["total"])
    out.print(times)
    if t["raster"]:
        out.print(f"ordered / raster = {t['ordered'] / t['raster']:.3f}")
    if counts["unreachable"]:
        table = Table(title="Unreachable pairs (first 10)")
        for col in ("theta_i", "phi_i", "theta_o", "phi_o", "reason"):
            table.add_column(col, justify="left" if col == "reason" else "right")
        for u in payload["unreachable"][:10]:
            table.add_row(
                *(f"{u[k]:.1f}" for k in ("theta_i_deg", "phi_i_deg", "theta_o_deg", "phi_o_deg")),
                u["reason"],
            )
        out.print(table)
    if out_file is not None:
        out.print(f"plan written to {out_file}")


@bench_app.command("brdf")
def bench_brdf(
    n: Annotated[int, typer.Option(min=1000, help="Direction pairs per evaluation.")] = 1_000_000,
    repeat: Annotated[int, typer.Option(min=1, help="Timings per model; the best is kept.")] = 3,
    model: Annotated[str | None, typer.Option(help="Only this model (name or label).")] = None,
    as_json: JsonFlag = False,
) -> None:
    """Evaluations per second of every model, against an inline numpy twin of its formula."""
    from gonio import bench

    if model is not None and not any(model in (c.name, c.label) for c in bench.BRDF_CASES):
        labels = ", ".join(c.label for c in bench.BRDF_CASES)
        raise GonioError(f"--model {model!r} is not benchmarked; accepted: {labels}")
    with err.status("benchmarking") as status:
        rows = bench.bench_brdf(
            n, repeat, only=model, progress=lambda label: status.update(f"benchmarking {label}")
        )
    if as_json:
        _emit({"benchmark": "brdf", "n": n, "repeat": repeat, "rows": [r.as_dict() for r in rows]})
        return
    table = Table(title=f"BRDF evaluation, {n:,} direction pairs, best of {repeat}")
    table.add_column("model")
    table.add_column("gonio  M evals/s", justify="right")
    table.add_column("inline numpy  M evals/s", justify="right")
    table.add_column("ratio (target <= 1.5)", justify="right")
    for r in rows:
        ratio = f"{r.ratio:.2f}" if r.ratio <= 1.5 else f"[bold red]{r.ratio:.2f}[/]"
        table.add_row(r.label, f"{r.model_rate / 1e6:.1f}", f"{r.inline_rate / 1e6:.1f}", ratio)
    out.print(table)
    out.print(
        "ratio = gonio's time / the inline formula's time on the same arrays (1.0 = no overhead)"
    )


@bench_app.command("bus")
def bench_bus(
    rig: Annotated[Path, typer.Option(help="Rig file whose servo bus to measure.")] = Path(
        "configs/rigs/sim.toml"
    ),
    repeat: Annotated[int, typer.Option(min=5, help="Timings per operation.")] = 200,
    as_json: JsonFlag = False,
) -> None:
    """Round trips, transactions and bytes of the servo bus, against unicast baselines."""
    from gonio.bench_bus import bench_bus as run_bench
    from gonio.config import load_rig

    rig_config = load_rig(rig)
    with err.status("benchmarking the servo bus") as status:
        result = run_bench(rig_config, repeat, progress=lambda m: status.update(f"timing {m}"))
    if as_json:
        _emit(result.as_dict())
        return
    table = Table(
        title=f"Servo bus: {result.servos} servos at {result.baudrate:,} bit/s on {result.port}, "
        f"{repeat} timings each"
    )
    for name, justify in (
        ("operation", "left"),
        ("median ms", "right"),
        ("p95 ms", "right"),
        ("baseline", "left"),
        ("baseline ms", "right"),
        ("ratio", "right"),
        ("txn", "right"),
        ("bytes", "right"),
        ("min bytes", "right"),
        ("wire ms at baud", "right"),
    ):
        table.add_column(name, justify=justify)  # type: ignore[arg-type]
    for r in result.rows:
        table.add_row(
            r.operation,
            f"{r.median_ms:.3f}",
            f"{r.p95_ms:.3f}",
            r.baseline,
            f"{r.baseline_ms:.3f}",
            f"{r.ratio:.2f}",
            f"{r.transactions:g}",
            f"{r.bytes:g}",
            str(r.min_bytes),
            f"{r.wire_ms:.3f}",
        )
    out.print(table)
    out.print(
        f"one pose move (every joint 10 deg): {result.move_transactions} transactions, "
        f"{result.move_bytes:,} bytes, {result.move_s:.2f} s until settled"
    )
    out.print(
        "ratio = median / baseline median; wire ms = the bytes at the baud rate (10 bits each) "
        "plus return delays: what a real bus would take"
    )


@bench_app.command("plan")
def bench_plan(
    rig: Annotated[Path, typer.Option(help="Rig file to plan for.")] = Path(
        "configs/rigs/sim.toml"
    ),
    plan: Annotated[Path, typer.Option(help="Plan whose order is judged.")] = Path(
        "configs/plans/full.toml"
    ),
    sizes: Annotated[
        str, typer.Option(help="Comma-separated pose counts of the synthetic grids.")
    ] = "1000,10000,100000",
    as_json: JsonFlag = False,
) -> None:
    """Planning time for 1e3..1e5 poses; the full plan's order against raster and the bound."""
    from gonio import bench

    try:
        counts = tuple(int(s) for s in sizes.split(",") if s.strip())
    except ValueError:
        counts = ()
    if not counts or min(counts) < 10:
        raise GonioError(
            f"--sizes {sizes!r}: expected comma-separated integers >= 10, e.g. 1000,10000"
        )
    with err.status("benchmarking the planner") as status:
        rows, full = bench.bench_plan(rig, plan, counts, progress=status.update)
    if as_json:
        _emit(
            {
                "benchmark": "plan",
                "rig": str(rig),
                "sizes": [r.as_dict() for r in rows],
                "full_plan": full.as_dict(),
            }
        )
        return
    table = Table(title="Planning time (reductions, inverse kinematics, ordering, via-points)")
    for col in ("target", "poses", "raw pairs", "planning s", "ordered / raster"):
        table.add_column(col, justify="right")
    for r in rows:
        table.add_row(
            f"{r.target:,}",
            f"{r.poses:,}",
            f"{r.raw:,}",
            f"{r.planning_s:.2f}",
            f"{r.ordered_s / r.raster_s:.3f}" if r.raster_s else "-",
        )
    out.print(table)
    out.print("target: 1e4 poses planned and ordered in under 5 s")
    judge = Table(title=f"Order of plan {full.plan!r}: {full.poses:,} poses")
    judge.add_column("")
    judge.add_column("move + settle s", justify="right")
    judge.add_column("ratio", justify="right")
    judge.add_column("target", justify="right")
    judge.add_row("ordered", f"{full.ordered_s:,.1f}", "", "")
    judge.add_row("raster order", f"{full.raster_s:,.1f}", f"{full.over_raster:.3f}", "<= 0.7")
    judge.add_row(
        f"lower bound ({full.bound_method})",
        f"{full.lower_bound_s:,.1f}",
        f"{full.over_bound:.3f}",
        "<= 1.3",
    )
    out.print(judge)
    out.print(
        f"ratio = ordered / that row; planning {full.planning_s:.2f} s, bound "
        f"{full.bound_s:.2f} s, {full.via_points} via-points"
    )


@bench_app.command("raw")
def bench_raw(
    width: Annotated[int, typer.Option(min=22, help="Photosites per row (even).")] = 6000,
    height: Annotated[int, typer.Option(min=22, help="Photosite rows (even).")] = 4000,
    repeat: Annotated[int, typer.Option(min=1, help="Timings per step; the best is kept.")] = 3,
    as_json: JsonFlag = False,
) -> None:
    """Decode and HDR merge of a synthetic 14-bit RGGB DNG, against a bare rawpy read."""
    from gonio.bench_raw import bench_raw as run_bench

    if width % 2 or height % 2:
        raise GonioError(f"--width {width} --height {height}: both must be even (whole 2x2 cells)")
    with err.status("benchmarking RAW decoding") as status:
        result = run_bench(width, height, repeat, progress=status.update)
    if as_json:
        _emit(result.as_dict())
        return
    table = Table(
        title=f"RAW -> radiance: {width} x {height} ({width * height / 1e6:.1f} MP), "
        f"{result.bits}-bit {result.cfa} DNG of {result.file_mb:.0f} MB, best of {repeat}"
    )
    for name, justify in (
        ("step", "left"),
        ("seconds", "right"),
        ("baseline", "left"),
        ("baseline s", "right"),
        ("ratio", "right"),
        ("target", "right"),
        ("", "left"),
    ):
        table.add_column(name, justify=justify)  # type: ignore[arg-type]
    for r in result.rows:
        ratio = r.ratio
        if ratio is None:
            ratio_text = ""
        elif r.target is not None and ratio > r.target:
            ratio_text = f"[bold red]{ratio:.2f}[/]"
        else:
            ratio_text = f"{ratio:.2f}"
        table.add_row(
            r.step,
            "not measured" if r.seconds is None else f"{r.seconds:.3f}",
            r.baseline,
            "" if r.baseline_seconds is None else f"{r.baseline_seconds:.3f}",
            ratio_text,
            "" if r.target is None else f"<= {r.target:g}",
            r.note,
        )
    out.print(table)
    out.print(
        f"ratio = time / baseline time; decode checked against the definition to "
        f"{result.max_decode_error:.1e}; {result.workers} worker threads"
    )


# --------------------------------------------------------------------------- gonio shutter

shutter_app = typer.Typer(
    help="The shutter ledger: camera bodies and their actuations against rated life.",
    invoke_without_command=True,
)
app.add_typer(shutter_app, name="shutter")

LedgerOption = Annotated[
    Path | None,
    typer.Option(
        "--ledger",
        help="Shutter ledger file (default: $GONIO_LEDGER, else the user's data folder).",
    ),
]


def _shutter_options(
    ctx: typer.Context, ledger: Path | None, as_json: bool
) -> tuple[Path | None, bool]:
    """A subcommand's --ledger and --json, else those given to ``gonio shutter`` itself."""
    parent = ctx.obj if isinstance(ctx.obj, dict) else {}
    return (ledger if ledger is not None else parent.get("ledger")), (
        as_json or bool(parent.get("json"))
    )


def _whole_number(name: str, text: str | None, minimum: int) -> int:
    """An integer >= ``minimum`` from the command line (``150000`` or ``150_000``), or one line."""
    from gonio.errors import ConfigError

    try:
        value = int(text) if text is not None else None
    except ValueError:
        value = None
    if value is None or value < minimum:
        raise ConfigError(f"{name}: expected a whole number >= {minimum} (got {text!r})")
    return value


def _body_line(body: Any) -> str:
    wear = (
        f"{body.actuations:,} of {body.rated_life:,} rated actuations used "
        f"({body.percent_used:.1f} %), {body.remaining:,} left"
    )
    return f"{body.serial}: {body.shutter} shutter, {wear}"


@shutter_app.callback(invoke_without_command=True)
def shutter_list(
    ctx: typer.Context, ledger: LedgerOption = None, as_json: JsonFlag = False
) -> None:
    """List camera bodies: shutter, actuations, rated life, percent used, remaining.

    `register` adds a body (or corrects its rated life); `set-count` sets its
    count from the camera's own reading. Electronic-shutter frames are
    recorded but do not wear the shutter.
    """
    if ctx.invoked_subcommand is not None:
        ctx.obj = {"ledger": ledger, "json": as_json}
        return
    from gonio.capture import ShutterLedger

    with ShutterLedger(ledger) as book:
        bodies = book.bodies()
        path = book.path
    if as_json:
        _emit({"ledger": str(path), "bodies": [b.as_dict() for b in bodies]})
        return
    if not bodies:
        out.print(
            f"no camera bodies in {path}; register one with "
            "'gonio shutter register SERIAL --rated-life N'",
            markup=False,
            soft_wrap=True,
        )
        return
    table = Table(title=f"Camera bodies in {path}")
    for col in ("serial", "shutter", "actuations", "rated life", "used", "remaining"):
        table.add_column(col, justify="left" if col in ("serial", "shutter") else "right")
    table.add_column("electronic frames", justify="right")
    for b in bodies:
        used = f"{b.percent_used:.1f} %"
        table.add_row(
            b.serial,
            b.shutter,
            f"{b.actuations:,}",
            f"{b.rated_life:,}",
            f"[bold red]{used}[/]" if b.remaining <= 0 else used,
            f"{b.remaining:,}",
            f"{b.electronic:,}",
        )
    out.print(table)
    out.print("actuations = the count set from the camera + mechanical actuations recorded since")


@shutter_app.command("register")
def shutter_register(
    ctx: typer.Context,
    serial: Annotated[str, typer.Argument(help="The camera body's serial number.")],
    rated_life: Annotated[
        str | None, typer.Option("--rated-life", help="Rated shutter actuations, e.g. 150000.")
    ] = None,
    shutter: Annotated[
        str, typer.Option("--shutter", help="The body's shutter: mechanical or electronic.")
    ] = "mechanical",
    ledger: LedgerOption = None,
    as_json: JsonFlag = False,
) -> None:
    """Register a camera body, or correct a registered body's rated life and shutter."""
    from gonio.capture import ShutterLedger
    from gonio.errors import ConfigError

    ledger, as_json = _shutter_options(ctx, ledger, as_json)
    if rated_life is None:
        raise ConfigError(
            "register: --rated-life N is required (the rated shutter actuations, e.g. 150000)"
        )
    life = _whole_number("--rated-life", rated_life, 1)
    if shutter not in ("mechanical", "electronic"):
        raise ConfigError(f"--shutter: accepted: mechanical, electronic (got {shutter!r})")
    with ShutterLedger(ledger) as book:
        created = book.find(serial) is None
        body = book.register(serial, life, shutter)  # type: ignore[arg-type]
    if as_json:
        _emit({"created": created, "body": body.as_dict()})
        return
    out.print(
        f"{'registered' if created else 'updated'} {_body_line(body)}", markup=False, soft_wrap=True
    )


@shutter_app.command("set-count")
def shutter_set_count(
    ctx: typer.Context,
    serial: Annotated[str, typer.Argument(help="A registered camera body's serial number.")],
    count: Annotated[
        str | None, typer.Argument(help="The actuation count the camera reports now.")
    ] = None,
    note: Annotated[str, typer.Option("--note", help="Where the reading came from.")] = "",
    ledger: LedgerOption = None,
    as_json: JsonFlag = False,
) -> None:
    """Set a body's count to the camera's own reading (kept as a dated adjustment)."""
    from gonio.capture import ShutterLedger

    ledger, as_json = _shutter_options(ctx, ledger, as_json)
    value = _whole_number("set-count N", count, 0)
    with ShutterLedger(ledger) as book:
        body = book.set_count(serial, value, note)
        adjustment = book.adjustments(serial)[-1]
    if as_json:
        _emit(
            {
                "body": body.as_dict(),
                "adjustment": {
                    "date": adjustment.date,
                    "reading": adjustment.reading,
                    "before": adjustment.before,
                    "offset": adjustment.offset,
                    "note": adjustment.note,
                },
            }
        )
        return
    out.print(
        f"set {_body_line(body)} (was {adjustment.before:,}; recorded {adjustment.date})",
        markup=False,
        soft_wrap=True,
    )


@app.command("export")
def export_command(
    run: Annotated[Path, typer.Argument(help="A run folder (the one holding run.sqlite).")],
    fmt: Annotated[
        str | None,
        typer.Option("--format", help="csv (the sample interchange CSV) or merl (MERL .binary)."),
    ] = None,
    out_file: Annotated[
        Path | None, typer.Option("--out", help="The file to write (atomically; replaced).")
    ] = None,
    as_json: JsonFlag = False,
) -> None:
    """Export a run's BRDF samples as the interchange CSV or a MERL .binary table.

    A run still being measured can be exported: the file holds the poses
    committed so far. MERL cells hold the mean of their samples; empty cells
    are -1 (see the README for the conventions).
    """
    from gonio.store import EXPORT_FORMATS, RunStore, export_csv, export_merl

    if fmt not in EXPORT_FORMATS:
        given = "is required" if fmt is None else f"{fmt!r} is not a format"
        raise GonioError(f"--format {given}; accepted: {', '.join(EXPORT_FORMATS)}")
    if out_file is None:
        raise GonioError("--out FILE is required: the file to write the export to")
    with RunStore.open(run, readonly=True) as store:
        samples = store.samples()
        summary = store.summary()
    with err.status(f"writing {out_file}"):
        result = export_csv(samples, out_file) if fmt == "csv" else export_merl(samples, out_file)
    payload = {
        "run": str(run),
        "run_status": summary.status,
        "poses_done": summary.done,
        **result.as_dict(),
    }
    if as_json:
        _emit(payload)
        return
    line = f"wrote {result.samples:,} samples of run {run} ({summary.status}, "
    line += f"{summary.done:,} poses done) to {out_file} as {fmt}"
    if result.cells is not None:
        line += f": {result.cells:,} of 1,458,000 cells filled"
        if result.dropped:
            line += f", {result.dropped:,} samples below the horizon left out"
        if result.clipped:
            line += f", {result.clipped:,} negative cell means written as 0"
    out.print(line, markup=False, highlight=False, soft_wrap=True)


class _RunProgress:
    """The acquisition's progress display (a consumer): poses, ETA, actuations, samples."""

    def __init__(self, console: Console, live: Any = None) -> None:
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        self.console = console
        self.progress = Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            TextColumn("ETA"),
            TimeRemainingColumn(),
            TextColumn("{task.fields[extra]}"),
            console=console,
        )
        self.task: Any = None
        self.samples = 0
        self.info: Any = None
        self.ledger: Any = None
        self.live = live

    def on_start(self, info: Any) -> None:
        from gonio.capture import ShutterLedger

        self.info = info
        self.ledger = ShutterLedger(info.ledger)
        self.progress.start()
        self.task = self.progress.add_task(
            "measuring poses", total=info.poses_total, completed=info.poses_done, extra=""
        )

    def on_samples(self, samples: Any) -> None:
        self.samples += len(samples.value)
        spent = len(self.ledger.run_actuations(self.info.run_id))
        budget = f" of {self.info.budget:,}" if self.info.budget else ""
        extra = f"actuations {spent:,}{budget}, samples {self.samples:,}"
        if self.live is not None:
            extra += ", " + _fit_line(self.live.snapshot())
        self.progress.update(self.task, advance=1, extra=extra)

    def on_stop(self, status: str) -> None:
        self.progress.stop()
        if self.ledger is not None:
            self.ledger.close()


def _fit_line(snapshot: Any) -> str:
    """The live fit's current parameters, short: ``fit alpha 0.201 +- 0.002, ...``."""
    if snapshot.error:
        return f"fit failed: {snapshot.error}"
    if not snapshot.params:
        return "fit: waiting for samples"
    parts = []
    for name, value in snapshot.params.items():
        v = value if isinstance(value, int | float) else np.mean(value)
        parts.append(f"{name} {float(v):.3g}")
    state = " (converged)" if snapshot.converged else ""
    return "fit " + ", ".join(parts) + state


def _fmt(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, list | tuple):
        return ", ".join(_fmt(v) for v in value)
    return f"{float(value):.4g}"


def _demo_fit(samples: Any, scene_text: str) -> dict[str, Any] | None:
    """Fit the scene's own model family to the demo's samples; the truth beside it."""
    import tomllib

    from gonio.fit import fit

    brdf_table = tomllib.loads(scene_text).get("sample", {}).get("brdf", {}) if scene_text else {}
    if not brdf_table:
        return None
    options = {k: v for k, v in brdf_table.items() if k not in ("model", "params")}
    model = brdf.get(brdf_table["model"], **options)
    return {"result": fit(samples, model), "truth": dict(brdf_table.get("params", {}))}


def _print_outcome(outcome: Any) -> None:
    table = Table(title=f"Run {outcome.run}: {outcome.status}", show_header=False)
    table.add_column("")
    table.add_column("", justify="right")
    for label, value in (
        ("poses measured", f"{outcome.poses_done} of {outcome.poses_total}"),
        ("poses failed (resume to retry)", str(outcome.poses_failed)),
        ("pairs the rig cannot reach", str(outcome.poses_unreachable)),
        ("shutter actuations (this run, all attempts)", f"{outcome.actuations_run:,}"),
        ("frames stored", f"{outcome.captures_stored:,}"),
        ("BRDF samples", f"{outcome.samples:,}"),
        ("wall time", f"{outcome.wall_s:.1f} s"),
        ("calibration", outcome.calibration),
    ):
        table.add_row(label, value)
    out.print(table)
    for note in outcome.notes:
        out.print(f"note: {note}")


@app.command("acquire")
def acquire_command(
    rig: Annotated[Path | None, typer.Option(help="Rig file (configs/rigs/).")] = None,
    plan: Annotated[Path | None, typer.Option(help="Plan file (configs/plans/).")] = None,
    scene: Annotated[
        Path | None, typer.Option(help="Scene a simulated rig photographs (configs/scenes/).")
    ] = None,
    calib: Annotated[
        Path | None, typer.Option(help="Calibration file; a simulated run defaults to the truth.")
    ] = None,
    out_dir: Annotated[Path | None, typer.Option("--out", help="New run folder.")] = None,
    resume_run: Annotated[
        Path | None, typer.Option("--resume", help="Carry on with this run folder.")
    ] = None,
    ledger: Annotated[Path | None, typer.Option(help="Shutter ledger (SQLite) to use.")] = None,
    budget: Annotated[
        int | None, typer.Option(min=1, help="Most shutter actuations this run may spend.")
    ] = None,
    over_budget: Annotated[
        str, typer.Option(help="refuse | coarsen | priority, when the plan costs more.")
    ] = "refuse",
    prior: Annotated[
        str | None,
        typer.Option(
            help="BRDF guess that sizes each pose's bracket: 'scene' (simulation) or "
            "'MODEL:name=value,...'; without one, the plan's fixed frames."
        ),
    ] = None,
    patches: Annotated[
        int | None,
        typer.Option(min=1, max=256, help="Patches per side of the sample (default: 1.5 mm each)."),
    ] = None,
    sample_mm: Annotated[
        float | None, typer.Option(help="Sample size (mm); a simulated scene knows its own.")
    ] = None,
    fit_model: Annotated[
        str | None, typer.Option("--fit", help="Fit this BRDF model live while measuring.")
    ] = None,
    fresnel: Annotated[str | None, typer.Option(help="Fresnel option of the --fit model.")] = None,
    stop_when_converged: Annotated[
        bool, typer.Option(help="With --fit: stop once the live fit has converged.")
    ] = False,
    as_json: JsonFlag = False,
) -> None:
    """Measure a material: plan, move, capture, convert, store; or resume a run."""
    from gonio import acquire
    from gonio.errors import ConfigError

    if stop_when_converged and fit_model is None:
        raise ConfigError("--stop-when-converged needs --fit MODEL (the live fit decides)")
    live = None
    if fit_model is not None:
        from gonio.fit import LiveFitter

        options = {"fresnel": fresnel} if fresnel else {}
        live = LiveFitter(brdf.get(fit_model, **options))

    if over_budget not in ("refuse", "coarsen", "priority"):
        raise ConfigError(f"--over-budget: {over_budget!r}; accepted: refuse, coarsen, priority")
    progress: list[Any] = [] if as_json else [_RunProgress(err, live)]
    if live is not None:
        progress.insert(0, live)
    say = (lambda _m: None) if as_json else (lambda m: err.print(m, highlight=False))
    if resume_run is not None:
        if any(v is not None for v in (rig, plan, scene, calib, out_dir)):
            raise ConfigError(
                "--resume takes the run's own rig, plan, scene and calibration; "
                "give only --resume RUN (and optionally --ledger)"
            )
        outcome = acquire.resume(
            resume_run,
            ledger=ledger,
            consumers=progress,
            say=say,
            stop_when_converged=stop_when_converged,
        )
    else:
        missing = [
            n for n, v in (("--rig", rig), ("--plan", plan), ("--out", out_dir)) if v is None
        ]
        if missing:
            raise ConfigError(f"gonio acquire needs {', '.join(missing)} (or --resume RUN)")
        outcome = acquire.start(
            rig_path=rig,  # type: ignore[arg-type]  # checked just above
            plan_path=plan,  # type: ignore[arg-type]
            out=out_dir,  # type: ignore[arg-type]
            scene_path=scene,
            calibration_path=calib,
            ledger=ledger,
            budget=budget,
            over_budget=over_budget,
            prior=prior,
            patches=patches,
            sample_size_mm=sample_mm,
            consumers=progress,
            say=say,
            stop_when_converged=stop_when_converged,
        )
    payload = outcome.as_dict()
    if live is not None and live.result is not None:
        payload["fit"] = live.result.as_dict()
    if as_json:
        _emit(payload)
    else:
        _print_outcome(outcome)
        if live is not None and live.result is not None:
            out.print("live fit at the end: " + _fit_line(live.snapshot()))


@app.command()
def demo(
    out_dir: Annotated[
        Path | None,
        typer.Option("--out", help="Run folder (default: a new one under demo-runs/)."),
    ] = None,
    scene: Annotated[Path, typer.Option(help="Scene to measure.")] = Path(
        "configs/scenes/gold.toml"
    ),
    plan: Annotated[Path, typer.Option(help="Plan to run.")] = Path("configs/plans/quick.toml"),
    rig: Annotated[Path, typer.Option(help="Simulated rig.")] = Path("configs/rigs/sim.toml"),
    ledger: Annotated[
        Path | None,
        typer.Option(help="Shutter ledger (default: shutter-ledger.sqlite beside the run folder)."),
    ] = None,
    materials: Annotated[
        bool,
        typer.Option("--materials", help="Instead: the albedo table of one material per model."),
    ] = False,
    plot: Annotated[
        Path | None,
        typer.Option(help="With --materials: draw each lobe (light at 45 deg) into this PNG."),
    ] = None,
    as_json: JsonFlag = False,
) -> None:
    """A complete simulated acquisition of the gold scene: what was measured, what it cost."""
    import datetime as dt

    if materials:
        _demo_materials(plot, as_json)
        return
    from gonio import acquire
    from gonio.store import RunStore

    for path, what in ((scene, "--scene"), (plan, "--plan"), (rig, "--rig")):
        if not path.is_file():
            raise GonioError(f"{what}: {path} not found; run the demo from the project folder")
    stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    run_dir = out_dir or Path("demo-runs") / f"{scene.stem}-{stamp}"
    the_ledger = ledger or (run_dir.parent / "shutter-ledger.sqlite")
    progress = [] if as_json else [_RunProgress(err)]
    outcome = acquire.start(
        rig_path=rig,
        plan_path=plan,
        out=run_dir,
        scene_path=scene,
        ledger=the_ledger,
        prior="scene",
        consumers=progress,
        say=(lambda _m: None) if as_json else (lambda m: err.print(m, highlight=False)),
    )
    with RunStore.open(run_dir, readonly=True) as store:
        samples = store.samples()
        scene_text = store.scene_text or ""
    fitted = _demo_fit(samples, scene_text) if len(samples.value) else None
    summary = {
        **outcome.as_dict(),
        "scene": str(scene),
        "plan": str(plan),
        "ledger": str(the_ledger),
        "theta_o_range_deg": [
            float(np.degrees(np.arccos(np.clip(samples.wo[:, 2].max(), -1, 1)))),
            float(np.degrees(np.arccos(np.clip(samples.wo[:, 2].min(), -1, 1)))),
        ]
        if len(samples.value)
        else None,
    }
    if fitted is not None:
        summary["fit"] = fitted["result"].as_dict()
        summary["truth"] = fitted["truth"]
    if as_json:
        _emit(summary)
        return
    _print_outcome(outcome)
    if fitted is not None:
        result = fitted["result"]
        table = Table(title=f"Fit of {result.model} to the measured samples, against the truth")
        for column in ("parameter", "fitted", "+- (1 sigma)", "truth (the scene)"):
            table.add_column(column, justify="right" if column != "parameter" else "left")
        for name, value in result.params.items():
            sigma = result.uncertainty.get(name)
            table.add_row(name, _fmt(value), _fmt(sigma), _fmt(fitted["truth"].get(name)))
        out.print(table)
        out.print(
            f"fit: {result.evaluations} evaluations in {result.wall_s:.2f} s, "
            f"relative RMS error {result.errors.get('rel_rms', float('nan')):.2%}"
        )
    out.print(
        f"measured {outcome.samples:,} BRDF samples of {scene.stem} with "
        f"{outcome.actuations_run} shutter actuations; files in {run_dir}, "
        f"ledger {the_ledger}"
    )
    out.print(f"export them: gonio export {run_dir} --format csv --out {scene.stem}.csv")


@app.command("fit")
def fit_command(
    source: Annotated[
        Path, typer.Argument(help="A run folder, an interchange .csv or a MERL .binary file.")
    ],
    model: Annotated[
        str | None, typer.Option(help="BRDF model, e.g. ggx or lambert+ggx (see gonio models).")
    ] = None,
    fresnel: Annotated[
        str | None,
        typer.Option(help="Fresnel term of microfacet models: schlick, conductor or dielectric."),
    ] = None,
    objective: Annotated[
        str, typer.Option(help="auto (wls with sigma, else log), wls, log or relative.")
    ] = "auto",
    algorithm: Annotated[
        str | None,
        typer.Option(
            help="nlopt method: LD_LBFGS (default), LD_SLSQP, LN_BOBYQA, GN_DIRECT_L, "
            "GN_CRS2_LM or G_MLSL_LDS."
        ),
    ] = None,
    compare: Annotated[
        str | None,
        typer.Option(help="Comma-separated models to fit and rank by BIC (with --model too)."),
    ] = None,
    as_json: JsonFlag = False,
) -> None:
    """Fit an analytic BRDF to measured samples; --compare ranks several models by BIC."""
    from gonio import fit as fitting
    from gonio.samples import BRDFSamples

    names = [model] if model else []
    names += [n.strip() for n in (compare or "").split(",") if n.strip()]
    names = list(dict.fromkeys(names))
    if not names:
        raise GonioError(
            "name a model with --model NAME, or several with --compare a,b,c; see gonio models"
        )
    built = []
    for name in names:
        parts = [p.strip() for p in name.split("+")]
        takes_fresnel = any("fresnel" in brdf.MODELS[p].options for p in parts if p in brdf.MODELS)
        use = fresnel is not None and (takes_fresnel or len(names) == 1)
        built.append(brdf.get(name, **({"fresnel": fresnel} if use else {})))
    kinds = "expected a run folder, an interchange .csv or a MERL .binary file"
    if source.is_dir():
        from gonio.store import RunStore

        with RunStore.open(source, readonly=True) as store:
            samples = store.samples()
    elif not source.exists():
        raise GonioError(f"{source}: no such file or folder; {kinds}")
    elif source.suffix.lower() == ".binary":
        from gonio.store import import_merl

        samples = import_merl(source)
    elif source.suffix.lower() == ".csv":
        samples = BRDFSamples.read_csv(source)
    else:
        raise GonioError(f"{source}: not a kind of source gonio reads; {kinds}")
    options: dict[str, Any] = {"objective": objective}
    if algorithm is not None:
        options["algorithm"] = algorithm
    with err.status(f"fitting {len(samples):,} samples"):
        if len(built) == 1 and not compare:
            result = fitting.fit(samples, built[0], **options)
            ranking = None
        else:
            ranking = fitting.compare(samples, built, **options)
            result = ranking.best

    def values(x: Any) -> str:
        return ", ".join(f"{v:.6g}" for v in (x if isinstance(x, tuple) else (x,)))

    if as_json:
        payload = ranking.as_dict() if ranking is not None else result.as_dict()
        _emit({"source": str(source), **payload})
        return
    if ranking is not None:
        table = Table(title=f"{len(samples):,} samples from {source}: models ranked by BIC")
        for col in ("rank", "model", "free", ranking.objective, "rmse 1/sr", "BIC", "delta BIC"):
            table.add_column(col, justify="left" if col == "model" else "right")
        table.add_column("rank by error", justify="right")
        for e in ranking.entries:
            r = e.result
            table.add_row(
                str(e.rank),
                r.model,
                str(r.n_params),
                f"{r.errors['objective']:.4g}",
                f"{r.errors['rmse']:.4g}",
                f"{r.bic:.6g}",
                f"{e.delta_bic:.1f}",
                str(e.rank_by_error),
            )
        out.print(table)
        out.print("delta BIC above about 10 is decisive; the best model's parameters follow")
    table = Table(title=f"{result.model} fitted to {result.n_samples:,} samples ({source})")
    table.add_column("parameter")
    table.add_column(
        "value" + (f" ({', '.join(result.channels)})" if result.n_channels > 1 else "")
    )
    table.add_column("1-sigma uncertainty")
    for name, value in result.params.items():
        table.add_row(name, values(value), values(result.uncertainty[name]))
    out.print(table)
    errors = ", ".join(f"{k} {v:.4g}" for k, v in result.errors.items())
    out.print(f"objective {result.objective}: {errors}", markup=False, highlight=False)
    out.print(
        f"{result.evaluations:,} model evaluations in {result.wall_s:.2f} s with "
        f"{result.algorithm} ({result.status}); BIC {result.bic:.6g}",
        markup=False,
        highlight=False,
    )


@bench_app.command("fit")
def bench_fit_command(
    n: Annotated[int, typer.Option(min=1000, help="Samples per simulated case.")] = 100_000,
    repeat: Annotated[int, typer.Option(min=1, help="Runs per method and case; best kept.")] = 1,
    methods: Annotated[
        str | None,
        typer.Option(help="Comma-separated algorithms and peers (scipy-fd, scipy-jac); all."),
    ] = None,
    cases: Annotated[
        str | None, typer.Option(help="Comma-separated case labels (default: all).")
    ] = None,
    png: Annotated[
        Path | None, typer.Option(help="Draw parameter error against time into this PNG.")
    ] = None,
    as_json: JsonFlag = False,
) -> None:
    """Error against run time of every fitting algorithm and of scipy's least_squares."""
    from gonio import bench_fit as study

    chosen_methods = [m.strip() for m in methods.split(",")] if methods else None
    chosen_cases = [c.strip() for c in cases.split(",")] if cases else None
    with err.status("benchmarking the fitter") as status:
        result = study.bench_fit(
            n, repeat, chosen_methods, chosen_cases, progress=lambda m: status.update(m)
        )
    if png is not None:
        study.write_curves_png(result, png)
    if as_json:
        payload = result.as_dict()
        if png is not None:
            payload["png"] = str(png)
        _emit(payload)
        return

    def secs(x: float) -> str:
        return f"{x:.3f}" if math.isfinite(x) else "-"

    table = Table(title=f"Fitting {n:,} noiseless samples: error against run time")
    for col in ("method", "case", "param err", "BRDF err", "s to 1e-3", "s to 1e-6"):
        table.add_column(col, justify="left" if col in ("method", "case") else "right")
    table.add_column("evaluations", justify="right")
    table.add_column("wall s", justify="right")
    for r in result.runs:
        table.add_row(
            f"[bold]{r.method}[/]" if r.method == result.default else r.method,
            r.case,
            f"{r.final_param_error:.1e}",
            f"{r.final_brdf_error:.1e}",
            secs(r.time_to(1e-3)),
            secs(r.time_to(1e-6)),
            f"{r.evaluations:,}",
            f"{r.wall_s:.3f}",
        )
    out.print(table)
    ratios = Table(title=f"Time to 1e-6 of each scipy peer over the default ({result.default})")
    for col in ("case", "default s", "scipy-fd s", "ratio (target >= 2)"):
        ratios.add_column(col, justify="left" if col == "case" else "right")
    ratios.add_column("scipy-jac s", justify="right")
    ratios.add_column("ratio (target >= 1)", justify="right")
    for case in result.cases():
        mine = result.run(result.default, case)
        cells = [case, secs(mine.time_to(1e-6)) if mine else "-"]
        for peer, target in (("scipy-fd", 2.0), ("scipy-jac", 1.0)):
            theirs = result.run(peer, case)
            ratio = result.ratio(peer, case)
            shown = f"{ratio:.1f}" if math.isfinite(ratio) else "-"
            if math.isfinite(ratio) and ratio < target:
                shown = f"[bold red]{shown}[/]"
            cells += [secs(theirs.time_to(1e-6)) if theirs else "-", shown]
        ratios.add_row(*cells)
    out.print(ratios)
    single = result.single_lobe()
    if single is not None:
        out.print(
            f"single-lobe cases, {result.default}: time to 1e-6 at most {secs(single[0])} s, "
            f"whole fit at most {secs(single[1])} s (target < 0.5 s)"
        )
    out.print("'-': never reached; error = the incumbent's (lowest objective so far)")
    if png is not None:
        out.print(f"curves: {png}")


@bench_app.command("acquire")
def bench_acquire_command(
    rig: Annotated[Path, typer.Option(help="Simulated rig.")] = Path("configs/rigs/sim.toml"),
    plan: Annotated[Path, typer.Option(help="Plan.")] = Path("configs/plans/quick.toml"),
    scene: Annotated[Path, typer.Option(help="Scene.")] = Path("configs/scenes/gold.toml"),
    as_json: JsonFlag = False,
) -> None:
    """Wall time per pose on the simulated rig, by stage, and actuations per BRDF sample."""
    from gonio.bench_acquire import STAGES, bench_acquire

    with err.status("measuring a simulated run"):
        result = bench_acquire(rig, plan, scene)
    if as_json:
        _emit(result.as_dict())
        return
    table = Table(
        title=f"Simulated acquisition: {result.poses} poses of {Path(result.scene).stem}, "
        f"{result.wall_s:.1f} s wall"
    )
    table.add_column("stage")
    table.add_column("s per pose", justify="right")
    table.add_column("share", justify="right")
    table.add_column("baseline", justify="left")
    table.add_column("ratio", justify="right")
    total = sum(result.per_pose_s.values())
    for stage in STAGES:
        seconds = result.per_pose_s[stage]
        baseline = ratio = ""
        if stage == "move":
            baseline = f"servo profile {result.planned_move_per_pose_s:.3f} s"
            ratio = f"{result.move_ratio:.2f}"
        table.add_row(stage, f"{seconds:.3f}", f"{seconds / total:.0%}", baseline, ratio)
    out.print(table)
    out.print(
        f"{result.actuations} shutter actuations for {result.samples:,} BRDF samples: "
        f"{result.actuations_per_sample:.4f} actuations per sample"
    )


@app.command("report")
def report_command(
    run: Annotated[Path, typer.Argument(help="A run folder (the one holding run.sqlite).")],
    model: Annotated[
        str | None,
        typer.Option(
            help="Model to fit, e.g. lambert+ggx or ggx(fresnel=conductor); default: a "
            "simulated run's scene model, else lambert+ggx."
        ),
    ] = None,
    compare: Annotated[
        str | None,
        typer.Option(help="Comma-separated models to fit and rank by BIC; the best is shown."),
    ] = None,
    out_file: Annotated[
        Path | None,
        typer.Option("--out", help="The page to write (default RUN/report.html; PNGs beside it)."),
    ] = None,
    ledger: Annotated[
        Path | None, typer.Option(help="Shutter ledger to read instead of the one the run names.")
    ] = None,
    as_json: JsonFlag = False,
) -> None:
    """Write an HTML report of a run: fit, plots, coverage, residuals, shutter actuations."""
    from gonio.report import split_models, write_report

    names = [n.strip() for n in split_models(compare or "") if n.strip()]
    if compare is not None and not names:
        raise GonioError("--compare: name the models to rank, e.g. --compare ggx,lambert+ggx")
    with err.status("writing the report") as status:
        report = write_report(
            run,
            model=model,
            compare_models=names,
            out=out_file,
            ledger=ledger,
            progress=lambda m: status.update(m),
        )
    if as_json:
        _emit(report.as_dict())
        return
    fit = report.fit
    out.print(
        f"wrote {report.html} ({len(report.plots)} plots in {report.plots[0].parent}): "
        f"{fit.model} fitted to {fit.n_samples:,} samples of run {run}",
        markup=False,
        highlight=False,
        soft_wrap=True,
    )


calib_app = typer.Typer(
    help="Calibrate the instrument, in this order: geometric (ChArUco), kinematic (zero offsets, "
    "camera mount), radiometric (dark, flat, white reference, colour chart).",
    no_args_is_help=True,
)
app.add_typer(calib_app, name="calib")

CalibRig = Annotated[Path, typer.Option(help="Rig file (configs/rigs/).")]
CalibScene = Annotated[
    Path | None, typer.Option(help="Scene a simulated rig photographs (configs/scenes/).")
]
CalibOut = Annotated[
    Path, typer.Option("--out", help="Calibration file to write (updated when it exists).")
]
CalibBase = Annotated[
    Path | None, typer.Option("--calib", help="Start from this calibration file instead.")
]
CalibLedger = Annotated[Path | None, typer.Option(help="Shutter ledger (SQLite) to use.")]


def _calib_ask(message: str) -> None:
    err.input(f"{message} ")


def _calib_print(payload: dict[str, Any], lines: list[str], as_json: bool) -> None:
    if as_json:
        _emit(payload)
        return
    for note in payload.get("notes", []):
        err.print(f"note: {note}", markup=False, highlight=False)
    for line in lines:
        out.print(line, markup=False, highlight=False, soft_wrap=True)
    for problem in payload.get("problems", []):
        out.print(f"  problem: {problem}", markup=False, highlight=False, soft_wrap=True)
    if payload.get("plot"):
        out.print(f"plot: {payload['plot']}", markup=False, highlight=False, soft_wrap=True)
    verdict = "PASSES" if payload["passes"] else "DOES NOT PASS"
    done = f"wrote {payload['out']}" if payload.get("written", True) else "nothing written"
    out.print(f"{verdict}; {done}", markup=False, highlight=False)


def _dark_settings(items: list[str]) -> list[tuple[float, int]]:
    """``--dark SECONDS:ISO`` values, checked; a bad one is one line saying what is accepted."""
    from gonio.errors import ConfigError

    out = []
    for item in items:
        seconds, _, iso = item.partition(":")
        try:
            t, i = float(seconds), int(iso)
        except ValueError:
            t, i = math.nan, 0
        if not (math.isfinite(t) and 0.0 < t <= 3600.0 and 100 <= i <= 102400):
            raise ConfigError(
                f"--dark {item!r}: expected SECONDS:ISO, a time in (0, 3600] s and an ISO "
                "100..102400, e.g. 0.001:100"
            )
        out.append((t, i))
    return out


@calib_app.command("radiometric")
def calib_radiometric(
    rig: CalibRig,
    out_file: CalibOut,
    scene: CalibScene = None,
    calib: CalibBase = None,
    ledger: CalibLedger = None,
    albedo: Annotated[float, typer.Option(help="The white reference's reflectance.")] = 0.99,
    target_mm: Annotated[
        float | None, typer.Option(help="Side of the white reference, mm (sim: the sample's).")
    ] = None,
    exposure: Annotated[
        float | None, typer.Option(help="White reference exposure, s (default: metered).")
    ] = None,
    dark: Annotated[
        list[str] | None,
        typer.Option(
            "--dark",
            metavar="SECONDS:ISO",
            help="A dark-frame setting, e.g. 0.001:100 (repeat for more; default 10:100).",
        ),
    ] = None,
    as_json: JsonFlag = False,
) -> None:
    """Dark frames, flat field, linearity and the white reference (E_ref per channel)."""
    from calib.commands import run_radiometric

    p = run_radiometric(
        rig,
        scene,
        out_file,
        calib=calib,
        ledger=ledger,
        albedo=albedo,
        target_mm=target_mm,
        exposure_s=exposure,
        dark_settings=_dark_settings(dark or ["10:100"]),
        ask=_calib_ask,
    )
    e = ", ".join(f"{x:.6g} +- {s:.2g}" for x, s in zip(p["E_ref"], p["E_ref_sigma"], strict=True))
    lines = [
        f"E_ref at d_ref = {p['d_ref_m']} m: {e} (camera units; {p['white_patches']} patches)",
        f"flat field: rms {p['flat_rms']:.4f}; dark: {p['hot_pixels']} hot pixels",
    ]
    for d in p["dark_rate"]:
        lines.append(
            f"dark at {d['exposure_s']:g} s ISO {d['iso']}: mean rate {d['mean_rate']:.3g} per s, "
            f"{d['excess']:+.1e} of full scale off the dark rate"
        )
    if "linearity_max_deviation" in p:
        lines.append(
            f"linearity: largest deviation {p['linearity_max_deviation']:.3%} up to "
            f"{p['linear_up_to']:.2f} of full scale"
        )
    if p.get("camera_to_xyz") is None:
        lines.append(f"colour: {p['colour_stage']}")
    else:
        rows = "; ".join(" ".join(f"{v:.4f}" for v in row) for row in p["camera_to_xyz"])
        lines.append(
            f"colour ({p['colour_stage']}): camera_to_xyz (white-balanced camera RGB -> XYZ, "
            f"D65) = [{rows}]; CIE 2000 difference mean {p['colour_delta_e_mean']:.2f}, max "
            f"{p['colour_delta_e_max']:.2f} (limit: mean {p['colour_delta_e_limit']:g})"
        )
    if "truth" in p:
        errs = ", ".join(f"{x:+.3f} %" for x in p["truth"]["E_ref_error_pct"])
        lines.append(f"against the simulator's truth: E_ref {errs}")
    _calib_print(p, lines, as_json)


@calib_app.command("geometric")
def calib_geometric(
    rig: CalibRig,
    out_file: CalibOut,
    scene: CalibScene = None,
    calib: CalibBase = None,
    ledger: CalibLedger = None,
    squares: Annotated[int, typer.Option(min=3, help="Board squares per side.")] = 8,
    square_mm: Annotated[float, typer.Option(help="Board square side, mm.")] = 9.0,
    marker_mm: Annotated[float, typer.Option(help="ArUco marker side, mm.")] = 6.5,
    as_json: JsonFlag = False,
) -> None:
    """Camera intrinsics and the sample plane's pose from a ChArUco board."""
    from calib.commands import run_geometric
    from calib.geometric import Board
    from gonio.errors import ConfigError

    if not 0.0 < marker_mm < square_mm:
        raise ConfigError(f"--marker-mm {marker_mm}: expected a size in (0, --square-mm)")
    board = Board(squares=squares, square_m=square_mm * 1e-3, marker_m=marker_mm * 1e-3)
    p = run_geometric(rig, scene, out_file, calib=calib, ledger=ledger, board=board, ask=_calib_ask)
    lines = [
        f"fx {p['fx']:.2f}  fy {p['fy']:.2f}  cx {p['cx']:.2f}  cy {p['cy']:.2f} photosites",
        "distortion (k1, k2, p1, p2, k3): " + ", ".join(f"{d:.4g}" for d in p["distortion"]),
        "one sigma: " + ", ".join(f"{k} {v:.3g}" for k, v in p["sigma"].items()),
        f"reprojection RMS {p['reprojection_rms_px']:.3f} px over {p['corners']} corners in "
        f"{p['views_used']} views ({p['views_rejected']} without the board)",
    ]
    if "truth" in p:
        errs = ", ".join(f"{k} {v:+.3f} %" for k, v in p["truth"]["error_pct"].items())
        lines.append(f"against the simulator's truth: {errs}")
    _calib_print(p, lines, as_json)


@calib_app.command("kinematic")
def calib_kinematic(
    rig: CalibRig,
    out_file: CalibOut,
    scene: CalibScene = None,
    calib: CalibBase = None,
    ledger: CalibLedger = None,
    as_json: JsonFlag = False,
) -> None:
    """Joint zero offsets and the camera's mount from the camera poses a ChArUco board gives."""
    from calib.commands import run_kinematic

    p = run_kinematic(rig, scene, out_file, calib=calib, ledger=ledger, ask=_calib_ask)
    lines = []
    for name, off in p["offsets_deg"].items():
        if off is None:
            lines.append(f"{name}: not measured by this procedure")
        else:
            lines.append(
                f"{name}: offset {off:+.4f} +- {p['sigma_deg'][name]:.4f} deg; "
                f"rig file zero_offset_deg = {p['rig_zero_offset_deg'][name]:.4f}"
            )
    mount = ", ".join(
        f"{m:+.4f} +- {s:.4f}"
        for m, s in zip(p["camera_mount_deg"], p["camera_mount_sigma_deg"], strict=True)
    )
    lines.append(f"camera mount (rotation about the camera's x, y, z): {mount} deg")
    lines.append(
        f"pose residual {p['residual_rms_deg']:.4f} deg, {p['residual_rms_mm']:.3f} mm RMS "
        f"over {p['views_used']} views"
    )
    _calib_print(p, lines, as_json)


def _version(value: bool) -> None:
    if value:
        out.print(f"gonio {__version__}")
        raise typer.Exit()


@app.callback()
def _main(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version.")
    ] = False,
) -> None:
    """gonio: measure, simulate and fit BRDFs."""


def main() -> None:
    """Console entry point: GonioError -> one line on stderr, exit code 2."""
    try:
        app()
    except GonioError as exc:
        err.print(f"gonio: error: {exc}", markup=False, highlight=False, soft_wrap=True)
        sys.exit(2)


if __name__ == "__main__":
    main()
