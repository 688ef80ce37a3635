"""One TCP connection to coild, and a method for every call of its API (daemon/API.md).

coild speaks JSON-RPC 2.0, one JSON object per line. It answers by `id` in any order, and sends
notifications (no `id`) between the replies. A reader thread takes every line off the socket:
a reply completes the request with its id, a notification goes to a queue (for
`notifications()`) and to the callbacks (`on_notification`). So requests may come from any
thread, and nothing that arrives while a caller waits is lost.
"""
import concurrent.futures
import json
import logging
import socket
import threading
from collections import deque
from collections.abc import Mapping
from time import monotonic

from .errors import CoildError, InvalidStateError, RequestTimeout, error_from_wire
from .results import (BackgroundMeasurement, CoilChange, CoilFitResult, CoilHistory, FacilityStatus,
                      Fault, FieldState, FitResult, Hello, Holder, LoopStatus, MagnetometerReading,
                      Notification, ProfileInfo, ProfileResult, ProfileStatus, SetResult, SweepPoint,
                      SweepResult, SweepStarted, SweepStatus)

DEFAULT_PORT = 7700
# Notifications kept for notifications() at most; beyond it the oldest go (and are counted in
# Client.notifications_dropped), so a subscriber that only uses callbacks cannot grow without end.
NOTIFICATION_QUEUE_LIMIT = 65536
# The server's defaults for the waits it does itself (daemon/API.md), which a reply has to
# outlast: field.set/field.zero/currents.set timeout_s, background.measure timeout_s.
_SET_WAIT_DEFAULT_S = 60.0
_BACKGROUND_WAIT_DEFAULT_S = 30.0
# calibration.fit methods that fit the coils themselves (a CoilFitResult), not a magnetometer.
COIL_FIT_METHODS = ("coil-scalar", "coil-vector")

_log = logging.getLogger("coild_client")


def _params(**values):
    """The named params of a request, leaving out those not given: coild takes an optional
    param given as null for a type error, not for "absent"."""
    return {name: value for name, value in values.items() if value is not None}


def _done_within(future, timeout_s):
    """Waits up to timeout_s for `future`; True when it has its outcome. (Not `future.result(t)`:
    the TimeoutError it raises would be confused with a RequestTimeout coild answered.)"""
    concurrent.futures.wait([future], timeout=timeout_s)
    return future.done()


def _cleanup(action, exception_leaving, what):
    """Runs one clean-up step of a context manager's exit. Its error propagates, unless an
    exception is already leaving the block: that one is what went wrong, so it is not masked."""
    try:
        action()
    except Exception as e:
        if not exception_leaving:
            raise
        _log.warning("%s failed while leaving on an exception: %s", what, e)


class PendingReply:
    """A request sent and not answered yet (`Client.request`)."""

    def __init__(self, client, request_id, method, timeout):
        self._client = client
        self._future = concurrent.futures.Future()
        self.id = request_id
        self.method = method
        self.timeout = timeout
        self._deadline = monotonic() + timeout

    def done(self):
        """True once the reply (or the end of the connection) has come."""
        return self._future.done()

    def result(self):
        """The call's result (a dict, list, ... as coild sent it).

        Raises the error reply as a `CoildError` subclass, `RequestTimeout` when no reply has
        come `timeout` s after the request was sent, `ConnectionError` when the connection
        ended first.
        """
        if threading.current_thread() is self._client._reader:
            raise RuntimeError("a notification callback cannot wait for a reply: it runs on the "
                               "thread that reads the replies")
        if not _done_within(self._future, max(0.0, self._deadline - monotonic())):
            self._client._forget(self.id)
            raise RequestTimeout(None, f"no reply to {self.method} from coild at "
                                       f"{self._client.address} within {self.timeout:g} s")
        return self._future.result()


