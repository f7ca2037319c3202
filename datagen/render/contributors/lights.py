"""Lighting: the environment map and fixed slots of point and area lights.

The slot counts come from the manifest's upper bounds (lights.point.count[1], lights.area.count
[1]), so a sample with fewer lights reuses the scene: unused point lights get zero intensity and
zero sampling weight; unused area-light rectangles (which are shapes, and would still occlude)
are parked 1 km below the head, 1 mm wide (they block ~1e-14 sr)."""

from __future__ import annotations

import numpy as np

from ..environment import environment_image
from .base import SceneContext, SceneContributor
from ..jit_arrays import jit_array

PARKED_RECTANGLE = np.diag([0.05, 0.05, 1.0, 1.0]) @ np.array(
    [[1.0, 0, 0, 0], [0, 0, 1.0, 0], [0, -1.0, 0, 0], [0, 0, 0, 1.0]]) + np.array(
    [[0, 0, 0, 0], [0, 0, 0, -1e5], [0, 0, 0, 0], [0, 0, 0, 0]])
# After every mesh in the scene's order.
LIGHTS_ORDER = (1 << 30,)


class LightsContributor(SceneContributor):
    name = "lights"

    def __init__(self, max_point_lights: int, max_area_lights: int, env_resolution=(128, 64)):
        self.n_point, self.n_area = int(max_point_lights), int(max_area_lights)
        self.env_resolution = tuple(env_resolution)
        self.environment = None  # the last environment radiance image applied
        self._placed = None  # rectangles place_area_lights wrote and the geometry update applied

    def objects(self, mi) -> list:
        ew, eh = self.env_resolution
        objs = [(LIGHTS_ORDER + (0,), "env", {"type": "envmap", "bitmap": mi.Bitmap(np.ones((eh, ew, 3), np.float32))})]
        for k in range(self.n_point):
            objs.append((LIGHTS_ORDER + (1, k), f"point{k}",
                         {"type": "point", "position": [0, 0, 100 + k], "intensity": {"type": "rgb", "value": 0.0}}))
        for k in range(self.n_area):
            objs.append((LIGHTS_ORDER + (2, k), f"area{k}",
                         {"type": "rectangle", "to_world": mi.ScalarTransform4f(PARKED_RECTANGLE),
                          "bsdf": {"type": "diffuse", "reflectance": 0.0},
                          "emitter": {"type": "area", "radiance": {"type": "rgb", "value": 0.0}}}))
        return objs

    def set_sample(self, ctx: SceneContext, spec, head) -> None:
        self.set_lights(ctx, spec.lights)

    @staticmethod
    def _rectangles(areas: list[dict], n_area: int) -> np.ndarray:
        """(n_area, 4, 4) to_world of every rectangle slot: the lights', then parked ones."""
        out = np.broadcast_to(PARKED_RECTANGLE, (n_area, 4, 4)).copy()
        for k, a in enumerate(areas):
            out[k] = np.asarray(a["to_world"]) @ np.diag([a["width"] / 2, a["height"] / 2, 1.0, 1.0])
        return out

    def _write_rectangles(self, ctx: SceneContext, areas: list[dict]) -> np.ndarray:
        if len(areas) > self.n_area:
            raise ValueError("more lights than the scene has slots")
        mi, p, o = ctx.mi, ctx.params, ctx.opaque
        mats = self._rectangles(areas, self.n_area)
        for k in range(self.n_area):
            p[f"area{k}.to_world"] = o(mi.Transform4f(mats[k]))
        return mats

    def place_area_lights(self, ctx: SceneContext, lights: list[dict]) -> None:
        """Write the area-light rectangles' to_world for the sample's lights without updating:
        the scene applies them in the geometry's own shape update (one BVH build per sample),
        and set_lights with the same lights then changes only the emitters."""
        areas = [l for l in lights if l["type"] == "area"]
        self._placed = self._write_rectangles(ctx, areas)

    def _placed_as(self, areas: list[dict]) -> bool:
        placed = getattr(self, "_placed", None)
        return placed is not None and np.array_equal(placed, self._rectangles(areas, self.n_area))

    def set_lights(self, ctx: SceneContext, lights: list[dict]) -> np.ndarray:
        """Apply light records; returns (and keeps) the environment radiance image used."""
        mi, p, o = ctx.mi, ctx.params, ctx.opaque
        env = lights[0]
        assert env["type"] == "environment"
        ew, eh = self.env_resolution
        img = environment_image(env, ew, eh)
        p["env.data"] = jit_array(mi.TensorXf, img)
        p["env.to_world"] = o(mi.Transform4f(np.array(mi.ScalarTransform4f().rotate([0, 1, 0], float(env["rotation_deg"])).matrix)))
        points = [l for l in lights if l["type"] == "point"]
        areas = [l for l in lights if l["type"] == "area"]
        if len(points) > self.n_point or len(areas) > self.n_area:
            raise ValueError("more lights than the scene has slots")
        for k in range(self.n_point):
            on = k < len(points)
            p[f"point{k}.intensity.value"] = o(jit_array(mi.Color3f, *(points[k]["intensity_rgb"] if on else (0.0, 0.0, 0.0))))
            if on:
                p[f"point{k}.position"] = o(jit_array(mi.Point3f, *points[k]["position"]))
            p[f"point{k}.sampling_weight"] = 1.0 if on else 0.0
        # Area-light rectangles are shapes: move them in an update of their own, before their
        # emitters change (updating both at once left the renders depending on where the
        # rectangle was in the previous sample), and park unused ones at one fixed far place.
        # Where place_area_lights already moved them with the sample's geometry, that shape
        # update is done: another would rebuild the whole scene's BVH (hair included) again.
        if not self._placed_as(areas):
            self._write_rectangles(ctx, areas)
            ctx.update_shapes()
        self._placed = None  # a later set_lights (other lights) places its own
        for k in range(self.n_area):
            on = k < len(areas)
            p[f"area{k}.emitter.radiance.value"] = o(jit_array(mi.Color3f, *(areas[k]["radiance_rgb"] if on else (0.0, 0.0, 0.0))))
            p[f"area{k}.emitter.sampling_weight"] = 1.0 if on else 0.0
        self.environment = img
        return img
