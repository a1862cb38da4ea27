"""fluonerf-bench: the quick path on a tiny scene writes its files; findings arithmetic; ns-eval on a bench run."""

from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from fluonerf_ns.bench.cli import Bench, assign_groups
from fluonerf_ns.bench.findings import all_findings, finding_2, time_to_reach

BENCH = str(Path(sys.executable).with_name("fluonerf-bench"))


def _point(step, wall, psnr, **extra):
    return {"step": step, "train_wall_s": wall, "train_cpu_s": wall / 2, "summary": {"all": {"psnr": psnr, **extra}}}


def test_time_to_reach_interpolates_between_evaluations():
    curve = [_point(10, 10.0, 20.0), _point(20, 20.0, 30.0), _point(40, 40.0, 31.0)]
    assert time_to_reach(curve, 25.0) == pytest.approx(15.0)
    assert time_to_reach(curve, 19.0) == pytest.approx(10.0)  # reached by the first evaluation
    assert time_to_reach(curve, 30.5) == pytest.approx(30.0)
    assert math.isinf(time_to_reach(curve, 35.0))
    assert time_to_reach(curve, 25.0, clock="train_cpu_s") == pytest.approx(7.5)


def _run(scene, family, backbone, training_set, name, psnr, **extra):
    return {
        "scene": scene, "family": family, "backbone": backbone, "training_set": training_set, "name": name,
        "curve": [_point(100, 10.0, psnr, **extra)],
    }


def test_finding_2_reads_the_edge_share_of_the_extra_error():
    results = {
        "scenes": {"s": {"scene": "pumpkin", "rig": "display"}},
        "runs": {
            "a": _run("s", "fluonerf", "cpu", "primaries", "fluonerf-cpu", 30.0, psnr_edges=28.0, psnr_nonedges=31.0,
                      sse_per_pixel=1.0, sse_edges_per_pixel=0.4, edge_pixel_fraction=0.2),
            "b": _run("s", "rgbnerf", "cpu", "rgb", "rgbnerf-cpu", 28.0, psnr_edges=24.0, psnr_nonedges=30.5,
                      sse_per_pixel=2.0, sse_edges_per_pixel=1.2, edge_pixel_fraction=0.2),
        },
        "references": {},
    }
    result = finding_2(results)
    row = result["rows"][0]
    assert result["verdict"] == "supported"
    assert row["gap_all_db"] == pytest.approx(2.0)
    assert row["excess_error_share_at_edges"] == pytest.approx(0.8)  # (1.2 - 0.4) / (2.0 - 1.0)
    assert [f["finding"] for f in all_findings(results)] == [1, 2, 3, 4, 5]


def test_workers_own_whole_scenes_balanced_by_cost():
    preset = Bench(preset="default").build_preset()
    groups = assign_groups(preset, 2)
    assert sorted(k for g in groups for k in g) == sorted(s.key for s in preset.scenes)
    vanilla_scene = next(r.scene for r in preset.runs if r.method == "fluonerf-vanilla")
    assert sum(vanilla_scene in g for g in groups) == 1


def test_quick_path_on_a_tiny_scene_writes_its_files_and_ns_eval_reads_a_run(tmp_path):
    out = tmp_path / "bench"
    command = [
        BENCH, "--preset", "quick", "--output-dir", str(out), "--scenes", "pumpkin-display",
        "--resolution", "12", "--train-views", "6", "--test-views", "1", "--iterations", "4",
        "--methods", "fluonerf-cpu", "fluonerf-wnerf-cpu", "fluonerf-rgbnerf-cpu", "--eval-fractions", "0.5", "1.0", "--workers", "1",
    ]
    result = subprocess.run(command, capture_output=True, text=True, env=dict(os.environ, CUDA_VISIBLE_DEVICES=""), timeout=600)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    for name in ("results.json", "findings.json", "report.md", "curves.csv", "per_light.csv", "fit_residuals.csv",
                 "bench_error_vs_time.png", "bench_error_vs_cpu_time.png", "bench_per_light.png", "bench_error_maps.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    results = json.loads((out / "results.json").read_text())
    names = {run["name"] for run in results["runs"].values()}
    assert names == {"fluonerf-cpu", "wnerf-cpu", "rgbnerf-cpu"}
    for run in results["runs"].values():
        assert [p["fraction"] for p in run["curve"]] == [0.5, 1.0]
        assert run["curve"][-1]["step"] == run["iterations"]
        # the display's Munsell hues and W, plus the lights outside the C, M, Y cone (presets.DISPLAY_EXTRA_TEST_LIGHTS)
        assert set(run["curve"][-1]["summary"]) == {"RP", "P", "PB", "BG", "GY", "YR", "W", "A", "blackbody:3000", "R", "all"}
        if run["name"] == "fluonerf-cpu":  # a model with primary spectra is also scored with the former fit
            assert set(run["curve"][-1]["summary_nonnegative_coefficients"]) == set(run["curve"][-1]["summary"])
    refs = results["references"]["pumpkin-display"]
    assert {"oracle_primaries_response", "oracle_primaries_spectral", "oracle_primaries_nonnegative_coefficients", "oracle_white_balance"} <= set(refs)
    with open(out / "curves.csv") as handle:
        assert len(list(csv.DictReader(handle))) == 2 * len(names)
    assert len(json.loads((out / "findings.json").read_text())) == 5

    # the bench's runs are ordinary nerfstudio runs: ns-eval's own code loads one and writes its JSON
    from nerfstudio.scripts.eval import ComputePSNR

    run = next(r for r in results["runs"].values() if r["name"] == "rgbnerf-cpu")
    ComputePSNR(load_config=Path(run["checkpoint_config"]), output_path=tmp_path / "eval.json").main()
    metrics = json.loads((tmp_path / "eval.json").read_text())["results"]
    assert {"psnr", "ssim", "per_light/all/psnr", "per_light/PB/psnr_edges"} <= set(metrics)

    # one per-light evaluation for every method: fluonerf's ns-eval JSON has the baselines' per-light keys,
    # and each method's per-light numbers are the bench's own final ones (the same evaluator). The bench
    # scored the model in memory, ns-eval a loaded checkpoint, which lacks nerfacto's proposal-weight
    # annealing state: sampling differs a little (0.002 dB measured), hence 0.05 dB
    per_light_keys, gaps_db = {}, {}
    for run in results["runs"].values():
        output = tmp_path / f"eval-{run['name']}.json"
        ComputePSNR(load_config=Path(run["checkpoint_config"]), output_path=output).main()
        written = json.loads(output.read_text())["results"]
        per_light_keys[run["name"]] = {k for k in written if k.startswith("per_light/")}
        final = run["curve"][-1]["summary"]
        for light in ("PB", "all"):
            gaps_db[(run["name"], light)] = abs(written[f"per_light/{light}/psnr"] - final[light]["psnr"])
    assert per_light_keys["fluonerf-cpu"] == per_light_keys["wnerf-cpu"] == per_light_keys["rgbnerf-cpu"]
    assert "per_light/PB/psnr_edges" in per_light_keys["fluonerf-cpu"]
    assert max(gaps_db.values()) < 0.05, gaps_db