class Client:
    """A connection to coild.

    `timeout` (s) bounds the connect, the greeting and every call; a call for which coild itself
    waits (field.set with `wait`, magnetometer.read, ...) gets that wait on top. With `token`,
    `auth` is called first. `owner` is the name `control()` takes control under (None: this
    connection is an owner of its own). Use as `with Client(...) as c:` to close it.
    """

    def __init__(self, host="127.0.0.1", port=DEFAULT_PORT, token=None, owner=None, timeout=10.0):
        self.host = host
        self.port = port
        self.owner = owner
        self.timeout = timeout
        self.notifications_dropped = 0
        # _state guards the requests waiting, the notification queue, the callbacks and the
        # connection's end, and tells waiters of their changes.
        self._state = threading.Condition()
        self._pending = {}
        self._next_id = 1
        self._queue = deque()  # (sequence number, Notification), oldest first
        self._received = 0  # notifications queued so far: the next one's sequence number
        self._callbacks = []
        self._closed = False
        self._ended = None  # once the connection is over: the error any request now fails with
        # Only the reader thread writes these two.
        self._greeting = concurrent.futures.Future()
        self._unmatched_error = None  # an error reply with id null, the reason of a close to come
        self._topics = frozenset()
        self._send_lock = threading.Lock()  # one line at a time on the socket
        self._last_request = monotonic()  # when the latest request went out (lease renewal)
        try:
            self._sock = socket.create_connection((host, port), timeout=timeout)
        except TimeoutError:
            raise RequestTimeout(None, f"no connection to coild at {self.address} within "
                                       f"{timeout:g} s") from None
        self._reader = threading.Thread(target=self._read_lines, daemon=True,
                                        name=f"coild_client reader {self.address}")
        self._reader.start()
        try:
            if not _done_within(self._greeting, timeout):
                raise RequestTimeout(None, f"no hello from coild at {self.address} within "
                                           f"{timeout:g} s")
            self.hello = self._greeting.result()
            if token is not None:
                self.auth(token)
        except BaseException:
            self.close()
            raise

    @property
    def address(self):
        return f"{self.host}:{self.port}"

    def __repr__(self):
        return f"<coild_client.Client {self.address} session {self.hello.session}>"

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self):
        """Closes the connection; requests still waiting fail with ConnectionError."""
        with self._state:
            if self._closed:
                return
            self._closed = True
        try:
            self._sock.shutdown(socket.SHUT_RDWR)  # wakes the reader blocked in recv
        except OSError:
            pass  # already disconnected
        if threading.current_thread() is not self._reader:
            self._reader.join(self.timeout)
        self._sock.close()

    # --- requests ---------------------------------------------------------------------------

    def request(self, method, params=None, *, timeout=None):
        """Sends one request and returns at once with its `PendingReply`; `.result()` waits for
        the reply. Several may be outstanding: coild answers each by its id, in any order.
        `timeout` (s, default the client's) is how long the reply may take from now."""
        message = {"jsonrpc": "2.0", "id": None, "method": method}
        if params:
            message["params"] = params
        timeout = self.timeout if timeout is None else timeout
        with self._state:
            if self._ended:
                raise self._ended
            message["id"] = request_id = self._next_id
            self._next_id += 1
            # allow_nan=False: NaN is not JSON; coild could only answer it with id null.
            line = (json.dumps(message, allow_nan=False) + "\n").encode()
            pending = PendingReply(self, request_id, method, timeout)
            self._pending[request_id] = pending
        try:
            with self._send_lock:
                self._last_request = monotonic()
                self._sock.sendall(line)
        except TimeoutError:
            # Part of the line may be out: the stream cannot be trusted any more.
            self._forget(request_id)
            self.close()
            raise RequestTimeout(None, f"could not send {method} to coild at {self.address} "
                                       f"within {self.timeout:g} s") from None
        except OSError as e:
            self._forget(request_id)
            raise ConnectionError(f"cannot send {method} to coild at {self.address}: {e}") from e
        return pending

    def call(self, method, params=None, *, timeout=None):
        """Calls `method` with named `params` (a dict) and returns its result as coild sent it.
        Raises the error reply as a `CoildError` subclass (see coild_client.errors),
        `RequestTimeout` after `timeout` s (default the client's) without a reply."""
        return self.request(method, params, timeout=timeout).result()

    def _forget(self, request_id):
        with self._state:
            self._pending.pop(request_id, None)

    def _wait_budget(self, server_wait_s):
        """A reply's timeout for a call during which coild itself waits up to server_wait_s."""
        return self.timeout + server_wait_s

    # --- the reader thread --------------------------------------------------------------------

    def _read_lines(self):
        buffer = bytearray()
        searched = 0  # bytes of buffer already known to hold no newline
        error = None
        try:
            while True:
                try:
                    chunk = self._sock.recv(1 << 16)
                except TimeoutError:
                    continue  # the socket's timeout is for connect and sends; reads may idle
                if not chunk:
                    break
                buffer += chunk
                while (end := buffer.find(b"\n", searched)) >= 0:
                    line = bytes(buffer[:end])
                    del buffer[:end + 1]
                    searched = 0
                    if line.strip():
                        self._dispatch(line)
                searched = len(buffer)
        except OSError as e:
            error = e
        finally:
            self._connection_ended(error)

    def _dispatch(self, line):
        try:
            message = json.loads(line)
        except ValueError:
            _log.error("coild at %s sent a line that is not JSON: %.200r", self.address, line)
            return
        if not isinstance(message, dict):
            _log.error("coild at %s sent %.200r, not a JSON-RPC message", self.address, message)
        elif not self._greeting.done():
            self._greet(message)
        elif "id" in message and ("result" in message or "error" in message):
            self._deliver_reply(message)
        elif isinstance(message.get("method"), str):
            self._deliver_notification(Notification(message["method"], message.get("params") or {}))
        else:
            _log.error("coild at %s sent %.200r, not a JSON-RPC message", self.address, message)

    def _greet(self, message):
        if message.get("method") == "hello":
            self._greeting.set_result(Hello.from_raw(message.get("params") or {}))
        elif isinstance(message.get("error"), dict):
            # e.g. busy: coild refuses a connection beyond max_clients this way, then closes it.
            self._greeting.set_exception(error_from_wire(message["error"]))
        else:
            self._greeting.set_exception(ConnectionError(
                f"coild at {self.address} greeted with {message!r:.200}, not hello"))

    def _deliver_reply(self, message):
        request_id = message["id"]
        with self._state:
            pending = self._pending.pop(request_id, None)
        error = error_from_wire(message["error"]) if isinstance(message.get("error"), dict) else None
        if pending is None:
            if request_id is None and error is not None:
                # Not an answer to one request: coild is about to close, or could not read a line.
                _log.warning("coild at %s: %s", self.address, error)
                self._unmatched_error = error
            else:
                _log.debug("reply to request %r, which no longer waits", request_id)
        elif error is not None:
            pending._future.set_exception(error)
        else:
            pending._future.set_result(message["result"])

    def _deliver_notification(self, notification):
        with self._state:
            if len(self._queue) >= NOTIFICATION_QUEUE_LIMIT:
                self._queue.popleft()
                self.notifications_dropped += 1
            self._queue.append((self._received, notification))
            self._received += 1
            self._state.notify_all()
            callbacks = list(self._callbacks)
        for callback in callbacks:
            try:
                callback(notification)
            except Exception:
                _log.exception("notification callback %r failed on %s", callback, notification.method)

    def _connection_ended(self, error):
        with self._state:
            if self._closed:
                ended = ConnectionError(f"the connection to coild at {self.address} was closed")
            elif self._unmatched_error is not None:
                ended = self._unmatched_error
            else:
                detail = f": {error}" if error else ""
                ended = ConnectionError(f"coild at {self.address} closed the connection{detail}")
            self._ended = ended
            pending = list(self._pending.values())
            self._pending.clear()
            self._state.notify_all()
        if not self._greeting.done():
            self._greeting.set_exception(ended)
        for p in pending:
            p._future.set_exception(ended)

    # --- notifications ------------------------------------------------------------------------

    def on_notification(self, callback):
        """Calls `callback(notification)` for every notification from now on (they still go to
        the queue of `notifications()` too). It runs on the reader thread: keep it short, and do
        not make calls from it (their replies would wait behind it). Returns `callback`."""
        with self._state:
            self._callbacks.append(callback)
        return callback

    def remove_notification_callback(self, callback):
        with self._state:
            self._callbacks.remove(callback)

    def notifications(self, timeout=None, method=None):
        """Yields the notifications (`Notification`, with `.payload` typed) queued and arriving,
        oldest first; with `method`, only those of that method (the others stay queued).

        `timeout` (s) bounds the whole iteration: when it has passed, the iterator raises
        `RequestTimeout` (so a loop waiting for something never ends as if it had come); None
        waits as long as the connection lasts. Once it has ended and the queue is empty, it
        raises ConnectionError. One consumer at a time.
        """
        deadline = None if timeout is None else monotonic() + timeout
        wanted = None if method is None else (lambda n: n.method == method)
        while True:
            remaining = None if deadline is None else deadline - monotonic()
            notification = self._take_notification(wanted, remaining)
            if notification is None:
                what = "notification" if method is None else f"{method} notification"
                raise RequestTimeout(None, f"no {what} from coild at {self.address} within "
                                           f"{timeout:g} s")
            yield notification

    def _take_notification(self, wanted, timeout):
        """Removes and returns the oldest queued notification that `wanted` accepts (any, for
        None), waiting up to `timeout` s (None: without end) for one; None when none came."""
        deadline = None if timeout is None else monotonic() + timeout
        looked_at = 0  # sequence numbers below this have been offered to `wanted` already
        with self._state:
            while True:
                # Only what arrived since the last look, so a long queue is not walked again on
                # every arrival.
                fresh = []
                for entry in reversed(self._queue):
                    if entry[0] < looked_at:
                        break
                    fresh.append(entry)
                for entry in reversed(fresh):
                    if wanted is None or wanted(entry[1]):
                        self._queue.remove(entry)
                        return entry[1]
                looked_at = self._received
                if self._ended:
                    raise self._ended
                remaining = None if deadline is None else deadline - monotonic()
                if remaining is not None and remaining <= 0:
                    return None
                self._state.wait(remaining)

    @property
    def topics(self):
        """The topics this connection is subscribed to, as coild last said."""
        return self._topics

    # --- context managers ---------------------------------------------------------------------

    def control(self, lease_s=None, force=False):
        """`with client.control():` takes control as `owner` (control.acquire), renews it while
        the block runs and releases it at the end. See `ControlLease`."""
        return ControlLease(self, lease_s, force)

    def sweep(self, shells_nT, directions, magnetometer, *, samples=None, settle_s=None,
              zero_every=None, on_end=None, poll_s=5.0, timeout=None):
        """`with client.sweep(...) as s: for progress in s: ...` starts a sweep (arguments as
        `sweep_start`) and follows it to its end. See `SweepRun`."""
        start = _params(shells_nT=shells_nT, directions=directions, magnetometer=magnetometer,
                        samples=samples, settle_s=settle_s, zero_every=zero_every, on_end=on_end)
        return SweepRun(self, start, poll_s, timeout)

    def play(self, profile_id, *, speed=None, on_end=None, poll_s=2.0, timeout=None):
        """`with client.play(profile_id) as p: for status in p: ...` plays a stored profile
        (arguments as `profile_play`) and follows it to its end. See `PlayRun`."""
        return PlayRun(self, _params(profile_id=profile_id, speed=speed, on_end=on_end), poll_s,
                       timeout)

    # --- the API: connection ------------------------------------------------------------------

    def auth(self, token):
        """auth: gives coild's api.token. Returns {authenticated: true}; a wrong token is
        UnauthorizedError (with `attempts_left`), answered after 250 ms."""
        return self.call("auth", {"token": token})

    def subscribe(self, topics):
        """subscribe: adds notification topics, of "status", "readings", "faults", "sweep",
        "profile". Returns {topics} (this connection's topics now)."""
        result = self.call("subscribe", {"topics": list(topics)})
        self._topics = frozenset(result["topics"])
        return result

    def unsubscribe(self, topics):
        """unsubscribe: removes notification topics. Returns {topics} (the ones left)."""
        result = self.call("unsubscribe", {"topics": list(topics)})
        self._topics = frozenset(result["topics"])
        return result

    # --- the API: control lock ------------------------------------------------------------------

    def control_acquire(self, owner=None, lease_s=None, force=None):
        """control.acquire: takes control as `owner` (default the client's), for a lease of
        `lease_s` s after the owner's last request (0 .. 86400; coild's default is 60 s for a
        named owner, 0 = while connected, otherwise); `force` takes it from another owner
        (logged). Returns the `Holder`. LockedError when another owner holds it."""
        owner = self.owner if owner is None else owner
        result = self.call("control.acquire", _params(owner=owner, lease_s=lease_s, force=force))
        return Holder.from_raw(result["holder"])

    def control_renew(self):
        """control.renew: renews the lease (any request of the owner does). Returns the
        `Holder` with the new `expires`; InvalidStateError when this owner does not hold control."""
        return Holder.from_raw(self.call("control.renew")["holder"])

    def control_release(self):
        """control.release: gives control back (no policy is applied). Returns {released: true};
        InvalidStateError when this owner does not hold control."""
        return self.call("control.release")

    # --- the API: facility and field --------------------------------------------------------------

    def facility_status(self):
        """facility.status: state, target (nT), commanded/read-back/measured currents (A), field
        (nT), devices, faults, control, loop, profile, log. Returns a `FacilityStatus`."""
        return FacilityStatus.from_raw(self.call("facility.status"))

    def field_set(self, b_nT, wait=False, timeout_s=None):
        """field.set (a write): ramps to the total field `b_nT` = [x, y, z] nT, background
        included. With `wait`, returns once the read-back has settled (and, with the closed loop
        on, the measured field), at most `timeout_s` s each (coild's default 60 s). Returns a
        `SetResult`. LimitError over a limit (nothing changes), RequestTimeout not settled in
        time (its `.result` says what was commanded), BusyError while a sweep runs."""
        return self._set("field.set", {"B_nT": list(b_nT)}, wait, timeout_s)

    def field_zero(self, wait=False, timeout_s=None):
        """field.zero (a write): field.set of [0, 0, 0] nT, the coils cancelling the background.
        Returns a `SetResult`."""
        return self._set("field.zero", {}, wait, timeout_s)

    def currents_set(self, i_A, wait=False, timeout_s=None):
        """currents.set (a write): commands the coil currents `i_A` = [x, y, z] A directly.
        `wait`, `timeout_s` as in `field_set`. Returns a `SetResult` whose fields (nT) are
        those the currents make by eq. 8."""
        return self._set("currents.set", {"I_A": list(i_A)}, wait, timeout_s)

    def _set(self, method, params, wait, timeout_s):
        params.update(_params(wait=wait or None, timeout_s=timeout_s))
        budget = self.timeout
        if wait:
            # The read-back, then (with the closed loop) the measured field: timeout_s each.
            budget = self._wait_budget(2 * (_SET_WAIT_DEFAULT_S if timeout_s is None else timeout_s))
        return SetResult.from_raw(self.call(method, params, timeout=budget))

    def field_get(self):
        """field.get: the target and the field the read-back currents make now (nT,
        background included). Returns a `FieldState`."""
        return FieldState.from_raw(self.call("field.get"))

    def background_set(self, b_nT):
        """background.set (a write): sets the ambient field [x, y, z] nT the coils compensate;
        a field held is kept, by ramping to the currents that make it with the new background.
        Returns {background_nT}."""
        return self.call("background.set", {"B_nT": list(b_nT)})

    def background_measure(self, magnetometer, samples=None, timeout_s=None):
        """background.measure (a write): averages `samples` (default 100) of a calibrated
        magnetometer, collected within `timeout_s` s (default 30), subtracts the coils' own field
        and sets the rest as the background (nT). Returns a `BackgroundMeasurement`."""
        wait_s = _BACKGROUND_WAIT_DEFAULT_S if timeout_s is None else timeout_s
        result = self.call("background.measure",
                           _params(magnetometer=magnetometer, samples=samples, timeout_s=timeout_s),
                           timeout=self._wait_budget(wait_s))
        return BackgroundMeasurement.from_raw(result)

    def coil_describe(self):
        """coil.describe: the coil calibration as configured (U, U_inv, deviations in arcsec,
        every Table 3 convention, scales in nT/A, limits, background_nT). Returns the dict."""
        return self.call("coil.describe")

    def magnetometer_read(self, name, samples=None, timeout_s=None):
        """magnetometer.read: averages the next `samples` (default 1) valid samples of magnetometer
        `name`, collected within `timeout_s` s (coild's default 10 + samples/10). Returns a
        `MagnetometerReading`: means in EU and, calibrated, in nT."""
        wait_s = timeout_s if timeout_s is not None else 10.0 + (samples or 1) / 10.0
        result = self.call("magnetometer.read", _params(name=name, samples=samples, timeout_s=timeout_s),
                           timeout=self._wait_budget(wait_s))
        return MagnetometerReading.from_raw(result)

    # --- the API: data log, loop, faults -----------------------------------------------------------

    def log_start(self, name=None):
        """log.start (a write): opens the CSV data log `name`.csv under coild's data_dir, one row
        per magnetometer sample. Returns {file, path}."""
        return self.call("log.start", _params(name=name))

    def log_stop(self):
        """log.stop (a write): closes the data log. Returns {file, rows, dropped}."""
        return self.call("log.stop")

    def loop_set(self, mode):
        """loop.set (a write): "closed" closes the field loop on the reference magnetometer,
        "open" opens it. Returns {mode}."""
        return self.call("loop.set", {"mode": mode})

    def loop_status(self):
        """loop.status: mode, state, error and correction (nT), latency (s). Returns a
        `LoopStatus`; InvalidStateError without control.loop configured."""
        return LoopStatus.from_raw(self.call("loop.status"))

    def event_list(self, since=None, limit=None):
        """event.list: the events after id `since` (default: all kept), oldest first, at most
        `limit` (1..500, default 100). Returns a list of dicts {id, time, severity ("info",
        "minor", "major"), source, code?, message, acknowledged_by?, acknowledged_at?}."""
        return self.call("event.list", _params(since=since, limit=limit))["events"]

    def event_ack(self, event_id):
        """event.ack (a write): records that this owner acknowledged event `event_id`. Returns
        the event."""
        return self.call("event.ack", {"id": event_id})["event"]

    def loop_tune(self, phase_margin_deg=None):
        """loop.tune (a write): PI gains from the identified plant for `phase_margin_deg`
        (default 60). Returns {kp, ki, previous, plant, phase_margin_deg, gain_margin_dB,
        crossover_hz, rejection_dB {"0.1Hz", "1Hz"}, step_overshoot}."""
        return self.call("loop.tune", _params(phase_margin_deg=phase_margin_deg))

    def fault_list(self):
        """fault.list: the latched faults, as a list of `Fault`."""
        return [Fault.from_raw(f) for f in self.call("fault.list")["faults"]]

    def fault_clear(self):
        """fault.clear (a write): clears the latched faults. Returns {cleared: N}."""
        return self.call("fault.clear")

    # --- the API: sweeps and fits ----------------------------------------------------------------------

    def sweep_start(self, shells_nT, directions, magnetometer, *, samples=None, settle_s=None,
                    zero_every=None, on_end=None):
        """sweep.start (a write): a calibration sweep run inside coild.

        `shells_nT`: the field magnitude of each shell (nT); `directions`: {"kind": "fibonacci",
        "count": N}, {"kind": "gauss-legendre", "degree": N} or {"kind": "list", "points":
        [[x, y, z], ...]}; `magnetometer`: the sensor recorded, `samples` averaged per point
        (default 10), `settle_s` extra wait per point (s, default 0), `zero_every` a zero-field
        point every K points, `on_end` what a sweep that is done leaves: "hold" (default, its last
        point), "zero_current" (0 A) or "zero_field". Returns a `SweepStarted` {sweep_id, total};
        LimitError when a point is over a limit (nothing starts), BusyError while another sweep
        runs.
        """
        return SweepStarted.from_raw(self.call("sweep.start", _params(
            shells_nT=list(shells_nT), directions=directions, magnetometer=magnetometer,
            samples=samples, settle_s=settle_s, zero_every=zero_every, on_end=on_end)))

    def sweep_status(self, sweep_id=None):
        """sweep.status of `sweep_id` (default the latest sweep). Returns a `SweepStatus`."""
        return SweepStatus.from_raw(self.call("sweep.status", _params(sweep_id=sweep_id)))

    def sweep_pause(self, sweep_id=None):
        """sweep.pause (a write). Returns the `SweepStatus` at the request; the sweep pauses at
        its next step."""
        return SweepStatus.from_raw(self.call("sweep.pause", _params(sweep_id=sweep_id)))

    def sweep_resume(self, sweep_id=None):
        """sweep.resume (a write). Returns the `SweepStatus` at the request."""
        return SweepStatus.from_raw(self.call("sweep.resume", _params(sweep_id=sweep_id)))

    def sweep_cancel(self, sweep_id=None):
        """sweep.cancel (a write). Returns the `SweepStatus` at the request; the sweep stops at
        its next step. InvalidStateError for a sweep that has finished."""
        return SweepStatus.from_raw(self.call("sweep.cancel", _params(sweep_id=sweep_id)))

    def sweep_result(self, sweep_id=None):
        """sweep.result: the sweep's request and the points measured so far. Returns a
        `SweepResult` (its `points` `SweepPoint`s)."""
        return SweepResult.from_raw(self.call("sweep.result", _params(sweep_id=sweep_id)))

    def calibration_fit(self, sweep_id=None, points=None, method=None, degree=None):
        """calibration.fit of a sweep kept in coild (`sweep_id`) or of `points` (`SweepPoint`s or
        dicts as sweep.result gives them): `method` "vector" (default), "thin-shell" or "scalar";
        `degree` 1 .. 4 for thin-shell (None: the highest the directions support, the reason in
        the result's `degree_note`). Returns a `FitResult`, with the full `covariance`;
        InvalidStateError when the geometry cannot determine the parameters.

        `method` "coil-scalar" or "coil-vector" fits the coils instead (of a `sweep_id` only:
        coild refuses points) and returns a `CoilFitResult`, as `coil_calibration_fit` does."""
        if points is not None:
            points = [p.raw if isinstance(p, SweepPoint) else p for p in points]
        result = self.call("calibration.fit", _params(
            sweep_id=sweep_id, points=points, method=method, degree=degree))
        kind = CoilFitResult if method in COIL_FIT_METHODS else FitResult
        return kind.from_raw(result)

    # --- the API: the coils' own calibration ------------------------------------------------------

    def coil_calibration_fit(self, sweep_id, method="coil-scalar"):
        """calibration.fit of the coils themselves, on sweep `sweep_id` kept in coild (its
        currents are needed, so not points): `method` "coil-scalar" (default; a sweep of a scalar
        magnetometer: the 9 parameters of |B_bg + U·diag(s)·I|) or "coil-vector" (a sweep of a
        calibrated vector magnetometer: the full 3×3 coil matrix and the background).

        Returns a `CoilFitResult`: scale factors `scale_nT_per_A` (nT/A), `axes` γ1, ξ1, ξ2
        (arcsec), `background_nT` (nT), each with its 1σ, the covariance, the fitted model
        `coil` and the model it started from `coil_before`; coild keeps it under
        `calibration_id` (for `coil_apply`). InvalidStateError when the geometry cannot determine
        the parameters (too few points, a cap or a plane); InvalidParamsError for a sweep of the
        wrong kind of magnetometer."""
        if method not in COIL_FIT_METHODS:
            raise ValueError(f"coil calibration method {method!r}: one of "
                             f"{', '.join(COIL_FIT_METHODS)}")
        return CoilFitResult.from_raw(self.call("calibration.fit",
                                                {"sweep_id": sweep_id, "method": method}))

    def coil_apply(self, calibration_id):
        """coil.apply (a write): switches the running coil model to the fit `calibration_id`'s.
        No current step: the currents stay, and the target becomes the field (nT) they make
        under the new model. Returns a `CoilChange` (`coil` the new model, `previous` the old,
        `target_nT`, `commanded_A`). InvalidStateError while the output ramps or the closed loop
        runs, BusyError while a sweep or profile runs, FaultError with a fault latched,
        InvalidParamsError for an unknown calibration_id."""
        return CoilChange.from_raw(self.call("coil.apply", {"calibration_id": calibration_id}))

    def coil_revert(self, calibration_id):
        """coil.revert (a write): restores, exactly, the coil model in effect before
        `calibration_id` was applied in this run (no current step either). Returns a
        `CoilChange`."""
        return CoilChange.from_raw(self.call("coil.revert", {"calibration_id": calibration_id}))

    def coil_history(self):
        """coil.history: the coil model's switches in this run (`CoilChange`s with their time
        `at`), the model now and the history file. Returns a `CoilHistory`."""
        return CoilHistory.from_raw(self.call("coil.history"))

    def coil_identify(self, step_nT=None, samples=None):
        """coil.identify (a write): a `step_nT` step (default 100) on each coil, the reference's
        response fitted for tau and the dead time with 1 sigma, kept in the coil history.
        Returns {identify_id, version, axes [{axis, tau_s, tau_sigma_s, delay_s, ...}], tau_s,
        delay_s, magnetometer}."""
        return self.call("coil.identify", _params(step_nT=step_nT, samples=samples))

    # --- the API: field profiles ----------------------------------------------------------------------

    @staticmethod
    def _profile_points(points):
        """Profile points as coild takes them, from {t_s, B_nT} dicts or (t_s, B_nT) pairs."""
        if points is None:
            return None
        return [p if isinstance(p, Mapping) else {"t_s": p[0], "B_nT": list(p[1])} for p in points]

    def profile_load(self, points=None, csv=None, name=None, interpolation=None, loop=None,
                     sealed=None):
        """profile.load: stores a profile, from exactly one of `points` ((t_s, B_nT) pairs or
        {t_s, B_nT} dicts: s from 0, strictly increasing; nT, background included) and `csv`
        (text of t_s,Bx_nT,By_nT,Bz_nT lines). `interpolation` "hold" (default) or "linear",
        `loop` repeats it, `sealed=False` lets `profile_append` add more. Returns a
        `ProfileInfo`; LimitError (with `.index`) for a point or step over a limit."""
        return ProfileInfo.from_raw(self.call("profile.load", _params(
            points=self._profile_points(points), csv=csv, name=name, interpolation=interpolation,
            loop=loop, sealed=sealed)))

    def profile_append(self, profile_id, points=None, csv=None):
        """profile.append: adds points (as `profile_load` takes them) to an unsealed profile.
        Returns its `ProfileInfo`."""
        return ProfileInfo.from_raw(self.call("profile.append", _params(
            profile_id=profile_id, points=self._profile_points(points), csv=csv)))

    def profile_seal(self, profile_id):
        """profile.seal: validates an unsealed profile against every limit and seals it. Returns
        its `ProfileInfo` with the sha256; LimitError leaves it open and unchanged."""
        return ProfileInfo.from_raw(self.call("profile.seal", {"profile_id": profile_id}))

    def profile_generate(self, kind, duration_s, step_s, **params):
        """profile.generate: a profile of `kind` "sine", "rotation" or "orbit", `duration_s` long
        with points every `step_s` s. `params` as daemon/API.md lists them: `name`,
        `interpolation`, `loop`; sine: `amplitude_nT`, `period_s`, `offset_nT`, `phase_deg`;
        rotation: `magnitude_nT`, `axis`, `start`, `rate_deg_s`; orbit: `altitude_km` or `a_km`
        and `e`, `inclination_deg`, `raan_deg`, `arg_perigee_deg`, `mean_anomaly_deg`, `epoch`
        (ISO 8601 UTC), `j2`, `frame` ("ned", "lvlh", "eci"), `scale`. Returns a `ProfileInfo`."""
        return ProfileInfo.from_raw(self.call("profile.generate", _params(
            kind=kind, duration_s=duration_s, step_s=step_s, **params)))

    def profile_list(self):
        """profile.list: the stored profiles, as a list of `ProfileInfo`."""
        return [ProfileInfo.from_raw(p) for p in self.call("profile.list")["profiles"]]

    def profile_delete(self, profile_id):
        """profile.delete (a write): frees a stored profile. Returns {profile_id, deleted};
        BusyError while it plays."""
        return self.call("profile.delete", {"profile_id": profile_id})

    def profile_play(self, profile_id, speed=None, on_end=None):
        """profile.play (a write): ramps to the first point, then plays the profile inside coild
        at `speed` (0.1 .. 10, default 1: times divided by it); `on_end` "hold" (default) keeps
        the last point, "zero" ramps the currents to 0 A. Returns a `ProfileStatus`."""
        return ProfileStatus.from_raw(self.call("profile.play", _params(
            profile_id=profile_id, speed=speed, on_end=on_end)))

    def profile_pause(self):
        """profile.pause (a write): holds the present point. Returns a `ProfileStatus`."""
        return ProfileStatus.from_raw(self.call("profile.pause"))

    def profile_resume(self):
        """profile.resume (a write): continues a paused playback. Returns a `ProfileStatus`."""
        return ProfileStatus.from_raw(self.call("profile.resume"))

    def profile_stop(self):
        """profile.stop (a write): ends the playback, holding the field where it is. Returns a
        `ProfileStatus`."""
        return ProfileStatus.from_raw(self.call("profile.stop"))

    def profile_status(self):
        """profile.status: the profile playing, or played last. Returns a `ProfileStatus`."""
        return ProfileStatus.from_raw(self.call("profile.status"))

    def profile_result(self, profile_id, from_=None, count=None):
        """profile.result: `count` records (default all) from record `from_` (default 0) of the
        profile's latest playback; for one not played, its points at speed 1. Returns a
        `ProfileResult`."""
        return ProfileResult.from_raw(self.call("profile.result", _params(
            profile_id=profile_id, count=count, **{"from": from_})))


