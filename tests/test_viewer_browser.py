"""The relighting panel in a real browser.

A small model is trained with ``ns-train`` on CPU, nerfstudio's viewer is started on it in this
process (as ``ns-viewer --load-config`` does, bound to 127.0.0.1), and headless Chromium drives
the panel. The page must open on training camera 0's view at the CPU default resolution, with
White chosen the LED and temperature sliders are hidden; the LED source is chosen (450 nm), its
peak slider moved to 630 nm, then the blackbody source is chosen and 3000 typed into the
temperature's number box key by key (3, 30 and 300 K must never reach the fit). A 3000 K light
must raise red against blue relative to the white light. The screenshots must change the way the
coefficients predict: the primaries are screenshot one at a time through the viewer's output
dropdown, recomposed with the weights the page shows after each slider move, and compared with
the relit screenshots (mean colours of regions away from the GUI panel). The frame the page
decoded for the 630 nm light must be fluonerf-render's frame of the same camera and light (8-bit,
within one code value). Then, while the field is held busy, Max res is raised and the light
changed: the page must get a frame at the new size at once (the cached view upsampled) under the
new light, with no field render for it, and the sharp frame when the field is let go. Screenshots
are kept in ``test-artifacts/viewer/``.

Needs Debian's ``chromium`` and ``chromium-driver`` and the ``selenium`` package (skipped without
them unless ``FLUONERF_REQUIRE_BROWSER=1``); see ``tests/helpers/browser.py``.
"""

from __future__ import annotations

import contextlib
import copy
import json
import os
import re
import signal
import threading
import time
from pathlib import Path
from typing import Dict, Iterator, List, Optional, Sequence, Tuple

import numpy as np
import pytest

from fluonerf_ns.data.image_io import write_linear_png16
from fluonerf_ns.lights.context import LightContext
from fluonerf_ns.lights.spec import parse_light
from fluonerf_ns.render.light_tracks import make_track
from fluonerf_ns.render.trajectory import render_relit_trajectory
from fluonerf_ns.spectra.srgb import linear_to_srgb, srgb_to_linear
from fluonerf_ns.spectra.camera import camera_response, camera_sensitivities
from fluonerf_ns.spectra.lights import display_light
from fluonerf_ns.viewer.controls import CPU_MAX_RES, LABEL_PEAK, LABEL_SOURCE, LABEL_TEMPERATURE, weight_label
from fluonerf_ns.viewer.panel import RelightingPanel
from fluonerf_ns.viewer.relight import LED_PEAK_RANGE_NM, SOURCE_BLACKBODY, SOURCE_LED, TEMPERATURE_RANGE_K
from tests.helpers.browser import (
    Page,
    browser_missing,
    headless_chromium,
    last_frame_pixels,
    observe_frames,
    observed_frames,
    patched_viser_icons,
    running_viewer,
    warm_up,
)
from tests.tiny_dataset import write_tiny_dataset
from tests.trained_model import train_with_ns_train

ARTIFACTS = Path(__file__).resolve().parents[1] / "test-artifacts" / "viewer"
TIME_LIMIT_S = 240  # the whole test, training included (about 3 minutes on 2 idle cores)
PAGE_SIZE = (1200, 800)
#: the part of the page (x, y, width, height) screenshot while polling: the 3D view away from the
#: GUI panel (right), the title bar and the axes gizmo (bottom left)
VIEW_CLIP = (120, 140, 700, 520)
#: regions (x0, y0, x1, y1) of that clip whose mean colours are compared
REGIONS = {"left": (0, 0, 340, 520), "right": (360, 0, 700, 520)}
PRIMARIES = ("C", "M", "Y")
BLUE_NM, RED_NM = 450.0, 630.0
#: least rise of the red/blue ratio under 3000 K against the white light (a white reflector's
#: rises 3.5x under the exact spectrum; the test scene is grey)
WARM_RED_BLUE_GAIN = 1.5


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

    def displayed(self, label: str) -> bool:
        """Whether the control with this label is shown."""
        from selenium.webdriver.common.by import By

        labels = self.driver.find_elements(By.XPATH, f"//label[normalize-space()='{label}']")
        return bool(labels) and labels[0].is_displayed()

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
    return float(colour[0] / max(colour[2], 0.01))  # a floor: blue clipped to 0 under a red light


