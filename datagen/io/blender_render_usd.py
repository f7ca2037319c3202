"""Import a datagen sample's .usdc into Blender and render it with Cycles (CPU).

Runs inside a Python that has `bpy` (Blender as a module), never inside datagen's own
environment; datagen itself never imports this file. Usage:

    python blender_render_usd.py SAMPLE.usdc OUT_DIR --width 128 --height 128 --spp 16

Writes OUT_DIR/render.npy ((H, W, 4) float32, linear scene-referred RGBA straight out of Cycles,
no view transform), OUT_DIR/render.png (the same with Blender's "Standard" sRGB view, for a
person to look at) and OUT_DIR/report.json: Blender's version, the imported objects, per mesh
the material of every polygon (by material name), per material the image files it reads, and
the lights Blender created.

The importer is called with its defaults except that guide-purpose prims are left out (the rig),
as a new user would (`--light-radius-follows-scale` then mends the one thing it leaves out of a
point light, for a test that checks the USD's light apart from that); the render uses the scene
camera the importer created, film transparent, filmic/AgX off ("Standard"), exposure 0, so the
pixels are the radiance the renderer computed.
"""

from __future__ import annotations

import argparse
import json
import os
import sys


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("usd")
    ap.add_argument("out")
    ap.add_argument("--width", type=int, required=True)
    ap.add_argument("--height", type=int, required=True)
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--max-bounces", type=int, default=4)
    ap.add_argument("--light-radius-follows-scale", action="store_true",
                    help="multiply each imported point or spot light's radius by its object's world "
                         "scale: the conversion Blender 5.0's importer leaves out (it copies a "
                         "SphereLight's radius in scene units and leaves metersPerUnit to the "
                         "object's scale, which Cycles does not apply to a point light's radius)")
    ap.add_argument("--rig", action="store_true",
                    help="import guides too (the rig), evaluate it at frame 1 and report how far "
                         "its vertices are from the posed Head's (no render)")
    args = ap.parse_args(argv)

    import bpy
    import numpy as np

    os.makedirs(args.out, exist_ok=True)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    # The importer turns a DomeLight into the scene's world material only when there is a world.
    bpy.context.scene.world = bpy.data.worlds.new("World")
    res = bpy.ops.wm.usd_import(filepath=os.path.abspath(args.usd), import_guide=args.rig)
    if "FINISHED" not in res:
        raise SystemExit(f"usd_import returned {res}")
    scene = bpy.context.scene
    if args.light_radius_follows_scale:
        for o in scene.objects:
            if o.type == "LIGHT" and o.data.type in ("POINT", "SPOT"):
                s = o.matrix_world.to_scale()
                o.data.shadow_soft_size *= (s[0] + s[1] + s[2]) / 3.0
    if args.rig:
        return _rig_report(bpy, np, scene, args.out)
    cams = [o for o in scene.objects if o.type == "CAMERA"]
    if not cams:
        raise SystemExit("the import created no camera")
    scene.camera = cams[0]
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = args.spp
    scene.cycles.use_denoising = False
    scene.cycles.seed = 1
    scene.cycles.max_bounces = args.max_bounces
    scene.cycles.sample_clamp_direct = 0.0
    scene.cycles.sample_clamp_indirect = 0.0
    scene.render.resolution_x, scene.render.resolution_y = args.width, args.height
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = True
    scene.render.filter_size = 0.01  # box-like, as datagen's deterministic renderer
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"
    scene.view_settings.exposure = 0.0
    scene.view_settings.gamma = 1.0
    scene.render.threads_mode = "FIXED"
    scene.render.threads = max(1, min(2, os.cpu_count() or 1))

    exr = os.path.join(args.out, "render.exr")
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
    scene.render.image_settings.color_mode = "RGBA"
    scene.render.filepath = exr
    bpy.ops.render.render(write_still=True)
    img = bpy.data.images.load(exr)
    px = np.array(img.pixels[:], dtype=np.float32).reshape(img.size[1], img.size[0], 4)[::-1]
    np.save(os.path.join(args.out, "render.npy"), px)
    # A viewable PNG: the same render through the Standard (sRGB) view.
    scene.render.image_settings.file_format = "PNG"
    scene.render.image_settings.color_depth = "8"
    img.save_render(os.path.join(args.out, "render.png"), scene=scene)

    report = {"blender": bpy.app.version_string, "objects": [], "meshes": {}, "lights": [],
              "world": None}
    for o in scene.objects:
        report["objects"].append({"name": o.name, "type": o.type})
        if o.type == "MESH":
            me = o.data
            names = [m.name if m else None for m in me.materials]
            idx = np.zeros(len(me.polygons), np.int64)
            me.polygons.foreach_get("material_index", idx)
            report["meshes"][o.name] = {
                "polygons": len(me.polygons), "materials": names,
                "polygon_material": [names[i] if i < len(names) else None for i in idx.tolist()],
            }
        elif o.type == "LIGHT":
            li = o.data
            report["lights"].append({"name": o.name, "type": li.type, "energy": li.energy,
                                     "color": list(li.color), "radius": li.shadow_soft_size,
                                     "normalize": li.normalize,
                                     "scale": list(o.matrix_world.to_scale())})
    # Per material, the image files its node tree reads (what the importer made of UsdUVTexture).
    report["material_images"] = {
        m.name: sorted(os.path.basename(n.image.filepath) for n in m.node_tree.nodes
                       if n.bl_idname == "ShaderNodeTexImage" and n.image is not None)
        for m in bpy.data.materials if m.use_nodes and m.node_tree is not None}
    if scene.world is not None and scene.world.use_nodes:
        report["world"] = {"name": scene.world.name,
                           "nodes": sorted(n.bl_idname for n in scene.world.node_tree.nodes)}
        for n in scene.world.node_tree.nodes:
            if n.bl_idname == "ShaderNodeTexEnvironment" and n.image is not None:
                report["world"]["image"] = {"name": n.image.name,
                                            "colorspace": n.image.colorspace_settings.name}
    with open(os.path.join(args.out, "report.json"), "w") as f:
        json.dump(report, f)
    return 0


