"""The plan's output folder.

- ``primary_spectra.csv``: the chosen primaries' spectra (``wavelength_nm`` + one column each), the
  ``--primary-spectra`` of ``fluonerf-process lightstage`` (replace it by the spectrometer's
  measurement of the real LEDs when there is one);
- ``capture_sheet.csv``: per primary, its frames, suggested relative exposure and why;
- ``sync_template.csv``: one ``frame,led,intensity`` row per planned frame, in capture order, the
  ``--sync`` file of ``fluonerf-process lightstage`` once the frame names are the images' names;
  the intensity is the LED's intensity (1 = as in primary_spectra.csv) times the frame's exposure
  relative to the reference exposure, since the recorded image scales with both;
- ``plan.md`` and ``plan.json``: the chosen set and the predicted error per target light, against
  all candidates and the best small set; ``plan.png``: the figure.

Files are written to a temporary folder, then moved into place one by one.
"""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
from pathlib import Path
from typing import Dict, List

import numpy as np

from fluonerf_ns.plan.frames import frame_order
from fluonerf_ns.plan.plot import plot_plan
from fluonerf_ns.plan.sources import PlanInputError
from fluonerf_ns.spectra.lights import write_spectra_csv

PLAN_FILES = ("primary_spectra.csv", "capture_sheet.csv", "sync_template.csv", "plan.md", "plan.json", "plan.png")
TOP_SUBSETS = 5


def _errors_json(plan, errors) -> Dict:
    rows = {}
    for t, name in enumerate(plan.targets.names):
        row = {"error": float(errors.per_target[t]), "reflective": float(errors.reflective[t]), "fluorescent": float(errors.fluorescent[t])}
        if errors.materials is not None:
            row["materials"] = float(errors.materials[t])
        rows[name] = row
    return {
        "primaries": [plan.candidates.names[i] for i in errors.subset],
        "objective": float(errors.score),
        "per_target": rows,
    }


def plan_json(plan) -> Dict:
    """Everything of the plan as JSON-serialisable data."""
    search = plan.search
    return {
        "camera": plan.camera.label,
        "light_fit": {k: getattr(plan.fit_config, k) for k in plan.fit_config.__dataclass_fields__},
        "objective": plan.config.objective,
        "target_error": "materials" if plan.material_names else "max(reflective, fluorescent)",
        "materials": plan.material_names,
        "candidates": plan.candidates.names,
        "targets": plan.targets.names,
        "search": {
            "method": search.method,
            "subsets": math.comb(len(plan.candidates), len(search.subset)),
            "evaluations": search.evaluations,
            "heuristic": [plan.candidates.names[i] for i in search.heuristic_subset],
            "heuristic_objective": search.heuristic_score,
            "exhaustive_objective": search.exhaustive_score,
            "heuristic_gap": search.heuristic_gap,
            "top": [{"objective": s, "primaries": [plan.candidates.names[i] for i in subset]} for s, subset in search.ranking[:TOP_SUBSETS]],
        },
        "chosen": _errors_json(plan, plan.chosen),
        "all_candidates": _errors_json(plan, plan.all_candidates),
        "best_small": dict(_errors_json(plan, plan.best_small), method=plan.best_small_method),
        "frames": [
            {
                "primary": f.name,
                "centre_nm": f.centre_nm,
                "frames": f.frames,
                "relative_exposure": f.relative_exposure,
                "relative_signal": f.relative_signal,
                "note": f.note,
            }
            for f in plan.frames
        ],
        "num_images": int(sum(f.frames for f in plan.frames)),
        "notes": plan.notes,
    }


def _pct(value: float) -> str:
    return f"{value:.2%}" if value >= 1e-4 else f"{value:.1e}"


