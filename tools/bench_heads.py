"""Benchmark: time per training iteration with and without skipping zero-coefficient heads.

    python -m tools.bench_heads --data data/lightstage_pumpkin --iterations 30

With one primary per frame (the paper's light-stage protocol) every ray needs one head of C;
skipping evaluates only that one. Prints seconds per iteration for both settings.
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import torch
import tyro

from fluonerf_ns.method_configs.fluonerf_configs import fluonerf_cpu_config, fluonerf_vanilla_config


@dataclass
class BenchHeads:
    """Time training iterations with and without head skipping on one data set."""

    data: Path
    """A fluonerf data set (e.g. made by fluonerf-synth --rig lightstage)."""
    iterations: int = 30
    """Timed iterations per setting (after 3 warm-up iterations)."""
    rays_per_batch: int = 1024
    """Rays per training batch."""
    variant: Literal["fluonerf-cpu", "fluonerf-vanilla"] = "fluonerf-cpu"
    """Which model to time."""
    threads: int = 0
    """torch threads (0: torch's default)."""

    def main(self) -> None:
        if self.threads:
            torch.set_num_threads(self.threads)
        base = fluonerf_cpu_config if self.variant == "fluonerf-cpu" else fluonerf_vanilla_config
        config = copy.deepcopy(base)
        config.pipeline.datamanager.data = self.data
        config.pipeline.datamanager.train_num_rays_per_batch = self.rays_per_batch
        torch.manual_seed(0)
        pipeline = config.pipeline.setup(device="cpu", test_mode="val", world_size=1, local_rank=0)
        optimizer = torch.optim.Adam(pipeline.model.parameters(), lr=1e-3)
        pipeline.train()
        results = {}
        for skip in (True, False, True):
            pipeline.model.config.skip_inactive_heads = skip
            timings, cpu_timings = [], []
            for step in range(self.iterations + 3):
                start, cpu_start = time.perf_counter(), time.process_time()
                _, loss_dict, _ = pipeline.get_train_loss_dict(step)
                loss = sum(loss_dict.values())
                optimizer.zero_grad()
                loss.backward()
                optimizer.step()
                if step >= 3:
                    timings.append(time.perf_counter() - start)
                    cpu_timings.append(time.process_time() - cpu_start)
            results.setdefault(skip, []).append((sorted(timings)[len(timings) // 2], sorted(cpu_timings)[len(cpu_timings) // 2]))
        num_primaries = pipeline.model.num_primaries
        skip_wall, skip_cpu = min(results[True])
        full_wall, full_cpu = results[False][0]
        print(f"data: {self.data}  primaries: {num_primaries}  rays/batch: {self.rays_per_batch}  variant: {self.variant}  threads: {torch.get_num_threads()}")
        print(f"median per iteration, skipping inactive heads: {skip_wall:.3f} s wall, {skip_cpu:.3f} s CPU")
        print(f"median per iteration, evaluating all {num_primaries} heads: {full_wall:.3f} s wall, {full_cpu:.3f} s CPU")
        print(f"speed-up: {full_wall / skip_wall:.2f}x wall, {full_cpu / skip_cpu:.2f}x CPU")


def entrypoint() -> None:
    tyro.cli(BenchHeads).main()


if __name__ == "__main__":
    entrypoint()
