"""coild's error replies as exceptions, one class per error code and reason.

The codes and reasons are coild's public contract (daemon/API.md, "Error codes";
protocol/include/coil/protocol/errors.hpp). Application codes (-32000 .. -32099) always carry
`data.reason`, the symbolic name, and their class is chosen by that reason first and by the code
otherwise; a standard code's class by its code alone (-32600 carries a reason too, "timeout" for
a stalled line, which is no RequestTimeout). An unknown reason or code arrives as a plain
`CoildError`.
"""
from .results import Holder, SetResult


class CoildError(Exception):
    """An error reply from coild.

    `code` is the JSON-RPC error code, `message` coild's text, `data` the error's data object
    ({} when the reply had none). Subclasses set `CODE` and, for application codes, `REASON`.
    """

    CODE = None
    REASON = None

    def __init__(self, code, message, data=None):
        super().__init__(message)
        self.code = code
        self.message = message
        self.data = data if data is not None else {}

    @property
    def reason(self):
        """`data.reason` (e.g. "locked"), None for the standard JSON-RPC codes."""
        return self.data.get("reason") if isinstance(self.data, dict) else None

    def __str__(self):
        if self.code is None:
            return self.message
        reason = f" {self.reason}" if self.reason else ""
        return f"{self.message} [{self.code}{reason}]"


class ParseError(CoildError):
    """-32700: coild could not parse a line as JSON."""

    CODE = -32700


class InvalidRequestError(CoildError):
    """-32600: not a JSON-RPC 2.0 request; also a line too long (`reason` "request too large")
    or stalled (`reason` "timeout"), after which coild closes the connection."""

    CODE = -32600


class MethodNotFoundError(CoildError):
    """-32601: no such method."""

    CODE = -32601


class InvalidParamsError(CoildError):
    """-32602: a wrong, missing, unknown or out-of-range param; `path` names it."""

    CODE = -32602

    @property
    def path(self):
        """The JSON pointer of the param at fault, such as "/params/B_nT/1"."""
        return self.data.get("path")


class InternalError(CoildError):
    """-32603: an unexpected failure inside coild (the details are in coild's log)."""

    CODE = -32603


class UnauthorizedError(CoildError):
    """-32001 unauthorized: coild has an api.token and this connection has not given it (or
    gave a wrong one: `attempts_left`; after 3 wrong tokens coild closes the connection)."""

    CODE = -32001
    REASON = "unauthorized"

    @property
    def attempts_left(self):
        return self.data.get("attempts_left")


class LockedError(CoildError):
    """-32003 locked: another owner holds control; nothing was changed."""

    CODE = -32003
    REASON = "locked"

    @property
    def holder(self):
        """Who holds control (a `Holder`), as coild named it in the refusal."""
        holder = self.data.get("holder")
        return Holder.from_raw(holder) if holder is not None else None


class LimitError(CoildError):
    """-32004 limit: a current, field, slew or compliance limit refused the request; nothing
    was changed."""

    CODE = -32004
    REASON = "limit"

    @property
    def limit(self):
        """Which limit: "field_nT", "current_A", "slew_A_per_s" or "compliance_V"."""
        return self.data.get("limit")

    @property
    def axis(self):
        """"x", "y" or "z", where one axis is over the limit."""
        return self.data.get("axis")

    @property
    def value(self):
        """The value asked for, in the unit the limit's name gives."""
        return self.data.get("value")

    @property
    def max(self):
        """The limit, in the unit its name gives."""
        return self.data.get("max")

    @property
    def index(self):
        """The first point over the limit, for a profile or sweep; None otherwise."""
        return self.data.get("index")


class DeviceError(CoildError):
    """Base of the errors a device causes; `device` and `axis` name it where coild knows."""

    @property
    def device(self):
        return self.data.get("device")

    @property
    def axis(self):
        return self.data.get("axis")


class FaultError(DeviceError):
    """-32006 device fault: a fault is latched; field and current writes are refused until
    `fault_clear()`."""

    CODE = -32006
    REASON = "device fault"


class DeviceUnavailableError(DeviceError):
    """-32007 device unavailable: a device is disconnected or reconnecting."""

    CODE = -32007
    REASON = "device unavailable"


class ReadbackMismatchError(DeviceError):
    """-32009 readback mismatch: a read-back current is not within tolerance."""

    CODE = -32009
    REASON = "readback mismatch"


class RequestTimeout(CoildError, TimeoutError):
    """A timeout; also a built-in `TimeoutError`.

    Either coild answered -32008 timeout (an operation did not complete in time, e.g. a field
    not settled within `timeout_s`; `result` then says what was commanded), or no reply came
    within the client's own timeout: then `code` is None and what the server did is not known.
    """

    CODE = -32008
    REASON = "timeout"

    @property
    def result(self):
        """The set result coild attaches to a `field.set`/`currents.set` wait that timed out."""
        result = self.data.get("result")
        return SetResult.from_raw(result) if result is not None else None


class BusyError(CoildError):
    """-32011 busy: an operation is in progress (a sweep runs, a profile plays); also sent to a
    connection beyond `max_clients`, which coild then closes."""

    CODE = -32011
    REASON = "busy"


class InvalidStateError(CoildError):
    """-32012 invalid state: not allowed now (no loop configured, nothing to resume, a fit the
    geometry cannot determine, a set-point superseded before it settled, ...)."""

    CODE = -32012
    REASON = "invalid state"


_ERRORS = (ParseError, InvalidRequestError, MethodNotFoundError, InvalidParamsError, InternalError,
           UnauthorizedError, LockedError, LimitError, FaultError, DeviceUnavailableError,
           RequestTimeout, ReadbackMismatchError, BusyError, InvalidStateError)
_BY_REASON = {cls.REASON: cls for cls in _ERRORS if cls.REASON}
_BY_CODE = {cls.CODE: cls for cls in _ERRORS}


def error_from_wire(error):
    """The exception for a JSON-RPC error object `{code, message, data?}`."""
    code, message, data = error.get("code"), error.get("message", ""), error.get("data")
    reason = data.get("reason") if isinstance(data, dict) else None
    cls = _BY_CODE.get(code)
    if isinstance(code, int) and -32099 <= code <= -32000:
        cls = _BY_REASON.get(reason) or cls
    return (cls or CoildError)(code, message, data)
