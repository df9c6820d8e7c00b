"""360° and VR180 stereo: equirectangular views become perspective views before the checks.

An equirectangular view is not what a perspective depth network learns from: its vertical
disparity grows away from the horizon and a 640 px panorama leaves a few pixels of disparity.
Each eye is reprojected with the same rotation to pinhole views (yaw, pitch, field of view) at
the working width; for a stereo panorama (omnidirectional stereo) such a pair is rectified about
its centre, so each view is checked and written like a view of a perspective video. The remap
tables are computed once per geometry and reused for every frame.
"""

from __future__ import annotations

import fnmatch
import math
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

from ..manifest import ContainerStereo, View
from ..recipe import EquirectConfig, StereoFormatConfig

# How each projection spans one eye's stored view: (longitude span, latitude span) in degrees.
SPANS = {"equirect_360": (360.0, 180.0), "equirect_180": (180.0, 180.0)}
# Each projection as a container's spherical metadata (FFmpeg's names) declares it.
CONTAINER_NAME = {"equirect_360": "equirectangular", "equirect_180": "half_equirectangular"}
_DECLARED = {name: projection for projection, name in CONTAINER_NAME.items()}


def video_projection(path: Path, container: ContainerStereo | None,
                     cfg: StereoFormatConfig) -> tuple[str, str]:
    """(projection, what decided it): a per-file entry of the recipe (`projection_of`, file-name
    patterns), the recipe's `projection`, the container's spherical metadata, else perspective."""
    for pattern, projection in cfg.projection_of.items():
        if fnmatch.fnmatch(path.name, pattern) or fnmatch.fnmatch(str(path), pattern):
            return projection, "file"
    if cfg.projection != "auto":
        return cfg.projection, "recipe"
    if cfg.use_container and container is not None and container.projection in _DECLARED:
        return _DECLARED[container.projection], "container"
    return "perspective", "default"


def views_for(projection: str, cfg: EquirectConfig, width: int) -> list[View]:
    """The perspective views of a projection: `yaws_180` (one forward view) for VR180,
    `yaws_360` around the horizon for 360°, each `fov_deg` wide, `width` px wide and of the
    recipe's aspect; none for a perspective video."""
    if projection == "perspective":
        return []
    yaws = cfg.yaws_180 if projection == "equirect_180" else cfg.yaws_360
    height = round(width * cfg.aspect_h / cfg.aspect_w)
    focal = width / 2 / math.tan(math.radians(cfg.fov_deg) / 2)
    return [View(yaw_deg=float(yaw), pitch_deg=float(cfg.pitch_deg), fov_deg=cfg.fov_deg,
                 focal_px=round(focal, 4), width=width, height=height) for yaw in yaws]


def panorama_size(projection: str, view: View, stored: tuple[int, int]) -> tuple[int, int]:
    """The size to decode one eye at: as many pixels per degree as the perspective view has at
    its centre, and never more than the stored eye has."""
    lon_span, lat_span = SPANS[projection]
    per_degree = view.focal_px * math.pi / 180
    width = min(stored[0], round(lon_span * per_degree))
    height = round(width * lat_span / lon_span)
    return max(16, width - width % 2), max(16, height - height % 2)


@lru_cache(maxsize=16)
def remap_tables(projection: str, panorama: tuple[int, int], view: View) -> tuple[np.ndarray,
                                                                                  np.ndarray]:
    """For each pixel of the perspective view, where it samples the panorama (float32 maps)."""
    pano_w, pano_h = panorama
    lon_span, lat_span = (math.radians(s) for s in SPANS[projection])
    xs, ys = np.meshgrid(np.arange(view.width, dtype=np.float64),
                         np.arange(view.height, dtype=np.float64))
    rays = np.stack([(xs - (view.width - 1) / 2) / view.focal_px,
                     (ys - (view.height - 1) / 2) / view.focal_px, np.ones_like(xs)], axis=-1)
    rays = rays @ _rotation(view.yaw_deg, view.pitch_deg).T
    lon = np.arctan2(rays[..., 0], rays[..., 2])
    lat = np.arctan2(rays[..., 1], np.hypot(rays[..., 0], rays[..., 2]))
    map_x = (lon / lon_span + 0.5) * pano_w - 0.5
    map_y = (lat / lat_span + 0.5) * pano_h - 0.5
    return map_x.astype(np.float32), map_y.astype(np.float32)


def _rotation(yaw_deg: float, pitch_deg: float) -> np.ndarray:
    """Camera to world: yaw about the vertical axis (positive: to the right), then pitch
    (positive: up; image y points down)."""
    yaw, pitch = math.radians(yaw_deg), math.radians(pitch_deg)
    about_y = np.array([[math.cos(yaw), 0, math.sin(yaw)], [0, 1, 0],
                        [-math.sin(yaw), 0, math.cos(yaw)]])
    about_x = np.array([[1, 0, 0], [0, math.cos(pitch), math.sin(pitch)],
                        [0, -math.sin(pitch), math.cos(pitch)]])
    return about_y @ about_x


def to_perspective(eye: np.ndarray, projection: str, view: View) -> np.ndarray:
    """One eye's panorama (RGB, at `panorama_size`) as the perspective view."""
    map_x, map_y = remap_tables(projection, (eye.shape[1], eye.shape[0]), view)
    border = cv2.BORDER_WRAP if projection == "equirect_360" else cv2.BORDER_CONSTANT
    return cv2.remap(eye, map_x, map_y, cv2.INTER_LINEAR, borderMode=border)
