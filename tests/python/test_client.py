"""coild_client against a real coild (the built-in simulated facility, config/sim.json), and
against stand-in servers for what coild never does (stay silent, close mid-call).

Environment: COILD names coild (default build/daemon/coild). Run with /usr/bin/python3 -m pytest.
"""
import hashlib
import math
import os
import re
import socket
import struct
import sys
import threading
import time
from contextlib import contextmanager

import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "daemon"))
# coild_test_support before coild_client: it puts python/ (the package) on sys.path.
from coild_test_support import (PYTHON_DIR, REPO, coil_calibration_config,  # noqa: E402
                                load_config, start_coild)
from coild_client import (BackgroundMeasurement, BusyError, Client, CoildError,  # noqa: E402
                          CoilChange, CoilFitResult, CoilHistory, CoilModel, FitResult,
                          InvalidParamsError, InvalidRequestError, InvalidStateError, LimitError,
                          LockedError, MethodNotFoundError, RequestTimeout, SetResult,
                          UnauthorizedError)
from coild_client.errors import error_from_wire  # noqa: E402

COILD = os.environ.get("COILD", os.path.join(REPO, "build", "daemon", "coild"))
SIM = load_config(os.path.join(REPO, "config", "sim.json"))  # what coild runs with no --config
FIELD_LIMIT_NT = SIM["coil"]["limits"]["field_nT"]
READBACK_TOLERANCE_NT = SIM["control"]["readback_tolerance_nT"]
TOKEN = "pytest-s3cret"
ARCSEC_PER_RAD = 180.0 / math.pi * 3600.0


@pytest.fixture(scope="module")
def coild():
    daemon = start_coild(COILD)
    yield daemon
    assert daemon.stop() == 0, daemon.log()


@pytest.fixture
def client(coild):
    with Client(port=coild.port, timeout=10.0) as c:
        yield c


def eq8_field(describe, background_nT, currents_A):
    """The field currents make, computed here: B = U (s ∘ I) + B_background."""
    u, s = describe["U"], describe["scale_nT_per_A"]
    return [background_nT[i] + sum(u[i][j] * s[j] * currents_A[j] for j in range(3))
            for i in range(3)]


def near_background_directions(background_nT):
    """The background's direction and three a few degrees off it: a sweep on the shell of
    |background| then needs small currents, so each point's ramp is short at the 2 A/s slew."""
    magnitude = math.dist(background_nT, [0, 0, 0])
    u = [b / magnitude for b in background_nT]
    tilted = [[u[j] + (0.05 if j == i else 0.0) for j in range(3)] for i in range(3)]
    return magnitude, [u, *tilted]


# --- the package against API.md ---------------------------------------------------------------

def api_methods():
    """Every method daemon/API.md documents: the method names in its `### ` headings (`### a / b
    (write)`, or prose such as `### Coil calibration: calibration.fit coil-scalar / coil-vector,
    coil.apply, ...`: the lower-case words and dotted names, not `coil-scalar` or `Coil`), each
    once, and `auth`."""
    with open(os.path.join(REPO, "daemon", "API.md")) as f:
        headings = [line[4:] for line in f.read().splitlines() if line.startswith("### ")]
    names = ["auth"]
    for heading in headings:
        for word in re.split(r"[\s/,]+", heading):
            if re.fullmatch(r"[a-z]+(\.[a-z_]+)*", word) and word not in names:
                names.append(word)
    return names


def test_every_api_method_has_a_client_method_and_a_readme_row():
    methods = api_methods()
    assert len(methods) == 47 and {"profile.result", "coil.history", "event.ack", "loop.tune"} <= set(methods), methods
    with open(os.path.join(PYTHON_DIR, "README.md")) as f:
        table = set(re.findall(r"^\| `([a-z.]+)` \|", f.read(), re.MULTILINE))
    for method in methods:
        assert callable(getattr(Client, method.replace(".", "_"), None)), method
        assert method in table, f"{method} missing from python/README.md's API coverage"


