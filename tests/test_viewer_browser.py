"""The relighting panel in a real browser.

A small model is trained with ``ns-train`` on CPU, nerfstudio's viewer is started on it in this
process (as ``ns-viewer --load-config`` does, but bound to 127.0.0.1), and headless Chromium moves the
LED-peak slider in the page from blue to red. The screenshots must change the way the
coefficients predict: the primaries are screenshot one at a time through the viewer's output
dropdown, recomposed with the weights the page shows after each slider move, and compared with
the relit screenshots (mean colours of regions away from the GUI panel). Screenshots are kept in
``test-artifacts/viewer/``.

Needs Debian's ``chromium`` and ``chromium-driver`` and the ``selenium`` package (skipped without
them unless ``FLUONERF_REQUIRE_BROWSER=1``); see ``tests/helpers/browser.py``.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import time
from pathlib import Path
from typing import Dict, Iterator, List, Optional, Sequence, Tuple

import numpy as np
import pytest

from fluonerf_ns.data.image_io import linear_to_srgb, srgb_to_linear, write_linear_png16
from fluonerf_ns.spectra.camera import camera_response, camera_sensitivities
from fluonerf_ns.spectra.lights import display_light
from tests.helpers.browser import Page, browser_missing, headless_chromium, patched_viser_icons, running_viewer, warm_up
from fluonerf_ns.viewer.panel import LABEL_PEAK, weight_label
from fluonerf_ns.viewer.relight import LED_PEAK_RANGE_NM
from tests.tiny_dataset import write_tiny_dataset
from tests.trained_model import train_with_ns_train

ARTIFACTS = Path(__file__).resolve().parents[1] / "test-artifacts" / "viewer"
TIME_LIMIT_S = 175  # the whole test, training included (under 3 minutes)
PAGE_SIZE = (1200, 800)
#: the part of the page (x, y, width, height) screenshot while polling: the 3D view away from the
#: GUI panel (right), the title bar and the axes gizmo (bottom left)
VIEW_CLIP = (120, 140, 700, 520)
#: regions (x0, y0, x1, y1) of that clip whose mean colours are compared
REGIONS = {"left": (0, 0, 340, 520), "right": (360, 0, 700, 520)}
PRIMARIES = ("C", "M", "Y")
BLUE_NM, RED_NM = 450.0, 630.0


# ------------------------------------------------------------------------------------------------
# a small scene whose primaries have distinct colours


def write_coloured_dataset(root: Path, size: int = 24) -> Path:
    """The tiny display-rig data set, with each image the camera's view of a grey, smoothly shaded
    reflector under that frame's light (so that C, M and Y images are cyan, magenta and yellow)."""
    write_tiny_dataset(root, num_frames=6, size=size)
    meta = json.loads((root / "transforms.json").read_text())
    sensitivities = camera_sensitivities()
    scale = 0.7 / camera_response(display_light("W"), sensitivities).max()
    yy, xx = np.mgrid[0:size, 0:size] / size
    shade = 0.75 + 0.25 * np.cos(2 * np.pi * xx) * np.cos(2 * np.pi * yy)
    for frame in meta["frames"]:
        light = frame["light"]
        channel = light if isinstance(light, str) else "W"  # the test frame is the display's white
        colour = camera_response(display_light(channel), sensitivities) * scale
        write_linear_png16(root / frame["file_path"], shade[..., None] * colour)
    return root


# ------------------------------------------------------------------------------------------------
# hard limits


@contextlib.contextmanager
def hard_time_limit(seconds: int) -> Iterator[None]:
    """Raise TimeoutError in the main thread after ``seconds`` (interrupts blocking calls too)."""

    def expire(signum, frame):
        raise TimeoutError(f"the browser test ran past its {seconds} s limit")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


# ------------------------------------------------------------------------------------------------
# the page


