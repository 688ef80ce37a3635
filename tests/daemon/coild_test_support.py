"""What coild's end-to-end tests share: starting coild (or coil-sim) in a scratch directory, free
ports, config files. The tests talk to coild through the coild_client package in python/,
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


def start_coild(binary, cfg=None):
    """coild on a free port in a scratch directory, running `cfg` (a config dict), or the built-in
    simulated facility when it is None."""
    workdir = scratch_dir()
    port = free_port()
    args = ["--listen", f"127.0.0.1:{port}"]
    if cfg is not None:
        args = ["--config", write_config(cfg, workdir), *args]
    return Daemon(binary, args, port=port, workdir=workdir)