def test_error_class_follows_reason_then_code():
    busy = error_from_wire({"code": -32011, "message": "busy", "data": {"reason": "busy"}})
    assert type(busy) is BusyError and busy.reason == "busy"
    assert type(error_from_wire({"code": -32601, "message": "Method not found: 'x'"})) is MethodNotFoundError
    # A standard code's reason does not choose the class: a stalled line is no RequestTimeout.
    stalled = error_from_wire({"code": -32600, "message": "Invalid Request: timeout",
                               "data": {"reason": "timeout"}})
    assert type(stalled) is InvalidRequestError
    # A reason or code this client does not know yet still arrives, as the base class.
    unknown = error_from_wire({"code": -32050, "message": "new", "data": {"reason": "brand new"}})
    assert type(unknown) is CoildError and (unknown.code, unknown.reason) == (-32050, "brand new")
    assert str(unknown) == "new [-32050 brand new]"
    assert isinstance(RequestTimeout(None, "slow"), TimeoutError)


# --- against coild --------------------------------------------------------------------------------

def test_hello_and_facility_status(client):
    assert client.hello.api_version == 1
    assert client.hello.auth_required is False
    assert isinstance(client.hello.session, int)
    status = client.facility_status()
    assert status.state in ("idle", "holding", "ramping")
    assert status.background_nT == SIM["coil"]["background_nT"]
    assert len(status.commanded_A) == 3
    assert [a.axis for a in status.axes] == ["x", "y", "z"]
    assert {d["name"] for d in status.devices} == {"psu-x", "psu-y", "psu-z", "dut", "reference"}
    assert status.loop.mode == "open"  # sim.json configures a loop, open until loop.set
    assert status.faults == []
    assert status.raw["devices"] is status.devices  # the dict coild sent is kept whole


def test_field_set_waits_until_the_readback_is_within_tolerance(client):
    target = [1500.0, -2500.0, 4000.0]
    with client.control():
        r = client.field_set(target, wait=True, timeout_s=20)
    assert isinstance(r, SetResult) and r.settled
    assert r.target_nT == target
    # eq. 8 of the commanded currents, which sim.json's 10 µA set-point steps round: within half
    # a step (0.05 nT at 10 000 nT/A) of the target
    assert max(abs(f - t) for f, t in zip(r.field_nT, target)) < 0.06
    got = client.field_get()
    assert got.settled and got.target_nT == target
    # Settled means every axis's read-back within the field control.readback_tolerance_nT makes;
    # the coil is nearly orthogonal, so the axes barely mix.
    assert max(abs(f - t) for f, t in zip(got.field_nT, target)) <= 1.05 * READBACK_TOLERANCE_NT
    reading = client.magnetometer_read("reference", samples=10)
    assert (reading.name, reading.role, reading.count, reading.invalid) == ("reference", "reference", 10, 0)
    # The reference measures the simulation's truth, whose coil scales (~0.1 %) and background
    # (~10 nT) differ from their calibration: tens of nT, never thousands (nor µT for nT).
    assert max(abs(m - t) for m, t in zip(reading.field_nT, target)) < 50.0


def test_a_server_timeout_is_a_request_timeout_carrying_the_command(client):
    start = client.field_get().target_nT
    target = [start[0] + 20000.0, start[1], start[2]]  # 2 A on x at 2 A/s: a second's ramp
    with pytest.raises(RequestTimeout) as e:
        client.field_set(target, wait=True, timeout_s=0.05)
    assert (e.value.code, e.value.reason) == (-32008, "timeout")
    assert e.value.result.target_nT == target and not e.value.result.settled
    assert client.field_set(target, wait=True, timeout_s=20).settled


def test_replies_are_matched_by_id_not_by_order(client):
    start = client.field_get().target_nT
    target = [start[0] - 20000.0, start[1], start[2]]
    wait = client.request("field.set", {"B_nT": target, "wait": True, "timeout_s": 30}, timeout=60)
    status = client.facility_status()  # sent after the wait, answered before it
    assert not wait.done()
    assert status.state == "ramping"
    assert wait.result()["settled"]


def test_a_client_without_control_gets_locked_error_and_nothing_changes(coild, client):
    with Client(port=coild.port, owner="pytest-alice") as alice, alice.control() as lease:
        assert lease.holder.owner == "pytest-alice"
        before = client.facility_status()
        assert before.control.owner == "pytest-alice"
        with pytest.raises(LockedError) as e:
            client.field_set([0.0, 0.0, 0.0])
        assert (e.value.code, e.value.reason) == (-32003, "locked")
        assert e.value.holder.owner == "pytest-alice"
        assert e.value.holder.session == alice.hello.session
        after = client.facility_status()
        assert (after.target_nT, after.commanded_A) == (before.target_nT, before.commanded_A)
    assert client.facility_status().control is None  # released on leaving the block


