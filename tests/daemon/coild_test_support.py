"""What coild's end-to-end tests share: starting coild (or coil-sim) in a scratch directory, free
ports, config files, the simulated scenes more than one suite runs, PNG screenshots decoded and
coil fits judged against their floors. The tests talk to coild through the coild_client package in python/,
which importing this module puts first on sys.path, so no install is needed."""
import atexit
import json
import math
import os
import shutil
import socket
import struct
import subprocess
import sys
import tempfile
import time
import zlib

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
PYTHON_DIR = os.path.join(REPO, "python")  # the coild_client package
SIM_JSON = os.path.join(REPO, "config", "sim.json")  # the built-in simulated facility
sys.path.insert(0, PYTHON_DIR)

_scratch_dirs = []


@atexit.register
def _remove_scratch_dirs():
    for d in _scratch_dirs:
        shutil.rmtree(d, ignore_errors=True)


def scratch_dir(prefix="coild-test-"):
    """A temporary directory removed when the test process exits (tests read files in it after
    the daemon has stopped, so it cannot go with the daemon)."""
    d = tempfile.mkdtemp(prefix=prefix)
    _scratch_dirs.append(d)
    return d


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(predicate, timeout=10.0, what="the condition"):
    """The first truthy value of `predicate()`, asked every 50 ms, within `timeout` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"not within {timeout} s: {what}")


class Daemon:
    """Starts coild (or coil-sim) as a child process in a scratch directory."""

    def __init__(self, binary, args, port=None, workdir=None, wait_listen=True):
        self.port = port or free_port()
        self.workdir = workdir or scratch_dir()
        self.stderr_path = os.path.join(self.workdir, "stderr.log")
        self.stderr = open(self.stderr_path, "wb")
        self.proc = subprocess.Popen([binary, *args], cwd=self.workdir, stdout=subprocess.DEVNULL,
                                     stderr=self.stderr)
        if wait_listen:
            self.wait_port(self.port)

    def wait_port(self, port, timeout=15.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise AssertionError(f"process exited with {self.proc.returncode}: {self.log()}")
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
                return
            except OSError:
                time.sleep(0.05)
        raise AssertionError(f"nothing listening on {port}: {self.log()}")

    def log(self, tail=4000):
        """The process's stderr: its last `tail` characters, or all of it for None."""
        if not self.stderr.closed:
            self.stderr.flush()
        with open(self.stderr_path, "rb") as f:
            text = f.read().decode(errors="replace")
        return text if tail is None else text[-tail:]

    def stop(self, sig=15, timeout=30.0):
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.stderr.close()
        return self.proc.returncode


def strip_comments(text):
    """JSON with // comments (as coild accepts it) to plain JSON, minding strings."""
    out, i, in_string = [], 0, False
    while i < len(text):
        ch = text[i]
        if in_string:
            out.append(ch)
            if ch == "\\":
                out.append(text[i + 1])
                i += 1
            elif ch == '"':
                in_string = False
        elif ch == '"':
            in_string = True
            out.append(ch)
        elif text.startswith("//", i):
            while i < len(text) and text[i] != "\n":
                i += 1
            continue
        else:
            out.append(ch)
        i += 1
    return "".join(out)


def load_config(path):
    """A coild config file (comments allowed) as a dict."""
    with open(path) as f:
        return json.loads(strip_comments(f.read()))


def write_config(cfg, workdir):
    """`cfg` as workdir/facility.json, for coild --config; returns the path."""
    path = os.path.join(workdir, "facility.json")
    with open(path, "w") as f:
        json.dump(cfg, f)
    return path


def start_coild(binary, cfg=None, workdir=None):
    """coild on a free port in `workdir` (default: a new scratch directory), running `cfg` (a
    config dict), or the built-in simulated facility when it is None."""
    workdir = workdir or scratch_dir()
    port = free_port()
    args = ["--listen", f"127.0.0.1:{port}"]
    if cfg is not None:
        args = ["--config", write_config(cfg, workdir), *args]
    return Daemon(binary, args, port=port, workdir=workdir)


