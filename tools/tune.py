"""`heli-experiment tune`: a controller's tunables searched by Optuna for a statistic of
J_IAE over Monte Carlo draws, validated on fresh draws (docs/identify-and-tune.md).

Each trial flies the controller with the trial's values on the same `draws` plants
(campaign seed `seed`: a paired design, as a campaign's), through tools.montecarlo's
Flyer and engines. The study lives in DIR/study.journal (Optuna's journal storage; its
sqlite storage cost 16 ms a commit here, 0.2 s a trial), so an
interrupted search keeps its trials and `--resume` goes on. The validation flies the
shipped and the tuned values on `draws` other plants (seed `seed` + VALIDATION_OFFSET),
never the ones tuned on.
"""

from __future__ import annotations

import copy
import gc
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from heli_hil.config import Config, ConfigError
from heli_hil.controllers.registry import controller_class
from heli_hil.tools import montecarlo as mc
from heli_hil.tools.uncertainty import Draw

OBJECTIVES = ("median", "p95", "cvar95")
SAMPLERS = ("tpe", "cmaes")
VALIDATION_OFFSET = 1_000_003  # the validation's campaign seed: never the tuning's
FAILED = 1e3  # rad: a flight that ended early (inf) scores this in the search
STUDY = "study.journal"  # Optuna's journal storage: an append-only file, no fsync a write


def statistic(j: np.ndarray, objective: str) -> float:
    """J_IAE's median, p95 or CVaR95 (the mean of the worst 5 %), inf for a flight that
    ended early."""
    j = np.sort(np.asarray(j, dtype=float))
    if objective == "median":
        return float(np.median(j))
    if objective == "p95":
        return float(np.percentile(j, 95))
    worst = j[math.floor(0.95 * len(j)) :]
    return float(np.mean(worst))


def tunables(spec: str) -> dict[str, tuple[float, float]]:
    """The tunables the controller's Params declare, or a ConfigError saying it has none."""
    cls = controller_class(spec)
    model = getattr(cls, "Params", None)
    found = dict(getattr(model, "tunables", {}) or {})
    if not found:
        raise ConfigError(
            f"controller {spec} declares no tunables (its Params.tunables; docs/controllers.md)"
        )
    for path, (lo, hi) in found.items():
        if not lo < hi:
            raise ConfigError(f"{cls.__name__}.Params.tunables {path}: low {lo} is not below {hi}")
    return found


def with_values(cfg: Config, name: str, values: dict[str, float]) -> Config:
    """`cfg` with controllers.<name> set at the paths of `values` (`kp.0`)."""
    raw = cfg.controllers.section(name)
    section: Any = _lists(
        copy.deepcopy(raw.model_dump() if hasattr(raw, "model_dump") else raw or {})
    )
    for path, v in values.items():
        *parents, leaf = path.split(".")
        node = section
        for p in parents:
            node = node[int(p)] if isinstance(node, list | tuple) else node[p]
        node[int(leaf) if isinstance(node, list) else leaf] = float(v)
    return cfg.updated({"controllers": {name: section}})


