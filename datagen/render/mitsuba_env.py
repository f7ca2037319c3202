"""Import Mitsuba with the right LLVM and variant, once per process.

Dr.Jit's CPU backend needs an LLVM newer than Debian 12's default (14/15 fail with
`Cannot select: fminimum`); we point it at libLLVM 19 when the user has not chosen one.
"""

from __future__ import annotations

import glob
import os

_LLVM_CANDIDATES = (
    "/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1",
    "/usr/lib/x86_64-linux-gnu/libLLVM-19.so",
    "/usr/lib/aarch64-linux-gnu/libLLVM.so.19.1",
    "/usr/lib/llvm-19/lib/libLLVM.so.1",
)
_variant = None


def _configure_llvm() -> None:
    if os.environ.get("DRJIT_LIBLLVM_PATH"):
        return
    for cand in list(_LLVM_CANDIDATES) + sorted(glob.glob("/usr/lib/*/libLLVM.so.2*")):
        if os.path.exists(cand):
            os.environ["DRJIT_LIBLLVM_PATH"] = cand
            return


def cuda_available() -> bool:
    import mitsuba as mi

    return "cuda_ad_rgb" in mi.variants() and os.path.exists("/dev/nvidia0")


def mitsuba(device: str = "auto"):
    """Return the mitsuba module with a variant set: cuda_ad_rgb on a GPU, else llvm_ad_rgb."""
    global _variant
    _configure_llvm()
    import mitsuba as mi

    want = "cuda_ad_rgb" if device == "cuda" or (device == "auto" and cuda_available()) else "llvm_ad_rgb"
    if _variant is None:
        mi.set_variant(want)
        _variant = want
    elif _variant != want:
        raise RuntimeError(f"Mitsuba variant {_variant} already active in this process; cannot switch to {want}")
    return mi


def update_on_one_thread(params) -> None:
    """params.update() (a SceneParameters) with Dr.Jit on one thread. An update that moves a shape
    rebuilds the BVH; a multi-threaded build gives a tree that depends on the thread count, and
    rays grazing an edge can then hit another triangle: so renders do not depend on the worker
    layout, every scene is built on one thread."""
    import drjit as dr

    threads = dr.thread_count()
    dr.set_thread_count(1)
    try:
        params.update()
    finally:
        dr.set_thread_count(threads)
