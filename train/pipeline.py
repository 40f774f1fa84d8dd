"""``tandem3d train``: one command runs a recipe's phases from nothing, or resumes them, and writes export.pt.

    tandem3d train --recipe low --out runs/low            # every phase, then runs/low/export.pt
    tandem3d train --recipe low --out runs/low --resume   # after a kill: on from the last checkpoint
    tandem3d train --recipe smoke --out /tmp/smoke        # every phase at tiny sizes
    tandem3d train --recipe low --object-dir D --object-ids a b c --out runs/mine   # a user's own meshes
    tandem3d train --recipe low --out runs/low --backend ray --address auto   # rollouts on a Ray cluster

Any recipe field can be overridden (``--ppo.total-timesteps 400000``, ``--noise high``); see
``train.recipes``.  A folder that holds a run is never overwritten unless ``--overwrite`` says so.
"""
from __future__ import annotations

import dataclasses
import json
import shutil
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Literal, Optional

import torch
import tyro

from tandem3d_ms.env.objects import atomic_write_bytes
from tandem3d_ms.env.vector import check_backend_flags
from tandem3d_ms.learner.checkpoint import load_checkpoint, load_state, save_checkpoint
from tandem3d_ms.train import phases as P
from tandem3d_ms.train.final_trajectories import final_trajectories
from tandem3d_ms.train.ppo import ppo
from tandem3d_ms.train.recipes import PRESETS, Recipe, check, preset, to_dict
from tandem3d_ms.train.robustness import noise_fine_tune
from tandem3d_ms.train.state import TrainState

RUN_FILES = ("state.pt", "recipe.json", "demonstrations.pt", "trajectories.pt", "trajectory_explorer.pt",
             "imitation.pt", "validate.pt", "best.pt", "final_trajectories.pt", "final_explorer.pt", "export.pt",
             "progress.csv", "tensorboard")
RESUMABLE = {"ppo.total_timesteps"}  # what a resumed run may always change: train on for longer
PHASE_GROUPS = ("demonstrations", "warm_start", "behaviour_cloning", "dagger", "trajectories", "ppo",
                "final_trajectories", "noise_fine_tune")
"""recipe groups named as their phases, in the order they run: a resumed run may change the settings of the
phases after the last one it has begun"""


class RunFolderError(ValueError):
    pass


