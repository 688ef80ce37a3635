"""A real Prometheus (Debian's `prometheus`, on loopback, for a bounded time) scrapes coild's
/metrics every second; its query API must then hold what coild exposes: every magnetometer's
output in EU (the uncalibrated `dut` too), the progress of a finished sweep and profile, the build
info with the repository's VERSION and the start time. The exposition itself passes promtool.

Environment: COILD names coild. Run with /usr/bin/python3 -m unittest test_prometheus.
"""
import json
import os
import subprocess
import time
import unittest
import urllib.parse
import urllib.request

from coild_test_support import REPO, Daemon, free_port, scratch_dir
from coild_client import Client

COILD = os.environ.get("COILD", "coild")
PROMETHEUS = "/usr/bin/prometheus"
SCRAPE_S = 1
DEADLINE_S = 60.0  # for Prometheus to start and hold a scrape with every series


def http_get(url, timeout=5.0):
    with urllib.request.urlopen(url, timeout=timeout) as r:
        return r.read()


def query(prom_port, expr):
    """The instant vector of `expr`: {frozenset(labels without __name__): value}."""
    url = f"http://127.0.0.1:{prom_port}/api/v1/query?" + urllib.parse.urlencode({"query": expr})
    body = json.loads(http_get(url))
    assert body["status"] == "success", body
    return {frozenset((k, v) for k, v in s["metric"].items() if k != "__name__"):
            float(s["value"][1]) for s in body["data"]["result"]}


class PrometheusScrapeTest(unittest.TestCase):
    def test_a_real_prometheus_scrapes_the_metrics(self):
        port, http_port, prom_port = free_port(), free_port(), free_port()
        before = time.time()
        d = Daemon(COILD, ["--listen", f"127.0.0.1:{port}", "--http-listen",
                           f"127.0.0.1:{http_port}"], port=port)
        d.wait_port(http_port)
        after = time.time()
        prom = None
        try:
            with Client(port=d.port, owner="prometheus-test", timeout=30) as c, c.control():
                c.field_set([20000.0, -5000.0, 30000.0], wait=True)
                with c.sweep([50000.0], {"kind": "fibonacci", "count": 3}, "dut", samples=2) as s:
                    for progress in s:
                        pass
                self.assertEqual(progress.state, "done")
                loaded = c.profile_load(csv="t_s,Bx_nT,By_nT,Bz_nT\n0,20000,0,30000\n"
                                            "0.5,21000,0,30000\n1,22000,0,30000\n")
                c.profile_play(loaded.profile_id)
                deadline = time.monotonic() + 30
                while c.profile_status().state != "done":
                    self.assertLess(time.monotonic(), deadline, "the profile did not finish")
                    time.sleep(0.1)
                # The field is held now: what the magnetometers give changes only by noise.
                reads = {name: c.magnetometer_read(name, samples=20)
                         for name in ("dut", "reference")}

            text = http_get(f"http://127.0.0.1:{http_port}/metrics").decode()
            check = subprocess.run(["promtool", "check", "metrics"], input=text, text=True,
                                   capture_output=True, timeout=30)
            self.assertEqual(check.returncode, 0, check.stdout + check.stderr)

            workdir = scratch_dir("prometheus-")
            config = os.path.join(workdir, "prometheus.yml")
            with open(config, "w") as f:
                f.write(f"global:\n  scrape_interval: {SCRAPE_S}s\n  scrape_timeout: {SCRAPE_S}s\n"
                        "scrape_configs:\n  - job_name: coild\n    static_configs:\n"
                        f"      - targets: ['127.0.0.1:{http_port}']\n")
            log = open(os.path.join(workdir, "prometheus.log"), "wb")
            prom = subprocess.Popen(
                [PROMETHEUS, f"--config.file={config}", f"--storage.tsdb.path={workdir}/tsdb",
                 f"--web.listen-address=127.0.0.1:{prom_port}"],
                cwd=workdir, stdout=log, stderr=subprocess.STDOUT)
            deadline = time.monotonic() + DEADLINE_S
            while True:
                self.assertIsNone(prom.poll(), "prometheus exited")
                try:
                    eu = query(prom_port, "coild_magnetometer_eu")
                    if query(prom_port, 'up{job="coild"}') and len(eu) == 6:
                        break
                except OSError:
                    pass  # not listening yet
                self.assertLess(time.monotonic(), deadline,
                                open(os.path.join(workdir, "prometheus.log")).read()[-3000:])
                time.sleep(0.2)

            self.assertEqual(list(query(prom_port, 'up{job="coild"}').values()), [1.0])
            for name, read in reads.items():
                for i, axis in enumerate("xyz"):
                    value = eu[frozenset({("job", "coild"), ("instance", f"127.0.0.1:{http_port}"),
                                          ("name", name), ("axis", axis)})]
                    # One sample against the mean of 20: within a few σ of the sensor's noise.
                    self.assertAlmostEqual(value, read.eu_mean[i],
                                           delta=6 * read.eu_std[i] + 1e-6 * abs(read.eu_mean[i]),
                                           msg=f"{name} {axis}")
            # The uncalibrated dut has EU only; the calibrated reference also its field.
            sources = {dict(k)["source"] for k in query(prom_port, "coild_field_tesla")}
            self.assertIn("reference", sources)
            self.assertNotIn("dut", sources)
            self.assertEqual(list(query(prom_port, "coild_sweep_progress_ratio").values()), [1.0])
            self.assertEqual(list(query(prom_port, "coild_profile_progress_ratio").values()), [1.0])
            with open(os.path.join(REPO, "VERSION")) as f:
                version = f.read().strip()
            info = query(prom_port, "coild_build_info")
            self.assertEqual([dict(k)["version"] for k in info], [version])
            self.assertEqual(list(info.values()), [1.0])
            [start] = query(prom_port, "coild_start_time_seconds").values()
            self.assertGreaterEqual(start, before - 1.0)
            self.assertLessEqual(start, after + 1.0)
        finally:
            if prom is not None:
                prom.terminate()
                try:
                    prom.wait(30)
                except subprocess.TimeoutExpired:
                    prom.kill()
                    prom.wait()
            self.assertEqual(d.stop(), 0, d.log())


if __name__ == "__main__":
    unittest.main()
