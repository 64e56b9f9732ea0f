#!/usr/bin/env python3
"""Launch-trap alignment benchmark (issue 4): simulate short runs, align, compare with truth.

    python3 tools/bench_align.py [--seeds 1-20] [--work DIR] [--pignav PATH]
        [--truth-attitude PATH] [--jobs 2] [--write-benchmarks BENCHMARKS.md]

Per seed N, four simulated runs of --length-km 0.3 (the launch trap plus a
little travel), each ``pignav simulate --length-km 0.3 --seed N
--truth-rate-hz 10 -q --force -o DIR [variant]`` then ``pignav align
DIR/run.mcap --markers DIR/markers.csv --json`` (the run files are deleted
afterwards, the JSON and errors.json kept):

  * ``default``: the default trap (warm-up 900 s, vibration 480 s, quiet 900 s);
  * ``novib``: ``--warmup-s 1380 --vibration-s 0``: the same timeline and
    sensor noise without the vibration;
  * ``x10``: ``--imu-error-scale 10``: an IMU ten times worse than its class;
  * ``short``: ``--quiet-s 60`` (seeds 1-3 only): no quiet interval of 2 min.

Truth: DIR/errors.json (timeline, drawn gyro and accelerometer errors) and the
mean /truth/nav attitude over the alignment window, printed by ``cargo run
--release --example truth_attitude -- TRUTH.mcap T0 T1`` (--truth-attitude).

Checks (issue 4 "Done when"): detected quiet start within 30 s of the truth
(max(warm-up end, vibration end)); roll and pitch of the fine alignment within
0.01 deg of truth, and how much of that error the drawn accelerometer bias
explains (at rest a horizontal accelerometer bias b tilts the levelling by
b/g, unobservable without rotation); the drift estimates from the latitude
(nu_U cos(lat) - nu_N sin(lat)), the Earth's axis and the heading (nu_E,
against the truth heading and against the launch-marker azimuth) against the
drawn gyro bias + its Gauss-Markov state at power-on, rotated by the truth
attitude, within max(30 %, 0.02 deg/h); the verdicts of the nominal and the
x10 IMU; the attitude with the vibration present vs removed within 0.01 deg;
the fallback of the short runs.

Exit status: 0 when every run completed (missed criteria are reported, not
failed), 1 when a command failed, 2 on bad arguments.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import math
import shlex
import statistics
import subprocess
import sys
import datetime
import os
from pathlib import Path
from typing import Any, Sequence

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_accuracy import (  # noqa: E402  (the shared report plumbing)
    capture, cpu_model, default_pignav, default_target_dir, git_commit, log, markdown_table,
    write_section,
)

SECTION_BEGIN = "<!-- bench_align:begin -->"
SECTION_END = "<!-- bench_align:end -->"
DEG_H = math.pi / 180.0 / 3600.0
OMEGA_IE = 7.292115e-5
G0 = 9.80665
VARIANTS = {
    "default": [],
    "novib": ["--warmup-s", "1380", "--vibration-s", "0"],
    "x10": ["--imu-error-scale", "10"],
    "short": ["--quiet-s", "60"],
}


def parse_seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out.extend(range(int(a), int(b or a) + 1))
    return out


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seeds", type=parse_seeds, default=parse_seeds("1-20"))
    p.add_argument("--short-seeds", type=parse_seeds, default=parse_seeds("1-3"))
    p.add_argument("--work", type=Path, default=Path("/tmp/bench_align"))
    p.add_argument("--pignav", default=default_pignav())
    p.add_argument("--truth-attitude", default=str(default_target_dir() / "release" / "examples" / "truth_attitude"))
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--write-benchmarks", type=Path)
    return p.parse_args(argv)


def run(cmd: list[str]) -> str:
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"command failed ({proc.returncode}): {shlex.join(cmd)}\n{proc.stderr[-2000:]}")
    return proc.stdout


def run_case(args: argparse.Namespace, seed: int, variant: str) -> dict[str, Any]:
    d = args.work / f"{variant}_n{seed}"
    result = d / "result.json"
    sim = ["simulate", "--length-km", "0.3", "--seed", str(seed), "--truth-rate-hz", "10", *VARIANTS[variant]]
    if result.exists():
        cached = json.loads(result.read_text())
        if cached.get("simulate") == sim:
            log(f"[{variant} n{seed}] reusing {result}")
            return cached
    d.mkdir(parents=True, exist_ok=True)
    run([args.pignav, *sim, "-q", "--force", "-o", str(d)])
    proc = subprocess.run([args.pignav, "align", str(d / "run.mcap"), "--markers", str(d / "markers.csv"), "--json"],
                          capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"align failed on {d}: {proc.stderr[-2000:]}")
    align = json.loads(proc.stdout)
    a = align["alignment"]
    t0, t1 = a["window_start_ns"] * 1e-9, a["window_end_ns"] * 1e-9
    truth = json.loads(run([args.truth_attitude, str(d / "truth.mcap"), f"{t0}", f"{t1}"]))
    errors = json.loads((d / "errors.json").read_text())
    out = {"simulate": sim, "seed": seed, "variant": variant, "align": align, "align_stderr": proc.stderr,
           "truth": truth, "errors": {k: errors[k] for k in ("launch", "gyro", "accel", "initial_heading_deg")}}
    result.write_text(json.dumps(out) + "\n")
    for name in ("run.mcap", "truth.mcap"):
        (d / name).unlink(missing_ok=True)
    log(f"[{variant} n{seed}] done")
    return out


def dcm_from_euler(h: float, p: float, r: float) -> list[list[float]]:
    """Body-to-ENU DCM, as earth::attitude::dcm_from_euler (rad)."""
    sh, ch, sp, cp, sr, cr = math.sin(h), math.cos(h), math.sin(p), math.cos(p), math.sin(r), math.cos(r)
    x = [sh * cp, ch * cp, sp]
    y0 = [-ch, sh, 0.0]
    z0 = [-sp * sh, -sp * ch, cp]
    y = [y0[i] * cr + z0[i] * sr for i in range(3)]
    z = [-y0[i] * sr + z0[i] * cr for i in range(3)]
    return [[x[i], y[i], z[i]] for i in range(3)]


def mul(c: list[list[float]], v: list[float]) -> list[float]:
    return [sum(c[i][j] * v[j] for j in range(3)) for i in range(3)]


def wrap180(x: float) -> float:
    return (x + 180.0) % 360.0 - 180.0


def analyse(c: dict[str, Any]) -> dict[str, Any]:
    """Errors of one case against its truth."""
    a = c["align"]["alignment"]
    t, e = c["truth"], c["errors"]
    lat = a["gyrocompass_latitude_rad"] - math.radians(a["diagnostics"]["latitude_error_deg"])
    h, p, r = (math.radians(t[k]) for k in ("heading_deg", "pitch_deg", "roll_deg"))
    cbn = dcm_from_euler(h, p, r)
    ctb = [[cbn[j][i] for j in range(3)] for i in range(3)]
    # Drawn gyro drift: constant bias + GM state at power-on, in ENU.
    g = e["gyro"]
    nu_b = [g["bias"][i] + g["gm_initial"][i] for i in range(3)]
    nu = mul(cbn, nu_b)
    sl, cl = math.sin(lat), math.cos(lat)
    true_perp = (nu[2] * cl - nu[1] * sl) / DEG_H
    true_axis = (nu[1] * cl + nu[2] * sl) / DEG_H
    true_east = nu[0] / DEG_H
    d = a["diagnostics"]
    east_truth_heading = -math.radians(wrap180(math.degrees(a["gyrocompass_heading_rad"]) - t["heading_deg"])) \
        * OMEGA_IE * cl / DEG_H
    # Tilt the drawn accelerometer errors explain: levelling the measured mean
    # f~ = (I + S + M) f + b (f = C^T (0, 0, g) at rest) instead of f.
    acc = e["accel"]
    f_b = mul(ctb, [0.0, 0.0, G0])
    m = [[(1.0 if i == j else 0.0) + (acc["scale"][i] if i == j else acc["misalignment"][i][j]) for j in range(3)]
         for i in range(3)]
    fm = [x + acc["bias"][i] + acc["gm_initial"][i] for i, x in enumerate(mul(m, f_b))]
    roll_pred = wrap180(math.degrees(math.atan2(fm[1], fm[2])) - t["roll_deg"])
    pitch_pred = math.degrees(math.atan2(fm[0], math.hypot(fm[1], fm[2]))) - t["pitch_deg"]
    lim = lambda truth: max(0.3 * abs(truth), 0.02)  # noqa: E731
    q = a["phases"]
    tl = e["launch"]
    true_quiet = max(tl["warmup_end_ns"], tl["vibration_end_ns"]) * 1e-9 if c["variant"] != "novib" else None
    return {
        "quiet_start_err_s": (q["quiet_start_ns"] * 1e-9 - true_quiet) if true_quiet is not None else None,
        "fallback": not q["quiet_ends_at_departure"],
        "warned": "no quiet interval" in c["align_stderr"],
        "roll_err_deg": wrap180(math.degrees(a["roll_rad"]) - t["roll_deg"]),
        "pitch_err_deg": math.degrees(a["pitch_rad"]) - t["pitch_deg"],
        "level_roll_err_deg": wrap180(math.degrees(a["coarse_roll_rad"]) - t["roll_deg"]),
        "level_pitch_err_deg": math.degrees(a["coarse_pitch_rad"]) - t["pitch_deg"],
        "roll_pred_deg": roll_pred,
        "pitch_pred_deg": pitch_pred,
        "roll_deg": math.degrees(a["roll_rad"]), "pitch_deg": math.degrees(a["pitch_rad"]),
        "perp_ok": abs(d["drift_latitude_deg_h"]["value"] - true_perp) <= lim(true_perp),
        "axis_ok": abs(d["drift_axis_deg_h"]["value"] - true_axis) <= lim(true_axis),
        "east_truth_ok": abs(east_truth_heading - true_east) <= lim(true_east),
        "east_marker_ok": abs(d["drift_east_deg_h"]["value"] - true_east) <= lim(true_east),
        "perp_err": d["drift_latitude_deg_h"]["value"] - true_perp,
        "axis_err": d["drift_axis_deg_h"]["value"] - true_axis,
        "east_truth_err": east_truth_heading - true_east,
        "east_marker_err": d["drift_east_deg_h"]["value"] - true_east,
        "gc_heading_err_deg": wrap180(math.degrees(a["gyrocompass_heading_rad"]) - t["heading_deg"]),
        "marker_heading_err_deg": wrap180(math.degrees(a["heading_rad"]) - t["heading_deg"]),
        "verdict": d["verdict"],
        "chi2": d["chi2"],
    }


def med(xs: list[float]) -> str:
    xs = [x for x in xs if x is not None]
    return f"{statistics.median(xs):.4f}" if xs else "-"


def mx(xs: list[float]) -> str:
    xs = [abs(x) for x in xs if x is not None]
    return f"{max(xs):.4f}" if xs else "-"


def count(xs: list[bool]) -> str:
    return f"{sum(1 for x in xs if x)}/{len(xs)}"


def report(argv: Sequence[str], args: argparse.Namespace, res: dict[tuple[str, int], dict[str, Any]]) -> str:
    by = lambda v: [res[k] for k in sorted(res) if k[0] == v]  # noqa: E731
    dflt, novib, x10, short = by("default"), by("novib"), by("x10"), by("short")
    vib_diff = []
    for s in args.seeds:
        if ("default", s) in res and ("novib", s) in res:
            a, b = res[("default", s)], res[("novib", s)]
            vib_diff.append(max(abs(wrap180(a["roll_deg"] - b["roll_deg"])), abs(a["pitch_deg"] - b["pitch_deg"])))
    tilt = [abs(x) for r in dflt for x in (r["roll_err_deg"], r["pitch_err_deg"])]
    resid = [abs(r[f"{k}_err_deg"] - r[f"{k}_pred_deg"]) for r in dflt for k in ("roll", "pitch")]
    lresid = [abs(r[f"level_{k}_err_deg"] - r[f"{k}_pred_deg"]) for r in dflt for k in ("roll", "pitch")]
    lev = [abs(x) for r in dflt for x in (r["level_roll_err_deg"], r["level_pitch_err_deg"])]
    rows = [
        ["quiet start - truth, s (default trap)", f"median {med([r['quiet_start_err_s'] for r in dflt])}, "
         f"max {mx([r['quiet_start_err_s'] for r in dflt])}",
         count([abs(r["quiet_start_err_s"]) <= 30 for r in dflt]) + " within 30 s"],
        ["short quiet (60 s): fallback reported", count([r["fallback"] and r["warned"] for r in short]) + " fell back with a warning", ""],
        ["fine roll/pitch - truth, deg", f"median {statistics.median(tilt):.4f}, max {max(tilt):.4f}",
         f"{sum(1 for x in tilt if x <= 0.01)}/{len(tilt)} within 0.01 deg"],
        ["levelling (mean f) roll/pitch - truth, deg", f"median {statistics.median(lev):.4f}, max {max(lev):.4f}",
         f"{sum(1 for x in lev if x <= 0.01)}/{len(lev)} within 0.01 deg"],
        ["fine roll/pitch error minus the tilt the drawn accelerometer errors explain, deg",
         f"median {statistics.median(resid):.5f}, max {max(resid):.5f}", "(the part an alignment at rest can remove)"],
        ["levelling error minus the same, deg",
         f"median {statistics.median(lresid):.5f}, max {max(lresid):.5f}", ""],
        ["drift from latitude - drawn, deg/h", f"median |.| {med([abs(r['perp_err']) for r in dflt])}, "
         f"max {mx([r['perp_err'] for r in dflt])}", count([r["perp_ok"] for r in dflt]) + " within max(30 %, 0.02)"],
        ["drift along the Earth's axis - drawn, deg/h", f"median |.| {med([abs(r['axis_err']) for r in dflt])}, "
         f"max {mx([r['axis_err'] for r in dflt])}", count([r["axis_ok"] for r in dflt]) + " within max(30 %, 0.02)"],
        ["east drift from heading vs truth heading - drawn, deg/h",
         f"median |.| {med([abs(r['east_truth_err']) for r in dflt])}, max {mx([r['east_truth_err'] for r in dflt])}",
         count([r["east_truth_ok"] for r in dflt]) + " within max(30 %, 0.02)"],
        ["east drift from heading vs launch markers - drawn, deg/h",
         f"median |.| {med([abs(r['east_marker_err']) for r in dflt])}, max {mx([r['east_marker_err'] for r in dflt])}",
         count([r["east_marker_ok"] for r in dflt]) + " within max(30 %, 0.02)"],
        ["gyrocompass heading - truth, deg", f"median |.| {med([abs(r['gc_heading_err_deg']) for r in dflt])}, "
         f"max {mx([r['gc_heading_err_deg'] for r in dflt])}", ""],
        ["launch-marker heading - truth, deg", f"median |.| {med([abs(r['marker_heading_err_deg']) for r in dflt])}, "
         f"max {mx([r['marker_heading_err_deg'] for r in dflt])}", ""],
        ["nominal IMU verdict", ", ".join(f"{v} {sum(1 for r in dflt if r['verdict'] == v)}"
                                          for v in ("consistent", "suspicious", "out_of_class")),
         count([r["verdict"] != "out_of_class" for r in dflt]) + " not out of class"],
        ["10x IMU verdict", ", ".join(f"{v} {sum(1 for r in x10 if r['verdict'] == v)}"
                                      for v in ("consistent", "suspicious", "out_of_class")),
         count([r["verdict"] == "out_of_class" for r in x10]) + " out of class"],
        ["vibration present vs removed: max roll/pitch difference, deg",
         f"median {statistics.median(vib_diff):.5f}, max {max(vib_diff):.5f}" if vib_diff else "-",
         f"{sum(1 for x in vib_diff if x <= 0.01)}/{len(vib_diff)} within 0.01 deg"],
    ]
    command = shlex.join(["python3", "tools/bench_align.py", *argv])
    lines = [
        "## Launch-trap alignment and express diagnostics (tools/bench_align.py)",
        "",
        f"- command: `{command}`",
        f"- date: {datetime.datetime.now(datetime.timezone.utc).date().isoformat()}",
        f"- machine: {os.cpu_count()} CPUs (shared), {cpu_model()}",
        f"- pignav: {capture([args.pignav, '--version'])}, commit {git_commit()}",
        f"- runs: 0.3 km, seeds {args.seeds[0]}-{args.seeds[-1]} (default, novib, x10), "
        f"{args.short_seeds[0]}-{args.short_seeds[-1]} (short); truth = errors.json + mean /truth/nav attitude "
        "over the alignment window",
        "",
        markdown_table(["quantity", "over the seeds", "criterion"], rows),
    ]
    return "\n".join(lines) + "\n"




def main(argv: Sequence[str]) -> int:
    args = parse_args(argv)
    args.work = args.work.resolve()
    jobs = [(v, s) for s in args.seeds for v in ("default", "novib", "x10")]
    jobs += [("short", s) for s in args.short_seeds]
    raw: dict[tuple[str, int], dict[str, Any]] = {}
    try:
        with concurrent.futures.ThreadPoolExecutor(max_workers=args.jobs) as ex:
            futs = {ex.submit(run_case, args, s, v): (v, s) for v, s in jobs}
            for f in concurrent.futures.as_completed(futs):
                raw[futs[f]] = f.result()
    except RuntimeError as e:
        print(f"bench_align: {e}", file=sys.stderr)
        return 1
    res = {k: analyse(v) for k, v in raw.items()}
    for k in sorted(res):
        log(f"{k}: {json.dumps(res[k])}")
    body = report(argv, args, res)
    sys.stdout.write(body)
    if args.write_benchmarks:
        write_section(args.write_benchmarks, body, SECTION_BEGIN, SECTION_END)
        log(f"wrote the bench_align section of {args.write_benchmarks}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
