"""The relighting panel in a real browser.

A small model is trained with ``ns-train`` on CPU, nerfstudio's viewer is started on it in this
process (as ``ns-viewer --load-config`` does, bound to 127.0.0.1), and headless Chromium moves the
LED-peak slider in the page from blue to red. The screenshots must change the way the
coefficients predict: the primaries are screenshot one at a time through the viewer's output
dropdown, recomposed with the weights the page shows after each slider move, and compared with
the relit screenshots (mean colours of regions away from the GUI panel). Screenshots are kept in
``test-artifacts/viewer/``.

Needs Debian's ``chromium`` and ``chromium-driver`` and the ``selenium`` package (skipped without
them unless ``FLUONERF_REQUIRE_BROWSER=1``). See /work/shared/notes/browser-testing.md for the
browser facts this relies on.
"""

from __future__ import annotations

import base64
import contextlib
import io
import json
import os
import re
import shutil
import signal
import socket
import tarfile
import tempfile
import threading
import time
from pathlib import Path
from typing import Dict, Iterator, List, Optional, Sequence, Tuple

import numpy as np
import pytest

from fluonerf_ns.data.image_io import linear_to_srgb, srgb_to_linear, write_linear_png16
from fluonerf_ns.spectra.camera import camera_response, camera_sensitivities
from fluonerf_ns.spectra.lights import display_light
from fluonerf_ns.viewer.panel import LABEL_PEAK, weight_label
from fluonerf_ns.viewer.relight import LED_PEAK_RANGE_NM
from tests.tiny_dataset import write_tiny_dataset
from tests.trained_model import train_with_ns_train

CHROMIUM = Path("/usr/lib/chromium/chromium")  # the real binary: the /usr/bin wrapper misreads /dev/shm here
CHROMEDRIVER = Path("/usr/bin/chromedriver")
ARTIFACTS = Path(__file__).resolve().parents[1] / "test-artifacts" / "viewer"
TIME_LIMIT_S = 170  # the whole test, training included
PAGE_SIZE = (1200, 800)
#: the part of the page (x, y, width, height) screenshot while polling: the 3D view away from the
#: GUI panel (right), the title bar and the axes gizmo (bottom left)
VIEW_CLIP = (120, 140, 700, 520)
#: regions (x0, y0, x1, y1) of that clip whose mean colours are compared
REGIONS = {"left": (0, 0, 340, 520), "right": (360, 0, 700, 520)}
PRIMARIES = ("C", "M", "Y")
BLUE_NM, RED_NM = 450.0, 630.0

CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--enable-unsafe-swiftshader",
    "--disable-dev-shm-usage",
)


def browser_missing() -> Optional[str]:
    try:
        import selenium  # noqa: F401
    except ImportError:
        return "selenium is not installed (pip install selenium)"
    for path in (CHROMIUM, CHROMEDRIVER):
        if not path.exists():
            return f"{path} not found (apt-get install chromium chromium-driver)"
    return None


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


def run_with_timeout(function, seconds: float) -> None:
    """Run a clean-up step in a thread and give up on it after ``seconds``."""
    thread = threading.Thread(target=function, daemon=True)
    thread.start()
    thread.join(seconds)


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class ViserIcons:
    """viser 0.2.7 scans its 70 000-member icon tarball once per icon (about 1 s each on a loaded
    2-core machine, 17 icons for nerfstudio's GUI). This reads the member list once and returns the
    same SVG text; the test patches it in to keep its time bound, nothing else changes."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._tar: Optional[tarfile.TarFile] = None
        self._svgs: Dict[str, str] = {}

    def load(self) -> None:
        from viser._icons import ICONS_DIR

        with self._lock:
            if self._tar is None:
                self._tar = tarfile.open(ICONS_DIR / "tabler-icons.tar")
                self._tar.getmembers()

    def __call__(self, icon_name: str) -> str:
        self.load()
        with self._lock:
            if icon_name not in self._svgs:
                assert self._tar is not None
                member = self._tar.extractfile(f"{icon_name}.svg")
                assert member is not None
                self._svgs[icon_name] = member.read().decode("utf-8")
            return self._svgs[icon_name]

    def close(self) -> None:
        if self._tar is not None:
            self._tar.close()


def warm_up(icons: ViserIcons) -> None:
    """Imports and reads the viewer needs, done while ns-train runs (CPU time off the critical path)."""
    import nerfstudio.utils.eval_utils  # noqa: F401
    import nerfstudio.viewer.viewer  # noqa: F401
    import plotly.graph_objects  # noqa: F401

    icons.load()


# ------------------------------------------------------------------------------------------------
# the viewer, in this process


@contextlib.contextmanager
def running_viewer(config_path: Path) -> Iterator[Tuple[object, str]]:
    """nerfstudio's viewer on a trained run, set up as ``ns-viewer --load-config`` does."""
    from nerfstudio.utils.eval_utils import eval_setup
    from nerfstudio.viewer.viewer import Viewer

    config, pipeline, _, step = eval_setup(config_path, eval_num_rays_per_chunk=None, test_mode="test")
    config.viewer.websocket_host = "127.0.0.1"
    config.viewer.websocket_port = free_port()
    config.viewer.image_format = "png"  # lossless frames: colours can be compared closely
    config.viewer.max_num_display_images = 0  # no training-camera frustums over the view
    viewer = Viewer(
        config.viewer,
        log_filename=config.get_base_dir() / config.viewer.relative_log_filename,
        datapath=pipeline.datamanager.get_datapath(),
        pipeline=pipeline,
        train_lock=threading.Lock(),
    )
    try:
        viewer.init_scene(
            train_dataset=pipeline.datamanager.train_dataset,
            train_state="completed",
            eval_dataset=pipeline.datamanager.eval_dataset,
        )
        viewer.update_scene(step=step)
        yield viewer, f"http://127.0.0.1:{config.viewer.websocket_port}"
    finally:
        for machine in list(viewer.render_statemachines.values()):
            machine.running = False
        run_with_timeout(viewer.viser_server.stop, 10)


