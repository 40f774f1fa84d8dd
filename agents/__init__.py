"""ManiSkill agents of tandem3d_ms (registered on import)."""
from .disco_finger import DiscoFinger, FingerGeometry, FINGER

__all__ = ["DiscoFinger", "FingerGeometry", "FINGER"]
