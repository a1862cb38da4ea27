"""fluonerf-plan: the choice is the objective's optimum, the frame split and outputs are usable, bad inputs fail clearly."""

from __future__ import annotations

import itertools
import sys
from pathlib import Path

import numpy as np
import pytest

from fluonerf_ns.plan import cli
from fluonerf_ns.plan.frames import frame_order, split_frames
from fluonerf_ns.plan.objective import SubsetEvaluator, aggregate
from fluonerf_ns.plan.outputs import write_plan
from fluonerf_ns.plan.planner import PlanConfig, plan_capture
from fluonerf_ns.plan.search import choose_subset
from fluonerf_ns.plan.sources import PlanInputError, read_spectra
from fluonerf_ns.process.lightstage import read_spectrometer_csv, read_sync_csv
from fluonerf_ns.spectra.camera import camera_sensitivities
from fluonerf_ns.spectra.fitting import LightFitConfig, fit_light
from fluonerf_ns.spectra.grid import WAVELENGTHS_NM
from fluonerf_ns.spectra.lights import named_light, single_led, write_spectra_csv

PEAKS = (385, 420, 450, 490, 520, 560, 590, 630, 660)
TARGETS = ("A", "FL2")


def _small_config(tmp_path: Path, **kwargs) -> PlanConfig:
    values = dict(
        candidates=tuple(f"led:{p}" for p in PEAKS), targets=TARGETS, num_primaries=4, output_dir=tmp_path / "plan", progress=False
    )
    values.update(kwargs)
    return PlanConfig(**values)


def test_choice_is_the_exhaustive_optimum_of_the_stated_objective():
    """9 choose 4 = 126 subsets scored here independently with fit_light: the planner's choice has the least worst error."""
    spectra = np.stack([single_led(p) for p in PEAKS])
    targets = np.stack([named_light(t) for t in TARGETS])
    config = LightFitConfig()

    def worst(subset):
        fits = [fit_light(t, spectra[list(subset)], config, warn=False) for t in targets]
        return max(max(f.response_error_reflective, f.response_error_fluorescent) for f in fits)

    scores = {s: worst(s) for s in itertools.combinations(range(len(PEAKS)), 4)}
    best = min(scores, key=scores.get)
    result = choose_subset(SubsetEvaluator(spectra, targets, config, "worst"), 4)
    assert result.method == "exhaustive"
    assert result.subset == best
    assert result.score == pytest.approx(scores[best], rel=1e-12)
    assert [s for _, s in result.ranking] == sorted(scores, key=lambda s: (scores[s], s))
    assert result.heuristic_gap >= 0.0
    assert result.heuristic_score == pytest.approx(scores[result.heuristic_subset], rel=1e-12)


def test_heuristic_beyond_the_exhaustive_limit_is_a_local_optimum_for_swaps():
    spectra = np.stack([single_led(p) for p in PEAKS])
    targets = np.stack([named_light(t) for t in TARGETS])
    evaluator = SubsetEvaluator(spectra, targets, LightFitConfig(), "mean")
    result = choose_subset(evaluator, 4, max_exhaustive=100)
    assert result.method == "greedy+swap" and result.exhaustive_score is None and not result.ranking
    for out in result.subset:
        for into in set(range(len(PEAKS))) - set(result.subset):
            assert evaluator.score(set(result.subset) - {out} | {into}) >= result.score
    # a local optimum, not the global one here: 1.1% above the exhaustive optimum (0.1104 vs 0.1092)
    optimum = choose_subset(evaluator, 4).score
    assert optimum <= result.score < 1.03 * optimum


def test_objectives_and_material_error():
    assert aggregate([0.01, 0.04], "worst") == 0.04
    assert aggregate([0.01, 0.04], "mean") == pytest.approx(0.025)
    assert aggregate([0.01, 0.04], "geometric-mean") == pytest.approx(0.02)
    with pytest.raises(ValueError, match="unknown objective 'best'"):
        aggregate([0.1], "best")


def test_material_scored_plan_with_a_target_in_the_span_is_exact(tmp_path):
    """A target that is an exact non-negative mix of candidates: zero error on the materials, both families."""
    dye = tmp_path / "dye.csv"
    wl = np.arange(300.0, 781.0, 1.0)
    dye.write_text("wavelength_nm,excitation,emission\n" + "".join(
        f"{w:g},{np.exp(-0.5 * ((w - 420) / 20) ** 2):.6g},{np.exp(-0.5 * ((w - 520) / 25) ** 2):.6g}\n" for w in wl))
    mix = tmp_path / "mix.csv"
    write_spectra_csv(mix, ["mix"], (0.3 * single_led(450) + 0.7 * single_led(590))[None])
    plan = plan_capture(_small_config(tmp_path, targets=(str(mix),), num_primaries=2, materials=(str(dye),)))
    assert plan.chosen_names == ["led:450", "led:590"]
    assert plan.material_names == ["dye"]
    assert plan.chosen.materials[0] < 1e-9 and plan.chosen.reflective[0] < 1e-9 and plan.chosen.fluorescent[0] < 1e-9


