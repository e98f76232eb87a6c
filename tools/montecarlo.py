"""`heli-experiment montecarlo` (docs/campaigns.md): every controller flies the same
draws of the plant's uncertainty (a paired design), offline, through the contract, the
clamps and the service's health checks; one row per (draw, controller) goes to
DIR/draws.csv as it is flown, so an interrupted campaign keeps its rows and `--resume`
flies only what is missing. The rows depend on (seed, draw, controller) alone: the same
whatever the number of jobs."""

from __future__ import annotations

import csv
import json
import math
import signal
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from heli_hil.config import Config, ConfigError
from heli_hil.contract import ControllerFault
from heli_hil.controllers.registry import controller_class
from heli_hil.supervision import HealthFault
from heli_hil.tools.experiment import reference_of
from heli_hil.tools.report import TRACKING
from heli_hil.tools.simulate import simulate
from heli_hil.tools.uncertainty import Draw, draw, point

FORMAT = "heli_hil.montecarlo/1"
ROWS, FAULT_ROWS, CAMPAIGN = "draws.csv", "faults.csv", "campaign.json"
STOP_MARGIN_RAD = math.radians(0.5)  # the true pitch this close to a stop: it hit one
RESULTS = ("j_iae_rad", "peak_e_theta_rad", "peak_e_psi_rad", "peak_u_theta_v", "peak_u_psi_v")


@dataclass(frozen=True)
class Campaign:
    """What a campaign flies: controllers (--controller specs, by their names), the
    reference, the draws (or one named point) and how runs start."""

    specs: dict[str, str]  # controller name -> spec
    reference: str
    seed: int
    draws: int
    point: str | None  # fly this named scenario instead of draws
    faults: bool = False  # inject every fault kind into every draw (tools.fault_draws)

    def identity(self, cfg: Config) -> dict[str, Any]:
        """What must match for --resume to continue a campaign (all but `draws`)."""
        e = cfg.experiment
        return {
            "format": FORMAT, "controllers": self.specs, "reference": self.reference,
            "seed": self.seed, "point": self.point, "faults": self.faults,
            "uncertainty": cfg.montecarlo.model_dump(mode="json")["uncertainty"],
            "duration_s": cfg.run.duration_s, "period_s": cfg.run.period_s,
            "substeps": cfg.run.substeps, "start": e.start, "settle_s": e.settle_s,
            "direction": e.direction,
        }  # fmt: skip

    def jobs(self) -> list[tuple[int | str, str]]:
        """(draw, controller name) pairs, draw by draw (each draw's controllers together)."""
        indices: list[int | str] = [self.point] if self.point else list(range(self.draws))
        return [(i, name) for i in indices for name in self.specs]


def campaign(specs: Sequence[str], reference: str, seed: int, draws: int,
             point_name: str | None, faults: bool = False) -> Campaign:  # fmt: skip
    """The campaign of these --controller specs; names must not clash."""
    by_name: dict[str, str] = {}
    for spec in specs:
        name = controller_class(spec).name
        if name in by_name:
            raise ConfigError(f"--controller: {spec} and {by_name[name]} are both '{name}'")
        by_name[name] = spec
    if draws < 1:
        raise ConfigError("--draws must be at least 1")
    if faults and point_name is not None:
        raise ConfigError("--faults flies draws: drop --point")
    if faults and reference != "circle":
        raise ConfigError("--faults flies the circle (as heli-experiment faults does)")
    return Campaign(by_name, reference, seed, draws, point_name, faults)


class Flyer:
    """Flies one (draw, controller) and makes its row: a picklable callable for the pool."""

    def __init__(self, cfg: Config, c: Campaign):
        self.cfg, self.c = cfg, c

    def plant(self, index: int | str) -> Draw:
        if isinstance(index, str):
            return point(self.cfg, index)
        return draw(self.cfg, self.c.seed, index)

    def __call__(self, job: tuple[int | str, str]) -> dict[str, Any]:
        index, name = job
        cfg, d = self.cfg, self.plant(index)
        on_ref = cfg.experiment.start == "reference" and self.c.reference in TRACKING
        row: dict[str, Any] = {"draw": index, "controller": name, "seed": d.seed,
                               **d.columns(cfg.rig.params)}  # fmt: skip
        try:
            res = simulate(
                cfg.with_scenario("draw", d.scenario), self.c.specs[name],
                reference_of(cfg, self.c.reference), "draw", seed=d.seed,
                settle_s=cfg.experiment.settle_s if on_ref else 0.0, supervise=True,
            )  # fmt: skip
        except HealthFault as exc:
            return row | dict.fromkeys(RESULTS, math.inf) | {"end": f"tripped {exc.check}"}
        except ControllerFault:
            return row | dict.fromkeys(RESULTS, math.inf) | {"end": "controller fault"}
        e_th, e_ps = res.errors()
        data = res.data
        lo, hi = cfg.rig.si("pitch_stops_deg")
        th = data["theta"]
        stop = bool(np.any(th <= lo + STOP_MARGIN_RAD) or np.any(th >= hi - STOP_MARGIN_RAD))
        return row | {
            "j_iae_rad": res.j_iae(),
            "peak_e_theta_rad": float(np.max(np.abs(e_th))),
            "peak_e_psi_rad": float(np.max(np.abs(e_ps))),
            "peak_u_theta_v": float(np.max(np.abs(data["u_theta"]))),
            "peak_u_psi_v": float(np.max(np.abs(data["u_psi"]))),
            "end": "stop" if stop else "tracked",
        }


