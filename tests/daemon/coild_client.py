"""A JSON-RPC 2.0 line client in Python's standard library, independent of coild's C++ code."""
import atexit
import json
import os
import shutil
import socket
import subprocess
import tempfile
import time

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


class RpcError(Exception):
    def __init__(self, error):
        super().__init__(f"{error.get('code')}: {error.get('message')}")
        self.code = error.get("code")
        self.message = error.get("message")
        self.data = error.get("data") or {}


class Client:
    """One connection; keeps notifications that arrive between replies."""

    def __init__(self, port, host="127.0.0.1", timeout=10.0):
        self.sock = socket.create_connection((host, port), timeout=timeout)
        self.file = self.sock.makefile("rb")
        self.next_id = 1
        self.notifications = []
        self.hello = self.read_message()

    def close(self):
        self.file.close()
        self.sock.close()

    def send_line(self, raw: bytes):
        self.sock.sendall(raw)

    def read_message(self):
        line = self.file.readline()
        if not line:
            raise EOFError("connection closed")
        return json.loads(line)

    def call(self, method, params=None, timeout=None):
        rid = self.next_id
        self.next_id += 1
        msg = {"jsonrpc": "2.0", "id": rid, "method": method}
        if params is not None:
            msg["params"] = params
        if timeout is not None:
            self.sock.settimeout(timeout)
        self.sock.sendall((json.dumps(msg) + "\n").encode())
        while True:
            reply = self.read_message()
            if "id" not in reply:
                self.notifications.append(reply)
                continue
            if reply["id"] != rid:
                raise AssertionError(f"reply id {reply['id']} for request {rid}")
            if "error" in reply:
                raise RpcError(reply["error"])
            return reply["result"]

    def wait_notification(self, method, timeout=5.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for i, n in enumerate(self.notifications):
                if n.get("method") == method:
                    return self.notifications.pop(i)
            self.sock.settimeout(max(0.01, deadline - time.monotonic()))
            try:
                self.notifications.append(self.read_message())
            except socket.timeout:
                break
        raise AssertionError(f"no {method} notification within {timeout} s")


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
