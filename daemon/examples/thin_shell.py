#!/usr/bin/env python3
"""A thin-shell sweep driven step by step over coild's JSON-RPC API, the way lab scripts do.

Standard library only. For each direction of a Fibonacci spiral it sets the field
|B| = SHELL with field.set {wait: true}, averages the magnetometer with magnetometer.read, and
writes one CSV row. At the end it puts the field back to what it was.

    thin_shell.py --port 7700 --shell 50000 --count 100 --samples 20 --out shell.csv
"""
import argparse
import csv
import json
import math
import socket
import sys


class Rpc:
    def __init__(self, host, port, timeout):
        self.sock = socket.create_connection((host, port), timeout=timeout)
        self.reader = self.sock.makefile("rb")
        self.next_id = 1
        hello = json.loads(self.reader.readline())
        if hello.get("method") != "hello":
            raise RuntimeError(f"expected hello, got {hello}")

    def call(self, method, **params):
        rid = self.next_id
        self.next_id += 1
        request = {"jsonrpc": "2.0", "id": rid, "method": method, "params": params}
        self.sock.sendall((json.dumps(request) + "\n").encode())
        while True:
            line = self.reader.readline()
            if not line:
                raise RuntimeError("coild closed the connection")
            reply = json.loads(line)
            if reply.get("id") != rid:
                continue  # a notification
            if "error" in reply:
                e = reply["error"]
                raise RuntimeError(f"{method}: {e['code']} {e.get('data', {}).get('reason', '')}: "
                                   f"{e['message']}")
            return reply["result"]


def fibonacci(count):
    golden = math.pi * (3.0 - math.sqrt(5.0))
    for i in range(count):
        z = 1.0 - 2.0 * (i + 0.5) / count
        r = math.sqrt(max(0.0, 1.0 - z * z))
        yield (r * math.cos(i * golden), r * math.sin(i * golden), z)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=7700)
    ap.add_argument("--token")
    ap.add_argument("--shell", type=float, default=50000.0, help="|B| in nT")
    ap.add_argument("--count", type=int, default=100, help="directions on the shell")
    ap.add_argument("--samples", type=int, default=20, help="magnetometer samples per point")
    ap.add_argument("--magnetometer", default="dut")
    ap.add_argument("--timeout", type=float, default=120.0, help="settle timeout per point, s")
    ap.add_argument("--out", default="thin_shell.csv")
    args = ap.parse_args()

    rpc = Rpc(args.host, args.port, args.timeout + 30)
    if args.token:
        rpc.call("auth", token=args.token)
    rpc.call("control.acquire")
    start = rpc.call("field.get")["target_nT"]
    columns = ["point", "ux", "uy", "uz", "target_x_nT", "target_y_nT", "target_z_nT",
               "field_x_nT", "field_y_nT", "field_z_nT", "eu_x", "eu_y", "eu_z",
               "eu_std_x", "eu_std_y", "eu_std_z", "count", "temperature_C"]
    try:
        with open(args.out, "w", newline="") as f:
            out = csv.writer(f)
            out.writerow(columns)
            for i, u in enumerate(fibonacci(args.count)):
                target = [args.shell * c for c in u]
                rpc.call("field.set", B_nT=target, wait=True, timeout_s=args.timeout)
                field = rpc.call("field.get")["field_nT"]
                reading = rpc.call("magnetometer.read", name=args.magnetometer, samples=args.samples)
                out.writerow([i, *u, *target, *field, *reading["eu_mean"], *reading["eu_std"],
                              reading["count"], reading["temperature_C"]])
                print(f"\rpoint {i + 1}/{args.count}", end="", file=sys.stderr, flush=True)
        print(file=sys.stderr)
    finally:
        if start is not None:
            rpc.call("field.set", B_nT=start, wait=True, timeout_s=args.timeout)
        rpc.call("control.release")


if __name__ == "__main__":
    main()
