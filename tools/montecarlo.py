"""`heli-experiment montecarlo` (docs/campaigns.md): every controller flies the same
draws of the plant's uncertainty (a paired design), offline, in batches of draws at once
through the service's cycle (the contract, the guard, and with --healthy every health
check); the rows of each task go to DIR/draws.csv as it ends, so an interrupted campaign
keeps its rows and `--resume` flies only what is missing. The rows depend on (seed,
draw, controller) alone: the same whatever the batch size, the jobs or the engine."""

from __future__ import annotations

import csv
import importlib.util
import io
import json
import math
import os
import secrets
import shutil
import signal
import socket
import sys
import tempfile
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from heli_hil.config import Config, ConfigError
from heli_hil.console import output_dir
from heli_hil.contract import ControllerFault
from heli_hil.controllers.registry import controller_class
from heli_hil.references import TRACKING, reference_of
from heli_hil.supervision import HealthFault
from heli_hil.tools.devclient import die_with_parent
from heli_hil.tools.simulate import (
    BASE_COLUMNS,
    BatchResult,
    SimResult,
    simulate,
    simulate_batch,
)
from heli_hil.tools.uncertainty import Draw, draw, point

FORMAT = "heli_hil.montecarlo/2"  # 2: batches, --healthy, the delay and offset columns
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
    healthy: bool = False  # every flight through the health checks (one by one)

    def identity(self, cfg: Config) -> dict[str, Any]:
        """What must match for --resume to continue a campaign (all but `draws`)."""
        e = cfg.experiment
        return {
            "format": FORMAT, "controllers": self.specs, "reference": self.reference,
            "seed": self.seed, "point": self.point, "faults": self.faults,
            "healthy": self.healthy,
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
             point_name: str | None, faults: bool = False, healthy: bool = False,
             ) -> Campaign:  # fmt: skip
    """The campaign of these --controller specs; names must not clash."""
    by_name: dict[str, str] = {}
    for spec in specs:
        name = controller_class(spec).name
        if name in by_name:
            raise ConfigError(f"--controller: {spec} and {by_name[name]} are both '{name}'")
        by_name[name] = spec
    if draws < 1:
        raise ConfigError("--draws must be at least 1")
    if faults and healthy:
        raise ConfigError("--faults and --healthy: choose one (--faults flies no healthy plant)")
    if faults and point_name is not None:
        raise ConfigError("--faults flies draws: drop --point")
    if faults and reference != "circle":
        raise ConfigError("--faults flies the circle (as heli-experiment faults does)")
    return Campaign(by_name, reference, seed, draws, point_name, faults, healthy)


Task = tuple[str, tuple[Any, ...]]  # (controller name, the draws it flies at once)
TASK_BYTES = 1 << 30  # a task's time series stay under this (each draw's until it ends)
# A batch of a few draws costs about 0.1 ms a period (the compiled kernels' calls and the
# controllers' numpy operations), a flight alone 35-55 us a period: a task of fewer draws
# than this flies them one by one, and a process that flies no batch imports no numba
# (docs/campaigns.md).
BATCH_FROM = 2