def plan_markdown(plan) -> str:
    """The human-readable report."""
    data = plan_json(plan)
    k, c = len(plan.chosen.subset), len(plan.candidates)
    search = data["search"]
    lines = [
        f"# Capture plan: {k} of {c} primaries, {data['num_images']} frames",
        "",
        f"Chosen: {', '.join(data['chosen']['primaries'])}.",
        "",
        f"Objective: the **{plan.config.objective}** predicted relative response error over the target lights "
        f"({data['target_error']}; light fit: metric {plan.fit_config.metric}, camera {plan.fit_config.camera}).",
        f"Search: {search['method']} over {search['subsets']} subsets ({search['evaluations']} evaluated).",
    ]
    if search["heuristic_gap"] is not None:
        lines.append(
            f"The greedy + swap heuristic reaches {search['heuristic_objective']:.4g} against the exhaustive optimum "
            f"{search['exhaustive_objective']:.4g} (gap {search['heuristic_gap']:.3g})."
        )
    columns = [f"chosen {k}", f"all {c}", f"best {len(plan.best_small.subset)}"]
    lines += ["", "## Predicted error per target light", "", "| target | " + " | ".join(columns) + " |", "|---" * (len(columns) + 1) + "|"]
    sets = [data["chosen"], data["all_candidates"], data["best_small"]]
    for name in plan.targets.names:
        cells = [
            f"{_pct(s['per_target'][name]['error'])} (refl {_pct(s['per_target'][name]['reflective'])}, fluor {_pct(s['per_target'][name]['fluorescent'])})"
            for s in sets
        ]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines.append("| **objective** | " + " | ".join(f"**{_pct(s['objective'])}**" for s in sets) + " |")
    lines += ["", f"Best {len(plan.best_small.subset)}: {', '.join(data['best_small']['primaries'])}."]
    if search["top"]:
        lines += ["", f"## Best {len(search['top'])} subsets", "", "| objective | primaries |", "|---|---|"]
        lines += [f"| {_pct(row['objective'])} | {', '.join(row['primaries'])} |" for row in search["top"]]
    lines += [
        "",
        "## Frames",
        "",
        "| primary | centre, nm | frames | relative exposure | relative signal | note |",
        "|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {f['primary']} | {f['centre_nm']:.0f} | {f['frames']} | {f['relative_exposure']:.2f} | {f['relative_signal']:.3g} | {f['note']} |"
        for f in data["frames"]
    ]
    lines += [
        "",
        "Signals are the camera's brightest channel on a white reflector"
        + (" or the brightest given material" if plan.material_names else "")
        + " under each primary at the scale of its spectrum (named LEDs: equal peak power; measure the real LEDs).",
        "",
        "Files: `primary_spectra.csv` (`--primary-spectra`), `sync_template.csv` (`--sync`, after renaming the frames to the "
        "images' names) for `fluonerf-process lightstage`; `capture_sheet.csv`; `plan.json`; `plan.png`.",
    ]
    if plan.notes:
        lines += ["", "## Notes", ""] + [f"- {note}" for note in plan.notes]
    return "\n".join(lines) + "\n"


def _write_capture_sheet(path: Path, plan) -> None:
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["primary", "centre_nm", "frames", "relative_exposure", "relative_signal", "note"])
        for f in plan.frames:
            writer.writerow([f.name, f"{f.centre_nm:.1f}", f.frames, f"{f.relative_exposure:.4g}", f"{f.relative_signal:.4g}", f.note])


def _write_sync_template(path: Path, plan) -> None:
    order = frame_order(plan.frames)
    with open(path, "w", newline="") as handle:
        handle.write("# planned frames in capture order; rename the frames to the images' names (or stems)\n")
        handle.write("# intensity = LED intensity (1 = as in primary_spectra.csv) x the frame's relative exposure\n")
        writer = csv.writer(handle)
        writer.writerow(["frame", "led", "intensity"])
        for number, index in enumerate(order, start=1):
            f = plan.frames[index]
            writer.writerow([f"frame_{number:04d}", f.name, f"{f.relative_exposure:.4g}"])


def check_output_dir(output_dir: Path, overwrite: bool) -> None:
    """Fail before any work when plan files exist and may not be replaced."""
    existing: List[str] = [name for name in PLAN_FILES if (Path(output_dir) / name).exists()]
    if existing and not overwrite:
        raise PlanInputError(f"{output_dir}: plan files exist ({', '.join(existing)}); pass --overwrite to replace them")


def write_plan(plan, output_dir: Path, overwrite: bool = False) -> Path:
    """Write the output folder (see the module docstring); returns it."""
    output_dir = Path(output_dir)
    check_output_dir(output_dir, overwrite)
    output_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = output_dir.parent / f".{output_dir.name}.tmp-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    try:
        write_spectra_csv(tmp / "primary_spectra.csv", plan.chosen_labels, plan.chosen_spectra)
        _write_capture_sheet(tmp / "capture_sheet.csv", plan)
        _write_sync_template(tmp / "sync_template.csv", plan)
        (tmp / "plan.json").write_text(json.dumps(plan_json(plan), indent=2, default=_json_default))
        (tmp / "plan.md").write_text(plan_markdown(plan))
        plot_plan(plan, tmp / "plan.png")
        output_dir.mkdir(parents=True, exist_ok=True)
        for name in PLAN_FILES:
            os.replace(tmp / name, output_dir / name)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return output_dir


def _json_default(value):
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)
