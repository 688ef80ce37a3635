"""coilctl end to end: starts coild (built-in simulated facility, free port, temporary cwd) and
runs the real coilctl binary, checking output, --json and exit codes."""
import html.parser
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
from coild_test_support import (REPO, assert_coil_fit_within_floors, coil_calibration_config,  # noqa: E402
                                distinct_colours, free_port, load_config, start_coild, write_config)

COILD = os.environ.get("COILD", "coild")
COILCTL = os.environ.get("COILCTL", "coilctl")
CHROMIUM = "/usr/bin/chromium"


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
        r = self.ok("field", "set", *map(str, target), "--wait", "--wait-timeout", "60")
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

    def test_unknown_command_names_the_nearest(self):
        suggestions = [
            (("stauts",), "unknown command 'stauts'; did you mean 'status'?"),
            (("--json", "feild", "get"), "unknown command 'feild'; did you mean 'field'?"),
            (("sweep", "cancle"), "unknown command 'sweep cancle'; did you mean 'sweep cancel'?"),
        ]
        for args, message in suggestions:
            with self.subTest(args=args):
                r = self.ctl(*args)
                self.assertEqual(r.returncode, 1, r.stderr)
                self.assertEqual(r.stderr.splitlines()[0], "coilctl: " + message)
        # Nothing near: the commands there are, listed.
        r = self.ctl("frobnicate")
        self.assertEqual(r.returncode, 1, r.stderr)
        self.assertIn("unknown command 'frobnicate'; commands: convert, status, ", r.stderr)

    def test_wait_timeout_is_the_settle_wait_and_timeout_the_reply_wait(self):
        help_text = self.ok("field", "set", "--help").stdout
        self.assertIn("--wait-timeout", help_text)
        self.assertNotRegex(help_text, r"(?m)^\s+--timeout\b")
        # 1 ms is too short to settle a ramp of kA-scale steps: coild's own -32008, exit 4, while
        # the global --timeout (the reply wait, 30 s) is not what ran out.
        r = self.ctl("--timeout", "30", "field", "set", "31000", "-7000", "2000", "--wait",
                     "--wait-timeout", "0.001")
        self.assertEqual(r.returncode, 4, f"{r.stdout}\n{r.stderr}")
        self.assertIn("-32008", r.stderr)
        self.ok("field", "set", "31000", "-7000", "2000", "--wait", "--wait-timeout", "60")

    def wait_for_state(self, command, state, points=0, deadline_s=60.0):
        deadline = time.monotonic() + deadline_s
        while time.monotonic() < deadline:
            r = self.ctl("--json", *command)
            s = json.loads(r.stdout) if r.returncode == 0 else {}
            if s.get("state") == state and s.get("point", 0) >= points:
                return
            time.sleep(0.1)
        self.fail(f"{' '.join(command)} never reached {state} with {points} points")

    def follow(self, *args):
        return subprocess.Popen([COILCTL, "--port", str(self.port), *args], cwd=self.tmp.name,
                                stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)

    def test_a_sweep_cancelled_and_a_profile_stopped_by_another_client_exit_5(self):
        sweep = self.follow("sweep", "--shells", "50000", "--fibonacci", "200", "--samples", "20",
                            "--magnetometer", "dut", "--out", "cancelled.json")
        try:
            self.wait_for_state(("sweep", "status"), "running", points=2)
            self.ok("sweep", "cancel")
            _, err = sweep.communicate(timeout=60)
        finally:
            sweep.kill()
        self.assertEqual(sweep.returncode, 5, err)
        self.assertIn("was cancelled at point", err)
        with open(os.path.join(self.tmp.name, "cancelled.json")) as f:
            cancelled = json.load(f)
        self.assertEqual(cancelled["state"], "cancelled")
        # Its residual plot: applied (eq. 8) − target per point, the y ticks spanning those.
        self.ok("sweep", "result", str(cancelled["sweep_id"]), "--out", "again.json",
                "--plot", "cancelled.svg")
        residuals = [p["field_nT"][a] - p["target_nT"][a] for p in cancelled["points"]
                     for a in range(3)]
        self.assertTrue(residuals, "cancelled before its first point")
        doc = xml.dom.minidom.parse(os.path.join(self.tmp.name, "cancelled.svg"))
        self.assertEqual(len(doc.getElementsByTagName("polyline")), 3)
        texts = [t for t in doc.getElementsByTagName("text") if t.firstChild]
        self.assertIn("B − target (nT)", [t.firstChild.data for t in texts])
        y_ticks = [float(t.firstChild.data) for t in texts
                   if t.getAttribute("text-anchor") == "end"]
        lo, hi = min(residuals + [0.0]), max(residuals + [0.0])  # the range includes 0
        self.assertGreaterEqual(min(y_ticks), lo - 0.1 * (hi - lo) - 1e-9)
        self.assertLessEqual(max(y_ticks), hi + 0.1 * (hi - lo) + 1e-9)

        csv = os.path.join(self.tmp.name, "slow.csv")
        with open(csv, "w") as f:
            f.write("t_s,Bx_nT,By_nT,Bz_nT\n0,1000,0,0\n120,2000,0,0\n")
        loaded = json.loads(self.ok("--json", "profile", "load", csv, "--name", "slow").stdout)
        play = self.follow("profile", "play", str(loaded["profile_id"]))
        try:
            self.wait_for_state(("profile", "status"), "playing")
            self.ok("profile", "stop")
            _, err = play.communicate(timeout=60)
        finally:
            play.kill()
        self.assertEqual(play.returncode, 5, err)
        self.assertIn(f"profile {loaded['profile_id']} was stopped at point", err)

    def test_readme_quick_start_writes_the_files_it_names(self):
        with open(os.path.join(REPO, "README.md"), encoding="utf-8") as f:
            readme = f.read()
        block = readme[readme.index("With coild running, from another shell:"):]
        lines = [line.split("#")[0].split()
                 for line in block.split("\n\n")[1].splitlines() if line.strip()]
        self.assertTrue(all(line[0] == "build/coilctl/coilctl" for line in lines), lines)
        written = []
        for line in lines:
            args = line[1:]
            if args[0] == "sweep":  # the one change: 16 points of 2 samples, not 100 of 20
                args[args.index("--fibonacci") + 1] = "16"
                args[args.index("--samples") + 1] = "2"
            for option in ("--out", "--report", "--plot"):
                if option in args:
                    written.append(args[args.index(option) + 1])
            self.ok(*args)
        self.assertEqual(written, ["shell.json", "cal.html", "residuals.svg", "cal.json"])
        with open(os.path.join(self.tmp.name, "cal.json")) as f:
            self.assertEqual(json.load(f)["method"], "vector")
        with open(os.path.join(self.tmp.name, "cal.html")) as f:
            self.assertIn("<html", f.read(200))
        xml.dom.minidom.parse(os.path.join(self.tmp.name, "residuals.svg"))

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

    def test_raw_writes_as_the_owner_and_status_shows_owner_and_lease_end(self):
        r = self.ctl("raw", '{"method": "field.set", "params": {"B_nT": [1000, 0, 0]}}',
                     owner="carol@lab")
        self.assertEqual(r.returncode, 0, r.stderr)
        control = self.status()["control"]
        self.assertEqual(control["owner"], "carol@lab")  # not the raw call's own connection
        self.assertEqual(control["lease_s"], 60)
        r = self.ctl("status")
        self.assertEqual(r.returncode, 0, r.stderr)
        line = next(l for l in r.stdout.splitlines() if l.startswith("control"))
        self.assertIn("carol@lab (session ", line)
        self.assertIn(f"lease ends {control['expires']}", line)
        self.assertEqual(self.ctl("control", "release", owner="carol@lab").returncode, 0)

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
            # As coild sends them: the covariance and other keys both as they are and flattened
            # in `values`.
            covariance = [[0.0123456 if i == j else 0.0 for j in range(4)] for i in range(4)]
            report.update({"covariance": covariance, "iterations": 23, "values": {
                "covariance": {"values": sum(covariance, []), "unit": "EU"},
                "iterations": {"values": [23], "unit": "1"},
                "conventions.luehr1999b": {"values": [299.589245, 132.945272, -501363.181],
                                           "unit": "arcsec"}}})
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
            # Each value once: the covariance as its matrix, not also as one line of 16 numbers.
            self.assertEqual(r.stdout.count("0.0123456"), 4, r.stdout)
            self.assertEqual(r.stdout.count("iterations"), 1, r.stdout)
            self.assertIn("-501363.181 arcsec  (gamma: direction of the tilt delta)", r.stdout)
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


