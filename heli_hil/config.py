"""Configuration: YAML files merged over `configs/default.yaml`, validated by a schema.

Every mistake in a config file is reported as one `ConfigError` line that names the
field and says what is wrong in the config's words (`describe`): e.g.
``controllers.ipd.alpha: Field required``, ``run.duraton_s: unknown key (did you mean
duration_s?)``, ``controllers.ipd.kp: expected a list of 2 numbers, got 3``.
"""

from __future__ import annotations

import copy
import difflib
import json
import re
from dataclasses import dataclass
from functools import cache
from importlib import resources
from pathlib import Path
from types import UnionType
from typing import Annotated, Any, ClassVar, Literal, Union, get_args, get_origin

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from heli_hil.errors import HeliError
from heli_hil.model import HeliParams
from heli_hil.rig import AMPLIFIER_RATINGS_V, UPM_CABLE_GAINS, AmplifierSpec, EncoderSpec, RigIO
from heli_hil.units import deg2_to_rad2, deg2rad

CONFIG_DIR = Path(str(resources.files("heli_hil.configs")))  # configs/ (package data)
DEFAULT_CONFIG = CONFIG_DIR / "default.yaml"

Pos = Annotated[float, Field(gt=0)]
NonNeg = Annotated[float, Field(ge=0)]
NonNegInt = Annotated[int, Field(ge=0)]
Pair = tuple[float, float]
PosPair = tuple[Pos, Pos]
Row6 = tuple[float, float, float, float, float, float]


class ConfigError(HeliError, ValueError):
    """A configuration mistake, with a one-line message naming the field."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    def si(self, name: str) -> Any:
        """The field `name` in SI units: a `_deg`/`_deg_s` value (or pair) in rad
        (rad/s), a `_deg2` variance in rad^2. Config values in degrees become radians
        here and nowhere else (docs/design-choices.md, Units)."""
        value = getattr(self, name)
        if name.endswith("_deg2"):
            convert = deg2_to_rad2
        elif name.endswith(("_deg", "_deg_s")):
            convert = deg2rad
        else:
            raise ValueError(f"{name} is not a field in degrees")
        if isinstance(value, tuple | list):
            return tuple(None if v is None else convert(v) for v in value)
        return convert(value)


MIN_PERIOD_S = 2e-4  # 5 kHz: faster than any loop Python can hold on a normal kernel
MAX_PERIOD_S = 0.02  # 50 Hz: slower loses the helicopter's pitch dynamics
WATCHDOG_PERIODS = 3  # the amplifier watchdog must outlast this many control periods


class RunConfig(_Strict):
    period_s: Annotated[float, Field(ge=MIN_PERIOD_S, le=MAX_PERIOD_S)]
    duration_s: Pos
    substeps: Annotated[int, Field(ge=1, le=1000)]
    seed: int


class ParamsConfig(_Strict):
    m_heli: Pos
    l_cm: Pos
    j_eq_p: Pos
    j_eq_y: Pos
    k_pp: Pos
    k_py: float
    k_yp: float
    k_yy: Pos
    b_p: NonNeg
    b_y: NonNeg
    gravity: Pos

    def to_params(self) -> HeliParams:
        return HeliParams(**self.model_dump())


AmplifierModel = Literal[tuple(AMPLIFIER_RATINGS_V)]  # type: ignore[valid-type]
CableGain = Literal[UPM_CABLE_GAINS]  # type: ignore[valid-type]


class AmplifierConfig(_Strict):
    """A named amplifier model (its rating comes from the datasheet table in
    heli_hil.rig) and the gain cable fitted."""

    model: AmplifierModel
    gain: CableGain

    def to_spec(self) -> AmplifierSpec:
        return AmplifierSpec(float(self.gain), AMPLIFIER_RATINGS_V[self.model])


class EncoderConfig(_Strict):
    counts_per_rev: Annotated[int, Field(gt=0)]
    sign: Literal[-1, 1]

    def to_spec(self) -> EncoderSpec:
        return EncoderSpec(self.counts_per_rev, self.sign)


class AmplifierPair(_Strict):
    pitch: AmplifierConfig
    yaw: AmplifierConfig


class EncoderPair(_Strict):
    pitch: EncoderConfig
    yaw: EncoderConfig


class RigConfig(_Strict):
    params: ParamsConfig
    amplifier: AmplifierPair
    encoder: EncoderPair
    pitch_stops_deg: Pair
    rest_pose_deg: Pair

    def io(self) -> RigIO:
        """The rig's encoder and amplifier conversions."""
        return RigIO(
            self.encoder.pitch.to_spec(),
            self.encoder.yaw.to_spec(),
            self.amplifier.pitch.to_spec(),
            self.amplifier.yaw.to_spec(),
            self.si("rest_pose_deg"),
        )

    @model_validator(mode="after")
    def _stops_ordered(self) -> RigConfig:
        lo, hi = self.pitch_stops_deg
        if not lo < hi:
            raise ValueError("pitch_stops_deg must be [lower, upper] with lower < upper")
        if not lo <= self.rest_pose_deg[0] <= hi:
            raise ValueError("rest_pose_deg pitch must lie between the pitch stops")
        return self


class SafetyConfig(_Strict):
    max_motor_volts: PosPair


class GainError(_Strict):
    g11: float = 0.0
    g12: float = 0.0
    g21: float = 0.0
    g22: float = 0.0


