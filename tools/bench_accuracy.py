#!/usr/bin/env python3
"""Accuracy benchmark: simulate, process and evaluate pig runs against truth.

    python3 tools/bench_accuracy.py [--spacings 500,1000,1500,2000,6000]
        [--seeds 1,2,3] [--length-km 20] [--work DIR] [--pignav PATH]
        [--aiding full] [--jobs 2] [--write-benchmarks BENCHMARKS.md]
        [--extra-process-args="..."]

For every marker spacing S and seed N (one "case", directory WORK/sS_nN):

  1. ``pignav simulate --length-km L --marker-spacing-m S --seed N
     --truth-rate-hz 10 -q -o DIR`` -- skipped when DIR already holds
     run.mcap, markers.csv and truth.mcap and the stamp file
     DIR/.bench_simulate.json records the same simulate arguments;
  2. ``pignav process DIR/run.mcap --markers DIR/markers.csv -o DIR/out.mcap
     --force -q --aiding A`` (plus --extra-process-args);
  3. ``pignav evaluate DIR/out.mcap --truth DIR/truth.mcap
     --markers DIR/markers.csv --json``, whose JSON object is parsed and
     checked for the keys this script uses.

Up to --jobs cases run in parallel; each step is timed (wall seconds).
Per spacing, the script reports the median (and min-max) over the seeds of
the 80 % / 95 % horizontal and vertical errors of the spacing class that
matches the spacing (see ``matching_class_bound``), the 95/80 ratios, the
share of points inside their own 80 % bound, the used markers and the step
times, compared with the accuracy targets. A second table gives the
overall ("all points") 80 % / 95 % figures.

The Markdown report goes to stdout (progress to stderr). With
--write-benchmarks FILE it also replaces the section of FILE between
``<!-- bench_accuracy:begin -->`` and ``<!-- bench_accuracy:end -->``
(appending it when absent, creating FILE when missing).

Note: argparse reads a value that starts with "--" as an option, so write
``--extra-process-args="--rate-hz 5"`` (with "=").

Exit status: 0 when every run completed (missed targets are reported, not
failed), 1 when a command failed or printed unusable JSON, 2 on bad
arguments.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import datetime
import json
import math
import os
import random
import shlex
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable, Sequence

REPO = Path(__file__).resolve().parent.parent
SECTION_BEGIN = "<!-- bench_accuracy:begin -->"
SECTION_END = "<!-- bench_accuracy:end -->"
STAMP_NAME = ".bench_simulate.json"
SIM_FILES = ("run.mcap", "markers.csv", "truth.mcap")
TRUTH_RATE_HZ = 10
# Spacing classes of `pignav evaluate` (src/report/evaluate.rs SPACING_CLASSES_M).
CLASS_BOUNDS_M = (600.0, 1100.0, 1600.0, 2500.0, 7000.0)
# Accuracy targets: marker spacing, m -> 80 % error, m (horizontal and vertical).
TARGETS_M = {500.0: 0.20, 1000.0: 0.25, 1500.0: 0.35, 2000.0: 0.5, 6000.0: 2.0}
PERCENTILE_KEYS = ("p50", "p80", "p95", "max")
EVAL_KEYS = (
    "points",
    "horizontal_m",
    "vertical_m",
    "used_markers",
    "between_markers_points",
    "classes",
    "within_80_bound",
)
CLASS_KEYS = ("max_spacing_m", "points", "horizontal_m", "vertical_m")
BOUND_KEYS = ("horizontal", "vertical", "points")


class CaseError(Exception):
    """A command of a case failed or printed unusable output."""


@dataclasses.dataclass(frozen=True)
class Case:
    """One simulated run: a marker spacing and a seed."""

    spacing_m: float
    seed: int

    @property
    def name(self) -> str:
        """Directory name, e.g. ``s500_n1``."""
        return f"s{self.spacing_m:g}_n{self.seed}"


@dataclasses.dataclass
class CaseResult:
    """What one case produced: the evaluation and the step times."""

    case: Case
    evaluation: dict[str, Any]
    forward_evaluation: dict[str, Any] | None  # /nav/forward (process --diagnostics)
    simulate_s: float | None  # None when the simulation was reused
    process_s: float
    evaluate_s: float


# --------------------------------------------------------------------------
# Arguments


def _csv_of(kind: Callable[[str], Any], what: str, zero_ok: bool = False) -> Callable[[str], list[Any]]:
    """argparse type: a comma-separated list of positive (or, if `zero_ok`, >= 0) values."""

    def parse(text: str) -> list[Any]:
        try:
            values = [kind(x) for x in text.split(",") if x.strip()]
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a comma-separated list of {what}: {text!r}")
        if not values or any(v < 0 or (v == 0 and not zero_ok) for v in values):
            bound = ">= 0" if zero_ok else "> 0"
            raise argparse.ArgumentTypeError(f"need one or more {what} {bound}: {text!r}")
        if len(set(values)) != len(values):
            raise argparse.ArgumentTypeError(f"repeated value in {text!r}")
        return values

    return parse


def _positive(kind: Callable[[str], Any]) -> Callable[[str], Any]:
    """argparse type: a positive `kind` value."""

    def parse(text: str) -> Any:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}")
        if not value > 0:
            raise argparse.ArgumentTypeError(f"must be positive: {text!r}")
        return value

    return parse


def default_target_dir() -> Path:
    """Cargo's target directory: $CARGO_TARGET_DIR, else REPO/target."""
    env = os.environ.get("CARGO_TARGET_DIR")
    return Path(env) if env else REPO / "target"


