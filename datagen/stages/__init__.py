"""The stages of one sample, each built from its own manifest section (see docs/stages.md).

    plan_sample (sampling) -> GeometryStage -> RenderStage (scene contributors) ->
    image stages in IMAGE_STAGES order (completion, sensor, calibration) -> WriterStage

Adding an image stage = a module here with a class that has `name`, `layers`, `enabled`,
`groups(specs)` (or none: one sample at a time) and `process(samples)`, plus one line in
IMAGE_STAGES. Adding a scene contributor: see render/contributors/__init__.py.
"""

from __future__ import annotations

from ..registry import Registry
from .calibration import CalibrationStage
from .completion import CompletionStage
from .geometry import GeometryStage
from .render import RenderStage, configure_threads
from .sensor import SensorStage
from .writer import WriterStage, dataset_header, ensure_dataset_files

# Image stages run after the render, in this order, on groups of rendered samples.
IMAGE_STAGES = (CompletionStage, SensorStage, CalibrationStage)

__all__ = ["GeometryStage", "RenderStage", "CompletionStage", "SensorStage", "CalibrationStage", "WriterStage", "IMAGE_STAGES", "build_registry",
           "configure_threads", "dataset_header", "ensure_dataset_files"]


def build_registry(m, topology) -> Registry:
    """Parts and layers of a job, from the contributors and stages it switches on (raises on any
    collision). Cheap: builds no scene and starts no renderer."""
    from ..render.contributors import build_contributors

    return Registry.build([*build_contributors(m, topology), RenderStage, *IMAGE_STAGES])