class ReadmeConvertTest(unittest.TestCase):
    def test_the_readmes_convert_examples_work_and_agree(self):
        with open(os.path.join(REPO, "README.md"), encoding="utf-8") as f:
            examples = [line.split("#")[0].split()[1:] for line in f
                        if line.strip().startswith("build/coilctl/coilctl convert")]
        self.assertEqual(len(examples), 2, examples)
        outputs = []
        for args in examples:
            r = subprocess.run([COILCTL, *args, "--json"], capture_output=True, text=True,
                               timeout=30)
            self.assertEqual(r.returncode, 0, f"{args}: {r.stderr}")
            outputs.append(json.loads(r.stdout))
        # The second is the first's olsen1999 row, to the mas it is printed with: the same axes.
        for name, merayo, olsen in zip(("d12", "d13", "d23"),
                                       *(o["deviations"].values() for o in outputs)):
            self.assertAlmostEqual(merayo, olsen, delta=0.01, msg=name)


class CertificateParser(html.parser.HTMLParser):
    """The parts of a certificate page a test checks: the cells that name a number of the fit
    (data-fit, data-sigma) with their text, the shaded rows of down-weighted points, and every
    element that would load something (src, href, script, link)."""

    def __init__(self):
        super().__init__()
        self.cells, self.down_rows, self.loads, self.text = [], 0, [], []
        self._cell = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "td" and "data-fit" in a:
            self._cell = {"fit": a["data-fit"], "sigma": a.get("data-sigma"), "text": ""}
        if tag == "tr" and a.get("class") == "down":
            self.down_rows += 1
        if tag in ("script", "link", "iframe", "img") or "src" in a or "href" in a:
            self.loads.append((tag, attrs))

    def handle_endtag(self, tag):
        if tag == "td" and self._cell is not None:
            self.cells.append(self._cell)
            self._cell = None

    def handle_data(self, data):
        self.text.append(data)
        if self._cell is not None:
            self._cell["text"] += data


