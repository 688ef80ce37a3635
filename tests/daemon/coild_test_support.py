"""What coild's end-to-end tests share: starting coild (or coil-sim) in a scratch directory, free
ports, config files, the simulated scenes more than one suite runs. The tests talk to coild through the coild_client package in python/,
which importing this module puts first on sys.path, so no install is needed."""
import atexit
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time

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
    sim["sources"].update({"resolution_A": 1e-9, "noise_A": 0.0})
    sim["magnetometers"]["scalar"] = {"model": "scalar", "noise_nT": 0.05, "rate_hz": 200.0}
    sim["magnetometers"]["probe"] = {"model": "lower", "noise_nT": 0.0, "rate_hz": 100.0}
    cfg["magnetometers"] += [
        {"name": "scalar", "driver": "simulated", "kind": "scalar"},
        {"name": "probe", "driver": "simulated", "role": "reference",
         "calibration": {"representation": "lower", "p": [1, 1, 1], "offsets": [0, 0, 0]}}]
    return cfg