class PlantParams(_Strict):
    """Table 1 as the simulated rig has it, where it differs from `rig.params` (the
    nominal model the controllers know): a Monte Carlo draw's plant (docs/campaigns.md)."""

    m_heli: Pos | None = None
    l_cm: Pos | None = None
    j_eq_p: Pos | None = None
    j_eq_y: Pos | None = None
    k_pp: Pos | None = None
    k_py: float | None = None
    k_yp: float | None = None
    k_yy: Pos | None = None
    b_p: NonNeg | None = None
    b_y: NonNeg | None = None


class AmplifierError(_Strict):
    """Relative errors of the amplifiers' gains: the motors get (1 + e) x the volts meant."""

    pitch: Annotated[float, Field(gt=-1.0)] = 0.0
    yaw: Annotated[float, Field(gt=-1.0)] = 0.0


class EncoderOffset(_Strict):
    """How far each encoder reads off the true angle, deg: its zero was set with the arm
    that far off its rest pose (a real rig's encoders zero wherever the arm rests)."""

    pitch: float = 0.0
    yaw: float = 0.0


class ScenarioConfig(_Strict):
    gain_error: GainError = GainError()
    disturbance_mean: Pair = (0.0, 0.0)
    disturbance_variance: tuple[NonNeg, NonNeg] = (0.0, 0.0)
    sensor_noise_variance_deg2: NonNeg = 0.0
    plant: PlantParams = PlantParams()  # the simulated rig's Table 1, where not nominal
    amplifier_error: AmplifierError = AmplifierError()
    encoder_offset_deg: EncoderOffset = EncoderOffset()
    # offline runs only (the device simulator's chain has its own, real, delays): a
    # command takes effect this long after its sample was taken, plus a uniform draw
    # in [0, jitter) every cycle; together under one period (docs/campaigns.md)
    transport_delay_s: NonNeg = 0.0
    transport_jitter_s: NonNeg = 0.0

    def params(self, nominal: ParamsConfig) -> HeliParams:
        """The simulated rig's Table 1: `nominal` with this scenario's plant values."""
        own = {k: v for k, v in self.plant.model_dump().items() if v is not None}
        return nominal.model_copy(update=own).to_params()


class FilterConfig(_Strict):
    omega_cf: Pos
    zeta: Pos


class ControllerParams(_Strict):
    """A controller's parameters, its section controllers.<name>: strict (a misspelt
    key is an error), frozen and finite. A controller declares its model beside its
    code as its class attribute `Params` (heli_hil.controller.Controller); the
    installed ones' sections are validated when the config is loaded.

    `tunables` names the parameters `heli-experiment tune` may search, each by its path
    in the section (`kp.0`: the first entry of kp) with its bounds (low, high); a bound
    pair of one sign is searched on a log scale (docs/identify-and-tune.md)."""

    tunables: ClassVar[dict[str, tuple[float, float]]] = {}


class ControllersConfig(_Strict):
    """The controllers' sections, by name: each installed controller's (the shipped
    ones' included) validated by its own `Params` model when the config is loaded
    (`validate_config`), any other section a mapping that its controller validates when
    it is built (ControllerContext.params, docs/controllers.md)."""

    model_config = ConfigDict(extra="allow", frozen=True, allow_inf_nan=False)

    @model_validator(mode="after")
    def _sections_are_mappings(self) -> ControllersConfig:
        for key, value in (self.model_extra or {}).items():
            if not isinstance(value, dict | BaseModel):
                raise ValueError(f"controllers.{key} must be a mapping of parameters")
        return self

    def section(self, name: str) -> BaseModel | dict[str, Any] | None:
        """The section controllers.`name`: an installed controller's validated model,
        another's mapping, or None."""
        return (self.model_extra or {}).get(name)


class StepConfig(_Strict):
    before_deg: Pair
    after_deg: Pair
    at_s: NonNeg


class CircleConfig(_Strict):
    center_deg: Pair
    radius_deg: Pos
    period_s: Pos


class SquareConfig(_Strict):
    center_deg: Pair
    side_deg: Pos
    period_s: Pos


class HarmonicTerm(_Strict):
    amp_deg: float
    fn: Literal["sin", "cos"]
    omega_over_pi: NonNeg
    phase_over_pi: float


class HarmonicAxis(_Strict):
    offset_deg: float
    terms: list[HarmonicTerm]


class HarmonicConfig(_Strict):
    pitch: HarmonicAxis
    yaw: HarmonicAxis


class ReferencesConfig(_Strict):
    step: StepConfig
    circle: CircleConfig
    square: SquareConfig
    harmonic: HarmonicConfig


StateName = Literal["e_theta", "e_psi", "de_theta", "de_psi", "int_e_theta", "int_e_psi"]


class MfdcCollectConfig(_Strict):
    scenario: str
    duration_s: Pos
    hover_deg: Pair
    probe_scale: NonNeg
    seed: int


class ExciteConfig(_Strict):
    """heli-experiment excite (docs/identify-and-tune.md): a multisine on the reference
    about a hover point, and a random telegraph signal added to the command."""

    duration_s: Pos = 60.0
    hover_deg: Pair = (-10.0, 0.0)  # the reference's centre (pitch, yaw)
    amplitude_deg: tuple[NonNeg, NonNeg] = (14.0, 30.0)  # the multisine's peak, per axis
    band_hz: PosPair = (0.05, 0.6)  # its lowest and highest frequency
    components: Annotated[int, Field(ge=1, le=50)] = 8
    command_v: tuple[NonNeg, NonNeg] = (1.5, 2.0)  # the telegraph signal's volts
    hold_s: Pos = 0.2  # the telegraph may switch sign once each hold
    start_s: NonNeg = 6.0  # the excitation fades in from here (lift-off before)
    controller: str = "ipd"  # the closed loop it excites (a --controller spec)
    seed: int = 1

    @model_validator(mode="after")
    def _band(self) -> ExciteConfig:
        if not self.band_hz[0] < self.band_hz[1]:
            raise ValueError("band_hz must be [low, high] with low < high")
        if self.start_s + 10.0 > self.duration_s:
            raise ValueError("duration_s must leave at least 10 s of excitation after start_s")
        return self