def test_control_is_renewed_while_the_block_runs(coild):
    with Client(port=coild.port, owner="pytest-renewer") as c, Client(port=coild.port) as observer:
        with c.control(lease_s=0.5) as lease:
            assert lease.holder.lease_s == 0.5
            time.sleep(1.5)  # three leases without a request: only the renewals keep control
            held = observer.facility_status().control  # another owner's read renews nothing
            assert held is not None and held.owner == "pytest-renewer"
        assert observer.facility_status().control is None


def test_control_taken_away_is_reported_on_leaving(coild):
    with Client(port=coild.port, owner="pytest-alice") as alice, \
            Client(port=coild.port, owner="pytest-bob") as bob:
        with pytest.raises(InvalidStateError):
            with alice.control():
                bob.control_acquire(force=True)
        assert bob.facility_status().control.owner == "pytest-bob"
        bob.control_release()


def test_limit_error_and_the_output_unchanged(client):
    with client.control():
        client.field_set([100.0, 200.0, 300.0], wait=True, timeout_s=20)
        before = client.facility_status()
        with pytest.raises(LimitError) as e:
            client.field_set([2 * FIELD_LIMIT_NT, 0.0, 0.0])
    assert (e.value.code, e.value.limit, e.value.axis) == (-32004, "field_nT", "x")
    assert (e.value.value, e.value.max) == (2 * FIELD_LIMIT_NT, FIELD_LIMIT_NT)
    after = client.facility_status()
    assert (after.target_nT, after.commanded_A) == (before.target_nT, before.commanded_A)


def test_error_replies_raise_their_class(client):
    with pytest.raises(InvalidParamsError) as e:
        client.call("field.set", {"B_nT": [1, 2]})
    assert (e.value.code, e.value.path) == (-32602, "/params/B_nT")
    with pytest.raises(MethodNotFoundError):
        client.call("no.such.method")
    with pytest.raises(InvalidStateError):
        client.control_release()  # this connection holds nothing
    with pytest.raises(ValueError):
        client.field_set([math.nan, 0.0, 0.0])  # not JSON: refused before it is sent


def test_notifications_by_iterator_and_callback_none_lost(client):
    delivered = []
    first = threading.Event()

    def on_reading(notification):
        if notification.method == "readings":
            delivered.append(notification.payload)
            first.set()

    client.on_notification(on_reading)
    client.subscribe(["readings"])
    assert "readings" in client.topics
    assert first.wait(5)
    # Readings that arrive while a call waits for its reply are queued.
    client.magnetometer_read("dut", samples=20)
    client.unsubscribe(["readings"])
    client.remove_notification_callback(on_reading)
    queued = []
    with pytest.raises(RequestTimeout):  # the iteration's timeout ends it
        for n in client.notifications(timeout=0.5, method="readings"):
            queued.append(n.payload)
    dut = [r.sequence for r in queued if r.name == "dut"]
    assert len(dut) >= 20
    assert dut == list(range(dut[0], dut[0] + len(dut)))  # consecutive: not one dropped
    assert delivered == queued[:len(delivered)]  # the callback saw the same, in the same order
    reading = queued[-1]
    assert len(reading.eu) == 3 and reading.quality == "valid"
    assert abs(reading.utc_us / 1e6 - time.time()) < 30  # µs since the Unix epoch
    assert all((r.field_nT is None) == (r.name == "dut") for r in queued)  # only reference is calibrated


