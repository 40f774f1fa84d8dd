"""Checkpoints: written atomically, read with ``torch.load(weights_only=True)``, checked before use, and
turned back into networks."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from tandem3d_ms.env.objects import atomic_path
from tandem3d_ms.learner.models import NUM_OBJECTS, Discriminator, Explorer

FORMAT = "tandem3d-ms"
VERSION = 1


class CheckpointError(ValueError):
    pass


def save_checkpoint(path: str | Path, payload: dict) -> Path:
    """Write `payload` (tensors, dicts, lists, numbers, strings) so that a crash never leaves a torn file."""
    path = Path(path)
    with atomic_path(path) as tmp:
        torch.save({"format": FORMAT, "version": VERSION, **payload}, tmp)
    return path


def load_checkpoint(path: str | Path, require: tuple[str, ...] = ("discriminator",)) -> dict:
    """The checkpoint's dict, or a CheckpointError saying what is wrong with the file."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {str(path)!r} does not exist; expected a .pt file written by "
                              "`tandem3d train` (shipped ones are in assets/checkpoints/)")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # truncated, corrupt, or not a torch file
        raise CheckpointError(f"checkpoint {str(path)!r} cannot be read ({type(error).__name__}: {error}); "
                              "it is truncated or not a tandem3d-ms checkpoint") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CheckpointError(f"checkpoint {str(path)!r} is not a tandem3d-ms checkpoint "
                              f"(format {data.get('format') if isinstance(data, dict) else type(data).__name__!r})")
    if data.get("version") != VERSION:
        raise CheckpointError(f"checkpoint {str(path)!r} has version {data.get('version')!r}; expected {VERSION}")
    missing = [key for key in require if key not in data]
    if missing:
        raise CheckpointError(f"checkpoint {str(path)!r} lacks {missing}; it holds {sorted(data)}")
    return data


def load_state(module: torch.nn.Module, state: dict, what: str, path: str | Path) -> None:
    """load_state_dict with an error naming the checkpoint when the model does not match."""
    try:
        module.load_state_dict(state)
    except RuntimeError as error:
        raise CheckpointError(f"checkpoint {str(path)!r}: its {what} does not match this model "
                              f"({str(error).splitlines()[0]})") from None


WEIGHT_KEYS = ("explorer", "discriminator", "noise", "threshold", "max_points", "explorer_recency", "explorer_counters",
               "num_actions", "greedy", "recovery_after", "recovery_unstick", "recovery_new_point",
               "recipe", "recipe_settings", "phases", "object_ids", "iteration", "global_step", "elapsed", "args", "history")


def export_weights(source: str | Path, target: str | Path, discriminator_only: bool = False,
                   greedy: bool | None = None, recovery_after: int | None = None,
                   recovery_unstick: bool | None = None, recovery_new_point: bool | None = None,
                   **record) -> Path:
    """A shippable checkpoint: the networks and the run's record, without optimiser state or data buffers
    (and without the explorer, with `discriminator_only`).  `greedy` records how the explorer picks its
    moves when evaluated: its most likely move (True) or one sampled from its policy (False, the default
    of a checkpoint without the key); None keeps the source's.  `recovery_after` records after how many
    steps without a reading the finger goes back to the object (``explorers.recovery_action``; 0: never);
    None keeps the source's.  `recovery_unstick` records that the recovery also backs off after a move
    that touched at once and steps away from the object on its way up (``explorers.recovery_action``); None
    keeps the source's (a checkpoint without the key: it does not).  `recovery_new_point` records that the
    recovery counts from the newest new point instead of the newest reading (likewise).  `record` adds keys
    of ``WEIGHT_KEYS`` (a training recipe's ``recipe`` and ``phases``)."""
    recovery_after = check_recovery_after(recovery_after)
    data = load_checkpoint(source, require=("discriminator",) if discriminator_only else ("explorer",))
    if greedy is not None:
        data["greedy"] = bool(greedy)
    if recovery_after == 0:
        data.pop("recovery_after", None)
    elif recovery_after is not None:
        data["recovery_after"] = recovery_after
    if recovery_unstick is not None:
        data["recovery_unstick"] = bool(recovery_unstick)
    if recovery_new_point is not None:
        data["recovery_new_point"] = bool(recovery_new_point)
    unknown = sorted(set(record) - set(WEIGHT_KEYS))
    if unknown:
        raise ValueError(f"export record keys {unknown}; expected keys of {WEIGHT_KEYS}")
    data.update(record)
    keys = [k for k in WEIGHT_KEYS if not (discriminator_only and k == "explorer")]
    return save_checkpoint(target, {k: data[k] for k in keys if k in data})


def check_recovery_after(recovery_after) -> int | None:
    """`recovery_after` as an int >= 0 (or None), refused with a clear error otherwise."""
    if recovery_after is None:
        return None
    if isinstance(recovery_after, bool) or not isinstance(recovery_after, (int, np.integer)) or recovery_after < 0:
        raise ValueError(f"recovery_after={recovery_after!r}; expected a number of steps >= 0 (0: no recovery)")
    return int(recovery_after)


def load_agent(checkpoint: str | Path, all_in_one: bool = False) -> tuple[Explorer, Discriminator | None, dict]:
    """A checkpoint's explorer and discriminator (an all-in-one checkpoint has no discriminator: None)."""
    data = load_checkpoint(checkpoint, require=("explorer",) if all_in_one else ("explorer", "discriminator"))
    num_actions = int(data.get("num_actions", 12))
    if all_in_one and num_actions <= 12:
        raise CheckpointError(f"{checkpoint}: an explorer with {num_actions} actions; expected an all-in-one "
                              "checkpoint (12 moves plus one guess per object)")
    if not all_in_one and num_actions != 12:
        raise CheckpointError(f"{checkpoint} holds an all-in-one explorer ({num_actions} actions: 12 moves plus one "
                              "guess per object); expected a TANDEM3D checkpoint (12 moves and a discriminator); "
                              "evaluate it with `tandem3d table --methods all-in-one`")
    explorer = Explorer(num_actions=num_actions, recency=bool(data.get("explorer_recency", False)),
                        counters=bool(data.get("explorer_counters", False)))
    load_state(explorer, data["explorer"], "explorer", checkpoint)
    discriminator = None if all_in_one else discriminator_of(data, checkpoint)
    return explorer.eval(), discriminator, data


def discriminator_of(data: dict, checkpoint: str | Path) -> Discriminator:
    """The discriminator in a loaded checkpoint's dict (`checkpoint` names the file in errors)."""
    discriminator = Discriminator(num_objects=len(data.get("object_ids") or ()) or NUM_OBJECTS)
    load_state(discriminator, data["discriminator"], "discriminator", checkpoint)
    return discriminator.eval()
