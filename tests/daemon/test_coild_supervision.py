"""coild end to end against devices that misbehave and a second coild (FAULT_MATRIX X26-X31):
coil-sim over Modbus TCP, a real Modbus client (mbpoll) changing a set-point behind coild's back,
a one-milliamp set-point register, and starts that must fail before any device is touched.

Run with COILD, COIL_SIM (and MBPOLL, default mbpoll) set, as ctest's coild_supervision does;
FailedStartTest is also run against an AddressSanitizer build of coild by .ci/run."""
import os
import shutil
import subprocess
import time
import unittest

from coild_test_support import Daemon, free_port, scratch_dir, start_coild, write_config
from test_coild import COILD, CoilSimFacility, Client, modbus_config

MBPOLL = os.environ.get("MBPOLL", shutil.which("mbpoll") or "mbpoll")
EXIT_LOCKED = 73


def exited(daemon, timeout=20.0):
    """The exit code of a coild that must not start, and its log."""
    daemon.proc.wait(timeout)
    return daemon.stop(), daemon.log(tail=None)


class HoldingTest(CoilSimFacility):
    def test_a_set_point_changed_behind_coilds_back_is_a_latched_mismatch_within_a_second(self):
        c = Client(port=self.port)
        c.field_set([20000.0, -10000.0, 5000.0], wait=True, timeout_s=30)
        time.sleep(1.5)  # held long enough that the read-back has slowed to its holding period
        self.assertEqual(c.fault_list(), [])
        psu_y = self.sim_ports[1]
        started = time.monotonic()
        # A second program writes psu-y's float32 set-point register (holding 0).
        subprocess.run([MBPOLL, "-1", "-0", "-B", "-t", "4:float", "-r", "0", "-p", str(psu_y),
                        "127.0.0.1", "0.25"], check=True, capture_output=True, timeout=10)
        faults = self.wait_for(lambda: c.fault_list(), timeout=5)
        # The holding read-back period (0.25 s) and control.hold_tolerance_time_s (0.5 s), plus
        # the time mbpoll takes to connect and this loop to look.
        self.assertLess(time.monotonic() - started, 1.3)
        self.assertEqual(faults[0].device, "psu-y")
        self.assertEqual(faults[0].reason, "readback mismatch")
        self.assertIn("read-back mismatch while holding: axis y: set-point read back 0.25 A",
                      faults[0].message)
        status = c.facility_status()
        self.assertEqual(status.state, "fault")
        self.assertFalse(status.settled)
        c.close()


class OneMilliampRegisterTest(CoilSimFacility):
    """A set-point register of int16 x 0.001 A (1 mA a count), coil-sim serving the same map."""

    def facility_config(self, ports, stream_port, reference_port):
        cfg = modbus_config(ports, stream_port, reference_port)
        milliamps = {"table": "holding", "address": 0, "type": "int16", "scale": 0.001}
        for source in cfg["current_sources"]:
            source["setpoint"] = milliamps
            source["readback"] = milliamps
        return cfg

    def test_every_field_settles_on_whole_milliamps_and_the_coarse_axis_is_named(self):
        c = Client(port=self.port)
        describe = c.coil_describe()
        self.assertEqual(describe["setpoint_step_A"], [0.001, 0.001, 0.001])
        # 1 mA at sim.json's 10 000 nT/A: 10 nT a count, against a 1 nT read-back tolerance.
        for axis, resolution in zip("xyz", describe["field_resolution_nT"]):
            self.assertAlmostEqual(resolution, 10.0, delta=0.01)
        self.assertEqual(len(describe["warnings"]), 3)
        self.assertIn("axis x: the set-point resolves 0.001 A = 10 nT", describe["warnings"][0])
        self.assertIn("fields are reached to ±5 nT", describe["warnings"][0])
        for target in ([1234.5, -2481.6, 777.7], [-30000.0, 12345.6, 4000.4]):
            r = c.field_set(target, wait=True, timeout_s=30)
            self.assertTrue(r.settled)
            for current in r.currents_A:
                self.assertAlmostEqual(current * 1000, round(current * 1000), delta=1e-6)
            for got, want in zip(r.field_nT, target):
                self.assertLess(abs(got - want), 5.1)  # half a count, and the background's part
        self.assertEqual(c.fault_list(), [])
        c.close()

    def test_check_config_warns_naming_each_coarse_axis(self):
        out = subprocess.run([COILD, "--check-config", self.config], capture_output=True,
                             text=True, timeout=30)
        self.assertEqual(out.returncode, 0, out.stderr)
        warnings = [l for l in out.stderr.splitlines() if l.startswith("warning: axis ")]
        self.assertEqual([w.split(":")[1].strip() for w in warnings], ["axis x", "axis y", "axis z"])


