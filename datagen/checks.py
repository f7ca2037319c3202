"""Pre-flight: everything a job reads or writes is checked before the first sample renders.

`preflight(m, out)` raises a `ManifestError` (field path, value, what is allowed) for:
  - an output path the OS cannot create (a component over 255 bytes, a path over 4095 bytes,
    an existing non-directory, a parent that cannot be written);
  - a face model that is missing or not a file;
  - every environment map in `lights.environment.hdr_dir` that does not read or holds NaN/Inf;
  - generator, VGG16 and face-parser weights that do not load;
  - a job whose estimated output does not fit the free disk space, or whose estimated working
    set of one sample does not fit the available memory (naming the fields that drive them).
It writes nothing: the CLI and the service call it before `run_job`, so a refused manifest
leaves no file in --out.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from .errors import DatagenError, ManifestError

NAME_MAX = 255  # bytes per path component (ext4, xfs, btrfs, apfs)
PATH_MAX = 4095  # bytes of a whole path (Linux PATH_MAX - 1)
# Uncompressed bytes per pixel of each pass as written (EXR float32/uint32 channels).
_PASS_CHANNELS = {"beauty": 3, "alpha": 1, "skin_mask": 1, "segmentation": 1, "depth": 1, "normal": 3,
                  "uv": 2, "albedo": 3, "triangle_id": 1, "barycentric": 2, "position": 3,
                  "canonical_position": 3, "hair_orientation": 2}
DISK_HEADROOM = 1.10  # the estimate plus 10 % must fit
# Scalp hair per control point of the scene's strand slots (hair.strands upper bound x
# hair.points_per_strand): Mitsuba's B-spline curve shape with its BVH holds ~170 B (measured:
# 100k strands x 16 points 321 MB resident, 20k 107 MB), held twice (the renderer's scene and the
# validator's re-cast), plus the contributor's float64 model and parked copies and the groom.
HAIR_BYTES_PER_CONTROL_POINT = 460
FIXED_DATASET_BYTES = 64 << 20  # rig, topology, dataset.json, reports (the rig is ~40 MB)


def path_limits_error(path: str | os.PathLike) -> str | None:
    """Why the OS would refuse this path by its name alone (None when it would not)."""
    s = os.fspath(path)
    try:
        b = s.encode("utf-8")
    except UnicodeEncodeError:
        return "the path is not valid UTF-8 (lone surrogate)"
    if b"\x00" in b:
        return "the path holds a NUL byte"
    if len(b) > PATH_MAX:
        return f"the path is {len(b)} bytes long; at most {PATH_MAX}"
    for part in Path(s).parts:
        n = len(part.encode("utf-8"))
        if n > NAME_MAX:
            return f"a path component is {n} bytes long; at most {NAME_MAX} ({part[:24]}...)"
    return None


def _nearest_existing(p: Path) -> Path:
    p = Path(os.path.abspath(p))
    while not p.exists():
        p = p.parent
    return p


def check_output(out: str | os.PathLike, field: str = "--out") -> Path:
    """The output directory could be created (or reused) without writing anything now."""
    allowed = "a directory path the OS can create (components <= 255 bytes, writable parent)"
    problem = path_limits_error(out)
    if problem:
        raise ManifestError(field, str(out), f"{allowed}: {problem}")
    p = Path(out).expanduser()
    try:
        if p.exists() and not p.is_dir():
            raise ManifestError(field, str(out), f"{allowed}: it exists and is not a directory")
        base = _nearest_existing(p)
    except OSError as exc:
        raise ManifestError(field, str(out), f"{allowed}: {exc.strerror}") from None
    if not base.is_dir():
        raise ManifestError(field, str(out), f"{allowed}: {base} is not a directory")
    if not os.access(base, os.W_OK | os.X_OK):
        raise ManifestError(field, str(out), f"{allowed}: {base} is not writable")
    return base


def _weights_error(field: str, value: str, what: str, exc: BaseException) -> ManifestError:
    msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    return ManifestError(field, value, f"{what} ({type(exc).__name__}: {msg[:300]})")


def check_weights(m) -> None:
    """Generator, VGG16 and face-parser files load (the loaders the renderer uses)."""
    pr = m.projection
    if pr.enabled and pr.generator:
        what = "empty (the bundled prior) or a generator that loads (StyleGAN2-ADA pickle or datagen .safetensors)"
        try:
            from .neural.checkpoints import open_generator

            open_generator(pr.generator)
        except Exception as exc:  # noqa: BLE001 - any loader failure is the file's fault
            raise _weights_error("projection.generator", pr.generator, what, exc) from None
    if pr.enabled and pr.vgg16:
        what = "empty (masked L1 + SSIM) or torchvision VGG16 weights (.pth state dict or .safetensors)"
        try:
            from .neural.vgg import load_vgg16

            load_vgg16(pr.vgg16)
        except Exception as exc:  # noqa: BLE001
            raise _weights_error("projection.vgg16", pr.vgg16, what, exc) from None
    if pr.enabled and pr.initialiser == "encoder":
        from .neural.encoder import load_encoder_for

        load_encoder_for(pr)  # ManifestError naming projection.initialiser / projection.encoder
    if pr.face_parser:
        what = "empty (λ_seg off) or a TorchScript face-parsing network (torch.jit.save)"
        try:
            from .neural.parsing import load_face_parser

            load_face_parser(pr.face_parser)
        except Exception as exc:  # noqa: BLE001
            raise _weights_error("projection.face_parser", pr.face_parser, what, exc) from None


def check_hdr_maps(m) -> None:
    """Every map the job may pick reads as finite RGB (the renderer's own loader)."""
    env = m.lights.environment
    if "hdr" not in env.sources:
        return
    from .manifest import list_hdr_maps

    maps = list_hdr_maps(env.hdr_dir)
    if not maps:
        raise ManifestError("lights.environment.hdr_dir", env.hdr_dir,
                            "an existing folder holding at least one .exr or .hdr file")
    from .render.environment import _load_hdr

    w, h = env.resolution
    for p in maps:
        try:
            _load_hdr(str(p), w, h)
        except Exception as exc:  # noqa: BLE001 - AssetError or anything the reader raises
            raise ManifestError("lights.environment.hdr_dir", env.hdr_dir,
                                f"a folder whose .exr/.hdr maps all read as finite RGB ({p.name}: "
                                f"{str(exc)[:300]})") from None


def check_face_model(m) -> None:
    from .errors import AssetError
    from .facemodel import locate_face_model

    try:
        locate_face_model(m.face_model.path or None)
    except AssetError as exc:
        if m.face_model.path:
            raise ManifestError("face_model.path", m.face_model.path, str(exc).split(": ", 1)[-1]) from None
        raise


def estimate_resources(m) -> dict:
    """Upper-bound estimates: bytes written by the whole job, bytes held per sample in flight."""
    w, h = m.camera.resolution
    px = w * h
    passes = list(m.render.passes)
    ch = sum(_PASS_CHANNELS.get(p, 0) for p in passes)
    if "part_masks" in passes:
        ch += 2 * len(m.render.parts)
    if m.projection.enabled:
        ch += (3 + 3) * m.projection.variants + 2
    per_sample_disk = px * ch * 4 + 2 * 26719 * 3 * 4 + (64 << 10)  # EXR + posed points (USD) + records
    t = m.appearance.texture_resolution
    n_ident = min(m.identity.count, m.job.samples)
    ident_disk = t * t * 4 * 4 * 2  # albedo and detail maps per identity (float32 RGBA bound)
    disk = m.job.samples * per_sample_disk + n_ident * ident_disk + FIXED_DATASET_BYTES
    spp = m.render.spp
    # The integrator holds a few float32 images per pass and its sample buffer (spp x 4 x px).
    mem = px * (ch * 4 * 4 + min(spp, 64) * 16) + t * t * 4 * 4 * 6 + (512 << 20)
    hair_mem = hair_memory_bytes(m)
    return {"disk_bytes": int(disk), "memory_bytes": int(mem + hair_mem), "hair_memory_bytes": int(hair_mem),
            "per_sample_disk_bytes": int(per_sample_disk)}


def hair_memory_bytes(m) -> int:
    """Memory the scalp groom's strand slots hold in a worker (0 without hair)."""
    if not m.hair.enabled:
        return 0
    from .groom.groom import lod_points, lod_slots, pixel_footprint_cm

    f = pixel_footprint_cm(m.camera)  # the slots the job's level of detail keeps
    return lod_slots(m.hair, f) * lod_points(m.hair, f) * HAIR_BYTES_PER_CONTROL_POINT


def available_memory() -> int | None:
    """MemAvailable in bytes (what the memory check and the automatic worker count plan for)."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def check_resources(m, out: str | os.PathLike) -> dict:
    est = estimate_resources(m)
    base = _nearest_existing(Path(out).expanduser())
    try:
        free = shutil.disk_usage(base).free
    except OSError:
        free = None
    if free is not None and est["disk_bytes"] * DISK_HEADROOM > free:
        raise ManifestError(
            "job.samples", m.job.samples,
            f"a job that fits the free disk space: about {est['disk_bytes'] / 1e9:.2f} GB estimated "
            f"(job.samples x camera.resolution {m.camera.resolution} x {len(m.render.passes)} render.passes) "
            f"but {free / 1e9:.2f} GB are free under {base}")
    check_memory(m, est, available_memory())
    return est


def check_memory(m, est: dict, available: int | None) -> None:
    """A sample's estimated working set must fit `available` bytes; the error names the field
    that drives the estimate most (the groom's strand slots, or the image)."""
    if available is None or est["memory_bytes"] <= available:
        return
    hair = est.get("hair_memory_bytes", 0)
    if hair > est["memory_bytes"] - hair:
        raise ManifestError(
            "hair.strands", m.hair.strands,
            f"a groom that fits in memory: about {est['memory_bytes'] / 1e9:.2f} GB estimated per sample, "
            f"{hair / 1e9:.2f} GB of it the hair (hair.strands upper bound {m.hair.strands[1]} x "
            f"hair.points_per_strand {m.hair.points_per_strand}), but {available / 1e9:.2f} GB are available")
    raise ManifestError(
        "camera.resolution", m.camera.resolution,
        f"a sample that fits in memory: about {est['memory_bytes'] / 1e9:.2f} GB estimated per sample "
        f"(camera.resolution x render.passes x render.spp, appearance.texture_resolution "
        f"{m.appearance.texture_resolution}) but {available / 1e9:.2f} GB are available")


def preflight(m, out: str | os.PathLike, *, field: str = "--out") -> dict:
    """All checks above, in order; returns the resource estimate. Writes nothing."""
    check_output(out, field)
    check_face_model(m)
    check_hdr_maps(m)
    check_weights(m)
    try:
        return check_resources(m, out)
    except OSError as exc:  # pragma: no cover - the filesystem changed under us
        raise DatagenError(f"{field} {out}: {exc.strerror}") from None
