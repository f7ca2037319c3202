"""Conventions every stage shares, with no renderer, network or file behind them.

The pinhole camera (`CameraSpec`, OpenCV axes), the Euler convention of head pose and camera
orbit, and the names of the ICT expression shapes. The manifest, the sampler, the renderer,
the writer and the validator all import these from here; nothing here imports Mitsuba, torch
or another datagen stage.

World frame = the face model's frame: centimetres, +Y up, the neutral face looks along +Z.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import lens as lens_model

# The 57 ICT expression shapes in model order (a test keeps this in sync with the model file).
EXPRESSION_NAMES = (
    "browDown_L browDown_R browInnerUp_L browInnerUp_R browOuterUp_L browOuterUp_R cheekPuff_L "
    "cheekPuff_R cheekSquint_L cheekSquint_R eyeBlink_L eyeBlink_R eyeLookDown_L eyeLookDown_R "
    "eyeLookIn_L eyeLookIn_R eyeLookOut_L eyeLookOut_R eyeLookUp_L eyeLookUp_R eyeSquint_L "
    "eyeSquint_R eyeWide_L eyeWide_R jawForward jawLeft jawOpen jawRight mouthClose mouthDimple_L "
    "mouthDimple_R mouthFrown_L mouthFrown_R mouthFunnel mouthLeft mouthLowerDown_L "
    "mouthLowerDown_R mouthPress_L mouthPress_R mouthPucker mouthRight mouthRollLower "
    "mouthRollUpper mouthShrugLower mouthShrugUpper mouthSmile_L mouthSmile_R mouthStretch_L "
    "mouthStretch_R mouthUpperUp_L mouthUpperUp_R noseSneer_L noseSneer_R PupilDilate_L "
    "PupilDilate_R cheekRaiser_L cheekRaiser_R"
).split()
# The kit's own 53-shape list; the last four ship with it but are optional.
CORE_EXPRESSIONS = EXPRESSION_NAMES[:53]

EXPRESSION_PRESETS: dict[str, dict[str, float]] = {
    "neutral": {},
    "smile": {"mouthSmile_L": 0.9, "mouthSmile_R": 0.9, "cheekSquint_L": 0.4, "cheekSquint_R": 0.4,
              "eyeSquint_L": 0.2, "eyeSquint_R": 0.2},
    "jaw_open": {"jawOpen": 0.7, "mouthLowerDown_L": 0.3, "mouthLowerDown_R": 0.3},
    "surprise": {"browInnerUp_L": 0.8, "browInnerUp_R": 0.8, "browOuterUp_L": 0.8, "browOuterUp_R": 0.8,
                 "eyeWide_L": 0.6, "eyeWide_R": 0.6, "jawOpen": 0.35},
    "blink": {"eyeBlink_L": 1.0, "eyeBlink_R": 1.0},
    "pucker": {"mouthPucker": 0.9, "mouthFunnel": 0.3},
    "frown": {"browDown_L": 0.7, "browDown_R": 0.7, "mouthFrown_L": 0.6, "mouthFrown_R": 0.6},
    "wink_left": {"eyeBlink_L": 1.0, "cheekSquint_L": 0.3, "mouthSmile_L": 0.3},
}

def rotation_from_axis_angle(axis_angle) -> np.ndarray:
    """Rodrigues: the (3, 3) rotation by |v| radians about v."""
    v = np.asarray(axis_angle, np.float64)
    th = float(np.linalg.norm(v))
    if th == 0.0:
        return np.eye(3)
    k = v / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(th) * K + (1 - math.cos(th)) * K @ K


def euler_yxz_deg(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """R = R_y(yaw) @ R_x(pitch) @ R_z(roll), angles in degrees, right-handed, +Y up.

    For a head: yaw turns it to its left (+Y axis), pitch tilts the face down (+X axis; positive
    pitch looks down), roll tilts about the view axis (+Z)."""
    y, p, r = np.radians([yaw, pitch, roll])
    ry = np.array([[math.cos(y), 0, math.sin(y)], [0, 1, 0], [-math.sin(y), 0, math.cos(y)]])
    rx = np.array([[1, 0, 0], [0, math.cos(p), -math.sin(p)], [0, math.sin(p), math.cos(p)]])
    rz = np.array([[math.cos(r), -math.sin(r), 0], [math.sin(r), math.cos(r), 0], [0, 0, 1]])
    return ry @ rx @ rz


@dataclass(frozen=True)
class CameraSpec:
    """Pinhole camera, OpenCV axes (x right, y down, z forward), units cm and pixels.

    Pixel coordinates have their origin at the top-left corner of the top-left pixel, so the
    centre of pixel (col i, row j) is (i + 0.5, j + 0.5): x = fx X/Z + cx, y = fy Y/Z + cy.
    (For OpenCV's integer-centre convention subtract 0.5 from cx and cy.)
    `world_from_camera` maps camera coordinates to world coordinates (4x4).
    `lens`: None (a pinhole) or a lens-distortion record (datagen.lens): then x = fx a' + cx
    with (a', b') the distorted normalised coordinates, and a pixel's ray is the undistorted one."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    world_from_camera: np.ndarray
    near: float = 1.0
    far: float = 1000.0
    lens: dict | None = None
    # Thin lens (depth of field): None = a pinhole, else {"f_stop", "focus_distance_cm" (along
    # the optical axis), "focal_length_cm", "aperture_radius_cm"}. Ground truth and landmarks
    # always use the ray through the lens centre.
    aperture: dict | None = None
    # Lateral chromatic aberration: None, or {"red_magnification", "blue_magnification"}, the red
    # and blue images scaled about the principal point against green (project() is green's).
    chromatic: dict | None = None
    # Motion blur: None, or the shutter interval and the head's rigid motion over it (about the
    # framing target), rendered as subframes; ground truth is at the shutter midpoint.
    motion: dict | None = None

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    @property
    def camera_from_world(self) -> np.ndarray:
        return np.linalg.inv(self.world_from_camera)

    def project(self, points_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N,3) world points -> (N,2) pixel coordinates and (N,) camera-space depth Z."""
        cw = self.camera_from_world
        pc = np.asarray(points_world, np.float64) @ cw[:3, :3].T + cw[:3, 3]
        z = pc[:, 2]
        if self.lens is not None:
            ab, _ = lens_model.project_camera(self.lens, pc)
            return np.stack([self.fx * ab[:, 0] + self.cx, self.fy * ab[:, 1] + self.cy], axis=1), z
        xy = np.stack([self.fx * pc[:, 0] / z + self.cx, self.fy * pc[:, 1] / z + self.cy], axis=1)
        return xy, z

    def pixel_directions(self, u: np.ndarray, v: np.ndarray, magnification=1.0) -> np.ndarray:
        """(N, 3) camera-space directions (not unit) of the rays through pixel positions (u, v)
        (corner origin): through the lens centre, undistorted exactly (datagen.lens).
        `magnification` (scalar or (N,)): the image of a colour channel scaled by it about the
        principal point (lateral chromatic aberration; 1 = green, the reference)."""
        a = (np.asarray(u, np.float64) - self.cx) / (self.fx * magnification)
        b = (np.asarray(v, np.float64) - self.cy) / (self.fy * magnification)
        return lens_model.camera_directions(self.lens, a, b, min(self.fx, self.fy))

    def rays(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Origin (3,) and unit world directions (N, 3) of the rays through pixel positions (u, v)
        (corner origin, the convention of project), through the lens centre."""
        if self.lens is not None:
            d = self.pixel_directions(u, v)
        else:
            u, v = np.asarray(u, np.float64), np.asarray(v, np.float64)
            d = np.stack([(u - self.cx) / self.fx, (v - self.cy) / self.fy, np.ones_like(u)], axis=-1)
        wfc = np.asarray(self.world_from_camera, np.float64)
        d = d @ wfc[:3, :3].T
        return wfc[:3, 3], d / np.linalg.norm(d, axis=1, keepdims=True)

    def to_dict(self) -> dict:
        return {"width": self.width, "height": self.height, "fx": self.fx, "fy": self.fy,
                "cx": self.cx, "cy": self.cy, "near": self.near, "far": self.far,
                "world_from_camera": np.asarray(self.world_from_camera).tolist(),
                **({"lens": dict(self.lens)} if self.lens is not None else {}),
                **({"aperture": dict(self.aperture)} if self.aperture is not None else {}),
                **({"chromatic_aberration": dict(self.chromatic)} if self.chromatic is not None else {}),
                **({"motion_blur": dict(self.motion)} if self.motion is not None else {})}

    @classmethod
    def from_dict(cls, d: dict) -> "CameraSpec":
        return cls(width=int(d["width"]), height=int(d["height"]), fx=float(d["fx"]), fy=float(d["fy"]),
                   cx=float(d["cx"]), cy=float(d["cy"]), near=float(d.get("near", 1.0)),
                   far=float(d.get("far", 1000.0)), world_from_camera=np.asarray(d["world_from_camera"], float),
                   lens=dict(d["lens"]) if d.get("lens") else None,
                   aperture=dict(d["aperture"]) if d.get("aperture") else None,
                   chromatic=dict(d["chromatic_aberration"]) if d.get("chromatic_aberration") else None,
                   motion=dict(d["motion_blur"]) if d.get("motion_blur") else None)
