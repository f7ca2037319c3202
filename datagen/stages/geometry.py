"""Geometry and appearance: the face model evaluated for a sample, and each identity's assets.

    identity(spec) -> IdentityAssets    mesh + skin maps + iris colour, once per identity
    pose(spec, identity) -> PosedHead   identity + expression, posed in world space

Built from the `face_model`, `identity` and `appearance` sections (through the SampleSpec).
"""

from __future__ import annotations

import dataclasses

from ..appearance import AppearanceParams, UVAtlas, make_appearance_maps
from ..facemodel import FaceModel, pose_points
from ..records import IdentityAssets, PosedHead
from ..sampling import IRIS_PALETTE, STAGE_APPEARANCE, stage_seed


class GeometryStage:
    name = "geometry"

    def __init__(self, manifest, model: FaceModel):
        self.m = manifest
        self.model = model
        self._atlas = None
        self._scalp = None
        self._face_rig = None
        self._neck = None
        self._eye_atlas = None
        self._mouth_geo = None
        self._proportions_rig = None
        self._identity: IdentityAssets | None = None
        self.identity_builds = 0

    def identity(self, spec) -> IdentityAssets:
        """The sample's identity; the last one is kept (identities own contiguous samples)."""
        if self._identity is not None and self._identity.index == spec.identity_index:
            return self._identity
        mesh, proportions = self.proportioned(spec, self.model.identity_mesh(spec.identity))
        if self._atlas is None:
            self._atlas = UVAtlas(self.model.topology, self.model.neutral, resolution=self.m.appearance.texture_resolution)
        facial = self.facial_params(spec)
        accessories = self.accessories(spec, mesh)
        atlas = self._atlas.with_vertices(mesh)
        maps = make_appearance_maps(self.appearance(spec, facial), atlas,
                                    seed=stage_seed(self.m.job.seed, STAGE_APPEARANCE, spec.identity_index))
        ageing = getattr(spec, "ageing", None)
        if ageing:
            from ..ageing import paint_age_spots

            maps = paint_age_spots(maps, atlas, ageing)  # under the makeup: blush covers them
        if spec.makeup:
            from ..makeup import apply_makeup

            maps = apply_makeup(maps, atlas, spec.makeup)
        body = self.body(spec, mesh)
        groom = self.groom(spec, mesh, facial, body)
        draped = groom
        groom = self.hair_under_headwear(groom, accessories, mesh)
        groom = self.hair_under_glasses(groom, accessories, mesh)  # after the hat: an identity can wear both
        if groom is not draped:  # hair re-pressed under a hat or the glasses' temples: back out of the body
            groom = self.settle_on_body(groom, body, mesh)
        self._identity = IdentityAssets(index=spec.identity_index, mesh=mesh, maps=maps,
                                        iris_rgb=tuple(IRIS_PALETTE[spec.iris]), groom=groom,
                                        body=body, accessories=accessories,
                                        eyes=self.eyes(spec), mouth=self.mouth(spec), proportions=proportions,
                                        wrinkles=self.wrinkles(spec, atlas, maps, proportions))
        self.identity_builds += 1
        return self._identity

    def proportioned(self, spec, mesh):
        """The identity's neutral mesh with its proportions (datagen.proportions) applied, before
        every expression and every asset built on the mesh (groom, body, glasses). (mesh, record)."""
        look = getattr(spec, "look", None)
        if spec.proportions is None and look is None:
            return mesh, None
        from ..proportions import LEVERS, deform, make_rig

        if self._proportions_rig is None:
            self._proportions_rig = make_rig(self.model.topology, self.model.neutral)
        # The look's eye levers ride on the proportions' field (without proportions: a field of
        # zero levers, the eye similarity alone).
        params = spec.proportions or {"levers": dict.fromkeys(LEVERS, 0.0), "sag": 0.0}
        mesh, check = deform(mesh, self._proportions_rig, params, look)
        if spec.proportions is None:
            return mesh, None
        return mesh, {**spec.proportions, "check": check}

    def wrinkles(self, spec, atlas, maps, proportions):
        """The identity's expression-wrinkle templates (datagen.wrinkles), None when off."""
        section = self.m.appearance.wrinkles
        if not section.enabled:
            return None
        import time

        import numpy as np

        from ..sampling import STAGE_WRINKLES
        from ..wrinkles import make_wrinkle_templates

        t0 = time.perf_counter()
        rng = np.random.default_rng(stage_seed(self.m.job.seed, STAGE_WRINKLES, spec.identity_index))
        out = make_wrinkle_templates(atlas, maps, rng, section, (proportions or {}).get("age"))
        out.build_s = time.perf_counter() - t0
        return out

    def facial_params(self, spec) -> dict | None:
        """The identity's lash/brow/facial-hair draws (datagen.groom.facial), None without hair."""
        if not self.m.hair.enabled:
            return None
        from ..groom.facial import draw_facial_params

        from ..identity_look import brow_params

        return {**draw_facial_params(self.m.hair, self.m.job.seed, spec.identity_index, *self.sex_coupling(spec)),
                **brow_params(getattr(spec, "look", None))}

    def sex_coupling(self, spec) -> tuple:
        """(sex axis, coupling) the groom reads (datagen.sex_coupling): the proportions' axis
        as a plain value, (None, 0.0) without coupling or without proportions."""
        c = float(self.m.identity.sex_coupling)
        if not c or spec.proportions is None:
            return None, 0.0
        return float(spec.proportions["sex_axis"]), c

    def appearance(self, spec, facial) -> AppearanceParams:
        """The sample's skin parameters; strands take over what they replace (a faint tint of
        the painted brows under strand brows, the stubble shadow from the facial-hair style)."""
        params = AppearanceParams(**spec.appearance)
        if facial is None:
            return params
        from ..groom.facial import appearance_overrides, brow_tint

        return dataclasses.replace(params, brow_darkness=params.brow_darkness * brow_tint(self.m.hair),
                                   **appearance_overrides(self.m.hair, facial))

    def eyes(self, spec):
        """The identity's iris patterns and sclera (datagen.eyes), or None when eyes.textured is off."""
        if not self.m.eyes.textured:
            return None
        import numpy as np

        from ..eyes import eye_atlas, make_eye_look
        from ..sampling import EYE_LOOK, STAGE_EYE_DETAIL

        if self._eye_atlas is None:
            self._eye_atlas = eye_atlas(self.model.topology, self.model.neutral, self.m.eyes.texture_resolution)
        rng = np.random.default_rng(np.random.SeedSequence(self.m.job.seed,
                                                           spawn_key=(STAGE_EYE_DETAIL, spec.identity_index, EYE_LOOK)))
        return make_eye_look(rng, spec.iris, IRIS_PALETTE[spec.iris], self._eye_atlas)

    def mouth(self, spec):
        """The identity's teeth shade, gums and tongue (datagen.mouth)."""
        import numpy as np

        from ..mouth import make_mouth_look, mouth_geometry
        from ..sampling import MOUTH_LOOK, STAGE_SKIN_DETAIL

        if self._mouth_geo is None:
            self._mouth_geo = mouth_geometry(self.model.topology, self.model.neutral)
        rng = np.random.default_rng(np.random.SeedSequence(self.m.job.seed,
                                                           spawn_key=(STAGE_SKIN_DETAIL, spec.identity_index, MOUTH_LOOK)))
        return make_mouth_look(rng, spec.appearance.get("melanin", 0.1), self._mouth_geo)

    def drape_body(self, body):
        """The body the groom drapes on (hair.drape_on_body, datagen.groom.drape), or None."""
        return body if body is not None and self.m.hair.drape_on_body else None

    def settle_on_body(self, groom, body, mesh):
        if groom is None or self.drape_body(body) is None:
            return groom
        from ..groom.drape import BodyCollider, settle
        from ..groom.groom import HeadCollider, _skin_triangles

        return settle(groom, BodyCollider(HeadCollider(mesh, _skin_triangles(self.model.topology)), body))

    def groom(self, spec, mesh, facial=None, body=None):
        """The identity's hair (datagen.groom), or None when the manifest has no hair; draped on
        the identity's body with hair.drape_on_body."""
        if not self.m.hair.enabled:
            return None
        from ..groom.groom import Scalp, make_groom, pixel_footprint_cm

        if self._scalp is None:
            self._scalp = Scalp(self.model.topology, self.model.neutral)
        sex_axis, coupling = self.sex_coupling(spec)
        g = make_groom(self.m.hair, self.m.job.seed, spec.identity_index, mesh, self.model.topology,
                       self.model.neutral, scalp=self._scalp, footprint_cm=pixel_footprint_cm(self.m.camera),
                       sex_axis=sex_axis, coupling=coupling, ageing=getattr(spec, "ageing", None),
                       body=self.drape_body(body))
        h = self.m.hair
        if not (h.lashes.enabled or h.brows.enabled or h.facial.enabled):
            return g
        from ..groom.facial import FaceRig, make_face_strands

        if self._face_rig is None:
            self._face_rig = FaceRig(self.model.topology, self.model.neutral)
        facial = facial if facial is not None else self.facial_params(spec)
        face = make_face_strands(h, self.m.job.seed, spec.identity_index, mesh, self._face_rig,
                                 (g.eumelanin, g.pheomelanin), facial)
        return dataclasses.replace(g, face=face, params={**g.params, **facial})

    def body(self, spec, mesh):
        """The identity's torso and garment (datagen.body), or None without [body]."""
        if not self.m.body.enabled:
            return None
        from ..body.assets import make_body
        from ..body.torso import neck_loop_ids

        if self._neck is None:  # the loop's order comes from the generic neutral, once
            self._neck = neck_loop_ids(self.model.topology, self.model.neutral)
        return make_body(self.m, spec.identity_index, mesh, self.model.topology, loop_ids=self._neck)

    def accessories(self, spec, mesh):
        """The identity's glasses (datagen.accessories), or None without [accessories]."""
        if not self.m.accessories.enabled:
            return None
        from ..accessories.assets import make_accessories

        return make_accessories(self.m, spec.identity_index, mesh, self.model.topology)

    def hair_under_headwear(self, groom, accessories, mesh):
        """The scalp groom with the hair under the identity's hat taken out (datagen.accessories.
        headwear.tuck_hair): the one groom the renderer draws and the writer stores."""
        hat = getattr(accessories, "headwear", None)
        if groom is None or hat is None:
            return groom
        from ..accessories.headwear import tuck_hair
        from ..groom.groom import _skin_triangles

        return tuck_hair(groom, hat, mesh, _skin_triangles(self.model.topology))

    def hair_under_glasses(self, groom, accessories, mesh):
        """The scalp groom pressed under the identity's glasses temples (datagen.accessories.
        temple_press): the arm rests on the hair. Nothing to do without glasses or hair."""
        glasses = getattr(accessories, "glasses", None)
        if groom is None or glasses is None or not len(groom.points):
            return groom
        from ..accessories.temple_press import press_under_temples
        from ..groom.groom import _skin_triangles

        return press_under_temples(groom, glasses, mesh, _skin_triangles(self.model.topology))

    def pose(self, spec, identity: IdentityAssets) -> PosedHead:
        points = pose_points(self.model.evaluate(spec.identity, spec.expression, identity_mesh=identity.mesh),
                             spec.head_rotation, spec.head_translation)
        return PosedHead(points_world=points, landmarks_3d=points[self.model.topology.landmarks68])
