#!/usr/bin/env python3
"""Quality-control benchmark (issue 11): the statistics of the normalized
forward/backward separation and the innovation verdicts over many runs.

    python3 tools/bench_quality.py [--work DIR] [--pignav PATH] [--jobs 2]
        [--write-benchmarks BENCHMARKS.md]

For every case directory WORK/sS_nN made by tools/bench_accuracy.py (run.mcap,
markers.csv), runs ``pignav process DIR/run.mcap --markers DIR/markers.csv
-o DIR/quality.mcap --force -q`` and reads from the output:

  * /nav/separation: per run and axis (E, N, U) the mean of the squared
    normalized separation. If both filters' sigmas were honest and their
    errors independent, each normalized component would be N(0, 1): mean
    square 1, 3-D sum 3 (chi-square, 3 dof), 0.27 % of the epochs beyond
    3 sigma. The epochs are strongly correlated in time, so a run gives few
    independent samples; the table reports the spread over the runs;
  * the ``pignav.processing`` keys ``quality`` (share beyond 3 sigma) and
    ``innovations`` (NIS ratio, verdict and flagged windows per type).

The runs are the accuracy benchmark's, with the simulator's default errors
(blunder markers, slips, a stuck wheel): "clean" here means no trouble that
the processing leaves in the solution. Runs itself inside tools/.venv (the
MCAP readers of tools/mcap_check.py). Exit status 0 when every run was
processed and read, 1 otherwise.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import datetime
import json
import math
import shlex
import statistics
import subprocess
import sys
from pathlib import Path
from typing import Any, Sequence

sys.path.insert(0, str(Path(__file__).resolve().parent))
import mcap_check  # noqa: E402  (the venv with the MCAP readers)
from bench_accuracy import (  # noqa: E402  (the shared report plumbing)
    cpu_model, default_pignav, default_target_dir, git_commit, log, markdown_table, write_section,
)

SECTION_BEGIN = "<!-- bench_quality:begin -->"
SECTION_END = "<!-- bench_quality:end -->"
TYPES = ["odometer_velocity", "non_holonomic", "zero_velocity", "marker"]


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--work", type=Path, default=default_target_dir() / "bench_accuracy",
                   help="the accuracy benchmark's work directory (its sS_nN case directories)")
    p.add_argument("--pignav", default=default_pignav(), help="the pignav binary")
    p.add_argument("--jobs", type=int, default=2, help="runs processed in parallel")
    p.add_argument("--write-benchmarks", type=Path, metavar="FILE",
                   help="replace (or append) this script's section of FILE")
    return p.parse_args(argv)


def process(pignav: str, case: Path) -> dict[str, Any]:
    """Processes one case and reads its quality figures."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    out = case / "quality.mcap"
    cmd = [pignav, "process", str(case / "run.mcap"), "--markers", str(case / "markers.csv"),
           "-o", str(out), "--force", "-q"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"{shlex.join(cmd)}: exit {proc.returncode}: {proc.stderr.strip()}")
    sq = [0.0, 0.0, 0.0]
    beyond = [0, 0, 0]
    n = 0
    series: list[tuple[float, float, float, float]] = []
    with open(out, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, _, _, m in reader.iter_decoded_messages(topics=["/nav/separation"]):
            v = m.position_normalized
            for i, x in enumerate((v.x, v.y, v.z)):
                sq[i] += x * x
                beyond[i] += abs(x) > 3.0
            n += 1
            series.append((m.distance_m, v.x, v.y, v.z))
        meta = {}
        for rec in reader.iter_metadata():
            if rec.name == "pignav.processing":
                meta = dict(rec.metadata)
    if n == 0 or "innovations" not in meta or "quality" not in meta:
        raise RuntimeError(f"{out}: no /nav/separation or quality metadata")
    return {
        "case": case.name,
        "mean_sq": [s / n for s in sq],
        "beyond3": [b / n for b in beyond],
        "epochs": n,
        "lag_products": lag_products(series),
        "quality": json.loads(meta["quality"]),
        "innovations": {c["measurement"]: c for c in json.loads(meta["innovations"])},
    }


GRID_M = 50.0
MAX_LAG = 80  # × GRID_M: 4 km


def lag_products(series: list[tuple[float, float, float, float]]) -> list[list[float]]:
    """Per axis and chainage lag k × GRID_M (k < MAX_LAG): the sum of z(s) z(s + lag)
    and its count, [[sum, count] ...] flattened per axis, with z the normalized
    separation resampled on a GRID_M chainage grid (linear interpolation; the
    chainage sorted, a stall's epochs collapse). Summed over the runs they give
    the autocorrelation by chainage (no demeaning: E z = 0 for honest filters)."""
    pts = sorted(series)
    if len(pts) < 2:
        return [[0.0, 0.0] * MAX_LAG for _ in range(3)]
    grid: list[tuple[float, float, float]] = []
    j = 0
    s = pts[0][0]
    while s <= pts[-1][0]:
        while j + 2 < len(pts) and pts[j + 1][0] < s:
            j += 1
        (d0, *a), (d1, *b) = pts[j], pts[j + 1]
        w = 0.0 if d1 <= d0 else min(max((s - d0) / (d1 - d0), 0.0), 1.0)
        grid.append(tuple(x + w * (y - x) for x, y in zip(a, b)))
        s += GRID_M
    out = []
    for axis in range(3):
        acc = []
        for k in range(MAX_LAG):
            prods = [grid[i][axis] * grid[i + k][axis] for i in range(len(grid) - k)]
            acc += [sum(prods), float(len(prods))]
        out.append(acc)
    return out


def correlation_lengths(runs: list[dict[str, Any]]) -> list[tuple[float, list[float]]]:
    """Per axis: the lag (m) where the autocorrelation pooled over the runs first
    falls below 1/e, and its values at 0.5, 1, 2 and 3 km."""
    res = []
    for axis in range(3):
        c = []
        for k in range(MAX_LAG):
            num = sum(r["lag_products"][axis][2 * k] for r in runs)
            cnt = sum(r["lag_products"][axis][2 * k + 1] for r in runs)
            c.append(num / cnt if cnt else 0.0)
        rho = [x / c[0] if c[0] > 0 else 0.0 for x in c]
        first = next((k for k, x in enumerate(rho) if x < math.exp(-1.0)), MAX_LAG)
        at = [rho[int(km * 1000 / GRID_M)] for km in (0.5, 1, 2, 3)]
        res.append((first * GRID_M, at))
    return res


def fmt_spread(values: list[float], digits: int = 2) -> str:
    return (f"{statistics.median(values):.{digits}f} "
            f"({min(values):.{digits}f}–{max(values):.{digits}f})")


def fmt_pooled(values: list[float]) -> str:
    """Mean over the runs ± its standard error. The expectation of a run's mean
    square is 1 per axis for honest sigmas however correlated the epochs of one
    run are, so the mean over runs is the chi-square check; a run's value has
    few effective degrees of freedom (a handful of marker intervals), so its
    median sits below 1 even for honest sigmas (χ²₁: 0.45) and is not the test."""
    if len(values) < 2:
        return f"{values[0]:.2f}"
    se = statistics.stdev(values) / len(values) ** 0.5
    return f"{statistics.mean(values):.2f} ± {se:.2f}"


def report(argv: Sequence[str], args: argparse.Namespace, runs: list[dict[str, Any]]) -> str:
    rows = []
    for i, axis in enumerate("ENU"):
        ms = [r["mean_sq"][i] for r in runs]
        b3 = [100.0 * r["beyond3"][i] for r in runs]
        rows.append([axis, fmt_spread(ms), fmt_pooled(ms), fmt_spread(b3, 2) + " %", "1",
                     "0.27 %"])
    nees = [sum(r["mean_sq"]) for r in runs]
    rows.append(["E+N+U (chi-square, 3 dof)", fmt_spread(nees), fmt_pooled(nees), "", "3", ""])
    inn_rows = []
    for t in TYPES:
        have = [r["innovations"][t] for r in runs if t in r["innovations"]]
        if not have:
            continue
        verdicts: dict[str, int] = {}
        for c in have:
            verdicts[c["verdict"]] = verdicts.get(c["verdict"], 0) + 1
        flagged = sum(len(c["flagged"]) for c in have)
        inn_rows.append([t, str(len(have)), fmt_spread([c["ratio"] for c in have], 3),
                         ", ".join(f"{k} {v}" for k, v in sorted(verdicts.items())),
                         str(flagged)])
    share = [100.0 * r["quality"]["share_beyond_3_sigma"] for r in runs]
    corr = correlation_lengths(runs)
    corr_rows = [[axis, f"{lag:.0f}", " / ".join(f"{x:.2f}" for x in at)]
                 for axis, (lag, at) in zip("ENU", corr)]
    levels = [r["quality"].get("flag_level_sigma") for r in runs]
    flagged_runs = [r for r in runs if r["quality"].get("flagged_stretches")]
    peaks = sorted(((r["quality"]["max_normalized"], r["case"]) for r in runs), reverse=True)
    lines = [
        "## Quality control over the benchmark runs (issue 11, tools/bench_quality.py)",
        "",
        f"- command: `python3 tools/bench_quality.py {shlex.join(argv)}`",
        f"- date: {datetime.date.today().isoformat()}",
        f"- machine: 2 CPUs, {cpu_model()}",
        f"- pignav: commit {git_commit()}",
        f"- runs: {len(runs)} ({', '.join(r['case'] for r in runs)}), default `process`",
        "",
        "Normalized forward/backward position separation (backward minus forward over the "
        "combined 1-sigma), per run the mean square and the share of epochs beyond 3 sigma; "
        "cells: median (min–max) over the runs and the mean over the runs ± its standard "
        "error, against what honest Gaussian sigmas give.",
        "",
        markdown_table(["axis", "mean square (median)", "mean square (mean ± s.e.)",
                        "beyond 3 sigma", "honest", "honest"], rows),
        "",
        f"Share of the route beyond 3 sigma (quality summary): {fmt_spread(share, 2)} %; "
        f"runs with a stretch beyond 3 sigma: "
        f"{sum(1 for r in runs if r['quality']['worst_stretches'])} of {len(runs)}.",
        "",
        "Autocorrelation of the normalized separation by chainage, pooled over the runs "
        f"(resampled every {GRID_M:g} m): the lag of its fall below 1/e, and its value at "
        "0.5 / 1 / 2 / 3 km:",
        "",
        markdown_table(["axis", "1/e lag m", "at 0.5 / 1 / 2 / 3 km"], corr_rows),
        "",
        (f"Flagged stretches (peak at or beyond the route's flag level, "
         f"{fmt_spread([x for x in levels if x is not None], 2)} sigma): "
         f"**{len(flagged_runs)} of {len(runs)} runs**"
         + (f" ({', '.join(r['case'] for r in flagged_runs)})" if flagged_runs else "")
         + "; the largest peaks: "
         + ", ".join(f"{c} {p:.2f}" for p, c in peaks[:5]) + " sigma."
         if all(x is not None for x in levels) else "Flagged stretches: not in this build's "
         "quality summary."),
        "",
        "Innovations (both passes): NIS ratio (sum over expectation, 1 = consistent), "
        "verdicts and flagged windows (1 km) over the runs:",
        "",
        markdown_table(["measurement", "runs", "NIS ratio", "verdicts", "flagged windows"],
                       inn_rows),
    ]
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str]) -> int:
    mcap_check.ensure_venv(__file__)
    args = parse_args(argv)
    cases = sorted(p for p in args.work.glob("s*_n*") if (p / "run.mcap").exists())
    if not cases:
        log(f"bench_quality: no case directories with run.mcap in {args.work}")
        return 1
    log(f"{len(cases)} run(s) in {args.work}, {args.jobs} at a time")
    runs, failed = [], 0
    with concurrent.futures.ThreadPoolExecutor(max_workers=max(1, args.jobs)) as ex:
        futures = {ex.submit(process, args.pignav, c): c for c in cases}
        for fut in concurrent.futures.as_completed(futures):
            try:
                r = fut.result()
                runs.append(r)
                log(f"[{r['case']}] mean square E/N/U "
                    + "/".join(f"{x:.2f}" for x in r["mean_sq"]))
            except Exception as e:  # noqa: BLE001 (reported, counted)
                log(f"[{futures[fut].name}] failed: {e}")
                failed += 1
    runs.sort(key=lambda r: r["case"])
    body = report(list(argv), args, runs) if runs else ""
    sys.stdout.write(body)
    if args.write_benchmarks and runs:
        write_section(args.write_benchmarks, body, SECTION_BEGIN, SECTION_END)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
