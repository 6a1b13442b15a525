#!/usr/bin/env bash
# One command for a fresh machine: system libraries bpy needs, a project-local .venv with the
# pinned packages of requirements.txt, then the main job (render the example sky with a halo).
#   ./setup.sh            set up and render   (the README's first command)
#   ./setup.sh --no-run   set up only         (what .ci/run uses before the tests)
set -euo pipefail
cd "$(dirname "$0")"

python=""
for candidate in python3.11 python3; do
    if command -v "$candidate" >/dev/null 2>&1 && "$candidate" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))'; then
        python=$candidate
        break
    fi
done
if [ -z "$python" ]; then
    echo "setup.sh: Python 3.11 is required (the bpy 4.5 LTS wheels are cp311 only)" >&2
    exit 1
fi

# Shared libraries the bpy wheel links against; installed from Debian only when missing.
missing=0
for lib in libX11.so.6 libXrender.so.1 libXxf86vm.so.1 libXfixes.so.3 libXi.so.6 libxkbcommon.so.0 libSM.so.6 libGL.so.1 libEGL.so.1 libgomp.so.1; do
    ldconfig -p | grep -q "$lib" || missing=1
done
if [ "$missing" = 1 ]; then
    if [ "$(id -u)" = 0 ]; then sudo=""; else sudo="sudo"; fi
    $sudo apt-get update -qq
    $sudo apt-get install -y -qq libx11-6 libxrender1 libxxf86vm1 libxfixes3 libxi6 libxkbcommon0 libsm6 libgl1 libegl1 libgomp1
fi

[ -x .venv/bin/python ] || "$python" -m venv .venv
.venv/bin/python -m pip install --quiet --disable-pip-version-check -r requirements.txt

if [ "${1:-}" != "--no-run" ]; then
    .venv/bin/python examples/sky_scene.py
fi
