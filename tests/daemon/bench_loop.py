#!/usr/bin/python3
"""bench_loop: the closed loop's latency from a reference sample's arrival to its write leaving
for the devices (loop.status.latency over the last 1024 corrected samples), in two facilities:

  1. the built-in simulated facility (sim.json, its reference at 100 Hz);
  2. coil-sim serving the three sources over Modbus TCP and the reference as a TCP line stream.

Usage: bench_loop.py COILD COIL_SIM [SECONDS]   (default 20 s of closed loop per case)
"""
import json
import os
import subprocess
import sys
import tempfile
import time

from bench_core import coil_sim_sources, start_coild, stop_all, wait_port
# coild_test_support before coild_client: it puts python/ (the package) on sys.path.
from coild_test_support import free_port, strip_comments
from coild_client import Client  # noqa: E402


def closed_loop_latency(port, seconds):
    with Client(port=port, timeout=60) as c:
        c.control_acquire()
        c.field_set([20000.0, -10000.0, 40000.0], wait=True, timeout_s=60)
        c.loop_set("closed")
        time.sleep(seconds)
        st = c.loop_status()
    if st.state != "running":
        raise RuntimeError(f"the loop is {st.state} ({st.reason})")
    lat = st.latency
    return lat["samples"], lat["p50_s"] * 1e6, lat["p99_s"] * 1e6, lat["max_s"] * 1e6


def main():
    coild, coil_sim = sys.argv[1], sys.argv[2]
    seconds = float(sys.argv[3]) if len(sys.argv) > 3 else 20.0
    here = os.path.dirname(os.path.abspath(__file__))
    tmp = tempfile.mkdtemp(prefix="bench-loop-")
    procs = []
    rows = []
    try:
        with open(os.path.join(here, "../../config/sim.json")) as f:
            sim = json.loads(strip_comments(f.read()))
        proc, port = start_coild(coild, sim, tmp, "sim")
        procs.append(proc)
        rows.append(("simulated facility", closed_loop_latency(port, seconds)))
        proc.terminate()
        proc.wait()

        mb = json.loads(json.dumps(sim))
        ports = [free_port() for _ in range(3)]
        stream = free_port()
        mb["current_sources"] = coil_sim_sources(ports)
        reference = next(m for m in mb["magnetometers"] if m["name"] == "reference")
        mb["magnetometers"] = [{"name": "reference", "driver": "stream-tcp", "role": "reference",
                                "host": "127.0.0.1", "port": stream, "separator": ",",
                                "columns": {"x": 0, "y": 1, "z": 2, "temperature": 3},
                                "calibration": reference["calibration"]}]
        del mb["simulation"]["magnetometers"]["dut"]
        path = os.path.join(tmp, "coil-sim.json")
        with open(path, "w") as f:
            json.dump(mb, f)
        procs.append(subprocess.Popen([coil_sim, "--config", path], stdout=subprocess.DEVNULL,
                                      stderr=subprocess.DEVNULL))
        for p in ports + [stream]:
            wait_port(p, procs[-1])
        proc, port = start_coild(coild, mb, tmp, "modbus")
        procs.append(proc)
        rows.append(("coil-sim: Modbus TCP x3, reference as a TCP stream", closed_loop_latency(port, seconds)))

        print(f"closed-loop latency, sample arrival to write leaving, after {seconds:g} s closed")
        print("| facility | samples | p50 (µs) | p99 (µs) | max (µs) |")
        print("|---|---|---|---|---|")
        for name, (n, p50, p99, worst) in rows:
            print(f"| {name} | {n} | {p50:.1f} | {p99:.1f} | {worst:.1f} |")
    finally:
        stop_all(procs, tmp)


if __name__ == "__main__":
    main()
