"""The interface every controller implements (the five shipped ones and a user's own,
docs/controllers.md) and what it may read of the config: the core's own types, which
the loop (heli_hil.loop), the contract (heli_hil.contract) and the log know controllers
by. heli_hil.controllers re-exports them beside the shipped controllers.

A controller maps measured angles, time, reference and the voltages applied in the
previous period to two motor voltages. It knows nothing of buses, clamps or telemetry:
the caller holds the output to the contract (heli_hil.contract), clamps it
(heli_hil.safety) and feeds back what was applied.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, TypeVar

from pydantic import BaseModel, ValidationError

from heli_hil.config import ConfigError, FilterConfig, describe
from heli_hil.model import HeliParams
from heli_hil.references import RefSample

if TYPE_CHECKING:
    from heli_hil.config import Config

Pair = tuple[float, float]
M = TypeVar("M", bound=BaseModel)


@dataclass(frozen=True)
class ControllerContext:
    """What a controller may know of the run when it is built: its own parameters
    (`controllers.<name>` of the config), the control period, the nominal model of
    Table 1, the derivative filter of eq. (6), the clamps, and config-relative paths."""

    name: str  # the controller's config section: controllers.<name>
    period_s: float
    plant: HeliParams  # Table 1, nominal: what a model-based controller may assume
    derivative_filter: FilterConfig  # eq. (6)
    max_motor_volts: Pair  # the clamps below every controller (pitch, yaw), V
    config: Config

    @classmethod
    def of(cls, name: str, cfg: Config) -> ControllerContext:
        return cls(name, cfg.run.period_s, cfg.rig.params.to_params(), cfg.derivative_filter,
                   cfg.safety.max_motor_volts, cfg)  # fmt: skip

    def params(self, model: type[M], section: str | None = None) -> M:
        """The section `controllers.<section>` (default: this controller's own) validated
        by the pydantic `model`; a bad or missing key is a ConfigError naming it. A model
        whose fields all have defaults needs no section."""
        key = section or self.name
        raw: Any = self.config.controllers.section(key)
        if isinstance(raw, model):
            return raw
        if isinstance(raw, BaseModel):
            raw = raw.model_dump()
        try:
            return model.model_validate({} if raw is None else raw)
        except ValidationError as exc:
            none = f" (the config has no section controllers.{key})" if raw is None else ""
            raise ConfigError(describe(exc, model, ("controllers", key), none)) from None

    def resolve(self, path: str | Path) -> Path:
        """A path from the config, relative to the folder of the file that named it."""
        return self.config.resolve(Path(path))


class Controller(ABC):
    """An attitude controller for (theta, psi) producing (V_theta, V_psi)
    (docs/controllers.md): `step` once a period, `reset` before a flight, `internals`
    for the log and telemetry."""

    name: str  # its name in logs and telemetry, and its config section controllers.<name>
    # its step takes arrays over N draws as well as numbers, elementwise (docs/campaigns.md)
    batchable: ClassVar[bool] = False
    # the model of its section controllers.<name> (heli_hil.config.ControllerParams): an
    # installed controller's is validated when the config is loaded (None: at its build)
    Params: ClassVar[type[BaseModel] | None] = None

    @classmethod
    def from_config(cls, ctx: ControllerContext) -> Controller:
        """The controller for a run, built from the config (`ctx.params(...)` validates
        its section). The default calls `cls(ctx)`; the shipped ones override it."""
        return cls(ctx)  # type: ignore[call-arg]

    @abstractmethod
    def reset(self) -> None:
        """Forget all internal state (filters, integrals, previous inputs)."""

    @abstractmethod
    def step(self, t: float, y: Pair, ref: RefSample, u_prev: Pair) -> Pair:
        """Motor voltages for period k from measured y(k) (rad) at time t, the reference
        and the voltages actually applied in period k-1."""

    def internals(self) -> dict[str, float]:
        """Named internal signals of the last step (for logs and telemetry)."""
        return {}

    def source(self) -> str | None:
        """Where its parameters came from, when not the config alone (a learned weights
        file): the run's summary names it. None by default."""
        return None
