"""Names the manifest validates against (pure data: parsing imports no geometry)."""

# Segmentation ids of the body's part kinds (registry: new kinds state their id, >= 64).
TORSO_PART_ID = 80
GARMENT_PART_ID = 81

NECKLINES = ("crew", "vneck")
FABRICS = ("jersey", "rib", "twill")
