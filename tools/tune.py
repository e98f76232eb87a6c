"""`heli-experiment tune`: a controller's tunables searched by Optuna for a statistic of
J_IAE over Monte Carlo draws, validated on fresh draws (docs/identify-and-tune.md).

Each trial flies the controller with the trial's values on the same `draws` plants
(campaign seed `seed`: a paired design, as a campaign's), through tools.montecarlo's
Flyer. The study lives in DIR/study.journal (Optuna's journal storage; its sqlite
storage cost 16 ms a commit here, 0.2 s a trial), so an interrupted search keeps its
trials and `--resume` goes on. The search runs here (`search`: Optuna, each trial's
draws on local processes) or through Ray Tune (`search_on_ray`: its OptunaSearch on
the same study, trials at once on a Ray). The validation flies the shipped and the
tuned values on `draws` other plants (seed `seed` + VALIDATION_OFFSET), never the
ones tuned on.
"""

from __future__ import annotations

import copy
import gc
import json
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


AT_BOUND = 0.02  # of a tunable's range: a best value this near a bound is said to be there


def at_bounds(values: dict[str, float], bounds: dict[str, tuple[float, float]]) -> list[str]:
    """One line per tunable whose value lies within AT_BOUND of its range from a bound:
    the search was stopped there, and the best may lie beyond it."""
    said = []
    for path, (lo, hi) in bounds.items():
        x, near = values[path], AT_BOUND * (hi - lo)
        for end, bound in (("lower", lo), ("upper", hi)):
            if abs(x - bound) <= near:
                said.append(f"{path} = {x:.5g} is at its {end} bound {bound:g}")
    return said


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


def section_of(cfg: Config, name: str) -> Any:
    """The section controllers.<name> as plain data (JSON's types)."""
    raw = cfg.controllers.section(name)
    return raw.model_dump(mode="json") if hasattr(raw, "model_dump") else raw or {}


def current(cfg: Config, name: str, paths: list[str]) -> dict[str, float]:
    """The config's values at the tunables' paths: the shipped (or given) ones."""
    section = section_of(cfg, name)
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
        # a process's first GcHold (heli_hil.rt) collects every generation; freezing what
        # this process holds (Optuna's study, the imports: a big heap) leaves it only the
        # new objects to scan, 0.16 s less then. GcHold unfreezes at its end.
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


IDENTITY = "heli_hil.identity"  # the study's user attribute: what its trials were scored on


def identity(cfg: Config, job: Job, objective: str, sampler: str) -> dict[str, Any]:
    """What defines the scores of a study's trials, stored in the study as it is made:
    --resume must find it the same (all but --trials, --jobs and --engine may change).
    The campaign's (tools.montecarlo: the uncertainty, the flights' timing, start and
    direction) and the parts of the config the controller flies with."""
    c = mc.campaign([job.spec], job.reference, job.seed, job.draws, None)
    name = next(iter(c.specs))
    flights = {k: v for k, v in c.identity(cfg).items()
               if k not in ("controllers", "point", "faults", "healthy")}  # fmt: skip
    flown = cfg.model_dump(mode="json", include={"rig", "safety", "derivative_filter"})
    found = {"controller": job.spec, "objective": objective, "draws": job.draws,
             "sampler": sampler, **flights, **flown,
             f"controllers.{name}": section_of(cfg, name),
             f"references.{job.reference}": cfg.model_dump(
                 mode="json", include={"references": {job.reference}})["references"]}  # fmt: skip
    return json.loads(json.dumps(found))  # as the study's storage gives it back


def check_out(out: Path, resume: bool, ident: dict[str, Any]) -> None:
    """A ConfigError when DIR holds a tuning and --resume is not given, or the reverse,
    or when the study there was made for another search than `ident` (`identity`):
    before any trial is flown, the study only read."""
    db = out / STUDY
    if db.exists() and not resume:
        raise ConfigError(f"{out} holds a tuning already: add --resume, or give another --out")
    if not resume:
        return
    if not db.exists():
        raise ConfigError(f"--resume: {out} holds no tuning ({STUDY})")
    storage = journal(db)
    try:
        attrs = storage.get_study_user_attrs(storage.get_study_id_from_name("tune"))
    except KeyError:
        raise ConfigError(f"--resume: {db} holds no study 'tune'") from None
    held = attrs.get(IDENTITY)
    if held is None:
        raise ConfigError(f"--resume: {out} holds a tuning that does not record what it "
                          "searched (made before tune stored it): give another --out")  # fmt: skip
    # a key it lacks is another controller's section or reference's: named as those
    diff = [_differs(k, held[k], v) for k, v in ident.items() if k in held and held[k] != v]
    if diff:
        raise ConfigError(f"--resume: {out} holds another tuning ({'; '.join(diff)}): give "
                          "the same settings, or another --out")  # fmt: skip


