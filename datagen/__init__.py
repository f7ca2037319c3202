"""datagen: synthetic face datasets with exact ground truth.

Pipeline (one module per stage, plain records between them):
manifest -> sampling -> facemodel -> appearance -> render -> (projection -> composite)
-> io (EXR, USD, shards) -> validate.
"""

__version__ = "0.1.0"
# Bump when the on-disk layout or a channel/record meaning changes.
SCHEMA_VERSION = 1