def test_frame_split_from_camera_response():
    sensitivities = camera_sensitivities()
    names = ["led365", "led535", "led660"]
    spectra = np.stack([single_led(p) for p in (365, 535, 660)])
    plans = split_frames(names, spectra, sensitivities, 30, max_relative_exposure=8.0, max_frame_ratio=3.0)
    by_name = {p.name: p for p in plans}
    assert sum(p.frames for p in plans) == 30
    assert by_name["led535"].relative_exposure == 1.0 and by_name["led535"].relative_signal == 1.0
    # the UV LED: exposure capped; frames at the cap of 3x the others' share of the 27 left after 1 each: 1 + 27 * 3/5
    assert by_name["led365"].relative_exposure == 8.0 and "UV" in by_name["led365"].note
    assert by_name["led365"].frames == 17 and by_name["led535"].frames + by_name["led660"].frames == 13
    assert 1.0 < by_name["led660"].relative_exposure < 8.0 and "dim" in by_name["led660"].note
    assert by_name["led660"].relative_exposure == pytest.approx(1.0 / by_name["led660"].relative_signal)
    order = frame_order(plans)
    assert len(order) == 30 and [order.count(i) for i in range(3)] == [p.frames for p in plans]
    with pytest.raises(ValueError, match="2 frames cannot give each of 3 primaries"):
        split_frames(names, spectra, sensitivities, 2)


def test_families():
    blackbodies = read_spectra(["blackbody:2000-9000"], "targets")
    assert blackbodies.names == [f"blackbody:{k}" for k in range(2000, 9001, 1000)]
    leds = read_spectra(["led:380-700@10:20"], "targets")
    assert len(leds) == 33 and leds.names[0] == "led:380:20"
    np.testing.assert_array_equal(leds.spectra[1], single_led(390, 20))


def test_outputs_are_read_by_fluonerf_process(tmp_path):
    config = _small_config(tmp_path, candidates=("led:420", "led:450", "led:520", "led:590", "led:630", "led:660"), num_images=20)
    plan = plan_capture(config)
    out = write_plan(plan, config.output_dir)
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["capture_sheet.csv", "plan.json", "plan.md", "plan.png", "primary_spectra.csv", "sync_template.csv"]
    )
    measured = read_spectrometer_csv(out / "primary_spectra.csv")
    assert measured.names == plan.chosen_labels == [n.replace(":", "") for n in plan.chosen_names]
    np.testing.assert_allclose(measured.spectra, plan.chosen_spectra, rtol=1e-8, atol=1e-12)
    images = [f"frame_{i:04d}.png" for i in range(1, 21)]
    sync = read_sync_csv(out / "sync_template.csv", images, measured.names)
    assert not sync.unsynced and len(sync.coefficients) == 20
    for index, frame in enumerate(plan.frames):
        lit = [c for c in sync.coefficients.values() if c[index] > 0]
        assert len(lit) == frame.frames
        assert all(np.count_nonzero(c) == 1 and c[index] == pytest.approx(frame.relative_exposure, rel=1e-3) for c in lit)
    assert (out / "plan.png").stat().st_size > 20_000
    text = (out / "plan.md").read_text()
    assert "| A |" in text and f"best {3}" in text
    with pytest.raises(PlanInputError, match="plan files exist .* pass --overwrite"):
        write_plan(plan, config.output_dir)


def _cli_error(monkeypatch, capsys, *args) -> str:
    monkeypatch.setattr(sys, "argv", ["fluonerf-plan", "--no-progress", *args])
    with pytest.raises(SystemExit) as exit_info:
        cli.entrypoint()
    assert exit_info.value.code == 2
    error = capsys.readouterr().err.strip()
    assert error.startswith("fluonerf-plan: error: ") and "Traceback" not in error and "\n" not in error
    return error


def test_bad_inputs_get_one_clear_message(tmp_path, monkeypatch, capsys):
    short = tmp_path / "leds.csv"
    narrow = WAVELENGTHS_NM[(WAVELENGTHS_NM >= 450) & (WAVELENGTHS_NM <= 650)]
    short.write_text("wavelength_nm,led500,led600\n" + "".join(f"{w:g},1,0.5\n" for w in narrow))
    out = tmp_path / "out"
    error = _cli_error(monkeypatch, capsys, "--candidates", str(short), "--output-dir", str(out))
    assert f"candidates: {short} covers 450-650 nm, but the camera is sensitive over" in error
    assert "measure the spectra over that range" in error
    error = _cli_error(monkeypatch, capsys, "--candidates", "led:450", "led:530", "led:620", "--num-primaries", "4", "--output-dir", str(out))
    assert error == "fluonerf-plan: error: --num-primaries 4 is more than the 3 candidate primaries"
    error = _cli_error(monkeypatch, capsys, "--targets", "D65", "D66", "--output-dir", str(out))
    assert "targets: unknown light 'D66'" in error
    error = _cli_error(monkeypatch, capsys, "--candidates", "led:450", "led:450", "--output-dir", str(out))
    assert error == "fluonerf-plan: error: candidates: 'led:450' given twice"
    error = _cli_error(monkeypatch, capsys, "--camera", "Nikon 9999", "--output-dir", str(out))
    assert "camera: unknown camera 'Nikon 9999'" in error
    assert not out.exists()


