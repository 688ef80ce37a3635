"""coilctl end to end: starts coild (built-in simulated facility, free port, temporary cwd) and
runs the real coilctl binary, checking output, --json and exit codes."""
import json
import math
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
import unittest
import xml.dom.minidom

# The shared test helpers, beside test_coild.py.
sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "daemon"))
from coild_test_support import REPO, free_port, load_config, write_config  # noqa: E402

COILD = os.environ.get("COILD", "coild")
COILCTL = os.environ.get("COILCTL", "coilctl")


class CoilctlTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.tmp = tempfile.TemporaryDirectory()
        cls.port = free_port()
        cls.log = open(os.path.join(cls.tmp.name, "coild.log"), "w")
        cls.daemon = subprocess.Popen([COILD, "--listen", f"127.0.0.1:{cls.port}"],
                                      cwd=cls.tmp.name, stdout=cls.log, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            try:
                socket.create_connection(("127.0.0.1", cls.port), timeout=0.5).close()
                return
            except OSError:
                time.sleep(0.1)
        cls.tearDownClass()
        raise RuntimeError("coild did not start listening")

    @classmethod
    def tearDownClass(cls):
        cls.daemon.terminate()
        try:
            cls.daemon.wait(10)
        except subprocess.TimeoutExpired:
            cls.daemon.kill()
            cls.daemon.wait()
        cls.log.close()
        cls.tmp.cleanup()

    def ctl(self, *args, port=None, timeout=90):
        cmd = [COILCTL, "--port", str(port or self.port), *args]
        return subprocess.run(cmd, cwd=self.tmp.name, capture_output=True, text=True,
                              timeout=timeout)

    def ok(self, *args):
        r = self.ctl(*args)
        self.assertEqual(r.returncode, 0, f"coilctl {' '.join(args)}: {r.stdout}\n{r.stderr}")
        return r

    def test_status(self):
        r = self.ok("status")
        self.assertIn("state:", r.stdout)
        self.assertIn("nT", r.stdout)
        self.assertIn("dut", r.stdout)
        s = json.loads(self.ok("status", "--json").stdout)
        self.assertIn(s["state"], ["idle", "holding", "ramping"])
        self.assertEqual(len(s["commanded_A"]), 3)

    def test_field_set_wait_then_get(self):
        target = [12000.0, -3000.0, 5000.0]
        r = self.ok("field", "set", *map(str, target), "--wait", "--timeout", "60")
        self.assertIn("settled:", r.stdout)
        self.assertIn("yes", r.stdout)
        got = json.loads(self.ok("--json", "field", "get").stdout)
        self.assertTrue(got["settled"])
        for want, have in zip(target, got["field_nT"]):
            self.assertLess(abs(want - have), 50.0, got)
        self.assertIn("nT", self.ok("field", "get").stdout)

    def test_json_output_parses(self):
        for args in (["describe"], ["faults"], ["field", "get"]):
            json.loads(self.ok("--json", *args).stdout)
        self.assertIn("U_inv", json.loads(self.ok("describe", "--json").stdout))

    def test_raw(self):
        r = self.ok("raw", '{"method": "field.get"}')
        reply = json.loads(r.stdout)
        self.assertEqual(reply["jsonrpc"], "2.0")
        self.assertIn("target_nT", reply["result"])
        r = self.ctl("raw", '{"method": "no.such"}')
        self.assertEqual(r.returncode, 3)
        self.assertIn("-32601", r.stderr)
        self.assertEqual(self.ctl("raw", "not json").returncode, 1)

    def test_read(self):
        r = self.ok("read", "--samples", "5")
        self.assertIn("EU mean", r.stdout)
        j = json.loads(self.ok("--json", "read", "--name", "reference", "--samples", "5").stdout)
        self.assertEqual(j["count"], 5)
        self.assertEqual(len(j["field_nT"]), 3)

    def test_log_start_stop(self):
        r = self.ok("log", "start", "coilctl-test")
        self.assertIn("coilctl-test", r.stdout)
        time.sleep(0.3)
        stop = json.loads(self.ok("--json", "log", "stop").stdout)
        self.assertEqual(stop["file"], "coilctl-test.csv")
        self.assertGreater(stop["rows"], 0)

    def test_limit_error_exit_3(self):
        r = self.ctl("field", "set", "1e9", "0", "0")
        self.assertEqual(r.returncode, 3, r.stderr)
        self.assertIn("-32004", r.stderr)
        self.assertIn("limit", r.stderr)

    def test_usage_errors_exit_1(self):
        # One of each kind CLI11 tells apart (its own exit codes would be 104-114).
        usage_errors = [
            ("field", "set", "1", "2"),          # an argument missing
            ("field", "set", "1", "2", "x"),     # not a number
            ("--timeout", "-1", "status"),       # fails a check
            (),                                  # no subcommand
            ("status", "--no-such-option"),      # unknown option
            ("no-such-command",),                # unknown subcommand
            ("convert", "--gamma1", "1"),        # convert without --convention
        ]
        for args in usage_errors:
            with self.subTest(args=args):
                r = self.ctl(*args)
                self.assertEqual(r.returncode, 1, f"{r.stdout}\n{r.stderr}")
                self.assertNotEqual(r.stderr.strip(), "")
        r = self.ctl("--help")
        self.assertEqual(r.returncode, 0, r.stderr)
        self.assertIn("Exit codes", r.stdout)
        self.assertEqual(self.ctl("field", "set", "--help").returncode, 0)

    def test_nothing_listening_exit_2(self):
        r = self.ctl("status", port=free_port(), timeout=30)
        self.assertEqual(r.returncode, 2, r.stderr)

    def test_loop_closed_status_open(self):
        self.ok("field", "set", "20000", "0", "40000", "--wait")
        self.assertIn("loop closed", self.ok("loop", "closed").stdout)
        try:
            s = json.loads(self.ok("--json", "loop", "status").stdout)
            self.assertEqual((s["mode"], s["state"]), ("closed", "running"))
            self.assertIn("correction", self.ok("loop", "status").stdout)
        finally:
            self.assertIn("loop open", self.ok("loop", "open").stdout)

    def test_watch_count(self):
        r = self.ok("watch", "--count", "3")
        self.assertEqual(len(r.stdout.strip().splitlines()), 3, r.stdout)
        r = self.ok("--json", "watch", "--count", "3", "--topics", "status")
        lines = [json.loads(l) for l in r.stdout.strip().splitlines()]
        self.assertEqual([l["method"] for l in lines], ["status"] * 3)


class LeaseTest(unittest.TestCase):
    """The control lease across coilctl calls, each its own connection, with on_client_loss
    ramp_to_zero: the field outlives the call that set it, the owner's next call may write,
    another owner may not, and the lease running out is the dead-man."""

    def setUp(self):
        self.tmp = tempfile.TemporaryDirectory()
        self.addCleanup(self.tmp.cleanup)
        cfg = load_config(os.path.join(REPO, "config", "sim.json"))
        cfg["policy"]["on_client_loss"] = "ramp_to_zero"
        config = write_config(cfg, self.tmp.name)
        self.port = free_port()
        self.log_path = os.path.join(self.tmp.name, "coild.log")
        self.log = open(self.log_path, "w")
        self.daemon = subprocess.Popen([COILD, "--config", config, "--listen",
                                        f"127.0.0.1:{self.port}"], cwd=self.tmp.name,
                                       stdout=self.log, stderr=subprocess.STDOUT)
        self.addCleanup(self.stop)
        self.wait_for(lambda: self.ctl("status").returncode == 0, 20)

    def stop(self):
        self.daemon.terminate()
        self.daemon.wait(30)
        self.log.close()

    def wait_for(self, predicate, timeout):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return
            time.sleep(0.05)
        self.fail("condition not met in time")

    def ctl(self, *args, owner=None):
        env = dict(os.environ)
        env.pop("COILD_OWNER", None)
        if owner:
            env["COILD_OWNER"] = owner
        return subprocess.run([COILCTL, "--port", str(self.port), *args], cwd=self.tmp.name,
                              capture_output=True, text=True, timeout=90, env=env)

    def status(self):
        r = self.ctl("--json", "status")
        self.assertEqual(r.returncode, 0, r.stderr)
        return json.loads(r.stdout)

    def test_lease_outlives_the_call_and_its_end_is_the_dead_man(self):
        r = self.ctl("field", "set", "30000", "0", "0", "--wait", owner="alice@lab")
        self.assertEqual(r.returncode, 0, r.stderr)
        s = self.status()  # a later call: the field is still held
        self.assertGreater(s["commanded_A"][0], 1.0)  # 30 000 nT less the 18 000 nT background
        self.assertEqual(s["control"]["owner"], "alice@lab")
        self.assertEqual(s["control"]["lease_s"], 60)
        self.assertTrue(s["control"]["expires"].endswith("Z"))

        r = self.ctl("field", "set", "0", "0", "0", owner="bob@lab")
        self.assertEqual(r.returncode, 3, r.stderr)
        self.assertIn("-32003", r.stderr)
        self.assertIn("alice@lab", r.stderr)
        # The same owner from another shell shares the lock.
        r = self.ctl("--lease", "1", "field", "set", "20000", "0", "0", "--wait",
                     owner="alice@lab")
        self.assertEqual(r.returncode, 0, r.stderr)
        self.assertEqual(self.status()["control"]["lease_s"], 1)

        # Status reads of nobody in particular do not renew alice's lease: after 1 s the
        # dead-man ramps to zero (on_client_loss) and control is free.
        self.wait_for(lambda: self.status()["control"] is None, 10)
        self.wait_for(lambda: max(map(abs, self.status()["commanded_A"])) == 0.0, 30)
        with open(self.log_path) as f:
            self.assertIn("alice@lab", [l for l in f if "lease of 1 s ran out" in l][0])
        r = self.ctl("field", "set", "1000", "0", "0", owner="bob@lab")
        self.assertEqual(r.returncode, 0, r.stderr)

    def test_force_is_logged_as_an_audit_line(self):
        self.assertEqual(self.ctl("control", "acquire", owner="alice@lab").returncode, 0)
        r = self.ctl("control", "acquire", owner="bob@lab")
        self.assertEqual(r.returncode, 3)
        r = self.ctl("control", "acquire", "--force", owner="bob@lab")
        self.assertEqual(r.returncode, 0, r.stderr)
        self.assertIn("bob@lab", r.stdout)
        self.assertEqual(self.status()["control"]["owner"], "bob@lab")
        with open(self.log_path) as f:
            audit = [l for l in f if "audit: control taken by force" in l]
        self.assertEqual(len(audit), 1)
        self.assertIn("from alice@lab", audit[0])
        self.assertIn("by bob@lab", audit[0])
        self.assertEqual(self.ctl("control", "release", owner="bob@lab").returncode, 0)
        self.assertIsNone(self.status()["control"])


class FakeFitServer(threading.Thread):
    """A stand-in for coild that greets and answers calibration.fit with a canned report, so that
    `coilctl calibrate` is tested without a sweep in the daemon."""

    def __init__(self):
        super().__init__(daemon=True)
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(1)
        self.port = self.sock.getsockname()[1]
        self.request = None

    def run(self):
        conn, _ = self.sock.accept()
        with conn, conn.makefile("rwb") as f:
            f.write(b'{"jsonrpc":"2.0","method":"hello","params":{"api_version":1}}\n')
            f.flush()
            line = f.readline()
            self.request = json.loads(line)
            residuals = [[i, 0.1 * math.sin(i), -0.05 * math.cos(i), 0.02 * (i % 5 - 2)]
                         for i in range(40)]
            report = {"method": "vector", "residual_rms_nT": [0.07, 0.035, 0.028],
                      "offsets": [12.5, -3.25, 8.0], "p": [1.0000123, 0.9999871, 1.0000005],
                      "gamma": [1e-5, -2e-5], "xi": [3e-6, 4e-6, -5e-6], "psi_arcsec": 4.2,
                      "rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "conventions": {},
                      "residuals": residuals}
            reply = {"jsonrpc": "2.0", "id": self.request["id"], "result": report}
            f.write((json.dumps(reply) + "\n").encode())
            f.flush()


class CalibrateTest(unittest.TestCase):
    def test_calibrate_report_and_svg(self):
        with tempfile.TemporaryDirectory() as tmp:
            sweep = os.path.join(tmp, "sweep-1.json")
            with open(sweep, "w") as f:
                json.dump({"sweep_id": 1, "state": "done", "points": [{"index": 0}]}, f)
            server = FakeFitServer()
            server.start()
            report, plot = os.path.join(tmp, "report.json"), os.path.join(tmp, "residuals.svg")
            r = subprocess.run([COILCTL, "--port", str(server.port), "calibrate", sweep,
                                "--method", "vector", "--report", report, "--plot", plot],
                               capture_output=True, text=True, timeout=30)
            server.join(10)
            self.assertEqual(r.returncode, 0, r.stderr)
            self.assertEqual(server.request["method"], "calibration.fit")
            self.assertEqual(server.request["params"]["points"], [{"index": 0}])
            self.assertIn("+12.300", r.stdout)
            self.assertIn("ppm", r.stdout)
            self.assertIn("arcsec", r.stdout)
            self.assertEqual(json.load(open(report))["method"], "vector")
            doc = xml.dom.minidom.parse(plot)
            self.assertEqual(len(doc.getElementsByTagName("polyline")), 3)
            texts = " ".join(t.firstChild.data for t in doc.getElementsByTagName("text"))
            self.assertIn("point index", texts)
            self.assertIn("residual (nT)", texts)
            # Renders, not just parses.
            rsvg = shutil.which("rsvg-convert")
            self.assertIsNotNone(rsvg, "rsvg-convert missing: apt-get install librsvg2-bin "
                                       "(.ci/install-deps installs it)")
            png = os.path.join(tmp, "r.png")
            subprocess.run([rsvg, "-o", png, plot], check=True, timeout=30)
            with open(png, "rb") as f:
                self.assertEqual(f.read(8), b"\x89PNG\r\n\x1a\n")


if __name__ == "__main__":
    unittest.main()
