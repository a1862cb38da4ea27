"""Capture rigs: where the light comes from and which spectra it can have.

Every rig light of one *emitter set* shares the same spatial distribution, so a pixel's
geometric factor g (cosines, distances, shadows) does not depend on the spectrum and images
under any of those lights superpose exactly.

``display``
    A colour display (Apple Studio Display primaries from colour-science) in front of the scene,
    an area light of uniform spectrum over its surface. Primaries C, M, Y (training lights); R,
    G, B and W are also named. Test lights are Munsell hues (RP, P, PB, BG, GY, YR) shown on the
    display, plus W. A hue's display RGB is desaturated toward white just enough to lie inside
    the cone of C = G+B, M = R+B, Y = R+G, so every test light is an exact non-negative
    combination of the primaries. Optionally the same hues as broadband D65 through a filter.

``lightstage``
    LEDs over the upper hemisphere: at every emitter position there is one LED of each peak
    wavelength, all LEDs of one peak switched on together. 12 peaks are chosen from 16
    candidates between 365 and 660 nm (colour-science's single-LED model, 12 nm half width).
    Test lights (a white LED, A, D65, FL2, red/green/blue incandescent bulbs) come from the same
    positions, and optionally from a single bulb position (a different spatial distribution).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence, Tuple

import colour
import numpy as np

from fluonerf_ns.materials.reflectance import munsell_reflectance
from fluonerf_ns.rigs import RIGS, rig_entry
from fluonerf_ns.rigs.registry import load
from fluonerf_ns.spectra.camera import camera_response
from fluonerf_ns.spectra.fitting import LightFitConfig, fit_light
from fluonerf_ns.spectra.grid import WAVELENGTHS_NM, sd_to_grid
from fluonerf_ns.spectra.lights import (
    DEFAULT_DISPLAY,
    DEFAULT_LED_HALF_WIDTH_NM,
    display_light,
    display_primaries,
    named_light,
    single_led,
)

RIG_NAMES = tuple(RIGS)

#: 16 candidate LED peaks of the light stage (nm)
CANDIDATE_LED_PEAKS_NM: Tuple[float, ...] = (
    365, 385, 405, 420, 435, 450, 470, 490, 505, 520, 535, 560, 590, 610, 630, 660,
)
#: Munsell hues of the display's test lights, and the value/chroma they are taken at
MUNSELL_TEST_HUES: Tuple[str, ...] = ("RP", "P", "PB", "BG", "GY", "YR")
MUNSELL_VALUE_CHROMA = "6/10"


@dataclass
class EmitterSet:
    """Point samples of where one group of lights emits from."""

    name: str
    """Key used by ``RigLight.emitters``."""
    positions: np.ndarray
    """[E, 3] world positions (or unit directions towards the light when ``directional``)."""
    weights: np.ndarray
    """[E] power of each sample (area / count for an area light)."""
    normals: Optional[np.ndarray] = None
    """[E, 3] emitting directions of Lambertian emitters (cos falloff); None: isotropic."""
    directional: bool = False
    """Samples are at infinity (``positions`` are directions; no distance falloff)."""
    description: str = ""


@dataclass
class RigLight:
    """A named light of a rig."""

    name: str
    spectrum: np.ndarray
    """[N] spectral power on the grid (the scale is the light's intensity)."""
    emitters: str = "rig"
    """Which emitter set it shines from."""
    coefficients: Optional[np.ndarray] = None
    """Exact coefficients on the rig's primaries (spectrum == coefficients @ primaries), if any."""
    description: str = ""


@dataclass
class Rig:
    """A capture rig: primaries, emitter sets, named lights and where cameras go."""

    name: str
    primaries: List[str]
    primary_spectra: np.ndarray
    """[C, N]."""
    emitter_sets: Dict[str, EmitterSet]
    lights: Dict[str, RigLight]
    """Every named light, primaries included."""
    test_lights: List[str]
    """Names of the lights test frames are rendered under."""
    white_light: str
    """The rig's white (contact sheet, white-light baseline)."""
    blue_light: str
    """A blue light (contact sheet)."""
    baseline_white: RigLight
    """Light of the white-light NeRF baseline training set."""
    baseline_rgb: List[RigLight]
    """The three lights of the RGB NeRF baseline (one per frame)."""
    camera_azimuth_deg: Tuple[float, float]
    camera_elevation_deg: Tuple[float, float]
    camera_radius: Tuple[float, float]
    backdrop: str
    """'wall' (floor and a back wall) or 'floor' (a floor disc only)."""
    description: str = ""
    contact_lights: Tuple[Tuple[str, np.ndarray], ...] = ()
    """Lights of the contact sheet beside the white and the blue one (name, spectrum from the rig's emitters)."""

    def light(self, name: str) -> RigLight:
        if name not in self.lights:
            raise KeyError(f"rig {self.name!r} has no light {name!r}; lights: {', '.join(self.lights)}")
        return self.lights[name]

    def spectrum_light(self, name: str, spectrum: np.ndarray, emitters: str = "rig", description: str = "") -> RigLight:
        """Any spectrum shone from one of the rig's emitter sets (exact, but maybe not a rig light)."""
        if emitters not in self.emitter_sets:
            raise KeyError(f"rig {self.name!r} has no emitter set {emitters!r}; sets: {', '.join(self.emitter_sets)}")
        return RigLight(name, np.asarray(spectrum, float), emitters, description=description)

    def summary(self) -> dict:
        return {
            "name": self.name,
            "description": self.description,
            "primaries": list(self.primaries),
            "emitter_sets": {
                k: {"samples": int(len(v.positions)), "directional": v.directional, "description": v.description}
                for k, v in self.emitter_sets.items()
            },
            "test_lights": list(self.test_lights),
            "lights": {k: v.description for k, v in self.lights.items()},
        }


# --------------------------------------------------------------------------------------------
# helpers


def _cmfs() -> np.ndarray:
    cmfs = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"]
    return np.stack([sd_to_grid(colour.SpectralDistribution(cmfs.signals[label])) for label in cmfs.labels])


def display_rgb_to_xyz(display: str = DEFAULT_DISPLAY) -> np.ndarray:
    """[3, 3] matrix taking the display's linear RGB to CIE XYZ (columns: XYZ of R, G, B)."""
    return _cmfs() @ display_primaries(display).T


#: CMY in terms of RGB: rows C, M, Y
CMY_IN_RGB = np.array([[0.0, 1.0, 1.0], [1.0, 0.0, 1.0], [1.0, 1.0, 0.0]])


def rgb_to_cmy_coefficients(rgb: np.ndarray) -> np.ndarray:
    """Coefficients (a_C, a_M, a_Y) with a_C C + a_M M + a_Y Y = display RGB ``rgb``."""
    return np.linalg.solve(CMY_IN_RGB.T, np.asarray(rgb, float))


def desaturate_into_cmy_cone(rgb: np.ndarray) -> Tuple[np.ndarray, float]:
    """Move ``rgb`` toward grey (its max in every channel) until every channel ≤ the sum of the others.

    That is the condition for non-negative C, M, Y coefficients. Returns (rgb, t) with t the
    fraction of grey mixed in (0: unchanged).
    """
    rgb = np.clip(np.asarray(rgb, float), 0.0, None)
    grey = np.full(3, rgb.max())
    # excess_k(t) = c_k - (sum - c_k) = 2 c_k - sum, linear in t; need ≤ 0 for all k
    t_needed = 0.0
    for k in range(3):
        e0 = 2 * rgb[k] - rgb.sum()
        e1 = 2 * grey[k] - grey.sum()  # = -max < 0
        if e0 > 0:
            t_needed = max(t_needed, e0 / (e0 - e1))
    out = (1 - t_needed) * rgb + t_needed * grey
    # tiny negative coefficients from rounding would break "exactly non-negative"
    coeffs = np.clip(rgb_to_cmy_coefficients(out), 0.0, None)
    return CMY_IN_RGB.T @ coeffs, float(t_needed)


def munsell_display_rgb(hue: str, display: str = DEFAULT_DISPLAY) -> np.ndarray:
    """Linear display RGB (max 1, clipped to the display gamut) of ``5<hue> 6/10``."""
    xyY = colour.notation.munsell_colour_to_xyY(f"5{hue} {MUNSELL_VALUE_CHROMA}")
    rgb = np.linalg.solve(display_rgb_to_xyz(display), colour.xyY_to_XYZ(xyY))
    rgb = np.clip(rgb, 0.0, None)
    return rgb / rgb.max()


def white_response(spectrum: np.ndarray, sensitivities: np.ndarray) -> np.ndarray:
    """Camera RGB of a perfect white reflector under ``spectrum``."""
    return camera_response(spectrum, sensitivities)


@functools.lru_cache(maxsize=8)
def select_led_peaks(
    count: int = 12,
    candidates: Tuple[float, ...] = CANDIDATE_LED_PEAKS_NM,
    targets: Tuple[str, ...] = ("LED-B3", "A", "D65", "FL2"),
    half_width_nm: float = DEFAULT_LED_HALF_WIDTH_NM,
) -> Tuple[float, ...]:
    """Choose ``count`` LED peaks from ``candidates``: the two ends, then greedily the LED that most
    reduces the mean predicted response error (``fit_light``, response metric) of ``targets``."""
    if count > len(candidates) or count < 2:
        raise ValueError(f"cannot choose {count} LEDs from {len(candidates)} candidates")
    spectra = {p: single_led(p, half_width_nm) for p in candidates}
    target_spectra = [named_light(t) for t in targets]
    config = LightFitConfig()

    def cost(peaks):
        primaries = np.stack([spectra[p] for p in peaks])
        total = 0.0
        for target in target_spectra:
            fit = fit_light(target, primaries, config, warn=False)
            total += max(fit.response_error_reflective, fit.response_error_fluorescent)
        return total / len(target_spectra)

    chosen = [min(candidates), max(candidates)]
    while len(chosen) < count:
        best = min((p for p in candidates if p not in chosen), key=lambda p: cost(sorted(chosen + [p])))
        chosen.append(best)
    return tuple(sorted(chosen))


def _hemisphere_positions(radius: float, rings: Sequence[Tuple[float, int]], zenith: bool, centre) -> np.ndarray:
    positions = []
    for ring_index, (elevation_deg, count) in enumerate(rings):
        elevation = np.radians(elevation_deg)
        for i in range(count):
            # stagger alternate rings so emitters do not line up
            azimuth = 2 * np.pi * (i + 0.5 * (ring_index % 2)) / count
            positions.append([np.cos(azimuth) * np.cos(elevation), np.sin(azimuth) * np.cos(elevation), np.sin(elevation)])
    if zenith:
        positions.append([0.0, 0.0, 1.0])
    return np.asarray(positions) * radius + np.asarray(centre, float)


def _filtered(base: np.ndarray, transmittance: np.ndarray) -> np.ndarray:
    return base * np.clip(transmittance, 0.0, 1.0)


def _logistic(edge_nm: float, width_nm: float, rising: bool = True) -> np.ndarray:
    x = (WAVELENGTHS_NM - edge_nm) / width_nm
    return 1.0 / (1.0 + np.exp(-x if rising else x))


def colour_filters() -> Dict[str, np.ndarray]:
    """Idealised coloured-glass filters (transmittance on the grid) for the coloured bulbs."""
    return {
        "red": _logistic(600.0, 12.0),
        "green": np.exp(-0.5 * ((WAVELENGTHS_NM - 530.0) / 30.0) ** 2),
        "blue": np.exp(-0.5 * ((WAVELENGTHS_NM - 450.0) / 22.0) ** 2) + 0.01,
    }


# --------------------------------------------------------------------------------------------
# rigs


def display_rig(
    sensitivities: np.ndarray,
    display: str = DEFAULT_DISPLAY,
    filtered_lights: bool = False,
    samples: Tuple[int, int] = (6, 4),
) -> Rig:
    """The colour-display rig (see the module docstring)."""
    centre = np.array([0.0, -2.2, 0.85])
    target = np.array([0.0, 0.0, 0.25])
    width, height = 0.60, 0.34  # a 27" 16:9 panel, metres
    normal = (target - centre) / np.linalg.norm(target - centre)
    right = np.cross(normal, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, normal)
    nu, nv = samples
    su = ((np.arange(nu) + 0.5) / nu - 0.5) * width
    sv = ((np.arange(nv) + 0.5) / nv - 0.5) * height
    positions = np.array([centre + a * right + b * up for b in sv for a in su])
    emitters = EmitterSet(
        "rig",
        positions,
        np.full(len(positions), width * height / len(positions)),
        normals=np.tile(normal, (len(positions), 1)),
        description=f"{display} panel {width}×{height} m at {centre.tolist()}, {nu}×{nv} samples, Lambertian",
    )

    primaries = ["C", "M", "Y"]
    primary_spectra = np.stack([display_light(p, display) for p in primaries])
    lights: Dict[str, RigLight] = {}
    for name in ("C", "M", "Y", "R", "G", "B", "W"):
        rgb = np.array({"R": (1, 0, 0), "G": (0, 1, 0), "B": (0, 0, 1), "C": (0, 1, 1), "M": (1, 0, 1), "Y": (1, 1, 0), "W": (1, 1, 1)}[name], float)
        coefficients = rgb_to_cmy_coefficients(rgb)
        lights[name] = RigLight(
            name,
            display_light(name, display),
            coefficients=coefficients,
            description=f"display {name} (RGB {rgb.astype(int).tolist()})",
        )
    test_lights = []
    for hue in MUNSELL_TEST_HUES:
        rgb, t = desaturate_into_cmy_cone(munsell_display_rgb(hue, display))
        coefficients = np.clip(rgb_to_cmy_coefficients(rgb), 0.0, None)
        # build the spectrum from the coefficients so it is the exact combination
        lights[hue] = RigLight(
            hue,
            coefficients @ primary_spectra,
            coefficients=coefficients,
            description=f"Munsell 5{hue} {MUNSELL_VALUE_CHROMA} on the display, RGB {np.round(rgb, 4).tolist()} ({t:.0%} toward white)",
        )
        test_lights.append(hue)
    test_lights.append("W")
    if filtered_lights:
        d65 = named_light("D65")
        w_response = white_response(lights["W"].spectrum, sensitivities).max()
        for hue in MUNSELL_TEST_HUES:
            spectrum = _filtered(d65, munsell_reflectance(f"5{hue} {MUNSELL_VALUE_CHROMA}"))
            spectrum *= w_response / white_response(spectrum, sensitivities).max()
            name = f"{hue}-filter"
            lights[name] = RigLight(
                name,
                spectrum,
                description=f"D65 through a 5{hue} {MUNSELL_VALUE_CHROMA} filter, from the display's position (not a display light)",
            )
            test_lights.append(name)
    return Rig(
        name="display",
        primaries=primaries,
        primary_spectra=primary_spectra,
        emitter_sets={"rig": emitters},
        lights=lights,
        test_lights=test_lights,
        white_light="W",
        blue_light="B",
        baseline_white=lights["W"],
        baseline_rgb=[lights["R"], lights["G"], lights["B"]],
        camera_azimuth_deg=(-60.0, 60.0),
        camera_elevation_deg=(12.0, 45.0),
        camera_radius=(1.8, 2.2),
        backdrop="wall",
        description=f"colour display ({display}) in front of the scene; primaries C, M, Y",
        contact_lights=(("PB", lights["PB"].spectrum), ("UV 365nm*", single_led(365.0))),  # * not a display light
    )


def led_name(peak_nm: float) -> str:
    return f"led{peak_nm:g}"


def lightstage_rig(
    sensitivities: np.ndarray,
    led_peaks_nm: Optional[Sequence[float]] = None,
    num_leds: int = 12,
    single_bulb: bool = False,
    half_width_nm: float = DEFAULT_LED_HALF_WIDTH_NM,
) -> Rig:
    """The LED light-stage rig (see the module docstring)."""
    peaks = tuple(sorted(led_peaks_nm)) if led_peaks_nm else select_led_peaks(num_leds, half_width_nm=half_width_nm)
    if len(peaks) < 3:
        raise ValueError(f"the light stage needs at least 3 LED peaks, got {peaks}")
    centre = np.array([0.0, 0.0, 0.2])
    positions = _hemisphere_positions(2.4, [(15.0, 8), (40.0, 8), (65.0, 4)], zenith=True, centre=[0.0, 0.0, 0.0])
    normals = centre - positions
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    emitter_sets = {
        "rig": EmitterSet(
            "rig",
            positions,
            np.full(len(positions), 1.0 / len(positions)),
            normals=normals,
            description=f"{len(positions)} positions on a 2.4 m hemisphere, every LED peak at each, aimed at the centre",
        )
    }
    primaries = [led_name(p) for p in peaks]
    primary_spectra = np.stack([single_led(p, half_width_nm) for p in peaks])
    lights: Dict[str, RigLight] = {}
    for i, (name, peak) in enumerate(zip(primaries, peaks)):
        coefficients = np.zeros(len(peaks))
        coefficients[i] = 1.0
        lights[name] = RigLight(name, primary_spectra[i], coefficients=coefficients, description=f"{peak:g} nm LED, half width {half_width_nm:g} nm")

    # test lights: as bright on a white reflector (brightest channel) as the brightest primary
    reference = max(white_response(s, sensitivities).max() for s in primary_spectra)

    def scaled(spectrum):
        return spectrum * reference / white_response(spectrum, sensitivities).max()

    base = {
        "LED-B3": (named_light("LED-B3"), "white LED (CIE LED-B3)"),
        "A": (named_light("A"), "CIE A (incandescent)"),
        "D65": (named_light("D65"), "CIE D65 (daylight)"),
        "FL2": (named_light("FL2"), "CIE FL2 (cool white fluorescent tube)"),
    }
    for colour_name, transmittance in colour_filters().items():
        base[f"{colour_name}-bulb"] = (_filtered(named_light("A"), transmittance), f"incandescent (A) through a {colour_name} filter")
    test_lights = []
    for name, (spectrum, description) in base.items():
        lights[name] = RigLight(name, scaled(spectrum), description=description + ", from the stage's LED positions")
        test_lights.append(name)
    if single_bulb:
        emitter_sets["bulb"] = EmitterSet(
            "bulb",
            np.array([[1.2, -1.6, 2.0]]),
            np.array([1.0]),
            description="one isotropic bulb at (1.2, -1.6, 2.0)",
        )
        for name, (spectrum, description) in base.items():
            bulb_name = f"{name}@bulb"
            lights[bulb_name] = RigLight(bulb_name, scaled(spectrum), emitters="bulb", description=description + ", from a single bulb")
            test_lights.append(bulb_name)

    def nearest(target_nm):
        return primaries[int(np.argmin(np.abs(np.asarray(peaks) - target_nm)))]

    rgb_names = [nearest(630.0), nearest(530.0), nearest(450.0)]
    white_coefficients = np.array([1.0 if p in rgb_names else 0.0 for p in primaries])
    baseline_white = RigLight(
        "+".join(rgb_names),
        white_coefficients @ primary_spectra,
        coefficients=white_coefficients,
        description="three LEDs on at once (white-light baseline)",
    )
    return Rig(
        name="lightstage",
        primaries=primaries,
        primary_spectra=primary_spectra,
        emitter_sets=emitter_sets,
        lights=lights,
        test_lights=test_lights,
        white_light="D65",
        blue_light="blue-bulb",
        baseline_white=baseline_white,
        baseline_rgb=[lights[n] for n in rgb_names],
        camera_azimuth_deg=(-180.0, 180.0),
        camera_elevation_deg=(10.0, 60.0),
        camera_radius=(1.7, 2.1),
        backdrop="floor",
        description=f"light stage, {len(peaks)} LED peaks {', '.join(f'{p:g}' for p in peaks)} nm",
        contact_lights=(("led450", single_led(450.0)), ("led365", single_led(365.0))),
    )


def add_test_lights(rig: Rig, names: Sequence[str], sensitivities: np.ndarray) -> None:
    """Append test lights to ``rig``: its own lights by name, or named lights (``named_light``) from its
    emitters, scaled so a white reflector's brightest channel matches the rig's white light."""
    reference = white_response(rig.light(rig.white_light).spectrum, sensitivities).max()
    for name in names:
        if name in rig.test_lights:
            continue
        if name not in rig.lights:
            spectrum = named_light(name)
            spectrum = spectrum * reference / white_response(spectrum, sensitivities).max()
            rig.lights[name] = RigLight(name, spectrum, description=f"{name} from the rig's emitters (scaled to {rig.white_light})")
        rig.test_lights.append(name)


def build_rig(name: str, sensitivities: np.ndarray, **kwargs) -> Rig:
    """The synthetic rig of a rig of ``fluonerf_ns.rigs.RIGS`` by name (its builder, e.g. ``display_rig``;
    keyword arguments go to it, after the entry's fixed ones)."""
    entry = rig_entry(name)
    rig = load(entry.synth)(sensitivities, **{**entry.synth_keywords, **kwargs})
    rig.name = name
    return rig