def test_display_channels_and_a_sensitivity_csv_camera(tmp_path):
    from fluonerf_ns.plan.sources import read_camera
    from fluonerf_ns.spectra.lights import display_primaries

    display = read_spectra(["display:Apple Studio Display"], "candidates")
    assert display.names == [f"display:Apple Studio Display:{c}" for c in "RGB"]
    np.testing.assert_allclose(display.spectra, np.clip(display_primaries("Apple Studio Display"), 0, None))
    path = tmp_path / "camera.csv"
    write_spectra_csv(path, ["R", "G", "B"], camera_sensitivities())
    camera = read_camera(str(path))
    assert camera.fit_name is None
    np.testing.assert_allclose(camera.sensitivities, camera_sensitivities(), atol=1e-8)
    assert camera.sensitive_range_nm() == read_camera("Nikon 5100 (NPL)").sensitive_range_nm()


def test_materials_from_reflectance_specs_csvs_and_a_synth_data_set(tmp_path):
    """Reflective materials to score on: colour checker patches, Munsell, grey, reflectance CSVs, a generated scene."""
    from fluonerf_ns.materials.reflectance import colour_checker_names, colour_checker_reflectance
    from fluonerf_ns.plan.sources import read_materials
    from fluonerf_ns.synth.config import SynthConfig
    from fluonerf_ns.synth.generate import SynthSetup, generate

    checker = read_materials(["checker"])
    assert [m.name for m in checker] == [f"checker:{p}" for p in colour_checker_names()] and len(checker) == 24
    assert not any(m.is_fluorescent for m in checker)
    assert np.array_equal(np.diag(checker[1].radiance_factor_matrix()), colour_checker_reflectance(colour_checker_names()[1]))
    grey, munsell = read_materials(["grey:0.25", "munsell:5YR 4/8"])
    assert np.array_equal(np.diag(grey.radiance_factor_matrix()), np.full(len(WAVELENGTHS_NM), 0.25))
    assert munsell.name == "munsell:5YR 4/8" and not munsell.is_fluorescent
    csv = tmp_path / "paints.csv"
    csv.write_text("wavelength_nm,red_paint,white_paint\n" + "".join(f"{w:g},{0.05 + 0.8 * (w > 600):g},0.9\n" for w in WAVELENGTHS_NM))
    red, white = read_materials([str(csv)])
    assert (red.name, white.name) == ("red_paint", "white_paint")
    assert np.array_equal(np.diag(white.radiance_factor_matrix()), np.full(len(WAVELENGTHS_NM), 0.9))
    assert np.diag(red.radiance_factor_matrix())[WAVELENGTHS_NM > 600].min() == pytest.approx(0.85)
    dataset = generate(SynthConfig(output_dir=tmp_path / "scene", resolution=8, num_train_views=1, num_test_views=1, progress=False))
    from_dataset = read_materials([str(dataset)])
    assert [m.name for m in from_dataset] == [m.name for m in SynthSetup.from_dataset(dataset).scene.materials]
    assert any(m.is_fluorescent for m in from_dataset) and any(not m.is_fluorescent for m in from_dataset)

    bright = tmp_path / "bright.csv"
    bright.write_text("wavelength_nm,glossy\n" + "".join(f"{w:g},1.3\n" for w in WAVELENGTHS_NM))
    with pytest.raises(PlanInputError, match=r"column 'glossy': a reflectance must lie in \[0, 1\], found 1.3..1.3"):
        read_materials([str(bright)])
    with pytest.raises(PlanInputError, match=r"materials 'grey:2': grey reflectance '2' must be a number in \[0, 1\]"):
        read_materials(["grey:2"])
    with pytest.raises(PlanInputError, match="materials 'checker:mauve': colour checker .* has no unique patch 'mauve'"):
        read_materials(["checker:mauve"])


def test_planner_told_the_scenes_materials_picks_the_measured_best_twelve():
    """On the generated pumpkin light stage, 12 of 16 LEDs for A, D65, LED-B3 and FL2 (the issue's check).

    Scored on the scene's own materials, the planner's choice measured (oracle, 8-bit sRGB) 0.00 dB below
    the best of all 1820 subsets, Spearman 0.943 (docs/light_fitting.md); the bounds leave margin.
    """
    from fluonerf_ns.plan.oracle_check import PlanOracleCheck
    from tests.shared_data import require_shared_files

    bfc = require_shared_files("bispectral", "*.BFC")
    results = PlanOracleCheck(bispectral_dir=bfc[0].parent, num_primaries=(12,), planner_scene_materials=True).main()
    row = results["by_k"]["12"]["objectives"]["geometric-mean"]
    assert row["gap_db"] <= 0.5 and row["gap_db_unquantised"] <= 0.5
    assert row["spearman"] >= 0.9
