#!/usr/bin/env python3
"""Stand-calibration benchmark (issue 5): estimates against the injected errors,
and navigation with and without the calibration.

    python3 tools/bench_calibrate.py [--seeds 1,...,10] [--nav-seeds 1,2,3]
        [--length-km 20] [--work DIR] [--pignav PATH] [--jobs 2]
        [--write-benchmarks BENCHMARKS.md]

Part 1, for each error class C in (large, nominal) and seed N (WORK/stand_C_nN):
  ``pignav simulate --stand --stand-errors C --seed N -q -o DIR`` (reused when
  the stamp matches), ``pignav calibrate DIR/stand.mcap -o DIR/cal.json``;
  each of the 21 estimated parameters is compared with ``expected_*`` of
  DIR/errors.json (the injected errors in the calibration frame, see
  src/calib/mod.rs): within 10 % or 2 sigma (the issue's criterion for large
  errors), within 2 sigma (nominal), |error|/sigma.
Part 2, for each nav seed N (WORK/nav_nN): ``pignav simulate --imu-errors large
  --seed N --length-km L --marker-spacing-m 1000 --truth-rate-hz 10``; the
  stand run of the same seed calibrates it (the same seed and class draw the
  same IMU errors); ``process`` without and with ``--calibration``, then
  ``evaluate --markers --json``; the 1000 m class (<= 1100 m) and all points.

Plumbing (running steps, reuse stamps, tables, report environment, section
writing) is tools/bench_accuracy.py's. Exit status: 0 when every command ran,
1 when one failed, 2 on bad arguments.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import datetime
import json
import os
import shlex
import shutil
import statistics
import sys
from pathlib import Path
from typing import Any, Sequence

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_accuracy as ba  # noqa: E402

SECTION = ("<!-- bench_calibrate:begin -->", "<!-- bench_calibrate:end -->")
SPACING_M = 1000.0
TARGET_M = ba.TARGETS_M[SPACING_M]
GROUPS = ("bias", "scale", "misalignment")


class Step:
    """A named unit of work for ba.run_step's messages."""

    def __init__(self, name: str) -> None:
        self.name = name


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="bench_calibrate.py", description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=ba._csv_of(int, "seeds", zero_ok=True), default=list(range(1, 11)),
                   help="stand seeds (default 1..10)")
    p.add_argument("--nav-seeds", type=ba._csv_of(int, "seeds", zero_ok=True), default=[1, 2, 3],
                   help="navigation seeds (default 1,2,3)")
    p.add_argument("--length-km", type=ba._positive(float), default=20.0)
    p.add_argument("--work", type=Path, default=ba.default_target_dir() / "bench_calibrate")
    p.add_argument("--pignav", default=ba.default_pignav())
    p.add_argument("--jobs", type=ba._positive(int), default=2)
    p.add_argument("--write-benchmarks", type=Path, metavar="FILE")
    args = p.parse_args(argv)
    resolved = shutil.which(args.pignav)
    if resolved is None:
        p.error(f"--pignav: no executable {args.pignav!r}")
    args.pignav = str(Path(resolved).resolve())
    return args


def simulate(args: argparse.Namespace, step: Step, directory: Path, sim_args: list[str],
             files: tuple[str, ...]) -> None:
    """Run `pignav simulate sim_args` into `directory` unless its stamp matches."""
    directory.mkdir(parents=True, exist_ok=True)
    stamp = directory / ba.STAMP_NAME
    try:
        reusable = (all((directory / f).is_file() for f in files)
                    and json.loads(stamp.read_text()).get("simulate_args") == sim_args)
    except (OSError, ValueError, AttributeError):
        reusable = False
    if reusable:
        return
    stamp.unlink(missing_ok=True)
    _, s = ba.run_step(step, "simulate", [args.pignav, *sim_args, "--force", "-o", str(directory)])
    stamp.write_text(json.dumps({"simulate_args": sim_args}) + "\n")
    ba.log(f"[{step.name}] simulate {s:.1f} s")


def stand_dir(args: argparse.Namespace, errors: str, seed: int) -> Path:
    return args.work / f"stand_{errors}_n{seed}"


def parameters(cal: dict[str, Any], drawn: dict[str, Any]) -> list[dict[str, Any]]:
    """(triad, group, name, estimate, injected, sigma) of every estimated parameter."""
    out = []
    for triad in ("gyro", "accel"):
        est, inj = cal[triad], drawn[f"expected_{triad}"]
        rows = [("bias", f"b{i}", est["bias"][i], inj["bias"][i], est["bias_sigma"][i]) for i in range(3)]
        rows += [("scale", f"s{i}", est["scale"][i], inj["scale"][i], est["scale_sigma"][i]) for i in range(3)]
        for i in range(3):
            for j in range(3):
                sigma = est["misalignment_sigma_rad"][i][j]
                if i != j and sigma > 0:  # 0: fixed by the frame convention
                    rows.append(("misalignment", f"m{i}{j}", est["misalignment_rad"][i][j],
                                 inj["misalignment_rad"][i][j], sigma))
        for group, name, e, t, s in rows:
            err = e - t
            out.append({"triad": triad, "group": group, "name": name, "error": err, "sigma": s,
                        "injected": t, "z": abs(err) / s,
                        "ten_pct_or_2s": abs(err) <= 0.1 * abs(t) or abs(err) <= 2 * s})
    return out