def default_pignav() -> str:
    """TARGET/release/pignav if built, else `pignav` from PATH."""
    built = default_target_dir() / "release" / "pignav"
    return str(built) if built.is_file() else "pignav"


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    """Parse and check the command line (exit 2 on bad arguments)."""
    p = argparse.ArgumentParser(
        prog="bench_accuracy.py",
        description="Accuracy benchmark of pignav against simulator truth.",
        epilog='Write --extra-process-args="--opt value" (with "=") when the value starts with "--".',
    )
    p.add_argument("--spacings", type=_csv_of(float, "spacings (m)"),
                   default=[500.0, 1000.0, 1500.0, 2000.0, 6000.0],
                   help="marker spacings, m (default 500,1000,1500,2000,6000)")
    p.add_argument("--seeds", type=_csv_of(int, "seeds", zero_ok=True), default=[1, 2, 3],
                   help="simulator seeds (default 1,2,3)")
    p.add_argument("--length-km", type=_positive(float), default=20.0,
                   help="route length, km (default 20)")
    p.add_argument("--work", type=Path, default=default_target_dir() / "bench_accuracy",
                   help="work directory (default $CARGO_TARGET_DIR or target/, + /bench_accuracy)")
    p.add_argument("--pignav", default=default_pignav(),
                   help="pignav binary (default $CARGO_TARGET_DIR/release/pignav, else PATH)")
    p.add_argument("--aiding", default="full",
                   help="--aiding of pignav process (default full; older builds offer only none)")
    p.add_argument("--jobs", type=_positive(int), default=2,
                   help="cases run in parallel (default 2)")
    p.add_argument("--write-benchmarks", type=Path, metavar="FILE",
                   help="replace/append the bench_accuracy section of FILE (e.g. BENCHMARKS.md)")
    p.add_argument("--extra-process-args", default="", metavar="ARGS",
                   help="more arguments for pignav process (shell-quoted)")
    args = p.parse_args(argv)
    try:
        args.extra_process_args = shlex.split(args.extra_process_args)
    except ValueError as e:
        p.error(f"--extra-process-args: {e}")
    resolved = shutil.which(args.pignav)
    if resolved is None:
        p.error(f"--pignav: no executable {args.pignav!r} (build with cargo build --release)")
    args.pignav = str(Path(resolved).resolve())
    return args


# --------------------------------------------------------------------------
# Running one case


def run_step(case: Case, step: str, cmd: list[str]) -> tuple[str, float]:
    """Run `cmd`, return (stdout, wall seconds); CaseError on failure."""
    start = time.monotonic()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True)
    except OSError as e:
        raise CaseError(f"case {case.name}: {step} could not start: {e}\n  command: {shlex.join(cmd)}")
    elapsed = time.monotonic() - start
    if proc.returncode != 0:
        raise CaseError(
            f"case {case.name}: {step} failed with exit status {proc.returncode}\n"
            f"  command: {shlex.join(cmd)}\n"
            f"--- stderr ---\n{proc.stderr.rstrip()}\n--- end of stderr ---"
        )
    return proc.stdout, elapsed


