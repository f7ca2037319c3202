"""Models trained on real faces, for measuring renders: dlib's detector, its 68-point predictor
(trained on iBUG 300-W), its 5-point predictor and its ResNet face-recognition embedding.

Optional: `pip install datagen[bench]` (dlib-bin, face-recognition-models). Imported lazily by
the benchmarks and tests only; datagen itself never needs them. The model files are located
without importing `face_recognition_models` (its __init__ needs pkg_resources, which newer
setuptools no longer ships).
"""

from __future__ import annotations

import importlib.util
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..errors import DatagenError

# The embedding's standard decision threshold: Euclidean distance below it = same person
# (dlib's documented operating point on LFW).
SAME_PERSON_THRESHOLD = 0.6


def available() -> str | None:
    """None when dlib and the models are importable, else why not."""
    if importlib.util.find_spec("dlib") is None:
        return "dlib is not installed (pip install dlib-bin)"
    if importlib.util.find_spec("face_recognition_models") is None:
        return "face-recognition-models is not installed (pip install face-recognition-models)"
    return None


def _model_path(name: str) -> str:
    spec = importlib.util.find_spec("face_recognition_models")
    if spec is None or not spec.submodule_search_locations:
        raise DatagenError(f"bench: {available()}")
    path = Path(list(spec.submodule_search_locations)[0]) / "models" / name
    if not path.exists():
        raise DatagenError(f"bench: model file {path} is missing")
    return str(path)


@lru_cache(maxsize=1)
def models():
    """(dlib, detector, predictor68, predictor5, recogniser), loaded once per process."""
    why = available()
    if why:
        raise DatagenError(f"bench: {why}")
    import dlib

    return (dlib, dlib.get_frontal_face_detector(),
            dlib.shape_predictor(_model_path("shape_predictor_68_face_landmarks.dat")),
            dlib.shape_predictor(_model_path("shape_predictor_5_face_landmarks.dat")),
            dlib.face_recognition_model_v1(_model_path("dlib_face_recognition_resnet_model_v1.dat")))


def face_box(image_u8: np.ndarray, landmarks_xy: np.ndarray):
    """The detector's box of the face whose landmarks are given (largest overlap with their
    bounding box), upsampling once; without a detection, a box around the landmarks sized like
    the detector's. Returns (dlib.rectangle, detected: bool)."""
    dlib, det = models()[:2]
    x0, y0 = landmarks_xy.min(axis=0)
    x1, y1 = landmarks_xy.max(axis=0)
    best, best_iou = None, 0.0
    for r in det(np.ascontiguousarray(image_u8), 1):
        ix = max(0.0, min(x1, r.right()) - max(x0, r.left()))
        iy = max(0.0, min(y1, r.bottom()) - max(y0, r.top()))
        inter = ix * iy
        union = (x1 - x0) * (y1 - y0) + r.width() * r.height() - inter
        if union > 0 and inter / union > best_iou:
            best, best_iou = r, inter / union
    if best is not None and best_iou > 0.3:
        return best, True
    return dlib.rectangle(int(x0), int(y0), int(x1), int(y1)), False


def embed(image_u8: np.ndarray, landmarks_xy: np.ndarray) -> tuple[np.ndarray, bool]:
    """128-d ResNet descriptor of the face (aligned by the 5-point predictor in its box)."""
    _, _, _, p5, rec = models()
    img = np.ascontiguousarray(image_u8[..., :3])
    box, detected = face_box(img, np.asarray(landmarks_xy, np.float64))
    return np.array(rec.compute_face_descriptor(img, p5(img, box)), np.float64), detected


def predict68(image_u8: np.ndarray, landmarks_xy: np.ndarray) -> tuple[np.ndarray, bool]:
    """(68, 2) pixel positions from dlib's 300-W predictor (pixel-centre convention as dlib's:
    integer coordinates at pixel centres, so +0.5 to match datagen's corner origin)."""
    _, _, p68, _, _ = models()
    img = np.ascontiguousarray(image_u8[..., :3])
    box, detected = face_box(img, np.asarray(landmarks_xy, np.float64))
    s = p68(img, box)
    return np.array([[s.part(k).x + 0.5, s.part(k).y + 0.5] for k in range(68)], np.float64), detected