class ExperimentConfig(_Strict):
    """How heli-experiment starts and scores its runs (docs/design-choices.md)."""

    start: Literal["rest", "reference"]
    settle_s: NonNeg
    direction: Literal["forward", "reverse"]
    seeds: Annotated[list[int], Field(min_length=1)]


class PaperSweepConfig(_Strict):
    """heli-experiment paper: the paper's claims over the reference's speed and over the
    plant distribution (docs/paper.md). Each point is flown on the same `draws` plants
    of montecarlo.uncertainty (campaign seed `seed`); `draws: 0` flies no sweep."""

    draws: NonNegInt
    seed: int
    circle_lap_s: list[Pos]  # s per lap of eq. (59)'s circle
    square_lap_s: list[Pos]  # s per lap of the square
    harmonic_scale: list[Pos]  # time scale of eqs. (60)-(61): y_d(t / scale), 2 is half as fast
    step: bool  # the step claim of Figs. 6-7 over the same draws


class PaperConfig(_Strict):
    sweep: PaperSweepConfig


@dataclass(frozen=True)
class UncertainParameter:
    """One axis of the plant's uncertainty (docs/campaigns.md): where it goes in a
    scenario, its column in a campaign's rows (SI), and the values it may take."""

    column: str
    unit: str
    low: float | None = None  # the values must stay above this (exclusive)
    low_inclusive: bool = False
    si_scale: float = 1.0  # config unit -> SI (deg^2 -> rad^2)


def _plant(col: str, unit: str, positive: bool = True) -> UncertainParameter:
    return UncertainParameter(col, unit, 0.0 if positive else None)


# every plant term the simulated rig models and a draw may change, by its path in a
# scenario (ScenarioConfig); Table 1 as absolute values, the rest as in the config
UNCERTAIN_PARAMETERS: dict[str, UncertainParameter] = {
    "plant.m_heli": _plant("m_heli", "kg"),
    "plant.l_cm": _plant("l_cm", "m"),
    "plant.j_eq_p": _plant("j_eq_p", "kg m^2"),
    "plant.j_eq_y": _plant("j_eq_y", "kg m^2"),
    "plant.k_pp": _plant("k_pp", "N m/V"),
    "plant.k_py": _plant("k_py", "N m/V", positive=False),
    "plant.k_yp": _plant("k_yp", "N m/V", positive=False),
    "plant.k_yy": _plant("k_yy", "N m/V"),
    "plant.b_p": UncertainParameter("b_p", "N m s/rad", 0.0, low_inclusive=True),
    "plant.b_y": UncertainParameter("b_y", "N m s/rad", 0.0, low_inclusive=True),
    **{f"gain_error.g{ij}": UncertainParameter(f"delta_{ij}", "1", -1.0)
       for ij in ("11", "12", "21", "22")},
    "disturbance_mean.pitch": UncertainParameter("df_mean_pitch", "rad/s^2"),
    "disturbance_mean.yaw": UncertainParameter("df_mean_yaw", "rad/s^2"),
    "disturbance_variance.pitch": UncertainParameter("df_var_pitch", "(rad/s^2)^2", 0.0, True),
    "disturbance_variance.yaw": UncertainParameter("df_var_yaw", "(rad/s^2)^2", 0.0, True),
    "sensor_noise_variance_deg2": UncertainParameter(
        "noise_var_rad2", "rad^2", 0.0, True, si_scale=deg2_to_rad2(1.0)
    ),
    "amplifier_error.pitch": UncertainParameter("amp_error_pitch", "1", -1.0),
    "amplifier_error.yaw": UncertainParameter("amp_error_yaw", "1", -1.0),
    "encoder_offset_deg.pitch": UncertainParameter("enc_offset_pitch_rad", "rad",
                                                   si_scale=deg2rad(1.0)),
    "encoder_offset_deg.yaw": UncertainParameter("enc_offset_yaw_rad", "rad",
                                                 si_scale=deg2rad(1.0)),
    "transport_delay_s": UncertainParameter("transport_delay_s", "s", 0.0, True),
    "transport_jitter_s": UncertainParameter("transport_jitter_s", "s", 0.0, True),
}  # fmt: skip
NORMAL_REACH = 6.0  # a normal's mean less this many deviations must stay within bounds