def coil_calibration_config():
    """The acceptance scene of the coil calibration (test_coild.py's CoilCalibrationTest and
    tests/python/test_client.py share it), on config/sim.json: the true coil (simulation.coil)
    differs from the configured one by 0.2 % in scale and about 100 arcsec in its axes; a scalar
    magnetometer ("scalar") with 0.05 nT noise, and a noiseless ideal vector probe ("probe") to
    judge the effect."""
    cfg = load_config(SIM_JSON)
    cfg["coil"]["limits"]["slew_A_per_s"] = 100.0  # a 400-point sweep in tens of seconds
    sim = cfg["simulation"]
    scale = cfg["coil"]["scale_nT_per_A"]
    sim["coil"] = {"scale_nT_per_A": [scale[0] * 1.002, scale[1] * 0.998, scale[2] * 1.0015],
                   "axes": {"convention": "merayo2000", "gamma1": 25.0 + 100.0, "xi1": -12.0 - 80.0,
                            "xi2": 18.0 + 90.0, "unit": "arcsec"}}
    sim["background_noise_nT"] = 0.0
    sim["coil_time_constant_s"] = 0.001
    # The configured L/R says the same 1 ms, so the default settle_s (8 tau) is 8 ms a point.
    cfg["coil"]["limits"]["inductance_H"] = 0.002
    sim["sources"].update({"resolution_A": 1e-9, "noise_A": 0.0})
    sim["magnetometers"]["scalar"] = {"model": "scalar", "noise_nT": 0.05, "rate_hz": 200.0}
    sim["magnetometers"]["probe"] = {"model": "lower", "noise_nT": 0.0, "rate_hz": 100.0}
    cfg["magnetometers"] += [
        {"name": "scalar", "driver": "simulated", "kind": "scalar"},
        {"name": "probe", "driver": "simulated", "role": "reference",
         "calibration": {"representation": "lower", "p": [1, 1, 1], "offsets": [0, 0, 0]}}]
    return cfg


def png_pixels(data):
    """(width, height, bytes per pixel, rows of unfiltered pixel bytes) of an 8-bit PNG."""
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError("not a PNG")
    pos, idat, ihdr = 8, [], None
    while pos < len(data):
        length, kind = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + length]
        if kind == b"IHDR":
            ihdr = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat.append(body)
        elif kind == b"IEND":
            break
        pos += 12 + length
    width, height, depth, color, _, _, interlace = ihdr
    if depth != 8 or interlace != 0 or color not in (0, 2, 4, 6):
        raise ValueError(f"unsupported PNG (depth {depth}, colour type {color}, interlace {interlace})")
    bpp = {0: 1, 2: 3, 4: 2, 6: 4}[color]
    raw = zlib.decompress(b"".join(idat))
    stride = width * bpp
    rows, prev = [], bytearray(stride)
    for y in range(height):
        base = y * (stride + 1)
        ftype, line = raw[base], bytearray(raw[base + 1:base + 1 + stride])
        if ftype == 1:
            for i in range(bpp, stride):
                line[i] = (line[i] + line[i - bpp]) & 0xFF
        elif ftype == 2:
            for i in range(stride):
                line[i] = (line[i] + prev[i]) & 0xFF
        elif ftype == 3:
            for i in range(stride):
                left = line[i - bpp] if i >= bpp else 0
                line[i] = (line[i] + ((left + prev[i]) >> 1)) & 0xFF
        elif ftype == 4:
            for i in range(stride):
                a = line[i - bpp] if i >= bpp else 0
                b = prev[i]
                c = prev[i - bpp] if i >= bpp else 0
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                pred = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
                line[i] = (line[i] + pred) & 0xFF
        elif ftype != 0:
            raise ValueError(f"PNG filter {ftype}")
        rows.append(line)
        prev = line
    return width, height, bpp, rows


def distinct_colours(data):
    """(width, height, number of distinct pixel values) of a PNG: a blank screenshot has a few."""
    width, height, bpp, rows = png_pixels(data)
    seen = set()
    for line in rows:
        for i in range(0, len(line), bpp):
            seen.add(bytes(line[i:i + bpp]))
    return width, height, len(seen)


def assert_coil_fit_within_floors(test, fit, cfg, n, sigma=0.05, field_nT=50000.0):
    """A coil-scalar fit of `n` points of noise `sigma` at total field `field_nT` has the hidden
    coil of `cfg` (simulation.coil, simulation.background_nT) within 3x the floors of
    reference/calibration.md: scale sqrt(5/N)*sigma/F, angles sqrt(15/N)*sigma/F, background
    sqrt(3/N)*sigma."""
    truth = cfg["simulation"]
    arcsec = 180 / math.pi * 3600
    for i in range(3):
        true_scale = truth["coil"]["scale_nT_per_A"][i]
        test.assertLess(abs(fit["scale_nT_per_A"][i] - true_scale) / abs(true_scale),
                        3 * math.sqrt(5 / n) * sigma / field_nT, fit["scale_nT_per_A"])
        test.assertLess(abs(fit["background_nT"][i] - truth["background_nT"][i]),
                        3 * math.sqrt(3 / n) * sigma, fit["background_nT"])
    for name in ("gamma1", "xi1", "xi2"):
        test.assertAlmostEqual(fit["axes"][name], truth["coil"]["axes"][name],
                               delta=3 * math.sqrt(15 / n) * sigma / field_nT * arcsec)
