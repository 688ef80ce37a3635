"""Typed views of coild's main result shapes (daemon/API.md).

Each is a frozen dataclass built from the result dict by `from_raw`; the dict itself stays in
`.raw`, so anything coild sends beyond the fields named here is still there. A field coild
left out (e.g. `error` of a sweep that did not fail) is None. Vectors are `[x, y, z]` lists in
the coil-orthogonal frame, in the unit their name ends with: `_nT` nanotesla, `_A` ampere,
`_s` seconds, `_C` degrees Celsius, `_EU` the magnetometer's engineering units; an entry of
None means "not known now". Times named `time`, `expires`, `t_first`, ... are ISO 8601 UTC text.
"""
import math
from dataclasses import dataclass, field, fields


def _nested(kind, many=False):
    """A field that holds another result shape (or a list of them): converted from its dict."""
    def convert(value):
        return [kind.from_raw(v) for v in value] if many else kind.from_raw(value)
    return field(metadata={"convert": convert})


@dataclass(frozen=True)
class Result:
    raw: dict = field(repr=False, compare=False)

    @classmethod
    def from_raw(cls, raw):
        values = {}
        for f in fields(cls):
            if f.name == "raw":
                continue
            value = raw.get(f.name)
            convert = f.metadata.get("convert")
            values[f.name] = convert(value) if convert and value is not None else value
        return cls(raw=raw, **values)


@dataclass(frozen=True)
class Hello(Result):
    """The greeting coild sends on connect. `session` is this connection's id."""
    api_version: int
    server: str
    version: str
    session: int
    auth_required: bool


@dataclass(frozen=True)
class Holder(Result):
    """Who holds control: the owner's name, the connection (`session`, `peer`) that took or
    last renewed it, the lease in s (0: while a connection of the owner is open) and when it
    runs out (`expires`, None for a lease of 0)."""
    owner: str
    session: int
    peer: str
    lease_s: float
    expires: str | None


@dataclass(frozen=True)
class SetResult(Result):
    """The answer to field.set / field.zero / currents.set: the target (nT, background
    included), the coil currents commanded for it (A), the field they make by eq. 8 (nT), the
    planned ramp (s) and whether the read-back has settled."""
    target_nT: list
    currents_A: list
    field_nT: list
    ramp_s: float
    settled: bool


@dataclass(frozen=True)
class FieldState(Result):
    """field.get: the target and the field the read-back currents make now (eq. 8, nT,
    background included)."""
    target_nT: list | None
    field_nT: list | None
    settled: bool
    state: str


@dataclass(frozen=True)
class Fault(Result):
    """A latched fault; `time` is ISO 8601 UTC."""
    id: int
    device: str
    code: int
    reason: str
    message: str
    time: str


@dataclass(frozen=True)
class AxisStatus(Result):
    axis: str
    output_on: bool | None
    faulted: bool


@dataclass(frozen=True)
class Average(Result):
    """Mean and standard deviation of `count` valid samples, in EU and, for a magnetometer
    with a calibration, in nT (`field_nT`, `field_std_nT`; None without one)."""
    count: int
    invalid: int
    overload: int
    eu_mean: list
    eu_std: list
    temperature_C: float | None
    field_nT: list | None
    field_std_nT: list | None
    t_first: str | None
    t_last: str | None


@dataclass(frozen=True)
class MagnetometerReading(Average):
    """magnetometer.read: an average of one magnetometer's fresh samples."""
    name: str
    role: str


@dataclass(frozen=True)
class BackgroundMeasurement(Result):
    """background.measure: the background set (nT) = measured − the coils' own field."""
    background_nT: list
    measured_nT: list
    coil_field_nT: list
    samples: Average = _nested(Average)


@dataclass(frozen=True)
class Reading(Result):
    """One magnetometer sample (the `readings` notification). `utc_us` is µs since the Unix
    epoch; `eu` is None for an invalid sample; `quality` is valid|overload|invalid."""
    name: str
    sequence: int
    utc_us: int
    eu: list | None
    quality: str
    temperature_C: float | None
    field_nT: list | None


@dataclass(frozen=True)
class LoopStatus(Result):
    """The closed field loop: `error_nT` = target − measured at the last reference sample,
    `correction_nT` what the loop adds, `limit` the limit that clamped it (None when it went out
    whole), `latency_s` sample arrival to write (s), `latency` its percentiles
    {samples, p50_s, p99_s, max_s}."""
    mode: str
    state: str
    reason: str | None
    error_nT: list
    correction_nT: list
    limit: str | None
    samples: int
    last_sample_age_s: float | None
    settled: bool
    latency_s: float | None
    latency: dict | None


@dataclass(frozen=True)
class ProfileStatus(Result):
    """The profile playing or played last: `index` the point applied last, `t_s` its profile
    time (s), `lag_s` its t_applied − t_scheduled (s); `error` why it stopped on its own."""
    profile_id: int | None
    state: str
    index: int | None
    t_s: float | None
    lag_s: float | None
    loops_done: int | None
    speed: float | None
    lead_in: bool | None
    error: str | None
    stopped_by: str | None = None  # who stopped it: an owner, or coild and why


