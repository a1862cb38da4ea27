"""One home for a light: the data set's grammar is a subset of the CLI's, one error type, one context."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fluonerf_ns.dataparsers.fluonerf_dataparser import FluoNeRFDataParserConfig
from fluonerf_ns.lights.context import LightContext
from fluonerf_ns.lights.errors import FluoNeRFDataError, LightSpecError, where
from fluonerf_ns.lights.spec import fit_coeffs, parse_light, resolve_light
from fluonerf_ns.spectra.lights import blackbody, display_light, named_light, single_led, write_spectra_csv
from fluonerf_ns.viewer.relight import Relighter
from tests.test_model import make_pipeline
from tests.tiny_dataset import write_tiny_dataset

NAMES = ("C", "M", "Y")


@pytest.fixture(scope="module")
def context() -> LightContext:
    return LightContext(NAMES, np.stack([display_light(name) for name in NAMES]), viewing_coeffs=np.full(3, 1 / 3))


def dataset_forms(tmp_path: Path):
    write_spectra_csv(tmp_path / "lights" / "two.csv", ["warm", "cool"], np.stack([blackbody(3000), blackbody(9000)]))
    return ["M", [0.2, 0.5, 0.3], {"illuminant": "D65", "scale": 2}, {"illuminant": "led:450"},
            {"spectrum": "lights/two.csv", "column": "warm", "scale": 0.5}]


def test_every_data_set_light_reads_the_same_in_both_grammars(context, tmp_path):
    for form in dataset_forms(tmp_path):
        data_light = parse_light(form, context, tmp_path, grammar="dataset")
        cli_light = parse_light(form, context, tmp_path, grammar="cli")
        for a, b in ((data_light.coeffs, cli_light.coeffs), (data_light.spectrum, cli_light.spectrum)):
            assert (a is None) == (b is None), form
            if a is not None:
                assert np.array_equal(a, b), form
        data_coeffs, _ = fit_coeffs(data_light, context)
        cli_coeffs, _ = fit_coeffs(cli_light, context)
        assert np.array_equal(data_coeffs, cli_coeffs), form
    # what each form means, exactly
    lights = [parse_light(form, context, tmp_path, grammar="dataset") for form in dataset_forms(tmp_path)]
    assert lights[0].coeffs.tolist() == [0.0, 1.0, 0.0]
    assert lights[1].coeffs.tolist() == [0.2, 0.5, 0.3]
    assert np.array_equal(lights[2].spectrum, 2 * named_light("D65"))
    assert np.array_equal(lights[3].spectrum, single_led(450.0))
    assert np.allclose(lights[4].spectrum, 0.5 * blackbody(3000), rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize(
    "form, message",
    [
        ("D65", r"unknown primary 'D65'; primaries are \['C', 'M', 'Y'\]"),
        ("0.2,0.5,0.3", r"unknown primary '0.2,0.5,0.3'"),
        ({"coeffs": [1, 0, 0]}, r"a light object needs 'spectrum' or 'illuminant', got keys \['coeffs'\]"),
        (3.0, r"expected a list of 3 coefficients, a primary's name, or a"),
    ],
)
def test_cli_only_forms_are_refused_in_a_data_set(context, form, message):
    with pytest.raises(FluoNeRFDataError, match=message):
        parse_light(form, context, grammar="dataset")


def test_cli_forms_the_data_set_lacks_still_parse(context):
    assert parse_light("D65", context).spectrum is not None
    assert parse_light("warm=blackbody:3000*0.5", context).label == "warm"
    assert parse_light({"coeffs": [1, 0, 0]}, context).coeffs.tolist() == [1.0, 0.0, 0.0]


def test_one_error_type_carries_file_frame_and_field(context):
    assert LightSpecError is FluoNeRFDataError
    place = where(Path("scene/transforms.json"), 3, "light", "images/frame_003.png")
    with pytest.raises(FluoNeRFDataError) as caught:
        resolve_light([1.0, 0.5], context, Path("scene"), place)
    error = caught.value
    assert (error.file, error.frame, error.field) == (Path("scene/transforms.json"), 3, "light")
    assert str(error) == (
        "scene/transforms.json: frame 3 (images/frame_003.png) field 'light': "
        "expected 3 coefficients (one per primary ['C', 'M', 'Y']), got 2"
    )
    # the same float32 rules on the command line as in a data set
    with pytest.raises(FluoNeRFDataError, match=r"--light: coefficient 0 1e\+39 is beyond float32's 3\.4e\+38"):
        parse_light("1e39,0,0", context, where="--light")


def test_the_context_of_a_data_set_and_of_its_model_agree(tmp_path):
    root = write_tiny_dataset(tmp_path / "scene")
    outputs = FluoNeRFDataParserConfig(data=root).setup().get_dataparser_outputs(split="train")
    from_data = LightContext.from_metadata(outputs.metadata["fluonerf"])
    from_model = LightContext.from_model(make_pipeline(root).model)
    assert from_data.primary_names == from_model.primary_names == NAMES
    assert np.array_equal(from_data.primary_spectra, from_model.primary_spectra)
    assert np.allclose(from_data.viewing_coeffs, from_model.viewing_coeffs, rtol=1e-7)  # the model keeps float32
    assert from_data.fit_config == from_model.fit_config


def test_the_viewers_presets_are_the_grammars_lights(context):
    relighter = Relighter.from_context(context)
    assert np.array_equal(relighter.presets["CIE D65"].spectrum, parse_light("D65", context).spectrum)
    assert np.array_equal(relighter.presets["LED 405 nm"].spectrum, parse_light("led:405", context).spectrum)
    assert np.array_equal(relighter.white, context.reference_coeffs)