def _flat(data: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in data.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = list(value) if isinstance(value, tuple) else value
    return out


def check_run_folder(out: Path, recipe: Recipe, resume: bool, overwrite: bool) -> None:
    """Refuse to overwrite a run, to resume nothing, or to resume a run with another recipe."""
    holds_run = (out / "recipe.json").is_file() or (out / "state.pt").is_file()
    if resume and overwrite:
        raise RunFolderError("--resume and --overwrite together; expected one of them")
    if holds_run and not (resume or overwrite):
        raise RunFolderError(f"--out {out} holds a run; expected --resume to continue it or --overwrite to start "
                             "it again")
    if resume and not holds_run:
        raise RunFolderError(f"--resume: {out} holds no run to resume (no recipe.json); expected a run folder")
    if resume:
        now = _flat(to_dict(recipe))
        # a setting newer than the run's recipe.json ran then as its default does now
        saved = {**{k: v for k, v in _flat(to_dict(Recipe())).items() if k in now},
                 **_flat(json.loads((out / "recipe.json").read_text()))}
        begun = begun_phases(out)
        # a phase after every begun one has not run yet; one before (skipped at size 0) would run again now,
        # over the networks of the phases after it
        last = max((PHASE_GROUPS.index(p) for p in begun if p in PHASE_GROUPS), default=-1)
        free = RESUMABLE | {k for k in saved.keys() | now.keys() if k.split(".")[0] in PHASE_GROUPS[last + 1:]}
        changed = sorted(k for k in saved.keys() | now.keys() if saved.get(k) != now.get(k) and k not in free)
        if changed:
            key = changed[0]
            raise RunFolderError(f"--resume: the run in {out} was started with {key}={saved.get(key)!r}, not "
                                 f"{now.get(key)!r}; expected the same recipe (only {sorted(RESUMABLE)} and the "
                                 "settings of the phases after the last begun one may change; begun: "
                                 f"{sorted(begun) or 'none'})")


def begun_phases(out: Path) -> set:
    """The phases a run folder's state.pt has finished or is inside (none without a state.pt)."""
    if not (out / "state.pt").is_file():
        return set()
    data = load_checkpoint(out / "state.pt", require=("phases", "phase", "progress"))
    begun = {p["name"] for p in json.loads(data["phases"])}
    if not json.loads(data["progress"]).get("done"):
        begun.add(str(data["phase"]))
    return begun


def check_run(recipe: Recipe, out: Path, resume: bool = False, overwrite: bool = False, device: str = "cpu",
              init: Optional[Path] = None, backend: str = "process", address: Optional[str] = None) -> Optional[dict]:
    """Refuse, before any work, settings that cannot run: the recipe, the device, the backend, the run folder
    and the `init` checkpoint (returned loaded, or None)."""
    check(recipe)
    if device != "cpu" and not torch.cuda.is_available():
        raise ValueError(f"--device={device!r}, but torch finds no GPU; expected 'cpu'")
    check_backend_flags(backend, address)
    check_run_folder(Path(out), recipe, resume, overwrite)
    return None if init is None else load_checkpoint(init, require=("explorer", "discriminator"))


def run(recipe: Recipe, out: Path, resume: bool = False, overwrite: bool = False, device: str = "cpu",
        object_dir: Optional[str] = None, tensorboard: bool = True, init: Optional[Path] = None,
        backend: str = "process", address: Optional[str] = None) -> Path:
    """Run (or resume) every phase of `recipe` in `out`; returns the path of export.pt.  With `init`, a new
    run starts from that checkpoint's networks (e.g. a shipped one, to train it on with PPO alone).  With
    ``backend="ray"`` the rollout envs are Ray actors and validation episodes Ray tasks (at `address`)."""
    init_data = check_run(recipe, out, resume, overwrite, device, init, backend, address)
    return run_checked(recipe, out, resume, overwrite, device, object_dir, tensorboard, init, init_data, backend,
                       address)


def run_checked(recipe: Recipe, out: Path, resume: bool, overwrite: bool, device: str, object_dir: Optional[str],
                tensorboard: bool, init: Optional[Path], init_data: Optional[dict], backend: str = "process",
                address: Optional[str] = None) -> Path:
    """`run` after `check_run` passed (`init_data`: what it returned)."""
    out = Path(out)
    if overwrite:
        for name in RUN_FILES:
            target = out / name
            shutil.rmtree(target) if target.is_dir() else target.unlink(missing_ok=True)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out / "recipe.json", (json.dumps(to_dict(recipe), indent=1) + "\n").encode())
    torch.set_num_threads(recipe.threads)
    state = TrainState(recipe, out, device, object_dir, tensorboard, backend, address)
    if (out / "state.pt").is_file():
        state.load()
        print(f"resumed {out} in phase {state.phase or 'none'} ({state.progress}), step {state.global_step}")
    elif init_data is not None:  # a new run from another run's (or a shipped) networks
        load_state(state.explorer, init_data["explorer"], "explorer", init)
        load_state(state.discriminator, init_data["discriminator"], "discriminator", init)
        state.lineage = lineage(init_data)
        state.save("init", done=True)
    for phase in (P.demonstrations, P.warm_start, P.behaviour_cloning, P.dagger, P.trajectories):
        phase(state)
    if not state.done("ppo") and state.phase != "ppo":
        P.export(state, out / "imitation.pt")  # what the PPO phase is compared with
    ppo(state)
    final_trajectories(state)  # both start from best.pt's networks, the second from the first's where it ran
    noise_fine_tune(state)
    path = out / "export.pt"
    after_ppo = state.done("final_trajectories") or state.done("noise_fine_tune")
    if (out / "best.pt").is_file() and state.done("ppo") and not after_ppo:
        best = load_checkpoint(out / "best.pt", require=("explorer", "discriminator"))
        best["phases"] = list(state.phases)  # the record of the whole run; the weights of the best validation
        best["lineage"] = list(state.lineage)
        save_checkpoint(path, {k: v for k, v in best.items() if k not in ("format", "version")})
    else:
        P.export(state, path)
    if state.writer is not None:
        state.writer.close()
    total = sum(p["wall_s"] for p in state.phases)
    print(f"done: {state.global_step} env steps, {total / 60:.1f} min over {len(state.phases)} phases; {path}")
    return path