@dataclass(frozen=True)
class FacilityStatus(Result):
    """facility.status (and the `status` notification). Currents in A, fields in nT;
    `devices` and `log` are kept as coild sends them."""
    state: str
    target_nT: list | None
    commanded_A: list
    readback_A: list
    measured_A: list
    field_nT: list | None
    settled: bool
    background_nT: list
    axes: list = _nested(AxisStatus, many=True)
    faults: list = _nested(Fault, many=True)
    control: Holder | None = _nested(Holder)
    loop: LoopStatus | None = _nested(LoopStatus)
    profile: ProfileStatus | None = _nested(ProfileStatus)
    devices: list
    log: dict


@dataclass(frozen=True)
class SweepStarted(Result):
    sweep_id: int
    total: int


@dataclass(frozen=True)
class SweepStatus(Result):
    """sweep.status and the `sweep.progress` notification: `point` of `total` done, `eta_s`
    the time left (s); `error` is set when the sweep failed."""
    sweep_id: int
    state: str
    point: int
    total: int
    eta_s: float
    error: str | None
    stopped_by: str | None = None  # who cancelled it: an owner, or coild and why

    @property
    def finished(self):
        """True once the sweep is done, cancelled or failed: nothing more will change."""
        return self.state in ("done", "cancelled", "failed")


@dataclass(frozen=True)
class SweepPoint(Result):
    """One measured point: `direction` a unit vector, `zero` a zero-field drift point;
    `eu_mean`/`eu_std` the magnetometer's average of `count` samples; times ISO 8601 UTC."""
    index: int
    shell_nT: float
    direction: list
    zero: bool
    target_nT: list
    commanded_A: list
    readback_A: list
    field_nT: list
    eu_mean: list
    eu_std: list
    count: int
    temperature_C: float | None
    t_start: str
    t_end: str


@dataclass(frozen=True)
class SweepResult(Result):
    """sweep.result: the points measured so far (all of them once `state` is done); `file` is
    the result file under coild's data_dir ("" until written)."""
    sweep_id: int
    state: str
    error: str | None
    started: str
    file: str
    request: dict
    total: int
    points: list = _nested(SweepPoint, many=True)


@dataclass(frozen=True)
class FitResult(Result):
    """calibration.fit of a magnetometer ("vector", "thin-shell", "scalar"): offsets (EU),
    scales `p` (nT/EU, 1 = ideal), the axis angles `gamma` and `xi` (dimensionless, lower
    representation), `psi_arcsec`, residual RMS (EU; nT for the scalar residual), `values`
    {name: {values, unit}} and per-point `residuals`.

    `covariance` is the full covariance matrix of the fitted parameters (a list of rows), the
    rows and columns named by `covariance_parameters` (scalar: O1..3, s1..3, u1..3; vector and
    thin-shell: O_k, M_k1..3 per channel k). For thin-shell, `degree` is the spherical-harmonic
    degree fitted and `degree_note` why (when no degree was asked for: the highest the
    directions support); both None for the other methods."""
    method: str
    points: int
    iterations: int
    downweighted_points: int
    residual_rms_EU: list
    scalar_residual_rms_nT: float
    offsets_EU: list
    p: list
    gamma: list
    xi: list
    psi_arcsec: float
    orientation_observable: bool
    values: dict
    covariance: list
    covariance_parameters: list
    degree: int | None
    degree_note: str | None
    residuals: list


_ARCSEC_PER_RAD = 180.0 / math.pi * 3600.0


@dataclass(frozen=True)
class CoilAxes(Result):
    """The coil's axes as the Merayo (2000) angles γ1, ξ1, ξ2 of its exact U (MATH.md §7.8), in
    `unit`: "arcsec" in a fit (`CoilFitResult.axes`, which also gives their 1σ `sigma` and
    the pairwise deviations from orthogonality `deviations_arcsec` with 1σ
    `deviations_sigma_arcsec`, arcsec), "rad" in a model (`CoilModel.axes`; those three None
    there). `angles_arcsec` gives [γ1, ξ1, ξ2] in arcsec whichever the unit."""
    convention: str
    unit: str
    gamma1: float
    xi1: float
    xi2: float
    sigma: list | None
    deviations_arcsec: list | None
    deviations_sigma_arcsec: list | None

    @property
    def angles_arcsec(self):
        """[γ1, ξ1, ξ2] in arcsec."""
        factor = {"arcsec": 1.0, "rad": _ARCSEC_PER_RAD}.get(self.unit)
        if factor is None:
            raise ValueError(f"coil axes in unknown unit {self.unit!r}")
        return [self.gamma1 * factor, self.xi1 * factor, self.xi2 * factor]


@dataclass(frozen=True)
class CoilModel(Result):
    """A coil model, as coil.history, coil.apply and coil-scalar/coil-vector fits give it: the
    scale factors (nT/A), the axes (`CoilAxes`, unit "rad"), the exact axes matrix `U` (3×3,
    rows, dimensionless) and the background (nT). A field B = U·diag(s)·I + B_bg."""
    scale_nT_per_A: list
    axes: CoilAxes = _nested(CoilAxes)
    U: list
    background_nT: list