def simulate_args(case: Case, length_km: float) -> list[str]:
    """The arguments of `pignav simulate` for `case` (without binary and -o)."""
    return [
        "simulate",
        "--length-km", f"{length_km:g}",
        "--marker-spacing-m", f"{case.spacing_m:g}",
        "--seed", str(case.seed),
        "--truth-rate-hz", str(TRUTH_RATE_HZ),
        "-q",
    ]


def simulation_reusable(directory: Path, sim_args: list[str]) -> bool:
    """True when `directory` holds a finished simulation made with `sim_args`."""
    if not all((directory / f).is_file() for f in SIM_FILES):
        return False
    try:
        stamp = json.loads((directory / STAMP_NAME).read_text())
    except (OSError, ValueError):
        return False
    return isinstance(stamp, dict) and stamp.get("simulate_args") == sim_args


def validate_evaluation(data: Any) -> list[str]:
    """Names of the keys missing from an `evaluate --json` object (empty if fine)."""
    if not isinstance(data, dict):
        return ["(top level is not a JSON object)"]
    missing = [k for k in EVAL_KEYS if k not in data]

    def percentiles(obj: Any, where: str) -> None:
        if not isinstance(obj, dict):
            missing.append(f"{where} (not an object)")
            return
        missing.extend(f"{where}.{k}" for k in PERCENTILE_KEYS if k not in obj)

    for k in ("horizontal_m", "vertical_m"):
        if k in data:
            percentiles(data[k], k)
    classes = data.get("classes", [])
    if not isinstance(classes, list):
        missing.append("classes (not a list)")
        classes = []
    for i, c in enumerate(classes):
        if not isinstance(c, dict):
            missing.append(f"classes[{i}] (not an object)")
            continue
        missing.extend(f"classes[{i}].{k}" for k in CLASS_KEYS if k not in c)
        for k in ("horizontal_m", "vertical_m"):
            if k in c:
                percentiles(c[k], f"classes[{i}].{k}")
    bound = data.get("within_80_bound")
    if bound is not None:
        if not isinstance(bound, dict):
            missing.append("within_80_bound (not an object or null)")
        else:
            missing.extend(f"within_80_bound.{k}" for k in BOUND_KEYS if k not in bound)
    return missing


def run_case(case: Case, args: argparse.Namespace) -> CaseResult:
    """Simulate (or reuse), process and evaluate one case."""
    directory: Path = args.work / case.name
    directory.mkdir(parents=True, exist_ok=True)
    sim_args = simulate_args(case, args.length_km)
    simulate_s: float | None = None
    if simulation_reusable(directory, sim_args):
        log(f"[{case.name}] simulate: reusing {directory}")
    else:
        (directory / STAMP_NAME).unlink(missing_ok=True)
        cmd = [args.pignav, *sim_args, "--force", "-o", str(directory)]
        _, simulate_s = run_step(case, "simulate", cmd)
        (directory / STAMP_NAME).write_text(json.dumps({"simulate_args": sim_args}) + "\n")
        log(f"[{case.name}] simulate {simulate_s:.1f} s")

    out = directory / "out.mcap"
    markers = directory / "markers.csv"
    cmd = [args.pignav, "process", str(directory / "run.mcap"), "--markers", str(markers),
           "-o", str(out), "--force", "-q", "--aiding", args.aiding, "--diagnostics", "--cross-validate",
           *args.extra_process_args]
    _, process_s = run_step(case, "process", cmd)
    log(f"[{case.name}] process {process_s:.1f} s")

    cmd = [args.pignav, "evaluate", str(out), "--truth", str(directory / "truth.mcap"),
           "--markers", str(markers), "--json"]
    stdout, evaluate_s = run_step(case, "evaluate", cmd)
    try:
        evaluation = json.loads(stdout)
    except ValueError as e:
        raise CaseError(f"case {case.name}: evaluate printed no valid JSON ({e})\n"
                        f"  command: {shlex.join(cmd)}\n--- stdout ---\n{stdout[:2000]}")
    missing = validate_evaluation(evaluation)
    if missing:
        raise CaseError(f"case {case.name}: evaluate JSON lacks {', '.join(missing)}\n"
                        f"  command: {shlex.join(cmd)}")
    log(f"[{case.name}] evaluate {evaluate_s:.1f} s")
    # The forward filter alone, for the smoother's gain at mid-interval.
    forward_evaluation = None
    if args.aiding != "none":
        cmd = [args.pignav, "evaluate", str(out), "--truth", str(directory / "truth.mcap"),
               "--markers", str(markers), "--topic", "/nav/forward", "--json"]
        stdout, _ = run_step(case, "evaluate forward", cmd)
        try:
            forward_evaluation = json.loads(stdout)
        except ValueError as e:
            raise CaseError(f"case {case.name}: evaluate of /nav/forward printed no valid JSON ({e})")
    return CaseResult(case, evaluation, forward_evaluation, simulate_s, process_s, evaluate_s)


