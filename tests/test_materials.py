"""Materials: BFC reader, flat-patch exactness of the renderer against an independent computation,
dyes and Gaussian fluorophores, colour-science reflectances."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fluonerf_ns.materials import (
    BispectralFormatError,
    BispectralMaterial,
    colour_checker_reflectance,
    dye_from_csv,
    gaussian_fluorophore,
    material_from_bfc,
    munsell_reflectance,
    read_bfc,
)
from fluonerf_ns.spectra.camera import camera_sensitivities
from fluonerf_ns.spectra.grid import WAVELENGTHS_NM
from fluonerf_ns.spectra.lights import named_light
from fluonerf_ns.synth.cameras import make_camera
from fluonerf_ns.synth.render import render_view
from fluonerf_ns.synth.rigs import EmitterSet
from fluonerf_ns.synth.scenes import flat_patch_scene

from tests.shared_data import params_or_missing, require_shared_files, shared_files

BFC_FILES = shared_files("bispectral", "*.BFC")


# --------------------------------------------------------------------------------------------
# an independent reading of a BFC file and of c_k, with plain numpy


def _independent_bfc(path: Path):
    """(emission nm, excitation nm, matrix) parsed without the project's reader."""
    lines = [line.strip() for line in path.read_text(encoding="latin-1").splitlines()]
    start = next(i for i, line in enumerate(lines) if line.startswith("r:c:"))
    excitation = np.array(lines[start].split()[1:], float)
    rows = []
    for line in lines[start + 1 :]:
        if line.startswith("EOD"):
            break
        rows.append(np.array(line.split(), float))
    table = np.array(rows)
    return table[:, 0], excitation, table[:, 1:]


def _independent_response(path: Path, light: np.ndarray, sensitivities: np.ndarray) -> np.ndarray:
    """c_k = Σ_o S_k(λo) [R(λo) L(λo) + Σ_{λi<λo} F(λo, λi) L(λi)] Δλo, F and R from the file."""
    emission, excitation, matrix = _independent_bfc(path)
    step = 10.0
    out = np.zeros(3)
    for o, lo in enumerate(emission):
        k_o = int(round((lo - 300.0) / step))
        radiance = 0.0
        for i, li in enumerate(excitation):
            value = matrix[o, i]
            k_i = int(round((li - 300.0) / step))
            if li == lo:
                radiance += max(value, 0.0) * light[k_i]
            elif li < lo and value > 0:
                radiance += value * light[k_i]
        out += sensitivities[:, k_o] * radiance * step
    return out


def _flat_patch_pixel(material: BispectralMaterial, light: np.ndarray, sensitivities: np.ndarray, irradiance: float = 2.5):
    """The generator's pixel of a patch lit head-on by a distant source of power ``irradiance``."""
    scene = flat_patch_scene(material)
    camera = make_camera([0.0, 0.0, 2.0], [0.0, 0.0, 0.0], resolution=8, fov_deg=10.0)
    sun = EmitterSet("sun", np.array([[0.0, 0.0, 1.0]]), np.array([irradiance]), directional=True)
    image = render_view(scene, camera, {"rig": sun}, sensitivities, samples_per_side=2).image(light)
    return image, irradiance / np.pi  # g = E cos / π with cos = 1


@pytest.mark.parametrize("path", params_or_missing(BFC_FILES))
@pytest.mark.parametrize("light_name", ["D65", "led:405"])
def test_flat_patch_matches_independent_computation(path, light_name):
    require_shared_files("bispectral", "*.BFC")
    sensitivities = camera_sensitivities()
    light = named_light(light_name)
    image, g = _flat_patch_pixel(material_from_bfc(path), light, sensitivities)
    expected = g * _independent_response(path, light, sensitivities)
    assert np.all(expected > 0)
    relative = np.abs(image - expected) / np.abs(expected)
    print(f"{path.name} under {light_name}: max relative error {relative.max():.2e}")
    assert relative.max() < 1e-6
    # and the fluorescence matters: dropping it changes the answer by far more than the tolerance
    reflective_only = g * _independent_response_reflective(path, light, sensitivities)
    assert np.max(np.abs(reflective_only - expected) / expected) > 1e-3