class ControlLease:
    """Control held for a `with` block (`Client.control`).

    Entering calls control.acquire {owner, lease_s, force}. coild ends control `lease_s` s after
    the owner's last request (then `policy.on_client_loss` acts), so while the block runs a
    thread renews it (control.renew) whenever the client has been silent for a third of the
    lease: two renewals may be late before it runs out. A lease of 0 lasts while the connection
    is open and needs none. Leaving calls control.release; if that fails because control was
    lost meanwhile (the lease ran out, another owner forced it), InvalidStateError says so,
    unless an exception is already leaving the block.

    `as` gives this object; `holder` is the latest `Holder` coild sent.
    """

    def __init__(self, client, lease_s, force):
        self._client = client
        self._lease_s = lease_s
        self._force = force
        self._renewer = None
        self.holder = None

    def __enter__(self):
        self.holder = self._client.control_acquire(lease_s=self._lease_s, force=self._force or None)
        self._renewer = _Renewer.start(self._client, self.holder, self._renewed)
        return self

    def __exit__(self, exc_type, exc, tb):
        if self._renewer is not None:
            self._renewer.stop()
        _cleanup(self._client.control_release, exc_type is not None, "control.release")
        return False

    def _renewed(self, holder):
        self.holder = holder


class _Renewer:
    """Renews control (control.renew) on a thread of its own whenever the client has been
    silent for a third of the lease, until `stop()`: two renewals may be late before the lease
    runs out. Stops by itself once control is lost (the lease ran out, another owner forced it)."""

    def __init__(self, client, period_s, on_renewed):
        self._client = client
        self._period_s = period_s
        self._on_renewed = on_renewed
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True,
                                        name="coild_client control renewer")
        self._thread.start()

    @classmethod
    def start(cls, client, holder, on_renewed=lambda holder: None):
        """A renewer for `holder`'s lease, or None for a lease of 0 (it needs none)."""
        if holder is None or not holder.lease_s:
            return None
        return cls(client, holder.lease_s / 3.0, on_renewed)

    def stop(self):
        self._stop.set()
        self._thread.join()

    def _run(self):
        client = self._client
        while not self._stop.wait(max(0.0, client._last_request + self._period_s - monotonic())):
            if monotonic() - client._last_request < self._period_s:
                continue  # another request renewed it meanwhile
            try:
                self._on_renewed(client.control_renew())
            except RequestTimeout as e:
                _log.warning("control.renew: %s; trying again", e)
            except (CoildError, ConnectionError) as e:
                _log.warning("control is lost, not renewed: %s", e)
                return