def run_all(cases: list[Case], args: argparse.Namespace) -> list[CaseResult]:
    """Run `cases`, up to args.jobs at a time; CaseError (all failures) on failure."""
    results: list[CaseResult] = []
    errors: list[str] = []
    with concurrent.futures.ThreadPoolExecutor(max_workers=args.jobs) as pool:
        futures = {pool.submit(run_case, c, args): c for c in cases}
        for fut in concurrent.futures.as_completed(futures):
            if fut.cancelled():
                continue
            try:
                results.append(fut.result())
            except CaseError as e:
                errors.append(str(e))
                if len(errors) == 1:
                    log("a case failed; waiting for the running cases, skipping the rest")
                    for f in futures:
                        f.cancel()
    if errors:
        raise CaseError("\n\n".join(errors))
    order = {c: i for i, c in enumerate(cases)}
    return sorted(results, key=lambda r: order[r.case])


# --------------------------------------------------------------------------
# Aggregation and formatting


def matching_class_bound(spacing_m: float) -> float | None:
    """The evaluate spacing class reported for nominal marker spacing S.

    The brief asked for the first class bound >= 1.1 S (the simulator varies
    each gap uniformly by +-10 %). That holds every gap for 500, 1000, 2000
    and 6000 m, but for 1500 m it picks <= 2500 m, which gets only the gaps
    of 1600-1650 m (a sixth of them, none in some seeds), while <= 1600 m
    gets the other five sixths. So the rule here is the first bound >= S:
    the same classes as the brief for 500 (600), 1000 (1100), 2000 (2500)
    and 6000 (7000), and <= 1600 m for 1500 m.
    """
    for bound in CLASS_BOUNDS_M:
        if bound >= spacing_m * (1 - 1e-9):
            return bound
    return None


def find_class(evaluation: dict[str, Any], bound: float | None) -> dict[str, Any] | None:
    """The class of `evaluation` with max_spacing_m == bound, if present."""
    if bound is None:
        return None
    for c in evaluation["classes"]:
        if abs(float(c["max_spacing_m"]) - bound) < 1e-6:
            return c
    return None


def fmt_m(x: float) -> str:
    """A length in metres with a precision that suits its size."""
    if not x == x:  # NaN
        return "—"
    if abs(x) < 10:
        return f"{x:.3f}"
    if abs(x) < 1000:
        return f"{x:.1f}"
    return f"{x:.0f}"


def fmt_s(x: float) -> str:
    """Seconds."""
    return f"{x:.1f}"


def fmt_pct(x: float) -> str:
    """A percentage (without the sign)."""
    return f"{x:.1f}"


def fmt_ratio(x: float) -> str:
    """A dimensionless ratio."""
    return f"{x:.2f}" if x == x and x != float("inf") else "—"


def spread(values: list[float], fmt: Callable[[float], str]) -> str:
    """'median (min–max)' over seeds, just the value for one, '—' for none."""
    if not values:
        return "—"
    med = fmt(statistics.median(values))
    if len(values) == 1:
        return med
    return f"{med} ({fmt(min(values))}–{fmt(max(values))})"


