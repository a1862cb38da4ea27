"""``fluonerf-plan``: choose the light-stage primaries and frames for the lights to relight to.

Example (the synthetic light stage's 16 candidate LEDs, 12 chosen for four test lights)::

    fluonerf-plan --num-primaries 12 --targets A D65 LED-B3 FL2 --output-dir outputs/plan

See docs/light_fitting.md ("Planning a capture").
"""

from __future__ import annotations

import sys

import tyro

from fluonerf_ns.plan.outputs import check_output_dir, write_plan
from fluonerf_ns.plan.planner import PlanConfig, plan_capture
from fluonerf_ns.plan.sources import PlanInputError


def run(config: PlanConfig) -> None:
    check_output_dir(config.output_dir, config.overwrite)
    plan = plan_capture(config)
    out = write_plan(plan, config.output_dir, overwrite=config.overwrite)
    print(f"chosen {len(plan.chosen.subset)} of {len(plan.candidates)} ({plan.search.method}): {', '.join(plan.chosen_names)}")
    print(f"{plan.config.objective} predicted error {plan.chosen.score:.3%} (all candidates {plan.all_candidates.score:.3%}, "
          f"best {len(plan.best_small.subset)} {plan.best_small.score:.3%})")
    print("frames: " + ", ".join(f"{f.name} {f.frames} (x{f.relative_exposure:.2g})" for f in plan.frames))
    print(f"wrote {out}/plan.md, plan.json, plan.png, primary_spectra.csv, capture_sheet.csv, sync_template.csv")


def entrypoint() -> None:
    """Entry point of the ``fluonerf-plan`` console script."""
    config = tyro.cli(PlanConfig, description=__doc__)
    try:
        run(config)
    except PlanInputError as error:
        print(f"fluonerf-plan: error: {error}", file=sys.stderr, flush=True)
        sys.exit(2)


if __name__ == "__main__":
    entrypoint()
