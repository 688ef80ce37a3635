"""coild end to end, through its socket, with the coild_client package (python/; standard library
only, independent of coild's C++ code).

Environment: COILD, COILCTL and COIL_SIM name the binaries; run with /usr/bin/python3.
"""
import csv
import hashlib
import json
import math
import os
import re
import signal
import socket
import struct
import subprocess
import time
import unittest
import urllib.error
import urllib.request
from datetime import datetime

# coild_test_support first: it puts python/ (the coild_client package) on sys.path.
from coild_test_support import (PYTHON_DIR, REPO, SIM_JSON, Daemon, assert_coil_fit_within_floors,
                                coil_calibration_config, free_port, load_config, scratch_dir,
                                start_coild, wait_for, write_config)
from coild_client import (BusyError, Client, CoildError, FaultError, InvalidParamsError,  # noqa: E402
                          InvalidStateError, LimitError, LockedError, MethodNotFoundError,
                          ReadbackMismatchError, UnauthorizedError)

COILD = os.environ["COILD"]


def load_sim():
    return load_config(SIM_JSON)


def solve_currents(describe, target, background):
    """Eq. 7 computed here, independently: I = U^-1 (B - B_bg) / s, each current then rounded
    to the set-point step its channel carries (coil.describe's setpoint_step_A; 0: exact)."""
    u_inv = describe["U_inv"]
    s = describe["scale_nT_per_A"]
    d = [target[i] - background[i] for i in range(3)]
    exact = [sum(u_inv[i][j] * d[j] for j in range(3)) / s[i] for i in range(3)]
    steps = describe["setpoint_step_A"]
    return [round(i / q) * q if q > 0 else i for i, q in zip(exact, steps)]


def field_of(describe, currents, background):
    """Eq. 8 computed here: B = U diag(s) I + B_bg."""
    u = describe["U"]
    s = describe["scale_nT_per_A"]
    return [sum(u[i][j] * s[j] * currents[j] for j in range(3)) + background[i] for i in range(3)]


class BuiltinDaemon(unittest.TestCase):
    """One coild with no --config (the built-in simulated facility) per test class, and a
    client per test."""

    @classmethod
    def setUpClass(cls):
        cls.daemon = start_coild(COILD)
        cls.port = cls.daemon.port

    @classmethod
    def tearDownClass(cls):
        cls.daemon.stop()

    def setUp(self):
        self.c = Client(port=self.port, timeout=30.0)

    def tearDown(self):
        self.c.close()


class BuiltinSimTest(BuiltinDaemon):
    """coild with no --config: the built-in simulated facility."""

    def test_hello_names_api_and_version(self):
        # The client takes nothing but a hello for the first message (tests/python checks it).
        self.assertEqual(self.c.hello.api_version, 1)
        self.assertRegex(self.c.hello.version, r"^\d+\.\d+\.\d+$")

    def test_field_set_commands_eq7_currents_and_settles(self):
        describe = self.c.coil_describe()
        status = self.c.facility_status()
        target = [1500.0, -2500.0, 4000.0]
        r = self.c.field_set(target, wait=True, timeout_s=20)
        self.assertTrue(r.settled)
        want = solve_currents(describe, target, status.background_nT)
        want_field = field_of(describe, want, status.background_nT)
        for i in range(3):
            self.assertAlmostEqual(r.currents_A[i], want[i], delta=1e-12 * max(1, abs(want[i])))
            # The field of the currents the 10 µA steps of sim.json carry: within half a step
            # (0.05 nT at 10 000 nT/A) of the target, and eq. 8 of them exactly.
            self.assertAlmostEqual(r.field_nT[i], want_field[i], delta=1e-6)
            self.assertAlmostEqual(r.field_nT[i], target[i], delta=0.06)
        got = self.c.field_get()
        self.assertTrue(got.settled)
        # Read-back currents through eq. 8: settled means each axis within the field its
        # control.readback_tolerance_nT (1 nT in sim.json) makes; the coil is nearly orthogonal,
        # so the axes barely mix. (With the old 1 mA tolerance this was up to 9.7 nT off.)
        for i in range(3):
            self.assertAlmostEqual(got.field_nT[i], target[i], delta=1.05)
        status = self.c.facility_status()
        self.assertIn(status.state, ("holding", "idle"))
        self.assertEqual(status.target_nT, target)

    def test_a_pending_wait_does_not_hold_up_the_connection(self):
        # Move far with the built-in slew limit (2 A/s): the wait lasts about a second.
        start = self.c.facility_status()
        target = [start.target_nT[0] + 20000.0, 0.0, 0.0]
        wait = self.c.request("field.set", {"B_nT": target, "wait": True, "timeout_s": 30}, timeout=60)
        status = self.c.facility_status()  # sent behind the wait, on the same connection
        # The status comes first, while the field is still ramping (the client reads the lines in
        # order, so the wait's reply has not come yet); then the wait, by its id.
        self.assertFalse(wait.done())
        self.assertEqual(status.state, "ramping")
        self.assertTrue(wait.result()["settled"])

    def test_a_batch_of_a_closed_connection_stops_and_frees_the_lock(self):
        before = self.c.facility_status()
        target = [before.target_nT[0] + 1000.0, 1500.0, 44000.0]
        # Raw: a batch, and a connection reset under it, are what this probes.
        s = socket.create_connection(("127.0.0.1", self.port))
        s.makefile("rb").readline()  # hello
        batch = [{"jsonrpc": "2.0", "id": 0, "method": "control.acquire"},
                 {"jsonrpc": "2.0", "id": 1, "method": "magnetometer.read", "params": {"name": "dut", "samples": 100}},
                 {"jsonrpc": "2.0", "id": 2, "method": "field.set", "params": {"B_nT": target}}]
        s.sendall((json.dumps(batch) + "\n").encode())
        time.sleep(0.3)  # the first entry is collecting samples (100 at 100 Hz take 1 s)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, b"\x01\x00\x00\x00\x00\x00\x00\x00")
        s.close()  # a reset
        time.sleep(1.5)  # past when the batch would have reached field.set
        after = self.c.facility_status()
        self.assertEqual(after.target_nT, before.target_nT)
        self.assertIsNone(after.control)
        self.c.field_set(before.target_nT)  # nobody else holds the lock

    def test_limit_rejected_and_nothing_changes(self):
        self.c.field_set([100.0, 200.0, 300.0], wait=True, timeout_s=20)
        before = self.c.facility_status()
        with self.assertRaises(LimitError) as e:
            self.c.field_set([1e7, 0, 0])
        self.assertEqual(e.exception.code, -32004)
        self.assertEqual(e.exception.data["reason"], "limit")
        self.assertIn(e.exception.data["limit"], ("field_nT", "current_A"))
        after = self.c.facility_status()
        self.assertEqual(after.target_nT, before.target_nT)
        self.assertEqual(after.commanded_A, before.commanded_A)

    def test_bad_params_name_the_path(self):
        cases = [
            ({"B_nT": [1, 2]}, "/params/B_nT"),
            ({"B_nT": [1, "NaN", 3]}, "/params/B_nT/1"),
            ({"B_nT": [1, 2, 3], "wiat": True}, None),
            ({}, "/params/B_nT"),
        ]
        for params, path in cases:
            with self.assertRaises(InvalidParamsError) as e:
                self.c.call("field.set", params)  # call(), not field_set(): malformed on purpose
            self.assertEqual(e.exception.code, -32602, params)
            if path:
                self.assertEqual(e.exception.data.get("path"), path, params)

    def test_protocol_errors_keep_the_connection(self):
        # Raw bytes on a socket of its own: malformed lines are what a client never sends.
        with socket.create_connection(("127.0.0.1", self.port), timeout=10) as s, \
                s.makefile("rb") as lines:
            self.assertEqual(json.loads(lines.readline())["method"], "hello")
            for line, code in ((b"{not json\n", -32700), (b"\xff\xfe\x00garbage\n", -32700),
                               (b'{"jsonrpc":"1.0","id":1,"method":"facility.status"}\n', -32600)):
                s.sendall(line)
                self.assertEqual(json.loads(lines.readline())["error"]["code"], code, line)
            # The connection is still served after them.
            s.sendall(b'{"jsonrpc":"2.0","id":2,"method":"facility.status"}\n')
            self.assertIn("state", json.loads(lines.readline())["result"])
        with self.assertRaises(MethodNotFoundError) as e:
            self.c.call("no.such.method")
        self.assertEqual(e.exception.code, -32601)
        self.assertIn("state", self.c.facility_status().raw)

    def test_closed_loop_on_the_reference_settles_the_measured_field(self):
        target = [20000.0, -10000.0, 40000.0]
        self.c.field_set(target, wait=True, timeout_s=30)
        self.assertEqual(self.c.loop_status().state, "off")
        self.assertEqual(self.c.loop_set("closed"), {"mode": "closed"})
        # The daemon is shared by this class's tests: open the loop again even on a failure.
        def open_loop():
            with Client(port=self.port) as c:
                c.loop_set("open")
        self.addCleanup(open_loop)
        deadline = time.monotonic() + 15
        while not self.c.loop_status().settled and time.monotonic() < deadline:
            time.sleep(0.05)
        st = self.c.loop_status()
        self.assertTrue(st.settled, st)
        self.assertEqual((st.mode, st.state, st.reason), ("closed", "running", None))
        self.assertIsNone(st.limit)  # settled: no limit clamps the correction
        self.assertGreater(st.samples, 10)
        self.assertLess(st.last_sample_age_s, 0.5)
        self.assertLessEqual(max(map(abs, st.error_nT)), 0.5 + 0.5)  # tolerance + reference noise
        self.assertEqual(self.c.facility_status().loop.mode, "closed")
        # Closed, a wait ends when the measured field has settled on the new target.
        self.c.field_set([20000.0, -10000.0, 39000.0], wait=True, timeout_s=30)
        st = self.c.loop_status()
        self.assertTrue(st.settled, st)
        self.assertLessEqual(max(map(abs, st.error_nT)), 0.5 + 0.5)
        self.assertGreater(st.latency["samples"], 10)
        self.assertLess(st.latency["p50_s"], 0.005)  # sample to write, on the control thread
        # A sweep with the loop closed: each point waits for the loop's settling too. The sweep
        # follows its sweep.progress notifications until it is no longer running.
        with self.c.sweep([40000.0], {"kind": "fibonacci", "count": 4}, "dut", samples=5,
                          timeout=120) as sweep:
            n = list(sweep)[-1]
        self.assertEqual(n.state, "done", n)
        st = self.c.loop_status()
        self.assertEqual((st.state, st.reason), ("running", None))
        self.assertNotIn("sweep", self.c.topics)  # the sweep unsubscribed again
        with self.assertRaises(InvalidParamsError) as e:
            self.c.loop_set("sideways")
        self.assertEqual(e.exception.code, -32602)
        self.assertEqual(e.exception.data["path"], "/params/mode")
        self.assertEqual(self.c.loop_set("open"), {"mode": "open"})
        self.assertEqual(self.c.loop_status().state, "off")

    def test_control_lock_names_holder_and_frees_on_disconnect(self):
        other = Client(port=self.port)
        try:
            other.control_acquire()
            with self.assertRaises(LockedError) as e:
                self.c.field_set([0, 0, 0])
            self.assertEqual(e.exception.code, -32003)
            self.assertEqual(e.exception.data["reason"], "locked")
            self.assertEqual(e.exception.data["holder"]["session"], other.hello.session)
            # Reads are never locked.
            self.c.facility_status()
        finally:
            other.close()
        deadline = time.monotonic() + 5
        while True:
            try:
                self.c.control_acquire()
                break
            except LockedError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)
        self.c.control_release()

    def test_magnetometer_read_averages_fresh_samples(self):
        r = self.c.magnetometer_read("dut", samples=50)
        self.assertEqual(r.count, 50)
        self.assertEqual(r.invalid, 0)
        for i in range(3):
            self.assertTrue(math.isfinite(r.eu_mean[i]))
            self.assertGreater(r.eu_std[i], 0.0)  # the simulated sensor has noise
        with self.assertRaises(InvalidParamsError) as e:
            self.c.magnetometer_read("nope")
        self.assertEqual(e.exception.code, -32602)

    def test_readings_subscription_delivers_samples(self):
        self.c.subscribe(["readings"])
        n = next(self.c.notifications(timeout=5, method="readings")).payload
        self.assertIn(n.name, ("dut", "reference"))
        self.assertEqual(len(n.eu), 3)
        self.c.unsubscribe(["readings"])
        with self.assertRaises(InvalidParamsError):
            self.c.subscribe(["everything"])

    def test_data_log_rows_and_header(self):
        name = f"t{os.getpid()}"
        self.c.log_start(name)
        time.sleep(0.5)
        stop = self.c.log_stop()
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
        # sim.json configures a loop, so every row says its mode, state and correction.
        self.assertEqual((first["loop_mode"], first["loop_state"]), ("open", "off"))
        self.assertTrue(math.isfinite(float(first["correction_x_nT"])))
        with self.assertRaises(InvalidParamsError) as e:
            self.c.log_start("../escape")
        self.assertEqual(e.exception.code, -32602)

    def test_fault_list_empty_and_describe_has_conventions(self):
        self.assertEqual(self.c.fault_list(), [])
        d = self.c.coil_describe()
        self.assertEqual(len(d["U_inv"]), 3)
        self.assertIn("conventions", d)


