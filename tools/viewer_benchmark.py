"""Time a light change in the viewer: in process (the panel's own work) or in a real browser (what a user sees).

    python -m tools.viewer_benchmark --load-config outputs/<run>/config.yml [--max-res 512]
    python -m tools.viewer_benchmark --load-config outputs/<run>/config.yml --browser [--browser-max-res 128 512]

``--browser`` starts ``ns-viewer`` on the run (127.0.0.1), drives its page in headless Chromium and
times each light change (a click on the LED peak slider's track) to the first frame with changed
pixels, on the page's own clock (``tests.helpers.browser.FRAME_OBSERVER_JS``: the pointer press,
then the animation frame that draws the first background image whose decoded pixels differ from
the last one shown before the press). It reports p50/p95 over ``--changes`` changes at each
``--browser-max-res``, and the first light change after raising Max res to a size not rendered
yet, with when the sharp frame followed. Needs what ``tests.helpers.browser`` needs.

In process, what is timed is what the relighting panel does for one viewer frame:

- full re-render: the view changed, so the primary images are not cached: one field evaluation
  of the C primaries (``get_outputs_for_camera`` with an empty cache) plus the recomposition;
- light change: the light changed, the view did not: fit the new light (an LED of another peak)
  onto the primaries and recompose the cached primary images (C×3 weighted sums per pixel) into
  the view the viewer shows (``--output``, ``rgb`` by default; views are computed when read).

Both go through the same ``model.get_outputs_for_camera`` the viewer calls. What the viewer does
after either (colour map, 8-bit conversion, image encoding, websocket) is the same for both and
is not included. The camera is a viewer camera (no light metadata) at a training camera's pose,
``--max-res`` pixels along its longer side (nerfstudio's "Max res", 512 by default).
"""

from __future__ import annotations

import itertools
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch

from fluonerf_ns.bench.costs import viewer_camera, viewer_image_size  # noqa: F401  (one home, also fluonerf-costs')


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def run(
    config_path: Path,
    max_res: int = 512,
    aspect: float = 4.0 / 3.0,
    full_repeats: int = 1,
    light_repeats: int = 10,
    output: str = "rgb",
) -> Dict[str, object]:
    from nerfstudio.utils.eval_utils import eval_setup

    import fluonerf_ns  # noqa: F401  (checkpoint loading fix)
    from fluonerf_ns.viewer.relight import SOURCE_LED, SOURCE_MANUAL

    _, pipeline, _, _ = eval_setup(Path(config_path), test_mode="inference")
    model = pipeline.model.eval()
    device = model.device
    panel = model.relighting_panel
    panel.attach(model)
    cameras = pipeline.datamanager.train_dataparser_outputs.cameras
    camera = viewer_camera(cameras, max_res, aspect).to(device)
    height, width = int(camera.height[0, 0]), int(camera.width[0, 0])

    full: List[float] = []
    with torch.no_grad():
        model.get_outputs_for_camera(viewer_camera(cameras, 32, aspect).to(device))  # warm-up
        for _ in range(full_repeats):
            panel.cache.clear()
            _sync(device)
            start = time.perf_counter()
            outputs = model.get_outputs_for_camera(camera)
            outputs[output]  # the view the viewer shows (views are computed when read)
            _sync(device)
            full.append(time.perf_counter() - start)
            assert panel.last_frame["kind"] == "full render"

        light: List[float] = []
        fit: List[float] = []
        peaks = np.linspace(400.0, 680.0, light_repeats) if light_repeats > 1 else np.array([620.0])
        for peak in peaks:
            _sync(device)
            start = time.perf_counter()
            panel.set_choice(source=SOURCE_LED, led_peak_nm=float(peak))
            fitted = time.perf_counter()
            outputs = model.get_outputs_for_camera(camera)
            outputs[output]
            _sync(device)
            light.append(time.perf_counter() - start)
            fit.append(fitted - start)
            assert panel.last_frame["kind"] == "recomposed"
        manual: List[float] = []
        for weight in np.linspace(0.1, 1.0, light_repeats):
            start = time.perf_counter()
            panel.set_choice(source=SOURCE_MANUAL, manual_weights=(float(weight),) + (0.5,) * (model.num_primaries - 1))
            outputs = model.get_outputs_for_camera(camera)
            outputs[output]
            _sync(device)
            manual.append(time.perf_counter() - start)
    assert outputs["rgb"].shape[:2] == (height, width)
    return {
        "config": str(config_path),
        "device": str(device) if device.type != "cuda" else torch.cuda.get_device_name(device),
        "cpu_threads": torch.get_num_threads(),
        "resolution": f"{width}x{height}",
        "rays": width * height,
        "primaries": model.num_primaries,
        "output": output,
        "full_rerender_s": statistics.median(full),
        "full_rerender_all_s": full,
        "light_change_s": statistics.median(light),
        "light_change_fit_s": statistics.median(fit),
        "weights_change_s": statistics.median(manual),
        "speedup": statistics.median(full) / statistics.median(light),
    }