class RelightPage(Page):
    """The viewer's page with the relighting panel."""

    def status(self) -> Optional[str]:
        return self.paragraph("weights:")

    def weights(self) -> np.ndarray:
        """The weights the panel shows (its status line, 4 significant digits)."""
        text = (self.status() or "").split("weights:", 1)[1]
        return np.array([float(re.search(rf"\b{name} ([0-9.e+-]+)", text).group(1)) for name in PRIMARIES])

    def settled(self, previous: Optional[np.ndarray], resolution: str, timeout: float = 30.0) -> Tuple[np.ndarray, float]:
        """Poll screenshots until the view shows a frame at ``resolution`` that differs from
        ``previous`` (if given) and has stopped changing. Returns it and the seconds it took to
        change; an image that never changes is returned after ``timeout`` (the test then fails on
        its colours, not here)."""
        start = time.monotonic()
        changed_after = None
        last, steady = None, 0
        while time.monotonic() - start < timeout:
            shot = self.screenshot()
            means = region_means(shot)
            if previous is not None and changed_after is None:
                if max_difference(means, region_means(previous)) > 0.004:
                    changed_after = time.monotonic() - start
            if last is not None and max_difference(means, region_means(last)) < 0.002 and self.resolution() == resolution:
                steady += 1
            else:
                steady = 0
            last = shot
            if steady >= 2 and (previous is None or changed_after is not None):
                return shot, (changed_after or 0.0)
            time.sleep(0.15)
        return last, float("nan")


def region_means(image: np.ndarray) -> Dict[str, np.ndarray]:
    return {name: image[y0:y1, x0:x1].reshape(-1, 3).mean(axis=0) for name, (x0, y0, x1, y1) in REGIONS.items()}


def max_difference(a: Dict[str, np.ndarray], b: Dict[str, np.ndarray]) -> float:
    return max(float(np.abs(a[k] - b[k]).max()) for k in a)


def predicted_screenshot(primaries: Sequence[np.ndarray], weights: np.ndarray) -> np.ndarray:
    """What the view should show under ``weights``: the primaries' screenshots decoded to linear,
    weighted, summed and encoded again (per pixel)."""
    linear = sum(w * srgb_to_linear(shot) for w, shot in zip(weights, primaries))
    return linear_to_srgb(linear)


def red_blue_ratio(image: np.ndarray) -> float:
    """Red over blue of the mean linear colour of the regions."""
    colour = np.mean(list(region_means(srgb_to_linear(image)).values()), axis=0)
    return float(colour[0] / max(colour[2], 1e-6))


def save(image: np.ndarray, name: str) -> Path:
    from PIL import Image

    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    path = ARTIFACTS / name
    Image.fromarray(np.round(np.clip(image, 0, 1) * 255).astype(np.uint8)).save(path)
    return path


# ------------------------------------------------------------------------------------------------