class Distribution(_Strict):
    """One parameter's distribution: `uniform: [low, high]` or `normal: [mean, sd]`."""

    uniform: tuple[float, float] | None = None
    normal: tuple[float, float] | None = None

    @model_validator(mode="after")
    def _one(self) -> Distribution:
        if (self.uniform is None) == (self.normal is None):
            raise ValueError("give one of uniform: [low, high] or normal: [mean, sd]")
        if self.uniform is not None and self.uniform[1] < self.uniform[0]:
            raise ValueError(f"uniform {list(self.uniform)}: high is below low")
        if self.normal is not None and self.normal[1] < 0.0:
            raise ValueError(f"normal {list(self.normal)}: the standard deviation is negative")
        return self

    def highest(self) -> float:
        """The highest value a draw can take (a normal: NORMAL_REACH deviations up)."""
        if self.uniform is not None:
            return self.uniform[1]
        assert self.normal is not None
        return self.normal[0] + NORMAL_REACH * self.normal[1]

    def lowest(self) -> float:
        """The lowest value a draw can take (a normal: NORMAL_REACH deviations down)."""
        if self.uniform is not None:
            return self.uniform[0]
        assert self.normal is not None
        return self.normal[0] - NORMAL_REACH * self.normal[1]


class MonteCarloConfig(_Strict):
    """heli-experiment montecarlo (docs/campaigns.md): the plant's uncertainty as data."""

    uncertainty: dict[str, Distribution]

    @model_validator(mode="after")
    def _known_and_within_bounds(self) -> MonteCarloConfig:
        for key, dist in self.uncertainty.items():
            par = UNCERTAIN_PARAMETERS.get(key)
            if par is None:
                raise ValueError(
                    f"uncertainty.{key}: unknown parameter (known: "
                    f"{', '.join(UNCERTAIN_PARAMETERS)})"
                )
            low = dist.lowest()
            below = par.low is not None and (
                low < par.low or (low == par.low and not par.low_inclusive)
            )
            if below:
                what = "at or below" if not par.low_inclusive else "below"
                raise ValueError(
                    f"uncertainty.{key}: draws could reach {low:g}, {what} {par.low:g}, which "
                    f"{key.rsplit('.', 1)[-1]} cannot be"
                )
        return self


class MfdcChecksConfig(_Strict):
    """What heli-train-mfdc checks before it writes weights (docs/mfdc.md)."""

    min_exploration: Annotated[float, Field(ge=0, le=1)]
    contact_margin_deg: NonNeg
    min_damping: Annotated[float, Field(ge=0, le=1)]
    holdout_s: Pair
    holdout_block_s: Pos
    max_holdout_residual: Pos

    @model_validator(mode="after")
    def _holdout(self) -> MfdcChecksConfig:
        if not self.holdout_s[0] < self.holdout_s[1]:
            raise ValueError("holdout_s must be [start, end] with start < end")
        return self


class MfdcTrainConfig(_Strict):
    window_s: Pair
    value_states: list[StateName]
    policy_states: list[StateName]
    derivative: Literal["zero_phase", "recorded"]
    derivative_cutoff_hz: Pos
    q: tuple[NonNeg, NonNeg, NonNeg, NonNeg, NonNeg, NonNeg]
    r: PosPair
    initial_policy: tuple[Row6, Row6]
    tolerance: Pos
    max_iterations: Annotated[int, Field(ge=1)]
    max_condition: Pos
    checks: MfdcChecksConfig

    @model_validator(mode="after")
    def _window_and_bases(self) -> MfdcTrainConfig:
        if not self.window_s[0] < self.window_s[1]:
            raise ValueError("window_s must be [start, end] with start < end")
        h = self.checks.holdout_s
        if h[0] < self.window_s[1] and h[1] > self.window_s[0]:
            raise ValueError("checks.holdout_s must not overlap window_s (held-out data)")
        for name in ("value_states", "policy_states"):
            states = getattr(self, name)
            if not states or len(set(states)) != len(states):
                raise ValueError(f"{name} must list distinct states")
        return self


class MfdcConfig(_Strict):
    collect: MfdcCollectConfig
    train: MfdcTrainConfig


class RealtimeConfig(_Strict):
    sched_fifo_priority: Annotated[int, Field(ge=0, le=99)]
    cpu: Annotated[int, Field(ge=0)] | None
    mlockall: bool
    hold_cpu_latency: bool
    spin_s: NonNeg


class TimingConfig(_Strict):
    latency_s: NonNeg
    jitter: Literal["none", "normal", "uniform", "exponential"]
    jitter_scale_s: NonNeg
    clock_drift_ppm: float
    seed: int


class DeviceConfig(_Strict):
    scenario: str
    encoder_rate_hz: Annotated[float, Field(ge=1, le=65535)]
    status_rate_hz: Pos
    heartbeat_rate_hz: Pos
    watchdog_timeout_s: Annotated[float, Field(ge=1e-3, le=10)]
    lockstep_watchdog_s: Annotated[float, Field(ge=1e-3, le=60)]
    session_lease_s: Pos
    device_id: Annotated[int, Field(ge=1, le=65535)] | None
    max_substep_s: Pos
    encoder_index_deg: Pair
    timing: TimingConfig
    faults: list[dict[str, Any]]
    realtime: RealtimeConfig

    @model_validator(mode="after")
    def _lease_outlasts_watchdogs(self) -> DeviceConfig:
        if self.session_lease_s <= max(self.watchdog_timeout_s, self.lockstep_watchdog_s):
            raise ValueError(
                "session_lease_s must be longer than both watchdogs, so that a session "
                "whose service died is expired before another may open"
            )
        return self


class ServiceConfig(_Strict):
    rig: Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]+$")]
    heartbeat_timeout_s: Pos
    device_silence_s: Pos
    stale_limit_s: Annotated[float, Field(ge=1e-3, le=1.0)]
    slew_rate_v_per_s: Pos | None
    overrun_policy: Literal["skip", "fault"]
    frames_while_waiting: bool
    sample_lead_s: Annotated[float, Field(ge=0.0, le=0.01)] | None
    controller_budget_s: Pos
    controller_overruns: Annotated[int, Field(ge=1)]
    controller_timeout_s: Pos
    realtime: RealtimeConfig