def start_chromium():
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    profile = tempfile.mkdtemp(prefix="fluonerf-chromium-")
    options = webdriver.ChromeOptions()
    options.binary_location = str(CHROMIUM)
    for flag in CHROMIUM_FLAGS:
        options.add_argument(flag)
    options.add_argument(f"--user-data-dir={profile}")
    driver = webdriver.Chrome(options=options, service=Service(str(CHROMEDRIVER)))
    driver.set_page_load_timeout(60)
    driver.set_script_timeout(20)
    width, height = PAGE_SIZE
    driver.execute_cdp_cmd(
        "Emulation.setDeviceMetricsOverride", {"width": width, "height": height, "deviceScaleFactor": 1, "mobile": False}
    )
    return driver, profile


@contextlib.contextmanager
def headless_chromium(also=None) -> Iterator:
    """Starts Chromium (then runs ``also``) in the background, overlapping training; the yielded
    function waits for both."""
    result: Dict[str, object] = {}

    def start():
        try:
            result["driver"], result["profile"] = start_chromium()
            if also is not None:
                also()
        except BaseException as error:  # handed to the test by get_driver
            result["error"] = error

    thread = threading.Thread(target=start, daemon=True)
    thread.start()

    def get_driver(timeout: float = 60.0):
        thread.join(timeout)
        if "error" in result:
            raise result["error"]  # type: ignore[misc]
        if "driver" not in result:
            raise TimeoutError(f"Chromium did not start within {timeout:.0f} s")
        return result["driver"]

    try:
        yield get_driver
    finally:
        thread.join(30)
        if "driver" in result:
            run_with_timeout(result["driver"].quit, 20)  # type: ignore[attr-defined]
        if "profile" in result:
            shutil.rmtree(result["profile"], ignore_errors=True)  # type: ignore[arg-type]


# ------------------------------------------------------------------------------------------------
# the page


STATUS_JS = (
    "const ps = [...document.querySelectorAll('p')].filter(p => p.textContent.includes('weights:'));"
    "return ps.length ? ps[0].textContent : null;"
)
RESOLUTION_JS = (
    "const ps = [...document.querySelectorAll('p')].filter(p => p.textContent.includes('Resolution:'));"
    "return ps.length ? ps[0].textContent : null;"
)


