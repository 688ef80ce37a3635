#!/usr/bin/python3
"""bench_profile: how well coild keeps a profile's schedule, against the machine's timer floor.

For each case a profile of a slow circle is played in real time and profile.result gives every
point's t_applied − t_scheduled (from the steady clock, the instant the set-point left for the
devices). Reported: p50/p99 of |error|, and the drift: the error of the last tenth of the
points minus that of the first tenth, medians (a schedule that accumulated sleeps would drift by
their sum). The floor is timer_floor.c: a bare clock_nanosleep loop to absolute deadlines, same rate,
same run.

  1. simulated facility, 100 Hz;
  2. simulated facility, 1 kHz;
  3. coil-sim over Modbus TCP (three sources), 100 Hz.

Usage: bench_profile.py COILD COIL_SIM [SECONDS [CASES]]   (default 60 s per case; CASES a
comma-separated subset of sim100, sim1k, modbus100; the issue's target is for 600 s of sim100:
10 min of playback)
"""
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time

from bench_core import coil_sim_sources, start_coild, stop_all, wait_port
# coild_test_support before coild_client: it puts python/ (the package) on sys.path.
from coild_test_support import free_port, strip_comments
from coild_client import Client  # noqa: E402


def circle_csv(hz, seconds):
    # 2000 nT turning once a minute about (10, 0, -5) µT: well inside the slew limit at 1 kHz.
    lines = []
    for k in range(int(hz * seconds) + 1):
        t = k / hz
        phase = 2 * math.pi * t / 60.0
        lines.append(f"{t!r},{10000 + 2000 * math.cos(phase)!r},{2000 * math.sin(phase)!r},-5000.0\n")
    return lines


def play(port, hz, seconds):
    with Client(port=port, timeout=60) as c:
        lines = circle_csv(hz, seconds)
        chunk = 1000
        pid = c.profile_load(csv="".join(lines[:chunk]), sealed=len(lines) <= chunk).profile_id
        for i in range(chunk, len(lines), chunk):
            c.profile_append(pid, csv="".join(lines[i:i + chunk]))
        if len(lines) > chunk:
            c.profile_seal(pid)
        c.control_acquire()
        c.profile_play(pid)
        while c.profile_status().state == "playing":
            time.sleep(0.5)
        errors = []
        while len(errors) < len(lines):
            page = c.profile_result(pid, from_=len(errors), count=20000).records
            if not page:
                break
            errors += [r["t_applied_s"] - r["t_scheduled_s"] for r in page]
    if len(errors) != len(lines):
        raise RuntimeError(f"{len(errors)} records for {len(lines)} points")
    tenth = max(1, len(errors) // 10)
    drift = statistics.median(errors[-tenth:]) - statistics.median(errors[:tenth])
    lags = sorted(abs(e) for e in errors)
    return lags[len(lags) // 2] * 1e6, lags[int(0.99 * len(lags))] * 1e6, drift * 1e6, len(errors)


def floor(tool, hz, seconds):
    p50, p99 = (float(x) for x in subprocess.check_output([tool, str(hz), str(min(seconds, 60))], text=True).split())
    return p50, p99


def print_rows(seconds, rows):
    print(f"profile playback, {seconds:g} s per case")
    print("| case | points | coild |error| p50 / p99 (µs) | drift (µs) | timer floor p50 / p99 (µs) |")
    print("|---|---|---|---|---|")
    for name, (p50, p99, drift, n), (f50, f99) in rows:
        print(f"| {name} | {n} | {p50:.1f} / {p99:.1f} | {drift:+.1f} | {f50:.1f} / {f99:.1f} |")


def main():
    coild, coil_sim = sys.argv[1], sys.argv[2]
    seconds = float(sys.argv[3]) if len(sys.argv) > 3 else 60.0
    cases = sys.argv[4].split(",") if len(sys.argv) > 4 else ["sim100", "sim1k", "modbus100"]
    here = os.path.dirname(os.path.abspath(__file__))
    tmp = tempfile.mkdtemp(prefix="bench-profile-")
    procs = []
    rows = []
    try:
        tool = os.path.join(tmp, "timer_floor")
        subprocess.check_call(["gcc", "-O2", "-o", tool, os.path.join(here, "timer_floor.c")])
        with open(os.path.join(here, "../../config/sim.json")) as f:
            sim = json.loads(strip_comments(f.read()))
        for case, hz in (("sim100", 100), ("sim1k", 1000)):
            if case not in cases:
                continue
            proc, port = start_coild(coild, sim, tmp, f"sim-{hz}")
            procs.append(proc)
            rows.append((f"simulated, {hz} Hz", play(port, hz, seconds), floor(tool, hz, seconds)))
            proc.terminate()
            proc.wait()
        if "modbus100" not in cases:
            return print_rows(seconds, rows)
        # coil-sim serving the three sources over Modbus TCP.
        mb = json.loads(json.dumps(sim))
        ports = [free_port() for _ in range(3)]
        mb["current_sources"] = coil_sim_sources(ports)
        del mb["control"]["loop"]  # on a reference this facility does not have
        mb["magnetometers"] = []
        mb["simulation"]["magnetometers"] = {}
        path = os.path.join(tmp, "coil-sim.json")
        with open(path, "w") as f:
            json.dump(mb, f)
        procs.append(subprocess.Popen([coil_sim, "--config", path], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        for p in ports:
            wait_port(p, procs[-1])
        proc, port = start_coild(coild, mb, tmp, "modbus")
        procs.append(proc)
        rows.append(("coil-sim Modbus TCP x3, 100 Hz", play(port, 100, seconds), floor(tool, 100, seconds)))
        print_rows(seconds, rows)
    finally:
        stop_all(procs, tmp)


if __name__ == "__main__":
    main()