def _hold_while_following(client):
    """The renewer of a client that follows a run it started: the run needs no request of its
    own, so without one the lease would run out under it. None when this client's owner does
    not hold control with a lease (a lease of 0, or control held by another)."""
    try:
        return _Renewer.start(client, client.control_renew())
    except InvalidStateError:
        return None


class SweepRun:
    """A sweep for a `with` block (`Client.sweep`).

    Entering subscribes to the `sweep` topic (if not yet) and calls sweep.start; while the
    block runs, a thread renews the owner's lease as `Client.control` does, so control does not
    run out under a sweep that takes longer than the lease. Iterating
    yields a `SweepStatus` for every change (from `sweep.progress` notifications; after `poll_s`
    s without one, from sweep.status, so a dropped notification cannot stall it) until the sweep
    is done, cancelled or failed: the last one says which. `timeout` (s, default None: as long as
    the sweep runs) bounds the iteration; when it passes, RequestTimeout. Leaving on an exception
    cancels the sweep; leaving normally lets a sweep still running go on inside coild.
    `result()` is its sweep.result.
    """

    def __init__(self, client, start_params, poll_s, timeout):
        self._client = client
        self._start_params = start_params
        self._poll_s = poll_s
        self._timeout = timeout
        self._subscribed_here = False
        self._renewer = None
        self.sweep_id = None
        self.total = None
        self.status = None  # the latest SweepStatus seen

    def __enter__(self):
        if "sweep" not in self._client.topics:
            self._client.subscribe(["sweep"])
            self._subscribed_here = True
        try:
            started = self._client.sweep_start(**self._start_params)
        except BaseException:
            self._unsubscribe(exception_leaving=True)
            raise
        self.sweep_id, self.total = started.sweep_id, started.total
        self._renewer = _hold_while_following(self._client)
        return self

    def __exit__(self, exc_type, exc, tb):
        leaving_on_exception = exc_type is not None
        if leaving_on_exception and not (self.status and self.status.finished):
            _cleanup(self._cancel, True, f"sweep.cancel of sweep {self.sweep_id}")
        if self._renewer is not None:
            self._renewer.stop()
        self._unsubscribe(leaving_on_exception)
        return False

    def _cancel(self):
        try:
            self._client.sweep_cancel(self.sweep_id)
        except InvalidStateError:
            pass  # it finished meanwhile

    def _unsubscribe(self, exception_leaving):
        if self._subscribed_here:
            _cleanup(lambda: self._client.unsubscribe(["sweep"]), exception_leaving, "unsubscribe")

    def __iter__(self):
        deadline = None if self._timeout is None else monotonic() + self._timeout
        while not (self.status and self.status.finished):
            wait_s = self._poll_s if deadline is None else min(self._poll_s, deadline - monotonic())
            if wait_s <= 0:
                raise RequestTimeout(None, f"sweep {self.sweep_id} not finished within "
                                           f"{self._timeout:g} s")
            notification = self._client._take_notification(self._is_progress, wait_s)
            if notification is not None:
                status = SweepStatus.from_raw(notification.params)
            else:
                status = self._client.sweep_status(self.sweep_id)
            changed = self.status is None or (status.state, status.point) != (self.status.state,
                                                                             self.status.point)
            self.status = status
            if changed:
                yield status

    def _is_progress(self, notification):
        return (notification.method == "sweep.progress"
                and notification.params.get("sweep_id") == self.sweep_id)

    def result(self):
        """sweep.result of this sweep, a `SweepResult`: every point once it is done, the points
        measured so far otherwise."""
        return self._client.sweep_result(self.sweep_id)


