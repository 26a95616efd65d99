"""Contact sheets: a grid of first-person frames with their step numbers, to skim an episode at a glance."""

from __future__ import annotations

import math

import cv2
import numpy as np

LABEL_HEIGHT = 18  # pixels of caption strip under each frame


def contact_sheet(frames: list[np.ndarray], labels: list[str], columns: int = 6, min_size: int = 128) -> np.ndarray:
    """Frames (each HxWx3 uint8, all one size) in rows of ``columns``, each captioned with its label.

    Frames smaller than ``min_size`` are enlarged by an integer factor (nearest pixel), so a 64 px
    policy view stays legible. Cells are ``(H*s + LABEL_HEIGHT, W*s)``; empty cells of the last
    row are dark grey.
    """
    if not frames or len(frames) != len(labels):
        raise ValueError(f"contact_sheet needs one label per frame, got {len(frames)} frames and {len(labels)} labels")
    h, w = frames[0].shape[:2]
    s = max(1, math.ceil(min_size / max(h, w)))
    cols = min(columns, len(frames))
    rows = math.ceil(len(frames) / cols)
    ch, cw = h * s + LABEL_HEIGHT, w * s
    sheet = np.full((rows * ch, cols * cw, 3), 40, np.uint8)
    for k, (frame, label) in enumerate(zip(frames, labels)):
        r, c = divmod(k, cols)
        y, x = r * ch, c * cw
        sheet[y : y + h * s, x : x + w * s] = np.repeat(np.repeat(frame, s, 0), s, 1)
        sheet[y + h * s : y + ch, x : x + cw] = 255
        cv2.putText(sheet, label, (x + 3, y + ch - 5), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    return sheet
