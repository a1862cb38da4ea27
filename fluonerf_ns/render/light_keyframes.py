"""Where lights sit along a rendered path: sweeps (``--light-sweep``) and lights in camera-path JSON."""

from __future__ import annotations

import math
from pathlib import Path
from typing import List, Tuple

import numpy as np

from fluonerf_ns.render.light_interpolation import LightKey
from fluonerf_ns.lights.context import LightContext
from fluonerf_ns.lights.errors import LightSpecError
from fluonerf_ns.lights.families import FAMILIES
from fluonerf_ns.lights.names import render_label
from fluonerf_ns.lights.spec import LABEL_RE, need_spectra, parametric, parse_light


def sweep_positions(num_frames: int) -> np.ndarray:
    """Positions of the frames of a sweep: the first frame at 0, the last at 1."""
    return np.linspace(0.0, 1.0, num_frames) if num_frames > 1 else np.zeros(max(num_frames, 0))


def parse_sweep(spec: str, context: LightContext, base_dir: Path = Path(".")) -> Tuple[List[LightKey], str]:
    """Keys of a sweep and its label.

    ``FAMILY:<start>:<end>[:<other parameters>]`` sweeps the first parameter of a family of
    ``lights/families.py`` (``led:380:700[:<half width>]`` an LED's peak, ``blackbody:2000:9000`` a
    temperature); ``LIGHT~LIGHT[~LIGHT...]`` passes through any lights, evenly spaced.
    """
    text = spec.strip()
    label = None
    match = LABEL_RE.match(text)
    if match:
        label, text = match.group(1), match.group(2).strip()
    where = f"--light-sweep {spec!r}"
    if "~" in text:
        parts = [part.strip() for part in text.split("~")]
        if len(parts) < 2 or not all(parts):
            raise LightSpecError(f"{where}: expected LIGHT~LIGHT[~LIGHT...]")
        lights = [parse_light(part, context, base_dir, where) for part in parts]
        positions = np.linspace(0.0, 1.0, len(lights))
        return [LightKey(float(p), light) for p, light in zip(positions, lights)], label or render_label("sweep_" + text)
    kind, _, rest = text.partition(":")
    entry = FAMILIES.get(kind)
    if entry is None or not rest:
        raise LightSpecError(
            f"{where}: expected {', '.join(repr(f.syntax(sweep=True)) for f in FAMILIES.values())} or 'LIGHT~LIGHT[~LIGHT...]'"
        )
    try:
        numbers = entry.read_numbers(rest)
    except ValueError:
        raise LightSpecError(f"{where}: cannot read the numbers") from None
    fewest, most = entry.required + 1, len(entry.parameters) + 1  # the first parameter twice: start and end
    if len(numbers) < fewest or len(numbers) > most:
        counts = str(fewest) if fewest == most else f"{fewest} or {most}" if most == fewest + 1 else f"{fewest} to {most}"
        raise LightSpecError(f"{where}: expected {counts} numbers after '{kind}:'")
    need_spectra(context, text, where)
    extra = tuple(numbers[2:])
    try:
        start = parametric(kind, (numbers[0], *extra))
        end = parametric(kind, (numbers[1], *extra))
    except LightSpecError as error:
        raise LightSpecError(f"{where}: {error}") from None
    return [LightKey(0.0, start), LightKey(1.0, end)], label or render_label(f"sweep_{text}")



def _transition(keyframe: dict, default: float) -> float:
    if keyframe.get("override_transition_enabled") and keyframe.get("override_transition_sec") is not None:
        return float(keyframe["override_transition_sec"])
    return default


