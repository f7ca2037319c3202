"""Multi-channel OpenEXR read/write with documented channel names and encodings.

Every pass is stored as float32 (HDR and geometry; half would overflow at 65504 and lose
sub-millimetre precision) except integer labels, stored as uint32. The header carries a JSON
attribute `datagen` describing each layer: meaning, units, encoding (linear, except the
camera's processed `image`, which is sRGB as a camera saves it: DISPLAY_ENCODED), and background value.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import numpy as np
import OpenEXR

UINT_BACKGROUND = np.uint32(0xFFFFFFFF)  # triangle_id of background pixels in the file
# uint32 layers whose background (-1 in memory) is UINT_BACKGROUND in the file.
TRIANGLE_LAYERS = ("triangle_id", "mesh_triangle_id")

# layer -> (channel suffixes, dtype, description)
LAYERS: dict[str, tuple[tuple[str, ...], str, str]] = {
    "beauty": (("R", "G", "B"), "float32", "linear Rec.709 radiance of the skin render (scene-referred, HDR)"),
    "alpha": (("A",), "float32", "coverage of any rendered part over a fixed 4x4 sub-pixel grid; 8x8 (render.alpha_edge_grid) within 1 px of a strand or a silhouette/part edge"),
    "skin_mask": (("Y",), "float32", "1 where the composite keeps the render (kept skin region visible at the pixel centre)"),
    "segmentation": (("id",), "uint32", "part id at the pixel centre (legend in dataset.json), 0 background "
                     "(87 where a backplate is seen)"),
    "depth": (("Z",), "float32", "camera-space Z (along the optical axis) in cm at the pixel centre, 0 background "
              "(backplate pixels too: a photo has no depth)"),
    "normal": (("X", "Y", "Z"), "float32", "world-space interpolated shading normal (no normal map), unit, 0 background"),
    "uv": (("U", "V"), "float32", "UDIM texture coordinates of the ICT model (face tile u in [0,1), head [1,2))"),
    "albedo": (("R", "G", "B"), "float32", "diffuse albedo, linear Rec.709, as the renderer sampled it"),
    "triangle_id": (("id",), "uint32", "index into the USD mesh's triangle list; 4294967295 background"),
    "mesh_triangle_id": (("id",), "uint32", "on torso, garment, glasses and set pixels: index into the face list "
                         "(triangles) of the USD mesh prim of the pixel's part (legend mesh_triangle_id.prims; "
                         "the prim carries datagen:meshTriangleIdLayer); 4294967295 elsewhere (head: see "
                         "triangle_id)"),
    "barycentric": (("b1", "b2"), "float32", "p = (1-b1-b2) v0 + b1 v1 + b2 v2 of the visible triangle "
                    "(triangle_id's on the head, mesh_triangle_id's on the parts it indexes), 0 elsewhere"),
    "position": (("X", "Y", "Z"), "float32", "world-space position in cm of the visible point, 0 background"),
    "canonical_position": (("X", "Y", "Z"), "float32",
                           "model-space position (cm) of the visible point on the generic neutral head "
                           "(neutral identity, neutral expression): dense correspondence across samples"),
    "hair_orientation": (("angle", "confidence"), "float32",
                         "strands (hair, brows, lashes, beard; datagen.render.orientation): angle in [0, pi) of the "
                         "pixel-centre strand's tangent projected into the image, x right, y down, 0 = +x "
                         "(horizontal), pi/2 = vertical, growing clockwise as viewed, mod pi; confidence in [0, 1] "
                         "= |mean of (cos 2a, sin 2a)| over the pixel centre and a 4x4 sub-pixel grid, non-strand "
                         "samples counting 0 (coherence x strand coverage); angle 0 and confidence 0 where the centre is on no strand"),
    "projection": (("R", "G", "B"), "float32", "the generator's image P warped back from its crop, linear "
                   "(sRGB-decoded display image divided by the sample's exposure)"),
    "composite": (("R", "G", "B"), "float32", "(G*M)·I + (1 - G*M)·P, linear (as projection)"),
    "neural_alpha": (("A",), "float32", "composite weight of the render (1 keeps the ray-traced pixel)"),
    "neural_valid": (("Y",), "float32", "1 where the generator's crop covers the pixel (else no inpainting)"),
    "composite_segmentation": (("id",), "uint32", "labels of the composite: the render's part id where the "
                               "composite keeps the render (neural_alpha = 1), 255 (inpainted) where the "
                               "generator painted any part of the pixel"),
    "image": (("R", "G", "B"), "float32", "the camera's processed image (sensor section, datagen.isp): "
              "exposure, Bayer mosaic, noise, white balance, demosaic, colour matrix, tone curve, "
              "sharpening, sRGB, chroma subsampling and JPEG, decoded; display-encoded sRGB, exactly "
              "k / 255 (round(255 x) is the 8-bit pixel); the training input, beauty stays linear"),
}
# Layers stored display-encoded (sRGB) rather than linear.
DISPLAY_ENCODED = {"image": "sRGB (IEC 61966-2-1), 8-bit values k / 255"}
# Layers whose channels are the rendered part names (one 0/1 float32 channel per part).
PART_LAYERS = {
    "visible": "1 where the part is the first surface at the pixel centre",
    "amodal": "1 where the part lies anywhere along the pixel-centre ray (visible if nothing occluded it)",
}


# Inpainting variants v >= 1 (projection.variants) add "projection_v<v>" and "composite_v<v>",
# described like their variant-0 layers.
VARIANT_LAYERS = ("projection", "composite")
_VARIANT = re.compile(r"^(%s)_v([1-9][0-9]*)$" % "|".join(VARIANT_LAYERS))


def variant_layer(name: str, v: int) -> str:
    return name if v == 0 else f"{name}_v{v}"


def layer_spec(layer: str) -> tuple[tuple[str, ...], str, str]:
    """(channel suffixes, dtype, meaning) of a layer, variant layers included; KeyError if unknown."""
    if layer in LAYERS:
        return LAYERS[layer]
    m = _VARIANT.match(layer)
    if m is None:
        raise KeyError(f"unknown EXR layer {layer!r}; known: {sorted(LAYERS)} and "
                       f"{[n + '_v<k>' for n in VARIANT_LAYERS]}")
    suffixes, dtype, meaning = LAYERS[m.group(1)]
    return suffixes, dtype, f"inpainting variant {m.group(2)} (own basis seed): {meaning}"


def _channel_names(layer: str) -> list[str]:
    return [f"{layer}.{s}" for s in layer_spec(layer)[0]]


def encode_layers(passes: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """(H, W[, C]) arrays keyed by layer name -> EXR channel dict."""
    channels = {}
    for layer, arr in passes.items():
        if layer in PART_LAYERS:  # {part name: (H, W)}
            for part, m in arr.items():
                channels[f"{layer}.{part}"] = np.ascontiguousarray(np.asarray(m, np.float32))
            continue
        names = _channel_names(layer)
        dtype = layer_spec(layer)[1]
        a = np.asarray(arr)
        if a.ndim == 2:
            a = a[..., None]
        if a.shape[-1] != len(names):
            raise ValueError(f"layer {layer}: {a.shape[-1]} channels, expected {len(names)}")
        for k, name in enumerate(names):
            c = a[..., k]
            if dtype == "uint32":
                c = np.where(c < 0, UINT_BACKGROUND, c).astype(np.uint32) if layer in TRIANGLE_LAYERS else c.astype(np.uint32)
            else:
                c = c.astype(np.float32)
            channels[name] = np.ascontiguousarray(c)
    return channels


def write_exr(path: str | os.PathLike, passes: dict[str, np.ndarray], attributes: dict | None = None) -> None:
    meta = {"layers": {}}
    for k, v in passes.items():
        if k in PART_LAYERS:
            meta["layers"][k] = {"channels": [f"{k}.{p}" for p in v], "dtype": "float32",
                                 "meaning": PART_LAYERS[k], "encoding": "linear"}
        else:
            _, dtype, meaning = layer_spec(k)
            meta["layers"][k] = {"channels": _channel_names(k), "dtype": dtype, "meaning": meaning,
                                 "encoding": DISPLAY_ENCODED.get(k, "linear")}
    if attributes:
        meta.update(attributes)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage, "datagen": json.dumps(meta)}
    with OpenEXR.File(header, encode_layers(passes)) as f:
        f.write(str(path))


def write_rgb_texture(path: str | os.PathLike, image: np.ndarray) -> None:
    """A plain float32 texture (R,G,B or Y) for USD material inputs: no datagen layers."""
    a = np.asarray(image, np.float32)
    names = ("R", "G", "B") if a.ndim == 3 and a.shape[-1] == 3 else ("Y",)
    if a.ndim == 2:
        a = a[..., None]
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, {n: np.ascontiguousarray(a[..., k]) for k, n in enumerate(names)}) as f:
        f.write(str(path))


def write_half_texture(path: str | os.PathLike, image: np.ndarray) -> None:
    """An RGB texture in half floats (ZIP): for values in about [0, 1] (albedo, an encoded
    normal map) half keeps ~5e-4 at a quarter of float32's compressed bytes."""
    a = np.asarray(image).astype(np.float16)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, {c: np.ascontiguousarray(a[..., k]) for k, c in enumerate("RGB")}) as f:
        f.write(str(path))