def _rig_report(bpy, np, scene, out) -> int:
    """World-space distance (cm) between the evaluated rig mesh and the posed Head at frame 1."""
    scene.frame_set(1)
    deps = bpy.context.evaluated_depsgraph_get()

    def world_points(obj):
        ev = obj.evaluated_get(deps)
        me = ev.to_mesh()
        co = np.zeros(len(me.vertices) * 3, np.float64)
        me.vertices.foreach_get("co", co)
        m = np.array(ev.matrix_world, np.float64)
        ev.to_mesh_clear()
        co = co.reshape(-1, 3)
        return co @ m[:3, :3].T + m[:3, 3]

    meshes = {o.name: o for o in scene.objects if o.type == "MESH"}
    head = meshes.get("Head")
    rigs = [o for o in meshes.values() if o.data.shape_keys is not None]
    report = {"blender": bpy.app.version_string, "meshes": sorted(meshes),
              "frame_range": [scene.frame_start, scene.frame_end]}
    if head is None or not rigs:
        report["error"] = "no Head mesh or no mesh with shape keys imported"
    else:
        rig = rigs[0]
        keys = rig.data.shape_keys.key_blocks
        weights = np.array([k.value for k in keys[1:]])
        d = np.linalg.norm(world_points(rig) - world_points(head), axis=1) * 100.0  # m -> cm
        report.update({"rig": rig.name, "shape_keys": len(keys) - 1,
                       "weights_min": float(weights.min()), "weights_max": float(weights.max()),
                       "max_cm": float(d.max()), "mean_cm": float(d.mean())})
    with open(os.path.join(out, "rig_report.json"), "w") as f:
        json.dump(report, f)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else None))
