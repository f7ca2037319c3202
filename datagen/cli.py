"""`datagen` command line: run, validate, export nerf, assets import-ict, bench.

Exit codes: 0 success, 1 validation found problems, 2 bad input (manifest, paths, assets).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .errors import DatagenError


def _cmd_run(args) -> int:
    from .checks import preflight
    from .executors.local import run_job
    from .manifest import load_manifest

    m = load_manifest(args.manifest)
    out = args.out or m.job.output
    if not out:
        raise DatagenError("--out: no output directory given and job.output is empty in the manifest")
    # Paths, weights, HDR maps, disk and memory, before anything is written to --out.
    preflight(m, out, field="--out" if args.out else "job.output")
    summary = run_job(m, Path(out), workers=args.workers, progress=not args.no_progress,
                      executor=args.executor, address=args.address)
    by = f", {summary.workers} worker{'s' if summary.workers != 1 else ''}" if args.executor == "local" else ""
    print(f"{summary.root}: {summary.samples_ok} samples ok, {summary.samples_quarantined} quarantined, "
          f"{summary.shards_committed} shards written, {summary.shards_skipped} already present, "
          f"{summary.wall_s:.1f} s{by}")
    sheet = summary.root / "contact_sheet.png"
    if sheet.exists():
        print(f"contact sheet: {sheet}")
    return 0


def _cmd_validate(args) -> int:
    from .validate import validate_dataset

    report = validate_dataset(Path(args.dir), deep=not args.quick)
    if args.json:
        print(json.dumps(report.to_dict(), indent=1))
    else:
        print(report.summary())
    return 0 if report.ok else 1


def _worker_count(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = -1
    if n < 0:
        raise argparse.ArgumentTypeError(f"got {text!r}; allowed: an integer >= 0 (0 = automatic)")
    return n


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="datagen", description="Synthetic face datasets with exact ground truth.")
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("run", help="generate (or resume) the dataset of a manifest")
    r.add_argument("manifest", help="TOML or JSON job manifest")
    r.add_argument("--out", help="dataset directory (default: job.output)")
    r.add_argument("--workers", type=_worker_count, default=0,
                   help="local worker processes; 0 (default) = one per CPU core, at most one per shard "
                        "and as many as fit the available memory (outputs are the same for any count)")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.add_argument("--executor", choices=("local", "ray"), default="local",
                   help="local worker processes (default) or Ray actors (--workers = actor count, "
                        "0 = one per cluster GPU, else per CPU)")
    r.add_argument("--address", default=None,
                   help="Ray cluster to join (e.g. auto or HEAD:6379); default: start a local one")
    r.set_defaults(func=_cmd_run)

    v = sub.add_parser("validate", help="check a dataset against its index and re-derived ground truth")
    v.add_argument("dir")
    v.add_argument("--quick", action="store_true", help="files, checksums and NaN only; skip re-derivation")
    v.add_argument("--json", action="store_true", help="machine-readable per-sample report")
    v.set_defaults(func=_cmd_validate)

    a = sub.add_parser("assets", help="manage the face model and other assets")
    asub = a.add_subparsers(dest="assets_command", required=True)
    from .assets.ict_import import add_import_ict_parser

    add_import_ict_parser(asub)

    b = sub.add_parser("bench", help="benchmarks (figures, never assertions)")
    bsub = b.add_subparsers(dest="bench_command", required=True)
    from .bench import add_bench_parsers

    add_bench_parsers(bsub)

    x = sub.add_parser("export", help="convert a dataset for other codebases")
    xsub = x.add_subparsers(dest="export_command", required=True)
    from .export.nerf import add_parser as add_export_nerf

    add_export_nerf(xsub)  # datagen export nerf
    from .render.plates import add_backgrounds_parser  # `datagen backgrounds plates`

    add_backgrounds_parser(sub)

    from .neural.prior import add_prior_parser  # `datagen prior train`

    add_prior_parser(sub)

    s = sub.add_parser("serve", help="HTTP job endpoint: submit manifests, follow jobs, download samples")
    from .service import add_serve_arguments, cmd_serve

    add_serve_arguments(s)
    s.set_defaults(func=cmd_serve)
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except DatagenError as exc:
        print(f"datagen: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("datagen: interrupted; committed shards are kept, run again to resume", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