def stand_case(args: argparse.Namespace, errors: str, seed: int) -> dict[str, Any]:
    step = Step(f"stand_{errors}_n{seed}")
    d = stand_dir(args, errors, seed)
    sim_args = ["simulate", "--stand", "--stand-errors", errors, "--seed", str(seed), "-q"]
    simulate(args, step, d, sim_args, ("stand.mcap", "errors.json"))
    _, cal_s = ba.run_step(step, "calibrate", [args.pignav, "calibrate", str(d / "stand.mcap"),
                                              "-o", str(d / "cal.json"), "--force", "-q"])
    cal = json.loads((d / "cal.json").read_text())
    drawn = json.loads((d / "errors.json").read_text())
    return {"errors": errors, "seed": seed, "params": parameters(cal, drawn), "fit": cal["fit"],
            "calibrate_s": cal_s}


def nav_case(args: argparse.Namespace, seed: int) -> dict[str, Any]:
    step = Step(f"nav_n{seed}")
    d = args.work / f"nav_n{seed}"
    sim_args = ["simulate", "--imu-errors", "large", "--length-km", f"{args.length_km:g}",
                "--marker-spacing-m", f"{SPACING_M:g}", "--seed", str(seed),
                "--truth-rate-hz", str(ba.TRUTH_RATE_HZ), "-q"]
    simulate(args, step, d, sim_args, ba.SIM_FILES)
    cal = stand_dir(args, "large", seed) / "cal.json"
    if not cal.is_file():
        stand_case(args, "large", seed)
    out: dict[str, Any] = {"seed": seed}
    for label, extra in (("without", []), ("with", ["--calibration", str(cal)])):
        nav = d / f"{label}.nav.mcap"
        _, ps = ba.run_step(step, f"process ({label} calibration)",
                            [args.pignav, "process", str(d / "run.mcap"), "--markers", str(d / "markers.csv"),
                             "-o", str(nav), "--force", "-q", *extra])
        text, _ = ba.run_step(step, "evaluate", [args.pignav, "evaluate", str(nav), "--truth",
                                                 str(d / "truth.mcap"), "--markers", str(d / "markers.csv"),
                                                 "--json"])
        e = json.loads(text)
        missing = ba.validate_evaluation(e)
        if missing:
            raise ba.CaseError(f"{step.name}: evaluate JSON lacks {', '.join(missing)}")
        c = ba.find_class(e, ba.matching_class_bound(SPACING_M))
        out[label] = {"h80": c["horizontal_m"]["p80"] if c else float("nan"),
                      "v80": c["vertical_m"]["p80"] if c else float("nan"),
                      "class_points": c["points"] if c else 0,
                      "all_h80": e["horizontal_m"]["p80"], "all_v80": e["vertical_m"]["p80"],
                      "all_hmax": e["horizontal_m"]["max"], "used": e["used_markers"], "process_s": ps}
        ba.log(f"[{step.name}] {label} calibration: H80 {out[label]['h80']:.3f} m, V80 {out[label]['v80']:.3f} m")
    return out


def stand_tables(results: list[dict[str, Any]]) -> str:
    rows = []
    for errors in ("large", "nominal"):
        rs = [r for r in results if r["errors"] == errors]
        if not rs:
            continue
        for triad in ("gyro", "accel"):
            for group in GROUPS:
                ps = [p for r in rs for p in r["params"] if p["triad"] == triad and p["group"] == group]
                if not ps:
                    continue
                worst = max(ps, key=lambda p: p["z"])
                unit = {"bias": "deg/h" if triad == "gyro" else "µg", "scale": "ppm", "misalignment": "arcsec"}[group]
                k = {"bias": (1 / 4.8481368110953599e-6 if triad == "gyro" else 1e6 / 9.80665),
                     "scale": 1e6, "misalignment": 206264.80624709636}[group]
                rows.append([
                    errors, f"{triad} {group}", f"{len(rs)} × {len(ps) // len(rs)}",
                    f"{sum(p['ten_pct_or_2s'] for p in ps)}/{len(ps)}",
                    f"{sum(p['z'] <= 2 for p in ps)}/{len(ps)} ({100 * sum(p['z'] <= 2 for p in ps) / len(ps):.0f} %)",
                    f"{statistics.median(abs(p['injected']) for p in ps) * k:.3g} {unit}",
                    f"{statistics.median(abs(p['error']) for p in ps) * k:.3g} {unit}",
                    f"{statistics.median(p['sigma'] for p in ps) * k:.3g} {unit}",
                    f"{statistics.median(p['z'] for p in ps):.2f}",
                    f"{worst['z']:.2f}",
                ])
    header = ["errors", "parameters", "seeds × params", "within 10 % or 2σ", "within 2σ",
              "median |injected|", "median |error|", "median σ", "median |error|/σ", "max |error|/σ"]
    fits = []
    for errors in ("large", "nominal"):
        rs = [r for r in results if r["errors"] == errors]
        if rs:
            fits.append([errors, str(len(rs)),
                         ba.spread([r["fit"]["accel_chi2_dof"] for r in rs], ba.fmt_ratio),
                         ba.spread([r["fit"]["gyro_segment_chi2_dof"] for r in rs], ba.fmt_ratio),
                         ba.spread([r["fit"]["gyro_pause_chi2_dof"] for r in rs], ba.fmt_ratio),
                         ba.spread([r["calibrate_s"] for r in rs], ba.fmt_s)])
    fit_header = ["errors", "seeds", "accel χ²/dof", "gyro rotations χ²/dof", "gyro pauses χ²/dof", "calibrate s"]
    return (ba.markdown_table(header, rows) + "\n\nA-posteriori variance factors (the covariance is "
            "scaled by them when above 1):\n\n" + ba.markdown_table(fit_header, fits))