def _independent_response_reflective(path, light, sensitivities):
    emission, excitation, matrix = _independent_bfc(path)
    out = np.zeros(3)
    for o, lo in enumerate(emission):
        i = int(np.flatnonzero(excitation == lo)[0])
        k = int(round((lo - 300.0) / 10.0))
        out += sensitivities[:, k] * max(matrix[o, i], 0.0) * light[k] * 10.0
    return out


def test_bfc_reader_keeps_raw_values_and_material_cleans_them():
    first = require_shared_files("bispectral", "*.BFC")[0]
    data = read_bfc(first)
    assert data.values.shape == (41, 49)
    assert data.emission_nm[0] == 380 and data.excitation_nm[0] == 300
    assert np.any(data.values < 0)  # noise is in the file ...
    material = material_from_bfc(first)
    assert np.all(material.fluorescence >= 0)  # ... and not in the material
    assert np.all(np.triu(material.fluorescence) == 0)
    assert material.is_fluorescent
    # the reflectance extends below 380 nm with its 380 nm value
    assert np.all(material.reflectance[:8] == material.reflectance[8])


# --------------------------------------------------------------------------------------------
# malformed files


@pytest.fixture
def good_bfc_text():
    if BFC_FILES:
        return BFC_FILES[0].read_text(encoding="latin-1")
    # a synthetic file of the same layout
    header = "VEC_01\t5167\nBFC-450 Matrix File\n;synthetic.BFC\n;synthetic\n380\t780\t10\t49\t300\t10\n"
    header += "r:c:\t" + "\t".join(str(w) for w in range(300, 790, 10)) + "\t\n"
    rows = "".join(f"{e}\t" + "\t".join("0.5" if e == x else "0" for x in range(300, 790, 10)) + "\n" for e in range(380, 790, 10))
    return header + rows + "EOD\n"


def _mangle(text: str, how: str) -> str:
    lines = text.splitlines()
    matrix_start = next(i for i, line in enumerate(lines) if line.startswith("r:c:")) + 1
    if how == "non-numeric":
        fields = lines[matrix_start + 3].split("\t")
        fields[5] = "abc"
        lines[matrix_start + 3] = "\t".join(fields)
    elif how == "short-row":
        lines[matrix_start + 2] = "\t".join(lines[matrix_start + 2].split("\t")[:20])
    elif how == "truncated":
        lines = lines[: matrix_start + 10]
    elif how == "no-eod":
        lines = [line for line in lines if not line.startswith("EOD")]
    elif how == "no-dimensions":
        lines = [line for line in lines if not line.startswith("380\t780")]
    elif how == "wrong-row-wavelength":
        fields = lines[matrix_start + 4].split("\t")
        fields[0] = "999"
        lines[matrix_start + 4] = "\t".join(fields)
    elif how == "garbage":
        lines = ["this is not a BFC file"]
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize(
    "how, line_hint",
    [
        ("non-numeric", "non-numeric"),
        ("short-row", "fields"),
        ("truncated", "truncated"),
        ("no-eod", "EOD"),
        ("no-dimensions", "dimension line"),
        ("wrong-row-wavelength", "emission row"),
        ("garbage", "dimension line"),
    ],
)
def test_malformed_bfc_errors_name_the_file_and_line(tmp_path, good_bfc_text, how, line_hint):
    path = tmp_path / f"broken_{how}.BFC"
    path.write_text(_mangle(good_bfc_text, how))
    with pytest.raises(BispectralFormatError) as info:
        material_from_bfc(path)
    message = str(info.value)
    assert str(path) in message
    assert line_hint in message
    # "<file>:<line>: ..." for errors at a line
    if how in ("non-numeric", "short-row", "wrong-row-wavelength"):
        line_no = int(message[len(str(path)) + 1 :].split(":")[0])
        assert _mangle(good_bfc_text, how).splitlines()[line_no - 1].strip() != ""