class MonitorConfig(_Strict):
    """A voltage monitor: each amplifier's output, divided down, into an analog input."""

    channels: tuple[NonNegInt, NonNegInt]  # analog inputs of the pitch, yaw amplifier outputs
    gain: Pos  # analog-input volts per motor volt (0.2 for a 5:1 divider: 24 V reads 4.8 V)


class QuanserConfig(_Strict):
    """`--backend quanser`: the board and its wiring (docs/hardware.md)."""

    board: Annotated[str, Field(pattern=r"^[a-z0-9_]+:[A-Za-z0-9_.-]+$")]
    encoder_channels: tuple[NonNegInt, NonNegInt]  # pitch, yaw
    analog_channels: tuple[NonNegInt, NonNegInt]  # pitch amplifier, yaw amplifier
    dac_range_v: Pos
    watchdog_s: Annotated[float, Field(ge=1e-3, le=1.0)]
    buffer_s: Pos
    rest_check_s: NonNeg
    rest_tolerance_deg: Pos
    monitor: MonitorConfig | None = None


class SupervisionConfig(_Strict):
    """The health checks of heli_hil.supervision (docs/faults.md)."""

    pitch_range: bool
    pitch_margin_deg: NonNeg
    jump: bool
    max_rate_deg_s: PosPair
    jump_margin_deg: NonNeg
    frozen: bool
    frozen_s: PosPair
    frozen_volts: PosPair
    frozen_chance: Annotated[float, Field(ge=0.0, lt=1.0)]
    rest_margin_deg: NonNeg
    actuator: bool
    actuator_tolerance_v: NonNeg
    actuator_tolerance_rel: NonNeg
    saturated_still: bool
    saturated_s: Pos
    still_deg: Pos
    coast: bool
    coast_margin: PosPair
    index: bool
    index_deg: tuple[float | None, float | None]
    index_tolerance_deg: Pos
    residual: bool
    residual_limit: PosPair
    residual_fast_s: Pos
    residual_slow_s: Pos
    residual_hold_s: NonNeg
    balance: bool
    balance_filter_s: Pos
    balance_slow_s: Pos
    balance_settle_s: NonNeg
    balance_limit: Pos
    balance_hold_s: NonNeg
    balance_dynamic_share: Pos
    envelope: bool
    envelope_margin_deg: NonNeg


IP_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")


ROS_NAME_TOKEN = r"[A-Za-z][A-Za-z0-9_]*"  # a ROS 2 name's token: no leading digit, no "__"
ROS_DOMAIN_ID_MAX = 232  # ROS_DOMAIN_ID's range on Linux (0-101 leaves the DDS ports free)


class Ros2Config(_Strict):
    """The telemetry as ROS 2 topics on rmw_zenoh's conventions (docs/ros2.md)."""

    enabled: bool
    domain_id: Annotated[int, Field(ge=0, le=ROS_DOMAIN_ID_MAX)]
    namespace: str | None  # None: "/" + service.rig

    @field_validator("namespace")
    @classmethod
    def _ros_namespace(cls, ns: str | None) -> str | None:
        if ns is not None:
            ros_namespace(ns)
        return ns


def ros_namespace(ns: str) -> str:
    """`ns` as an absolute ROS 2 namespace ("/heli", "/lab/heli"); ValueError naming
    what is wrong if it is not one."""
    full = ns if ns.startswith("/") else "/" + ns
    tokens = full[1:].split("/") if full != "/" else []
    for tok in tokens:
        if not re.fullmatch(ROS_NAME_TOKEN, tok) or "__" in tok:
            raise ValueError(
                f"{ns!r} is not a ROS 2 namespace: each part a letter then letters, digits "
                "or single underscores (e.g. /heli)"
            )
    return full


def ports_in_range(endpoints: list[str]) -> list[str]:
    """Zenoh refuses a malformed endpoint itself but retries a connect to port 99999
    for ever: an IP endpoint's port must be 0-65535."""
    for ep in endpoints:
        proto, _, address = ep.partition("/")
        if proto in IP_PROTOCOLS:
            port = address.split("?")[0].split("#")[0].rpartition(":")[2]
            if not port.isdigit() or int(port) > 65535:
                raise ValueError(f"endpoint {ep!r} needs HOST:PORT with a port 0-65535")
    return endpoints


class TelemetryConfig(_Strict):
    enabled: bool
    mode: Literal["peer", "client"]
    listen: list[str]
    connect: list[str]
    config_file: Path | None
    status_rate_hz: Pos
    timing_rate_hz: Pos
    wait_for_subscriber_s: NonNeg
    lease_s: Pos  # Zenoh's link lease: how soon a frozen party is seen gone
    ros2: Ros2Config

    @field_validator("listen", "connect")
    @classmethod
    def _ports_in_range(cls, endpoints: list[str]) -> list[str]:
        return ports_in_range(endpoints)