def read_rows(path: Path) -> list[dict[str, Any]]:
    """The rows of a draws.csv, numbers as floats; a last line cut short (a campaign
    killed mid-write) is dropped."""
    if not path.exists():
        return []
    text = path.read_text()
    if text and not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]
    rows = []
    for r in csv.DictReader(text.splitlines()):
        out: dict[str, Any] = {}
        for k, v in r.items():
            if k in ("controller", "end", "fault"):
                out[k] = v
            elif k == "draw":
                out[k] = int(v) if v.lstrip("-").isdigit() else v
            else:
                out[k] = float(v)
        rows.append(out)
    return rows


def rows_path(out: Path, c: Campaign) -> Path:
    return out / (FAULT_ROWS if c.faults else ROWS)


def prepare(out: Path, cfg: Config, c: Campaign, resume: bool) -> list[dict[str, Any]]:
    """The rows already flown (with --resume), after checking that DIR holds this
    campaign; a fresh campaign refuses a DIR that holds one."""
    ident_path, rows = out / CAMPAIGN, rows_path(out, c)
    ident = c.identity(cfg)
    if ident_path.exists():
        if not resume:
            raise ConfigError(
                f"{out} holds a campaign already: add --resume, or give another --out"
            )
        try:
            old = json.loads(ident_path.read_text())
        except ValueError:
            raise ConfigError(f"{ident_path} is not a campaign file") from None
        diff = [k for k in ident if old.get(k) != ident[k]]
        if diff:
            raise ConfigError(f"--resume: {out} holds another campaign ({', '.join(diff)} differ)")
        return read_rows(rows)
    if resume:
        raise ConfigError(f"--resume: {out} holds no campaign")
    ident_path.write_text(json.dumps(ident, indent=2) + "\n")
    return []


ENGINES = ("local", "ray")


def check_engine(engine: str, address: str | None) -> None:
    """A ConfigError before anything is flown or written when `engine` cannot run."""
    if engine != "ray":
        if address is not None:
            raise ConfigError("--ray-address is for --engine ray")
        return
    try:
        import ray  # noqa: F401
    except ImportError:
        raise ConfigError(
            "--engine ray needs Ray: pip install 'heli-hil[ray]' (docs/campaigns.md)"
        ) from None
    if address is None:
        raise ConfigError("--engine ray needs --ray-address HOST:PORT (ray start --head prints it)")


Job = tuple[Any, ...]


def fly(flyer: Callable[[Job], dict[str, Any]], todo: Sequence[Job], jobs: int,
        on_row: Callable[[dict[str, Any]], None], engine: str = "local",
        ray_address: str | None = None) -> None:  # fmt: skip
    """Fly `todo` with `flyer` (Flyer, or fault_draws.FaultFlyer) and call `on_row` with
    each row, in job order: `jobs` at a time on a local process pool, or as tasks of the
    Ray cluster at `ray_address`. A flight is 0.3-0.7 s, so each goes out as a task of
    its own: well above the tens of milliseconds a task needs to be worth sending."""
    rows: Iterator[dict[str, Any]]
    if engine == "ray":
        rows = _on_ray(flyer, todo, ray_address)
    elif jobs <= 1 or len(todo) <= 1:
        rows = (flyer(job) for job in todo)
    else:
        pool = get_context("fork").Pool(min(jobs, len(todo)), initializer=_worker_signals)
        try:
            for row in pool.imap(flyer, todo, chunksize=1):
                on_row(row)
        finally:
            pool.terminate()
        return
    for row in rows:
        on_row(row)


def _worker_signals() -> None:
    """A pool worker leaves Ctrl-C to the driver (which keeps the rows and ends the pool)
    and dies quietly when the pool is terminated."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _on_ray(flyer: Callable[[Job], dict[str, Any]], todo: Sequence[Job],
            address: str | None) -> Iterator[dict[str, Any]]:  # fmt: skip
    """The rows of `todo` flown as tasks on a Ray cluster (the optional extra
    heli_hil[ray]; docs/campaigns.md), in job order."""
    check_engine("ray", address)
    import ray

    try:
        ray.init(address=address, log_to_driver=False, logging_level="ERROR")
    except Exception as exc:  # Ray raises ConnectionError, AuthenticationError, ...
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ConfigError(
            f"--ray-address {address}: cannot join the Ray cluster: {first}"
        ) from None
    try:
        task = ray.remote(_fly_one)
        ref = ray.put(flyer)
        pending = [task.remote(ref, job) for job in todo]
        for p in pending:
            yield ray.get(p)
    finally:
        ray.shutdown()


def _fly_one(flyer: Callable[[Job], dict[str, Any]], job: Job) -> dict[str, Any]:
    """One flight on a Ray worker."""
    return flyer(job)


class RowWriter:
    """Appends rows to draws.csv, flushed one by one (an interrupted campaign keeps them)."""

    def __init__(self, path: Path):
        self._new = not path.exists() or path.stat().st_size == 0
        self._fh = path.open("a", newline="")
        self._w: csv.DictWriter | None = None

    def add(self, row: dict[str, Any]) -> None:
        if self._w is None:
            self._w = csv.DictWriter(self._fh, fieldnames=list(row), lineterminator="\n")
            if self._new:
                self._w.writeheader()
        self._w.writerow({k: repr(float(v)) if isinstance(v, float) else v for k, v in row.items()})
        self._fh.flush()

    def close(self) -> None:
        self._fh.close()
