"""How honest identify's intervals are: the excitation flown offline on a known plant
(a scenario) with N seeds (the excitation's and the run's), identified each time, and
per combination and free term the seeds whose 95 % interval holds the truth, and the
intervals' median half-width (docs/identify-and-tune.md). A term given a held one
("k_pp (l_cm held)") is counted apart, against the truth mapped with the same held
value (Identified.true_terms).

    python -m heli_hil.tools.ident_coverage --scenario worn --seeds 20 --out results/coverage
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from heli_hil.commandline import add_config_argument, config_from
from heli_hil.references import FileReference
from heli_hil.tools import excite
from heli_hil.tools.identify import combinations, effective, identify
from heli_hil.tools.simulate import simulate


def coverage(cfg_path: Path | None, scenario: str, seeds: int, out: Path) -> dict:
    """Per combination and free term: how many of `seeds` flights' intervals hold the truth."""
    out.mkdir(parents=True, exist_ok=True)
    hits: dict[str, list[bool]] = {}
    rel: dict[str, list[float]] = {}
    for s in range(1, seeds + 1):
        cfg = config_from(cfg_path, {"excite.seed": s, "run.seed": s})
        flying = excite.plan(cfg)
        ref = excite.write_reference(flying.excite, out / f"reference_{s}.csv")
        log = out / f"excite_{s}.csv"
        simulate(flying, excite.SPEC, FileReference(ref), scenario).save_csv(log)
        ident = identify(cfg, log, seed=s)
        known = cfg.scenario(scenario)
        truth = effective(known, cfg.rig.params)
        want = combinations(truth, ident.theta0, known.disturbance_mean)
        terms = ident.true_terms(truth, known.disturbance_mean)
        free = {" ".join([k, *(f"({h} held)" for h in ident.depends(k))]): (e, terms[k])
                for k, e in ident.terms.items() if k not in ident.held}  # fmt: skip
        for k, (e, v) in {**{k: (e, want[k]) for k, e in ident.combos.items()}, **free}.items():
            hits.setdefault(k, []).append(e.low <= v <= e.high)
            rel.setdefault(k, []).append(e.rel)
        log.unlink()
        print(s, " ".join(f"{k}:{'in' if v[-1] else 'OUT'}" for k, v in hits.items()), flush=True)
    result = {k: {"inside": sum(v), "of": len(v), "median_rel": float(np.median(rel[k]))}
              for k, v in hits.items()}  # fmt: skip
    (out / "coverage.json").write_text(json.dumps(result, indent=2) + "\n")
    return result


def main() -> None:
    p = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    add_config_argument(p)
    p.add_argument("--scenario", default="worn")
    p.add_argument("--seeds", type=int, default=20)
    p.add_argument("--out", type=Path, required=True)
    a = p.parse_args()
    for k, v in coverage(a.config, a.scenario, a.seeds, a.out).items():
        print(
            f"{k}: {v['inside']} of {v['of']} inside their 95 % interval "
            f"(median +-{v['median_rel']:.2%})"
        )


if __name__ == "__main__":
    main()