class LabConfig(_Strict):
    """The lab network (docs/lab.md): off, the service and the tools are Zenoh peers as
    `telemetry:` says; on, they are TLS clients of the lab router (heli-lab router),
    known to it by their certificate from the lab CA."""

    enabled: bool
    router: str  # the router's endpoint: where it listens, and where clients connect
    dir: Path | None  # the lab directory heli-lab certs wrote
    name: str | None  # this station's or operator's name, for the telemetry tools
    ca: Path | None  # explicit files, in place of those the lab directory holds
    cert: Path | None
    key: Path | None
    acl: Path | None  # the router's roles and permissions (default: configs/lab/acl.yaml)

    @field_validator("router")
    @classmethod
    def _tls_endpoint(cls, endpoint: str) -> str:
        if not endpoint.startswith("tls/"):
            raise ValueError(f"{endpoint!r}: the lab router is a TLS endpoint, tls/HOST:PORT")
        ports_in_range([endpoint])
        return endpoint

    @model_validator(mode="after")
    def _files_known(self) -> LabConfig:
        if self.enabled and self.dir is None and None in (self.ca, self.cert, self.key):
            raise ValueError("lab.enabled needs lab.dir (heli-lab certs --out DIR), or ca+cert+key")
        return self


class EstopConfig(_Strict):
    """The remote E-stop (docs/estop.md): whom the rig takes one from, and how many."""

    enabled: bool
    ca: Path | None  # the lab CA the operators' certificates must chain to
    operators: list[Path]  # operators' certificates: files, or folders of *.pem
    max_age_s: Annotated[float, Field(gt=0, le=3600)]
    rate_hz: Annotated[float, Field(gt=0, le=10000)]  # messages checked a second, at most
    burst: Annotated[int, Field(ge=1, le=1000)]

    @model_validator(mode="after")
    def _trust_given(self) -> EstopConfig:
        if self.enabled and (self.ca is None or not self.operators):
            raise ValueError("estop.enabled needs estop.ca and estop.operators")
        return self


class DeadmanConfig(_Strict):
    """The dead-man (docs/estop.md): stop safe when no station is seen this long."""

    enabled: bool
    timeout_s: Annotated[float, Field(ge=0.05, le=3600)]


class Config(_Strict):
    run: RunConfig
    rig: RigConfig
    safety: SafetyConfig
    scenarios: dict[str, ScenarioConfig]
    derivative_filter: FilterConfig
    controllers: ControllersConfig
    references: ReferencesConfig
    experiment: ExperimentConfig
    excite: ExciteConfig = ExciteConfig()
    montecarlo: MonteCarloConfig
    paper: PaperConfig
    mfdc: MfdcConfig
    device: DeviceConfig
    service: ServiceConfig
    supervision: SupervisionConfig
    quanser: QuanserConfig
    telemetry: TelemetryConfig
    estop: EstopConfig
    deadman: DeadmanConfig
    source_dir: Path = CONFIG_DIR

    @model_validator(mode="after")
    def _remote_stops_need_telemetry(self) -> Config:
        for name, on in (("estop", self.estop.enabled), ("deadman", self.deadman.enabled)):
            if on and not self.telemetry.enabled:
                raise ValueError(f"{name}.enabled needs telemetry (its Zenoh session)")
        return self

    lab: LabConfig
    source_dir: Path = CONFIG_DIR

    @model_validator(mode="after")
    def _ros2_namespace(self) -> Config:
        """The ROS 2 namespace defaults to the rig's name, which must then be a ROS name."""
        ros2 = self.telemetry.ros2
        if ros2.enabled and not self.telemetry.enabled:
            raise ValueError(
                "telemetry.ros2.enabled needs telemetry.enabled: the ROS 2 topics go out on "
                "the telemetry's Zenoh session (--ros2 with --no-telemetry)"
            )
        if ros2.enabled and ros2.namespace is None:
            try:
                ros_namespace(self.service.rig)
            except ValueError:
                raise ValueError(
                    f"telemetry.ros2.namespace: the rig's name {self.service.rig!r} is not a "
                    "ROS 2 name; set telemetry.ros2.namespace (e.g. /heli)"
                ) from None
        return self

    def ros2_namespace(self) -> str:
        """The ROS 2 namespace the telemetry's topics are under."""
        return ros_namespace(self.telemetry.ros2.namespace or self.service.rig)

    @model_validator(mode="after")
    def _clamps_within_amplifiers(self) -> Config:
        amp = (self.rig.amplifier.pitch, self.rig.amplifier.yaw)
        for name, limit, a in zip(("pitch", "yaw"), self.safety.max_motor_volts, amp, strict=True):
            rating = a.to_spec().max_motor_volts
            if limit > rating:
                raise ValueError(
                    f"safety.max_motor_volts {name} {limit} V is above the {a.model}'s rating "
                    f"of {rating} V; clamps may be lowered, never raised"
                )
        return self

    @model_validator(mode="after")
    def _clamps_within_dac(self) -> Config:
        amp = (self.rig.amplifier.pitch, self.rig.amplifier.yaw)
        dac = self.quanser.dac_range_v
        for name, limit, a in zip(("pitch", "yaw"), self.safety.max_motor_volts, amp, strict=True):
            if limit / a.gain > dac + 1e-9:
                raise ValueError(
                    f"safety.max_motor_volts {name} {limit} V needs {limit / a.gain:g} V from "
                    f"the board at gain {a.gain}, beyond its +-{dac:g} V outputs"
                )
        return self

    @model_validator(mode="after")
    def _watchdog_outlasts_periods(self) -> Config:
        period = self.run.period_s
        for key, wd in (
            ("device.watchdog_timeout_s", self.device.watchdog_timeout_s),
            ("quanser.watchdog_s", self.quanser.watchdog_s),
        ):
            if wd < WATCHDOG_PERIODS * period:
                raise ValueError(
                    f"run.period_s {period:g} s is too long for the watchdog ({key} "
                    f"{wd:g} s): the watchdog must outlast {WATCHDOG_PERIODS} periods"
                )
        return self

    @model_validator(mode="after")
    def _delays_within_period(self) -> Config:
        for name, sc in self.scenarios.items():
            if sc.transport_delay_s + sc.transport_jitter_s >= self.run.period_s:
                raise ValueError(
                    f"scenarios.{name}: transport_delay_s + transport_jitter_s "
                    f"({sc.transport_delay_s + sc.transport_jitter_s:g} s) must stay under "
                    f"run.period_s ({self.run.period_s:g} s)"
                )
        return self

    def with_scenario(self, name: str, scenario: ScenarioConfig) -> Config:
        """This config with one more (validated) scenario: a Monte Carlo draw's."""
        return self.model_copy(update={"scenarios": {**self.scenarios, name: scenario}})

    def scenario(self, name: str) -> ScenarioConfig:
        """The named scenario, or a ConfigError listing the known ones."""
        try:
            return self.scenarios[name]
        except KeyError:
            known = ", ".join(sorted(self.scenarios))
            raise ConfigError(f"unknown scenario '{name}' (known: {known})") from None

    def resolve(self, path: Path) -> Path:
        """A path from the config, relative to the folder of the file that named it."""
        return path if path.is_absolute() else self.source_dir / path

    def updated(self, overrides: dict[str, Any]) -> Config:
        """This config with nested `overrides` merged over it, validated again."""
        return validate_config(merge(self.model_dump(), overrides), self.source_dir)


