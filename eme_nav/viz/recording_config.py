"""What a Rerun recording holds (``eme-nav record``'s and ``eval --rerun``'s settings). Importable without
torch or rerun, so ``--help`` stays quick."""

from __future__ import annotations

from dataclasses import dataclass, field

from eme_nav.errors import ConfigError
from eme_nav.options import setting


@dataclass(frozen=True)
class MeshDisplayConfig:
    """How the scene mesh is simplified for display (the simulator always uses the full mesh).

    Attributes:
        max_triangles: above this the mesh is decimated by vertex clustering, so a recording of
            a large scan stays small (200k unshared triangles with colours and normals are 17 MB
            raw; aws_small_house's 135k shown triangles compress to 3.4 MB in the file).
        ceiling_cut: faces whose lowest corner is more than this many metres above the floor
            are dropped: the ceiling and upper storeys, so the 3D view looks into the rooms.
            2.0 m is above the 1.25 m camera and below a 2.4 m ceiling.
    """

    max_triangles: int = 200_000
    ceiling_cut: float = 2.0


@dataclass(frozen=True)
class RecordConfig:
    """What a recording holds.

    Attributes:
        resolution: side of the recorded camera images. A checkpoint still acts on its own
            training resolution; the recorded views are rendered separately from the same pose
            when the two differ (one extra ray cast per logged frame), so the policy sees
            exactly what it was trained on and the recording is as sharp as asked.
        every: camera images every k-th step (poses, paths, collisions and scalars every step).
        map_every: the top-down map every k-th step (a PNG of the whole floor, the largest
            item per step: 10 keeps it a few MB per episode). Step 0 and the last step are
            always logged.
        map_pixels: longest side of the map image.
        jpeg_quality: of the RGB images.
        mesh: how the scene mesh is simplified for display.
    """

    resolution: int = setting(
        128, flag="--resolution", help="recorded camera images (a checkpoint still acts on its own)"
    )
    every: int = setting(1, flag="--every", help="log camera images every k-th step (poses and scalars every step)")
    map_every: int = setting(10, flag="--map-every", help="log the top-down map every k-th step")
    map_pixels: int = 600
    jpeg_quality: int = 85
    mesh: MeshDisplayConfig = field(default_factory=MeshDisplayConfig)

    def __post_init__(self) -> None:
        for name in ("resolution", "every", "map_every", "map_pixels"):
            if getattr(self, name) < 1:
                raise ConfigError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(self, name)}")
        if not 1 <= self.jpeg_quality <= 100:
            raise ConfigError(f"jpeg_quality must be in [1, 100], got {self.jpeg_quality}")
