"""Data shipped with tandem3d_ms: the finger URDF, object-set definitions and checkpoints."""
from pathlib import Path

ASSET_DIR = Path(__file__).resolve().parent