class SecondCoildTest(CoilSimFacility):
    def test_a_second_coild_on_the_same_devices_refuses_before_it_opens_one(self):
        c = Client(port=self.port)
        r = c.field_set([3000.0, 2000.0, -1000.0], wait=True, timeout_s=30)
        held = self.sim_setpoints()
        # Another data_dir and port, and a start policy that would ramp the coils to zero.
        workdir = scratch_dir()
        cfg = modbus_config(self.sim_ports, self.stream_port)
        cfg["policy"]["on_start"] = "ramp_to_zero"
        port = free_port()
        second = Daemon(COILD, ["--config", write_config(cfg, workdir), "--listen",
                                f"127.0.0.1:{port}"], port=port, workdir=workdir, wait_listen=False)
        code, log = exited(second)
        self.assertEqual(code, EXIT_LOCKED, log)
        self.assertIn(f"another coild (PID {self.coild.proc.pid}) holds device endpoint "
                      f"modbus-tcp 127.0.0.1:{self.sim_ports[0]} unit 1", log)
        self.assertNotIn("connected", log)
        self.assertEqual(self.sim_setpoints(), held)
        self.assertEqual(c.facility_status().commanded_A, r.currents_A)
        c.close()


class FailedStartTest(unittest.TestCase):
    """Starts that fail: a second coild on a data_dir a running one holds, and one whose port
    is taken. Each exits at once with a message that names what, without touching a device and
    without a crash (run under AddressSanitizer too)."""

    def setUp(self):
        self.first = start_coild(COILD)
        self.addCleanup(self.first.stop)

    def test_a_second_coild_on_the_same_data_dir_refuses_naming_the_first(self):
        port = free_port()
        second = Daemon(COILD, ["--listen", f"127.0.0.1:{port}"], port=port,
                        workdir=self.first.workdir, wait_listen=False)
        code, log = exited(second)
        self.assertEqual(code, EXIT_LOCKED, log)
        self.assertIn(f"another coild (PID {self.first.proc.pid}) holds data_dir coild-data", log)
        self.assertNotIn("connected", log)

    def test_a_taken_port_fails_the_start_naming_the_address_before_any_device_is_touched(self):
        second = Daemon(COILD, ["--listen", f"127.0.0.1:{self.first.port}"], port=self.first.port,
                        workdir=scratch_dir(), wait_listen=False)
        code, log = exited(second)
        self.assertEqual(code, 1, log)  # not a signal: the failed start shuts down cleanly
        self.assertIn(f"cannot listen for JSON-RPC on 127.0.0.1:{self.first.port}: "
                      "Address already in use", log)
        self.assertNotIn("connected", log)
        self.assertNotIn("adopted", log)
        self.assertNotIn("Sanitizer", log)

    def test_a_taken_http_port_fails_the_start_the_same_way(self):
        port = free_port()
        busy = Daemon(COILD, ["--listen", f"127.0.0.1:{port}", "--http-listen",
                              f"127.0.0.1:{self.first.port}"], port=port, workdir=scratch_dir(),
                      wait_listen=False)
        code, log = exited(busy)
        self.assertEqual(code, 1, log)
        self.assertIn(f"cannot listen for HTTP on 127.0.0.1:{self.first.port}", log)
        self.assertNotIn("connected", log)


if __name__ == "__main__":
    unittest.main()
