"""The web dashboard (daemon/web, served by coild's HTTP listener) in a real browser.

coild runs the built-in simulated facility with `--listen` (the TCP API, used here as an
independent check) and `--http-listen` (the page and its WebSocket). Headless Chromium is driven
through chromedriver with the W3C WebDriver HTTP protocol, in Python's standard library.

Environment: COILD names the binary; CHROMEDRIVER and CHROMIUM override /usr/bin/chromedriver and
/usr/bin/chromium; screenshots go to TEST_OUTPUT_DIR when it is set, else to a new temporary
directory (kept, and printed). Run with /usr/bin/python3.
"""
import base64
import json
import os
import re
import signal
import subprocess
import tempfile
import time
import unittest
import urllib.error
import urllib.request

from coild_test_support import (Daemon, distinct_colours, free_port, load_config, scratch_dir,  # python/ on sys.path
                                write_config)
from coild_client import Client, CoildError

COILD = os.environ["COILD"]
CHROMEDRIVER = os.environ.get("CHROMEDRIVER", "/usr/bin/chromedriver")
CHROMIUM = os.environ.get("CHROMIUM", "/usr/bin/chromium")
REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
WEB_DIR = os.path.join(REPO, "daemon", "web")
CHART_JS = "/usr/share/javascript/chart.js/chart.min.js"
SIM_JSON = os.path.join(REPO, "config", "sim.json")
BROWSER_ARGS = ["--headless=new", "--no-sandbox", "--disable-gpu", "--window-size=1280,1000"]
ELEMENT_KEY = "element-6066-11e4-a52e-4f735466cecf"

TARGET = [20000.0, -5000.0, 30000.0]   # nT, what the operator sets through the page
CURRENT_TOL_A = 1e-6                   # page value (data-value) against facility.status
TEXT_TOL_A = 1e-5                      # the page shows 5 decimals


def output_dir():
    d = os.environ.get("TEST_OUTPUT_DIR")
    if d:
        os.makedirs(d, exist_ok=True)
        return d
    if not hasattr(output_dir, "tmp"):
        output_dir.tmp = tempfile.mkdtemp(prefix="coild-dashboard-")  # kept: the path is printed
    return output_dir.tmp


def http_get(url, timeout=10.0):
    with urllib.request.urlopen(url, timeout=timeout) as r:
        return r.status, r.headers.get("Content-Type", ""), r.read()


def wait_until(predicate, timeout, what, interval=0.1):
    """predicate() until it returns something truthy; its last value or exception in the failure."""
    deadline = time.monotonic() + timeout
    last = None
    while True:
        try:
            value = predicate()
            if value:
                return value
            last = value
        except Exception as e:  # noqa: BLE001 - kept for the message
            last = e
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}; last: {last!r}")
        time.sleep(interval)




# ---------------------------------------------------------------- W3C WebDriver over urllib

class WebDriverError(AssertionError):
    pass


class Browser:
    """One WebDriver session of headless Chromium."""

    def __init__(self, driver_url, profile_dir):
        self.base = driver_url
        caps = {"capabilities": {"alwaysMatch": {
            "browserName": "chrome",
            "goog:chromeOptions": {"binary": CHROMIUM,
                                   "args": BROWSER_ARGS + [f"--user-data-dir={profile_dir}"]},
            "goog:loggingPrefs": {"browser": "ALL"},
        }}}
        value = self._request("POST", "/session", caps, timeout=60)
        self.session = value["sessionId"]
        self.path = f"/session/{self.session}"

    def _request(self, method, path, body=None, timeout=30):
        data = json.dumps(body if body is not None else {}).encode() if method == "POST" else None
        req = urllib.request.Request(self.base + path, data=data, method=method,
                                     headers={"Content-Type": "application/json; charset=utf-8"})
        try:
            with urllib.request.urlopen(req, timeout=timeout) as r:
                payload = json.loads(r.read() or b"{}")
        except urllib.error.HTTPError as e:
            try:
                value = json.loads(e.read() or b"{}").get("value", {})
            except ValueError:
                value = {}
            raise WebDriverError(f"{method} {path}: {e.code} {value.get('error')}: "
                                 f"{str(value.get('message', ''))[:500]}") from None
        return payload.get("value")

    def cmd(self, method, path, body=None, timeout=30):
        return self._request(method, self.path + path, body, timeout)

    def quit(self):
        try:
            self._request("DELETE", self.path, timeout=20)
        except Exception:  # noqa: BLE001 - cleanup goes on
            pass

    def get(self, url):
        self.cmd("POST", "/url", {"url": url}, timeout=60)

    def js(self, script, *args):
        return self.cmd("POST", "/execute/sync", {"script": script, "args": list(args)})

    def find(self, css):
        return self.cmd("POST", "/element", {"using": "css selector", "value": css})[ELEMENT_KEY]

    def click(self, css):
        self.cmd("POST", f"/element/{self.find(css)}/click")

    def type(self, css, text):
        e = self.find(css)
        self.cmd("POST", f"/element/{e}/clear")
        self.cmd("POST", f"/element/{e}/value", {"text": str(text)})

    def text(self, element_id):
        return self.js("const e = document.getElementById(arguments[0]); return e ? e.textContent : null;",
                       element_id)

    def value(self, element_id):
        """An element's data-value (the full-precision number behind its text), as a float."""
        v = self.js("const e = document.getElementById(arguments[0]); return e ? e.dataset.value : null;",
                    element_id)
        return float(v) if v not in (None, "") else None

    def data(self, element_id, key):
        return self.js("const e = document.getElementById(arguments[0]); return e ? e.dataset[arguments[1]] : null;",
                       element_id, key)

    def screenshot(self):
        return base64.b64decode(self.cmd("GET", "/screenshot", timeout=60))

    def console(self):
        try:
            return self.cmd("POST", "/se/log", {"type": "browser"})
        except WebDriverError:
            return []


