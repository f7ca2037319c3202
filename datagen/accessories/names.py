"""Names the manifest validates against (pure data: parsing imports no geometry)."""

# Segmentation ids of the accessories' part kinds (registry: new kinds state their id, >= 64).
GLASSES_FRAME_PART_ID = 82
GLASSES_LENS_PART_ID = 83

RIM_SHAPES = ("round", "soft_square", "rectangle")

FACE_MASK_PART_ID = 86
FACE_MASK_PRIM = "/World/Accessories/FaceMask"  # the sample's USD mesh of the fitted mask
MASK_KINDS = ("surgical", "cloth")

EARRINGS_PART_ID = 85
EARRING_KINDS = ("stud", "hoop")

HEADWEAR_PART_ID = 84
HEADWEAR_KINDS = ("beanie", "cap", "headscarf")
