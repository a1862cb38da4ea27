"""Time a light change in the viewer against a full re-render, at the viewer's resolution.

    python -m tools.viewer_benchmark --load-config outputs/<run>/config.yml [--max-res 512]

What is timed is what the relighting panel does for one viewer frame:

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

import argparse
import json
import statistics
import time
from pathlib import Path
from typing import Dict, List, Optional, Sequence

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


def main(argv: Optional[Sequence[str]] = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--load-config", type=Path, required=True, help="config.yml of a trained fluonerf run")
    parser.add_argument("--max-res", type=int, default=512, help="the viewer's 'Max res' (longer image side)")
    parser.add_argument("--aspect", type=float, default=4.0 / 3.0, help="width / height of the browser's view")
    parser.add_argument("--full-repeats", type=int, default=1, help="full re-renders to time (median)")
    parser.add_argument("--light-repeats", type=int, default=10, help="light changes to time (median)")
    parser.add_argument("--output", default="rgb", help="the view to time (rgb, fluorescence, primary_<name>, ...)")
    parser.add_argument("--json", type=Path, default=None, help="also write the numbers to this file")
    args = parser.parse_args(argv)
    result = run(args.load_config, args.max_res, args.aspect, args.full_repeats, args.light_repeats, args.output)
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
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