def test_missing_bfc_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothere.BFC"):
        read_bfc(tmp_path / "nothere.BFC")


def test_malformed_fluorophore_csv_names_file(tmp_path):
    path = tmp_path / "dye.csv"
    path.write_text("# comment\nwavelength_nm,excitation,emission\n400,1,0\n410,x,0.5\n")
    with pytest.raises(BispectralFormatError, match=r"dye\.csv:4:"):
        dye_from_csv(path)


# --------------------------------------------------------------------------------------------
# dyes and parametric fluorophores


def test_gaussian_fluorophore_photon_yield_and_stokes():
    q = 0.6
    material = gaussian_fluorophore("test", 350.0, 30.0, 560.0, 40.0, quantum_yield=q, absorption=0.8)
    f = material.fluorescence
    assert np.all(np.triu(f) == 0)
    # an excitation bin far below the emission band: the full emission lies above it, so the
    # emitted photons per absorbed photon are exactly q (F λo/λi summed over λo)
    i = int(np.flatnonzero(WAVELENGTHS_NM == 350.0)[0])
    absorbed = 1.0 - material.reflectance[i] / 0.85
    photons_out = np.sum(f[:, i] * WAVELENGTHS_NM / WAVELENGTHS_NM[i])
    assert photons_out == pytest.approx(q * absorbed, rel=1e-9)
    # energy: reflected + emitted never exceeds the incident light
    assert np.all(material.reflectance + f.sum(axis=0) <= 1.0 + 1e-12)
    # and the emission peaks where it was asked to
    assert WAVELENGTHS_NM[np.argmax(f[:, i])] == 560.0


def test_transfer_matrix_is_linear_map_of_light():
    sensitivities = camera_sensitivities()
    material = gaussian_fluorophore("t", 450.0, 60.0, 520.0, 30.0)
    t = material.transfer_matrix(sensitivities)
    assert t.shape == (3, len(WAVELENGTHS_NM))
    light = named_light("D65")
    direct = 10.0 * sensitivities @ material.outgoing(light)
    np.testing.assert_allclose(t @ light, direct, rtol=1e-12)


def test_dyes_from_csv_have_stokes_shift():
    for path in require_shared_files("fluorophores", "*.csv"):
        material = dye_from_csv(path, quantum_yield=0.5)
        assert material.is_fluorescent, path.name
        excitation_peak = WAVELENGTHS_NM[np.argmax(material.fluorescence.sum(axis=0))]
        emission_peak = WAVELENGTHS_NM[np.argmax(material.fluorescence.sum(axis=1))]
        assert emission_peak > excitation_peak, path.name


def test_material_rejects_anti_stokes():
    f = np.zeros((len(WAVELENGTHS_NM),) * 2)
    f[3, 10] = 0.1  # emission below excitation
    with pytest.raises(ValueError, match="Stokes"):
        BispectralMaterial("bad", np.full(len(WAVELENGTHS_NM), 0.5), f)


# --------------------------------------------------------------------------------------------
# reflectances


def test_colour_checker_extended_to_300nm():
    r = colour_checker_reflectance("orange")
    assert r.shape == WAVELENGTHS_NM.shape
    assert np.all(r[WAVELENGTHS_NM < 380] == r[WAVELENGTHS_NM == 380][0])
    assert r[WAVELENGTHS_NM == 650][0] > 3 * r[WAVELENGTHS_NM == 450][0]


def test_munsell_reflectance_has_its_colour():
    import colour

    notation = "5PB 5/10"
    r = munsell_reflectance(notation)
    assert np.all((r >= 0) & (r <= 1))
    sd = colour.SpectralDistribution(r, WAVELENGTHS_NM)
    xyz = colour.sd_to_XYZ(sd, illuminant=colour.SDS_ILLUMINANTS["C"]) / 100.0
    xy = colour.XYZ_to_xy(xyz)
    target = colour.notation.munsell_colour_to_xyY(notation)[:2]
    assert np.linalg.norm(xy - target) < 0.01
