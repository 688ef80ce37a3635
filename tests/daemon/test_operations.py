"""Operations and security end to end (issue 29): a rebinding Host header, leases that mean what
they say (refused writes, release, followers of a long run, a lease running out under a sweep),
owner names that cannot forge log lines, and a data log on a disk that fills up (a real 256 KiB
tmpfs, mounted in a private mount namespace of its own)."""
import os
import shutil
import signal
import socket
import subprocess
import time
import unittest
import urllib.request

from coild_test_support import (SIM_JSON, Daemon, free_port, load_config, scratch_dir,
                                start_coild, wait_for, write_config)

from coild_client import (BusyError, Client, CoildError, InvalidParamsError,  # noqa: E402
                          InvalidStateError, LimitError)

COILD = os.environ.get("COILD", "coild")
COILCTL = os.environ.get("COILCTL", "coilctl")



def fast_config():
    """The built-in facility with a ramp fast enough for sweeps of a few seconds."""
    cfg = load_config(SIM_JSON)
    cfg["coil"]["limits"]["slew_A_per_s"] = 50.0
    cfg["coil"]["limits"]["compliance_V"] = 100.0
    return cfg


def http_status(port, host, upgrade=False):
    """The status code coild answers a GET of / (or a WebSocket upgrade of /ws) sent with
    `host` as its Host header, the way a browser sends the name of the page's origin."""
    lines = [f"GET {'/ws' if upgrade else '/'} HTTP/1.1", f"Host: {host}"]
    if upgrade:
        lines += ["Upgrade: websocket", "Connection: Upgrade", "Sec-WebSocket-Version: 13",
                  "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==", f"Origin: http://{host}"]
    with socket.create_connection(("127.0.0.1", port), timeout=5) as s:
        s.sendall(("\r\n".join(lines) + "\r\n\r\n").encode())
        reply = s.recv(4096).decode(errors="replace")
    return int(reply.split(" ", 2)[1])


class RebindingTest(unittest.TestCase):
    def test_a_rebound_name_gets_421_and_no_session(self):
        cfg = load_config(SIM_JSON)
        http_port = free_port()
        cfg["api"] = {"http_listen": f"127.0.0.1:{http_port}", "http_hosts": ["lab.example"]}
        daemon = start_coild(COILD, cfg)
        try:
            daemon.wait_port(http_port)
            rebound = f"attacker.example:{http_port}"
            self.assertEqual(http_status(http_port, rebound), 421)
            self.assertEqual(http_status(http_port, rebound, upgrade=True), 421)
            self.assertEqual(http_status(http_port, f"127.0.0.1:{http_port}", upgrade=True), 101)
            self.assertEqual(http_status(http_port, f"lab.example:{http_port}"), 200)
            self.assertEqual(http_status(http_port, f"localhost:{http_port}"), 200)
            self.assertIn("refused Host 'attacker.example", daemon.log())
        finally:
            daemon.stop()


class LeaseTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cfg = fast_config()
        cfg["policy"]["on_client_loss"] = "ramp_to_zero"
        cls.daemon = start_coild(COILD, cfg)
        cls.port = cls.daemon.port

    @classmethod
    def tearDownClass(cls):
        cls.daemon.stop()

    def client(self, owner):
        return Client(port=self.port, owner=owner, timeout=30.0)

    def tearDown(self):
        with self.client("cleanup") as c:
            c.control_acquire(force=True)
            try:
                c.sweep_cancel()
            except CoildError:
                pass  # no sweep runs
            c.field_zero(wait=True, timeout_s=30)
            c.control_release()

    def status(self):
        with self.client("observer") as c:
            return c.facility_status()

    def test_a_refused_write_takes_no_control(self):
        with self.client(None) as a, self.client("bob@lab") as b:
            with self.assertRaises(LimitError):
                a.field_set([1e7, 0, 0])
            self.assertIsNone(self.status().control)
            b.field_set([1000.0, 0, 0])  # not locked out by the refused write
            self.assertEqual(self.status().control.session, b.hello.session)
            b.control_release()
            # A write refused busy (a sweep running without a holder) takes nothing either.
            b.subscribe(["sweep"])
            b.sweep_start([20000.0], {"kind": "fibonacci", "count": 50}, "dut", settle_s=2.0,
                          samples=5)
            b.control_release()
            with self.assertRaises(BusyError):
                a.field_set([0, 0, 0])
            self.assertIsNone(self.status().control)

    def test_a_write_after_release_takes_the_lease_asked_for(self):
        with self.client("alice@lab") as a:
            a.control_acquire(lease_s=300)
            a.control_release()
            a.field_set([1000.0, 0, 0])
            control = self.status().control
            self.assertEqual(control.owner, "alice@lab")
            self.assertEqual(control.lease_s, 300)

    def test_a_lease_running_out_stops_the_sweep_then_ramps_to_zero(self):
        with self.client("alice@lab") as a:
            a.control_acquire(lease_s=1.5)
            a.subscribe(["sweep"])
            started = a.sweep_start([30000.0], {"kind": "fibonacci", "count": 50}, "dut",
                                    settle_s=1.0, samples=5)
            # Nobody renews (alice sends nothing; another client watches): the sweep must not go
            # on stepping without a holder.
            with self.client("observer") as o:
                final = wait_for(lambda: (lambda s: s if s.finished else None)(
                    o.sweep_status(started.sweep_id)), 20, "the sweep ended")
            self.assertEqual(final.state, "cancelled")
            self.assertIn("alice@lab", final.stopped_by)
            self.assertIn("lease of 1.5 s ran out", final.stopped_by)
            self.assertLess(final.point, 10)
            wait_for(lambda: max(map(abs, self.status().commanded_A)) == 0.0, 30,
                     "on_client_loss ramp_to_zero took the currents to 0 A")
            self.assertIsNone(self.status().control)

    def test_the_python_sweep_keeps_its_lease_while_it_follows(self):
        with self.client("alice@lab") as a:
            a.control_acquire(lease_s=1.0)
            # Only notifications arrive while it follows (poll_s is longer than the lease), so
            # nothing but its renewer keeps the lease.
            with a.sweep([20000.0], {"kind": "fibonacci", "count": 6}, "dut", settle_s=0.5,
                         samples=5, poll_s=5.0) as run:
                for status in run:
                    control = self.status().control
                    self.assertIsNotNone(control, f"control lapsed at point {status.point}")
                    self.assertEqual(control.owner, "alice@lab")
            self.assertEqual(run.status.state, "done")

    def test_coilctl_keeps_its_lease_and_fails_naming_who_cancelled(self):
        env = dict(os.environ, COILD_OWNER="alice@lab")
        args = [COILCTL, "--port", str(self.port), "--lease", "1", "sweep", "--shells", "20000",
                "--fibonacci", "6", "--settle", "0.5", "--samples", "5", "--magnetometer", "dut",
                "--out", os.path.join(scratch_dir(), "sweep.json")]
        done = subprocess.run(args, env=env, capture_output=True, text=True, timeout=120)
        self.assertEqual(done.returncode, 0, done.stderr)  # 5 s of sweep on a lease of 1 s
        self.assertNotIn("no longer held", done.stderr)

        args[args.index("--fibonacci") + 1] = "60"
        follower = subprocess.Popen(args, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                    text=True)
        with self.client("bob@lab") as b:
            wait_for(lambda: self.status().state == "sweeping", 20, "the sweep started")
            b.control_acquire(force=True)
            b.sweep_cancel()
        _, stderr = follower.communicate(timeout=60)
        self.assertNotEqual(follower.returncode, 0)
        self.assertIn("was cancelled at point", stderr)
        self.assertIn(", by bob@lab", stderr)


