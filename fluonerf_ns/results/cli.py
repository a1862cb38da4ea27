"""``fluonerf-results``: docs/results.md and the benchmark figures from the committed run records.

    fluonerf-results                      # docs/records/*.json -> docs/results.md and docs/images/bench_*.png
    fluonerf-results --check              # fail when docs/results.md is not what the records give
    fluonerf-results --no-figures         # the page only

A bad record stops with one message naming the file and the field; nothing is half-written.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Dict

import tyro

from fluonerf_ns.results.markdown import results_page
from fluonerf_ns.utils.records import Record, RecordError, read_records

FIGURES = ("error_vs_time", "error_vs_cpu_time", "per_light")


@dataclass
class Results:
    """Write docs/results.md (and the benchmark figures) from the run records."""

    records_dir: Path = Path("docs/records")
    """The run records, one JSON file each."""
    output: Path = Path("docs/results.md")
    """The page to write."""
    images_dir: Path = Path("docs/images")
    """Where the benchmark figures go (bench_<preset>_error_vs_time.png, ..._error_vs_cpu_time.png, ..._per_light.png)."""
    figures: bool = True
    """Draw the benchmark records' figures."""
    check: bool = False
    """Write nothing: exit 1 when OUTPUT differs from what the records give."""

    def figure_paths(self, record: Record) -> Dict[str, Path]:
        preset = record.bench.get("meta", {}).get("preset", record.path.stem)
        return {name: self.images_dir / f"bench_{preset}_{name}.png" for name in FIGURES}

    def main(self) -> None:
        records = read_records(self.records_dir)
        images = {
            record.path: {name: os.path.relpath(path, self.output.parent) for name, path in self.figure_paths(record).items()}
            for record in records if record.kind == "bench"
        }
        page = results_page(records, images)
        if self.check:
            current = self.output.read_text(encoding="utf-8") if self.output.exists() else ""
            if current != page:
                raise RecordError(f"{self.output} is not what {self.records_dir} gives; run fluonerf-results")
            print(f"fluonerf-results: {self.output} matches the {len(records)} records in {self.records_dir}")
            return
        if self.figures:
            for record in records:
                if record.kind == "bench":
                    self.draw(record)
        _write_atomic(self.output, page)
        print(f"fluonerf-results: wrote {self.output} from {len(records)} records in {self.records_dir}")

    def draw(self, record: Record) -> None:
        from fluonerf_ns.bench.report import plot_error_vs_time, plot_per_light

        paths = self.figure_paths(record)
        self.images_dir.mkdir(parents=True, exist_ok=True)
        for name, path in paths.items():
            temporary = path.with_name(f".{path.stem}.tmp.png")
            if name == "per_light":
                plot_per_light(record.bench, temporary)
            else:
                plot_error_vs_time(record.bench, temporary, clock="train_cpu_s" if "cpu" in name else "train_wall_s")
            os.replace(temporary, path)
            print(f"fluonerf-results: drew {path}")


def _write_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".{path.name}.tmp")
    temporary.write_text(text, encoding="utf-8")
    os.replace(temporary, path)


def entrypoint() -> None:
    """Entry point of the ``fluonerf-results`` console script."""
    config = tyro.cli(Results)
    try:
        config.main()
    except RecordError as error:
        print(f"fluonerf-results: error: {error}", file=sys.stderr, flush=True)
        sys.exit(1)


if __name__ == "__main__":
    entrypoint()