@dataclass(frozen=True)
class CoilFitResult(Result):
    """calibration.fit with method "coil-scalar" or "coil-vector": the coils' own calibration,
    kept in coild under `calibration_id` (for `coil_apply`).

    `scale_nT_per_A` the coil scale factors with their 1σ `scale_sigma_nT_per_A` (nT/A);
    `axes` the fitted axes (`CoilAxes`, γ1, ξ1, ξ2 and 1σ in arcsec); `background_nT` the
    background vector with 1σ `background_sigma_nT` (nT); `coil` the fitted model and
    `coil_before` the model the fit started from (`CoilModel`s); `values` {name: {values,
    unit}} every axes convention with 1σ.

    coil-scalar also has: `parameters` (the 9 names: s1..3, gamma1, xi1, xi2,
    background_x..z) and `covariance` (9×9 in that order, units nT/A, 1 — the angles in rad —
    and nT, and their products); `residual_rms_nT` (nT, of F − |B|), `sigma_nT` (nT, the noise
    estimated), `iterations`, `conditioning` (of the Jacobian; the fit is refused below 1e-3),
    `downweighted_points`, per-point `residuals` [[index, r_nT]] and Huber `weights` (one per
    fitted point, 1 = full weight).

    coil-vector also has: `field_per_current_nT_per_A` (the fitted 3×3 coil matrix, nT/A) with
    1σ `field_per_current_sigma_nT_per_A`, `rotation_rad` (the rotation factored out, rad),
    `covariance`, `downweighted_points` and `residual_rms_nT` per axis ([3], nT). A field the
    method does not give is None."""
    calibration_id: str
    method: str
    sweep_id: int
    magnetometer: str
    points: int
    scale_nT_per_A: list
    scale_sigma_nT_per_A: list
    axes: CoilAxes = _nested(CoilAxes)
    background_nT: list
    background_sigma_nT: list
    parameters: list | None
    covariance: list | None
    residual_rms_nT: float | list
    sigma_nT: float | None
    iterations: int | None
    conditioning: float | None
    downweighted_points: int | None
    residuals: list | None
    weights: list | None
    field_per_current_nT_per_A: list | None
    field_per_current_sigma_nT_per_A: list | None
    rotation_rad: list | None
    values: dict
    coil: CoilModel = _nested(CoilModel)
    coil_before: CoilModel = _nested(CoilModel)


@dataclass(frozen=True)
class CoilChange(Result):
    """One switch of the running coil model: `version` (1, 2, ... in this run), `action`
    ("apply" or "revert"), the `calibration_id` it concerns, the model in effect before
    (`previous`) and after (`coil`), both `CoilModel`s.

    As coil.apply / coil.revert return it, it also has `target_nT` (nT: the field the
    unchanged currents make under the new model, now the target) and `commanded_A` (A, the
    currents, the same as before the switch); `at` is None. In `CoilHistory.changes`, `at` is
    when it happened (ISO 8601 UTC) and `target_nT`, `commanded_A` are None."""
    version: int
    action: str
    calibration_id: str
    at: str | None
    previous: CoilModel = _nested(CoilModel)
    coil: CoilModel = _nested(CoilModel)
    target_nT: list | None
    commanded_A: list | None


@dataclass(frozen=True)
class CoilHistory(Result):
    """coil.history: the switches of the coil model in this run (`CoilChange`s, oldest first),
    the model in effect now (`coil`, a `CoilModel`) and the history file coild appends to
    (`file`, coil-history.jsonl under its data_dir)."""
    changes: list = _nested(CoilChange, many=True)
    coil: CoilModel = _nested(CoilModel)
    file: str


@dataclass(frozen=True)
class ProfileInfo(Result):
    """A stored profile: `points` its number of points, `duration_s` its length (s),
    `sha256` the digest of its canonical point list (None until sealed)."""
    profile_id: int
    name: str
    points: int
    duration_s: float
    interpolation: str
    loop: bool
    sealed: bool
    sha256: str | None


@dataclass(frozen=True)
class ProfileResult(Result):
    """profile.result: the records of the latest playback (dicts, as coild sends them:
    {index, pass, t_scheduled_s, t_s, t_applied_s, B_nT, I_A, readback_A, reference_nT})."""
    profile_id: int
    state: str
    total_records: int
    records: list
    file: str | None


# What each notification's params are.
NOTIFICATION_PAYLOADS = {
    "hello": Hello,
    "status": FacilityStatus,
    "fault": Fault,
    "readings": Reading,
    "sweep.progress": SweepStatus,
    "profile.progress": ProfileStatus,
}


@dataclass(frozen=True)
class Notification:
    """A message coild sent unasked: its `method` and `params` (a dict)."""
    method: str
    params: dict

    @property
    def payload(self):
        """The params as their result shape (a `Reading` for `readings`, a `SweepStatus` for
        `sweep.progress`, ...); the params dict for a notification not known here."""
        kind = NOTIFICATION_PAYLOADS.get(self.method)
        return kind.from_raw(self.params) if kind else self.params
