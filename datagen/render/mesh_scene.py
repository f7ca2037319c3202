"""The worker's scene without its curves: what the amodal peel casts the meshes' layers against.

A pixel-centre ray through long hair meets 20 and more strands before the scalp, and peeling the
full scene restarts it after each: most of the peel's cost under hair, and rays deeper than its
layer cap never reached the head behind. Here the same rays meet the meshes alone, a few layers
each. The strand parts' own amodal masks are still peeled in the full scene (passes.peel_parts).

Copies, not shared shapes: a Mitsuba shape in two scenes is rebuilt in whichever scene updates
it, and marking the shared meshes dirty here would recompute the vertex normals the renderer
set. Each copy holds its source's `face_tri_id` (fixed per job: the face model's triangles, -1 on
the labelled meshes, whose label decides); every `sync` takes the faces and positions
(rectangles: `to_world`) from the full scene's parameters, Dr.Jit array to Dr.Jit array, since
contributors change a mesh's faces per identity (the glasses' frame, the garment) and its points
per sample, and rebuilds this scene's BVH on one thread, as the full scene's is built.
Unlabelled emitters (the area-light panels, which the peel passes through) are left out.
"""

from __future__ import annotations


class MeshOnlyScene:
    def __init__(self, renderer):
        mi = renderer.mi
        self.mi = mi
        self._source = renderer.params
        labelled = {shape.id(): pid for shape, pid, _ in _labels(renderer)}
        self._mesh_keys, self._transforms = [], []  # parameter keys copied by every sync
        objects, self._pid = {"type": "scene"}, {}
        for shape in renderer.scene.shapes():
            key = shape.id()
            if f"{key}.vertex_positions" in self._source:
                objects[key] = self._mesh_copy(key)
                self._mesh_keys += [f"{key}.faces", f"{key}.vertex_positions"]
            elif "control_points" in mi.traverse(shape).keys() or (shape.is_emitter() and key not in labelled):
                continue  # curves, and the light panels nothing is labelled on
            elif str(shape).startswith("Rectangle[") and f"{key}.to_world" in self._source:
                objects[key] = mi.load_dict({"type": "rectangle"})  # placed by sync
                self._transforms.append(f"{key}.to_world")
            else:  # a new kind of shape: copy it here, or the peel would miss its part
                raise NotImplementedError(f"the mesh-only scene cannot copy shape {key!r}: {str(shape).split('[')[0]}")
            if key in labelled:
                self._pid[key] = labelled[key]
        self.scene = mi.load_dict(objects)
        self.params = mi.traverse(self.scene)
        by_id = {s.id(): s for s in self.scene.shapes()}
        # [(shape in this scene, part id)] of the labelled meshes, in the full scene's label order.
        self.labels = [(by_id[key], pid) for key, pid in self._pid.items()]

    def _mesh_copy(self, key: str):
        mi, src = self.mi, self._source
        faces, positions = src[f"{key}.faces"], src[f"{key}.vertex_positions"]
        mesh = mi.Mesh(key, len(positions) // 3, len(faces) // 3, has_vertex_normals=False,
                       has_vertex_texcoords=False)
        p = mi.traverse(mesh)
        p["faces"], p["vertex_positions"] = faces, positions
        p.update()
        if f"{key}.face_tri_id" in src:
            mesh.add_attribute("face_tri_id", 1, src[f"{key}.face_tri_id"])
        return mesh

    def sync(self) -> None:
        """Take the full scene's current faces, positions and transforms; rebuild the BVH (one thread)."""
        from .mitsuba_env import update_on_one_thread

        for k in self._mesh_keys + self._transforms:
            self.params[k] = self._source[k]
        update_on_one_thread(self.params)


def _labels(renderer) -> list:
    fn = getattr(renderer, "ground_truth_labels", None)
    return fn() if fn is not None else []
