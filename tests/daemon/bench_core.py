#!/usr/bin/python3
"""bench_core: coild's control core against the floors of ../shared/bench, in one run.

  1. field.set with wait through three Modbus TCP sources (three `fastmodbus` servers), slew and
     compliance unlimited, with and without `pipeline`, against `mbfloor`: bare libmodbus writing
     and reading back the same three set-points one after another, against the same servers,
     taking turns with coild in rounds; then the same with servers that hold each reply 2 ms, as
     a device's own turnaround (three devices in parallel: the limit is 1/3 of the floor);
  2. field.set without wait on the simulated facility against `rpcbench`'s bare C echo;
  3. CPU of coild holding a field with no client, over 10 s.

Usage: bench_core.py COILD SHARED_BENCH_DIR   (prints a table; exits 1 if a peer fails)
"""
import json
import os
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import time

from coild_test_support import free_port, strip_comments

ROUNDS = 5000
CHUNKS = 5
TURNAROUND_US = 2000
ROUNDS_WITH_TURNAROUND = 500


def build_floors(src, out):
    modbus = subprocess.check_output(["pkg-config", "--cflags", "--libs", "libmodbus"], text=True).split()
    for name, extra in (("rpcbench", ["-lpthread"]), ("fastmodbus", modbus), ("mbfloor", modbus)):
        subprocess.check_call(["gcc", "-O2", "-o", os.path.join(out, name), os.path.join(src, name + ".c")] + extra)


def wait_port(port, proc, timeout=20.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"{proc.args[0]} exited with {proc.returncode}")
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                return
        except OSError:
            time.sleep(0.05)
    raise RuntimeError(f"nothing listens on {port}")


