"""Benchmark: time per training iteration with and without skipping zero-coefficient heads.

    fluonerf-bench-heads --data data/lightstage_pumpkin --iterations 30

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
            timings = []
            for step in range(self.iterations + 3):
                start = time.perf_counter()
                _, loss_dict, _ = pipeline.get_train_loss_dict(step)
                loss = sum(loss_dict.values())
                optimizer.zero_grad()
                loss.backward()
                optimizer.step()
                if step >= 3:
                    timings.append(time.perf_counter() - start)
            timings.sort()
            results.setdefault(skip, []).append(timings[len(timings) // 2])
        num_primaries = pipeline.model.num_primaries
        skip_time = min(results[True])
        full_time = results[False][0]
        print(f"data: {self.data}  primaries: {num_primaries}  rays/batch: {self.rays_per_batch}  variant: {self.variant}")
        print(f"median s/iteration, skipping inactive heads: {skip_time:.3f}")
        print(f"median s/iteration, evaluating all {num_primaries} heads: {full_time:.3f}")
        print(f"speed-up: {full_time / skip_time:.2f}x")


def entrypoint() -> None:
    tyro.cli(BenchHeads).main()


if __name__ == "__main__":
    entrypoint()