def test_sweep_context_manager_follows_progress_to_the_result(client):
    shell_nT, directions = near_background_directions(client.facility_status().background_nT)
    seen = []
    with client.control():
        with client.sweep([shell_nT], {"kind": "list", "points": directions}, "dut", samples=3,
                          timeout=30) as sweep:
            for progress in sweep:
                seen.append(progress)
                if progress.state == "running" and len(seen) == 1:
                    with pytest.raises(BusyError):
                        client.field_set([0.0, 0.0, 0.0])  # the sweep owns the field meanwhile
                    client.sweep_pause(sweep.sweep_id)
                elif progress.state == "paused":
                    client.sweep_resume(sweep.sweep_id)
    assert seen[-1].state == "done" and seen[-1].point == seen[-1].total == 4
    assert "paused" in [p.state for p in seen]
    assert [p.point for p in seen] == sorted(p.point for p in seen)
    assert "sweep" not in client.topics  # subscribed for the sweep, and unsubscribed after
    result = sweep.result()
    assert (result.sweep_id, result.state, len(result.points)) == (sweep.sweep_id, "done", 4)
    for point in result.points:
        assert abs(math.dist(point.target_nT, [0, 0, 0]) - shell_nT) < 1e-6
        assert point.count == 3
    # Four points cannot determine a vector fit: refused, with the count.
    with pytest.raises(InvalidStateError) as e:
        client.calibration_fit(sweep_id=sweep.sweep_id)
    assert e.value.data["points"] == 4


def test_sweep_context_manager_cancels_on_an_exception(client):
    shell_nT, directions = near_background_directions(client.facility_status().background_nT)
    with client.control():
        with pytest.raises(RuntimeError):
            with client.sweep([shell_nT], {"kind": "list", "points": directions}, "dut",
                              samples=50) as sweep:
                raise RuntimeError("the script failed mid-sweep")
        deadline = time.monotonic() + 10
        while client.sweep_status(sweep.sweep_id).state != "cancelled":
            assert time.monotonic() < deadline, client.sweep_status(sweep.sweep_id)
            time.sleep(0.05)


def test_calibration_fit_recovers_an_ideal_sensors_offsets(client):
    golden = math.pi * (3.0 - math.sqrt(5.0))
    offsets_EU = [10.0, -5.0, 3.0]
    points = []
    for i in range(20):
        z = 1.0 - 2.0 * (i + 0.5) / 20
        r = math.sqrt(1.0 - z * z)
        target = [50000.0 * r * math.cos(i * golden), 50000.0 * r * math.sin(i * golden), 50000.0 * z]
        points.append({"target_nT": target, "eu_mean": [t + o for t, o in zip(target, offsets_EU)]})
    fit = client.calibration_fit(points=points, method="vector")
    assert isinstance(fit, FitResult) and (fit.method, fit.points) == ("vector", 20)
    assert max(abs(o - want) for o, want in zip(fit.offsets_EU, offsets_EU)) < 1e-6
    assert max(abs(p - 1.0) for p in fit.p) < 1e-9
    assert max(fit.residual_rms_EU) < 1e-6 and len(fit.residuals) == 20
    # The full covariance, its rows named; no degree outside thin-shell.
    assert fit.covariance_parameters[:4] == ["O1", "M11", "M12", "M13"]
    assert len(fit.covariance) == len(fit.covariance_parameters) == 12
    assert all(len(row) == 12 for row in fit.covariance)
    assert (fit.degree, fit.degree_note) == (None, None)
    # Thin-shell without a degree: the highest 20 directions support, and why not higher.
    shell = client.calibration_fit(points=points, method="thin-shell")
    assert (shell.method, shell.degree) == ("thin-shell", 3)
    assert "degree 4" in shell.degree_note, shell.degree_note
    assert client.calibration_fit(points=points, method="thin-shell", degree=2).degree == 2
    scalar = client.calibration_fit(points=points, method="scalar")
    assert scalar.covariance_parameters == ["O1", "O2", "O3", "s1", "s2", "s3", "u1", "u2", "u3"]
    assert len(scalar.covariance) == 9