def keyframe_positions(camera_path: dict) -> np.ndarray:
    """Where the viewer's keyframes fall along the rendered path (0..1), as the viewer times them.

    The viewer renders frame i at t = i / num_frames of the duration, keyframe k sitting at the sum
    of the transition times before it (``default_transition_sec`` or a keyframe's override); a
    loop (``is_cycle``) returns to the first keyframe at t = 1.
    """
    keyframes = camera_path.get("keyframes") or []
    default = float(camera_path.get("default_transition_sec") or 1.0)
    times = [0.0]
    for keyframe in keyframes[1:]:
        times.append(times[-1] + _transition(keyframe, default))
    if camera_path.get("is_cycle") and keyframes:
        times.append(times[-1] + _transition(keyframes[0], default))
    times = np.asarray(times, np.float64)
    if len(times) < 2 or times[-1] <= 0:
        return np.linspace(0.0, 1.0, len(times)) if len(times) > 1 else np.zeros(len(times))
    return times / times[-1]


def camera_path_light_keys(camera_path: dict, context: LightContext, base_dir: Path, source: str = "camera path") -> List[LightKey]:
    """Light keys of a camera-path JSON (an empty list when it carries no lights).

    Read from, merged: ``keyframes[k].light`` (the viewer's keyframes, at their times);
    ``camera_path[i].light`` (at rendered frame i); ``light_keyframes``: a list of
    ``{"light": ..., "time": <seconds>}`` (or ``"fraction"`` in 0..1, or ``"frame"``); and, only
    when none of these is present, a top-level ``light`` for the whole path.
    """
    keys: List[LightKey] = []
    frames = camera_path.get("camera_path") or []
    num_frames = max(len(frames), 1)
    keyframes = camera_path.get("keyframes") or []
    positions = keyframe_positions(camera_path)
    for index, keyframe in enumerate(keyframes):
        if isinstance(keyframe, dict) and keyframe.get("light") is not None:
            light = parse_light(keyframe["light"], context, base_dir, f"{source}: keyframes[{index}].light")
            keys.append(LightKey(float(positions[index]), light))
    if camera_path.get("is_cycle") and keys and keyframes and keyframes[0].get("light") is not None:
        keys.append(LightKey(1.0, keys[0].light))
    for index, frame in enumerate(frames):
        if isinstance(frame, dict) and frame.get("light") is not None:
            light = parse_light(frame["light"], context, base_dir, f"{source}: camera_path[{index}].light")
            keys.append(LightKey(index / num_frames, light))
    entries = camera_path.get("light_keyframes") or []
    if not isinstance(entries, list):
        raise LightSpecError(f"{source}: 'light_keyframes' must be a list of {{'light': ..., 'time': ...}}")
    seconds = float(camera_path.get("seconds") or 0.0)
    for index, entry in enumerate(entries):
        where = f"{source}: light_keyframes[{index}]"
        if not isinstance(entry, dict) or "light" not in entry:
            raise LightSpecError(f"{where}: expected an object with 'light' and one of 'time', 'fraction', 'frame'")
        if "fraction" in entry:
            position = float(entry["fraction"])
        elif "frame" in entry:
            position = float(entry["frame"]) / num_frames
        elif "time" in entry:
            if seconds <= 0:
                raise LightSpecError(f"{where}: 'time' needs the path's 'seconds'")
            position = float(entry["time"]) / seconds
        else:
            raise LightSpecError(f"{where}: say where the light is with 'time' (s), 'fraction' (0..1) or 'frame'")
        if not math.isfinite(position) or not 0.0 <= position <= 1.0 + 1e-9:
            raise LightSpecError(f"{where}: position {position:g} of the path is outside 0..1")
        keys.append(LightKey(position, parse_light(entry["light"], context, base_dir, f"{where}.light")))
    if not keys and camera_path.get("light") is not None:
        keys.append(LightKey(0.0, parse_light(camera_path["light"], context, base_dir, f"{source}: light")))
    return keys


def camera_path_frame_positions(num_frames: int) -> np.ndarray:
    """Where the viewer puts rendered frame i along its path: i / num_frames."""
    return np.arange(num_frames, dtype=np.float64) / max(num_frames, 1)