def ratio(a: float, b: float) -> float:
    """a / b, inf when b is 0."""
    return a / b if b > 0 else float("inf")


@dataclasses.dataclass
class SpacingSummary:
    """The rows of the two tables for one spacing."""

    spacing_m: float
    seeds: int
    class_bound: float | None
    seeds_with_class: int = 0
    h80: list[float] = dataclasses.field(default_factory=list)
    h95: list[float] = dataclasses.field(default_factory=list)
    v80: list[float] = dataclasses.field(default_factory=list)
    v95: list[float] = dataclasses.field(default_factory=list)
    inside_h: list[float] = dataclasses.field(default_factory=list)
    inside_v: list[float] = dataclasses.field(default_factory=list)
    # Points between used markers per seed (weights of the pooled share).
    inside_n: list[float] = dataclasses.field(default_factory=list)
    # Per seed, mean (error / σ)² east, north, up over those points (1 when
    # honest), with its weight: the sigmas' scale, apart from the errors' shape.
    inside_ms: list[list[float]] = dataclasses.field(default_factory=list)
    inside_ms_n: list[float] = dataclasses.field(default_factory=list)
    used_markers: list[float] = dataclasses.field(default_factory=list)
    # H80 in the middle third of the marker intervals: forward / smoothed.
    mid_gain: list[float] = dataclasses.field(default_factory=list)
    # The same ratio of the 80 % radii the filters' own sigmas give there
    # (median over the points): the gain the model predicts for the merge.
    mid_gain_sigma: list[float] = dataclasses.field(default_factory=list)
    # Leave-one-out: residual H80 / true error H80 of the prediction.
    loo_ratio: list[float] = dataclasses.field(default_factory=list)
    # The same with the survey's and pass timing's noise taken out (process's
    # estimate of the solution's own error): H and V.
    loo_solution_h: list[float] = dataclasses.field(default_factory=list)
    loo_solution_v: list[float] = dataclasses.field(default_factory=list)
    # Each seed's leave-one-out markers (evaluate's crossval.per_marker), for
    # the pooled estimate.
    loo_points_per_seed: list[list[dict]] = dataclasses.field(default_factory=list)
    all_h80: list[float] = dataclasses.field(default_factory=list)
    all_h95: list[float] = dataclasses.field(default_factory=list)
    all_v80: list[float] = dataclasses.field(default_factory=list)
    all_v95: list[float] = dataclasses.field(default_factory=list)
    points: list[float] = dataclasses.field(default_factory=list)
    simulate_s: list[float] = dataclasses.field(default_factory=list)
    process_s: list[float] = dataclasses.field(default_factory=list)
    evaluate_s: list[float] = dataclasses.field(default_factory=list)


def summarize(spacing_m: float, results: list[CaseResult]) -> SpacingSummary:
    """Collect the per-seed figures of one spacing."""
    bound = matching_class_bound(spacing_m)
    s = SpacingSummary(spacing_m, len(results), bound)
    for r in results:
        e = r.evaluation
        c = find_class(e, bound)
        if c is not None:
            s.seeds_with_class += 1
            s.h80.append(c["horizontal_m"]["p80"])
            s.h95.append(c["horizontal_m"]["p95"])
            s.v80.append(c["vertical_m"]["p80"])
            s.v95.append(c["vertical_m"]["p95"])
            fc = find_class(r.forward_evaluation, bound) if r.forward_evaluation else None
            if c.get("middle_third") and fc is not None and fc.get("middle_third"):
                s.mid_gain.append(ratio(fc["middle_third"]["horizontal_m"]["p80"],
                                        c["middle_third"]["horizontal_m"]["p80"]))
                fb = fc["middle_third"].get("horizontal_bound80_m")
                sb = c["middle_third"].get("horizontal_bound80_m")
                if fb and sb:
                    s.mid_gain_sigma.append(ratio(fb["p50"], sb["p50"]))
        cv = e.get("crossval")
        if cv:
            s.loo_ratio.append(ratio(cv["residual_h80_m"], cv["true_error_h80_m"]))
            if cv.get("solution_h80_m") is not None:
                s.loo_solution_h.append(ratio(cv["solution_h80_m"], cv["true_error_h80_m"]))
                s.loo_solution_v.append(ratio(cv["solution_v80_m"], cv["true_error_v80_m"]))
            s.loo_points_per_seed.append(cv.get("per_marker", []))
        if e["within_80_bound"] is not None:
            s.inside_h.append(100 * e["within_80_bound"]["horizontal"])
            s.inside_v.append(100 * e["within_80_bound"]["vertical"])
            s.inside_n.append(e["within_80_bound"]["points"])
            if "mean_square_enu" in e["within_80_bound"]:
                s.inside_ms.append(e["within_80_bound"]["mean_square_enu"])
                s.inside_ms_n.append(e["within_80_bound"]["points"])
        s.used_markers.append(e["used_markers"])
        s.all_h80.append(e["horizontal_m"]["p80"])
        s.all_h95.append(e["horizontal_m"]["p95"])
        s.all_v80.append(e["vertical_m"]["p80"])
        s.all_v95.append(e["vertical_m"]["p95"])
        s.points.append(e["points"])
        if r.simulate_s is not None:
            s.simulate_s.append(r.simulate_s)
        s.process_s.append(r.process_s)
        s.evaluate_s.append(r.evaluate_s)
    return s


