"""fluonerf-bench: the quick path on tiny scenes writes its files; a killed bench resumes to the same report;
findings arithmetic; ns-eval on a bench run."""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from fluonerf_ns.bench.cli import Bench
from fluonerf_ns.bench.findings import all_findings, finding_2, time_to_reach
from fluonerf_ns.bench.scheduler import scene_order

BENCH = [sys.executable, "-m", "fluonerf_ns.bench.cli"]
# two tiny scenes, one Ray CPU: the scene tasks run one after the other on a local Ray runtime
TINY = [
    "--preset", "quick", "--scenes", "pumpkin-display", "woodwork-display",
    "--resolution", "12", "--train-views", "6", "--test-views", "1", "--iterations", "4",
    "--methods", "fluonerf-cpu", "fluonerf-wnerf-cpu", "fluonerf-rgbnerf-cpu", "--eval-fractions", "0.5", "1.0", "--workers", "1",
]
ENV = dict(os.environ, CUDA_VISIBLE_DEVICES="", RAY_ADDRESS="")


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


def test_each_scene_is_one_task_and_the_most_expensive_starts_first():
    preset = Bench(preset="default").build_preset()
    order = scene_order(preset)
    assert sorted(order) == sorted(s.key for s in preset.scenes)
    # pumpkin-display holds the vanilla run (50x the cost of an iteration), so it starts first
    assert order[0] == next(r.scene for r in preset.runs if r.method == "fluonerf-vanilla")


@pytest.fixture(scope="module")
def uninterrupted_bench(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "uninterrupted"
    result = subprocess.run(BENCH + TINY + ["--output-dir", str(out)], capture_output=True, text=True, env=ENV, timeout=900)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    # a dedicated machine (CI) starts Ray's local runtime; on a heavily loaded one Ray's start-up can time
    # out, and the bench then runs the same scene tasks in its own process
    on_ray = "local Ray runtime, 1 CPU(s)" in result.stdout
    assert on_ray or (os.environ.get("CI") != "true" and "this process (no Ray runtime)" in result.stdout), result.stdout[-3000:]
    return out


def test_quick_path_on_tiny_scenes_writes_its_files_and_ns_eval_reads_a_run(uninterrupted_bench, tmp_path):
    out = uninterrupted_bench
    for name in ("results.json", "findings.json", "report.md", "curves.csv", "per_light.csv", "fit_residuals.csv",
                 "bench_error_vs_time.png", "bench_error_vs_cpu_time.png", "bench_per_light.png", "bench_error_maps.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    results = json.loads((out / "results.json").read_text())
    names = {run["name"] for run in results["runs"].values()}
    assert names == {"fluonerf-cpu", "wnerf-cpu", "rgbnerf-cpu"}
    assert len(results["runs"]) == 5  # woodwork is not fluorescent: no RGB-NeRF run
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
        assert len(list(csv.DictReader(handle))) == 2 * len(results["runs"])
    assert len(json.loads((out / "findings.json").read_text())) == 5

    # record.json: the run in the committed-records format, metrics and timings only, and the page and figures it gives
    from fluonerf_ns.results.cli import Results
    from fluonerf_ns.utils.records import read_records

    records = tmp_path / "records"
    records.mkdir()
    (records / "bench-quick.json").write_text((out / "record.json").read_text())
    [record] = read_records(records)
    assert record.kind == "bench" and record.command.startswith("fluonerf-bench --preset quick --scenes pumpkin-display")
    assert set(record.bench["runs"]) == set(results["runs"]) and "checkpoint_config" not in (out / "record.json").read_text()
    for key, run in results["runs"].items():
        final, compact = run["curve"][-1], record.bench["runs"][key]["curve"][-1]
        assert compact["summary"]["all"]["psnr"] == round(final["summary"]["all"]["psnr"], 4)
        assert compact["train_cpu_s"] == round(final["train_cpu_s"], 4)
    assert (out / "record.json").stat().st_size < (out / "results.json").stat().st_size / 4
    Results(records_dir=records, output=tmp_path / "results.md", images_dir=tmp_path / "images").main()
    page = (tmp_path / "results.md").read_text()
    assert "**pumpkin-display**" in page and "| fluonerf-cpu | " in page and "*oracle (exact primaries)*" in page
    assert sorted(p.name for p in (tmp_path / "images").iterdir()) == [
        "bench_quick_error_vs_cpu_time.png", "bench_quick_error_vs_time.png", "bench_quick_per_light.png"]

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


_TIMINGS = {"train_wall_s", "train_cpu_s", "setup_wall_s", "eval_wall_s", "generation", "meta"}


def _report_without_timings(out: Path) -> str:
    """results.json, findings.json and per_light.csv of a bench, less the clocks, with OUTPUT_DIR as 'OUT'."""

    def strip(value):
        if isinstance(value, dict):
            return {k: strip(v) for k, v in value.items() if k not in _TIMINGS}
        if isinstance(value, list):
            return [strip(v) for v in value]
        return value

    text = json.dumps(strip(json.loads((out / "results.json").read_text())), sort_keys=True)
    text += (out / "findings.json").read_text() + (out / "per_light.csv").read_text()
    return text.replace(str(out.resolve()), "OUT").replace(str(out), "OUT")


def test_bench_killed_after_its_first_run_resumes_to_the_same_report(uninterrupted_bench, tmp_path):
    out = tmp_path / "killed"
    records = out / "work" / "runs"
    command = BENCH + TINY + ["--output-dir", str(out), "--no-plots"]
    with open(tmp_path / "first.log", "w") as log:
        bench = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, env=ENV, start_new_session=True)
        deadline = time.monotonic() + 900
        while not list(records.glob("*.json")) and bench.poll() is None and time.monotonic() < deadline:
            time.sleep(0.2)
        # a crash of the whole bench: the driver, the Ray runtime it started and the task's worker process
        alive = bench.poll() is None
        family = psutil.Process(bench.pid).children(recursive=True) if alive else []
        for process in ([psutil.Process(bench.pid)] + family) if alive else []:
            try:
                process.send_signal(signal.SIGKILL)
            except psutil.NoSuchProcess:
                pass
        bench.wait()
        psutil.wait_procs(family, timeout=30)
    assert bench.returncode == -signal.SIGKILL, (tmp_path / "first.log").read_text()[-3000:]
    stored = {p.name: p.stat().st_mtime_ns for p in records.glob("*.json")}
    assert 1 <= len(stored) < 5, stored  # the second scene had not started
    assert not (out / "results.json").exists()

    result = subprocess.run(command + ["--resume"], capture_output=True, text=True, env=ENV, timeout=900)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    assert f"{5 - len(stored)} of 5 runs" in result.stdout
    # the runs stored before the kill were not trained again
    assert {name: (records / name).stat().st_mtime_ns for name in stored} == stored
    assert _report_without_timings(out) == _report_without_timings(uninterrupted_bench)