def _lists(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _lists(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_lists(v) for v in x]
    return x


def current(cfg: Config, name: str, paths: list[str]) -> dict[str, float]:
    """The config's values at the tunables' paths: the shipped (or given) ones."""
    raw = cfg.controllers.section(name)
    section: Any = raw.model_dump() if hasattr(raw, "model_dump") else raw or {}
    out = {}
    for path in paths:
        node = section
        for p in path.split("."):
            node = node[int(p)] if isinstance(node, list | tuple) else node[p]
        out[path] = float(node)
    return out


@dataclass
class Job:
    """What a tuning flies: the controller, its reference, the draws and the engine."""

    spec: str
    reference: str
    draws: int
    seed: int
    jobs: int = 1
    engine: str = "local"
    ray_address: str | None = None
    _draws: dict[tuple[int, int], Draw] = field(default_factory=dict, repr=False)

    def j_iae(self, cfg: Config, seed: int) -> np.ndarray:
        """J_IAE (rad) of the controller of `cfg` on `draws` plants of campaign `seed`."""
        c = mc.campaign([self.spec], self.reference, seed, self.draws, None)
        name = next(iter(c.specs))
        rows: list[dict[str, Any]] = []
        # a flight's GcHold (heli_hil.rt) collects every generation first; freezing what
        # this process holds (Optuna's study, the imports: a big heap) leaves it only the
        # new objects to scan, 0.16 s a flight less here. GcHold unfreezes at its end.
        gc.freeze()
        work = mc.tasks([(i, name) for i in range(self.draws)], mc.batch_size(cfg, mc_batch()))
        flyer = _SameDraws(cfg, c, self._draws)
        mc.fly(flyer, work, self.jobs, rows.extend, self.engine, self.ray_address)
        return np.array([r["j_iae_rad"] for r in sorted(rows, key=lambda r: r["draw"])])


class _SameDraws(mc.Flyer):
    """The campaign's flyer, its draws made once for every trial: a trial changes the
    controller's values, never the plants (montecarlo.uncertainty and the seed)."""

    def __init__(self, cfg: Config, c: mc.Campaign, memo: dict[tuple[int, int], Draw]):
        super().__init__(cfg, c)
        self.memo = memo

    def plant(self, index: int | str) -> Draw:
        if isinstance(index, str):
            return super().plant(index)
        key = (self.c.seed, index)
        if key not in self.memo:
            self.memo[key] = super().plant(index)
        return self.memo[key]


def mc_batch() -> int:
    from heli_hil.tools.experiment import BATCH

    return BATCH


def study(out: Path, resume: bool, sampler: str, seed: int) -> Any:
    """The Optuna study in DIR/study.journal: new (a DIR that holds one is refused without
    --resume), or the one there with --resume."""
    import optuna

    db = out / STUDY
    if db.exists() and not resume:
        raise ConfigError(f"{out} holds a tuning already: add --resume, or give another --out")
    if resume and not db.exists():
        raise ConfigError(f"--resume: {out} holds no tuning ({STUDY})")
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    smp = (optuna.samplers.CmaEsSampler(seed=seed) if sampler == "cmaes"
           else optuna.samplers.TPESampler(seed=seed))  # fmt: skip
    storage = journal(db)
    return optuna.create_study(study_name="tune", storage=storage, sampler=smp,
                               direction="minimize", load_if_exists=resume)  # fmt: skip


def journal(path: Path) -> Any:
    """Optuna's journal storage in the file `path`."""
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    return JournalStorage(JournalFileBackend(str(path)))


class Stop:
    """Ctrl-C (SIGINT, SIGTERM) during a search: while a trial flies, it ends the flight at
    once (heli_hil.contract.interrupt: Optuna records the trial as failed); between
    flights, while Optuna writes its storage, it waits for the trial to be written and
    stops the search there, so the study file is never cut mid-write."""

    def __init__(self) -> None:
        self.flying = False
        self.asked = False

    def handler(self, signum: int, frame: object) -> None:
        self.asked = True
        if self.flying:
            from heli_hil.contract import interrupt

            interrupt(signum, frame)

    def after_trial(self, st: Any, trial: Any) -> None:
        """An Optuna callback: stop the study after the trial Ctrl-C came in."""
        if self.asked:
            st.stop()


def search(cfg: Config, job: Job, objective: str, trials: int, st: Any,
           on_trial: Callable[[int, float], None] | None = None,
           stop: Stop | None = None) -> None:  # fmt: skip
    """Run trials until the study has `trials` complete ones; the first is the config's
    own values (the baseline every trial is compared with). With `stop`, Ctrl-C ends
    the search after the trial it came in (Stop)."""
    import optuna

    name = controller_class(job.spec).name
    bounds = tunables(job.spec)
    done = [t for t in st.trials if t.state == optuna.trial.TrialState.COMPLETE]
    if not st.trials:
        start = current(cfg, name, list(bounds))
        st.enqueue_trial({k: min(max(v, bounds[k][0]), bounds[k][1]) for k, v in start.items()})
    stop = stop or Stop()

    def evaluate(trial: optuna.Trial) -> float:
        values = {p: trial.suggest_float(p, lo, hi, log=lo > 0 or hi < 0)
                  for p, (lo, hi) in bounds.items()}  # fmt: skip
        try:
            tried = with_values(cfg, name, values)
        except ConfigError:
            return FAILED  # values the Params refuse (a validator's bound)
        stop.flying = True
        try:
            j = job.j_iae(tried, job.seed)
        finally:
            stop.flying = False
        value = statistic(np.where(np.isfinite(j), j, FAILED), objective)
        if on_trial is not None:
            on_trial(trial.number, value)
        return value

    left = trials - len(done)
    if left > 0:
        st.optimize(evaluate, n_trials=left, catch=(), callbacks=[stop.after_trial])