def target_verdict(s: SpacingSummary) -> tuple[str, str]:
    """(target cell, met? cell): medians of H80 and V80 against the target."""
    target = next((t for sp, t in TARGETS_M.items() if abs(sp - s.spacing_m) < 1e-9), None)
    if target is None:
        return "—", "—"
    if not s.h80:
        return fmt_m(target), "no data"
    missed = [n for n, v in (("H", s.h80), ("V", s.v80)) if statistics.median(v) > target]
    return fmt_m(target), "yes" if not missed else f"no ({', '.join(missed)})"


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    """A GitHub Markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def pooled(values: list[float], weights: list[float]) -> float:
    """Weighted mean (NaN without weight)."""
    w = sum(weights)
    return sum(v * n for v, n in zip(values, weights)) / w if w > 0 else float("nan")


def p80(values: list[float]) -> float:
    """Nearest-rank 80 % level, as evaluate's `Percentiles` (NaN when empty)."""
    if not values:
        return float("nan")
    v = sorted(values)
    return v[min(max(math.ceil(0.8 * len(v)), 1), len(v)) - 1]


def pooled_loo(points: list[dict]) -> tuple[float, float] | None:
    """Estimate / true 80 % level, H and V, over the pooled markers of all seeds:
    `smooth::solution_p80` on the pooled residuals (e80² = r80² − k·E|s|², k =
    −ln 0.2 in 2-D, 1.2816² in 1-D) against the pooled true errors. One seed's
    few dozen markers make its estimate noisy (the survey noise dominates the
    residual at short spacings and the subtraction amplifies the quantile's
    sampling error), so the statistical agreement is judged on the pool."""
    pts = [q for q in points if q.get("noise_var_h_m2") is not None]
    if not pts:
        return None
    out = []
    for axis, k in (("h", -math.log(0.2)), ("v", 1.2816 ** 2)):
        r80 = p80([q[f"residual_{axis}_m"] for q in pts])
        noise = statistics.fmean(q[f"noise_var_{axis}_m2"] for q in pts)
        est = math.sqrt(max(r80 ** 2 - k * noise, 0.0))
        out.append(ratio(est, p80([q[f"true_error_{axis}_m"] for q in pts])))
    return out[0], out[1]


def pooled_loo_interval(per_seed: list[list[dict]], draws: int = 400) -> tuple[tuple[float, float], tuple[float, float]] | None:
    """10-90 % interval of `pooled_loo` over bootstrap resamples of the seeds
    (whole seeds, since one run's markers share its filters' errors); a fixed
    generator seed keeps the table deterministic."""
    if len(per_seed) < 2:
        return None
    rng = random.Random(0)
    hs, vs = [], []
    for _ in range(draws):
        pick = [q for _ in per_seed for q in per_seed[rng.randrange(len(per_seed))]]
        r = pooled_loo(pick)
        if r is not None:
            hs.append(r[0])
            vs.append(r[1])
    if not hs:
        return None
    q = lambda v, p: sorted(v)[min(int(p * len(v)), len(v) - 1)]
    return (q(hs, 0.1), q(hs, 0.9)), (q(vs, 0.1), q(vs, 0.9))