# ------------------------------------------------------------------------------------------------
# in a browser


#: LED peaks (nm) the light changes click, in order (each 30 nm or more from the one before; the
#: LED source starts at 450 nm)
CLICKED_PEAKS_NM = (600.0, 480.0, 630.0, 510.0, 570.0, 460.0, 620.0, 530.0, 490.0, 610.0, 540.0, 450.0)
#: seconds between light changes: the controls, the status and the spectrum plot follow each change
#: in the page first (they are redrawn once the light stops changing), so that each change is timed alone
PAUSE_S = 1.0
#: least change of a frame's mean colour (8-bit code values, any channel) that counts as changed pixels
CHANGED_CODE_VALUES = 0.05


def percentile(values: Sequence[float], q: float) -> float:
    return float(np.percentile(np.asarray(values, float), q)) if len(values) else float("nan")


def _wait_for_port(port: int, process: subprocess.Popen, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise RuntimeError(f"ns-viewer exited with status {process.returncode}")
        with socket.socket() as sock:
            if sock.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.5)
    raise TimeoutError(f"ns-viewer did not listen on port {port} within {timeout:.0f} s")


class _BrowserSession:
    """ns-viewer on a run and its page in headless Chromium, with the frame observer installed."""

    def __init__(self, config_path: Path, log: Path) -> None:
        from tests.helpers.browser import free_port

        self.port = free_port()
        viewer = Path(sys.executable).with_name("ns-viewer")
        self.log = open(log, "w")
        self.process = subprocess.Popen(
            [str(viewer), "--load-config", str(config_path), "--viewer.websocket-host", "127.0.0.1",
             "--viewer.websocket-port", str(self.port)],
            stdout=self.log, stderr=subprocess.STDOUT, env=dict(os.environ, CUDA_VISIBLE_DEVICES=""),
        )

    def close(self) -> None:
        self.process.terminate()
        try:
            self.process.wait(20)
        except subprocess.TimeoutExpired:
            self.process.kill()
        self.log.close()


def _frames_after(driver, t0: float) -> List[Dict]:
    from tests.helpers.browser import observed_frames

    return [f for f in observed_frames(driver) if f["arrived"] >= t0]


def _shown_before(driver, t0: float) -> Optional[Dict]:
    from tests.helpers.browser import observed_frames

    shown = [f for f in observed_frames(driver) if f.get("drawn") is not None and f["drawn"] < t0 and f.get("mean")]
    return shown[-1] if shown else None


def _changed(frame: Dict, before: Optional[Dict]) -> bool:
    if before is None or frame.get("size") != before.get("size"):
        return True
    return max(abs(a - b) for a, b in zip(frame["mean"], before["mean"])) > CHANGED_CODE_VALUES


def _wait_for_quiet(driver, quiet_s: float, timeout: float) -> None:
    """Until no background frame has arrived for ``quiet_s``."""
    from tests.helpers.browser import observed_frames, page_clock_ms

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        frames = observed_frames(driver)
        if frames and frames[-1].get("drawn") is not None and page_clock_ms(driver) - frames[-1]["arrived"] > quiet_s * 1000:
            return
        time.sleep(0.2)
    raise TimeoutError(f"frames kept arriving for {timeout:.0f} s")


def _click_change(page, peak_nm: float, timeout: float = 30.0) -> Dict[str, float]:
    """Click the LED peak slider at ``peak_nm``; the latency (ms, page clock) from the press to the
    animation frame that draws the first frame with changed pixels, and that frame's size."""
    from fluonerf_ns.viewer.controls import LABEL_PEAK
    from fluonerf_ns.viewer.relight import LED_PEAK_RANGE_NM
    from tests.helpers.browser import observed_inputs

    driver = page.driver
    presses_before = len(observed_inputs(driver))
    page.click_slider(LABEL_PEAK, peak_nm, *LED_PEAK_RANGE_NM)
    presses = [i for i in observed_inputs(driver)[presses_before:] if i["kind"] == "pointerdown"]
    if not presses:
        raise RuntimeError("the click on the LED slider reached no element of the page")
    t0 = presses[0]["time"]
    before = _shown_before(driver, t0)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for frame in _frames_after(driver, t0):
            if frame.get("drawn") is not None and _changed(frame, before):
                return {"latency_ms": frame["drawn"] - t0, "arrived_ms": frame["arrived"] - t0,
                        "width": frame["size"][0], "height": frame["size"][1]}
        time.sleep(0.01)
    raise TimeoutError(f"no changed frame within {timeout:.0f} s of a light change to {peak_nm:g} nm")