def save(image: np.ndarray, name: str) -> Path:
    from PIL import Image

    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    path = ARTIFACTS / name
    Image.fromarray(np.round(np.clip(image, 0, 1) * 255).astype(np.uint8)).save(path)
    return path


def pose_if_close(viewer, client, c2w: np.ndarray) -> List[np.ndarray]:
    """[the page's camera-to-world (nerfstudio's convention)] once it is at ``c2w``'s position, else []."""
    try:
        pose = viewer.get_camera_state(client).c2w.numpy()
    except AssertionError:  # no camera from the page yet
        return []
    return [pose] if np.abs(pose[:3, 3] - c2w[:3, 3]).max() < 1e-3 else []


@contextlib.contextmanager
def frames_sent() -> Iterator[List[Tuple[float, float]]]:
    """(start, end) time.monotonic() of every frame the viewer sends (viser's set_background_image:
    the 8-bit image encoded as PNG and queued on the websocket); the real call runs unchanged."""
    from viser._scene_api import SceneApi

    sent: List[Tuple[float, float]] = []
    original = SceneApi.set_background_image

    def timed(self, *args, **kwargs):
        start = time.monotonic()
        result = original(self, *args, **kwargs)
        sent.append((start, time.monotonic()))
        return result

    SceneApi.set_background_image = timed  # type: ignore[method-assign]
    try:
        yield sent
    finally:
        SceneApi.set_background_image = original  # type: ignore[method-assign]


def split_latency(acted: float, visible_after: float, panel, sent: List[Tuple[float, float]]) -> Dict[str, float]:
    """Where the time from the panel's callback (the light change reaching the server) to the new
    frame in the page went (seconds): to the start of the recomposition, the recomposition, nerfstudio's
    colour map and conversion, viser's PNG encoding + queueing, and the rest (websocket, decoding and
    drawing in the page, up to the screenshot that shows it). ``acted``: when selenium's action returned."""
    change = panel.last_change
    frame = panel.last_frame
    after = [s for s in sent if s[0] >= frame.get("finished", 0.0) - 1e-6]
    encode_start, encode_end = after[0] if after else (float("nan"), float("nan"))
    visible = acted + visible_after
    return {
        "callback_to_recomposition": round(frame["finished"] - frame["seconds"] - change, 4),
        "recomposition": round(frame["seconds"], 4),
        "recomposition_to_encoding": round(encode_start - frame["finished"], 4),
        "png_encode_and_queue": round(encode_end - encode_start, 4),
        "sent_to_screenshot": round(visible - encode_end, 4),
        "callback_to_screenshot": round(visible - change, 4),
    }


# ------------------------------------------------------------------------------------------------