def eq8(describe, background_nT, currents_A):
    """The field currents make, computed here: B = U (s ∘ I) + B_background."""
    u, s = describe["U"], describe["scale_nT_per_A"]
    return [background_nT[i] + sum(u[i][j] * s[j] * currents_A[j] for j in range(3))
            for i in range(3)]


def profile_sha256(points):
    """The canonical digest, computed here: t, Bx, By, Bz as little-endian doubles per point."""
    return hashlib.sha256(b"".join(struct.pack("<4d", t, *b) for t, b in points)).hexdigest()


class ProfileTest(BuiltinDaemon):
    """Profiles on the built-in simulated facility: chunked upload, validation, playback."""

    @staticmethod
    def circle(hz, duration_s):
        n = round(duration_s * hz)
        return [(k / hz, [10000.0 + 500.0 * math.cos(k / hz), 500.0 * math.sin(k / hz), -3000.0 + k / 100.0])
                for k in range(n + 1)]

    def load_in_chunks(self, points, per_chunk):
        lines = [f"{t!r},{b[0]!r},{b[1]!r},{b[2]!r}" for t, b in points]
        chunks = ["\n".join(lines[i:i + per_chunk]) + "\n" for i in range(0, len(lines), per_chunk)]
        first = self.c.profile_load(csv="t_s,Bx_nT,By_nT,Bz_nT\n" + chunks[0], sealed=False, name="circle")
        for chunk in chunks[1:]:
            self.c.profile_append(first.profile_id, csv=chunk)
        return self.c.profile_seal(first.profile_id)

    def test_chunked_upload_is_hash_verified_and_plays_on_schedule(self):
        points = self.circle(100.0, 3.0)
        loaded = self.load_in_chunks(points, 120)
        self.assertEqual(loaded.points, len(points))
        self.assertEqual(loaded.duration_s, 3.0)
        self.assertEqual(loaded.sha256, profile_sha256(points))
        describe = self.c.coil_describe()
        self.c.subscribe(["profile"])
        log_name = f"profile{os.getpid()}"
        self.c.log_start(log_name)
        started = time.monotonic()
        self.c.profile_play(loaded.profile_id)
        notes = []
        progress = self.c.notifications(timeout=30.0, method="profile.progress")
        while not notes or notes[-1].state == "playing":
            notes.append(next(progress).payload)
        elapsed = time.monotonic() - started
        self.assertEqual(notes[-1].state, "done")
        self.assertLessEqual(len(notes), 10 * elapsed + 1)
        result = self.c.profile_result(loaded.profile_id)
        records = result.records
        self.assertEqual([r["index"] for r in records], list(range(len(points))))
        background = self.c.facility_status().background_nT
        lags = sorted(abs(r["t_applied_s"] - r["t_scheduled_s"]) for r in records)
        # A loaded CI machine, not the benchmark (bench_profile quotes the timing): 20 ms at p99.
        self.assertLess(lags[int(0.99 * len(lags))], 0.02)
        for r, (t, b) in zip(records, points):
            self.assertAlmostEqual(r["t_scheduled_s"], t, places=12)
            self.assertEqual(r["B_nT"], b)
            for got, want in zip(r["I_A"], solve_currents(describe, b, background)):
                self.assertAlmostEqual(got, want, places=9)
            self.assertIsNotNone(r["readback_A"])
            self.assertIsNotNone(r["reference_nT"])
        # The reference sees the profile: the last point's field, within the simulation's errors.
        last = records[-1]
        self.assertLess(max(abs(m - t) for m, t in zip(last["reference_nT"], last["B_nT"])), 100.0)
        self.assertTrue(os.path.exists(result.file))
        status = self.c.profile_status()
        self.assertEqual((status.state, status.index), ("done", len(points) - 1))
        # The data log holds every record too: a row of its own, with no magnetometer.
        self.c.log_stop()
        with open(os.path.join(self.daemon.workdir, "coild-data", log_name + ".csv")) as f:
            lines = [l for l in f.read().splitlines() if not l.startswith("#")]
        columns = lines[0].split(",")
        rows = [dict(zip(columns, l.split(","))) for l in lines[1:]]
        logged = [r for r in rows if r["magnetometer"] == ""]
        self.assertEqual(len(logged), len(records))
        # The log writes values to 10 significant digits and times to 1 ns.
        same = lambda text, value: self.assertAlmostEqual(float(text), value, delta=1e-9 * max(1.0, abs(value)))
        for row, r in zip(logged, records):
            self.assertEqual((int(row["profile_id"]), int(row["profile_index"])), (loaded.profile_id, r["index"]))
            same(row["profile_t_scheduled_s"], r["t_scheduled_s"])
            same(row["profile_t_applied_s"], r["t_applied_s"])
            for axis, i in zip("xyz", range(3)):
                same(row[f"target_{axis}_nT"], r["B_nT"][i])
                same(row[f"commanded_{axis}_A"], r["I_A"][i])
                same(row[f"readback_{axis}_A"], r["readback_A"][i])
                same(row[f"Bcal_{axis}_nT"], r["reference_nT"][i])
        samples = [r for r in rows if r["magnetometer"] != "" and r["profile_id"] != ""]
        self.assertGreater(len(samples), len(records))  # two 100 Hz sensors name the point playing

    def test_a_profile_beyond_a_limit_is_refused_naming_the_point(self):
        before = self.c.facility_status()
        points = [{"t_s": 0.0, "B_nT": [0, 0, 0]}, {"t_s": 1.0, "B_nT": [1000, 0, 0]},
                  {"t_s": 2.0, "B_nT": [1e6, 0, 0]}]
        with self.assertRaises(LimitError) as e:
            self.c.profile_load(points=points)
        self.assertEqual(e.exception.code, -32004)
        self.assertEqual(e.exception.data["index"], 2)
        self.assertIn(e.exception.data["limit"], ("field_nT", "current_A"))
        self.assertIn("point 2", e.exception.message)
        with self.assertRaises(LimitError) as e:
            self.c.profile_load(points=[(0.0, [0, 0, 0]), (0.001, [50000, 0, 0])])
        self.assertEqual(e.exception.data["limit"], "slew_A_per_s")
        self.assertEqual(e.exception.data["index"], 1)
        after = self.c.facility_status()
        self.assertEqual(after.commanded_A, before.commanded_A)
        self.assertNotIn("refused", [p.name for p in self.c.profile_list()])

    def test_orbit_generation_is_igrf_along_a_polar_orbit(self):
        r = self.c.profile_generate("orbit", duration_s=5676, step_s=20, altitude_km=500,
                                    inclination_deg=90, epoch="2026-12-16T00:00:00Z", frame="ned")
        self.assertEqual(r.points, 5676 // 20 + 1)
        points = self.c.profile_result(r.profile_id).records
        magnitudes = [math.sqrt(sum(x * x for x in p["B_nT"])) for p in points]
        self.assertGreater(min(magnitudes), 18000)
        self.assertLess(max(magnitudes), 65000)
        self.assertLess(min(magnitudes), 25000)  # over the South Atlantic / the equator
        self.assertGreater(max(magnitudes), 45000)  # over the poles
        with self.assertRaises(InvalidParamsError) as e:
            self.c.profile_generate("orbit", duration_s=10, step_s=1, altitude_km=500,
                                    inclination_deg=90, epoch="2026-02-30T00:00:00Z")
        self.assertEqual(e.exception.data["path"], "/params/epoch")

    def test_coilctl_loads_plays_and_plots(self):
        coilctl = os.environ["COILCTL"]
        tmp = scratch_dir("coilctl-profile")
        csv_path, svg = os.path.join(tmp, "p.csv"), os.path.join(tmp, "p.svg")
        with open(csv_path, "w") as f:
            f.write("t_s,Bx_nT,By_nT,Bz_nT\n")
            for t, b in self.circle(20.0, 1.0):
                f.write(f"{t},{b[0]},{b[1]},{b[2]}\n")
        env = dict(os.environ, COILD_OWNER="profile-test")
        run = lambda *a: subprocess.run([coilctl, "--port", str(self.port), "--json", *a], env=env,
                                        capture_output=True, text=True, timeout=60)
        loaded = run("profile", "load", csv_path)
        self.assertEqual(loaded.returncode, 0, loaded.stderr)
        pid = str(json.loads(loaded.stdout)["profile_id"])
        # At half speed the playback lasts 2 s; the plot's x axis is profile time, 0 to 1 s.
        played = run("profile", "play", pid, "--speed", "0.5")
        self.assertEqual(played.returncode, 0, played.stderr)
        self.assertEqual(json.loads(played.stdout)["state"], "done")
        plotted = run("profile", "plot", pid, "--out", svg)
        self.assertEqual(plotted.returncode, 0, plotted.stderr)
        with open(svg) as f:
            text = f.read()
        self.assertIn("B_z (nT)", text)
        self.assertIn("profile time (s)", text)
        # target, applied, reference on each axis; reference − target, applied − target per axis
        self.assertEqual(text.count("<polyline"), 9 + 6)
        ticks = re.findall(r'<text x="[^"]*" y="[^"]*" text-anchor="(middle|end)">([-0-9.e+]+)</text>',
                           text)
        self.assertEqual(max(float(v) for a, v in ticks if a == "middle"), 1.0)
        # The residual panel (the last y ticks) spans the residuals computed here, in nT.
        records = self.c.profile_result(int(pid)).records
        d, bg = self.c.coil_describe(), self.c.facility_status().raw["background_nT"]
        residuals = [r["reference_nT"][a] - r["B_nT"][a] for r in records for a in range(3)]
        residuals += [eq8(d, bg, r["readback_A"])[a] - r["B_nT"][a] for r in records
                      for a in range(3)]
        lo, hi = min(residuals), max(residuals)
        panels = re.split(r"rotate\(-90\)", text)
        last = [float(v) for v in re.findall(r'text-anchor="end">([-0-9.e+]+)</text>', panels[-2])]
        self.assertGreaterEqual(len(last), 2)
        self.assertGreaterEqual(min(last), lo - 0.1 * (hi - lo))
        self.assertLessEqual(max(last), hi + 0.1 * (hi - lo))
        self.assertLess(hi - lo, 100.0, "the residuals of a played profile are nT, not µT")


class CommandLineTest(unittest.TestCase):
    def test_check_config(self):
        r = subprocess.run([COILD, "--check-config", SIM_JSON], capture_output=True, text=True)
        self.assertEqual(r.returncode, 0, r.stderr)
        self.assertIn("coil", json.loads(r.stdout))
        workdir = scratch_dir()
        cfg = load_sim()
        cfg["api"]["lisen"] = "x"
        r = subprocess.run([COILD, "--check-config", write_config(cfg, workdir)],
                           capture_output=True, text=True)
        self.assertEqual(r.returncode, 2)
        self.assertIn("/api/lisen", r.stderr)

    def test_number_overflow_is_a_config_error_everywhere(self):
        # It used to escape as an uncaught exception (rc 134): a restart loop under systemd.
        path = os.path.join(scratch_dir(), "overflow.json")
        with open(path, "w") as f:
            f.write('{"data_dir": 1e400}')
        for argv, rc in (([COILD, "--check-config", path], 2), ([COILD, "--config", path], 78),
                         ([COIL_SIM, "--config", path], 78)):
            r = subprocess.run(argv, capture_output=True, text=True, timeout=30)
            self.assertEqual(r.returncode, rc, f"{argv}: {r.stderr}")
            self.assertIn("/data_dir: number overflow parsing '1e400'", r.stderr)

    def test_refuses_non_loopback_without_token(self):
        r = subprocess.run([COILD, "--listen", "0.0.0.0:0"], capture_output=True, text=True,
                           timeout=30, cwd=scratch_dir())
        self.assertEqual(r.returncode, 78)
        self.assertIn("token", r.stderr)


class TokenTest(unittest.TestCase):
    def test_nothing_but_auth_until_authenticated(self):
        cfg = load_sim()
        cfg["api"]["token"] = "s3cret-token"
        d = start_coild(COILD, cfg)
        try:
            c = Client(port=d.port)
            with self.assertRaises(UnauthorizedError) as e:
                c.facility_status()
            self.assertEqual(e.exception.code, -32001)
            c.auth("s3cret-token")
            self.assertIn("state", c.facility_status().raw)
            c.close()
        finally:
            self.assertEqual(d.stop(), 0)


def http_get(port, path, headers=None):
    """(status, headers, body) of one GET; HTTP errors are answers here, not exceptions."""
    request = urllib.request.Request(f"http://127.0.0.1:{port}{path}", headers=headers or {})
    try:
        with urllib.request.urlopen(request, timeout=10) as r:
            return r.status, r.headers, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.headers, e.read()


def parse_exposition(text):
    """Prometheus text as {'name{labels}': value}, labels as written."""
    samples = {}
    for line in text.splitlines():
        if line and not line.startswith("#"):
            key, value = line.rsplit(" ", 1)
            samples[key] = float(value)
    return samples


def start_with_http(cfg=None):
    """coild (built-in facility, or `cfg`) with its HTTP listener on a second free port."""
    workdir = scratch_dir()
    port, http_port = free_port(), free_port()
    args = ["--listen", f"127.0.0.1:{port}", "--http-listen", f"127.0.0.1:{http_port}"]
    if cfg is not None:
        args = ["--config", write_config(cfg, workdir), *args]
    d = Daemon(COILD, args, port=port, workdir=workdir)
    d.wait_port(http_port)
    return d, http_port


class HttpTest(unittest.TestCase):
    """The HTTP listener: the dashboard's files and /metrics (checked by Prometheus' promtool)."""

    def test_metrics_pass_promtool_and_match_the_status(self):
        d, http_port = start_with_http()
        try:
            with Client(port=d.port, owner="metrics-test", timeout=30) as c, c.control():
                target = [20000.0, -5000.0, 30000.0]
                c.field_set(target, wait=True)
                status = c.facility_status().raw
                code, headers, body = http_get(http_port, "/metrics")
            self.assertEqual(code, 200)
            self.assertTrue(headers["Content-Type"].startswith("text/plain; version=0.0.4"))
            text = body.decode()
            check = subprocess.run(["promtool", "check", "metrics"], input=text, text=True,
                                   capture_output=True, timeout=30)
            self.assertEqual(check.returncode, 0, check.stdout + check.stderr)
            m = parse_exposition(text)
            for i, axis in enumerate("xyz"):
                self.assertAlmostEqual(m[f'coild_field_tesla{{axis="{axis}",source="target"}}'],
                                       target[i] * 1e-9, delta=1e-15)
                self.assertAlmostEqual(m[f'coild_current_amperes{{axis="{axis}"}}'],
                                       status["measured_A"][i], delta=1e-3)
                self.assertAlmostEqual(m[f'coild_current_setpoint_amperes{{axis="{axis}"}}'],
                                       status["commanded_A"][i], delta=1e-12)
                # The reference magnetometer sees the field within its noise and calibration.
                self.assertAlmostEqual(m[f'coild_field_tesla{{axis="{axis}",source="reference"}}'],
                                       target[i] * 1e-9, delta=20e-9)
                self.assertIn(f'coild_loop_error_tesla{{axis="{axis}"}}', m)
            self.assertEqual(m['coild_state{state="holding"}'], 1)
            self.assertEqual(sum(v for k, v in m.items() if k.startswith("coild_state{")), 1)
            self.assertEqual(m["coild_faults_latched"], 0)
            self.assertEqual(m['coild_device_connected{device="psu-x"}'], 1)
            self.assertEqual(m['coild_device_errors_total{device="psu-x",kind="failed"}'], 0)
            # The histogram counted the calls above, and its buckets are cumulative.
            self.assertEqual(m['coild_request_duration_seconds_count{method="field.set"}'], 1)
            self.assertEqual(m['coild_request_duration_seconds_bucket{method="field.set",le="+Inf"}'], 1)
            self.assertGreaterEqual(m['coild_request_duration_seconds_sum{method="field.set"}'], 0.1,
                                    "a waited ramp of tens of µT takes seconds")
            buckets = [v for k, v in m.items()
                       if k.startswith('coild_request_duration_seconds_bucket{method="control.acquire"')]
            self.assertEqual(buckets, sorted(buckets))
        finally:
            self.assertEqual(d.stop(), 0, d.log())

    def test_serves_the_dashboard_and_debians_chart_js(self):
        d, http_port = start_with_http()
        try:
            code, headers, body = http_get(http_port, "/")
            self.assertEqual(code, 200)
            self.assertIn(b'src="/dashboard.js"', body)
            self.assertIn(b'src="/vendor/chart.min.js"', body)
            with open(os.path.join(REPO, "daemon", "web", "dashboard.js"), "rb") as f:
                self.assertEqual(http_get(http_port, "/dashboard.js")[2], f.read())
            code, headers, body = http_get(http_port, "/vendor/chart.min.js")
            self.assertEqual(code, 200)
            with open("/usr/share/javascript/chart.js/chart.min.js", "rb") as f:
                self.assertEqual(body, f.read())
            self.assertEqual(http_get(http_port, "/no/such/page")[0], 404)
        finally:
            self.assertEqual(d.stop(), 0, d.log())

    def test_metrics_need_the_token_when_one_is_set(self):
        cfg = load_sim()
        cfg["api"]["token"] = "s3cret-token"
        d, http_port = start_with_http(cfg)
        try:
            self.assertEqual(http_get(http_port, "/metrics")[0], 401)
            code, _, body = http_get(http_port, "/metrics", {"Authorization": "Bearer s3cret-token"})
            self.assertEqual(code, 200)
            self.assertIn(b"coild_state", body)
        finally:
            self.assertEqual(d.stop(), 0, d.log())


class StopTest(unittest.TestCase):
    def test_sigterm_ramp_to_zero_flushes_log_and_exits_0(self):
        cfg = load_sim()
        cfg["policy"]["on_stop"] = "ramp_to_zero"
        d = start_coild(COILD, cfg)
        workdir = d.workdir
        c = Client(port=d.port)
        r = c.field_set([0, 0, 0], wait=True, timeout_s=60)
        self.assertGreater(max(abs(i) for i in r.currents_A), 1.0)  # cancelling the background
        c.log_start("stop")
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


def sweep_config():
    """The built-in facility, made fast and with a coil whose truth is its calibration, so that
    a fit against the facility's field sees the sensor alone."""
    cfg = load_sim()
    cfg["coil"]["limits"]["slew_A_per_s"] = 50.0
    cfg["coil"]["limits"]["compliance_V"] = 100.0
    sim = cfg["simulation"]
    sim.pop("coil")
    sim["background_nT"] = cfg["coil"]["background_nT"]
    sim["background_noise_nT"] = 0.0
    sim["sources"].update({"resolution_A": 0.0, "noise_A": 0.0})
    dut = sim["magnetometers"]["dut"]
    dut.update({"rate_hz": 500.0, "temperature_coeff_ppm_per_C": 0.0, "noise_nT": 0.1})
    # A drifting background, which the zero-field points of a sweep measure; coils whose field
    # follows the current at once, so that what a point measures after a long ramp (to zero and
    # back) is the field, not the tail of the coils' L/R lag.
    sim["background_drift_nT_per_s"] = [0.05, -0.04, 0.03]
    sim["coil_time_constant_s"] = 0.0005
    return cfg


class SweepTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.cfg = sweep_config()
        cls.daemon = start_coild(COILD, cls.cfg)
        cls.port = cls.daemon.port
        cls.workdir = cls.daemon.workdir

    @classmethod
    def tearDownClass(cls):
        cls.daemon.stop()

    def test_sweep_then_vector_fit_recovers_the_hidden_sensor(self):
        c = Client(port=self.port, timeout=120)
        c.subscribe(["sweep"])
        r = c.sweep_start([20000.0], {"kind": "fibonacci", "count": 60}, "dut", settle_s=0.0,
                          samples=20, zero_every=30)
        sid = r.sweep_id
        self.assertEqual(r.total, 60 + 3)
        with self.assertRaises(BusyError) as e:
            c.field_set([0, 0, 0])
        self.assertEqual(e.exception.data["reason"], "busy")
        deadline = time.monotonic() + 100
        while c.sweep_status(sid).state == "running":
            self.assertLess(time.monotonic(), deadline)
            time.sleep(0.2)
        status = c.sweep_status(sid)
        self.assertEqual(status.state, "done", status)
        progress = next(c.notifications(timeout=5, method="sweep.progress")).payload
        self.assertEqual(progress.sweep_id, sid)
        result = c.sweep_result(sid)
        self.assertEqual(len(result.points), 63)
        self.assertTrue(os.path.exists(result.file) or
                        os.path.exists(os.path.join(self.workdir, result.file)))
        shell = [p for p in result.points if not p.zero]
        for p in shell:
            self.assertAlmostEqual(math.dist(p.target_nT, [0, 0, 0]), 20000.0, delta=1e-6)
        fit = c.calibration_fit(sweep_id=sid, method="vector")
        truth = self.cfg["simulation"]["magnetometers"]["dut"]
        # The drift correction refers the sweep to its first zero-field point: the offsets are
        # what that point measured, the sensor's offsets plus the background's drift since coild
        # started (which the fit cannot tell apart from an offset).
        first_zero = next(p for p in result.points if p.zero)
        for i in range(3):
            self.assertAlmostEqual(fit.p[i], truth["p"][i], delta=5e-6)
            self.assertAlmostEqual(fit.offsets_EU[i], first_zero.eu_mean[i], delta=0.05)
            self.assertAlmostEqual(fit.offsets_EU[i], truth["offsets_nT"][i], delta=1.0)
        arcsec = math.pi / 648000
        self.assertAlmostEqual(fit.gamma[0], truth["gamma1"] * arcsec, delta=1.0 * arcsec)
        self.assertAlmostEqual(fit.xi[0], truth["xi1"] * arcsec, delta=1.0 * arcsec)
        self.assertAlmostEqual(fit.xi[1], truth["xi2"] * arcsec, delta=1.0 * arcsec)
        self.assertLess(max(fit.residual_rms_EU), 0.1)
        self.assertEqual(len(fit.residuals), 60)
        # The three zero-field points measured the background's drift (the sweep config's) and
        # it was taken out: the offsets above are the sweep start's.
        drift = fit.raw["drift"]
        self.assertEqual(drift["zero_points"], 3)
        self.assertTrue(drift["corrected"])
        zeros = [p for p in result.points if p.zero]
        elapsed_s = (datetime.fromisoformat(zeros[-1].raw["t_end"].replace("Z", "+00:00")) -
                     datetime.fromisoformat(zeros[0].raw["t_end"].replace("Z", "+00:00"))).total_seconds()
        # Each zero point averages 20 samples of 0.1 nT noise: the difference of two is known to
        # 0.03 nT (1 sigma); the drift over the sweep is 0.15-0.2 nT.
        rate = self.cfg["simulation"]["background_drift_nT_per_s"]
        for i in range(3):
            self.assertAlmostEqual(drift["drift_EU"][-1][i], rate[i] * elapsed_s, delta=0.12)
        # The same points handed back as a list fit to the same numbers (their times, by which
        # the drift is interpolated, come back to the microsecond).
        again = c.calibration_fit(points=result.points, method="vector")
        self.assertTrue(again.raw["drift"]["corrected"])
        for i in range(3):
            self.assertAlmostEqual(again.p[i], fit.p[i], delta=1e-11)
        with self.assertRaises(InvalidStateError) as e:
            flat = [dict(p.raw, target_nT=[p.target_nT[0], p.target_nT[1], 0.0],
                         field_nT=[p.target_nT[0], p.target_nT[1], 0.0]) for p in shell]
            c.calibration_fit(points=flat, method="vector")
        self.assertEqual(e.exception.code, -32012)
        self.assertIn("refused", e.exception.message)
        c.close()

    def test_invalid_sweeps_are_refused_before_starting(self):
        c = Client(port=self.port)
        with self.assertRaises(LimitError) as e:
            c.sweep_start([5e6], {"kind": "fibonacci", "count": 10}, "dut")
        self.assertEqual(e.exception.code, -32004)
        self.assertIn("sweep point", e.exception.message)
        with self.assertRaises(InvalidParamsError) as e:
            c.sweep_start([1000], {"kind": "spiral"}, "dut")
        self.assertEqual(e.exception.data["path"], "/params/directions/kind")
        with self.assertRaises(InvalidParamsError) as e:
            c.sweep_start([1000], {"kind": "fibonacci", "count": 10}, "nosuch")
        self.assertEqual(e.exception.data["path"], "/params/magnetometer")
        with self.assertRaises(InvalidParamsError) as e:
            c.sweep_start([1000], {"kind": "fibonacci", "count": 0}, "dut")
        self.assertEqual(e.exception.data["path"], "/params/directions/count")
        c.close()

    def test_example_script_writes_its_csv(self):
        out = os.path.join(self.workdir, "shell.csv")
        script = os.path.join(REPO, "daemon", "examples", "thin_shell.py")
        # The example imports coild_client as an installed package; here it comes from python/.
        env = dict(os.environ, PYTHONPATH=PYTHON_DIR)
        r = subprocess.run(["/usr/bin/python3", script, "--port", str(self.port), "--shell", "30000",
                            "--count", "12", "--samples", "5", "--out", out],
                           capture_output=True, text=True, timeout=120, env=env)
        self.assertEqual(r.returncode, 0, r.stderr)
        with open(out) as f:
            rows = list(csv.DictReader(f))
        self.assertEqual(len(rows), 12)
        for row in rows:
            target = [float(row[f"target_{a}_nT"]) for a in "xyz"]
            field = [float(row[f"field_{a}_nT"]) for a in "xyz"]
            self.assertAlmostEqual(math.dist(target, [0, 0, 0]), 30000.0, delta=1e-6)
            self.assertLess(math.dist(target, field), 20.0)
            self.assertEqual(int(row["count"]), 5)


COIL_SIM = os.environ["COIL_SIM"]


class CoilCalibrationTest(unittest.TestCase):
    """calibration.fit coil-scalar on a sweep of the scalar magnetometer, then coil.apply and
    coil.revert, against the simulated facility's hidden coil."""

    def probe_error(self, c, target):
        """The noiseless probe's field minus `target`, nT, once `target` has settled."""
        c.field_set(target, wait=True)
        measured = c.magnetometer_read("probe", samples=5).field_nT
        return max(abs(measured[i] - target[i]) for i in range(3))

    def test_scalar_sweep_fit_apply_and_revert(self):
        cfg = coil_calibration_config()
        d = start_coild(COILD, cfg)
        try:
            with Client(port=d.port, owner="coil-cal", timeout=300) as c, c.control():
                target = [30000.0, -25000.0, 30000.0]
                error_before = self.probe_error(c, target)
                self.assertGreater(error_before, 50.0)

                sid = c.sweep_start([50000.0], {"kind": "fibonacci", "count": 400}, "scalar",
                                    samples=4).sweep_id
                deadline = time.monotonic() + 240
                while c.sweep_status(sid).state == "running":
                    self.assertLess(time.monotonic(), deadline, "the sweep did not finish")
                    time.sleep(0.5)
                self.assertEqual(c.sweep_status(sid).state, "done")
                fit = c.call("calibration.fit", {"sweep_id": sid, "method": "coil-scalar"})
                # The sweep averages 4 samples a point: a sigma to spare.
                assert_coil_fit_within_floors(self, fit, cfg, 400)
                self.assertEqual(len(fit["covariance"]), 9)
                cal_id = fit["calibration_id"]
                self.assertTrue(os.path.exists(
                    os.path.join(d.workdir, "coild-data", "coil-calibrations", cal_id + ".json")))

                c.field_set(target, wait=True)
                before = c.facility_status().raw
                applied = c.call("coil.apply", {"calibration_id": cal_id})
                after = c.facility_status().raw
                # No current step: the same currents, the target is what they make now.
                self.assertEqual(after["commanded_A"], before["commanded_A"])
                self.assertEqual(applied["commanded_A"], before["commanded_A"])
                self.assertEqual(applied["version"], 1)

                error_after = self.probe_error(c, target)
                self.assertLess(error_after, 0.5, f"before the calibration {error_before:.1f} nT")

                history = c.call("coil.history")
                self.assertEqual([h["calibration_id"] for h in history["changes"]], [cal_id])
                reverted = c.call("coil.revert", {"calibration_id": cal_id})
                self.assertEqual(reverted["coil"], fit["coil_before"])
                self.assertEqual(c.call("coil.history")["coil"], fit["coil_before"])
                self.assertGreater(self.probe_error(c, target), 50.0)
                with self.assertRaises(InvalidParamsError):
                    c.call("coil.apply", {"calibration_id": "coil-nonesuch-1"})
                with self.assertRaises(InvalidParamsError):
                    c.call("calibration.fit", {"sweep_id": sid, "method": "coil-vector"})
            with open(os.path.join(d.workdir, "coild-data", "coil-history.jsonl")) as f:
                lines = [json.loads(l) for l in f if l.strip()]
            self.assertEqual([l["action"] for l in lines], ["apply", "revert"])
        finally:
            self.assertEqual(d.stop(), 0, d.log())


    def test_scalar_fit_under_background_drift_fits_it_and_says_when_it_does_not(self):
        """Issue 28: the background drifts 0.05 nT/s during the sweep. The default fit (a linear
        drift model, the sweep's two passes) keeps scales and angles within 3x their floors and
        finds the rate; without the drift model the chi-square test warns."""
        cfg = coil_calibration_config()
        rate = [0.03, -0.02, 0.034]  # nT/s, |rate| 0.05
        cfg["simulation"]["background_drift_nT_per_s"] = rate
        d = start_coild(COILD, cfg)
        try:
            with Client(port=d.port, owner="coil-cal", timeout=300) as c, c.control():
                started = c.sweep_start([50000.0], {"kind": "fibonacci", "count": 400}, "scalar",
                                        samples=4, zero_every=20)
                # 8 tau of the configured L/R (1 ms): the default settle.
                self.assertAlmostEqual(started.raw["settle_s"], 0.008)
                sid = started.sweep_id
                deadline = time.monotonic() + 240
                while c.sweep_status(sid).state == "running":
                    self.assertLess(time.monotonic(), deadline, "the sweep did not finish")
                    time.sleep(0.5)
                self.assertEqual(c.sweep_status(sid).state, "done")
                self.assertEqual(c.sweep_status(sid).raw["unstable"], 0)
                fit = c.call("calibration.fit", {"sweep_id": sid, "method": "coil-scalar"})
                n, sigma, f = 400, 0.05, 50000.0
                truth = cfg["simulation"]["coil"]
                arcsec = 180 / math.pi * 3600
                for i in range(3):
                    self.assertLess(abs(fit["scale_nT_per_A"][i] / truth["scale_nT_per_A"][i] - 1),
                                    3 * math.sqrt(6 / n) * sigma / f, fit["scale_nT_per_A"])
                    fitted_rate = fit["drift"]["coefficients"][0][i]
                    self.assertLess(abs(fitted_rate - rate[i]),
                                    3 * fit["drift"]["coefficients_sigma"][0][i], fit["drift"])
                for name in ("gamma1", "xi1", "xi2"):
                    self.assertAlmostEqual(fit["axes"][name], truth["axes"][name],
                                           delta=3 * math.sqrt(15 / n) * sigma / f * arcsec)
                self.assertEqual(fit["drift"]["order"], 1)
                self.assertEqual(fit["warnings"], [])
                self.assertGreater(fit["chi_square"]["probability"], 1e-3)

                plain = c.call("calibration.fit",
                               {"sweep_id": sid, "method": "coil-scalar", "drift_order": 0})
                self.assertEqual(len(plain["warnings"]), 1, plain["warnings"])
                self.assertIn("χ²", plain["warnings"][0])
                # Not degraded silently: the warning is an event of the list too.
                fit_events = [e for e in c.event_list(limit=500) if e.get("code") == "fit_warning"]
                self.assertEqual(len(fit_events), 1, fit_events)
                self.assertEqual(fit_events[0]["severity"], "minor")
                self.assertIn(plain["warnings"][0], fit_events[0]["message"])
                with self.assertRaises(InvalidParamsError):
                    c.call("calibration.fit", {"sweep_id": sid, "method": "vector",
                                               "drift_order": 1})
        finally:
            self.assertEqual(d.stop(), 0, d.log())
        self.assertIn("is not the points' own noise", d.log())


class LoopTuneTest(unittest.TestCase):
    """loop.tune on the built-in simulated facility (coil tau 25 ms from L/R, reference at
    100 Hz): the gains of MATH.md section 9, kept by the loop, which then holds the field."""

    def test_tune_sets_gains_for_60_degrees_and_reports_the_rejection(self):
        d = start_coild(COILD, load_config(SIM_JSON))
        try:
            with Client(port=d.port, owner="tuner", timeout=60) as c, c.control():
                deadline = time.monotonic() + 10
                while c.loop_status().raw["sample_period_s"] is None:
                    self.assertLess(time.monotonic(), deadline, "no reference samples")
                    time.sleep(0.05)
                before = c.loop_status().raw
                self.assertEqual((before["kp"], before["ki"]), (0.5, 20.0))
                t = c.loop_tune()
                self.assertAlmostEqual(t["plant"]["tau_s"], 0.025)
                self.assertAlmostEqual(t["plant"]["sample_s"], 0.01, delta=0.001)
                self.assertGreaterEqual(t["phase_margin_deg"], 60.0)
                self.assertLess(t["phase_margin_deg"], 61.0)
                self.assertLessEqual(t["rejection_dB"]["1Hz"], -20.0)
                self.assertLessEqual(t["rejection_dB"]["0.1Hz"], -40.0)
                self.assertLessEqual(t["step_overshoot"], 0.10)
                self.assertEqual(t["previous"], {"kp": 0.5, "ki": 20.0})
                after = c.loop_status().raw
                self.assertEqual((after["kp"], after["ki"]), (t["kp"], t["ki"]))
                # The tuned loop holds a field, and a 1000 nT step settles.
                c.field_set([20000.0, -10000.0, 40000.0], wait=True, timeout_s=30)
                c.loop_set("closed")
                c.field_set([20000.0, -10000.0, 39000.0], wait=True, timeout_s=30)
                st = c.loop_status()
                self.assertEqual((st.state, st.reason), ("running", None))
                self.assertTrue(st.settled, st)
                with self.assertRaises(InvalidParamsError):
                    c.call("loop.tune", {"phase_margin_deg": 95})
        finally:
            self.assertEqual(d.stop(), 0, d.log())
        self.assertIn("loop: gains set to kp 1.7", d.log())

    def test_identify_measures_the_coils_time_constant_and_tune_uses_it(self):
        """coil.identify on a simulated coil whose tau (40 ms) is not the configured L/R
        (25 ms): it measures 40 ms, keeps it in the coil history, and loop.tune takes it."""
        cfg = load_config(SIM_JSON)
        cfg["simulation"]["coil_time_constant_s"] = 0.04
        d = start_coild(COILD, cfg)
        try:
            with Client(port=d.port, owner="tuner", timeout=60) as c, c.control():
                c.field_set([20000.0, -10000.0, 40000.0], wait=True, timeout_s=30)
                before = c.facility_status().commanded_A
                r = c.coil_identify()
                self.assertEqual([a["axis"] for a in r["axes"]], ["x", "y", "z"])
                for a in r["axes"]:
                    self.assertLess(abs(a["tau_s"] - 0.04), max(3 * a["tau_sigma_s"], 0.004), a)
                    self.assertLess(a["tau_sigma_s"], 0.004, a)
                    self.assertAlmostEqual(a["amplitude_nT"], 100.0, delta=5.0)
                self.assertAlmostEqual(r["tau_s"], 0.04, delta=0.004)
                print("\ncoil.identify on a 40 ms coil: " + ", ".join(
                    f"{a['axis']} tau {a['tau_s'] * 1e3:.2f} +- {a['tau_sigma_s'] * 1e3:.2f} ms, "
                    f"delay {a['delay_s'] * 1e3:.2f} +- {a['delay_sigma_s'] * 1e3:.2f} ms"
                    for a in r["axes"]))
                after = c.facility_status().commanded_A
                self.assertLess(max(abs(x - y) for x, y in zip(after, before)), 1e-9)
                history = c.call("coil.history")["changes"]
                self.assertEqual(history[-1]["action"], "identify")
                self.assertEqual(history[-1]["details"]["tau_s"], r["tau_s"])
                deadline = time.monotonic() + 10
                while c.loop_status().raw["sample_period_s"] is None:
                    self.assertLess(time.monotonic(), deadline, "no reference samples")
                    time.sleep(0.05)
                t = c.loop_tune()
                self.assertEqual(t["plant"]["tau_from"], "coil.identify")
                self.assertAlmostEqual(t["plant"]["tau_s"], r["tau_s"])
                self.assertGreaterEqual(t["phase_margin_deg"], 60.0)
                # A sweep's default settle is now 8 of the measured tau, not of L/R (0.2 s).
                started = c.sweep_start([30000.0], {"kind": "fibonacci", "count": 1}, "dut",
                                        samples=2)
                self.assertAlmostEqual(started.raw["settle_s"], 8 * r["tau_s"])
                deadline = time.monotonic() + 30
                while c.sweep_status(started.sweep_id).state == "running":
                    self.assertLess(time.monotonic(), deadline, "the sweep did not finish")
                    time.sleep(0.1)
        finally:
            self.assertEqual(d.stop(), 0, d.log())


class CoilVectorCalibrationTest(unittest.TestCase):
    """calibration.fit coil-vector on a sweep of a calibrated vector magnetometer, and
    coil.load_applied bringing the applied model back after a restart."""

    def test_vector_fit_applied_survives_a_restart_only_with_load_applied(self):
        cfg = coil_calibration_config()
        d = start_coild(COILD, cfg)
        workdir = d.workdir
        try:
            with Client(port=d.port, owner="coil-cal", timeout=300) as c, c.control():
                with c.sweep([50000.0], {"kind": "fibonacci", "count": 60}, "probe", samples=2) as sweep:
                    for _ in sweep:
                        pass
                fit = c.call("calibration.fit", {"sweep_id": sweep.sweep_id, "method": "coil-vector"})
                # The probe is noiseless and ideal: the hidden coil comes back to rounding.
                for i in range(3):
                    true_scale = cfg["simulation"]["coil"]["scale_nT_per_A"][i]
                    self.assertAlmostEqual(fit["scale_nT_per_A"][i] / true_scale, 1.0, delta=1e-7)
                for name in ("gamma1", "xi1", "xi2"):
                    self.assertAlmostEqual(fit["axes"][name], cfg["simulation"]["coil"]["axes"][name],
                                           delta=1e-3)
                self.assertEqual(len(fit["covariance"]), 12)
                with self.assertRaises(InvalidParamsError):
                    c.call("calibration.fit", {"sweep_id": sweep.sweep_id, "method": "coil-scalar"})
                c.call("coil.apply", {"calibration_id": fit["calibration_id"]})
        finally:
            self.assertEqual(d.stop(), 0, d.log())

        def running_coil(load_applied):
            cfg["coil"]["load_applied"] = load_applied
            restarted = start_coild(COILD, cfg, workdir=workdir)
            try:
                with Client(port=restarted.port) as c:
                    return c.call("coil.history")["coil"]
            finally:
                self.assertEqual(restarted.stop(), 0, restarted.log())

        def close(a, b):
            return all(math.isclose(x, y, rel_tol=1e-12, abs_tol=1e-12)
                       for x, y in zip(a["scale_nT_per_A"] + a["background_nT"] + sum(a["U"], []),
                                       b["scale_nT_per_A"] + b["background_nT"] + sum(b["U"], [])))
        self.assertTrue(close(running_coil(True), fit["coil"]))
        self.assertTrue(close(running_coil(False), fit["coil_before"]))


def backdoor(port, request):
    with socket.create_connection(("127.0.0.1", port), timeout=5) as s:
        s.sendall((json.dumps(request) + "\n").encode())
        reply = json.loads(s.makefile("rb").readline())
    if not reply.get("ok"):
        raise AssertionError(f"backdoor refused {request}: {reply}")
    return reply


def modbus_config(source_ports, stream_port, reference_port=None):
    """sim.json with its sources on Modbus TCP (pipelined, so every fault test drives that path;
    the driver tests cover one transaction at a time) and its DUT as a TCP line stream, all
    served by coil-sim; with `reference_port`, the reference (and so the closed loop) too, as a
    stream."""
    cfg = load_sim()
    reference = next(m for m in cfg["magnetometers"] if m["name"] == "reference")
    f32 = {"table": "holding", "address": 0, "type": "float32", "word_order": "big"}
    cfg["current_sources"] = [
        {"name": f"psu-{a}", "axis": a, "driver": "modbus-tcp", "host": "127.0.0.1", "port": port,
         "unit": 1, "response_timeout_s": 0.2, "pipeline": True, "setpoint": f32, "readback": f32,
         "measured": {"table": "input", "address": 0, "type": "float32", "word_order": "big"},
         "output": {"table": "coil", "address": 0}}
        for a, port in zip("xyz", source_ports)]
    cfg["magnetometers"] = [{"name": "dut", "driver": "stream-tcp", "role": "dut",
                             "host": "127.0.0.1", "port": stream_port, "separator": ",",
                             "columns": {"x": 0, "y": 1, "z": 2, "temperature": 3}}]
    if reference_port is not None:
        cfg["magnetometers"].append({"name": "reference", "driver": "stream-tcp", "role": "reference",
                                     "host": "127.0.0.1", "port": reference_port, "separator": ",",
                                     "columns": {"x": 0, "y": 1, "z": 2, "temperature": 3},
                                     "calibration": reference["calibration"]})
        return cfg
    del cfg["simulation"]["magnetometers"]["reference"]
    del cfg["control"]["loop"]  # it closes on the reference, which this facility does not have
    return cfg


def fault_clear_succeeds(client):
    try:
        client.fault_clear()
        return True
    except CoildError:
        return False


class CoilSimFacility(unittest.TestCase):
    """coild driving coil-sim over Modbus TCP (and, with `with_reference`, the closed loop on a
    reference that coil-sim streams), one pair per test, and the helpers to watch them."""

    with_reference = False

    def setUp(self):
        self.workdir = scratch_dir()
        self.sim_ports = [free_port() for _ in range(3)]
        self.stream_port = free_port()
        self.backdoor_port = free_port()
        reference_port = free_port() if self.with_reference else None
        self.config = write_config(
            self.facility_config(self.sim_ports, self.stream_port, reference_port), self.workdir)
        self.start_sim()
        # Cleanups, not tearDown: they also run when start_coild() fails, so no coil-sim is left.
        self.addCleanup(lambda: self.sim.stop())
        self.start_coild()
        self.addCleanup(lambda: self.coild.stop())

    def facility_config(self, ports, stream_port, reference_port):
        """The config coild and coil-sim share: sources on `ports`, the DUT's stream on
        `stream_port`."""
        return modbus_config(ports, stream_port, reference_port)

    def start_sim(self):
        self.sim = Daemon(COIL_SIM, ["--config", self.config, "--backdoor",
                                     f"127.0.0.1:{self.backdoor_port}"],
                          port=self.backdoor_port, workdir=self.workdir)

    def start_coild(self):
        self.port = free_port()
        self.coild = Daemon(COILD, ["--config", self.config, "--listen", f"127.0.0.1:{self.port}"],
                            port=self.port, workdir=self.workdir)

    def sim_setpoints(self):
        state = backdoor(self.backdoor_port, {"get": "state"})
        return [axis["setpoint_A"] for axis in state["axes"]]

    def wait_for(self, predicate, timeout=10.0):
        return wait_for(predicate, timeout)


class CoilSimTest(CoilSimFacility):
    """coild driving coil-sim over Modbus TCP: adoption, device loss and return, read-back."""

    def test_restart_adopts_what_the_sources_hold(self):
        c = Client(port=self.port)
        r = c.field_set([2000.0, -1000.0, 500.0], wait=True, timeout_s=30)
        c.close()
        self.assertEqual(self.coild.stop(), 0)
        held = self.sim_setpoints()
        for i in range(3):  # the simulated sources quantise to 1e-5 A
            self.assertAlmostEqual(held[i], r.currents_A[i], delta=1e-5)
        self.start_coild()
        c = Client(port=self.port)
        status = c.facility_status()
        for i in range(3):
            self.assertAlmostEqual(status.commanded_A[i], held[i], delta=1e-6)
        time.sleep(0.3)
        self.assertEqual(self.sim_setpoints(), held)  # nothing was written at start-up
        c.close()

    def test_device_loss_latches_refuses_writes_and_clears_when_back(self):
        c = Client(port=self.port)
        c.field_set([1000.0, 1000.0, 1000.0], wait=True, timeout_s=30)
        backdoor(self.backdoor_port, {"source": "psu-y", "fault": {"disconnected": True}})
        faults = self.wait_for(lambda: c.fault_list())
        self.assertEqual(faults[0].device, "psu-y")
        self.assertIn(faults[0].reason, ("device unavailable", "timeout"))
        self.assertEqual(c.facility_status().state, "fault")
        with self.assertRaises(FaultError) as e:
            c.field_set([0, 0, 0])
        self.assertEqual(e.exception.code, -32006)
        with self.assertRaises(CoildError):
            c.fault_clear()  # still gone
        before = self.sim_setpoints()
        # The outage is logged per state change and reconnect attempt (back-off from 0.5 s),
        # not per poll: that flooded about 50 lines/s.
        self.wait_for(lambda: "reconnect attempts every 1.00 s" in self.coild.log())
        down_lines = [l for l in self.coild.log(tail=None).splitlines() if "psu-y" in l]
        self.assertLessEqual(len(down_lines), 8, "\n".join(down_lines))
        backdoor(self.backdoor_port, {"clear": True})

        self.wait_for(lambda: fault_clear_succeeds(c))
        self.assertEqual(c.fault_list(), [])
        self.assertEqual(self.sim_setpoints(), before)
        c.field_set([0, 0, 0], wait=True, timeout_s=30)
        c.close()

    def test_server_killed_and_restarted_is_not_sent_stale_setpoints(self):
        c = Client(port=self.port)
        c.field_set([3000.0, 0.0, 0.0], wait=True, timeout_s=30)
        self.sim.stop(signal.SIGKILL)
        self.wait_for(lambda: len(c.fault_list()) >= 1)
        self.start_sim()  # a fresh simulator: every set-point back at 0 A
        self.wait_for(lambda: self.sim_setpoints() is not None)

        self.wait_for(lambda: fault_clear_succeeds(c), timeout=30)
        time.sleep(0.3)
        self.assertEqual(self.sim_setpoints(), [0.0, 0.0, 0.0])
        status = c.facility_status()
        self.assertEqual(status.commanded_A, [0.0, 0.0, 0.0])
        c.close()

    def test_readback_that_does_not_follow_is_a_fault(self):
        c = Client(port=self.port)
        backdoor(self.backdoor_port, {"source": "psu-x", "fault": {"readback_frozen": True}})
        with self.assertRaises(ReadbackMismatchError) as e:
            c.field_set([5000.0, 0, 0], wait=True, timeout_s=30)
        self.assertEqual(e.exception.code, -32009)
        self.assertEqual(e.exception.data["reason"], "readback mismatch")
        self.assertEqual(c.facility_status().state, "fault")
        c.close()


class ReferenceLossTest(CoilSimFacility):
    """The closed loop on a reference that coil-sim serves as a TCP stream, and loses."""

    with_reference = True

    def test_a_sweep_with_the_loop_selected_but_suspended_fails_naming_the_reason(self):
        c = Client(port=self.port, timeout=30.0)
        c.field_set([20000.0, -10000.0, 40000.0], wait=True, timeout_s=30)
        c.loop_set("closed")
        self.wait_for(lambda: c.loop_status().settled, timeout=20)
        backdoor(self.backdoor_port, {"fault": {"disconnected": True}, "magnetometer": "reference"})
        self.wait_for(lambda: c.loop_status().state == "suspended")
        sid = c.sweep_start([20000.0], {"kind": "fibonacci", "count": 4}, "dut", samples=2).sweep_id
        st = self.wait_for(lambda: (s := c.sweep_status(sid)).finished and s, timeout=30)
        # Not one point recorded as if the loop held the field.
        self.assertEqual((st.state, st.point), ("failed", 0))
        self.assertIn("the closed loop is selected but suspended (reference_stale)", st.error)
        c.close()

    def test_a_lost_reference_suspends_the_loop_and_the_currents_hold(self):
        c = Client(port=self.port, timeout=30.0)
        c.field_set([20000.0, -10000.0, 40000.0], wait=True, timeout_s=30)
        c.loop_set("closed")
        self.wait_for(lambda: c.loop_status().settled, timeout=20)
        before = c.facility_status().commanded_A
        lost_at = time.monotonic()
        backdoor(self.backdoor_port, {"fault": {"disconnected": True}, "magnetometer": "reference"})
        st = self.wait_for(lambda: (s := c.loop_status()).state == "suspended" and s)
        suspended_after = time.monotonic() - lost_at
        self.assertEqual(st.reason, "reference_stale")
        # stale_after_s is 0.5 s; allow for the polling here and the link going down.
        self.assertLess(suspended_after, 0.5 + 0.5)
        # Held: no step at the loss (the loop's last corrections are µA), and nothing after it.
        held = c.facility_status().commanded_A
        self.assertLess(max(abs(h - b) for h, b in zip(held, before)), 1e-4)
        time.sleep(1.0)
        self.assertEqual(c.facility_status().commanded_A, held)
        # field.set {wait} while the loop is selected but suspended: the read-back settles, but
        # nothing holds the field on the target, so it is not called settled (issue 28).
        with self.assertRaises(InvalidStateError) as e:
            c.field_set([20000.0, -10000.0, 40000.0], wait=True, timeout_s=30)
        self.assertEqual(e.exception.code, -32012)
        self.assertIn("suspended (reference_stale)", str(e.exception))
        self.assertEqual(e.exception.data["loop_reason"], "reference_stale")
        suspended = [e for e in c.event_list(limit=500) if e.get("code") == "loop_suspended"]
        self.assertEqual(len(suspended), 1, suspended)
        self.assertIn("suspended (reference_stale)", suspended[0]["message"])
        held = c.facility_status().commanded_A
        # The reference comes back: the loop stays suspended until it is closed again.
        backdoor(self.backdoor_port, {"clear": True})
        self.wait_for(lambda: next(d for d in c.facility_status().devices
                                   if d["name"] == "reference")["connected"], timeout=15)
        time.sleep(0.6)
        self.assertEqual(c.loop_status().state, "suspended")
        self.assertEqual(c.facility_status().commanded_A, held)
        c.loop_set("closed")
        self.wait_for(lambda: c.loop_status().settled, timeout=20)
        c.close()


class PolledMagnetometerTest(unittest.TestCase):
    """An scpi-tcp magnetometer served by coil-sim is asked rate_hz times a second, not back to
    back (that ran at about 27 000 queries/s)."""

    def test_queries_follow_rate_hz(self):
        workdir = scratch_dir()
        stream_port, backdoor_port = free_port(), free_port()
        cfg = modbus_config([free_port() for _ in range(3)], stream_port)
        cfg["magnetometers"][0].update({"driver": "scpi-tcp", "query": "FETC?", "rate_hz": 20})
        config = write_config(cfg, workdir)
        sim = Daemon(COIL_SIM, ["--config", config, "--backdoor", f"127.0.0.1:{backdoor_port}"],
                     port=backdoor_port, workdir=workdir)
        self.addCleanup(sim.stop)
        port = free_port()
        coild = Daemon(COILD, ["--config", config, "--listen", f"127.0.0.1:{port}"], port=port,
                       workdir=workdir)
        self.addCleanup(coild.stop)
        c = Client(port=port)
        self.addCleanup(c.close)
        # Each sample waits for its slot, so 10 of them span 9 periods of 50 ms.
        r = c.magnetometer_read("dut", samples=10, timeout_s=10)
        self.assertEqual(r.count, 10)
        span = (datetime.fromisoformat(r.t_last) - datetime.fromisoformat(r.t_first))
        self.assertGreater(span.total_seconds(), 9 * 0.05 - 0.005)
        self.assertLess(span.total_seconds(), 2.0)
        dut = next(d for d in c.facility_status().devices if d["name"] == "dut")
        self.assertIn("missed_deadlines", dut)  # a count the load decides; present is what we know


class SystemdNotifyTest(unittest.TestCase):
    """sd_notify over a datagram socket of our own, as systemd would provide it."""

    def test_ready_status_watchdog_and_stopping(self):
        workdir = scratch_dir()
        path = os.path.join(workdir, "notify.sock")
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        sock.bind(path)
        sock.settimeout(10)
        port = free_port()
        env = dict(os.environ, NOTIFY_SOCKET=path, WATCHDOG_USEC="400000")
        proc = subprocess.Popen([COILD, "--listen", f"127.0.0.1:{port}"], cwd=workdir, env=env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            messages = []
            while not any("READY=1" in m for m in messages):
                messages.append(sock.recv(4096).decode())
            # READY=1 comes only once the API is listening.
            socket.create_connection(("127.0.0.1", port), timeout=2).close()
            pings = 0
            deadline = time.monotonic() + 3
            while time.monotonic() < deadline and pings < 3:
                messages.append(sock.recv(4096).decode())
                pings += messages[-1] == "WATCHDOG=1"
            self.assertEqual(pings, 3)
            proc.send_signal(signal.SIGTERM)
            rest = []
            while not any("STOPPING=1" in m for m in rest):
                rest.append(sock.recv(4096).decode())
            self.assertEqual(proc.wait(30), 0)
            self.assertTrue(any(m.startswith("STATUS=") for m in messages + rest))
        finally:
            if proc.poll() is None:
                proc.kill()
            sock.close()


if __name__ == "__main__":
    unittest.main()
