"""fluonerf-bench --seeds: the mean and half range of a run over seeds, verdicts only beyond the spread,
and a tiny two-seed bench on a local Ray runtime."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from fluonerf_ns.bench.findings import finding_1, finding_4
from fluonerf_ns.bench.report import markdown_report
from fluonerf_ns.bench.seeds import TIE_DB, aggregate, margin_db, mean_and_spread_text


def _record(psnr, fluorescent, wall, **fields):
    summary = {"PB": {"psnr": psnr - 1.0, "psnr_fluorescent": fluorescent - 1.0}, "W": {"psnr": float("inf")},
               "all": {"psnr": psnr, "psnr_fluorescent": fluorescent, "delta_e2000": 2.0}}
    return {"scene": "s", "name": fields.get("name", "fluonerf-cpu"), "family": fields.get("family", "fluonerf"),
            "backbone": "cpu", "training_set": fields.get("training_set", "primaries"), "heads": fields.get("heads", "free"),
            "per_frame": [{"x": 1}],
            "curve": [{"step": 10, "fraction": 1.0, "train_wall_s": wall, "train_cpu_s": wall / 2, "eval_wall_s": 1.0, "summary": summary}]}


def test_aggregate_gives_the_mean_and_half_range_of_every_metric():
    run = aggregate({43: _record(30.0, 26.0, 20.0), 42: _record(31.0, 29.0, 10.0), 44: _record(33.5, 27.0, 30.0)})
    point = run["curve"][-1]
    assert run["seeds"] == [42, 43, 44]
    assert point["summary"]["all"]["psnr"] == pytest.approx((31.0 + 30.0 + 33.5) / 3)
    assert point["spread_summary"]["all"]["psnr"] == pytest.approx((33.5 - 30.0) / 2)
    assert point["summary"]["PB"]["psnr_fluorescent"] == pytest.approx((28.0 + 25.0 + 26.0) / 3)
    assert point["spread_summary"]["all"]["psnr_fluorescent"] == pytest.approx(1.5)
    assert point["train_wall_s"] == pytest.approx(20.0)
    assert point["step"] == 10 and isinstance(point["step"], int)  # not averaged into a float
    assert point["summary"]["W"]["psnr"] == float("inf")  # an exact light stays exact
    assert point["per_seed"]["44"]["psnr"] == 33.5
    assert "per_frame" not in run
    assert mean_and_spread_text(run) == "31.50 ± 1.75"
    one = aggregate({42: _record(31.0, 29.0, 10.0)})
    assert one["curve"][-1]["spread_summary"]["all"]["psnr"] == 0.0 and mean_and_spread_text(one) == "31.00"


def _results(ours_by_seed, wnerf_by_seed, heads="free"):
    ours = aggregate({s: _record(p, p - 2, 10.0, heads=heads, name=f"{heads}-cpu") for s, p in ours_by_seed.items()})
    wnerf = aggregate({s: _record(p, p - 2, 10.0, family="wnerf", training_set="white", name="wnerf-cpu") for s, p in wnerf_by_seed.items()})
    scene = {"scene": "pumpkin", "rig": "display", "resolution": 8, "num_train_views": 6, "num_test_views": 1}
    return {"scenes": {"s": scene}, "runs": {"s/ours": ours, "s/wnerf": wnerf},
            "references": {}, "seeds": sorted(ours_by_seed)}


def test_a_gap_counts_only_beyond_the_larger_seed_spread():
    # mean gap +1.0 dB; ours moved ±1.5 dB between seeds: within the spread, so not a win
    within = _results({42: 29.5, 43: 32.5, 44: 31.0}, {42: 30.0, 43: 30.0, 44: 30.0})
    row = finding_1(within)["rows"][0]
    assert row["gap_all_db"] == pytest.approx(1.0) and row["margin_db"] == pytest.approx(1.5)
    assert "within the 1.50 dB seed spread" in finding_1(within)["summary"]
    assert finding_1(within)["verdicts"]["free"] in ("partly supported", "not supported")
    # the same mean gap with seeds 0.2 dB apart is a win
    beyond = _results({42: 30.9, 43: 31.3, 44: 31.1}, {42: 30.0, 43: 29.9, 44: 30.1})
    assert finding_1(beyond)["rows"][0]["gap_all_db"] > finding_1(beyond)["rows"][0]["margin_db"] == pytest.approx(0.2)
    assert "+1.10 dB overall (beyond the 0.20 dB seed spread)" in finding_1(beyond)["summary"]
    # spreads below TIE_DB: the tie margin decides, and no spread is quoted
    close = _results({42: 30.95, 43: 31.05}, {42: 30.0, 43: 30.0})
    assert finding_1(close)["rows"][0]["margin_db"] == TIE_DB and "seed spread" not in finding_1(close)["summary"]
    # one seed: the margin is TIE_DB, as before seeds existed
    assert margin_db(*_results({42: 31.0}, {42: 30.0})["runs"].values()) == TIE_DB


def test_at_least_as_good_accepts_a_deficit_within_the_spread():
    results = _results({42: 28.0, 43: 31.0, 44: 29.5}, {42: 30.0, 43: 30.2, 44: 29.8})
    results["scenes"]["s"]["scene"] = "woodwork"
    result = finding_4(results)
    assert result["rows"][0]["gap_all_db"] == pytest.approx(-0.5)
    assert result["verdict"] == "supported"  # -0.5 dB is within ours' ±1.5 dB


def test_findings_have_one_verdict_per_kind_of_heads_and_the_report_gives_mean_and_spread():
    results = _results({42: 31.0, 43: 31.2}, {42: 30.0, 43: 30.0})
    structured = aggregate({s: _record(p, p, 10.0, heads="structured", name="structured-cpu") for s, p in {42: 29.0, 43: 29.4}.items()})
    reflective = aggregate({s: _record(p, p - 5, 10.0, heads="reflective", name="reflective-cpu") for s, p in {42: 29.0, 43: 29.0}.items()})
    results["runs"].update({"s/structured": structured, "s/reflective": reflective})
    result = finding_1(results)
    assert [r["heads"] for r in result["rows"]] == ["free", "structured"]
    assert result["verdicts"]["structured"] == "not supported" and result["verdict"] == result["verdicts"]["free"]
    row = result["rows"][1]
    assert row["gap_fluorescent_vs_reflective_db"] == pytest.approx(5.2)
    assert "over the reflectance-only heads" in result["summary"]
    text = markdown_report(dict(results, meta={}), [dict(result, claim="c")], "t")
    assert "31.10 ± 0.10" in text and "at 2 seeds (42, 43)" in text
    assert "free heads: **" in text and "structured heads: **not supported**" in text


ENV = dict(os.environ, CUDA_VISIBLE_DEVICES="", RAY_ADDRESS="")


def test_a_two_seed_bench_stores_each_seed_reports_their_mean_and_rescores(tmp_path):
    out = tmp_path / "bench"
    command = [sys.executable, "-m", "fluonerf_ns.bench.cli", "--preset", "heads", "--scenes", "woodwork-display",
               "--methods", "fluonerf-structured-cpu", "fluonerf-wnerf-cpu", "--resolution", "12", "--train-views", "6", "--test-views", "1",
               "--iterations", "4", "--eval-fractions", "1.0", "--workers", "2", "--seeds", "2", "--no-plots", "--output-dir", str(out)]
    result = subprocess.run(command, capture_output=True, text=True, env=ENV, timeout=900)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    assert "4 of 4 runs on 2 scene task(s) (seeds 42, 43)" in result.stdout
    records = sorted(p.name for p in (out / "work" / "runs").glob("*.json"))
    assert records == [f"woodwork-display__{name}__seed{s}.json" for name in ("structured-cpu", "wnerf-cpu") for s in (42, 43)]
    results = json.loads((out / "results.json").read_text())
    assert results["seeds"] == [42, 43]
    for key, run in results["runs"].items():
        per_seed = [results["runs_by_seed"][str(s)][key]["curve"][-1]["summary"]["all"]["psnr"] for s in (42, 43)]
        assert per_seed[0] != per_seed[1]  # the seeds train differently
        assert run["curve"][-1]["summary"]["all"]["psnr"] == pytest.approx(sum(per_seed) / 2)
        assert run["curve"][-1]["spread_summary"]["all"]["psnr"] == pytest.approx(abs(per_seed[0] - per_seed[1]) / 2)
    # structured heads are also scored with each test light's spectrum rendered directly
    structured = results["runs"]["woodwork-display/structured-cpu"]["curve"][-1]
    assert set(structured["summary_direct_spectrum"]) == set(structured["summary"])
    assert "summary_direct_spectrum" not in results["runs"]["woodwork-display/wnerf-cpu"]["curve"][-1]
    report = (out / "report.md").read_text()
    assert "± " in report and "each light's spectrum rendered directly" in report
    # resuming finds every seed's record and trains nothing
    again = subprocess.run(command + ["--resume"], capture_output=True, text=True, env=ENV, timeout=900)
    assert again.returncode == 0 and "all 4 runs are stored" in again.stdout, again.stdout[-3000:]
    # --collect-only reports what is stored and trains nothing, here with a third seed that has no runs
    collected = subprocess.run(command + ["--collect-only", "--seeds", "3"], capture_output=True, text=True, env=ENV, timeout=900)
    assert collected.returncode == 0 and "trained nothing; 4 of 6 runs are stored" in collected.stdout, collected.stdout[-3000:]
    assert json.loads((out / "results.json").read_text())["runs"]["woodwork-display/wnerf-cpu"]["seeds"] == [42, 43]
    # --rescore gives a record the rows it lacks from its checkpoint (a loaded checkpoint samples a little
    # differently from the model in memory, 0.002 dB measured: hence 0.05 dB), and leaves the others alone
    path = out / "work" / "runs" / "woodwork-display__structured-cpu__seed43.json"
    record = json.loads(path.read_text())
    direct = record["result"]["curve"][-1].pop("summary_direct_spectrum")
    path.write_text(json.dumps(record))
    rescored = subprocess.run(command + ["--rescore"], capture_output=True, text=True, env=ENV, timeout=900)
    assert rescored.returncode == 0, rescored.stdout[-3000:] + rescored.stderr[-3000:]
    assert "woodwork-display/structured-cpu (seed 43): added summary_direct_spectrum" in rescored.stdout
    assert "rescored 4 stored runs, 1 gained rows" in rescored.stdout
    again = json.loads(path.read_text())["result"]["curve"][-1]["summary_direct_spectrum"]
    for light, metrics in direct.items():
        assert again[light]["psnr"] == pytest.approx(metrics["psnr"], abs=0.05), light


def test_a_record_is_not_reused_once_its_models_defaults_change(tmp_path, monkeypatch):
    """--resume and --collect-only take a stored run only if the method's model configuration is the one it
    was trained with; records from before the digest existed are still read by their other settings."""
    from fluonerf_ns.bench import worker
    from fluonerf_ns.bench.presets import quick
    from fluonerf_ns.method_configs.baseline_configs import ALL_CONFIGS

    preset = quick()
    spec = next(r for r in preset.runs if r.method == "fluonerf-cpu")
    path = worker.run_record_path(tmp_path, spec.key, 42)
    fingerprint = worker.run_fingerprint(preset, spec, 42)
    worker.write_json_atomic(path, {"fingerprint": fingerprint, "result": {"name": spec.name}})
    assert worker.read_run_record(tmp_path, preset, spec, 42)["result"] == {"name": spec.name}
    assert worker.read_run_record(tmp_path, preset, spec, 43) is None  # another seed

    model = ALL_CONFIGS[spec.method].pipeline.model
    monkeypatch.setattr(model, "fluorescence_sparsity_mult", model.fluorescence_sparsity_mult * 10)
    assert worker.run_fingerprint(preset, spec, 42)["model"] != fingerprint["model"]
    assert worker.read_run_record(tmp_path, preset, spec, 42) is None

    legacy = {key: value for key, value in fingerprint.items() if key != "model"}
    worker.write_json_atomic(path, {"fingerprint": legacy, "result": {"name": spec.name}})
    assert worker.read_run_record(tmp_path, preset, spec, 42) is not None


def test_model_options_set_typed_values_on_a_copy_and_refuse_what_the_model_lacks():
    from fluonerf_ns.bench.runner import prepare_config, with_model_options
    from fluonerf_ns.method_configs.baseline_configs import ALL_CONFIGS

    registered = ALL_CONFIGS["fluonerf-structured-cpu"]
    model = with_model_options(registered.pipeline.model, [("specular-start", "0.2"), ("num-dyes", "2"),
                                                          ("structured-residual", "True"), ("fluorescence-sparsity", "l1")])
    assert (model.specular_start, model.num_dyes, model.structured_residual, model.fluorescence_sparsity) == (0.2, 2, True, "l1")
    assert registered.pipeline.model.specular_start != 0.2 and registered.pipeline.model.num_dyes == 4  # the registered config is untouched
    config = prepare_config(registered, "data", "out", "scene", "run", 10, 256, model_options=[("specular-start", "0.2")])
    assert config.pipeline.model.specular_start == 0.2
    for options, message in (
        ([("no-such-option", "1")], "has no option 'no-such-option'"),
        ([("num-dyes", "two")], "option 'num-dyes' is int, got 'two'"),
        ([("structured-residual", "yes")], "option 'structured-residual' is True or False, got 'yes'"),
    ):
        with pytest.raises(ValueError, match=message):
            with_model_options(registered.pipeline.model, options)


def test_a_record_made_with_model_options_is_told_apart_from_the_defaults(tmp_path):
    import dataclasses

    from fluonerf_ns.bench import worker
    from fluonerf_ns.bench.cli import Bench
    from fluonerf_ns.bench.presets import quick

    preset = quick()
    spec = next(r for r in preset.runs if r.method == "fluonerf-cpu")
    with_options = dataclasses.replace(preset, model_options=(("specular-start", "0.2"),))
    path = worker.run_record_path(tmp_path, spec.key, 42)
    worker.write_json_atomic(path, {"fingerprint": worker.run_fingerprint(preset, spec, 42), "result": {"name": spec.name}})
    assert worker.run_fingerprint(with_options, spec, 42)["model"] != worker.run_fingerprint(preset, spec, 42)["model"]
    assert worker.read_run_record(tmp_path, with_options, spec, 42) is None
    assert worker.read_run_record(tmp_path, preset, spec, 42) is not None
    round_trip = worker.preset_from_json(json.loads(json.dumps(worker.preset_to_json(with_options))))
    assert round_trip.model_options == (("specular-start", "0.2"),)

    built = Bench(preset="quick", methods=("fluonerf-cpu",), model_options={"specular-start": "0.2"}).build_preset()
    assert built.model_options == (("specular-start", "0.2"),)
    with pytest.raises(SystemExit, match=r"--model-options for fluonerf-cpu: FluoNeRFModelConfig has no option 'no-such-option'"):
        Bench(preset="quick", methods=("fluonerf-cpu",), model_options={"no-such-option": "1"}).build_preset()
