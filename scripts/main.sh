#!/usr/bin/env bash
# The main job, end to end: install, get the object meshes, run TactileRecognize-v0 episodes,
# print the results table and write a video and a picture of the readings under results/.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
PY="${PYTHON:-python3}"
if [ -z "${TANDEM3D_OBJECT_DIR:-}" ]; then
  echo "== YCB objects: ManiSkill's download (set TANDEM3D_OBJECT_DIR to use a folder of meshes instead)"
  "$PY" -m mani_skill.utils.download_asset ycb -y
fi
"$PY" -m tandem3d_ms.cli prepare-assets
"$PY" -m tandem3d_ms.cli demo --out results/demo "$@"