def _set_max_res(page, value: int) -> None:
    """Type ``value`` into nerfstudio's Max res number box, as a person does, and leave the box."""
    from selenium.webdriver.common.keys import Keys

    page.type_number("Max res", str(value), key_pause_s=0.0)
    page.number_box("Max res").send_keys(Keys.TAB)


def run_browser(
    config_path: Path,
    max_res: Sequence[int] = (128, 512),
    changes: int = 20,
    sharp_timeout_s: float = 600.0,
) -> Dict[str, object]:
    """Light change → changed pixels in a real browser (see the module docstring)."""
    from fluonerf_ns.viewer.controls import LABEL_SOURCE
    from fluonerf_ns.viewer.relight import SOURCE_LED
    from tests.helpers.browser import Page, browser_missing, headless_chromium, observe_frames, observed_frames

    missing = browser_missing()
    if missing:
        raise SystemExit(f"viewer_benchmark --browser: {missing}")
    result: Dict[str, object] = {"config": str(config_path), "changes_per_size": changes, "sizes": {}}
    work = Path(tempfile.mkdtemp(prefix="fluonerf-viewer-bench-"))
    session = _BrowserSession(config_path, work / "ns-viewer.log")
    try:
        with headless_chromium((1200, 800)) as get_driver:
            driver = get_driver()
            observe_frames(driver)
            _wait_for_port(session.port, session.process, 600)
            page = Page(driver, f"http://127.0.0.1:{session.port}")
            page.open(labels=("Max res", LABEL_SOURCE), timeout=300)
            _wait_for_quiet(driver, 3.0, 600)
            page.choose(LABEL_SOURCE, SOURCE_LED)
            _wait_for_quiet(driver, 2.0, 60)
            peaks = itertools.cycle(CLICKED_PEAKS_NM)
            for index, size in enumerate(max_res):
                if index > 0 or page.slider_value("Max res") != size:
                    # the first light change after raising Max res: upsampled at once, sharp when rendered
                    sent_before = len(observed_frames(driver))
                    _set_max_res(page, size)
                    # the view at the new size, upsampled from the cached one, reaches the page at once
                    page.wait_for(
                        lambda: any(f.get("drawn") and max(f["size"]) >= size for f in observed_frames(driver)[sent_before:]),
                        60, f"a {size} px frame",
                    )
                    first = _click_change(page, next(peaks))
                    sharp_started = time.monotonic()
                    # nerfstudio's stats show the size of the render loop's frames only: the sharp one
                    sharp = page.wait_for(
                        lambda: (page.resolution() or "").startswith(f"{first['width']}x") and page.resolution(),
                        sharp_timeout_s, f"the sharp {size} px frame",
                    )
                    result.setdefault("after_max_res_change", {})[str(size)] = {
                        **first, "sharp_after_s": round(time.monotonic() - sharp_started, 1), "sharp_frame": sharp,
                    }
                    _wait_for_quiet(driver, 2.0, 60)
                latencies, arrivals, sizes = [], [], set()
                for _ in range(changes):
                    change = _click_change(page, next(peaks))
                    latencies.append(change["latency_ms"])
                    arrivals.append(change["arrived_ms"])
                    sizes.add(f"{change['width']}x{change['height']}")
                    time.sleep(PAUSE_S)
                result["sizes"][str(size)] = {
                    "frames": sorted(sizes),
                    "p50_ms": round(percentile(latencies, 50), 1),
                    "p95_ms": round(percentile(latencies, 95), 1),
                    "max_ms": round(max(latencies), 1),
                    "arrived_p50_ms": round(percentile(arrivals, 50), 1),
                    "latencies_ms": [round(v, 1) for v in latencies],
                }
    finally:
        session.close()
    return result


