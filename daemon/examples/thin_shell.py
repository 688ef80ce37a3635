#!/usr/bin/env python3
"""A thin-shell sweep driven step by step from a lab script, with the coild_client package.

For each direction of a Fibonacci spiral it sets the field |B| = SHELL with field.set
{wait: true}, averages the magnetometer with magnetometer.read, and writes one CSV row. At the
end it puts the field back to what it was. (coild's own sweep.start does this inside the daemon;
this is the same done by hand, the way a script adds its own steps between points.)

    pip install ./python      # once: the coild_client package
    thin_shell.py --port 7700 --shell 50000 --count 100 --samples 20 --out shell.csv
"""
import argparse
import csv
import math
import sys

from coild_client import Client

COLUMNS = ["point", "ux", "uy", "uz", "target_x_nT", "target_y_nT", "target_z_nT",
           "field_x_nT", "field_y_nT", "field_z_nT", "eu_x", "eu_y", "eu_z",
           "eu_std_x", "eu_std_y", "eu_std_z", "count", "temperature_C"]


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

    with Client(args.host, args.port, token=args.token) as coild, coild.control():
        start = coild.field_get().target_nT
        try:
            with open(args.out, "w", newline="") as f:
                out = csv.writer(f)
                out.writerow(COLUMNS)
                for i, u in enumerate(fibonacci(args.count)):
                    target = [args.shell * c for c in u]
                    coild.field_set(target, wait=True, timeout_s=args.timeout)
                    field = coild.field_get().field_nT
                    reading = coild.magnetometer_read(args.magnetometer, samples=args.samples)
                    out.writerow([i, *u, *target, *field, *reading.eu_mean, *reading.eu_std,
                                  reading.count, reading.temperature_C])
                    print(f"\rpoint {i + 1}/{args.count}", end="", file=sys.stderr, flush=True)
            print(file=sys.stderr)
        finally:
            if start is not None:
                coild.field_set(start, wait=True, timeout_s=args.timeout)


if __name__ == "__main__":
    main()
