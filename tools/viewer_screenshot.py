"""Screenshots of the viewer with the relighting panel, in headless Chromium (for the docs).

    python -m tools.viewer_screenshot --load-config outputs/<run>/config.yml \\
        --output docs/images/viewer_relighting.png --led 450 [--view fluorescence:docs/images/viewer_fluorescence.png]

The view is set to a training camera's pose, the light and the output are set through the
panel's and nerfstudio's handles (server side), and the page is captured once a frame at the
requested resolution has arrived. Needs what ``tests.helpers.browser`` needs.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import List, Optional, Sequence, Tuple

import numpy as np

from tests.helpers.browser import Page, browser_missing, headless_chromium, patched_viser_icons, running_viewer, warm_up


def set_view_to_training_camera(viewer, index: int, fov_scale: float = 1.0) -> None:
    """Move every client's camera to training camera ``index`` (see ``view_training_camera``)."""
    from fluonerf_ns.viewer.panel import view_training_camera

    cameras = viewer.pipeline.datamanager.train_dataset.cameras
    for client in viewer.viser_server.get_clients().values():
        view_training_camera(client, cameras, index, fov_scale)


def wait_for_frame(panel, page: Page, size: Tuple[int, int], after: float, timeout: float = 600.0) -> None:
    """Wait until a frame of ``size`` rendered after ``after`` has reached the page and settled."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        frame = panel.last_frame
        if frame.get("size") == size and frame.get("finished", 0.0) > after and page.resolution() == f"{size[0]}x{size[1]}":
            break
        time.sleep(0.5)
    else:
        raise TimeoutError(f"no {size[0]}x{size[1]} frame within {timeout:.0f} s")
    previous = None
    for _ in range(40):  # until the drawn image stops changing
        shot = page.screenshot(clip=False)
        if previous is not None and np.abs(shot - previous).max() < 2 / 255:
            return
        previous = shot
        time.sleep(0.5)


def main(argv: Optional[Sequence[str]] = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--load-config", type=Path, required=True)
    parser.add_argument("--output", type=Path, required=True, help="PNG of the page (output type rgb)")
    parser.add_argument("--view", action="append", default=[], help="OUTPUT:PATH, further pages with another output type")
    parser.add_argument("--led", type=float, default=None, help="LED peak (nm); default: keep the white light")
    parser.add_argument("--led-width", type=float, default=12.0)
    parser.add_argument("--light", default=None, help="a preset of the light dropdown instead of --led")
    parser.add_argument("--camera-index", type=int, default=0)
    parser.add_argument("--fov-scale", type=float, default=1.0, help="widen the training camera's field of view")
    parser.add_argument("--max-res", type=int, default=256)
    parser.add_argument("--page", default="1400x1050", help="page size WxH")
    args = parser.parse_args(argv)
    missing = browser_missing()
    if missing:
        raise SystemExit(missing)
    from fluonerf_ns.viewer.relight import SOURCE_LED

    width, height = (int(v) for v in args.page.split("x"))
    views: List[Tuple[str, Path]] = [("rgb", args.output)]
    for spec in args.view:
        output, _, path = spec.partition(":")
        views.append((output, Path(path)))
    with patched_viser_icons() as icons, headless_chromium((width, height), also=lambda: warm_up(icons)) as get_driver:
        with running_viewer(args.load_config) as (viewer, url):
            page = Page(get_driver(), url)
            page.open(labels=("Max res", "Light"))
            panel = viewer.get_model().relighting_panel
            Page.wait_for(lambda: viewer.viser_server.get_clients(), 30, "the page to connect")
            start = time.monotonic()
            viewer.control_panel._max_res.value = args.max_res
            set_view_to_training_camera(viewer, args.camera_index, args.fov_scale)
            time.sleep(1.0)
            # the frame size the viewer renders at its high resolution for this page
            aspect = next(iter(viewer.viser_server.get_clients().values())).camera.aspect
            frame_height, frame_width = args.max_res, int(args.max_res * aspect)
            if frame_width > args.max_res:
                frame_width, frame_height = args.max_res, int(args.max_res / aspect)
            size = (frame_width, frame_height)
            wait_for_frame(panel, page, size, after=start)  # under the white light: a full render
            start = time.monotonic()
            if args.light is not None:  # then the light changes: recomposed frames
                panel.select(source=args.light)
            elif args.led is not None:
                panel.select(source=SOURCE_LED, led_peak_nm=args.led, led_half_width_nm=args.led_width)
            for output, path in views:
                viewer.control_panel._output_render.value = output
                wait_for_frame(panel, page, size, after=start)
                start = time.monotonic()
                page.keep(path)
                print(f"{output}: {path} ({panel.last_frame['kind']})")


if __name__ == "__main__":
    main()