def start_coild(coild, config, tmp, name):
    port = free_port()
    config = dict(config)
    config["api"] = {"listen": f"127.0.0.1:{port}", "max_clients": 16}
    config["data_dir"] = os.path.join(tmp, name + "-data")
    path = os.path.join(tmp, name + ".json")
    with open(path, "w") as f:
        json.dump(config, f)
    proc = subprocess.Popen([coild, "--config", path], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wait_port(port, proc)
    return proc, port


def stop_all(procs, tmp):
    """Terminates what still runs of `procs` and removes the scratch directory."""
    for p in procs:
        if p.poll() is None:
            p.terminate()
            p.wait()
    shutil.rmtree(tmp, ignore_errors=True)


def coil_sim_sources(ports):
    """current_sources for sim.json's three axes on Modbus TCP, as coil-sim serves them."""
    f32 = {"table": "holding", "address": 0, "type": "float32", "word_order": "big"}
    return [{"name": f"psu-{a}", "axis": a, "driver": "modbus-tcp", "host": "127.0.0.1", "port": p, "unit": 1,
             "response_timeout_s": 0.2, "setpoint": f32, "readback": f32,
             "measured": {"table": "input", "address": 0, "type": "float32", "word_order": "big"},
             "output": {"table": "coil", "address": 0}}
            for a, p in zip("xyz", ports)]


def check_reply(port, request):
    """One `request` after control.acquire must succeed: a bench of error replies measures nothing."""
    with socket.create_connection(("127.0.0.1", port)) as s:
        f = s.makefile("rwb")
        f.readline()  # hello
        for r in ({"jsonrpc": "2.0", "id": 0, "method": "control.acquire"}, request):
            f.write((json.dumps(r) + "\n").encode())
            f.flush()
            reply = json.loads(f.readline())
            if "error" in reply:
                raise RuntimeError(f"{r['method']}: {reply['error']['message']}")


def rpcbench(tool, port, request, rounds=ROUNDS):
    setup = json.dumps({"jsonrpc": "2.0", "id": 0, "method": "control.acquire"})
    out = subprocess.check_output([tool, str(port), str(rounds), setup, json.dumps(request)], text=True)
    d50, d99, e50, e99, rate = (float(x) for x in out.split())
    return d50, d99, e50, e99, rate


def cpu_seconds(pid):
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def main():
    coild, shared = sys.argv[1], sys.argv[2]
    tmp = tempfile.mkdtemp(prefix="bench-core-")
    procs = []
    try:
        build_floors(shared, tmp)
        with open(os.path.join(os.path.dirname(os.path.abspath(__file__)), "../../config/sim.json")) as f:
            sim = json.loads(strip_comments(f.read()))
        # Slew and compliance unlimited: every field.set is one step (no compliance key = none).
        sim["coil"]["limits"].update({"slew_A_per_s": 0.0, "inductance_H": 0.0})
        sim["coil"]["limits"].pop("compliance_V")
        sim["simulation"]["coil_time_constant_s"] = 0.0

        # 1. Three Modbus TCP sources, answering at once and then after a turnaround.
        def modbus_run(delay_us, rounds):
            ports = [free_port() for _ in range(3)]
            servers = []
            for p in ports:
                servers.append(subprocess.Popen([os.path.join(tmp, "fastmodbus"), str(p), str(delay_us)]))
                procs.append(servers[-1])
                wait_port(p, servers[-1])
            modbus = json.loads(json.dumps(sim))
            # Registers of coild's own: mbfloor's float32 at 100 (libmodbus's ABCD is another byte
            # order) reads as -3e6 A, which coild rightly refuses to adopt (a device fault).
            modbus["current_sources"] = [
                {"name": f"psu-{axis}", "driver": "modbus-tcp", "host": "127.0.0.1", "port": p, "unit": i + 1,
                 "response_timeout_s": 0.5,
                 "channels": [{"axis": axis,
                               "setpoint": {"table": "holding", "address": 110, "type": "float32"},
                               "readback": {"table": "input", "address": 110, "type": "float32"}}]}
                for i, (axis, p) in enumerate(zip("xyz", ports))]
            # fastmodbus serves one client after another. The machine drifts over a run, so the
            # floor and coild (one transaction at a time, then pipelined) take turns in CHUNKS
            # rounds; each ratio is the median over the rounds of coild's p50 over the floor's in
            # the same round.
            chunk = rounds // CHUNKS

            def mbfloor():
                out = subprocess.check_output([os.path.join(tmp, "mbfloor")] + [str(p) for p in ports] + [str(chunk)],
                                              text=True)
                return tuple(float(x) for x in out.split())

            # The same target each time: a write re-programs every device all the same.
            wait_req = {"jsonrpc": "2.0", "id": 1, "method": "field.set",
                        "params": {"B_nT": [1000.0, -2000.0, 3000.0], "wait": True}}
            floors, waits = [], {False: [], True: []}
            for _ in range(CHUNKS):
                floors.append(mbfloor())
                for pipeline in (False, True):
                    for source in modbus["current_sources"]:
                        source["pipeline"] = pipeline
                    coild_mb, port = start_coild(coild, modbus, tmp, f"modbus-{delay_us}-{pipeline}")
                    procs.append(coild_mb)
                    check_reply(port, wait_req)
                    waits[pipeline].append(rpcbench(os.path.join(tmp, "rpcbench"), port, wait_req, chunk)[:2])
                    coild_mb.terminate()
                    coild_mb.wait()
            for server in servers:
                server.terminate()
                server.wait()
            return floors, waits

        modbus_runs = {0: modbus_run(0, ROUNDS),
                       TURNAROUND_US: modbus_run(TURNAROUND_US, ROUNDS_WITH_TURNAROUND)}

        # 2. and 3. The simulated facility.
        coild_sim, port = start_coild(coild, sim, tmp, "sim")
        procs.append(coild_sim)
        nowait_req = {"jsonrpc": "2.0", "id": 1, "method": "field.set", "params": {"B_nT": [1000.0, -2000.0, 3000.0]}}
        check_reply(port, nowait_req)
        d50, d99, e50, e99, _ = rpcbench(os.path.join(tmp, "rpcbench"), port, nowait_req)
        time.sleep(1.0)  # the rpcbench client has gone; let the on_client_loss policy (hold) act
        c0, t0 = cpu_seconds(coild_sim.pid), time.monotonic()
        time.sleep(10.0)
        idle = (cpu_seconds(coild_sim.pid) - c0) / (time.monotonic() - t0)

        print("| path | coild p50 / p99 (µs) | floor p50 / p99 (µs) | p50 ratio |")
        print("|---|---|---|---|")
        for delay_us, (floors, waits) in modbus_runs.items():
            f50, f99 = (statistics.median(f[k] for f in floors) for k in (0, 1))
            devices = f"{delay_us / 1000:g} ms turnaround" if delay_us else "no turnaround"
            for pipeline, runs in waits.items():
                label = "pipelined" if pipeline else "one transaction at a time"
                m50, m99 = (statistics.median(r[k] for r in runs) for k in (0, 1))
                ratios = [r[0] / f[0] for r, f in zip(runs, floors)]
                print(f"| field.set wait, 3 Modbus TCP sources ({devices}), {label} | {m50:.1f} / {m99:.1f} "
                      f"| {f50:.1f} / {f99:.1f} (mbfloor) | {statistics.median(ratios):.2f}x "
                      f"(rounds {min(ratios):.2f}–{max(ratios):.2f}x) |")
        print(f"| field.set no wait, simulated | {d50:.1f} / {d99:.1f} | {e50:.1f} / {e99:.1f} (C echo) | {d50 / e50:.2f}x (p99 {d99 / e99:.2f}x) |")
        print(f"| holding, no client | {100 * idle:.2f} % of one core | | |")
    finally:
        stop_all(procs, tmp)


if __name__ == "__main__":
    main()
