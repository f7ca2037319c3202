"""Benchmarks: `datagen bench NAME`. They print figures and write JSON; they never assert."""

from __future__ import annotations


def add_bench_parsers(sub) -> None:
    from . import executors, pipeline, render, spine

    spine.add_parser(sub)
    render.add_parser(sub)
    pipeline.add_parsers(sub)
    executors.add_parser(sub)
    __import__("datagen.bench.project", fromlist=["add_parser"]).add_parser(sub)  # datagen bench project
    __import__("datagen.bench.sequence", fromlist=["add_parser"]).add_parser(sub)  # datagen bench sequence
    __import__("datagen.bench.completion", fromlist=["add_parser"]).add_parser(sub)  # datagen bench completion
    __import__("datagen.bench.hair", fromlist=["add_parser"]).add_parser(sub)  # datagen bench hair
    __import__("datagen.bench.orientation", fromlist=["add_parser"]).add_parser(sub)  # datagen bench orientation
    __import__("datagen.bench.alpha", fromlist=["add_parser"]).add_parser(sub)  # datagen bench alpha
    __import__("datagen.bench.hair_sides", fromlist=["add_parser"]).add_parser(sub)  # datagen bench hair-sides
    __import__("datagen.bench.portrait", fromlist=["add_parser"]).add_parser(sub)  # datagen bench portrait
    __import__("datagen.bench.camera", fromlist=["add_parser"]).add_parser(sub)  # datagen bench camera
    __import__("datagen.bench.body", fromlist=["add_parser"]).add_parser(sub)  # datagen bench body
    __import__("datagen.bench.face_detail", fromlist=["add_parser"]).add_parser(sub)  # datagen bench face-detail
    __import__("datagen.bench.backgrounds", fromlist=["add_parser"]).add_parser(sub)  # datagen bench backgrounds
    __import__("datagen.bench.identity", fromlist=["add_parser"]).add_parser(sub)  # datagen bench identity
    __import__("datagen.bench.landmarks", fromlist=["add_parser"]).add_parser(sub)  # datagen bench landmarks
    __import__("datagen.bench.mesh_ids", fromlist=["add_parser"]).add_parser(sub)  # datagen bench mesh-ids
    __import__("datagen.bench.wrinkles", fromlist=["add_parser"]).add_parser(sub)  # datagen bench wrinkles
    __import__("datagen.bench.usd_maps", fromlist=["add_parser"]).add_parser(sub)  # datagen bench usd-maps
    __import__("datagen.bench.translucency", fromlist=["add_parser"]).add_parser(sub)  # datagen bench translucency
    __import__("datagen.bench.kernels", fromlist=["add_parser"]).add_parser(sub)  # datagen bench kernels
    __import__("datagen.bench.ageing", fromlist=["add_parser"]).add_parser(sub)  # datagen bench ageing
