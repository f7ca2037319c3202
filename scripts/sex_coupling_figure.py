"""Contact sheet of identity.sex_coupling (datagen.sex_coupling): one view of each identity with
the coupling off (left of each pair) and on (right), from two `datagen bench identity` contact
sheets of the same seed (the same identities, views, expressions and lights), plus a table of
what the coupling changed per identity (its structure axis, facial style, scalp style, length,
baldness pattern):

    datagen bench identity --identities 12 --views 4 --out OFF
    datagen bench identity --identities 12 --views 4 --manifest QUICKSTART_WITH_COUPLING --out ON
    PYTHONPATH=. python scripts/sex_coupling_figure.py --sheets OFF/identity_sheet.png ON/identity_sheet.png \
        --manifest QUICKSTART_WITH_COUPLING [--out docs/sex_coupling.png]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def changes(manifest_path: str, identities: int, views: int) -> list[str]:
    """One line per identity: its axis and its hair draws with the coupling off -> on."""
    import dataclasses

    from datagen.bench.identity import bench_manifest
    from datagen.groom.facial import draw_facial_params
    from datagen.groom.groom import draw_params
    from datagen.manifest import load_manifest
    from datagen.sampling import STAGE_HAIR, STAGE_SEX_COUPLING, sample_proportions, stage_rng

    m = bench_manifest(load_manifest(manifest_path), identities, views, 30.0, 256)
    c = m.identity.sex_coupling
    m = dataclasses.replace(m, identity=dataclasses.replace(m.identity, sex_coupling=0.0))
    out = []
    for i in range(identities):
        s = sample_proportions(m, i)["sex_axis"]
        ref = float(stage_rng(m.job.seed, STAGE_SEX_COUPLING, i).uniform())
        cells = []
        for cc in (0.0, c):
            f = draw_facial_params(m.hair, m.job.seed, i, s, cc)["facial_style"]
            g = draw_params(m.hair, stage_rng(m.job.seed, STAGE_HAIR, i), s, cc, ref)
            cells.append(f"{f} / {g['style']} {g['length_cm']:.0f} cm / {g['pattern']}")
        out.append(f"identity {i:2d}  axis {s:+.2f}  {cells[0]}  ->  {cells[1]}")
    return out


def main(argv=None) -> int:
    from datagen.display import write_png
    from scripts.identity_look_figure import sheet_pairs

    ap = argparse.ArgumentParser()
    ap.add_argument("--sheets", nargs=2, metavar=("OFF", "ON"), required=True)
    ap.add_argument("--manifest", required=True, help="the coupled manifest of the ON sheet (for the table)")
    ap.add_argument("--identities", type=int, default=12)
    ap.add_argument("--views", type=int, default=4)
    ap.add_argument("--view", type=int, default=0, help="which view of each identity")
    ap.add_argument("--out", default="docs/sex_coupling.png")
    a = ap.parse_args(argv)
    write_png(Path(a.out), sheet_pairs(*a.sheets, view=a.view))
    print("\n".join(changes(a.manifest, a.identities, a.views)))
    print(f"wrote {a.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
