#!/usr/bin/env bash
# The main job, end to end and offline: install, find the object meshes (the package's own YCB10 meshes,
# or $TANDEM3D_OBJECT_DIR's), then
#  - with shipped checkpoints (assets/checkpoints/tandem3d_{low,high}.pt): evaluate them under their noise,
#    print the results table beside the paper's and write results/ (JSON, table, plots, video, pictures);
#    EPISODES (default 100) sets the evaluation size;
#  - without them: run episodes with the scripted touch-seeking explorer (tandem3d demo), print the
#    summary and write results/demo/ (summary.json, video, readings picture).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
PY="${PYTHON:-python3}"
EPISODES="${EPISODES:-100}"
"$PY" -m tandem3d_ms.cli prepare-assets
if [ ! -f assets/checkpoints/tandem3d_low.pt ] || [ ! -f assets/checkpoints/tandem3d_high.pt ]; then
  echo "== no shipped TANDEM3D checkpoints: scripted explorer demo"
  "$PY" -m tandem3d_ms.cli demo --out results/demo
  exit 0
fi
mkdir -p results
for noise in low high; do
  echo "== TANDEM3D, trained and evaluated under $noise noise, $EPISODES episodes"
  "$PY" -m tandem3d_ms.cli eval --checkpoint "assets/checkpoints/tandem3d_$noise.pt" --noise "$noise" \
    --episodes "$EPISODES" --json "results/tandem3d_$noise.json" --plots "results/plots_$noise"
done
"$PY" -m tandem3d_ms.cli render --checkpoint assets/checkpoints/tandem3d_low.pt --noise low --episodes 1 \
  --out results/render
"$PY" - <<'PYEOF'
import json
rows = ["| method | noise | episodes | #actions | #points | success rate |", "|---|---|---|---|---|---|"]
for noise in ("low", "high"):
    s = json.load(open(f"results/tandem3d_{noise}.json"))
    rows.append(f"| TANDEM3D (tandem3d-ms) | {noise} | {s['episodes']} | {s['actions_mean']:.1f} +- {s['actions_std']:.1f} "
                f"| {s['points_mean']:.2f} +- {s['points_std']:.2f} | {s['success_rate']:.3f} |")
rows += ["| TANDEM3D (paper, Table I) | low | 1000 | 45.73 +- 96.88 | 9.42 +- 9.83 | 0.98 |",
         "| TANDEM3D (paper, Table I) | high | 1000 | 43.02 +- 71.08 | 9.81 +- 10.61 | 0.93 |"]
open("results/table.md", "w").write("\n".join(rows) + "\n")
print("\n".join(rows))
print("\nresults/table.md, results/tandem3d_{low,high}.json, results/plots_{low,high}/*.png, "
      "results/render/*.mp4 and *.png")
PYEOF