def parse_number(text):
    """The number in the page's text ("−0.65000", "44 003.2")."""
    t = text.replace("\u2212", "-").replace("\u2009", "").replace(",", "").strip()
    return float(re.match(r"[-+]?[0-9.]+(?:e[-+]?\d+)?", t).group(0))


class BrowserCase(unittest.TestCase):
    """One coild (simulated facility) and one chromedriver per class; browsers per test."""

    token = None  # api.token of the class's coild (None: the built-in facility, no token)

    @classmethod
    def setUpClass(cls):
        cls.api_port, cls.http_port = free_port(), free_port()
        cls.config_args = []
        if cls.token is not None:
            cfg = load_config(SIM_JSON)
            cfg["api"]["token"] = cls.token
            cls.config_args = ["--config", write_config(cfg, scratch_dir())]
        cls.start_daemon()
        cls.url = f"http://127.0.0.1:{cls.http_port}/"

        cls.driver_dir = scratch_dir("coild-chromedriver-")
        cls.driver_port = free_port()
        cls.driver_log = open(os.path.join(cls.driver_dir, "chromedriver.log"), "wb")
        # Its own process group, so that cleanup also ends the Chromium processes it started.
        cls.driver = subprocess.Popen([CHROMEDRIVER, f"--port={cls.driver_port}"], cwd=cls.driver_dir,
                                      stdout=cls.driver_log, stderr=subprocess.STDOUT, start_new_session=True)
        cls.addClassCleanup(cls._stop_driver)
        cls.driver_url = f"http://127.0.0.1:{cls.driver_port}"
        wait_until(lambda: json.loads(http_get(cls.driver_url + "/status", 2)[2])["value"]["ready"],
                   20, "chromedriver to be ready")

    @classmethod
    def start_daemon(cls):
        """coild on the class's two ports (again after a stop: the page reconnects to the same)."""
        cls.daemon = Daemon(COILD, [*cls.config_args, "--listen", f"127.0.0.1:{cls.api_port}",
                                    "--http-listen", f"127.0.0.1:{cls.http_port}"], port=cls.api_port)
        cls.addClassCleanup(cls.daemon.stop)
        cls.daemon.wait_port(cls.http_port)

    @classmethod
    def _stop_driver(cls):
        try:
            os.killpg(cls.driver.pid, signal.SIGTERM)
        except ProcessLookupError:
            pass
        try:
            cls.driver.wait(10)
        except subprocess.TimeoutExpired:
            pass
        try:
            os.killpg(cls.driver.pid, signal.SIGKILL)  # whatever of the group is left
        except ProcessLookupError:
            pass
        cls.driver.wait()
        cls.driver_log.close()

    def setUp(self):
        self.browsers = []
        self.api = self.api_client()
        # Every test starts with no fault latched, the coils at 0 A and nobody holding control.
        self.api.call("control.acquire", {"owner": "test-reset", "force": True})
        self.api.call("fault.clear")
        self.api.call("currents.set", {"I_A": [0.0, 0.0, 0.0], "wait": True, "timeout_s": 30}, timeout=60)
        self.api.call("control.release")

    def api_client(self):
        c = Client("127.0.0.1", self.api_port, token=self.token, timeout=30.0)
        self.addCleanup(c.close)
        return c

    def tearDown(self):
        # Diagnostics of a failure; the browsers themselves close in their cleanups, on every path.
        if getattr(self._outcome, "success", True):
            return
        for b in self.browsers:
            for entry in b.console()[-30:]:
                print("browser console:", entry.get("level"), entry.get("message"))
        print("coild stderr (tail):", self.daemon.log(2000))

    # ---- helpers
    def new_browser(self):
        b = Browser(self.driver_url, scratch_dir("coild-chromium-"))
        self.addCleanup(b.quit)
        self.browsers.append(b)
        return b

    def wait_connected(self, b, timeout=20):
        wait_until(lambda: b.data("state", "state") not in (None, "", "unknown")
                   and b.text("conn") == "connected" and b.text("holder") not in ("—", None),
                   timeout, "the page to connect and show the state")

    def open_browser(self):
        b = self.new_browser()
        b.get(self.url)
        self.wait_connected(b)  # the page has a session's status: state shown, control rendered
        return b

    def status(self):
        return self.api.call("facility.status")

    def take_control_in_page(self, b, owner):
        b.type("#owner", owner)
        b.click("#take-control")
        wait_until(lambda: b.data("holder", "mine") == "true", 10, f"the page to hold control as {owner}")
        self.assertEqual(self.status()["control"]["owner"], owner)
        self.assertIn(owner, b.text("holder"))

    def set_field_in_page(self, b, B):
        for axis, v in zip("xyz", B):
            b.type(f"#field-{axis}", f"{v:g}")
        b.click("#set-field")

    def save_screenshot(self, b, name):
        png = b.screenshot()
        path = os.path.join(output_dir(), name)
        with open(path, "wb") as f:
            f.write(png)
        print(f"\nscreenshot: {path} ({len(png)} bytes)")
        return path, png


