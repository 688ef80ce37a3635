"""coild end to end, through its socket, with an independent standard-library client.

Environment: COILD, COILCTL and COIL_SIM name the binaries; run with /usr/bin/python3.
"""
import json
import math
import os
import signal
import socket
import subprocess
import tempfile
import time
import unittest

from coild_client import Client, Daemon, RpcError, free_port

COILD = os.environ["COILD"]
REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SIM_JSON = os.path.join(REPO, "config", "sim.json")


def load_sim():
    with open(SIM_JSON) as f:
        return json.load(f)


def write_config(cfg, workdir):
    path = os.path.join(workdir, "facility.json")
    with open(path, "w") as f:
        json.dump(cfg, f)
    return path


def solve_currents(describe, target, background):
    """Eq. 7 computed here, independently: I = U^-1 (B - B_bg) / s."""
    u_inv = describe["u_inverse"]
    s = describe["scale_nT_per_A"]
    d = [target[i] - background[i] for i in range(3)]
    return [sum(u_inv[i][j] * d[j] for j in range(3)) / s[i] for i in range(3)]


class BuiltinSimTest(unittest.TestCase):
    """coild with no --config: the built-in simulated facility."""

    @classmethod
    def setUpClass(cls):
        cls.port = free_port()
        cls.daemon = Daemon(COILD, ["--listen", f"127.0.0.1:{cls.port}"], port=cls.port)

    @classmethod
    def tearDownClass(cls):
        cls.daemon.stop()

    def setUp(self):
        self.c = Client(self.port)

    def tearDown(self):
        self.c.close()

    def test_hello_names_api_and_version(self):
        self.assertEqual(self.c.hello["method"], "hello")
        self.assertEqual(self.c.hello["params"]["api_version"], 1)
        self.assertRegex(self.c.hello["params"]["version"], r"^\d+\.\d+\.\d+$")

    def test_field_set_commands_eq7_currents_and_settles(self):
        describe = self.c.call("coil.describe")
        status = self.c.call("facility.status")
        target = [1500.0, -2500.0, 4000.0]
        r = self.c.call("field.set", {"B_nT": target, "wait": True, "timeout_s": 20})
        self.assertTrue(r["settled"])
        want = solve_currents(describe, target, status["background_nT"])
        for i in range(3):
            self.assertAlmostEqual(r["currents_A"][i], want[i], delta=1e-12 * max(1, abs(want[i])))
            self.assertAlmostEqual(r["field_nT"][i], target[i], delta=1e-6)
        got = self.c.call("field.get")
        self.assertTrue(got["settled"])
        # Read-back currents through eq. 8: within the read-back tolerance (1 mA ~ 10 nT/A scale).
        for i in range(3):
            self.assertAlmostEqual(got["field_nT"][i], target[i], delta=50.0)
        status = self.c.call("facility.status")
        self.assertIn(status["state"], ("holding", "idle"))
        self.assertEqual(status["target_nT"], target)

    def test_limit_rejected_and_nothing_changes(self):
        self.c.call("field.set", {"B_nT": [100.0, 200.0, 300.0], "wait": True, "timeout_s": 20})
        before = self.c.call("facility.status")
        with self.assertRaises(RpcError) as e:
            self.c.call("field.set", {"B_nT": [1e7, 0, 0]})
        self.assertEqual(e.exception.code, -32004)
        self.assertEqual(e.exception.data["reason"], "limit")
        self.assertIn(e.exception.data["limit"], ("field_nT", "current_A"))
        after = self.c.call("facility.status")
        self.assertEqual(after["target_nT"], before["target_nT"])
        self.assertEqual(after["commanded_A"], before["commanded_A"])

    def test_bad_params_name_the_path(self):
        cases = [
            ({"B_nT": [1, 2]}, "/params/B_nT"),
            ({"B_nT": [1, "NaN", 3]}, "/params/B_nT/1"),
            ({"B_nT": [1, 2, 3], "wiat": True}, None),
            ({}, "/params/B_nT"),
        ]
        for params, path in cases:
            with self.assertRaises(RpcError) as e:
                self.c.call("field.set", params)
            self.assertEqual(e.exception.code, -32602, params)
            if path:
                self.assertEqual(e.exception.data.get("path"), path, params)

    def test_protocol_errors_keep_the_connection(self):
        self.c.send_line(b"{not json\n")
        self.assertEqual(self.c.read_message()["error"]["code"], -32700)
        self.c.send_line(b"\xff\xfe\x00garbage\n")
        self.assertEqual(self.c.read_message()["error"]["code"], -32700)
        self.c.send_line(b'{"jsonrpc":"1.0","id":1,"method":"facility.status"}\n')
        self.assertEqual(self.c.read_message()["error"]["code"], -32600)
        with self.assertRaises(RpcError) as e:
            self.c.call("no.such.method")
        self.assertEqual(e.exception.code, -32601)
        self.assertIn("state", self.c.call("facility.status"))

    def test_control_lock_names_holder_and_frees_on_disconnect(self):
        other = Client(self.port)
        try:
            other.call("control.acquire")
            with self.assertRaises(RpcError) as e:
                self.c.call("field.set", {"B_nT": [0, 0, 0]})
            self.assertEqual(e.exception.code, -32003)
            self.assertEqual(e.exception.data["reason"], "locked")
            self.assertEqual(e.exception.data["holder"]["session"], other.hello["params"]["session"])
            # Reads are never locked.
            self.c.call("facility.status")
        finally:
            other.close()
        deadline = time.monotonic() + 5
        while True:
            try:
                self.c.call("control.acquire")
                break
            except RpcError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)
        self.c.call("control.release")

    def test_magnetometer_read_averages_fresh_samples(self):
        r = self.c.call("magnetometer.read", {"name": "dut", "samples": 50})
        self.assertEqual(r["count"], 50)
        self.assertEqual(r["invalid"], 0)
        for i in range(3):
            self.assertTrue(math.isfinite(r["eu_mean"][i]))
            self.assertGreater(r["eu_std"][i], 0.0)  # the simulated sensor has noise
        with self.assertRaises(RpcError) as e:
            self.c.call("magnetometer.read", {"name": "nope"})
        self.assertEqual(e.exception.code, -32602)

    def test_readings_subscription_delivers_samples(self):
        self.c.call("subscribe", {"topics": ["readings"]})
        n = self.c.wait_notification("readings")
        self.assertIn(n["params"]["name"], ("dut", "reference"))
        self.assertEqual(len(n["params"]["eu"]), 3)
        self.c.call("unsubscribe", {"topics": ["readings"]})
        with self.assertRaises(RpcError):
            self.c.call("subscribe", {"topics": ["everything"]})

    def test_data_log_rows_and_header(self):
        name = f"t{os.getpid()}"
        r = self.c.call("log.start", {"name": name})
        time.sleep(0.5)
        stop = self.c.call("log.stop")
        self.assertGreater(stop["rows"], 10)
        path = os.path.join(self.daemon.workdir, "coild-data", name + ".csv")
        with open(path) as f:
            lines = f.read().splitlines()
        header = [l for l in lines if l.startswith("#")]
        self.assertTrue(any(l.startswith("# config_hash: ") for l in header))
        self.assertTrue(any("gamma1=" in l for l in header))
        columns = lines[len(header)].split(",")
        self.assertEqual(columns[0], "utc_us")
        rows = lines[len(header) + 1:]
        self.assertEqual(len(rows), stop["rows"])
        first = dict(zip(columns, rows[0].split(",")))
        self.assertAlmostEqual(int(first["utc_us"]) / 1e6, time.time(), delta=30)
        self.assertIn(first["quality"], ("valid", "invalid", "overload"))
        with self.assertRaises(RpcError) as e:
            self.c.call("log.start", {"name": "../escape"})
        self.assertEqual(e.exception.code, -32602)

    def test_fault_list_empty_and_describe_has_conventions(self):
        self.assertEqual(self.c.call("fault.list")["faults"], [])
        d = self.c.call("coil.describe")
        self.assertEqual(len(d["u_inverse"]), 3)
        self.assertIn("conventions", d)