def test_led_slider_relights_the_view_in_the_browser(tmp_path):
    missing = browser_missing()
    if missing:
        if os.environ.get("FLUONERF_REQUIRE_BROWSER") == "1":
            pytest.fail(missing)
        pytest.skip(missing)
    from selenium.webdriver.common.keys import Keys

    timings: Dict[str, float] = {}
    started = time.monotonic()

    def mark(name: str) -> None:
        timings[name] = round(time.monotonic() - started, 2)
        print(f"[viewer browser test] {name} {timings[name]}", flush=True)

    with contextlib.ExitStack() as stack:
        stack.enter_context(hard_time_limit(TIME_LIMIT_S))
        icons = stack.enter_context(patched_viser_icons())  # same icons, read faster (see ViserIcons)
        get_driver = stack.enter_context(headless_chromium(PAGE_SIZE, also=lambda: warm_up(icons)))
        data = write_coloured_dataset(tmp_path / "scene")
        config_path = train_with_ns_train(
            data,
            tmp_path / "runs",
            iterations=15,
            extra=["--pipeline.model.num-nerf-samples-per-ray", "8", "--pipeline.model.num-proposal-samples-per-ray", "16", "8"],
        )
        mark("trained_s")
        driver = get_driver()
        mark("browser_up_s")
        with running_viewer(config_path) as (viewer, url):
            mark("viewer_up_s")
            panel = viewer.get_model().relighting_panel
            page = RelightPage(driver, url, clip=VIEW_CLIP)
            page.open(labels=("Max res", LABEL_PEAK))
            mark("page_loaded_s")

            # CPU rendering: the smallest resolution the viewer offers (Max res slider, in the page)
            page.press_on_slider("Max res", Keys.HOME)
            assert page.slider_value("Max res") == 64
            resolution = page.wait_for(
                lambda: (page.resolution() or "").startswith("64x") and page.resolution(), 60, "a 64 px frame"
            )
            white, _ = page.settled(None, resolution)
            page.keep(ARTIFACTS / "00_white_light.png")
            mark("first_64px_frame_s")

            # each primary alone, through the viewer's output dropdown
            primaries: List[np.ndarray] = []
            previous = white
            for name in PRIMARIES:
                page.choose("Output type", f"primary_{name}")
                shot, _ = page.settled(previous, resolution)
                primaries.append(shot)
                save(shot, f"01_primary_{name}_view.png")
                previous = shot
            page.choose("Output type", "rgb")
            back_to_white, _ = page.settled(previous, resolution)
            assert max_difference(region_means(back_to_white), region_means(white)) < 0.01
            full_renders = panel.frames["full render"]
            mark("primaries_s")

            # the light slider, moved in the page: blue, then red
            results = {}
            previous = back_to_white
            for name, wavelength in (("blue", BLUE_NM), ("red", RED_NM)):
                clicked = time.monotonic()
                shown = page.click_slider(LABEL_PEAK, wavelength, *LED_PEAK_RANGE_NM)
                assert abs(shown - wavelength) < 5, f"the LED slider shows {shown} nm after a click at {wavelength} nm"
                page.wait_for(lambda: f"LED {shown:.0f} nm" in (page.status() or ""), 10, f"the panel to show LED {shown:.0f} nm")
                # a recomposed frame shows within a second; a slider without effect fails below, in time
                shot, changed_after = page.settled(previous, resolution, timeout=10.0)
                timings[f"{name}_light_change_visible_s"] = round(changed_after, 3)
                timings[f"{name}_light_change_settled_s"] = round(time.monotonic() - clicked, 3)
                weights = page.weights()
                slider_weights = np.array([page.slider_value(weight_label(p)) for p in PRIMARIES])
                results[name] = (shot, weights)
                page.keep(ARTIFACTS / f"02_led_{name}_{shown:.0f}nm.png")
                previous = shot
                # the weight sliders follow the light (to their step)
                np.testing.assert_allclose(slider_weights, weights, atol=0.03)
            status = page.status() or ""
    mark("total_s")

    (blue, blue_weights), (red, red_weights) = results["blue"], results["red"]
    predicted = {"blue": predicted_screenshot(primaries, blue_weights), "red": predicted_screenshot(primaries, red_weights)}
    predicted_change = red_blue_ratio(predicted["red"]) / red_blue_ratio(predicted["blue"])
    measured_change = red_blue_ratio(red) / red_blue_ratio(blue)
    report = {
        "timings": timings,
        "weights": {"blue": blue_weights.tolist(), "red": red_weights.tolist()},
        "red_blue_ratio_change": {"measured": measured_change, "predicted": predicted_change},
        "mean_colours": {
            f"{kind}_{name}": {region: value.tolist() for region, value in region_means(image).items()}
            for name in ("blue", "red")
            for kind, image in (("measured", results[name][0]), ("predicted", predicted[name]))
        },
        "frames": dict(panel.frames),
    }
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    (ARTIFACTS / "report.json").write_text(json.dumps(report, indent=1))
    print("viewer browser test:", json.dumps(report["timings"]), json.dumps(report["red_blue_ratio_change"]))

    # no field query for the light changes: the frames were recomposed from the cached primaries
    assert panel.frames["full render"] == full_renders, panel.frames
    assert "recomposed" in status, status
    assert not np.allclose(blue_weights, red_weights, atol=1e-3), "the LED peak did not change the weights"
    # the relit view is the primaries recomposed with the weights the page shows
    for name in ("blue", "red"):
        measured_means, predicted_means = region_means(results[name][0]), region_means(predicted[name])
        for region in REGIONS:
            np.testing.assert_allclose(measured_means[region], predicted_means[region], atol=0.03, err_msg=f"{name}, {region}")
    # moving the peak from blue to red raises the red/blue ratio, as the recomposition predicts
    assert predicted_change > 1.2, f"the primaries predict too small a change ({predicted_change:.3f}) to test"
    assert measured_change > 1.2, f"red/blue ratio changed by {measured_change:.3f} (predicted {predicted_change:.3f})"
    assert abs(np.log(measured_change / predicted_change)) < 0.1, (measured_change, predicted_change)
    assert timings["total_s"] < TIME_LIMIT_S