@dataclass
class ViewerBenchmark:
    """Time a light change in the viewer (module docstring)."""

    load_config: Path
    """config.yml of a trained fluonerf run."""
    browser: bool = False
    """Measure in a real browser (ns-viewer + headless Chromium) instead of in process."""
    max_res: int = 512
    """In process: the viewer's 'Max res' (longer image side)."""
    aspect: float = 4.0 / 3.0
    """In process: width / height of the browser's view."""
    full_repeats: int = 1
    """In process: full re-renders to time (median)."""
    light_repeats: int = 10
    """In process: light changes to time (median)."""
    output: str = "rgb"
    """In process: the view to time (rgb, fluorescence, primary_<name>, ...)."""
    browser_max_res: Tuple[int, ...] = (128, 512)
    """In the browser: the Max res values to measure at, in order (each after the one before)."""
    changes: int = 20
    """In the browser: light changes per Max res."""
    json: Optional[Path] = None
    """Also write the numbers to this file."""
    record: Optional[Path] = None
    """In the browser: also write the figures as a run record (docs/records/viewer-latency.json),
    shown in docs/results.md by fluonerf-results."""

    def main(self) -> None:
        if self.browser:
            result = run_browser(self.load_config, self.browser_max_res, self.changes)
            print(f"light change -> changed pixels in the browser (page clock), {self.changes} changes each:")
            for size, row in result["sizes"].items():  # type: ignore[union-attr]
                print(f"  Max res {size} ({', '.join(row['frames'])}): p50 {row['p50_ms']:.0f} ms, "
                      f"p95 {row['p95_ms']:.0f} ms, max {row['max_ms']:.0f} ms")
            for size, row in result.get("after_max_res_change", {}).items():  # type: ignore[union-attr]
                print(f"  first light change after raising Max res to {size}: {row['latency_ms']:.0f} ms "
                      f"({row['width']}x{row['height']}, upsampled); sharp frame ({row['sharp_frame']}) "
                      f"{row['sharp_after_s']:.0f} s later")
        else:
            result = run(self.load_config, self.max_res, self.aspect, self.full_repeats, self.light_repeats, self.output)
            print(
                f"viewer frame {result['resolution']} ({result['rays']} rays, {result['primaries']} primaries, "
                f"view {result['output']}) on {result['device']}, {result['cpu_threads']} CPU threads"
            )
            print(f"full re-render (field query + recompose): {result['full_rerender_s']:.3f} s")
            print(
                f"light change (fit + recompose):           {result['light_change_s'] * 1000:.1f} ms "
                f"(fit {result['light_change_fit_s'] * 1000:.1f} ms)"
            )
            print(f"hand-set weights change (recompose):      {result['weights_change_s'] * 1000:.1f} ms")
            print(f"speed-up: {result['speedup']:.0f}x")
        if self.json is not None:
            self.json.parent.mkdir(parents=True, exist_ok=True)
            self.json.write_text(json.dumps(result, indent=1))
        if self.record is not None and self.browser:
            from fluonerf_ns.utils.records import write_record

            write_record(self.latency_record(result), self.record)
            print(f"wrote {self.record}")

    def latency_record(self, result: Dict) -> Dict:
        """The browser figures as a table record (fluonerf_ns.utils.records)."""
        from fluonerf_ns.utils.provenance import machine_description, source_commit

        rows = [
            [f"Max res {size} ({', '.join(row['frames'])})", row["p50_ms"], row["p95_ms"], row["max_ms"], self.changes, ""]
            for size, row in result["sizes"].items()
        ]
        for size, row in result.get("after_max_res_change", {}).items():
            rows.append([
                f"first light change after raising Max res to {size} ({row['width']}x{row['height']}, upsampled)",
                round(row["latency_ms"], 1), "–", "–", 1, f"sharp frame {row['sharp_after_s']:g} s later",
            ])
        load = os.getloadavg()
        return {
            "kind": "table",
            "section": "Viewer latency",
            "title": "A light change in the browser: from a click on the LED slider to changed pixels, on the page's clock",
            "command": f"python -m tools.viewer_benchmark --browser --load-config {self.load_config}",
            "commit": source_commit(),
            "machine": f"{machine_description()}; headless Chromium (software WebGL); load average {load[0]:.1f} after the run",
            "order": 35,
            "columns": ["light change", "p50 (ms)", "p95 (ms)", "max (ms)", "changes", "note"],
            "rows": rows,
            "notes": (
                "ns-viewer on the run, its page in headless Chromium; the time runs from the press on the slider's track "
                "to the animation frame that draws the first background image with changed pixels (tests/helpers/browser.py's "
                "frame observer). The in-process part of a light change is in the Costs table."
            ),
        }


def main(argv: Optional[Sequence[str]] = None) -> None:
    import tyro

    tyro.cli(ViewerBenchmark, args=argv).main()


if __name__ == "__main__":
    main()