def nav_table(results: list[dict[str, Any]]) -> str:
    header = ["IMU (large errors)", "seeds", "H80 m (class ≤1100)", "V80 m (class ≤1100)",
              "all H80 m", "all V80 m", "all H max m", "markers used", "process s",
              "target H80/V80", "met?"]
    rows = []
    for label in ("without", "with"):
        rs = [r[label] for r in results]
        # NaN: no interval between two used markers falls in the class (markers rejected).
        h80, v80 = [r["h80"] for r in rs if r["h80"] == r["h80"]], [r["v80"] for r in rs if r["v80"] == r["v80"]]
        none = len(rs) - len(h80)
        met = (none == 0 and statistics.median(h80) <= TARGET_M and statistics.median(v80) <= TARGET_M)
        note = f" ({none} seed(s) with no interval in the class)" if none else ""
        rows.append([f"{label} calibration", str(len(rs)), ba.spread(h80, ba.fmt_m) + note, ba.spread(v80, ba.fmt_m),
                     ba.spread([r["all_h80"] for r in rs], ba.fmt_m), ba.spread([r["all_v80"] for r in rs], ba.fmt_m),
                     ba.spread([r["all_hmax"] for r in rs], ba.fmt_m),
                     ba.spread([float(r["used"]) for r in rs], lambda x: f"{x:g}"),
                     ba.spread([r["process_s"] for r in rs], ba.fmt_s), ba.fmt_m(TARGET_M),
                     "yes" if met else "no"])
    return ba.markdown_table(header, rows)


def main(argv: Sequence[str]) -> int:
    args = parse_args(argv)
    args.work = args.work.resolve()
    try:
        with concurrent.futures.ThreadPoolExecutor(args.jobs) as pool:
            stands = list(pool.map(lambda c: stand_case(args, *c),
                                   [(e, n) for e in ("large", "nominal") for n in args.seeds]))
            navs = list(pool.map(lambda n: nav_case(args, n), args.nav_seeds))
    except ba.CaseError as e:
        print(f"bench_calibrate: {e}", file=sys.stderr)
        return 1
    command = shlex.join(["python3", "tools/bench_calibrate.py", *argv])
    body = "\n".join([
        "## Stand calibration (issue 5, tools/bench_calibrate.py)",
        "",
        f"- command: `{command}`",
        f"- date: {datetime.datetime.now(datetime.timezone.utc).date().isoformat()}",
        f"- machine: {os.cpu_count()} CPUs, {ba.cpu_model()} (shared)",
        f"- pignav: {ba.capture([args.pignav, '--version'])}, commit {ba.git_commit()}",
        f"- stand runs: `simulate --stand` (3 cycles × 12 rotations, 30 min warm-up, 200 Hz), seeds "
        f"{','.join(map(str, args.seeds))}; navigation: {args.length_km:g} km, markers every "
        f"{SPACING_M:g} m, `--imu-errors large`, seeds {','.join(map(str, args.nav_seeds))}, "
        f"`process --aiding full`, {args.jobs} in parallel",
        "",
        "Estimates against the injected errors (errors.json `expected_*`: the injected model in the "
        "calibration frame). 21 parameters per run: 3 + 3 + 6 gyro, 3 + 3 + 3 accelerometer (the other "
        "three accelerometer misalignments are 0 by the frame convention).",
        "",
        stand_tables(stands),
        "",
        "Navigation from the large-error IMU, processed without and with the calibration of its own "
        "stand run (same seed): points between used markers in the 1000 m class, and all points.",
        "",
        nav_table(navs),
    ]) + "\n"
    sys.stdout.write(body)
    if args.write_benchmarks:
        ba.write_section(args.write_benchmarks, body, *SECTION)
        ba.log(f"wrote the bench_calibrate section of {args.write_benchmarks}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
