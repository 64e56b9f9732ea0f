#!/usr/bin/env python3
"""Marker-verification benchmark: recall on blunders, false alarms on good markers.

    python3 tools/bench_markers.py [--spacings 500,1000,2000] [--seeds 1,...,20]
        [--length-km 10] [--min-markers 8] [--imu-rate-hz 100] [--shifts 4] [--swaps 2]
        [--min-shift-m 2] [--max-shift-m 10] [--work DIR] [--pignav PATH]
        [--jobs 2] [--write-benchmarks BENCHMARKS.md]

For every marker spacing S and seed N (one "case", directory WORK/sS_nN):

  1. ``pignav simulate --length-km max(L, (M + 1) S) --marker-spacing-m S --seed N
     --imu-rate-hz R --warmup-s 60 --vibration-s 60 --quiet-s 660 -q -o DIR``
     (reused when DIR holds run.mcap, markers.csv, errors.json and the stamp
     DIR/.bench_simulate.json records the same arguments);
  2. ``pignav check-markers DIR/run.mcap --markers SURVEY --json`` on the
     simulated survey as it is ("baseline") and on copies with one injected
     blunder each: --shifts copies with one passed marker's coordinates moved
     horizontally by a distance uniform in [--min-shift-m, --max-shift-m] in a
     uniform random direction, and --swaps copies with the ids of two
     neighbouring passed markers swapped. The blunder draws come from
     random.Random(f"{S}/{N}"), so a case always injects the same blunders.

Blunder markers: the injected ones, and the simulator's own blunders (5-50 m,
``errors.json`` ``blunder_enu_m``; counted once, from the baseline). Good
markers: every other passed surveyed point (kind marker, control or
launch_end) of every copy. Recall = blunder markers among the suspects / all
blunder markers; false-alarm rate = good markers among the suspects / good
markers tested. This measures check-markers alone (not the filter's gating).

Markdown goes to stdout, progress to stderr; --write-benchmarks FILE replaces
the section between ``<!-- bench_markers:begin -->`` and
``<!-- bench_markers:end -->`` (appending it when absent).

Exit status: 0 when every run completed (missed targets are reported, not
failed), 1 when a command failed or printed unusable JSON, 2 on bad arguments.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import csv
import dataclasses
import datetime
import io
import json
import math
import os
import random
import shlex
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable, Sequence

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_accuracy import (  # noqa: E402  (the shared report plumbing)
    capture, cpu_model, git_commit, log, write_section,
)

REPO = Path(__file__).resolve().parent.parent
SECTION_BEGIN = "<!-- bench_markers:begin -->"
SECTION_END = "<!-- bench_markers:end -->"
STAMP_NAME = ".bench_simulate.json"
SIM_FILES = ("run.mcap", "markers.csv", "errors.json")
# Targets of issue 6: recall on blunders >= 2 m, false alarms on good markers.
TARGET_RECALL = 0.95
TARGET_FALSE_ALARM = 0.02
# Shift magnitude bins for the recall table, m (upper bounds).
SHIFT_BINS_M = (4.0, 7.0, math.inf)
# WGS84 (for moving a point by metres in east/north).
A_M = 6_378_137.0
E2 = 6.694_379_990_14e-3
CHECKED_KINDS = ("marker", "control", "launch_end")


class CaseError(Exception):
    """A command of one case failed; the message says which and why."""


@dataclasses.dataclass(frozen=True)
class Case:
    spacing_m: float
    seed: int

    @property
    def name(self) -> str:
        return f"s{self.spacing_m:g}_n{self.seed}"


@dataclasses.dataclass
class Blunder:
    """One injected blunder: the markers it spoils and how."""

    kind: str  # "shift" or "swap"
    ids: tuple[str, ...]
    magnitude_m: float  # shift distance, or the swapped markers' separation


@dataclasses.dataclass
class VariantResult:
    blunder: Blunder | None
    suspects: list[str]
    tested: list[str]  # ids of passed surveyed points (kinds CHECKED_KINDS)
    unresolved: list[str]


@dataclasses.dataclass
class CaseResult:
    case: Case
    sim_blunders: list[str]  # passed markers with a simulator blunder
    variants: list[VariantResult]
    check_s: float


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


def _positive(kind: Callable[[str], Any], zero_ok: bool = False) -> Callable[[str], Any]:
    """argparse type: a positive (or >= 0) `kind` value."""

    def parse(text: str) -> Any:
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}")
        if v < 0 or (v == 0 and not zero_ok):
            raise argparse.ArgumentTypeError(f"must be {'>= 0' if zero_ok else 'positive'}: {text!r}")
        return v

    return parse


def default_target_dir() -> Path:
    """$CARGO_TARGET_DIR, else REPO/target."""
    env = os.environ.get("CARGO_TARGET_DIR")
    return Path(env) if env else REPO / "target"


def default_pignav() -> str:
    """The release binary of the target dir, else `pignav` on PATH."""
    candidate = default_target_dir() / "release" / "pignav"
    return str(candidate) if candidate.is_file() else "pignav"


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    """The command line; exits with status 2 on bad arguments."""
    p = argparse.ArgumentParser(
        prog="bench_markers.py",
        description="Recall and false alarms of pignav check-markers on simulated runs with injected blunders.",
    )
    p.add_argument("--spacings", type=_csv_of(float, "spacings (m)"), default=[500.0, 1000.0, 2000.0],
                   help="nominal marker spacings, m (default 500,1000,2000)")
    p.add_argument("--seeds", type=_csv_of(int, "seeds", zero_ok=True), default=list(range(1, 21)),
                   help="simulation seeds (default 1..20)")
    p.add_argument("--length-km", type=_positive(float), default=10.0,
                   help="route length, km (default 10; longer where needed for --min-markers)")
    p.add_argument("--min-markers", type=_positive(int), default=8,
                   help="the route is at least (N + 1) x spacing long (default 8)")
    p.add_argument("--imu-rate-hz", type=_positive(float), default=100.0, help="IMU rate, Hz (default 100)")
    p.add_argument("--shifts", type=_positive(int, zero_ok=True), default=4,
                   help="survey copies with one shifted marker, per case (default 4)")
    p.add_argument("--swaps", type=_positive(int, zero_ok=True), default=2,
                   help="survey copies with two neighbouring ids swapped, per case (default 2)")
    p.add_argument("--min-shift-m", type=_positive(float), default=2.0, help="smallest shift, m (default 2)")
    p.add_argument("--max-shift-m", type=_positive(float), default=10.0, help="largest shift, m (default 10)")
    p.add_argument("--work", type=Path, default=default_target_dir() / "bench_markers",
                   help="work directory (default $CARGO_TARGET_DIR/bench_markers)")
    p.add_argument("--pignav", default=default_pignav(), help="the pignav binary")
    p.add_argument("--jobs", type=_positive(int), default=2, help="cases in parallel (default 2)")
    p.add_argument("--write-benchmarks", type=Path, metavar="FILE",
                   help="also write the report into FILE's bench_markers section")
    args = p.parse_args(argv)
    if args.max_shift_m < args.min_shift_m:
        p.error("--max-shift-m must be >= --min-shift-m")
    return args


# --------------------------------------------------------------------------
# Survey manipulation


def read_survey(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    """Header and rows of a survey CSV."""
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        return list(reader.fieldnames or []), list(reader)


def write_survey(path: Path, header: list[str], rows: list[dict[str, str]]) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=header, lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    path.write_text(buf.getvalue())


def shift_point(row: dict[str, str], east_m: float, north_m: float) -> dict[str, str]:
    """`row` moved by (east, north) metres on the WGS84 ellipsoid (radii of curvature)."""
    lat = math.radians(float(row["latitude_deg"]))
    h = float(row["height_m"])
    w = math.sqrt(1.0 - E2 * math.sin(lat) ** 2)
    r_n = A_M / w
    r_m = A_M * (1.0 - E2) / w**3
    out = dict(row)
    out["latitude_deg"] = repr(float(row["latitude_deg"]) + math.degrees(north_m / (r_m + h)))
    out["longitude_deg"] = repr(float(row["longitude_deg"]) + math.degrees(east_m / ((r_n + h) * math.cos(lat))))
    return out


def distance_m(a: dict[str, str], b: dict[str, str]) -> float:
    """Approximate horizontal distance of two survey rows, m (for the report only)."""
    lat = math.radians(float(a["latitude_deg"]))
    dn = math.radians(float(b["latitude_deg"]) - float(a["latitude_deg"])) * A_M
    de = math.radians(float(b["longitude_deg"]) - float(a["longitude_deg"])) * A_M * math.cos(lat)
    return math.hypot(de, dn)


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


def length_km(spacing_m: float, args: argparse.Namespace) -> float:
    """Route length of a case: --length-km, or enough for --min-markers markers."""
    return max(args.length_km, (args.min_markers + 1) * spacing_m / 1000.0)


def simulate_args(case: Case, args: argparse.Namespace) -> list[str]:
    """The arguments of `pignav simulate` for `case` (without binary and -o)."""
    return [
        "simulate",
        "--length-km", f"{length_km(case.spacing_m, args):g}",
        "--marker-spacing-m", f"{case.spacing_m:g}",
        "--seed", str(case.seed),
        "--imu-rate-hz", f"{args.imu_rate_hz:g}",
        "--warmup-s", "60", "--vibration-s", "60", "--quiet-s", "660",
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


def check(case: Case, args: argparse.Namespace, directory: Path, survey: Path) -> tuple[dict[str, Any], float]:
    """`check-markers --json` on `survey`: the parsed object and the wall time."""
    cmd = [args.pignav, "check-markers", str(directory / "run.mcap"), "--markers", str(survey), "--json"]
    stdout, secs = run_step(case, "check-markers", cmd)
    try:
        data = json.loads(stdout)
    except ValueError as e:
        raise CaseError(f"case {case.name}: check-markers printed no valid JSON ({e})\n  command: {shlex.join(cmd)}")
    if not isinstance(data, dict) or not all(k in data for k in ("suspects", "markers", "unresolved")):
        raise CaseError(f"case {case.name}: check-markers JSON lacks suspects/markers/unresolved\n"
                        f"  command: {shlex.join(cmd)}")
    return data, secs


def draw_blunders(case: Case, args: argparse.Namespace, rows: list[dict[str, str]],
                  passed: set[str], avoid: set[str]) -> list[tuple[Blunder, list[dict[str, str]]]]:
    """The survey copies with one injected blunder each (deterministic per case)."""
    rng = random.Random(f"{case.spacing_m:g}/{case.seed}")
    candidates = [i for i, r in enumerate(rows)
                  if r["kind"] in ("marker", "control") and r["id"] in passed and r["id"] not in avoid]
    out: list[tuple[Blunder, list[dict[str, str]]]] = []
    for _ in range(args.shifts):
        if not candidates:
            break
        i = rng.choice(candidates)
        d = rng.uniform(args.min_shift_m, args.max_shift_m)
        az = rng.uniform(0.0, 2.0 * math.pi)
        copy = list(rows)
        copy[i] = shift_point(rows[i], d * math.sin(az), d * math.cos(az))
        out.append((Blunder("shift", (rows[i]["id"],), d), copy))
    # Neighbours in survey order (the order of chainage) that were both passed.
    pairs = [(a, b) for a, b in zip(candidates, candidates[1:]) if b == a + 1]
    for _ in range(args.swaps):
        if not pairs:
            break
        a, b = rng.choice(pairs)
        copy = list(rows)
        copy[a] = dict(rows[a], id=rows[b]["id"])
        copy[b] = dict(rows[b], id=rows[a]["id"])
        out.append((Blunder("swap", (rows[a]["id"], rows[b]["id"]), distance_m(rows[a], rows[b])), copy))
    return out


def variant(data: dict[str, Any], blunder: Blunder | None) -> VariantResult:
    tested = [m["id"] for m in data["markers"] if m["kind"] in CHECKED_KINDS]
    return VariantResult(blunder, list(data["suspects"]), tested, list(data["unresolved"]))


def run_case(case: Case, args: argparse.Namespace) -> CaseResult:
    """Simulate (or reuse), then check the survey and its blundered copies."""
    directory: Path = args.work / case.name
    directory.mkdir(parents=True, exist_ok=True)
    sim_args = simulate_args(case, args)
    if simulation_reusable(directory, sim_args):
        log(f"[{case.name}] simulate: reusing {directory}")
    else:
        (directory / STAMP_NAME).unlink(missing_ok=True)
        _, secs = run_step(case, "simulate", [args.pignav, *sim_args, "--force", "-o", str(directory)])
        (directory / STAMP_NAME).write_text(json.dumps({"simulate_args": sim_args}) + "\n")
        log(f"[{case.name}] simulate {secs:.1f} s")
    errors = json.loads((directory / "errors.json").read_text())
    passed = {m["id"] for m in errors["markers"] if m.get("recorded_pass_ns") is not None}
    sim_blunders = sorted(m["id"] for m in errors["markers"]
                          if m.get("blunder_enu_m") is not None and m["id"] in passed)
    header, rows = read_survey(directory / "markers.csv")
    base, check_s = check(case, args, directory, directory / "markers.csv")
    variants = [variant(base, None)]
    for k, (blunder, copy) in enumerate(draw_blunders(case, args, rows, passed, set(sim_blunders))):
        path = directory / f"markers_blunder{k}.csv"
        write_survey(path, header, copy)
        data, secs = check(case, args, directory, path)
        check_s += secs
        variants.append(variant(data, blunder))
    log(f"[{case.name}] check-markers x{len(variants)} {check_s:.1f} s")
    return CaseResult(case, sim_blunders, variants, check_s)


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


@dataclasses.dataclass
class Tally:
    hit: int = 0
    total: int = 0

    def add(self, hit: bool) -> None:
        self.hit += int(hit)
        self.total += 1

    def cell(self) -> str:
        if self.total == 0:
            return "-"
        return f"{100.0 * self.hit / self.total:.1f} % ({self.hit}/{self.total})"

    def rate(self) -> float:
        return self.hit / self.total if self.total else math.nan


@dataclasses.dataclass
class Summary:
    spacing_m: float
    runs: int = 0
    false_alarm: Tally = dataclasses.field(default_factory=Tally)
    recall: Tally = dataclasses.field(default_factory=Tally)
    shift_bins: list[Tally] = dataclasses.field(default_factory=lambda: [Tally() for _ in SHIFT_BINS_M])
    swap: Tally = dataclasses.field(default_factory=Tally)
    sim: Tally = dataclasses.field(default_factory=Tally)
    false_alarm_ids: list[str] = dataclasses.field(default_factory=list)
    missed: list[str] = dataclasses.field(default_factory=list)


def summarize(spacing_m: float, results: list[CaseResult]) -> Summary:
    s = Summary(spacing_m)
    for r in results:
        s.runs += 1
        sim_bad = set(r.sim_blunders)
        for v in r.variants:
            bad = set(v.blunder.ids) if v.blunder else set()
            suspects = set(v.suspects)
            for mid in v.tested:
                if mid in bad or mid in sim_bad:
                    continue
                s.false_alarm.add(mid in suspects)
                if mid in suspects:
                    s.false_alarm_ids.append(f"{r.case.name}:{mid}" + (f" ({v.blunder.kind} {','.join(v.blunder.ids)})" if v.blunder else ""))
            if v.blunder is None:
                for mid in sim_bad:
                    s.sim.add(mid in suspects)
                    s.recall.add(mid in suspects)
                    if mid not in suspects:
                        s.missed.append(f"{r.case.name}:{mid} (simulator blunder)")
                continue
            for mid in v.blunder.ids:
                hit = mid in suspects
                s.recall.add(hit)
                if v.blunder.kind == "shift":
                    s.shift_bins[next(i for i, b in enumerate(SHIFT_BINS_M) if v.blunder.magnitude_m <= b)].add(hit)
                else:
                    s.swap.add(hit)
                if not hit:
                    s.missed.append(f"{r.case.name}:{mid} ({v.blunder.kind} {v.blunder.magnitude_m:.1f} m)")
    return s


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)








def report(argv: Sequence[str], args: argparse.Namespace, results: list[CaseResult]) -> str:
    """The Markdown section: command, environment and the tables."""
    summaries = [summarize(sp, [r for r in results if r.case.spacing_m == sp]) for sp in args.spacings]
    total = Summary(0.0)
    for s in summaries:
        total.runs += s.runs
        for name in ("false_alarm", "recall", "swap", "sim"):
            t, u = getattr(total, name), getattr(s, name)
            t.hit += u.hit
            t.total += u.total
        for t, u in zip(total.shift_bins, s.shift_bins):
            t.hit += u.hit
            t.total += u.total
        total.false_alarm_ids += s.false_alarm_ids
        total.missed += s.missed
    bins = [f"shift ≤ {b:g} m" if math.isfinite(b) else f"shift > {SHIFT_BINS_M[-2]:g} m" for b in SHIFT_BINS_M]
    header = ["spacing m", "runs", "false alarms (good markers)", "recall (all blunders)",
              *bins, "swapped ids", "simulator blunders (5-50 m)", "met?"]
    rows = []
    for s in [*summaries, total]:
        met = (s.recall.rate() >= TARGET_RECALL and s.false_alarm.rate() <= TARGET_FALSE_ALARM)
        rows.append([f"{s.spacing_m:g}" if s.spacing_m else "**all**", str(s.runs), s.false_alarm.cell(),
                     s.recall.cell(), *[t.cell() for t in s.shift_bins], s.swap.cell(), s.sim.cell(),
                     "yes" if met else "no"])
    command = shlex.join(["python3", "tools/bench_markers.py", *argv])
    lines = [
        "## Marker verification: check-markers alone (tools/bench_markers.py)",
        "",
        f"- command: `{command}`",
        f"- date: {datetime.datetime.now(datetime.timezone.utc).date().isoformat()}",
        f"- machine: {os.cpu_count()} CPUs, {cpu_model()}",
        f"- pignav: {capture([args.pignav, '--version'])}, commit {git_commit()}",
        f"- runs: {', '.join(f'{length_km(sp, args):g} km at {sp:g} m' for sp in args.spacings)}, IMU {args.imu_rate_hz:g} Hz, seeds {','.join(map(str, args.seeds))}; "
        f"per run the survey as simulated plus {args.shifts} copies with one marker shifted "
        f"{args.min_shift_m:g}-{args.max_shift_m:g} m horizontally (random direction) and {args.swaps} copies "
        f"with two neighbouring ids swapped; {args.jobs} case(s) in parallel",
        "",
        "Recall: blunder markers named as suspects; false alarms: good markers (kind marker, control, "
        "launch_end, passed) named as suspects, over every survey copy. Targets (issue 6): recall "
        f"≥ {100 * TARGET_RECALL:g} %, false alarms ≤ {100 * TARGET_FALSE_ALARM:g} %. The filter's "
        "gating in `process` is not included.",
        "",
        markdown_table(header, rows),
    ]
    if total.missed:
        lines += ["", f"Missed blunders: {', '.join(total.missed[:40])}" + (" …" if len(total.missed) > 40 else "")]
    if total.false_alarm_ids:
        lines += ["", f"False alarms: {', '.join(total.false_alarm_ids[:40])}"
                  + (" …" if len(total.false_alarm_ids) > 40 else "")]
    return "\n".join(lines) + "\n"






def main(argv: Sequence[str]) -> int:
    """Run the benchmark; the exit status."""
    args = parse_args(argv)
    args.work = args.work.resolve()
    cases = [Case(sp, n) for sp in args.spacings for n in args.seeds]
    log(f"{len(cases)} case(s) in {args.work}, {args.jobs} at a time, pignav {args.pignav}")
    try:
        results = run_all(cases, args)
    except CaseError as e:
        print(f"bench_markers: {e}", file=sys.stderr)
        return 1
    body = report(argv, args, results)
    sys.stdout.write(body)
    if args.write_benchmarks:
        write_section(args.write_benchmarks, body, SECTION_BEGIN, SECTION_END)
        log(f"wrote the bench_markers section of {args.write_benchmarks}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