def batch_size(cfg: Config, batch: int) -> int:
    """`batch`, or fewer draws a task where their time series would pass TASK_BYTES
    (long runs): the rows are the same for any batch size."""
    periods = (cfg.run.duration_s + cfg.experiment.settle_s) / cfg.run.period_s + 1
    per_draw = 8 * len(BASE_COLUMNS) * periods  # float64, every column (some are shared)
    return max(1, min(batch, int(TASK_BYTES // per_draw)))


def tasks(todo: Sequence[tuple[int | str, str]], batch: int) -> list[Task]:
    """The (draw, controller) pairs of `todo` as tasks of up to `batch` draws of one
    controller each, chunk by chunk of draws (each chunk's controllers together)."""
    names = list(dict.fromkeys(name for _, name in todo))
    by_name = {n: [i for i, name in todo if name == n] for n in names}
    longest = max((len(v) for v in by_name.values()), default=0)
    chunks = [(n, tuple(by_name[n][at : at + batch]))
              for at in range(0, longest, batch) for n in names]  # fmt: skip
    return [c for c in chunks if c[1]]


class Flyer:
    """Flies a task, one controller on some draws, and makes their rows: a picklable
    callable for the engines. A `batchable` controller flies BATCH_FROM draws or more at
    once (tools.simulate.simulate_batch); fewer, or a controller that is not batchable,
    fly one by one. The rows are the same either way (tests/test_batched.py). With
    `healthy` every flight has the health checks."""

    def __init__(self, cfg: Config, c: Campaign):
        self.cfg, self.c = cfg, c

    def plant(self, index: int | str) -> Draw:
        if isinstance(index, str):
            return point(self.cfg, index)
        return draw(self.cfg, self.c.seed, index)

    def __call__(self, task: Task) -> list[dict[str, Any]]:
        name, indices = task
        cfg, ds = self.cfg, [self.plant(i) for i in indices]
        spec = self.c.specs[name]
        if controller_class(spec).batchable and len(ds) >= BATCH_FROM:
            try:
                res = simulate_batch(cfg, spec, reference_of(cfg, self.c.reference),
                                     [d.scenario for d in ds], [d.seed for d in ds],
                                     settle_s=self._settle(), supervise=self.c.healthy,
                                     columns=ROW_COLUMNS)  # fmt: skip
            except ControllerFault:
                pass  # it raised on some draw: each flies alone, and the one that raised ends
            else:
                return [self._batch_row(name, d, res, j) for j, d in enumerate(ds)]
        return [self._fly_one(name, d) for d in ds]

    def _batch_row(self, name: str, d: Draw, res: BatchResult, j: int) -> dict[str, Any]:
        trip = res.tripped[j]
        if trip is not None:
            return self._row(name, d, None, f"tripped {trip.check}")
        run = res.run(j, columns=ROW_COLUMNS) if math.isnan(res.faulted_at[j]) else None
        return self._row(name, d, run)

    def _settle(self) -> float:
        on_ref = self.cfg.experiment.start == "reference" and self.c.reference in TRACKING
        return self.cfg.experiment.settle_s if on_ref else 0.0

    def _flight(self, name: str, d: Draw) -> SimResult:
        """Draw `d` flown alone (HealthFault, ControllerFault as they come)."""
        cfg = self.cfg
        return simulate(
            cfg.with_scenario("draw", d.scenario), self.c.specs[name],
            reference_of(cfg, self.c.reference), "draw", seed=d.seed,
            settle_s=self._settle(), supervise=self.c.healthy,
        )  # fmt: skip

    def _fly_one(self, name: str, d: Draw) -> dict[str, Any]:
        try:
            res = self._flight(name, d)
        except HealthFault as exc:
            return self._row(name, d, None, f"tripped {exc.check}")
        except ControllerFault:
            return self._row(name, d, None)
        return self._row(name, d, res)

    def fault_of(self, name: str, index: int | str) -> str | None:
        """What ends draw `index`'s flight alone as a controller fault, in its own words
        (the contract's: the exception, where and when); None where it flies."""
        try:
            self._flight(name, self.plant(index))
        except ControllerFault as exc:
            return str(exc)
        except HealthFault:
            return None
        return None

    def _row(self, name: str, d: Draw, res: SimResult | None,
             end: str = "controller fault") -> dict[str, Any]:  # fmt: skip
        """The row of draw `d`: its parameters and what `res` gave, or `end` with inf
        figures for a flight that ended early."""
        row: dict[str, Any] = {"draw": d.index, "controller": name, "seed": d.seed,
                               **d.columns(self.cfg.rig.params)}  # fmt: skip
        if res is None:
            return row | dict.fromkeys(RESULTS, math.inf) | {"end": end}
        e_th, e_ps = res.errors()
        data = res.data
        lo, hi = self.cfg.rig.si("pitch_stops_deg")
        th = data["theta_true"]
        stop = bool(np.any(th <= lo + STOP_MARGIN_RAD) or np.any(th >= hi - STOP_MARGIN_RAD))
        return row | {
            "j_iae_rad": res.j_iae(),
            "peak_e_theta_rad": float(np.max(np.abs(e_th))),
            "peak_e_psi_rad": float(np.max(np.abs(e_ps))),
            "peak_u_theta_v": float(np.max(np.abs(data["u_theta"]))),
            "peak_u_psi_v": float(np.max(np.abs(data["u_psi"]))),
            "end": "stop" if stop else "tracked",
        }


# what a row is made of (Flyer._row): a batch copies these of each draw, not every column
ROW_COLUMNS = ("t", "theta_true", "psi_true", "theta_ref", "psi_ref", "u_theta", "u_psi")


def complete(data: bytes) -> bytes:
    """`data` (a rows file) up to its last line end: a last line cut short by a kill
    mid-write is not a row."""
    return data[: data.rfind(b"\n") + 1]


def read_rows(path: Path) -> list[dict[str, Any]]:
    """The rows of a draws.csv (or faults.csv), numbers as floats; a last line cut short
    (a campaign killed mid-write) is dropped. A line that is not a row of the header's
    columns is a ConfigError naming it."""
    if not path.exists():
        return []
    lines = complete(path.read_bytes()).decode().splitlines()
    rows = []
    reader = csv.DictReader(lines)
    for n, r in enumerate(reader, start=2):
        if None in r or None in r.values():
            fields = len(reader.fieldnames or ())
            raise ConfigError(
                f"{path}: line {n} has not the {fields} fields of the header "
                "(rows merged, or a file edited by hand)"
            )
        out: dict[str, Any] = {}
        for k, v in r.items():
            if k in ("controller", "end", "fault"):
                out[k] = v
            elif k == "draw":
                out[k] = int(v) if v.lstrip("-").isdigit() else v
            else:
                try:
                    out[k] = float(v)
                except ValueError:
                    raise ConfigError(f"{path}: line {n}: {k} is '{v}', not a number") from None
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
    output_dir(out)  # before any flight: a folder that cannot be written loses nothing
    ident_path.write_text(json.dumps(ident, indent=2) + "\n")
    return []


ENGINES = ("local", "ray")


def check_engine(engine: str, address: str | None, local: bool = False) -> None:
    """A ConfigError before anything is flown or written when `engine` cannot run. With
    `local`, --engine ray without --ray-address is a Ray of this machine's alone
    (ray_cluster); without it, the address is needed. Ray is not imported here: a Ray
    of this machine's must be set up before it is (ray_cluster)."""
    if engine != "ray":
        if address is not None:
            raise ConfigError("--ray-address is for --engine ray")
        return
    if importlib.util.find_spec("ray") is None:
        raise ConfigError("--engine ray needs Ray: pip install 'heli-hil[ray]' (docs/campaigns.md)")
    if address is None and not local:
        raise ConfigError("--engine ray needs --ray-address HOST:PORT (ray start --head prints it)")


# A Ray of this machine's alone: no usage stats sent; every process on 127.0.0.1 (Ray's
# switch for a single-node Ray on the loopback, read as Ray is imported; without it Ray
# takes the default route's address, even for 127.0.0.1, and listens on every interface)
LOCAL_RAY_ENV = {"RAY_USAGE_STATS_ENABLED": "0", "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}


@contextmanager
def ray_cluster(address: str | None, cpus: int = 1,
                env: dict[str, str] | None = None) -> Iterator[None]:  # fmt: skip
    """Ray for the block: joined to the cluster at `address`, or (None) a Ray of this
    machine's started here and stopped at the end, of `cpus` CPUs, on 127.0.0.1, with
    no dashboard, its own auth token and session files in a temporary folder removed
    at the end. `env` is set for the block, in this process and the Ray it starts (and
    its workers, as their runtime_env). A cluster that cannot be joined is a
    ConfigError naming the address."""
    extra = {"RAY_USAGE_STATS_ENABLED": "0", **(env or {})}
    temp = None
    if address is not None:
        _answers(address)
    else:
        temp = Path(tempfile.mkdtemp(prefix="ray", dir="/tmp"))  # short: Ray's socket paths
        token = temp / "auth_token"
        token.write_text(secrets.token_hex(32))
        token.chmod(0o600)
        extra |= LOCAL_RAY_ENV | {"RAY_AUTH_TOKEN_PATH": str(token)}
    saved = {k: os.environ.get(k) for k in extra}
    os.environ.update(extra)
    try:
        import ray

        kwargs: dict[str, Any] = {"log_to_driver": False, "logging_level": "ERROR"}
        if env:
            kwargs["runtime_env"] = {"env_vars": env}
        if address is None:
            kwargs |= {"address": "local", "num_cpus": max(1, cpus), "include_dashboard": False,
                       "_node_ip_address": "127.0.0.1", "_temp_dir": str(temp)}  # fmt: skip
        else:
            kwargs["address"] = address
        try:
            ray.init(**kwargs)
        except Exception as exc:  # Ray raises ConnectionError, AuthenticationError, ...
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            where = f"--ray-address {address}: cannot join the Ray cluster" if address else (
                "cannot start a Ray on this machine")  # fmt: skip
            raise ConfigError(f"{where}: {first}") from None
        try:
            yield
        finally:
            ray.shutdown()
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        if temp is not None:
            shutil.rmtree(temp, ignore_errors=True)


def _answers(address: str) -> None:
    """A ConfigError naming HOST:PORT where nothing takes a connection there (Ray's own
    join retries without end)."""
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise ConfigError(f"--ray-address {address}: not HOST:PORT")
    try:
        socket.create_connection((host, int(port)), timeout=JOIN_TIMEOUT_S).close()
    except OSError as exc:
        why = exc.strerror or type(exc).__name__
        raise ConfigError(f"--ray-address {address}: cannot join the Ray cluster: {why}") from None


JOIN_TIMEOUT_S = 5.0  # a head that takes no connection in this long is not there
Job = tuple[Any, ...]
Rows = list[dict[str, Any]]


def fly(flyer: Callable[[Job], Rows], todo: Sequence[Job], jobs: int,
        on_rows: Callable[[Rows], None], engine: str = "local",
        ray_address: str | None = None) -> None:  # fmt: skip
    """Fly the tasks `todo` with `flyer` (Flyer, or fault_draws.FaultFlyer), which gives
    each task's rows, and call `on_rows` with them in task order: `jobs` at a time on a
    local process pool, or as tasks of the Ray cluster at `ray_address`. A task is one
    flight of 0.3-0.7 s, or a batch of draws of a second or more: well above the tens of
    milliseconds a task needs to be worth sending."""
    out: Iterator[Rows]
    if engine == "ray":
        out = _on_ray(flyer, todo, ray_address)
    elif jobs <= 1 or len(todo) <= 1:
        out = (flyer(job) for job in todo)
    else:
        pool = get_context("fork").Pool(min(jobs, len(todo)), initializer=_worker_signals)
        try:
            for rows in pool.imap(flyer, todo, chunksize=1):
                on_rows(rows)
        finally:
            pool.terminate()
        return
    for rows in out:
        on_rows(rows)


def _worker_signals() -> None:
    """A pool worker leaves Ctrl-C to the driver (which keeps the rows and ends the pool),
    dies quietly when the pool is terminated, and dies with the driver (kill -9 of the
    driver leaves no worker flying its batch on)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    die_with_parent()


def _on_ray(flyer: Callable[[Job], Rows], todo: Sequence[Job],
            address: str | None) -> Iterator[Rows]:  # fmt: skip
    """The rows of the tasks `todo` flown on a Ray cluster (the optional extra
    heli_hil[ray]; docs/campaigns.md), in task order: on the Ray this process has
    joined already (heli-experiment tune's), or on the one at `address` for these."""
    ray = sys.modules.get("ray")  # a Ray joined already is imported
    if ray is None or not ray.is_initialized():
        check_engine("ray", address)
        with ray_cluster(address):
            yield from _on_ray(flyer, todo, address)
        return
    task = ray.remote(_fly_task)
    ref = ray.put(flyer)
    pending = [task.remote(ref, job) for job in todo]
    for p in pending:
        yield ray.get(p)


def _fly_task(flyer: Callable[[Job], Rows], job: Job) -> Rows:
    """One task on a Ray worker."""
    return flyer(job)


class RowWriter:
    """Appends rows to draws.csv, each in one write (an interrupted campaign keeps every
    row it wrote whole). A last line cut short (a kill mid-write) is cut off the file
    first, so that no row is appended onto it: `dropped` says whether one was, and that
    row is among those still to fly (read_rows drops it too)."""

    def __init__(self, path: Path):
        data = path.read_bytes() if path.exists() else b""
        kept = complete(data)
        self.dropped = len(kept) < len(data)
        if self.dropped:
            os.truncate(path, len(kept))
        self._new = not kept
        self._fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)
        self._fields: list[str] | None = None

    def add(self, row: dict[str, Any]) -> None:
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=self._fields or list(row), lineterminator="\n")
        if self._fields is None:
            self._fields = list(row)
            if self._new:
                w.writeheader()
        w.writerow({k: repr(float(v)) if isinstance(v, float) else v for k, v in row.items()})
        line = buf.getvalue().encode()
        while line:  # one write, but for a short one (a full disk)
            line = line[os.write(self._fd, line) :]

    def close(self) -> None:
        os.close(self._fd)