def pooled_loo_cell(s: SpacingSummary) -> str:
    """'; pooled (N markers) H / V (bootstrap 10-90 % H lo-hi / V lo-hi)' or ''."""
    points = [q for seed in s.loo_points_per_seed for q in seed]
    pl = pooled_loo(points)
    if pl is None:
        return ""
    cell = f"; pooled ({len(points)} markers) {fmt_ratio(pl[0])} / {fmt_ratio(pl[1])}"
    iv = pooled_loo_interval(s.loo_points_per_seed)
    if iv is not None:
        (hl, hh), (vl, vh) = iv
        cell += (f" (seeds resampled, 10-90 %: {fmt_ratio(hl)}-{fmt_ratio(hh)} / "
                 f"{fmt_ratio(vl)}-{fmt_ratio(vh)})")
    return cell


def class_table(summaries: list[SpacingSummary]) -> str:
    """The main table: figures of the matching spacing class."""
    header = ["spacing m", "seeds", "H80 m", "H95 m", "V80 m", "V95 m", "H95/H80", "V95/V80",
              "inside 80 % bound H/V", "mid-interval H80 forward/smoothed",
              "mid-interval 80 % radius of the sigmas forward/smoothed",
              "leave-one-out H80 residual/true",
              "leave-one-out noise taken out, estimate/true H80 / V80",
              "markers used (median)", "process s (median)", "target H80/V80", "met?"]
    rows = []
    for s in summaries:
        seeds = str(s.seeds)
        if s.seeds_with_class != s.seeds:
            seeds += f" ({s.seeds_with_class} with class)"
        spacing = f"{s.spacing_m:g} " + (f"(class ≤{s.class_bound:g})" if s.class_bound else "(no class)")
        h_ratio = [ratio(b, a) for a, b in zip(s.h80, s.h95)]
        v_ratio = [ratio(b, a) for a, b in zip(s.v80, s.v95)]
        # The pooled share (all seeds' points) estimates the expectation, 80 % for
        # honest sigmas; one seed's share hangs on a few marker intervals.
        inside = (f"{spread(s.inside_h, fmt_pct)} % / {spread(s.inside_v, fmt_pct)} %"
                  f"; pooled {pooled(s.inside_h, s.inside_n):.1f} / "
                  f"{pooled(s.inside_v, s.inside_n):.1f} %"
                  if s.inside_h else "n/a (no sigmas)")
        if s.inside_ms:
            ms = [pooled([m[k] for m in s.inside_ms], s.inside_ms_n) for k in range(3)]
            inside += "; pooled mean (e/σ)² E/N/U " + "/".join(f"{m:.2f}" for m in ms)
        rows.append([
            spacing,
            seeds,
            spread(s.h80, fmt_m), spread(s.h95, fmt_m), spread(s.v80, fmt_m), spread(s.v95, fmt_m),
            spread(h_ratio, fmt_ratio), spread(v_ratio, fmt_ratio),
            inside,
            spread(s.mid_gain, fmt_ratio),
            spread(s.mid_gain_sigma, fmt_ratio) if s.mid_gain_sigma else "n/a",
            spread(s.loo_ratio, fmt_ratio),
            (f"{spread(s.loo_solution_h, fmt_ratio)} / {spread(s.loo_solution_v, fmt_ratio)}"
             + pooled_loo_cell(s)
             if s.loo_solution_h else "n/a"),
            f"{statistics.median(s.used_markers):g}",
            spread(s.process_s, fmt_s),
            *target_verdict(s),
        ])
    return markdown_table(header, rows)


def all_points_table(summaries: list[SpacingSummary]) -> str:
    """The second table: overall errors and the other step times."""
    header = ["spacing m", "seeds", "all H80 m", "all H95 m", "all V80 m", "all V95 m",
              "points (median)", "simulate s", "evaluate s"]
    rows = []
    for s in summaries:
        sim = spread(s.simulate_s, fmt_s) if s.simulate_s else "reused"
        if s.simulate_s and len(s.simulate_s) < s.seeds:
            sim += f" ({s.seeds - len(s.simulate_s)} reused)"
        rows.append([
            f"{s.spacing_m:g}", str(s.seeds),
            spread(s.all_h80, fmt_m), spread(s.all_h95, fmt_m),
            spread(s.all_v80, fmt_m), spread(s.all_v95, fmt_m),
            f"{statistics.median(s.points):g}", sim, spread(s.evaluate_s, fmt_s),
        ])
    return markdown_table(header, rows)