class Page:
    """The viser page, driven through its DOM (labels find the controls; ids are random)."""

    def __init__(self, driver, url: str) -> None:
        self.driver = driver
        self.url = url

    def open(self, timeout: float = 60.0) -> None:
        """Load the page and wait for the viewer's and the panel's controls."""
        from selenium.webdriver.common.by import By

        self.driver.get(self.url)
        for label in ("Max res", LABEL_PEAK):
            self.wait_for(
                lambda: self.driver.find_elements(By.XPATH, f"//label[normalize-space()='{label}']"), timeout, label
            )

    def wait_for(self, condition, timeout: float, what: str, poll: float = 0.2):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            value = condition()
            if value:
                return value
            time.sleep(poll)
        raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")

    def status(self) -> Optional[str]:
        return self.driver.execute_script(STATUS_JS)

    def resolution(self) -> Optional[str]:
        text = self.driver.execute_script(RESOLUTION_JS) or ""
        match = re.search(r"Resolution:\s*(\d+)x(\d+)px", text)
        return None if match is None else f"{match.group(1)}x{match.group(2)}"

    def weights(self) -> np.ndarray:
        """The weights the panel shows (its status line, 4 significant digits)."""
        text = self.status() or ""
        values = [float(re.search(rf"\b{name} ([0-9.e+-]+)", text.split("weights:", 1)[1]).group(1)) for name in PRIMARIES]
        return np.array(values)

    def control_root(self, label: str):
        from selenium.webdriver.common.by import By

        element = self.driver.find_element(By.XPATH, f"//label[normalize-space()='{label}']")
        return self.driver.find_element(By.ID, element.get_attribute("for"))

    def slider_handle(self, label: str):
        from selenium.webdriver.common.by import By

        return self.control_root(label).find_element(By.CSS_SELECTOR, "[role='slider']")

    def slider_value(self, label: str) -> float:
        return float(self.slider_handle(label).get_attribute("aria-valuenow"))

    def press_on_slider(self, label: str, key: str) -> None:
        handle = self.slider_handle(label)
        self.driver.execute_script("arguments[0].focus();", handle)
        handle.send_keys(key)

    def click_slider(self, label: str, value: float, low: float, high: float) -> float:
        """Click the slider's track where ``value`` lies; returns the value the page then shows."""
        from selenium.webdriver.common.action_chains import ActionChains
        from selenium.webdriver.common.by import By

        track = self.control_root(label).find_element(By.CSS_SELECTOR, ".mantine-Slider-track")
        offset = ((value - low) / (high - low) - 0.5) * track.size["width"]
        ActionChains(self.driver).move_to_element_with_offset(track, int(round(offset)), 0).click().perform()
        return self.slider_value(label)

    def choose(self, label: str, option: str) -> None:
        """Pick an option of a dropdown (Mantine Select)."""
        from selenium.webdriver.common.by import By

        self.control_root(label).click()
        xpath = f"//*[@role='option'][normalize-space()='{option}']"
        choice = self.wait_for(
            lambda: next((o for o in self.driver.find_elements(By.XPATH, xpath) if o.is_displayed()), None),
            10,
            f"option {option!r} of {label!r}",
        )
        choice.click()

    def screenshot(self, clip: bool = True) -> np.ndarray:
        """The view (``VIEW_CLIP``, fast) or the whole page, as floats in [0, 1]."""
        from PIL import Image

        if clip:
            x, y, width, height = VIEW_CLIP
            shot = self.driver.execute_cdp_cmd(
                "Page.captureScreenshot",
                {"format": "png", "clip": {"x": x, "y": y, "width": width, "height": height, "scale": 1}},
            )
            data = base64.b64decode(shot["data"])
        else:
            data = self.driver.get_screenshot_as_png()
        return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"), dtype=np.float64) / 255.0

    def keep(self, name: str) -> Path:
        """Save a screenshot of the whole page as a test artifact."""
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        path = ARTIFACTS / name
        path.write_bytes(self.driver.get_screenshot_as_png())
        return path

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


def test_led_slider_relights_the_view_in_the_browser(tmp_path, monkeypatch):
    missing = browser_missing()
    if missing:
        if os.environ.get("FLUONERF_REQUIRE_BROWSER") == "1":
            pytest.fail(missing)
        pytest.skip(missing)
    import viser._gui_api
    import viser._gui_handles
    from selenium.webdriver.common.keys import Keys

    icons = ViserIcons()
    monkeypatch.setattr(viser._gui_api, "svg_from_icon", icons)
    monkeypatch.setattr(viser._gui_handles, "svg_from_icon", icons)
    timings: Dict[str, float] = {}
    started = time.monotonic()

    def mark(name: str) -> None:
        timings[name] = round(time.monotonic() - started, 2)

    with hard_time_limit(TIME_LIMIT_S), headless_chromium(also=lambda: warm_up(icons)) as get_driver:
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
            page = Page(driver, url)
            page.open()
            mark("page_loaded_s")

            # CPU rendering: the smallest resolution the viewer offers (Max res slider, in the page)
            page.press_on_slider("Max res", Keys.HOME)
            assert page.slider_value("Max res") == 64
            resolution = page.wait_for(
                lambda: (page.resolution() or "").startswith("64x") and page.resolution(), 60, "a 64 px frame"
            )
            white, _ = page.settled(None, resolution)
            page.keep("00_white_light.png")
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
                shot, changed_after = page.settled(previous, resolution)
                timings[f"{name}_light_change_visible_s"] = round(changed_after, 3)
                timings[f"{name}_light_change_settled_s"] = round(time.monotonic() - clicked, 3)
                weights = page.weights()
                slider_weights = np.array([page.slider_value(weight_label(p)) for p in PRIMARIES])
                results[name] = (shot, weights)
                page.keep(f"02_led_{name}_{shown:.0f}nm.png")
                previous = shot
                # the weight sliders follow the light (to their step)
                np.testing.assert_allclose(slider_weights, weights, atol=0.03)
            status = page.status() or ""
    mark("total_s")
    icons.close()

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