class EventTest(unittest.TestCase):
    def test_events_are_listed_notified_acknowledged_counted_and_kept(self):
        cfg = fast_config()
        http_port = free_port()
        cfg["api"] = {"http_listen": f"127.0.0.1:{http_port}"}
        daemon = start_coild(COILD, cfg)
        try:
            with Client(port=daemon.port, owner="alice@lab") as a, \
                    Client(port=daemon.port, owner="bob@lab") as b:
                b.subscribe(["events"])
                before = [e["id"] for e in b.event_list()]  # start-up's, before the subscription
                a.control_acquire(lease_s=0.5)
                # A write's ramping → holding is routine: no event. A sweep's start and end are.
                routine = len(a.event_list(limit=500))
                a.field_set([1000.0, 0, 0], wait=True, timeout_s=20)
                self.assertEqual(len(a.event_list(limit=500)), routine)
                with a.sweep([1000.0], {"kind": "fibonacci", "count": 2}, "dut", samples=1) as run:
                    for _ in run:
                        pass
                wait_for(lambda: b.facility_status().control is None, 10, "alice's lease ran out")
                b.control_acquire()
                a.control_acquire(force=True)
                events = a.event_list()
                codes = [e.get("code") for e in events]
                self.assertIn("state", codes)
                expired = next(e for e in events if e.get("code") == "lease_expired")
                self.assertEqual((expired["severity"], expired["source"]), ("major", "control"))
                self.assertIn("alice@lab", expired["message"])
                forced = next(e for e in events if e.get("code") == "forced_takeover")
                self.assertIn("from bob@lab by alice@lab", forced["message"])
                self.assertEqual([e["id"] for e in events], sorted(e["id"] for e in events))
                # One notification per event, in order.
                expected = [e["id"] for e in events if e["id"] not in before]
                notified = []
                while len(notified) < len(expected):
                    n = b._take_notification(lambda n: n.method == "event", 5.0)
                    self.assertIsNotNone(n, f"a notification per event; got {notified}")
                    if n.params["id"] not in before:
                        notified.append(n.params["id"])
                self.assertEqual(notified, expected)

                acked = a.event_ack(expired["id"])
                self.assertTrue(acked["acknowledged_by"].startswith("alice@lab (session "))
                self.assertEqual(a.event_list(since=expired["id"] - 1, limit=1)[0]["acknowledged_by"],
                                 acked["acknowledged_by"])
                with self.assertRaises(InvalidParamsError):
                    a.event_ack(10**9)
                with urllib.request.urlopen(f"http://127.0.0.1:{http_port}/metrics") as r:
                    metrics = r.read().decode()
                majors = sum(1 for e in a.event_list(limit=500) if e["severity"] == "major")
                self.assertIn(f'coild_events_total{{severity="major"}} {majors}', metrics)

                follow = subprocess.Popen([COILCTL, "--port", str(daemon.port), "events", "--follow"],
                                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
                time.sleep(1.0)
                with a.sweep([1000.0], {"kind": "fibonacci", "count": 2}, "dut", samples=1) as run:
                    for _ in run:
                        pass
                time.sleep(1.0)
                follow.send_signal(signal.SIGINT)
                out, _ = follow.communicate(timeout=10)
                self.assertIn(f"#{expired['id']} ", out)
                self.assertIn("[acknowledged by alice@lab", out)
                self.assertGreater(out.count("state: "), codes.count("state"))  # the new ones too
                listed = len(a.event_list(limit=500))
        finally:
            daemon.stop()
        # The list and its acknowledgements come back after a restart; ids go on.
        again = start_coild(COILD, cfg, workdir=daemon.workdir)
        try:
            with Client(port=again.port) as c:
                kept = c.event_list(limit=500)
                self.assertGreaterEqual(len(kept), listed)
                self.assertEqual(next(e for e in kept if e["id"] == expired["id"])["acknowledged_by"],
                                 acked["acknowledged_by"])
        finally:
            again.stop()


class NameTest(unittest.TestCase):
    def test_owner_names_with_control_characters_are_refused(self):
        daemon = start_coild(COILD)
        try:
            with Client(port=daemon.port) as c:
                for name in ("evil\n[warning] audit: control taken by force", "nul\u0000",
                             "esc\u001b[2J", "c1\u009b", "bidi\u202e"):
                    with self.assertRaises(InvalidParamsError) as e:
                        c.control_acquire(owner=name)
                    self.assertEqual(e.exception.code, -32602)
                    self.assertEqual(e.exception.data["path"], "/params/owner")
                self.assertIsNone(c.facility_status().control)
                c.control_acquire(owner="Jürgen@lab")  # printable UTF-8 is fine
            forged = [line for line in daemon.log(None).splitlines()
                      if line.startswith("[warning] audit")]
            self.assertEqual(forged, [])
        finally:
            daemon.stop()


def mount_namespaces_work():
    probe = subprocess.run(["unshare", "--user", "--map-root-user", "--mount", "sh", "-c",
                            "mount -t tmpfs -o size=64k none /tmp"], capture_output=True)
    return probe.returncode == 0


@unittest.skipUnless(shutil.which("unshare") and mount_namespaces_work(),
                     "needs unshare(1) with user and mount namespaces to mount a tmpfs")
class FullDiskTest(unittest.TestCase):
    """coild with its data_dir on a 256 KiB tmpfs of its own mount namespace; the test reads
    the files there through /proc/PID/root."""

    def test_a_full_disk_is_counted_reported_and_refused(self):
        workdir = scratch_dir()
        data_dir = os.path.join(workdir, "data")
        os.makedirs(data_dir)
        cfg = load_config(SIM_JSON)
        cfg["data_dir"] = data_dir
        port = free_port()
        config = write_config(cfg, workdir)
        script = (f"mount -t tmpfs -o size=256k none {data_dir} && "
                  f"exec {COILD} --config {config} --listen 127.0.0.1:{port}")
        daemon = Daemon("unshare", ["--user", "--map-root-user", "--mount", "sh", "-c", script],
                        port=port, workdir=workdir)
        try:
            inside = f"/proc/{daemon.proc.pid}/root{data_dir}"
            with Client(port=port, timeout=30) as c:
                c.log_start("full")
                status = wait_for(lambda: (lambda log: log if log["dropped"] > 0 else None)(
                    c.facility_status().log), 60, "rows dropped on the full disk")
                self.assertEqual(status["error"], "No space left on device")
                self.assertIn("write failed: No space left on device", daemon.log(None))
                failed = [e for e in c.event_list(limit=500) if e.get("code") == "write_failed"]
                self.assertEqual(len(failed), 1)  # once, not once per row
                self.assertEqual((failed[0]["severity"], failed[0]["source"]), ("major", "datalog"))
                stop = c.log_stop()
                self.assertFalse(stop["complete"])
                self.assertGreater(stop["dropped"], 0)
                self.assertEqual(stop["error"], "No space left on device")
                with open(os.path.join(inside, "full.csv")) as f:
                    text = f.read()
                self.assertTrue(text.endswith("\n"))
                rows = [l for l in text.splitlines()
                        if l and not l.startswith("#") and not l.startswith("utc_us")]
                self.assertEqual(len(rows), stop["rows"])  # rows on disk, not rows queued
                self.assertEqual({l.count(",") for l in rows}, {34})  # every row whole
                self.assertIn(f"{stop['rows']} rows, {stop['dropped']} dropped", text)
                self.assertGreater(os.path.getsize(os.path.join(inside, "full.csv")), 200_000)

                with self.assertRaises(InvalidStateError) as e:
                    c.log_start("more")
                self.assertEqual(e.exception.code, -32012)
                self.assertIn("free", e.exception.message)
                # Control goes on regardless.
                c.field_set([1000.0, 0, 0], wait=True, timeout_s=20)
        finally:
            daemon.stop()


class CrashTest(unittest.TestCase):
    def test_after_sigkill_the_file_holds_what_the_status_counted_and_is_marked(self):
        daemon = start_coild(COILD)
        path = os.path.join(daemon.workdir, "coild-data", "killed.csv")
        with Client(port=daemon.port) as c:
            c.log_start("killed")
            time.sleep(1.0)
            counted = c.facility_status().log["rows"]
        daemon.stop(sig=9)
        with open(path) as f:
            text = f.read()
        rows = [l for l in text.splitlines() if l and not l.startswith(("#", "utc_us"))]
        self.assertTrue(text.endswith("\n"))
        self.assertGreaterEqual(len(rows), counted)  # nothing counted is missing from the file
        self.assertIn("# end: open", text)
        again = start_coild(COILD, workdir=daemon.workdir)
        try:
            with open(path) as f:
                repaired = f.read()
            self.assertIn("# end: not closed (coild stopped without closing it); no torn row",
                          repaired)
            self.assertEqual(len(repaired), len(text))
        finally:
            again.stop()


if __name__ == "__main__":
    unittest.main()