class DashboardTest(BrowserCase):
    """The built-in simulated facility, no token."""

    def test_serves_page_assets_and_metrics(self):
        for path, name, kind in (("/", "index.html", "text/html"), ("/dashboard.js", "dashboard.js", "javascript"),
                                 ("/dashboard.css", "dashboard.css", "text/css")):
            status, ctype, body = http_get(self.url.rstrip("/") + path)
            self.assertEqual(status, 200, path)
            self.assertIn(kind, ctype, path)
            with open(os.path.join(WEB_DIR, name), "rb") as f:
                self.assertEqual(body, f.read(), f"{path} is not daemon/web/{name} as embedded (rebuild coild?)")
            # Nothing from elsewhere: no CDN, no absolute or protocol-relative URL to load.
            self.assertNotRegex(body, rb"(?i)(src|href)\s*=\s*[\"']?(https?:)?//", path)
            self.assertNotRegex(body, rb"(?i)url\(\s*[\"']?(https?:)?//", path)
        status, ctype, body = http_get(self.url + "vendor/chart.min.js")
        self.assertEqual(status, 200)
        self.assertIn("javascript", ctype)
        self.assertIn(b"Chart.js v3.9.1", body[:200])
        if os.path.exists(CHART_JS):
            with open(CHART_JS, "rb") as f:
                self.assertEqual(body, f.read())
        status, ctype, body = http_get(self.url + "metrics")
        self.assertEqual(status, 200)
        self.assertIn("text/plain", ctype)
        samples = [line for line in body.decode().splitlines() if line and not line.startswith("#")]
        self.assertTrue(samples, "no samples in /metrics")
        for line in samples:
            self.assertRegex(line, r"^[A-Za-z_:][A-Za-z0-9_:]*(\{.*\})? ([-+]?[0-9.eE+-]+|[-+]?Inf|NaN)( -?\d+)?$")

    def test_history_from_before_the_page_survives_a_reload(self):
        # A field set before any page is open; coild's ring buffer has it at 10 Hz.
        earlier = [15000.0, 2500.0, 35000.0]
        self.api.call("control.acquire", {"owner": "history-test"})
        self.api.call("field.set", {"B_nT": earlier, "wait": True, "timeout_s": 60}, timeout=90)
        self.api.call("control.release")
        history = lambda: json.loads(http_get(self.url + "history")[2])
        h = wait_until(lambda: (lambda h: h if h["t"][-1] - h["t"][0] >= 5.0 else None)(history()),
                       20, "5 s of history in coild")
        self.assertAlmostEqual((len(h["t"]) - 1) / (h["t"][-1] - h["t"][0]), 10.0, delta=0.5)
        self.assertIn(earlier, h["target_nT"])
        self.assertEqual([m["unit"] for m in h["magnetometers"]], ["EU", "nT"])  # dut, reference

        b = self.open_browser()
        # The uncalibrated dut in a section of its own, in EU; the reference under nT.
        parent = "return document.getElementById(arguments[0]).parentNode.id;"
        wait_until(lambda: b.js(parent, "mag-dut-row") == "mag-eu-rows", 10, "dut's EU section")
        self.assertEqual(b.js(parent, "mag-reference-row"), "mag-rows")
        dut_eu = self.api.call("magnetometer.read", {"name": "dut", "samples": 10})["eu_mean"]
        wait_until(lambda: abs(b.value("mag-dut-x") - dut_eu[0]) < 5.0, 10, "dut's EU reading")
        # Target − measured for the calibrated reference only, from coild's history on: the
        # median over the samples held at `earlier` agrees with the history's own.
        self.assertIsNone(b.js("return document.getElementById('plot-res-mag-dut');"))
        ref = next(m["values"] for m in h["magnetometers"] if m["name"] == "reference")
        want = sorted(tg[0] - r[0] for tg, r in zip(h["target_nT"], ref) if tg == earlier and r)
        got = sorted(b.js(
            "const f = Chart.getChart(document.getElementById('plot-field')).data.datasets[3].data;"
            "const r = Chart.getChart(document.getElementById('plot-res-mag-reference'))"
            ".data.datasets[0].data;"
            "return r.filter((p, k) => p.x < -3 && p.y !== null && f[k].y === arguments[0])"
            ".map(p => p.y);", earlier[0]))
        self.assertGreater(len(got), 20)
        self.assertAlmostEqual(got[len(got) // 2], want[len(want) // 2], delta=3.0)
        x_target = ("const c = Chart.getChart(document.getElementById('plot-field'));"
                    "return c.data.datasets[3].data.filter(p => p.y !== null && p.x < -arguments[0])"
                    ".map(p => p.y);")
        for load in ("open", "reload"):
            with self.subTest(load=load):
                # The page plots more than it has been open for: what coild held before it.
                held = history()
                span = held["t"][-1] - held["t"][0]
                wait_until(lambda: float(b.data("plot-field", "historyS") or 0) >= span - 1.0, 10,
                           f"the page to plot coild's {span:.1f} s of history")
                self.assertIn(earlier[0], b.js(x_target, 3.0))
                b.js("location.reload();")
                time.sleep(0.5)  # the old page goes; wait_connected then sees the new one
                self.wait_connected(b)
        # The window: 1 minute, or 10.
        window = "return Chart.getChart(document.getElementById('plot-field')).options.scales.x.min;"
        self.assertEqual(b.js(window), -60)
        b.js("const s = document.getElementById('plot-window'); s.value = '600';"
             "s.dispatchEvent(new Event('change'));")
        self.assertEqual(b.js(window), -600)

    def test_operator_takes_control_and_sets_field(self):
        b = self.open_browser()
        self.assertEqual(b.text("holder").strip(), "nobody")
        self.take_control_in_page(b, "dash-operator")

        self.set_field_in_page(b, TARGET)
        # The API sees the new set-point and settles on it...
        st = wait_until(lambda: (lambda s: s if s["state"] == "holding" and s["settled"]
                                 and s["target_nT"] == TARGET else None)(self.status()),
                        30, "coild to hold the new field")
        # ...and the page shows it: state, target, and the currents coild reports.
        wait_until(lambda: b.text("state") == "holding", 10, "the page to show holding")
        self.assertEqual(b.data("state", "state"), "holding")
        for i, axis in enumerate("xyz"):
            self.assertEqual(b.value(f"target-{axis}"), TARGET[i])
        wait_until(lambda: all(abs(b.value(f"current-{a}") - st["commanded_A"][i]) <= CURRENT_TOL_A
                               for i, a in enumerate("xyz")), 10, "the page's currents to match facility.status")
        st = self.status()
        for i, axis in enumerate("xyz"):
            self.assertAlmostEqual(b.value(f"current-{axis}"), st["commanded_A"][i], delta=CURRENT_TOL_A)
            self.assertAlmostEqual(parse_number(b.text(f"current-{axis}")), st["commanded_A"][i], delta=TEXT_TOL_A)
            measured = b.value(f"current-{axis}-measured")
            if st["measured_A"][i] is not None:
                self.assertAlmostEqual(measured, st["measured_A"][i], delta=1e-3)
            readback_field = b.value(f"readback-{axis}")
            self.assertAlmostEqual(readback_field, st["field_nT"][i], delta=5.0)
        # Not a round trip through the page alone: the currents are what the field needs
        # (about (B - B_bg) / 10000 nT/A on the simulated coils), well away from zero.
        for i in range(3):
            want = (TARGET[i] - st["background_nT"][i]) / 10000.0
            self.assertAlmostEqual(st["commanded_A"][i], want, delta=0.01)
        self.assertEqual(b.text("error"), "")
        self.assertIn("field.set accepted", b.text("result"))

        # Let the plots collect a few seconds, then keep a picture of the page.
        time.sleep(4)
        _, png = self.save_screenshot(b, "dashboard-holding.png")
        b.get("about:blank")
        blank = b.screenshot()
        width, height, colours = distinct_colours(png)
        print(f"screenshot {width}x{height}, {colours} distinct colours; blank page {len(blank)} bytes")
        self.assertEqual(width, 1280)
        self.assertGreater(colours, 200, "the screenshot looks blank")
        self.assertGreater(len(png), 10 * len(blank), "the screenshot is hardly bigger than a blank page's")

        # Release through the page: nobody holds control.
        b.get(self.url)
        wait_until(lambda: b.text("conn") == "connected", 20, "the page to reconnect")
        # A reloaded page is a new connection: it does not hold control until it takes it again.
        self.take_control_in_page(b, "dash-operator")
        b.click("#release-control")
        wait_until(lambda: self.status()["control"] is None, 10, "control to be released")
        wait_until(lambda: b.text("holder").strip() == "nobody", 10, "the page to show nobody holds control")

    def test_page_without_control_is_refused(self):
        # A script holds control through the TCP API and holds a field.
        self.api.call("control.acquire", {"owner": "bench-script", "lease_s": 600})
        held = [10000.0, 0.0, 0.0]
        self.api.call("field.set", {"B_nT": held, "wait": True, "timeout_s": 30})
        before = self.status()
        self.assertEqual(before["state"], "holding")

        b = self.open_browser()
        wait_until(lambda: "bench-script" in b.text("holder"), 10, "the page to name the holder")
        self.assertEqual(b.data("holder", "mine"), "false")
        self.assertIn("bench-script", b.text("lock-note"))

        # Taking control without force is refused, naming the holder.
        b.type("#owner", "dash-operator")
        b.click("#take-control")
        wait_until(lambda: "bench-script" in b.text("error"), 10, "the refused acquire to be shown")
        self.assertEqual(b.data("error", "code"), "-32003")

        # A write attempted anyway goes to coild and its refusal is shown, naming the holder.
        b.js("document.getElementById('error').dataset.code = '';")
        self.set_field_in_page(b, TARGET)
        wait_until(lambda: b.data("error", "code") == "-32003", 10, "the page to show the refusal")
        err = b.text("error")
        self.assertIn("field.set refused", err)
        self.assertIn("bench-script", err)
        self.assertEqual(b.data("error", "holder"), "bench-script")
        self.save_screenshot(b, "dashboard-refused.png")
        for button, method in (("#zero", "field.zero"), ("#fault-clear", "fault.clear")):
            b.js("document.getElementById('error').dataset.code = '';")
            b.click(button)
            wait_until(lambda: b.data("error", "code") == "-32003", 10, f"{method} to be refused")
            self.assertIn(f"{method} refused", b.text("error"))
        b.click("#release-control")
        wait_until(lambda: b.data("error", "code") == "-32012", 10, "release to be refused")

        # Nothing changed: the field, the currents and the holder are as the script left them.
        time.sleep(1.0)
        after = self.status()
        self.assertEqual(after["target_nT"], held)
        self.assertEqual(after["commanded_A"], before["commanded_A"])
        self.assertEqual(after["control"]["owner"], "bench-script")
        self.assertEqual(self.api.call("field.get")["target_nT"], held)
        self.assertEqual(b.value("target-x"), held[0])

        # With force the page takes control (coild logs it), and its writes go through.
        b.click("#force")
        b.click("#take-control")
        wait_until(lambda: b.data("holder", "mine") == "true", 10, "the page to take control by force")
        self.assertEqual(self.status()["control"]["owner"], "dash-operator")
        with self.assertRaises(CoildError) as cm:
            self.api.call("field.set", {"B_nT": held})
        self.assertEqual(cm.exception.code, -32003)
        self.set_field_in_page(b, TARGET)
        wait_until(lambda: self.status()["target_nT"] == TARGET, 10, "the page's field.set to be applied")

        # The successes did not hide the refusal before them, and the list has every one.
        wait_until(lambda: "field.set accepted" in b.text("result"), 10, "the page's result")
        self.assertIn("control.release refused", b.text("error"))
        events = b.js("return [...document.querySelectorAll('#events li')]"
                      ".map(e => [e.dataset.kind, e.textContent]);")
        expected = [("result", "field.set accepted"), ("result", "control taken as dash-operator"),
                    ("refused", "control.release refused"), ("refused", "fault.clear refused"),
                    ("refused", "field.zero refused"), ("refused", "field.set refused"),
                    ("refused", "control.acquire refused")]
        self.assertEqual(len(events), len(expected), events)
        for (kind, text), (want_kind, want_text) in zip(events, expected):
            self.assertEqual(kind, want_kind, text)
            self.assertIn(want_text, text)

    def test_second_page_is_refused_while_first_holds(self):
        first = self.open_browser()
        self.take_control_in_page(first, "alice@lab")
        second = self.open_browser()
        wait_until(lambda: "alice@lab" in second.text("holder"), 10, "the second page to name the holder")
        self.assertEqual(second.data("holder", "mine"), "false")
        before = self.status()
        self.set_field_in_page(second, [-1234.0, 2345.0, -3456.0])
        wait_until(lambda: second.data("error", "code") == "-32003", 10, "the second page to be refused")
        self.assertIn("alice@lab", second.text("error"))
        time.sleep(0.5)
        after = self.status()
        self.assertEqual(after["target_nT"], before["target_nT"])
        self.assertEqual(after["commanded_A"], before["commanded_A"])
        self.assertEqual(after["control"]["owner"], "alice@lab")
        self.assertEqual(first.data("holder", "mine"), "true")


class TokenDashboardTest(BrowserCase):
    """coild with api.token: the page asks for the token; it reconnects when coild restarts."""

    token = "s3cret-token"

    def test_metrics_want_the_token(self):
        with self.assertRaises(urllib.error.HTTPError) as cm:
            http_get(self.url + "metrics")
        self.assertEqual(cm.exception.code, 401)
        req = urllib.request.Request(self.url + "metrics", headers={"Authorization": f"Bearer {self.token}"})
        with urllib.request.urlopen(req, timeout=10) as r:
            self.assertEqual(r.status, 200)

    def test_token_then_reconnect_after_restart(self):
        b = self.new_browser()
        b.get(self.url)
        wait_until(lambda: b.js("return !document.getElementById('auth-form').hidden;"), 20,
                   "the page to ask for the token")
        self.assertIn("token", b.text("auth-banner"))
        self.assertNotEqual(b.text("conn"), "connected")

        b.type("#token", "wrong-token")
        b.click("#auth")
        wait_until(lambda: "attempts left" in b.text("auth-banner"), 10, "the wrong token to be refused")
        self.assertIn("auth refused", b.text("auth-banner"))

        b.type("#token", self.token)
        b.click("#auth")
        self.wait_connected(b)
        self.take_control_in_page(b, "dash-operator")

        # coild restarts on the same ports: the page reconnects with backoff, sends the token it
        # was given again, and says that control ended with the old coild.
        self.api.close()
        self.daemon.stop()
        wait_until(lambda: "disconnected" in b.text("conn"), 15, "the page to notice the drop")
        self.start_daemon()
        self.wait_connected(b, timeout=30)
        self.assertEqual(b.text("holder").strip(), "nobody")
        self.assertIn("ended while the page was disconnected", b.text("result"))
        self.api = self.api_client()
        self.assertIsNone(self.status()["control"])
        self.take_control_in_page(b, "dash-operator")
        self.set_field_in_page(b, TARGET)
        wait_until(lambda: self.status()["target_nT"] == TARGET, 10, "the page's field.set after the reconnect")


if __name__ == "__main__":
    unittest.main()