class CommandLineTest(unittest.TestCase):
    def test_check_config(self):
        r = subprocess.run([COILD, "--check-config", SIM_JSON], capture_output=True, text=True)
        self.assertEqual(r.returncode, 0, r.stderr)
        self.assertIn("coil", json.loads(r.stdout))
        workdir = tempfile.mkdtemp()
        cfg = load_sim()
        cfg["api"]["lisen"] = "x"
        r = subprocess.run([COILD, "--check-config", write_config(cfg, workdir)],
                           capture_output=True, text=True)
        self.assertEqual(r.returncode, 2)
        self.assertIn("/api/lisen", r.stderr)

    def test_refuses_non_loopback_without_token(self):
        r = subprocess.run([COILD, "--listen", "0.0.0.0:0"], capture_output=True, text=True,
                           timeout=30, cwd=tempfile.mkdtemp())
        self.assertEqual(r.returncode, 78)
        self.assertIn("token", r.stderr)


class TokenTest(unittest.TestCase):
    def test_nothing_but_auth_until_authenticated(self):
        workdir = tempfile.mkdtemp()
        cfg = load_sim()
        cfg["api"]["token"] = "s3cret-token"
        port = free_port()
        d = Daemon(COILD, ["--config", write_config(cfg, workdir), "--listen", f"127.0.0.1:{port}"],
                   port=port, workdir=workdir)
        try:
            c = Client(port)
            with self.assertRaises(RpcError) as e:
                c.call("facility.status")
            self.assertEqual(e.exception.code, -32001)
            c.call("auth", {"token": "s3cret-token"})
            self.assertIn("state", c.call("facility.status"))
            c.close()
        finally:
            self.assertEqual(d.stop(), 0)


class StopTest(unittest.TestCase):
    def test_sigterm_ramp_to_zero_flushes_log_and_exits_0(self):
        workdir = tempfile.mkdtemp()
        cfg = load_sim()
        cfg["policy"]["on_stop"] = "ramp_to_zero"
        port = free_port()
        d = Daemon(COILD, ["--config", write_config(cfg, workdir), "--listen", f"127.0.0.1:{port}"],
                   port=port, workdir=workdir)
        c = Client(port)
        r = c.call("field.set", {"B_nT": [0, 0, 0], "wait": True, "timeout_s": 60})
        self.assertGreater(max(abs(i) for i in r["currents_A"]), 1.0)  # cancelling the background
        c.call("log.start", {"name": "stop"})
        time.sleep(0.3)
        c.close()
        self.assertEqual(d.stop(signal.SIGTERM), 0, d.log())
        with open(os.path.join(workdir, "coild-data", "stop.csv")) as f:
            lines = [l for l in f.read().splitlines() if l and not l.startswith("#")]
        columns = lines[0].split(",")
        rows = [dict(zip(columns, l.split(","))) for l in lines[1:]]
        self.assertGreater(len(rows), 10)
        # Every sample up to the end is in the file, and the last ones see the ramp finished.
        commanded = [[float(r[f"commanded_{a}_A"]) for a in "xyz"] for r in rows]
        self.assertGreater(max(abs(i) for i in commanded[0]), 1.0)
        self.assertLess(max(abs(i) for i in commanded[-1]), 1e-9)


if __name__ == "__main__":
    unittest.main()
