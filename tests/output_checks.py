"""Checks of what commands write: an image must decode, have the size its figure asks for and show something."""
from pathlib import Path

import numpy as np
from PIL import Image


def figure_pixels(figsize, dpi):
    """The pixel size matplotlib gives a figure of ``figsize`` inches at ``dpi`` (no tight bounding box)."""
    return tuple(int(round(inches * dpi)) for inches in figsize)


def check_image(path: Path, size: tuple[int, int], kind: str = "PNG", min_frames: int = 1) -> Image.Image:
    """Catches a truncated or empty file, a figure saved at the wrong size and a blank canvas."""
    with Image.open(path) as image:
        assert image.format == kind, (path, image.format)
        assert image.size == size, (path, image.size, size)
        assert getattr(image, "n_frames", 1) >= min_frames, (path, getattr(image, "n_frames", 1))
        image.load()                                    # decodes every byte: a truncated file raises
        pixels = np.asarray(image.convert("RGB"))
    # axes, lines and labels: far more than a background and a frame
    assert len(np.unique(pixels.reshape(-1, 3), axis=0)) > 8, f"{path} is (nearly) blank"
    return image