def test_coil_calibration_fit_apply_history_and_revert():
    """The facility calibrates its own coils: a scalar sweep through the configured coil model
    while the simulation's hidden coil differs from it (tests/daemon's acceptance scene, with a
    short sweep), the coil-scalar fit, coil.apply without a current step, coil.history,
    coil.revert to exactly the model before."""
    cfg = coil_calibration_config()
    truth = cfg["simulation"]
    true_scale = truth["coil"]["scale_nT_per_A"]
    true_angles = [truth["coil"]["axes"][name] for name in ("gamma1", "xi1", "xi2")]  # arcsec
    daemon = start_coild(COILD, cfg)
    try:
        with Client(port=daemon.port, owner="pytest-coil", timeout=30.0) as c, c.control():
            configured = c.coil_history()
            assert isinstance(configured, CoilHistory) and configured.changes == []
            assert configured.coil.scale_nT_per_A == cfg["coil"]["scale_nT_per_A"]
            with c.sweep([50000.0], {"kind": "fibonacci", "count": 100}, "scalar", samples=2,
                         timeout=60) as sweep:
                for progress in sweep:
                    pass
            assert (progress.state, progress.point) == ("done", 100), progress

            fit = c.coil_calibration_fit(sweep.sweep_id)
            assert isinstance(fit, CoilFitResult)
            assert (fit.method, fit.sweep_id, fit.magnetometer, fit.points) == \
                ("coil-scalar", sweep.sweep_id, "scalar", 100)
            # The hidden coil, not the configured one (0.2 % and ~100 arcsec off it), is found.
            for i in range(3):
                relative = abs(fit.scale_nT_per_A[i] - true_scale[i]) / true_scale[i]
                assert relative < 1e-5, fit.scale_nT_per_A
                assert 0 < fit.scale_sigma_nT_per_A[i] < 0.1  # nT/A
                assert abs(fit.background_nT[i] - truth["background_nT"][i]) < 0.5, fit.background_nT
            assert (fit.axes.convention, fit.axes.unit) == ("merayo2000", "arcsec")
            assert max(abs(a - t) for a, t in zip(fit.axes.angles_arcsec, true_angles)) < 1.0
            assert len(fit.axes.sigma) == len(fit.axes.deviations_arcsec) == 3
            assert fit.parameters == ["s1", "s2", "s3", "gamma1", "xi1", "xi2",
                                      "background_x", "background_y", "background_z"]
            assert len(fit.covariance) == 9 and all(len(row) == 9 for row in fit.covariance)
            # The covariance's diagonal is the square of the sigmas (nT/A, rad, nT).
            for i in range(3):
                assert math.isclose(math.sqrt(fit.covariance[i][i]), fit.scale_sigma_nT_per_A[i],
                                    rel_tol=1e-9)
                assert math.isclose(math.sqrt(fit.covariance[6 + i][6 + i]),
                                    fit.background_sigma_nT[i], rel_tol=1e-9)
                assert math.isclose(math.sqrt(fit.covariance[3 + i][3 + i]) * ARCSEC_PER_RAD,
                                    fit.axes.sigma[i], rel_tol=1e-6)  # angles in rad there
            assert len(fit.weights) == len(fit.residuals) == 100
            assert all(0.0 < w <= 1.0 for w in fit.weights)
            assert fit.residual_rms_nT < 0.5 and fit.conditioning > 1e-3
            assert fit.field_per_current_nT_per_A is None  # coil-vector only
            assert isinstance(fit.coil, CoilModel) and fit.coil_before == configured.coil
            assert fit.coil.axes.unit == "rad"
            assert max(abs(m - f) for m, f in zip(fit.coil.axes.angles_arcsec,
                                                   fit.axes.angles_arcsec)) < 1e-6
            assert fit.coil.scale_nT_per_A == fit.scale_nT_per_A
            # A scalar sweep cannot be fitted as coil-vector (it needs a calibrated vector sensor).
            with pytest.raises(InvalidParamsError):
                c.calibration_fit(sweep_id=sweep.sweep_id, method="coil-vector")

            c.field_set([30000.0, -25000.0, 30000.0], wait=True, timeout_s=20)
            before = c.facility_status()
            applied = c.coil_apply(fit.calibration_id)
            after = c.facility_status()
            # No current step: the same currents; the target is the field they make now.
            assert isinstance(applied, CoilChange)
            assert after.commanded_A == before.commanded_A == applied.commanded_A
            assert (applied.version, applied.action, applied.calibration_id) == \
                (1, "apply", fit.calibration_id)
            assert (applied.coil, applied.previous) == (fit.coil, fit.coil_before)
            model = {"U": fit.coil.U, "scale_nT_per_A": fit.coil.scale_nT_per_A}
            want = eq8_field(model, fit.coil.background_nT, applied.commanded_A)
            assert max(abs(t - w) for t, w in zip(applied.target_nT, want)) < 1e-6
            assert after.target_nT == applied.target_nT

            history = c.coil_history()
            assert [h.calibration_id for h in history.changes] == [fit.calibration_id]
            change = history.changes[0]
            assert (change.version, change.action, change.coil, change.previous) == \
                (1, "apply", fit.coil, fit.coil_before)
            assert change.at.endswith("Z") and change.commanded_A is None
            assert history.coil == fit.coil and history.file.endswith("coil-history.jsonl")

            reverted = c.coil_revert(fit.calibration_id)
            assert (reverted.version, reverted.action) == (2, "revert")
            assert reverted.raw["coil"] == fit.raw["coil_before"]  # exactly, to the last bit
            assert c.coil_history().coil.raw == fit.raw["coil_before"]
            assert c.facility_status().commanded_A == before.commanded_A
            with pytest.raises(InvalidParamsError):
                c.coil_apply("coil-nonesuch-1")
    finally:
        assert daemon.stop() == 0, daemon.log()