def lineage(checkpoint: dict) -> list[dict]:
    """The record of the runs that made an --init checkpoint, earliest first: its own lineage, then itself
    (its recipe's name and settings and the phases it ran; None and [] for a checkpoint without a record)."""
    return [*checkpoint.get("lineage", []), dict(recipe=checkpoint.get("recipe"),
                                                 recipe_settings=checkpoint.get("recipe_settings"),
                                                 phases=list(checkpoint.get("phases", [])))]


@dataclass
class Train:
    """Train TANDEM3D with a recipe (every phase from nothing, or resumed), ending with <out>/export.pt."""

    recipe: str = "low"
    """low | high (the shipped TANDEM3D checkpoints' recipes) | smoke (every phase, tiny) | random-walk |
    not-go-back | info-gain | edge-follower | all-in-one (Table I's learned baselines)"""
    out: Path = Path("runs/tandem3d")
    """run folder: state.pt, progress.csv, tensorboard/, imitation.pt, best.pt, export.pt"""
    resume: bool = False
    """continue the run in --out from its last checkpoint"""
    overwrite: bool = False
    """start again in a folder that holds a run, deleting it"""
    device: str = "cpu"
    """the networks' device (cuda: the envs stay on CPU workers)"""
    backend: Literal["process", "ray"] = "process"
    """where the rollout envs and validation episodes run: worker processes, or Ray actors and tasks"""
    address: Optional[str] = None
    """with --backend ray: a running Ray cluster to join ('auto', or ray://host:10001); default: a local Ray"""
    object_dir: Optional[str] = None
    """folder of <id>/collision.obj meshes (default: $TANDEM3D_OBJECT_DIR, the packaged YCB meshes)"""
    tensorboard: bool = True
    init: Optional[Path] = None
    """start a new run from this checkpoint's networks (set the phases it does not need to 0)"""
    settings: Annotated[Recipe, tyro.conf.arg(name="")] = field(default_factory=Recipe)
    """the recipe's settings (its preset's by default)"""


def parse(argv: list[str]) -> Train:
    """`tandem3d train` arguments: --recipe picks the preset, the other flags override its settings."""
    name = "low"
    for i, arg in enumerate(argv):
        if arg == "--recipe" and i + 1 < len(argv):
            name = argv[i + 1]
        elif arg.startswith("--recipe="):
            name = arg.split("=", 1)[1]
    if name not in PRESETS:
        print(f"tandem3d train: --recipe={name!r}; expected one of {sorted(PRESETS)}", file=sys.stderr)
        raise SystemExit(2)
    default = Train(recipe=name, settings=preset(name))
    return tyro.cli(Train, default=default, args=argv, prog="tandem3d train")


def main(argv: list[str] | None = None) -> Path:
    args = parse(sys.argv[1:] if argv is None else argv)
    recipe = dataclasses.replace(args.settings, name=args.recipe)
    try:
        init_data = check_run(recipe, args.out, args.resume, args.overwrite, args.device, args.init, args.backend,
                              args.address)
    except ValueError as error:
        print(f"tandem3d train: {error}", file=sys.stderr)
        raise SystemExit(2) from None
    return run_checked(recipe, args.out, args.resume, args.overwrite, args.device, args.object_dir,
                       args.tensorboard, args.init, init_data, args.backend, args.address)

if __name__ == "__main__":  # worker processes and CoACD start processes: keep the entry point guarded
    main()
