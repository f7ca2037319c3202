"""Per-identity cost of the headwear kinds (the print/knit tile, the fit, the hair tuck) on figure
identities at the quickstart's hair settings. Usage: python scripts/headwear_cost.py [KIND ...]
"""
import sys
import tempfile
import time

from datagen.figures import figure_manifest
from datagen.pipeline import Worker
from datagen.sampling import plan_sample, stage_rng, STAGE_HEADWEAR
from datagen.groom.groom import make_groom, _skin_triangles
from datagen.accessories.headwear import fit_headwear, headwear_texture, sample_headwear, tuck_hair
q = figure_manifest(4, 256)
w = Worker(q, tempfile.mkdtemp())
topo = w.model.topology
for i in (0, 1):
    spec = plan_sample(q, i)
    ident = w.geometry.identity(spec)
    g = make_groom(q.hair, q.job.seed, i, ident.mesh, topo, w.model.neutral)
    for kind in sys.argv[1:] or ("beanie", "headscarf"):
        rng = stage_rng(q.job.seed, STAGE_HEADWEAR, i)
        p = sample_headwear(rng, 1.0, [kind])
        t0 = time.perf_counter(); tex = headwear_texture(p, rng)
        t1 = time.perf_counter(); h = fit_headwear(p, tex, ident.mesh, _skin_triangles(topo), topo.landmarks68)
        t2 = time.perf_counter(); g2 = tuck_hair(g, h, ident.mesh, _skin_triangles(topo))
        t3 = time.perf_counter()
        print(f"identity {i} ({g.params.get('style')}, {len(g.points)} strands) {kind}: texture {t1-t0:.3f} s, fit {t2-t1:.3f} s, tuck_hair {t3-t2:.3f} s, {g2.params.get('under_headwear')}", flush=True)