class PlayRun:
    """A profile playback for a `with` block (`Client.play`).

    Entering subscribes to the `profile` topic (if not yet) and calls profile.play; while the
    block runs, a thread renews the owner's lease, as for a sweep. Iterating yields a
    `ProfileStatus` for every `profile.progress` notification (after `poll_s` s without one,
    from profile.status) until the playback is done or stopped: the last one says which, and
    `stopped_by` who stopped it. `timeout` (s, default None) bounds the iteration. Leaving on an
    exception stops the playback; leaving normally lets it play on inside coild.
    """

    def __init__(self, client, play_params, poll_s, timeout):
        self._client = client
        self._play_params = play_params
        self._poll_s = poll_s
        self._timeout = timeout
        self._subscribed_here = False
        self._renewer = None
        self.profile_id = play_params["profile_id"]
        self.status = None  # the latest ProfileStatus seen

    @property
    def finished(self):
        return self.status is not None and self.status.state in ("done", "stopped")

    def __enter__(self):
        if "profile" not in self._client.topics:
            self._client.subscribe(["profile"])
            self._subscribed_here = True
        try:
            self.status = self._client.profile_play(**self._play_params)
        except BaseException:
            if self._subscribed_here:
                _cleanup(lambda: self._client.unsubscribe(["profile"]), True, "unsubscribe")
            raise
        self._renewer = _hold_while_following(self._client)
        return self

    def __exit__(self, exc_type, exc, tb):
        leaving_on_exception = exc_type is not None
        if leaving_on_exception and not self.finished:
            _cleanup(self._stop, True, f"profile.stop of profile {self.profile_id}")
        if self._renewer is not None:
            self._renewer.stop()
        if self._subscribed_here:
            _cleanup(lambda: self._client.unsubscribe(["profile"]), leaving_on_exception,
                     "unsubscribe")
        return False

    def _stop(self):
        try:
            self._client.profile_stop()
        except InvalidStateError:
            pass  # it ended meanwhile

    def __iter__(self):
        deadline = None if self._timeout is None else monotonic() + self._timeout
        yield self.status
        while not self.finished:
            wait_s = self._poll_s if deadline is None else min(self._poll_s, deadline - monotonic())
            if wait_s <= 0:
                raise RequestTimeout(None, f"profile {self.profile_id} not finished within "
                                           f"{self._timeout:g} s")
            notification = self._client._take_notification(
                lambda n: n.method == "profile.progress", wait_s)
            if notification is not None:
                self.status = ProfileStatus.from_raw(notification.params)
            else:
                self.status = self._client.profile_status()
            yield self.status
