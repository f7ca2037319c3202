#!/usr/bin/env bash
# One-step set-up on a fresh Debian/Ubuntu machine: system libraries, a virtualenv with datagen
# and its test tools, and the ICT face model (imported from the official ICT-FaceKit release
# with datagen's own importer unless a converted model is already where datagen looks).
set -euo pipefail
cd "$(dirname "$0")/.."

SUDO=""
[ "$(id -u)" -eq 0 ] || SUDO="sudo"

# Mitsuba 3.9 / Dr.Jit 1.5 need LLVM >= 16 for the CPU backend (14/15: "Cannot select: fminimum").
need_pkgs=()
have_llvm() { ls /usr/lib/*/libLLVM.so.1[6-9]* /usr/lib/*/libLLVM-1[6-9]*.so /usr/lib/*/libLLVM.so.2* >/dev/null 2>&1; }
have_llvm || need_pkgs+=(libllvm19)
python3 -c "import venv, ensurepip" >/dev/null 2>&1 || need_pkgs+=(python3-venv)
command -v git >/dev/null 2>&1 || need_pkgs+=(git)
# bpy (Blender as a module, tests/test_blender.py) links these X11/GL client libraries.
for lib_pkg in libX11.so.6:libx11-6 libXrender.so.1:libxrender1 libXfixes.so.3:libxfixes3 \
               libXi.so.6:libxi6 libxkbcommon.so.0:libxkbcommon0 libXext.so.6:libxext6 \
               libSM.so.6:libsm6 libGL.so.1:libgl1; do
  ldconfig -p 2>/dev/null | grep -q "${lib_pkg%%:*}" || need_pkgs+=("${lib_pkg#*:}")
done
if [ ${#need_pkgs[@]} -gt 0 ]; then
  $SUDO apt-get update -qq
  if ! DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need_pkgs[@]}"; then
    if ! have_llvm; then
      cat >&2 <<'MSG'
setup: could not install libllvm19 (not packaged for this release: Debian 11 and older, Ubuntu 22.04
and older). Mitsuba's CPU backend needs LLVM 16 or newer. Either add the LLVM project's apt
repository for your release and install libllvm19 from it, or install any libLLVM >= 16 and point
Dr.Jit at it: export DRJIT_LIBLLVM_PATH=/path/to/libLLVM.so. Then run this script again.
MSG
    fi
    exit 1
  fi
fi

[ -x .venv/bin/python ] || python3 -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
# torch pinned: 2.13.0 is the CPU build these machines install from local disk in seconds.
.venv/bin/python -m pip install -q "torch==2.13.0"
# bench: dlib and its real-face models, which the identity / landmark benchmarks and tests use.
.venv/bin/python -m pip install -q -e ".[test,bench]"

# Blender as a Python module for the DCC round trip (tests/test_blender.py), in a virtualenv of
# its own (bpy is a whole Blender, ~1 GB installed, and pins numpy). The wheel exists for one
# Python per release: where it cannot be installed the reason goes to .venv-bpy/UNAVAILABLE and
# that test skips with it. Imported from / because bpy must not start beside a cycles.py.
BPY_VERSION=5.0.1
repo="$(pwd)"
if ! (cd / && "$repo/.venv-bpy/bin/python" -c "import bpy; assert bpy.app.version_string == '$BPY_VERSION'") >/dev/null 2>&1; then
  rm -rf .venv-bpy
  bpy_log="$(mktemp)"
  if python3 -m venv .venv-bpy >"$bpy_log" 2>&1 \
     && .venv-bpy/bin/python -m pip install -q "bpy==$BPY_VERSION" >>"$bpy_log" 2>&1 \
     && (cd / && "$repo/.venv-bpy/bin/python" -c "import bpy" >>"$bpy_log" 2>&1); then
    echo "bpy $BPY_VERSION: installed in .venv-bpy"
  else
    mkdir -p .venv-bpy
    { echo "pip install bpy==$BPY_VERSION with $(python3 --version 2>&1) failed:"; grep -v "^WARNING" "$bpy_log" | tail -n 3; } \
      > .venv-bpy/UNAVAILABLE
    echo "bpy $BPY_VERSION unavailable here (tests/test_blender.py will skip): see .venv-bpy/UNAVAILABLE"
  fi
  rm -f "$bpy_log"
fi

# The face model: datagen never ships it. Use one already converted, else import the kit.
if ! .venv/bin/python -c "from datagen.facemodel import locate_face_model; locate_face_model()" 2>/dev/null; then
  kit="${DATAGEN_ICT_KIT:-${XDG_CACHE_HOME:-$HOME/.cache}/datagen/ICT-FaceKit}"
  # The release the importer verifies against (2020-12-01, "Read and write halfedge tex
  # coords" merged); later revisions renumber vertices. Its OBJ files are plain git blobs (no
  # Git LFS at this commit), so git alone fetches them.
  ict_commit=da5f95a607f5e6b37755b38d3385d7f2853732e5
  if [ ! -d "$kit/FaceXModel" ]; then
    echo "Fetching ICT-FaceKit (MIT licence) at $ict_commit into $kit"
    mkdir -p "$kit"
    git -C "$kit" init -q
    git -C "$kit" fetch -q --depth 1 https://github.com/ICT-VGL/ICT-FaceKit.git "$ict_commit"
    git -C "$kit" checkout -q FETCH_HEAD
  fi
  .venv/bin/datagen assets import-ict "$kit"
fi
.venv/bin/python -c "from datagen.facemodel import locate_face_model; print('face model:', locate_face_model())"