WHOLE_ENTRIES = ("montecarlo", "uncertainty")  # a mapping whose entries replace, not merge


def merge(
    base: dict[str, Any], over: dict[str, Any], _path: tuple[str, ...] = ()
) -> dict[str, Any]:
    """`over` merged into a copy of `base`, key by key at every depth; but an entry of
    montecarlo.uncertainty replaces the one below it whole (a `normal` over a `uniform`),
    and a null there removes it."""
    out = copy.deepcopy(base)
    whole = _path == WHOLE_ENTRIES
    for key, value in over.items():
        if whole and value is None:
            out.pop(key, None)
        elif not whole and isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge(out[key], value, (*_path, key))
        else:
            out[key] = value
    return out


def read_yaml(path: Path) -> dict[str, Any]:
    """A YAML mapping from `path`, or a ConfigError saying why not."""
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror})") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a text file (a YAML file is UTF-8 text)") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" line {mark.line + 1}" if mark else ""
        raise ConfigError(f"{path}:{where} is not valid YAML") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: top level must be a mapping of sections")
    return data


TYPE_ERRORS = {
    "tuple_type", "list_type", "dict_type", "model_type", "model_attributes_type",
    "float_type", "float_parsing", "int_type", "int_parsing", "int_from_float", "bool_type",
    "bool_parsing", "string_type", "literal_error", "path_type", "too_short", "too_long",
}  # fmt: skip  # pydantic's errors of a value of the wrong kind (pydantic_core ErrorType)
PLURALS = {"a number": "numbers", "a whole number": "whole numbers", "a string": "strings"}


def _unwrap(tp: Any) -> Any:
    """`tp` without its Annotated constraints and its `| None`."""
    while True:
        if get_origin(tp) is Annotated:
            tp = get_args(tp)[0]
        elif get_origin(tp) in (Union, UnionType):
            rest = [a for a in get_args(tp) if a is not type(None)]
            if len(rest) != 1:
                return tp
            tp = rest[0]
        else:
            return tp


def _type_at(model: type[BaseModel], loc: tuple[str | int, ...]) -> Any:
    """The type the field at `loc` of `model` takes (None: it cannot be told)."""
    tp: Any = model
    for part in loc:
        tp = _unwrap(tp)
        origin, args = get_origin(tp), get_args(tp)
        if isinstance(tp, type) and issubclass(tp, BaseModel):
            field = tp.model_fields.get(str(part))
            if field is None:
                return None
            tp = field.annotation
        elif origin is tuple and isinstance(part, int):
            if args[-1:] == (Ellipsis,):
                tp = args[0]
            elif part < len(args):
                tp = args[part]
            else:
                return None
        elif origin is list and isinstance(part, int):
            tp = args[0]
        elif origin is dict:
            tp = args[1]
        else:
            return None
    return _unwrap(tp)


def _expected(tp: Any) -> str | None:
    """What a value of type `tp` is, in a config's words (None: no words for it)."""
    origin, args = get_origin(tp), get_args(tp)
    if origin is Literal:
        return "one of " + ", ".join(str(a) for a in args)
    if origin is tuple and args[-1:] != (Ellipsis,):
        kinds = {_expected(_unwrap(a)) for a in args}
        each = PLURALS.get(kinds.pop(), "values") if len(kinds) == 1 else "values"
        return f"a list of {len(args)} {each}"
    if origin in (tuple, list):
        return "a list"
    words = {bool: "true or false", int: "a whole number", float: "a number", str: "a string",
             Path: "a path", dict: "a mapping"}  # fmt: skip
    if origin is dict or (isinstance(tp, type) and issubclass(tp, BaseModel)):
        return "a mapping"
    return words.get(tp)


def _shown(value: Any) -> str:
    """A value as the config wrote it, cut short: 3, 'abc', [1, 2, 3], true, null."""
    text = repr(value) if isinstance(value, str) else json.dumps(value, default=str)
    return text if len(text) <= 40 else text[:37] + "..."


