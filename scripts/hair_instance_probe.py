"""Does a shapegroup + instance save the per-sample curve BVH build on this Mitsuba?

The scalp groom is rigid with the head, so moving an `instance` of a `shapegroup` holding the
`bsplinecurve` (its `to_world` through mi.traverse) could replace re-posing the control points,
if the scene's update then rebuilt only its top level. This probe builds a head sphere plus a
groom-sized set of strands three ways (flat curve, instanced curve, sphere alone), renders once,
then times a scene update that moves only the sphere, and one that moves the hair (re-posed
control points / the instance's to_world), at a few strand counts; it also compares a render of
both hair versions at the same pose (Monte Carlo noise apart they must agree).

    python scripts/hair_instance_probe.py --strands 100,3000,10477 --res 64
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import numpy as np

K = 16  # control points per strand, as the quickstart's groom


def groom(n: int) -> np.ndarray:
    """(n, K, 4) strands rooted on a 10 cm sphere, growing out and down, radius 0.01 cm."""
    rng = np.random.default_rng(0)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d[:, 1] = np.abs(d[:, 1])
    t = np.linspace(0, 1, K)[None, :, None]
    pts = 10 * d[:, None, :] + t * (6 * d[:, None, :] + np.array([0, -8, 0]) * t)
    return np.concatenate([pts, np.full((n, K, 1), 0.01)], -1).astype(np.float32)


def curve(mi, model: np.ndarray):
    fd, path = tempfile.mkstemp(suffix=".txt")
    try:
        with os.fdopen(fd, "w") as f:
            f.write("\n\n".join("\n".join(" ".join(f"{v:.6g}" for v in r) for r in s) for s in model) + "\n")
        return mi.load_dict({"type": "bsplinecurve", "filename": path,
                             "bsdf": {"type": "hair", "eumelanin": 1.3, "pheomelanin": 0.2}})
    finally:
        os.unlink(path)


def scene(mi, res: int, hair: dict):
    return mi.load_dict({"type": "scene", "integrator": {"type": "path", "max_depth": 6},
                         "sensor": {"type": "perspective", "fov": 40,
                                    "to_world": mi.ScalarTransform4f().look_at(origin=[0, 5, 60], target=[0, 0, 0], up=[0, 1, 0]),
                                    "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
                                    "sampler": {"type": "independent", "sample_count": 16}},
                         "head": {"type": "sphere", "radius": 10, "bsdf": {"type": "diffuse"}},
                         "light": {"type": "constant"}, **hair})


def timed_update(dr, params, key: str, value) -> float:
    t0 = time.perf_counter()
    params[key] = value
    dr.set_thread_count(1)  # as datagen builds its BVH (render/scene.py _update_geometry)
    try:
        params.update()
        dr.sync_thread()
    finally:
        dr.set_thread_count(os.cpu_count() or 1)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--strands", default="100,3000,10477")
    ap.add_argument("--res", type=int, default=64)
    args = ap.parse_args()
    import drjit as dr
    import mitsuba as mi

    mi.set_variant("llvm_ad_rgb")
    from datagen.render.jit_arrays import jit_array

    ang = 0.3
    rot = np.array([[np.cos(ang), 0, np.sin(ang)], [0, 1, 0], [-np.sin(ang), 0, np.cos(ang)]])
    tr = np.array([0.5, 0.2, -0.3])
    m4 = np.eye(4)
    m4[:3, :3], m4[:3, 3] = rot, tr
    print(f"Mitsuba {mi.__version__}, {args.res}^2, update times in s (one thread, best of 3)")
    for n in [int(s) for s in args.strands.split(",")]:
        model = groom(n)
        posed = model.copy()
        posed[..., :3] = (model[..., :3].reshape(-1, 3) @ rot.T + tr).reshape(n, K, 3)
        flat = scene(mi, args.res, {"hair": curve(mi, model)})
        group = mi.load_dict({"type": "shapegroup", "strands": curve(mi, model)})
        inst = scene(mi, args.res, {"hair_group": group,
                                    "hair": mi.load_dict({"type": "instance", "shapegroup": group})})
        alone = scene(mi, args.res, {})
        row = {}
        for name, sc in (("flat", flat), ("instance", inst), ("sphere only", alone)):
            p = mi.traverse(sc)
            mi.render(sc, seed=0)
            row[name, "sphere"] = min(timed_update(dr, p, "head.to_world", mi.Transform4f().translate([1e-3 * i, 0, 0]))
                                      for i in range(3))
            if name == "flat":
                row[name, "hair"] = min(timed_update(dr, p, "hair.control_points", jit_array(mi.Float, posed.ravel()))
                                        for _ in range(3))
            elif name == "instance":
                row[name, "hair"] = min(timed_update(dr, p, "hair.to_world", mi.Transform4f(m4.tolist())) for _ in range(3))
        a = np.array(mi.render(flat, seed=1))
        b = np.array(mi.render(inst, seed=1))
        print(f"{n:6d} strands: move the sphere: flat {row['flat', 'sphere']:.4f}, instance {row['instance', 'sphere']:.4f}, "
              f"no hair {row['sphere only', 'sphere']:.4f}; move the hair: re-posed points {row['flat', 'hair']:.4f}, "
              f"instance to_world {row['instance', 'hair']:.4f}; render flat vs instance: mean {a.mean():.4f} / {b.mean():.4f}, "
              f"pixels off by > 0.05: {(np.abs(a - b).max(-1) > 0.05).mean():.4f}")


if __name__ == "__main__":
    main()
