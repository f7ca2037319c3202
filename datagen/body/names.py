"""Names the manifest validates against (pure data: parsing imports no geometry)."""

# Segmentation ids of the body's part kinds (registry: new kinds state their id, >= 64).
TORSO_PART_ID = 80
GARMENT_PART_ID = 81

NECKLINES = ("crew", "vneck")
FABRICS = ("jersey", "rib", "twill")
# Garment kinds (clothing.kinds): the T-shirt (its neckline from clothing.necklines) and the kinds
# of datagen.body.garment_kinds, which carry a collar, a hood or a neck band of their own (the jacket:
# an open outer shell over the T-shirt, datagen.body.jacket).
GARMENT_KINDS = ("tshirt", "collared_shirt", "hoodie", "sweater", "jacket")
# The kinds' trim meshes, numbered in this order after the garment body (mesh_triangle_id), each a
# USD prim /World/Body/Garment<Trim>.
TRIM_ORDER = ("Yoke", "Collar", "Buttons", "Hood", "Cords", "Band", "Jacket", "JacketCollar")