def _differs(key: str, held: Any, given: Any) -> str:
    """How `key` differs: both values where they are short, else its name."""
    if all(isinstance(v, str | int | float | None) for v in (held, given)):
        return f"{key} {held} there, {given} here"
    return f"{key} differs"


def study(out: Path, resume: bool, sampler: str, seed: int, ident: dict[str, Any]) -> Any:
    """The Optuna study in DIR/study.journal (after check_out): new, `ident` stored in
    it, or the one there with --resume. The sampler's seed is `seed` plus the trials the
    study holds: a resumed search does not draw its first trials again."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage = journal(out / STUDY)
    held = len(storage.get_all_trials(storage.get_study_id_from_name("tune"))) if resume else 0
    smp = (optuna.samplers.CmaEsSampler(seed=seed + held) if sampler == "cmaes"
           else optuna.samplers.TPESampler(seed=seed + held))  # fmt: skip
    st = optuna.create_study(study_name="tune", storage=storage, sampler=smp,
                             direction="minimize", load_if_exists=resume)  # fmt: skip
    if not resume:
        st.set_user_attr(IDENTITY, ident)
    return st


def journal(path: Path) -> Any:
    """Optuna's journal storage in the file `path`."""
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    return JournalStorage(JournalFileBackend(str(path)))


class Stop:
    """Ctrl-C (SIGINT, SIGTERM) during a search: while a trial flies, it ends the flight at
    once (heli_hil.contract.interrupt: `search` records the trial as failed); between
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


def score(cfg: Config, job: Job, objective: str, values: dict[str, float]) -> float:
    """The objective (rad) of the controller with `values` at its tunables' paths, over
    the job's draws; FAILED for values its Params refuse (a validator's bound)."""
    try:
        tried = with_values(cfg, controller_class(job.spec).name, values)
    except ConfigError:
        return FAILED
    j = job.j_iae(tried, job.seed)
    return statistic(np.where(np.isfinite(j), j, FAILED), objective)


def _baseline(cfg: Config, job: Job, st: Any) -> None:
    """A new study's first trial: the config's own values (within the bounds), the
    baseline every trial is compared with."""
    if not st.trials:
        bounds = tunables(job.spec)
        start = current(cfg, controller_class(job.spec).name, list(bounds))
        st.enqueue_trial({k: min(max(v, bounds[k][0]), bounds[k][1]) for k, v in start.items()})


def complete_trials(st: Any) -> int:
    """The complete trials of the study `st`."""
    import optuna

    return sum(t.state == optuna.trial.TrialState.COMPLETE for t in st.trials)


def search(cfg: Config, job: Job, objective: str, trials: int, st: Any,
           on_trial: Callable[[int, float], None] | None = None,
           stop: Stop | None = None) -> None:  # fmt: skip
    """Run trials in this process until the study has `trials` complete ones; the first
    is the config's own values. With `stop`, Ctrl-C ends the search after the trial it
    came in (Stop)."""
    import optuna

    bounds = tunables(job.spec)
    _baseline(cfg, job, st)
    stop = stop or Stop()

    def evaluate(trial: optuna.Trial) -> float:
        values = {p: trial.suggest_float(p, lo, hi, log=lo > 0 or hi < 0)
                  for p, (lo, hi) in bounds.items()}  # fmt: skip
        try:
            stop.flying = True
            value = score(cfg, job, objective, values)
        except KeyboardInterrupt:  # Ctrl-C in its flight (Stop): the trial fails, unsaid
            stop.flying = False
            optuna.logging.set_verbosity(optuna.logging.ERROR)  # its two lines on NaN
            return math.nan
        finally:
            stop.flying = False
        if on_trial is not None:
            on_trial(trial.number, value)
        return value

    left = trials - complete_trials(st)
    if left > 0:
        said = optuna.logging.get_verbosity()
        try:
            st.optimize(evaluate, n_trials=left, catch=(), callbacks=[stop.after_trial])
        finally:
            optuna.logging.set_verbosity(said)


def need_ray_tune() -> None:
    """A ConfigError when Ray is there but not Ray Tune's packages (ray[tune])."""
    try:
        import ray.tune  # noqa: F401
    except ImportError:
        raise ConfigError(
            "--engine ray needs Ray Tune: pip install 'heli-hil[ray]' (docs/identify-and-tune.md)"
        ) from None


