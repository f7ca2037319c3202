"""Skin tone across the Fitzpatrick types: the colorimetry table and docs/skin_tone_before_after.png.

`table` prints the spectral model's albedo at the middle of each type's melanin / eumelanin band
(blood and oxygenation at the middle of their default ranges) as linear Rec.709, B/R, G/R, CIE
L*a*b* (D65), ITA° = atan((L* - 50) / b*) and hue angle h_ab. `strip` renders one quickstart
identity (sample 0's shape, camera and light; glasses and the neural stage off) with each type's
middle skin at 128² and saves the six tiles (.npy), exposed as the contact sheet exposes them.
`figure` puts quickstart tiles 0 and 2 (the darker identity) and 5 (the lighter) from two contact
sheets, each as a before | after pair, over the strips. Usage (run `strip` once per checkout, with that checkout on PYTHONPATH):
    python scripts/skin_tone_figure.py table
    python scripts/skin_tone_figure.py strip OUT.npy
    python scripts/skin_tone_figure.py figure OUT.png --sheets BEFORE.png AFTER.png --strips A.npy [B.npy ...]
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
TYPES = ("I", "II", "III", "IV", "V", "VI")
_RGB_TO_XYZ = np.array([[0.4124564, 0.3575761, 0.1804375],
                        [0.2126729, 0.7151522, 0.0721750],
                        [0.0193339, 0.1191920, 0.9503041]])


def lab(rgb):
    xyz = np.asarray(rgb, np.float64) @ _RGB_TO_XYZ.T / _RGB_TO_XYZ.sum(1)
    f = np.where(xyz > (6 / 29) ** 3, np.cbrt(xyz), xyz / (3 * (6 / 29) ** 2) + 4 / 29)
    return 116 * f[..., 1] - 16, 500 * (f[..., 0] - f[..., 1]), 200 * (f[..., 1] - f[..., 2])


def type_middles():
    from datagen import appearance as A

    return [(float(np.sqrt(lo * hi)), float(np.mean(e))) for (lo, hi), e in
            zip(A.FITZPATRICK_MELANIN, A.FITZPATRICK_EUMELANIN)]


def table() -> None:
    from datagen import appearance as A

    hb, ox = (float(np.mean(A.DEFAULT_RANGES[k])) for k in ("haemoglobin", "oxygenation"))
    print(f"blood {hb:.3f}, oxygenation {ox:.3f}")
    print("| type | melanin | eumelanin | albedo (linear RGB) | B/R | G/R | L* | a* | b* | ITA° | h_ab° |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name, (mel, eu) in zip(TYPES, type_middles()):
        rgb = A.skin_albedo_rgb(mel, hb, eu, ox)
        L, a, b = lab(rgb)
        print(f"| {name} | {mel:.3f} | {eu:.2f} | {rgb[0]:.3f} {rgb[1]:.3f} {rgb[2]:.3f} | {rgb[2] / rgb[0]:.2f} | "
              f"{rgb[1] / rgb[0]:.2f} | {L:.1f} | {a:.1f} | {b:.1f} | {np.degrees(np.arctan((L - 50) / b)):.1f} | "
              f"{np.degrees(np.arctan2(b, a)):.1f} |")


def strip(out: str, resolution: int = 128) -> None:
    from datagen import display
    from datagen.manifest import load_manifest
    from datagen.pipeline import Worker
    from datagen.sampling import plan_sample

    r = dataclasses.replace
    q = load_manifest(REPO / "manifests" / "quickstart.toml")
    q = r(q, camera=r(q.camera, resolution=[resolution] * 2), projection=r(q.projection, enabled=False),
          accessories=r(q.accessories, glasses_probability=0.0), appearance=r(q.appearance, texture_resolution=256))
    # the contact sheet's exposure of this checkout (light-metered where it exists)
    meter = getattr(display, "meter_light_exposure", None)
    tiles = []
    with tempfile.TemporaryDirectory() as tmp:
        w = Worker(q, tmp)
        base = plan_sample(q, 0)
        for k, (mel, eu) in enumerate(type_middles()):
            # a new identity index per type: the worker caches one identity's maps by index
            spec = r(base, identity_index=1000 + k, appearance={**base.appearance, "melanin": mel, "eumelanin_ratio": eu})
            p = w.render(spec, complete=False).passes
            e = meter(p["beauty"], p["skin_mask"], p["albedo"]) if meter else display.meter_exposure(p["beauty"], p["skin_mask"])
            tiles.append(display.to_uint8(display.to_display(p["beauty"], e)))
    np.save(out, np.stack(tiles))


def _tile(sheet: np.ndarray, i: int, size: int = 256, pad: int = 4) -> np.ndarray:
    rows, cols = divmod(i, 4)
    y, x = pad + rows * (size + pad), pad + cols * (size + pad)
    return sheet[y:y + size, x:x + size]


def _shrink(img: np.ndarray, f: int) -> np.ndarray:
    h, w = img.shape[0] // f * f, img.shape[1] // f * f
    return img[:h, :w].reshape(h // f, f, w // f, f, 3).mean((1, 3)).round().astype(np.uint8)


def _read_png(path) -> np.ndarray:
    import zlib

    data = Path(path).read_bytes()
    pos, chunks, w = 8, [], 0
    while pos < len(data):
        n = int.from_bytes(data[pos:pos + 4], "big")
        tag, body = data[pos + 4:pos + 8], data[pos + 8:pos + 8 + n]
        if tag == b"IHDR":
            w, h = int.from_bytes(body[:4], "big"), int.from_bytes(body[4:8], "big")
            assert body[8] == 8 and body[9] == 2, "8-bit RGB PNGs (datagen's writer) only"
        elif tag == b"IDAT":
            chunks.append(body)
        pos += 12 + n
    raw = np.frombuffer(zlib.decompress(b"".join(chunks)), np.uint8).reshape(h, 1 + 3 * w)
    assert np.all(raw[:, 0] == 0), "unfiltered rows only (datagen's writer)"
    return raw[:, 1:].reshape(h, w, 3)


def figure(out: str, sheets: list[str], strips: list[str], tiles=(0, 2, 5)) -> None:
    from datagen.display import write_png

    pad, bg = 4, 24
    before, after = (_read_png(s) for s in sheets)
    gap = np.full((128, pad, 3), bg, np.uint8)
    top = np.concatenate([x for i in tiles for x in (gap, _shrink(_tile(before, i), 2), _shrink(_tile(after, i), 2))][1:], 1)
    rows = [top] + [np.concatenate([np.concatenate([t, np.full((t.shape[0], pad, 3), bg, np.uint8)], 1)
                                    for t in np.load(s)], 1)[:, :-pad] for s in strips]
    width = max(r.shape[1] for r in rows)
    canvas = [np.full((pad, width + 2 * pad, 3), bg, np.uint8)]
    for r in rows:
        row = np.full((r.shape[0], width + 2 * pad, 3), bg, np.uint8)
        row[:, pad:pad + r.shape[1]] = r
        canvas += [row, np.full((pad, width + 2 * pad, 3), bg, np.uint8)]
    write_png(out, np.concatenate(canvas, 0))


def main() -> None:
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="cmd", required=True)
    sub.add_parser("table")
    s = sub.add_parser("strip")
    s.add_argument("out")
    s.add_argument("--resolution", type=int, default=128)
    f = sub.add_parser("figure")
    f.add_argument("out")
    f.add_argument("--sheets", nargs=2, required=True)
    f.add_argument("--strips", nargs="+", required=True)
    a = ap.parse_args()
    if a.cmd == "table":
        table()
    elif a.cmd == "strip":
        strip(a.out, a.resolution)
    else:
        figure(a.out, a.sheets, a.strips)


if __name__ == "__main__":
    main()