def test_led_slider_relights_the_view_in_the_browser(tmp_path):
    missing = browser_missing()
    if missing:
        if os.environ.get("FLUONERF_REQUIRE_BROWSER") == "1":
            pytest.fail(missing)
        pytest.skip(missing)
    from selenium.webdriver.common.keys import Keys

    timings: Dict[str, float] = {}
    latency: Dict[str, Dict[str, float]] = {}
    started = time.monotonic()

    def mark(name: str) -> None:
        timings[name] = round(time.monotonic() - started, 2)
        print(f"[viewer browser test] {name} {timings[name]}", flush=True)

    with contextlib.ExitStack() as stack:
        stack.enter_context(hard_time_limit(TIME_LIMIT_S))
        icons = stack.enter_context(patched_viser_icons())  # same icons, read faster (see ViserIcons)
        get_driver = stack.enter_context(headless_chromium(PAGE_SIZE, also=lambda: warm_up(icons)))
        sent = stack.enter_context(frames_sent())
        data = write_coloured_dataset(tmp_path / "scene")
        config_path = train_with_ns_train(
            data,
            tmp_path / "runs",
            iterations=15,
            extra=["--pipeline.model.num-nerf-samples-per-ray", "8", "--pipeline.model.num-proposal-samples-per-ray", "16", "8"],
        )
        mark("trained_s")
        driver = get_driver()
        observe_frames(driver)  # the frames as the page decodes them
        mark("browser_up_s")
        with running_viewer(config_path) as (viewer, url):
            mark("viewer_up_s")
            panel = viewer.get_model().relighting_panel
            page = RelightPage(driver, url, clip=VIEW_CLIP)
            page.open(labels=("Max res", LABEL_SOURCE))
            mark("page_loaded_s")

            # the page opens on the first training camera's view, at the CPU default resolution
            client = page.wait_for(lambda: next(iter(viewer.viser_server.get_clients().values()), None), 20, "a client")
            opened = page.wait_for(lambda: client.client_id in panel._opened, 20, "the view of training camera 0")
            assert opened and page.slider_value("Max res") == CPU_MAX_RES
            train_c2w = viewer.pipeline.datamanager.train_dataset.cameras.camera_to_worlds[0].double().numpy()
            (view_c2w,) = page.wait_for(lambda: pose_if_close(viewer, client, train_c2w), 20, "the page's camera at training camera 0")
            np.testing.assert_allclose(view_c2w[:3, 3], train_c2w[:3, 3], atol=1e-3)
            np.testing.assert_allclose(view_c2w[:3, 2], train_c2w[:3, 2], atol=1e-3)  # looks the same way

            # CPU rendering: the smallest resolution the viewer offers (Max res slider, in the page)
            page.press_on_slider("Max res", Keys.HOME)
            assert page.slider_value("Max res") == 64
            resolution = page.wait_for(
                lambda: (page.resolution() or "").startswith("64x") and page.resolution(), 60, "a 64 px frame"
            )
            white, _ = page.settled(None, resolution)
            page.keep(ARTIFACTS / "00_white_light.png")
            # the scene fills the view: the trained reflector, not the background
            assert white.mean() > 0.15, white.mean()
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
            white_weights = page.weights()
            full_renders = panel.frames["full render"]
            mark("primaries_s")

            def measured_change(name: str, act) -> Tuple[np.ndarray, np.ndarray]:
                """Do ``act`` in the page, wait for the relit frame; record how long each step took."""
                nonlocal previous
                before = panel.last_change
                act()
                acted = time.monotonic()

                def relit_frame_started() -> bool:
                    frame = panel.last_frame
                    started = frame.get("finished", 0.0) - frame.get("seconds", 0.0)
                    return panel.last_change != before and started >= panel.last_change

                # the change reaches the server, then a frame that started after it is made: a camera
                # event of the page (a resize) can put a slow CPU full render in between, whose frame,
                # composed under the previous light, must not be taken for the relit one
                page.wait_for(relit_frame_started, 90, f"a frame made after the {name} light change", poll=0.02)
                waited = time.monotonic() - acted
                shot, changed_after = page.settled(previous, resolution, timeout=30.0)
                changed_after += waited
                latency[name] = split_latency(acted, changed_after, panel, sent)
                timings[f"{name}_light_change_visible_s"] = round(changed_after, 3)
                weights = page.weights()
                slider_weights = np.array([page.slider_value(weight_label(p)) for p in PRIMARIES])
                # the weight sliders follow, signed (to their step)
                np.testing.assert_allclose(slider_weights, np.clip(weights, -panel._weight_max, panel._weight_max), atol=0.03)
                previous = shot
                page.keep(ARTIFACTS / f"02_{name}.png")
                return shot, weights

            # White chosen: the LED and temperature sliders (another light's state) are hidden
            assert not page.displayed(LABEL_PEAK) and not page.displayed(LABEL_TEMPERATURE)
            results = {}
            # the LED source (its sliders appear, at the 450 nm they hold), then the peak slider moved to 630 nm
            results["blue"] = measured_change("led_450nm", lambda: page.choose(LABEL_SOURCE, SOURCE_LED))
            assert page.displayed(LABEL_PEAK) and not page.displayed(LABEL_TEMPERATURE)
            assert f"LED {BLUE_NM:.0f} nm" in (page.status() or "")

            def click_red() -> None:
                shown = page.click_slider(LABEL_PEAK, RED_NM, *LED_PEAK_RANGE_NM)
                assert abs(shown - RED_NM) < 5, f"the LED slider shows {shown} nm after a click at {RED_NM} nm"

            results["red"] = measured_change("led_630nm", click_red)
            assert f"LED {page.slider_value(LABEL_PEAK):.0f} nm" in (page.status() or "")
            red_led = f"led:{panel.choice.led_peak_nm:g}:{panel.choice.led_half_width_nm:g}"
            red_page = last_frame_pixels(driver)
            red_camera = copy.deepcopy(panel.pusher.view(client.client_id).camera)

            # a blackbody, its temperature typed into the slider's number box key by key: 3, 30 and
            # 300 K are outside the slider's range and must never reach the fit
            page.choose(LABEL_SOURCE, SOURCE_BLACKBODY)
            page.wait_for(lambda: "blackbody 6500 K" in (page.status() or ""), 10, "the blackbody at 6500 K")
            previous, _ = page.settled(previous, resolution, timeout=10.0)
            fitted: List[float] = []
            fit = panel.relighter.light
            panel.relighter.light = lambda choice: fitted.append(choice.blackbody_temperature_K) or fit(choice)  # type: ignore[method-assign]
            results["warm"] = measured_change("blackbody_3000K", lambda: page.type_number(LABEL_TEMPERATURE, "3000"))
            assert "blackbody 3000 K" in (page.status() or ""), page.status()
            assert fitted and min(fitted) >= TEMPERATURE_RANGE_K[0], fitted
            assert len(panel.ignored_inputs) >= 3, panel.ignored_inputs
            status = page.status() or ""
            full_renders_before_max_res = panel.frames["full render"]
            renders_before_max_res = list(panel.full_render_cameras)
            mark("light_changes_s")

            # Max res raised while the field is held busy: a light change shows at the new size at once
            model = viewer.get_model()
            release, held_cameras = threading.Event(), []
            field_outputs = model.field_outputs_for_camera

            def held_field(camera, obb_box=None):
                held_cameras.append(camera)
                release.wait(120)
                return field_outputs(camera, obb_box=obb_box)

            model.field_outputs_for_camera = held_field
            try:
                previews = panel.frames["preview"]
                page.press_on_slider("Max res", Keys.ARROW_RIGHT)
                page.wait_for(lambda: held_cameras, 30, "the field render of the new size")
                held = held_cameras[0]
                held_size = (int(held.width.reshape(-1)[0]), int(held.height.reshape(-1)[0]))
                assert panel.frames["preview"] > previews, "no preview of the cached view at the new size"
                pushed_before = panel.frames["pushed"]
                page.choose(LABEL_SOURCE, SOURCE_LED)  # from the blackbody back to the LED
                page.wait_for(
                    lambda: panel.frames["pushed"] > pushed_before and panel.last_frame.get("version") == panel.light_version,
                    30, "a relit frame while the field renders",
                )
                frame = dict(panel.last_frame)
                assert frame["preview"], frame
                assert abs(frame["size"][0] - held_size[0]) <= 10 and abs(frame["size"][1] - held_size[1]) <= 10, (frame, held_size)
                assert panel.choice.source == SOURCE_LED and "LED" in panel.status_text(), panel.status_text()
                assert panel.frames["full render"] == full_renders_before_max_res  # the field is still held
                page_frames = observed_frames(driver)
                assert page_frames and page_frames[-1].get("size") is not None
                mark("preview_s")
            finally:
                release.set()
                model.field_outputs_for_camera = field_outputs
            page.wait_for(lambda: (page.resolution() or "").startswith("164x"), 60, "the sharp 164 px frame")
            assert panel.frames["full render"] > full_renders_before_max_res
            mark("sharp_s")
    mark("total_s")

    predicted = {name: predicted_screenshot(primaries, weights) for name, (_, weights) in results.items()}
    predicted["white"] = predicted_screenshot(primaries, white_weights)
    ratio = {name: red_blue_ratio(shot) for name, (shot, _) in results.items()}
    ratio["white"] = red_blue_ratio(white)
    report = {
        "timings": timings,
        "latency_s": latency,
        "weights": {name: weights.tolist() for name, (_, weights) in results.items()},
        "red_blue_ratio": ratio,
        "red_blue_ratio_predicted": {name: red_blue_ratio(image) for name, image in predicted.items()},
        "mean_colours": {
            f"{kind}_{name}": {region: value.tolist() for region, value in region_means(image).items()}
            for name in results
            for kind, image in (("measured", results[name][0]), ("predicted", predicted[name]))
        },
        "frames": dict(panel.frames),
        "ignored_inputs": panel.ignored_inputs,
    }
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    (ARTIFACTS / "report.json").write_text(json.dumps(report, indent=1))
    print("viewer browser test:", json.dumps(report["timings"]), json.dumps(report["latency_s"]), json.dumps(ratio))

    # no field query for the light changes: the frames were recomposed from the cached primaries; a full
    # render since can only be of a camera not rendered before (the page resized the view), never a re-query
    rendered_before = set(renders_before_max_res[:full_renders])
    assert not rendered_before & set(renders_before_max_res[full_renders:]), panel.frames
    assert len(renders_before_max_res) - full_renders <= 2, panel.frames  # at most one camera event (low + full res)
    assert panel.frames["pushed"] >= len(results), panel.frames  # the light changes reached the page without the render loop

    # the page shows fluonerf-render's pixels for the same camera and light (8-bit sRGB, within one code value)
    pipeline = viewer.pipeline
    pipeline.model.relighting_panel = RelightingPanel()  # not live: fluonerf-render evaluates the field
    context = LightContext.from_model(pipeline.model)
    track = make_track("red", [parse_light(red_led, context)], context, "radiant")
    rendered: Dict[str, np.ndarray] = {}
    render_relit_trajectory(
        pipeline, red_camera, [track], tmp_path / "red.png", output_format="images", image_format="png",
        show_progress=False, frame_callback=lambda index, track, linear, frame: rendered.setdefault("red", frame),
    )
    assert red_page is not None
    page_image, expected = red_page[1], rendered["red"]
    top = (page_image.shape[0] - expected.shape[0]) // 2
    left = (page_image.shape[1] - expected.shape[1]) // 2
    page_image = page_image[top : top + expected.shape[0], left : left + expected.shape[1]]
    assert page_image.shape == expected.shape, (red_page[1].shape, expected.shape)
    assert int(np.unique(expected).size) > 1, "a flat frame compares nothing"
    difference = np.abs(page_image.astype(int) - expected.astype(int))
    assert difference.max() <= 1, f"the page's frame departs from fluonerf-render's by up to {difference.max()} code values"
    assert "recomposed" in status, status
    blue_weights, red_weights = results["blue"][1], results["red"][1]
    assert not np.allclose(blue_weights, red_weights, atol=1e-3), "the LED peak did not change the weights"
    # the relit view is the primaries recomposed with the weights the page shows
    for name in results:
        measured_means, predicted_means = region_means(results[name][0]), region_means(predicted[name])
        for region in REGIONS:
            np.testing.assert_allclose(measured_means[region], predicted_means[region], atol=0.03, err_msg=f"{name}, {region}")
    # moving the peak from blue to red raises the red/blue ratio, as the recomposition predicts
    predicted_change = red_blue_ratio(predicted["red"]) / red_blue_ratio(predicted["blue"])
    change = ratio["red"] / ratio["blue"]
    assert predicted_change > 1.2, f"the primaries predict too small a change ({predicted_change:.3f}) to test"
    assert change > 1.2, f"red/blue ratio changed by {change:.3f} (predicted {predicted_change:.3f})"
    assert abs(np.log(change / predicted_change)) < 0.1, (change, predicted_change)
    # a 3000 K blackbody raises red against blue relative to the white (viewing) light
    warm_change = ratio["warm"] / ratio["white"]
    assert warm_change > WARM_RED_BLUE_GAIN, f"3000 K: red/blue {warm_change:.3f}x the white light's"
    assert timings["total_s"] < TIME_LIMIT_S
