"""coild_client: a Python client for coild, the magnetic coil facility's control daemon.

Standard library only. `Client` is one connection to coild's JSON-RPC 2.0 API with a method per
API call (daemon/API.md); error replies raise the `CoildError` subclass of their reason.

    from coild_client import Client

    with Client("127.0.0.1", 7700, owner="alice@lab") as coild, coild.control():
        coild.field_set([10000.0, 0.0, 0.0], wait=True)
        print(coild.magnetometer_read("reference", samples=10).field_nT)
"""
from importlib import resources

from .client import DEFAULT_PORT, Client, ControlLease, PendingReply, PlayRun, SweepRun
from .errors import (BusyError, CoildError, DeviceError, DeviceUnavailableError, FaultError,
                     InternalError, InvalidParamsError, InvalidRequestError, InvalidStateError,
                     LimitError, LockedError, MethodNotFoundError, ParseError,
                     ReadbackMismatchError, RequestTimeout, UnauthorizedError)
from .results import (Average, AxisStatus, BackgroundMeasurement, CoilAxes, CoilChange,
                      CoilFitResult, CoilHistory, CoilModel, FacilityStatus, Fault, FieldState,
                      FitResult, Hello, Holder, LoopStatus, MagnetometerReading, Notification,
                      ProfileInfo, ProfileResult, ProfileStatus, Reading, SetResult, SweepPoint,
                      SweepResult, SweepStarted, SweepStatus)

# The repository's VERSION, which coild's own version comes from too.
__version__ = (resources.files(__name__) / "VERSION").read_text(encoding="utf-8").strip()

__all__ = [
    "DEFAULT_PORT", "Client", "ControlLease", "PendingReply", "PlayRun", "SweepRun",
    "BusyError", "CoildError", "DeviceError", "DeviceUnavailableError", "FaultError",
    "InternalError", "InvalidParamsError", "InvalidRequestError", "InvalidStateError",
    "LimitError", "LockedError", "MethodNotFoundError", "ParseError", "ReadbackMismatchError",
    "RequestTimeout", "UnauthorizedError",
    "Average", "AxisStatus", "BackgroundMeasurement", "CoilAxes", "CoilChange", "CoilFitResult",
    "CoilHistory", "CoilModel", "FacilityStatus", "Fault", "FieldState",
    "FitResult", "Hello", "Holder", "LoopStatus", "MagnetometerReading", "Notification",
    "ProfileInfo", "ProfileResult", "ProfileStatus", "Reading", "SetResult", "SweepPoint",
    "SweepResult", "SweepStarted", "SweepStatus",
]