def read_exr(path: str | os.PathLike) -> tuple[dict[str, np.ndarray], dict]:
    """Read back into layers: (H, W[, C]) arrays; triangle_id and mesh_triangle_id background
    becomes -1 (int64)."""
    # separate_channels: the binding would otherwise merge X.R/G/B into one "X" entry.
    with OpenEXR.File(str(path), separate_channels=True) as f:
        chans = {k: np.array(v.pixels) for k, v in f.channels().items()}
        header = dict(f.header())  # a copy: the binding empties its header dict on close
    meta = json.loads(header.get("datagen", "{}")) if isinstance(header.get("datagen"), str) else {}
    layers = {}
    for layer, (suffixes, dtype, _) in LAYERS.items():
        names = [f"{layer}.{s}" for s in suffixes]
        if not all(n in chans for n in names):
            continue
        stack = np.stack([chans[n] for n in names], axis=-1)
        if layer in TRIANGLE_LAYERS:
            stack = np.where(stack == UINT_BACKGROUND, -1, stack.astype(np.int64))
        layers[layer] = stack[..., 0] if len(names) == 1 else stack
    for layer in sorted({n.split(".", 1)[0] for n in chans if _VARIANT.match(n.split(".", 1)[0])}):
        names = _channel_names(layer)
        if all(n in chans for n in names):
            layers[layer] = np.stack([chans[n] for n in names], axis=-1)
    for layer in PART_LAYERS:
        parts = {n.split(".", 1)[1]: chans[n] for n in sorted(chans) if n.startswith(layer + ".")}
        if parts:
            layers[layer] = parts
    return layers, meta


def read_texture(path: str | os.PathLike) -> np.ndarray:
    with OpenEXR.File(str(path), separate_channels=True) as f:
        chans = {k: np.array(v.pixels) for k, v in f.channels().items()}
    if "R" in chans:
        return np.stack([chans["R"], chans["G"], chans["B"]], axis=-1)
    return chans["Y"]


def exr_layers_present(path: Path) -> list[str]:
    return sorted(read_exr(path)[0])
