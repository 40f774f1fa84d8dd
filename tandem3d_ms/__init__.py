"""tandem3d_ms: TANDEM3D active tactile object recognition as a ManiSkill3 task.

Importing the package registers the ``disco_finger`` agent and the ``TactileRecognize-v0`` task with
ManiSkill and gymnasium, so ``gym.make("TactileRecognize-v0")`` and
``gym.make("tandem3d_ms:TactileRecognize-v0")`` both work.
"""
from tandem3d_ms.agents import DiscoFinger, FINGER  # noqa: F401  (registers the agent)
from tandem3d_ms.env.noise import NOISE_PRESETS, NoiseModel, make_noise  # noqa: F401
from tandem3d_ms.env.objects import YCB10, resolve_objects  # noqa: F401
from tandem3d_ms.tasks import ACTION_NAMES, TactileRecognizeEnv  # noqa: F401  (registers the task)

__version__ = "0.1.0"
ENV_ID = "TactileRecognize-v0"
