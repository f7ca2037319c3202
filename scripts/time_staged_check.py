"""Time StagedShardValidator on shard 0 of a dataset: python scripts/time_staged_check.py DIR"""
import json, sys, time
from pathlib import Path
from datagen.io.shards import DatasetLayout
from datagen.validate import StagedShardValidator
root = Path(sys.argv[1])
t0 = time.perf_counter(); v = StagedShardValidator(root); t1 = time.perf_counter()
layout = DatasetLayout(root)
sd = layout.shard_dir(0); index = json.loads((sd / "index.json").read_text())
v.check(sd, index)  # warm
t2 = time.perf_counter(); found = v.check(sd, index); t3 = time.perf_counter()
n = len(index["samples"])
print(f"setup {t1-t0:.2f} s; check {(t3-t2)/n:.3f} s/sample over {n}; failures {found}")
