"""An ``ffmpeg`` for nerfstudio's video writer, from the imageio-ffmpeg wheel, and an MP4 reader.

``ns-render`` checks ``shutil.which("ffmpeg")`` and mediapy runs ``ffmpeg`` from PATH. Where the
system has none, imageio-ffmpeg's wheel ships a static build (with libx264); we link it as
``ffmpeg`` into a cache folder and put that folder first on PATH (inherited by subprocesses).

mediapy 1.2's reader passes ``-vsync``, which ffmpeg 7+ (the wheel's is 9) rejects, so frames
are read back with imageio-ffmpeg's own reader instead.

Only the standard library is imported at module level.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path
from typing import Optional

_BIN_DIR_NAME = "ffmpeg-bin"


def _cache_root() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "fluonerf_ns"


def _link_into(folder: Path, executable: str) -> Optional[Path]:
    """``folder/ffmpeg`` pointing at ``executable`` (a symlink, or a copy where links fail); None if unwritable."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        link = folder / "ffmpeg"
        if link.is_symlink() and os.readlink(link) == executable:
            return link
        if link.exists() or link.is_symlink():
            link.unlink()
        try:
            link.symlink_to(executable)
        except OSError:
            shutil.copy2(executable, link)
        return link
    except OSError:
        return None


def ensure_ffmpeg_on_path() -> str:
    """The path of an ``ffmpeg`` that ``shutil.which`` finds, making one from imageio-ffmpeg if needed.

    Idempotent and cheap once done. Raises ``RuntimeError`` when there is neither a system ffmpeg
    nor the imageio-ffmpeg package.
    """
    found = shutil.which("ffmpeg")
    if found:
        return found
    try:
        import imageio_ffmpeg
    except ImportError as error:  # pragma: no cover - imageio-ffmpeg is a dependency
        raise RuntimeError("no ffmpeg on PATH and the imageio-ffmpeg package is not installed") from error
    executable = imageio_ffmpeg.get_ffmpeg_exe()
    link = _link_into(_cache_root() / _BIN_DIR_NAME, executable)
    if link is None:
        link = _link_into(Path(tempfile.mkdtemp(prefix="fluonerf-ffmpeg-")), executable)
    if link is None:  # pragma: no cover - no writable folder at all
        raise RuntimeError(f"cannot link imageio-ffmpeg's {executable} as 'ffmpeg' into any folder")
    os.environ["PATH"] = str(link.parent) + os.pathsep + os.environ.get("PATH", "")
    found = shutil.which("ffmpeg")
    if not found:  # pragma: no cover
        raise RuntimeError(f"linked {link} but it is not found on PATH")
    return found


def ffmpeg_bin_dir() -> str:
    """The folder holding the ``ffmpeg`` that :func:`ensure_ffmpeg_on_path` found or made (for a subprocess PATH)."""
    return str(Path(ensure_ffmpeg_on_path()).parent)


def read_video(path: Path):
    """All frames of a video as uint8 [F, H, W, 3], and its fps."""
    import imageio_ffmpeg
    import numpy as np

    reader = imageio_ffmpeg.read_frames(str(path), pix_fmt="rgb24")
    meta = reader.__next__()
    width, height = meta["size"]
    frames = [np.frombuffer(buffer, np.uint8).reshape(height, width, 3) for buffer in reader]
    if not frames:
        raise ValueError(f"{path}: no frames could be decoded")
    return np.stack(frames), float(meta.get("fps", 0.0))
