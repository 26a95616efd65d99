"""The helper scripts in tools/ that the docs' pictures come from."""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
import map_montage  # noqa: E402


def test_map_montage_puts_the_maps_side_by_side_shrunk_and_captioned(tmp_path):
    maps = []
    for k, colour in enumerate(((0, 0, 255), (0, 255, 0), (255, 0, 0))):
        path = tmp_path / f"m{k}.png"
        cv2.imwrite(str(path), np.full((400, 800, 3), colour, np.uint8))
        maps.append(f"method{k}={path}")
    out = tmp_path / "montage.png"
    assert map_montage.main(["--out", str(out), "--columns", "2", "--width", "200", *maps]) == 0
    sheet = cv2.cvtColor(cv2.imread(str(out)), cv2.COLOR_BGR2RGB)
    assert sheet.shape[1] == 2 * 200 and sheet.shape[0] > 2 * 100  # 2 columns x 2 rows of 200x100 maps + captions
    assert (sheet[50, 100] == (255, 0, 0)).all() and (sheet[50, 300] == (0, 255, 0)).all()


def test_map_montage_refuses_maps_of_different_sizes_and_unreadable_files(tmp_path):
    cv2.imwrite(str(tmp_path / "a.png"), np.zeros((100, 100, 3), np.uint8))
    cv2.imwrite(str(tmp_path / "b.png"), np.zeros((100, 50, 3), np.uint8))
    for maps in ([f"a={tmp_path / 'a.png'}", f"b={tmp_path / 'b.png'}"], [f"x={tmp_path / 'missing.png'}"]):
        with pytest.raises(SystemExit):
            map_montage.main(["--out", str(tmp_path / "o.png"), *maps])
