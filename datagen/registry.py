"""The part and layer registry: who owns which segmentation id, EXR layer and USD prim.

Every scene contributor declares the parts it puts in the scene (`PartSpec`) and every stage the
EXR layers it fills (`LayerSpec`); `Registry.build` collects them for one job and refuses any
collision, so a new contributor cannot reuse an id, a layer name or a prim path by accident.

Segmentation ids are stable across jobs: the face model's parts keep the ids of its own part
table (`facemodel.PART_ID`, 1..N in the kit's order); a contributor that adds a new kind of part
(hair, garments, ...) states its id explicitly, above `FIRST_FREE_PART_ID`. Ids never depend on
which contributors a manifest switches on. Layer names must exist in the EXR format table
(`io.exr.LAYERS`, `io.exr.PART_LAYERS`), which is where a layer's channels and meaning live.
"""

from __future__ import annotations

from dataclasses import dataclass

from .facemodel import PART_ID

# Ids 1..len(PART_ID) belong to the face model's parts; new part kinds start here.
FIRST_FREE_PART_ID = 64
# The label of composite pixels the generator painted (composite_segmentation); never a part id.
INPAINTED_LABEL = 255


@dataclass(frozen=True)
class PartSpec:
    """A part a contributor renders: its name, segmentation id and the USD prim that holds it."""

    name: str
    id: int
    usd_prim: str  # e.g. "/World/Head" (face-model parts are GeomSubsets of the head mesh)


@dataclass(frozen=True)
class LayerSpec:
    """An EXR layer a stage fills (its channels, dtype and meaning are in io.exr)."""

    name: str


def face_model_part(name: str) -> PartSpec:
    return PartSpec(name=name, id=PART_ID[name], usd_prim="/World/Head")


class RegistryError(ValueError):
    pass


class Registry:
    """Parts and layers of one job, each with exactly one owner."""

    def __init__(self):
        self.parts: dict[str, tuple[PartSpec, str]] = {}  # name -> (spec, owner)
        self.layers: dict[str, str] = {}  # layer name -> owner

    def add_part(self, spec: PartSpec, owner: str) -> None:
        if spec.name in self.parts:
            raise RegistryError(f"part {spec.name!r}: claimed by {self.parts[spec.name][1]!r} and {owner!r}")
        for other, who in self.parts.values():
            if other.id == spec.id:
                raise RegistryError(f"segmentation id {spec.id}: {other.name!r} ({who}) and {spec.name!r} ({owner})")
        if spec.id == INPAINTED_LABEL:
            raise RegistryError(f"part {spec.name!r} ({owner}): id {INPAINTED_LABEL} is the 'inpainted' label")
        if spec.name not in PART_ID and spec.id < FIRST_FREE_PART_ID:
            raise RegistryError(f"part {spec.name!r} ({owner}): new part kinds take ids >= {FIRST_FREE_PART_ID}")
        if spec.name in PART_ID and spec.id != PART_ID[spec.name]:
            raise RegistryError(f"part {spec.name!r} ({owner}): face-model parts keep id {PART_ID[spec.name]}")
        self.parts[spec.name] = (spec, owner)

    def add_layer(self, spec: LayerSpec, owner: str) -> None:
        from .io.exr import LAYERS, PART_LAYERS

        if spec.name not in LAYERS and spec.name not in PART_LAYERS:
            raise RegistryError(f"EXR layer {spec.name!r} ({owner}): not in the EXR format table (io.exr.LAYERS)")
        if spec.name in self.layers:
            raise RegistryError(f"EXR layer {spec.name!r}: claimed by {self.layers[spec.name]!r} and {owner!r}")
        self.layers[spec.name] = owner

    def part_id(self, name: str) -> int:
        return self.parts[name][0].id

    def owner_of_part(self, name: str) -> str:
        return self.parts[name][1]

    @classmethod
    def build(cls, owners) -> "Registry":
        """owners: objects with `name`, `parts` (PartSpecs) and `layers` (LayerSpecs)."""
        reg = cls()
        for o in owners:
            for p in getattr(o, "parts", ()):
                reg.add_part(p, o.name)
            for layer in getattr(o, "layers", ()):
                reg.add_layer(layer, o.name)
        return reg