def resolve(document, pointer):
    """The value at a JSON pointer (RFC 6901)."""
    value = document
    for token in pointer.split("/")[1:]:
        token = token.replace("~1", "/").replace("~0", "~")
        value = value[int(token)] if isinstance(value, list) else value[token]
    return value


def decimals(text):
    return len(text.split(".")[1]) if "." in text else 0


class CoilCalibrationCliTest(unittest.TestCase):
    """`coilctl coil` on the simulated facility whose hidden coil differs from the configured one
    (coil_calibration_config): calibrate with the scalar magnetometer, apply, history and revert;
    and the certificates of that fit and of a sensor fit, rendered by headless Chromium."""

    DIRECTIONS = 100  # the acceptance test in test_coild.py takes 400; 100 keep this one quick
    SIGMA_NT, SHELL_NT = 0.05, 50000.0  # the scalar magnetometer's noise, the sweep's field

    @classmethod
    def setUpClass(cls):
        cls.cfg = coil_calibration_config()
        cls.coild = start_coild(COILD, cls.cfg)
        cls.addClassCleanup(cls.coild.stop)
        # The certificates and their screenshots stay in TEST_OUTPUT_DIR (ctest gives the build
        # tree's) for a person to look at; without it they go with the run.
        cls.out = os.environ.get("TEST_OUTPUT_DIR")
        if cls.out:
            os.makedirs(cls.out, exist_ok=True)
        else:
            cls.out = tempfile.mkdtemp(prefix="coilctl-certificates-")
            cls.addClassCleanup(shutil.rmtree, cls.out, ignore_errors=True)
        cls.certificate = os.path.join(cls.out, "coil-certificate.html")
        r = cls.ctl("--json", "coil", "calibrate", "--scalar", "scalar",
                    "--fibonacci", str(cls.DIRECTIONS), "--report", cls.certificate)
        if r.returncode != 0:
            raise AssertionError(f"coil calibrate: {r.stdout}\n{r.stderr}\n{cls.coild.log()}")
        cls.fit = json.loads(r.stdout)

    @classmethod
    def ctl(cls, *args):
        return subprocess.run([COILCTL, "--port", str(cls.coild.port), *args], cwd=cls.out,
                              capture_output=True, text=True, timeout=120)

    def ok(self, *args):
        r = self.ctl(*args)
        self.assertEqual(r.returncode, 0, f"coilctl {' '.join(args)}: {r.stdout}\n{r.stderr}")
        return r

    def test_fit_recovers_the_hidden_coil(self):
        fit = self.fit
        self.assertEqual((fit["method"], fit["magnetometer"], fit["points"]),
                         ("coil-scalar", "scalar", self.DIRECTIONS))
        # As the acceptance test in test_coild.py; the configured coil is 2000 ppm off.
        assert_coil_fit_within_floors(self, fit, self.cfg, self.DIRECTIONS, self.SIGMA_NT, self.SHELL_NT)
        self.assertTrue(fit["calibration_id"].startswith("coil-"))

    def test_apply_history_revert(self):
        cal_id = self.fit["calibration_id"]
        self.assertIn(cal_id, self.ok("coil", "apply", cal_id).stdout)
        history = json.loads(self.ok("--json", "coil", "history").stdout)
        self.assertEqual([(c["action"], c["calibration_id"]) for c in history["changes"]],
                         [("apply", cal_id)])
        self.assertEqual(history["coil"], self.fit["coil"])
        table = self.ok("coil", "history").stdout
        self.assertIn(cal_id, table)
        self.assertIn(f"{self.fit['coil']['scale_nT_per_A'][0]:.5f}", table)

        self.assertIn(cal_id, self.ok("coil", "revert", cal_id).stdout)
        history = json.loads(self.ok("--json", "coil", "history").stdout)
        self.assertEqual([c["action"] for c in history["changes"]], ["apply", "revert"])
        self.assertEqual(history["coil"], self.fit["coil_before"])

    def test_readable_summary(self):
        r = self.ok("coil", "calibrate", "--scalar", "scalar", "--fibonacci", "30", "--samples", "2")
        for text in ("nT/A", "ppm", "gamma1", "arcsec", "background", "down-weighted",
                     "coilctl coil apply coil-"):
            self.assertIn(text, r.stdout)

    def test_errors_and_exit_codes(self):
        for args in (("coil", "apply", "coil-nonesuch-1"), ("coil", "revert", "coil-nonesuch-1"),
                     # a scalar magnetometer cannot give a coil-vector fit: refused after the sweep
                     ("coil", "calibrate", "--vector", "scalar", "--fibonacci", "12")):
            with self.subTest(args=args):
                r = self.ctl(*args)
                self.assertEqual(r.returncode, 3, f"{r.stdout}\n{r.stderr}")
                self.assertIn("-32602", r.stderr)
        for args in (("coil", "calibrate"), ("coil", "calibrate", "--scalar", "scalar", "--vector", "probe"),
                     ("coil", "apply"), ("coil",)):
            with self.subTest(args=args):
                r = self.ctl(*args)
                self.assertEqual(r.returncode, 1, f"{r.stdout}\n{r.stderr}")
                self.assertNotEqual(r.stderr.strip(), "")

    def check_certificate(self, page, fit, expected_pointers, name):
        """Renders `page` in headless Chromium and checks the screenshot is not blank; checks that
        every number the page names by a data-fit pointer is that number of `fit` (and its 1σ),
        that `expected_pointers` are among them, and that the page loads nothing."""
        png = os.path.join(self.out, name + ".png")
        with tempfile.TemporaryDirectory() as profile:
            r = subprocess.run([CHROMIUM, "--headless=new", "--no-sandbox", "--disable-gpu",
                                f"--user-data-dir={profile}", f"--screenshot={png}",
                                "--window-size=1200,1600", "file://" + os.path.abspath(page)],
                               capture_output=True, text=True, timeout=120)
        self.assertEqual(r.returncode, 0, r.stderr)
        print(f"\n{name} screenshot: {png}")
        with open(png, "rb") as f:
            self.assertGreater(distinct_colours(f.read())[2], 100, "the screenshot looks blank")

        parser = CertificateParser()
        with open(page, encoding="utf-8") as f:
            parser.feed(f.read())
        self.assertEqual(parser.loads, [], "a certificate is self-contained")
        found = {c["fit"] for c in parser.cells}
        self.assertLessEqual(set(expected_pointers), found)
        for cell in parser.cells:
            with self.subTest(cell=cell["fit"]):
                shown, _, shown_sigma = cell["text"].partition("±")
                value = resolve(fit, cell["fit"])
                if cell["sigma"] is None:
                    self.assertTrue(math.isclose(float(shown), value, rel_tol=1e-8, abs_tol=1e-12),
                                    f"{cell['text']} for {value}")
                    continue
                # value ± σ to the same decimal place: each within half its last digit.
                half_digit = 0.5 * 10 ** -decimals(shown.strip()) * (1 + 1e-9)
                self.assertLessEqual(abs(float(shown) - value), half_digit, cell["text"])
                self.assertLessEqual(abs(float(shown_sigma) - resolve(fit, cell["sigma"])), half_digit,
                                     cell["text"])
        return parser, " ".join(parser.text)

    def test_coil_certificate(self):
        fit = self.fit
        expected = [f"/scale_nT_per_A/{i}" for i in range(3)] + \
                   [f"/background_nT/{i}" for i in range(3)] + \
                   ["/axes/gamma1", "/axes/xi1", "/axes/xi2", "/residual_rms_nT"] + \
                   [f"/values/{name}/values/0" for name in fit["values"]
                    if name.startswith("axes.conventions.") and not name.endswith("_sigma")]
        parser, text = self.check_certificate(self.certificate, fit, expected, "coil-certificate")
        for words in ("Calibration certificate", fit["calibration_id"], "coil-scalar", "scalar",
                      "facility.json, hash", "coild 0.", "Fibonacci sphere"):
            self.assertIn(words, text)
        self.assertRegex(text, r"hash\s+[0-9a-f]{16}")
        # Every down-weighted point is shaded in the table of points.
        self.assertEqual(parser.down_rows, sum(1 for w in fit["weights"] if w < 1))
        self.assertGreater(parser.down_rows, 0)

    def test_sensor_certificate(self):
        self.ok("sweep", "--shells", "50000", "--fibonacci", "40", "--samples", "2",
                "--magnetometer", "dut", "--out", "dut-sweep.json")
        page = os.path.join(self.out, "sensor-certificate.html")
        report = os.path.join(self.out, "sensor-fit.json")
        self.ok("calibrate", "dut-sweep.json", "--report", page)
        fit = json.loads(self.ok("--json", "calibrate", "dut-sweep.json", "--report", report).stdout)
        with open(report) as f:
            self.assertEqual(json.load(f), fit)  # a .json report is the fit as it came
        expected = [f"/p/{i}" for i in range(3)] + [f"/offsets_EU/{i}" for i in range(3)] + \
                   [f"/values/{name}/values/{i}" for name in fit["values"]
                    if name.startswith("conventions.") for i in range(3)]
        parser, text = self.check_certificate(page, fit, expected, "sensor-certificate")
        for words in ("Magnetometer dut", "coil-sim,simulated magnetometer,dut", "vector",
                      "ringed in the charts"):
            self.assertIn(words, text)
        # The points the fit names as down-weighted (by position) are the rows shaded.
        self.assertEqual(parser.down_rows, fit["downweighted_points"])
        self.assertEqual(parser.down_rows, len(fit["values"]["downweighted"]["values"]))


if __name__ == "__main__":
    unittest.main()
