#!/usr/bin/python3
"""Times numpy.linalg.lstsq on bench_fit's 10 000-point vector problem (EU = O + M·B).

Run bench_fit first: it writes /tmp/coil_bench_fit_vector.csv (B in nT, then EU).
"""
import sys
import timeit

import numpy as np

path = sys.argv[1] if len(sys.argv) > 1 else "/tmp/coil_bench_fit_vector.csv"
data = np.loadtxt(path, delimiter=",")
b, eu = data[:, :3], data[:, 3:]
x = np.hstack([np.ones((len(b), 1)), b / 50000.0])


def solve():
    return np.linalg.lstsq(x, eu, rcond=None)[0]


reps = 200
t = min(timeit.repeat(solve, number=reps, repeat=5)) / reps
coef = solve()
print(f"numpy {np.__version__} lstsq, {len(b)} points: {t * 1e3:.3f} ms")
print("offsets:", coef[0])
