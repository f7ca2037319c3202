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
ls /usr/lib/*/libLLVM.so.19* >/dev/null 2>&1 || need_pkgs+=(libllvm19)
python3 -c "import venv, ensurepip" >/dev/null 2>&1 || need_pkgs+=(python3-venv)
command -v git >/dev/null 2>&1 || need_pkgs+=(git)
if [ ${#need_pkgs[@]} -gt 0 ]; then
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need_pkgs[@]}"
fi

[ -x .venv/bin/python ] || python3 -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
# torch pinned: 2.13.0 is the CPU build these machines install from local disk in seconds.
.venv/bin/python -m pip install -q "torch==2.13.0"
.venv/bin/python -m pip install -q -e ".[test]"

# The face model: datagen never ships it. Use one already converted, else import the kit.
if ! .venv/bin/python -c "from datagen.facemodel import locate_face_model; locate_face_model()" 2>/dev/null; then
  kit="${DATAGEN_ICT_KIT:-${XDG_CACHE_HOME:-$HOME/.cache}/datagen/ICT-FaceKit}"
  if [ ! -d "$kit/FaceXModel" ]; then
    echo "Fetching ICT-FaceKit (MIT licence) into $kit"
    git clone --depth 1 https://github.com/ICT-VGL/ICT-FaceKit.git "$kit"
    (cd "$kit" && git lfs pull 2>/dev/null || true)
  fi
  .venv/bin/datagen assets import-ict "$kit"
fi
.venv/bin/python -c "from datagen.facemodel import locate_face_model; print('face model:', locate_face_model())"
