"""ManiSkill tasks of tandem3d_ms (registered on import)."""
from .tactile_recognize import ACTION_NAMES, TactileRecognizeEnv, check_action

__all__ = ["ACTION_NAMES", "TactileRecognizeEnv", "check_action"]