EXPERIMENT = "ray_tune"  # DIR/ray_tune: Ray Tune's experiment (its trials' results)
# Ray Tune for heli-experiment tune: Ctrl-C is Stop's (not Tune's own handler), no progress
# tables, and the trials in the folder heli-experiment was started in (not their own)
RAY_ENV = {"TUNE_DISABLE_SIGINT_HANDLER": "1", "RAY_AIR_NEW_OUTPUT": "0",
           "RAY_CHDIR_TO_TRIAL_DIR": "0"}  # fmt: skip


def search_on_ray(cfg: Config, job: Job, objective: str, trials: int, st: Any, out: Path,
                  on_trial: Callable[[int, float], None] | None = None,
                  stop: Stop | None = None) -> None:  # fmt: skip
    """The search as Ray Tune trials on the Ray this process has joined (montecarlo's
    ray_cluster, with RAY_ENV): Ray Tune's OptunaSearch on the same study (its sampler,
    its storage DIR/study.journal), up to `trials` complete ones, as many at once as the
    cluster has CPUs. Each trial flies its draws in its own process; Tune keeps each
    trial's result in DIR/ray_tune. Ctrl-C (Stop) ends the trials in flight and the
    search; --resume goes on from the study, as the local search does."""
    import optuna
    from ray import tune
    from ray.tune.search.optuna import OptunaSearch

    left = trials - complete_trials(st)
    if left <= 0:
        return
    first = len(st.trials)  # the number the next result is said with
    _baseline(cfg, job, st)
    stop = stop or Stop()

    # no closures in these: Tune pickles its run config (tuner.pkl, for Tuner.restore)
    class Said(tune.Callback):
        """Each trial's result said as it comes, numbered on from the study's trials."""

        def __init__(self, said: Callable[[int, float], None] | None, n: int):
            self.said, self.n = said, n

        def __getstate__(self) -> dict[str, Any]:
            return {"said": None, "n": self.n}

        def on_trial_result(self, iteration: int, trials: list, trial: Any, result: dict,
                            **info: Any) -> None:  # fmt: skip
            if self.said is not None:
                self.said(self.n, result["objective"])
            self.n += 1

    class Asked(tune.Stopper):
        """Ends the search once Ctrl-C came (Stop.asked)."""

        def __init__(self, stop: Stop):
            self.stop = stop

        def __call__(self, trial_id: str, result: dict) -> bool:
            return False

        def stop_all(self) -> bool:
            return self.stop.asked

    space = {p: optuna.distributions.FloatDistribution(lo, hi, log=lo > 0 or hi < 0)
             for p, (lo, hi) in tunables(job.spec).items()}  # fmt: skip
    searcher = OptunaSearch(space=space, metric="objective", mode="min", sampler=st.sampler,
                            study_name=st.study_name, storage=journal(out / STUDY))  # fmt: skip
    flown = Job(job.spec, job.reference, job.draws, job.seed)  # in the trial's process
    tuner = tune.Tuner(
        tune.with_parameters(_ray_trial, cfg=cfg, job=flown, objective=objective),
        tune_config=tune.TuneConfig(search_alg=searcher, num_samples=left, reuse_actors=True),
        run_config=tune.RunConfig(name=EXPERIMENT, storage_path=str(out.resolve()), verbose=0,
                                  stop=Asked(stop), callbacks=[Said(on_trial, first)]),
    )  # fmt: skip
    grid = tuner.fit()
    for r in grid:  # a result Ctrl-C came after, before Tune told it to the study
        if r.metrics and "objective" in r.metrics:
            searcher.on_trial_complete(r.metrics["trial_id"], r.metrics)  # skips a told one
    failed = [e for e in grid.errors if e is not None]
    if failed and not stop.asked:
        last = str(failed[0]).strip().splitlines()[-1]
        raise ConfigError(f"{len(failed)} Ray Tune trial(s) failed ({last}): their logs are "
                          f"in {out / EXPERIMENT}")  # fmt: skip


def _ray_trial(config: dict[str, float], cfg: Config, job: Job, objective: str) -> None:
    """One Ray Tune trial: the tunables' values of `config`, scored (`score`)."""
    from ray import tune

    tune.report({"objective": score(cfg, job, objective, config)})