# --------------------------------------------------------------------------
# Environment and report


def capture(cmd: list[str], cwd: Path | None = None) -> str:
    """stdout of `cmd` stripped, or '?' when it fails."""
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=cwd)
    except OSError:
        return "?"
    return proc.stdout.strip() if proc.returncode == 0 else "?"


def cpu_model() -> str:
    """The CPU model name from /proc/cpuinfo."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "?"


def git_commit() -> str:
    """Short HEAD commit of the repository, '-dirty' with tracked changes."""
    commit = capture(["git", "rev-parse", "--short", "HEAD"], cwd=REPO)
    dirty = capture(["git", "status", "--porcelain", "--untracked-files=no"], cwd=REPO)
    return commit + ("-dirty" if dirty not in ("", "?") else "")


def report(argv: Sequence[str], args: argparse.Namespace, results: list[CaseResult]) -> str:
    """The Markdown section: command, environment and the two tables."""
    summaries = [summarize(sp, [r for r in results if r.case.spacing_m == sp]) for sp in args.spacings]
    command = shlex.join(["python3", "tools/bench_accuracy.py", *argv])
    lines = [
        "## Accuracy against simulator truth (tools/bench_accuracy.py)",
        "",
        f"- command: `{command}`",
        f"- date: {datetime.datetime.now(datetime.timezone.utc).date().isoformat()}",
        f"- machine: {os.cpu_count()} CPUs, {cpu_model()}",
        f"- pignav: {capture([args.pignav, '--version'])}, commit {git_commit()}",
        f"- runs: {args.length_km:g} km, seeds {','.join(map(str, args.seeds))}, "
        f"truth {TRUTH_RATE_HZ} Hz, `process --aiding {args.aiding}"
        + (f" {shlex.join(args.extra_process_args)}" if args.extra_process_args else "") + "`, "
        f"{args.jobs} case(s) in parallel",
        "",
        "Points between used markers, in the `evaluate` spacing class that holds the nominal "
        "spacing (class ≤ bound, m; the simulator varies each gap by ±10 %). Cells: median over "
        "the seeds (min–max). \"met?\": median H80 and V80 both at or below the target.",
        "",
        class_table(summaries),
        "",
        "All points of each run:",
        "",
        all_points_table(summaries),
    ]
    return "\n".join(lines) + "\n"


def write_section(path: Path, body: str, begin_mark: str = SECTION_BEGIN,
                  end_mark: str = SECTION_END) -> None:
    """Replace the section of `path` between `begin_mark` and `end_mark` with
    `body` (append it when absent, create the file when missing); atomic."""
    section = f"{begin_mark}\n{body.rstrip()}\n{end_mark}"
    text = path.read_text() if path.exists() else ""
    begin, end = text.find(begin_mark), text.find(end_mark)
    if begin >= 0 and end > begin:
        text = text[:begin] + section + text[end + len(end_mark):]
    else:
        text = text.rstrip("\n") + ("\n\n" if text.strip() else "") + section + "\n"
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def log(message: str) -> None:
    """Progress on stderr."""
    print(message, file=sys.stderr, flush=True)


def main(argv: Sequence[str]) -> int:
    """Run the benchmark; the exit status."""
    args = parse_args(argv)
    args.work = args.work.resolve()
    cases = [Case(sp, n) for sp in args.spacings for n in args.seeds]
    log(f"{len(cases)} case(s) in {args.work}, {args.jobs} at a time, pignav {args.pignav}")
    try:
        results = run_all(cases, args)
    except CaseError as e:
        print(f"bench_accuracy: {e}", file=sys.stderr)
        return 1
    body = report(argv, args, results)
    sys.stdout.write(body)
    if args.write_benchmarks:
        write_section(args.write_benchmarks, body)
        log(f"wrote the bench_accuracy section of {args.write_benchmarks}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