def describe(err: ValidationError, model: type[BaseModel], prefix: tuple[str, ...] = (),
             note: str = "") -> str:  # fmt: skip
    """The first of `err`'s errors (from validating `model`) as one line in the config's
    words (then `note`), its place in the config as `prefix` then its location:
    `run.duraton_s: unknown key (did you mean duration_s?)`,
    `controllers.ipd.kp: expected a list of 2 numbers, got 3`; pydantic's own text where
    the model's types give no better."""
    first = err.errors()[0]
    loc = tuple(p for p in first["loc"] if not str(p).startswith("function-after"))
    where = ".".join(str(p) for p in (*prefix, *loc))
    msg = first["msg"].removeprefix("Value error, ")  # a validator's own message
    kind, tp = first["type"], _type_at(model, loc)
    wanted = _expected(tp) if kind in TYPE_ERRORS else None
    fixed = get_origin(tp) is tuple and get_args(tp)[-1:] != (Ellipsis,)
    if kind == "extra_forbidden":
        parent = _type_at(model, loc[:-1])
        known = [k for k in getattr(parent, "model_fields", ()) if k != "source_dir"]
        near = difflib.get_close_matches(str(loc[-1]), known, n=3)
        hint = f"did you mean {' or '.join(near)}?" if near else f"known: {', '.join(known)}"
        msg = f"unknown key ({hint})" if known else "unknown key"
    elif wanted is not None and (kind not in ("too_short", "too_long") or fixed):
        msg = f"expected {wanted}, got {_shown(first['input'])}"
    more = len(err.errors()) - 1
    suffix = f" (and {more} more)" if more else ""
    return f"{where}: {msg}{note}{suffix}" if where else f"{msg}{note}{suffix}"


PATH_KEYS = (
    ("controllers", "ipd_mfdc", "weights"), ("telemetry", "config_file"), ("estop", "ca"),
    ("estop", "operators"),
)  # fmt: skip


def _anchor_paths(data: dict[str, Any], folder: Path) -> dict[str, Any]:
    """Relative paths in a config file made absolute against that file's folder, so a
    path keeps meaning what it meant where it was written, whatever is merged over it."""
    for keys in PATH_KEYS:
        node = data
        for k in keys[:-1]:
            node = node.get(k) if isinstance(node, dict) else None
        if not isinstance(node, dict):
            continue
        value = node.get(keys[-1])
        if isinstance(value, str):
            node[keys[-1]] = _anchored(value, folder)
        elif isinstance(value, list):
            node[keys[-1]] = [_anchored(v, folder) if isinstance(v, str) else v for v in value]
    return data


def _anchored(path: str, folder: Path) -> str:
    p = Path(path)
    return str(p if p.is_absolute() else folder / p)


def load_config(path: Path | None = None, overrides: dict[str, Any] | None = None) -> Config:
    """The default config, with the file at `path` and then `overrides` merged over it.
    A relative `path` that names no file here but one of the shipped configs
    (`rates/1khz.yaml`) is that one."""
    data = _anchor_paths(read_yaml(DEFAULT_CONFIG), CONFIG_DIR)
    source_dir = CONFIG_DIR
    if path is not None and not path.is_absolute() and not path.exists():
        shipped = CONFIG_DIR / path
        path = shipped if shipped.is_file() else path
    if path is not None:
        data = merge(data, _anchor_paths(read_yaml(path), path.resolve().parent))
        source_dir = path.resolve().parent
    if overrides:
        data = merge(data, overrides)
    return validate_config(data, source_dir, path)


@cache
def params_models() -> dict[str, type[BaseModel]]:
    """The `Params` model of each installed controller that declares one, by its section
    name (entry-point group heli_hil.controllers, heli_hil.plugins; the shipped five
    register there too); a plug-in that does not load is left to its build to report."""
    from heli_hil.plugins import registered  # plugins -> errors only: no cycle

    models = {}
    for name, ep in registered("heli_hil.controllers").items():
        try:
            cls = ep.load()
        except Exception:
            continue
        model = getattr(cls, "Params", None)
        if isinstance(model, type) and issubclass(model, BaseModel):
            models[getattr(cls, "name", name)] = model
    return models


def _controllers(data: dict[str, Any]) -> dict[str, Any]:
    """`data` with each installed controller's section validated by its model; a
    ValidationError's locations start at the section (controllers.<name>...)."""
    sections = data.get("controllers")
    if not isinstance(sections, dict):
        return data
    out = dict(sections)
    for name, model in params_models().items():
        raw = sections.get(name)
        if raw is None or isinstance(raw, model):
            continue
        if isinstance(raw, BaseModel):
            raw = raw.model_dump()
        try:
            out[name] = model.model_validate(raw)
        except ValidationError as exc:
            raise ConfigError(describe(exc, model, ("controllers", name))) from None
    return {**data, "controllers": out}


def validate_config(data: dict[str, Any], source_dir: Path, origin: Path | None = None) -> Config:
    """A Config from a complete mapping, or a ConfigError naming the first bad field."""
    where = f"{origin}: " if origin else ""
    try:
        return Config.model_validate({**_controllers(data), "source_dir": source_dir})
    except ValidationError as exc:
        raise ConfigError(f"config {where}{describe(exc, Config)}") from None
    except ConfigError as exc:
        raise ConfigError(f"config {where}{exc}") from None