def test_profile_load_play_and_result(client):
    start = client.field_get().target_nT  # the profile starts where the field is: a short lead-in
    points = [(0.0, start), (0.5, [start[0] + 500.0, start[1], start[2]]),
              (1.0, [start[0] + 1000.0, start[1], start[2]])]
    opened = client.profile_load(points=points[:2], name="pytest-steps", interpolation="linear",
                                 sealed=False)
    assert (opened.points, opened.sealed, opened.sha256) == (2, False, None)
    client.profile_append(opened.profile_id, points=points[2:])
    loaded = client.profile_seal(opened.profile_id)
    digest = hashlib.sha256(b"".join(struct.pack("<4d", t, *b) for t, b in points)).hexdigest()
    assert (loaded.points, loaded.duration_s, loaded.sealed, loaded.sha256) == (3, 1.0, True, digest)
    assert loaded.profile_id in [p.profile_id for p in client.profile_list()]
    client.subscribe(["profile"])
    with client.control():
        assert client.profile_play(loaded.profile_id, speed=2).state == "playing"
        final = next(n.payload for n in client.notifications(timeout=15, method="profile.progress")
                     if n.payload.state != "playing")
        assert (final.state, final.index) == ("done", 2)
        result = client.profile_result(loaded.profile_id)
        assert [r["index"] for r in result.records] == [0, 1, 2]
        assert [r["t_scheduled_s"] for r in result.records] == [0.0, 0.25, 0.5]  # at speed 2
        assert client.profile_delete(loaded.profile_id)["deleted"] is True
        # Pause, resume and stop a looping sine.
        sine = client.profile_generate("sine", duration_s=2.0, step_s=0.1, amplitude_nT=200.0,
                                       period_s=2.0, offset_nT=start, loop=True)
        assert sine.points == 21
        client.profile_play(sine.profile_id)
        next(n for n in client.notifications(timeout=10, method="profile.progress")
             if n.payload.profile_id == sine.profile_id and not n.payload.lead_in)
        assert client.profile_pause().state == "paused"
        assert client.profile_resume().state == "playing"
        assert client.profile_stop().state == "stopped"
        assert client.profile_status().profile_id == sine.profile_id
        client.profile_delete(sine.profile_id)
    client.unsubscribe(["profile"])


def test_currents_background_log_loop_and_faults(client):
    describe = client.coil_describe()
    with client.control():
        background = client.facility_status().background_nT
        currents = [0.1, -0.05, 0.02]
        r = client.currents_set(currents, wait=True, timeout_s=20)
        assert r.settled and r.currents_A == currents
        want = eq8_field(describe, background, currents)
        assert max(abs(f - w) for f, w in zip(r.field_nT, want)) < 1e-6
        try:
            measured = client.background_measure("reference", samples=10)
            assert isinstance(measured, BackgroundMeasurement) and measured.samples.count == 10
            for b, m, c in zip(measured.background_nT, measured.measured_nT, measured.coil_field_nT):
                assert abs(b - (m - c)) < 1e-6  # what the magnetometer sees less the coils' own
            assert max(abs(b - s) for b, s in zip(measured.background_nT, background)) < 50.0
        finally:
            assert client.background_set(background) == {"background_nT": background}
        zero = client.field_zero()  # no wait: at once, not settled
        assert zero.target_nT == [0.0, 0.0, 0.0] and not zero.settled
        client.field_set(r.field_nT, wait=True, timeout_s=20)
        assert client.loop_set("closed") == {"mode": "closed"}
        try:
            assert client.loop_status().mode == "closed"
        finally:
            assert client.loop_set("open") == {"mode": "open"}
        log = client.log_start(f"pytest-{os.getpid()}")
        time.sleep(0.2)
        stopped = client.log_stop()
        assert stopped["file"] == log["file"] and stopped["rows"] > 0
        assert client.fault_list() == []
        assert client.fault_clear() == {"cleared": 0}


