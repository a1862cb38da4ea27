"""A frame strip (one PNG) from fluonerf-render image sequences, labelled with each frame's light.

    python -m fluonerf_ns.render.strip renders/sweep --frames 8 --scale 3 --output docs/images/sweep.png

Takes evenly spaced frames of each folder (several folders make several rows), enlarges them
(nearest neighbour, so small renders stay crisp) and writes the light of each frame under it,
read from the ``<folder>_lights.json`` that fluonerf-render writes beside its outputs.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import List, Optional

import numpy as np
import tyro


def _frames(folder: Path) -> List[Path]:
    files = sorted(list(folder.glob("*.png")) + list(folder.glob("*.jpg")))
    if not files:
        raise FileNotFoundError(f"{folder}: no .png or .jpg frames")
    return files


def _lights(folder: Path) -> Optional[List[str]]:
    """Light texts of the frames in ``folder``, from the ``<stem>_lights.json`` of its render (None if not found).

    fluonerf-render writes one light's images to ``<stem>/`` and several lights' to ``<stem>_<label>/``.
    """
    for lights_file in sorted(folder.parent.glob("*_lights.json")):
        stem = lights_file.name[: -len("_lights.json")]
        tracks = json.loads(lights_file.read_text()).get("tracks", [])
        for track in tracks:
            if folder.name == f"{stem}_{track['label']}" or (folder.name == stem and len(tracks) == 1):
                return [frame["light"] for frame in track["frames"]]
    return None


def make_strip(folders: List[Path], frames: int = 8, scale: int = 3, gap: int = 4, title: Optional[str] = None) -> np.ndarray:
    """The strip as uint8 [H, W, 3]."""
    import mediapy
    from PIL import Image, ImageDraw

    from fluonerf_ns.render.trajectory import _font

    rows = []
    for folder in folders:
        files = _frames(folder)
        texts = _lights(folder)
        picks = np.unique(np.linspace(0, len(files) - 1, min(frames, len(files))).round().astype(int))
        tiles = []
        for index in picks:
            image = mediapy.read_image(files[index])[..., :3]
            image = np.repeat(np.repeat(image, scale, axis=0), scale, axis=1)
            font = _font(max(10, image.shape[0] // 12))
            caption_height = int(font.size * 1.6)
            tile = Image.new("RGB", (image.shape[1], image.shape[0] + caption_height), (255, 255, 255))
            tile.paste(Image.fromarray(image), (0, 0))
            if texts is not None and index < len(texts):
                draw = ImageDraw.Draw(tile)
                draw.text((image.shape[1] // 2, image.shape[0] + caption_height // 2), texts[index], font=font,
                          fill=(0, 0, 0), anchor="mm")
            tiles.append(np.asarray(tile))
        height = tiles[0].shape[0]
        spacer = np.full((height, gap, 3), 255, np.uint8)
        row = np.concatenate([part for tile in tiles for part in (tile, spacer)][:-1], axis=1)
        rows.append(row)
    width = max(row.shape[1] for row in rows)
    rows = [np.pad(row, ((0, 0), (0, width - row.shape[1]), (0, 0)), constant_values=255) for row in rows]
    strip = np.concatenate([part for row in rows for part in (row, np.full((gap, width, 3), 255, np.uint8))][:-1], axis=0)
    if title:
        font = _font(max(12, rows[0].shape[0] // 10))
        band = Image.new("RGB", (width, int(font.size * 1.8)), (255, 255, 255))
        ImageDraw.Draw(band).text((gap, band.height // 2), title, font=font, fill=(0, 0, 0), anchor="lm")
        strip = np.concatenate([np.asarray(band), strip], axis=0)
    return strip


@dataclass
class Strip:
    folders: tyro.conf.Positional[List[Path]]
    """Image-sequence folders written by fluonerf-render (--output-format images); one row each."""
    output: Path = Path("strip.png")
    """The PNG to write."""
    frames: int = 8
    """Frames per row, evenly spaced from first to last."""
    scale: int = 3
    """Enlargement of each frame (nearest neighbour)."""
    title: Optional[str] = None
    """A line of text above the strip."""

    def main(self) -> None:
        import mediapy

        strip = make_strip(self.folders, self.frames, self.scale, title=self.title)
        self.output.parent.mkdir(parents=True, exist_ok=True)
        mediapy.write_image(self.output, strip, fmt="png")
        print(f"wrote {self.output} ({strip.shape[1]}x{strip.shape[0]})")


def entrypoint() -> None:
    tyro.cli(Strip).main()


if __name__ == "__main__":
    entrypoint()