def test_token_auth():
    cfg = dict(SIM, api=dict(SIM["api"], token=TOKEN))
    daemon = start_coild(COILD, cfg)
    try:
        with Client(port=daemon.port, token=TOKEN) as c:
            assert c.hello.auth_required is True
            assert c.facility_status().state in ("idle", "holding")
        with Client(port=daemon.port) as c, pytest.raises(UnauthorizedError) as e:
            c.facility_status()
        assert (e.value.code, e.value.reason) == (-32001, "unauthorized")
        with pytest.raises(UnauthorizedError) as e:
            Client(port=daemon.port, token="wrong")
        assert e.value.attempts_left == 2
    finally:
        assert daemon.stop() == 0, daemon.log()


def test_closed_client_refuses_calls(coild):
    with Client(port=coild.port) as c:
        pass
    with pytest.raises(ConnectionError):
        c.facility_status()


# --- against stand-in servers -------------------------------------------------------------------

HELLO = (b'{"jsonrpc":"2.0","method":"hello","params":{"api_version":1,"auth_required":false,'
         b'"server":"stand-in","session":1,"version":"0.0.0"}}\n')


@contextmanager
def stand_in_server(greeting=HELLO, close_on_request=False):
    """A local server that sends `greeting` (None: nothing) and then never answers; with
    `close_on_request`, it closes the connection when a request comes instead."""
    listener = socket.create_server(("127.0.0.1", 0))
    listener.settimeout(0.05)
    stop = threading.Event()
    connections = []

    def serve():
        while not stop.is_set():
            try:
                conn, _ = listener.accept()
            except TimeoutError:
                continue
            connections.append(conn)
            if greeting:
                conn.sendall(greeting)
            if close_on_request:
                conn.recv(1 << 16)
                conn.close()

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    try:
        yield listener.getsockname()[1]
    finally:
        stop.set()
        thread.join()
        listener.close()
        for conn in connections:
            conn.close()


@contextmanager
def takes(at_least_s, at_most_s):
    started = time.monotonic()
    yield
    elapsed = time.monotonic() - started
    assert at_least_s <= elapsed <= at_most_s, elapsed


def test_request_timeout_against_a_server_that_never_answers():
    with stand_in_server() as port, Client(port=port, timeout=0.3) as c:
        with takes(0.3, 1.0), pytest.raises(RequestTimeout) as e:
            c.facility_status()
        assert e.value.code is None and isinstance(e.value, TimeoutError)
        assert "facility.status" in str(e.value)
        # A call coild itself waits in gets that wait on top: field.set waits for the read-back,
        # then (closed loop) the field, timeout_s each.
        with takes(0.3 + 2 * 0.5, 2.0), pytest.raises(RequestTimeout):
            c.field_set([0.0, 0.0, 0.0], wait=True, timeout_s=0.5)
        with takes(0.2, 1.0), pytest.raises(RequestTimeout):
            next(c.notifications(timeout=0.2))


def test_no_hello_is_a_request_timeout_and_another_greeting_an_error():
    with stand_in_server(greeting=None) as port, takes(0.3, 1.0), pytest.raises(RequestTimeout):
        Client(port=port, timeout=0.3)
    status = b'{"jsonrpc":"2.0","method":"status","params":{}}\n'
    with stand_in_server(greeting=status) as port, pytest.raises(ConnectionError, match="not hello"):
        Client(port=port, timeout=2.0)


def test_a_connection_closed_mid_call_fails_the_call_at_once():
    with stand_in_server(close_on_request=True) as port, Client(port=port, timeout=5.0) as c:
        with takes(0.0, 1.0), pytest.raises(ConnectionError):
            c.facility_status()
