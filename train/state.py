"""The training state every phase reads and writes, saved whole (atomically) so that a run resumes anywhere.

``TrainState`` holds the two networks and their optimisers, the discriminator's buffer of labelled clouds,
the DAgger labels, the random generators, the progress log and the record of finished phases.  A run folder
holds:

=====================  ============================================================================
state.pt               the latest ``TrainState`` with the phase it is in and how far (resumed from)
demonstrations.pt      the recorded demonstrations (grows chunk by chunk)
trajectories.pt        the recorded trajectories and held-out trajectories (likewise)
final_trajectories.pt  the trajectories of PPO's explorer (the final trajectories phase; likewise)
imitation.pt           export of the networks before PPO (what PPO is compared with)
best.pt                PPO's best validated networks
export.pt              what ``tandem3d eval`` / ``render`` / ``table`` load
progress.csv           one row per logged step of any phase; tensorboard/ alongside
recipe.json            the recipe the run was started with (a resumed run must match it)
=====================  ============================================================================
"""
from __future__ import annotations

import csv
import io
import json
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from tandem3d_ms.env.objects import atomic_write_bytes
from tandem3d_ms.learner.checkpoint import load_checkpoint, load_state, save_checkpoint
from tandem3d_ms.learner.models import Discriminator, Explorer, trim
from tandem3d_ms.train.recipes import Recipe, to_dict

PROGRESS_FIELDS = ["phase", "iteration", "global_step", "wall_time", "steps_per_s", "episodes", "success_rate",
                   "episode_length", "episode_points", "disc_accuracy", "disc_loss", "policy_loss", "value_loss",
                   "entropy", "approx_kl", "clip_fraction", "explained_variance", "kl_to_start", "rotation_share",
                   "learning_rate", "val_success_rate", "val_actions_mean", "interpolation", "time_env",
                   "time_inference", "time_update", "time_discriminator", "time_validation"]


class CloudBuffer:
    """Labelled clouds (most recent `capacity`), padded to `width` points."""

    def __init__(self, capacity: int, width: int):
        self.clouds = torch.zeros(capacity, width, 6)
        self.mask = torch.zeros(capacity, width, dtype=torch.bool)
        self.labels = torch.zeros(capacity, dtype=torch.long)
        self.size = self.cursor = 0

    def add(self, clouds, mask, labels):
        for cloud, m, label in zip(clouds, mask, labels):
            width = min(cloud.shape[0], self.clouds.shape[1])
            self.clouds[self.cursor].zero_()
            self.mask[self.cursor].zero_()
            self.clouds[self.cursor, :width], self.mask[self.cursor, :width] = cloud[:width], m[:width]
            self.labels[self.cursor] = int(label)
            self.cursor = (self.cursor + 1) % len(self.labels)
            self.size = min(self.size + 1, len(self.labels))

    def sample(self, generator, n):
        index = torch.randint(self.size, (n,), generator=generator)
        return self.clouds[index], self.mask[index], self.labels[index]

    def state(self):
        return dict(clouds=self.clouds[:self.size].clone(), mask=self.mask[:self.size].clone(),
                    labels=self.labels[:self.size].clone(), cursor=self.cursor)

    def load(self, state):
        n = len(state["labels"])
        self.clouds[:n], self.mask[:n], self.labels[:n] = state["clouds"], state["mask"], state["labels"]
        self.size, self.cursor = n, int(state["cursor"])


class DaggerBuffer:
    """Explorer inputs the explorer itself visited, with the expert's move for each (all rounds kept), in
    storage that doubles when full (adding a step costs that step, not a copy of everything so far)."""

    def __init__(self, width: int, features: int):
        self._points = torch.zeros(0, width, features)
        self._mask = torch.zeros(0, width, dtype=torch.bool)
        self._actions = torch.zeros(0, dtype=torch.long)
        self._size = 0

    @property
    def size(self) -> int:
        return self._size

    @property
    def points(self) -> torch.Tensor:
        return self._points[:self._size]

    @property
    def mask(self) -> torch.Tensor:
        return self._mask[:self._size]

    @property
    def actions(self) -> torch.Tensor:
        return self._actions[:self._size]

    def add(self, points, mask, actions):
        width, count = self._points.shape[1], len(points)
        if self._size + count > len(self._actions):
            capacity = max(self._size + count, 2 * len(self._actions), 1024)
            grown = [torch.zeros(capacity, *t.shape[1:], dtype=t.dtype) for t in (self._points, self._mask, self._actions)]
            for new, old in zip(grown, (self._points, self._mask, self._actions)):
                new[:self._size] = old[:self._size]
            self._points, self._mask, self._actions = grown
        end = self._size + count
        self._points[self._size:end] = points[:, :width]
        self._mask[self._size:end] = mask[:, :width]
        self._actions[self._size:end] = torch.as_tensor(actions, dtype=torch.long)
        self._size = end

    def sample(self, generator, n):
        index = torch.randint(self.size, (n,), generator=generator)
        return self._points[index], self._mask[index], self._actions[index]

    def state(self):
        return dict(points=self.points.clone(), mask=self.mask.clone(), actions=self.actions.clone())

    def load(self, state):
        self._points, self._mask, self._actions = state["points"], state["mask"], state["actions"]
        self._size = len(self._actions)


def discriminator_step(discriminator, optimizer, clouds, mask, labels) -> tuple[float, float]:
    logits = discriminator(*trim(clouds, mask))
    loss = nn.functional.cross_entropy(logits, labels)
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()
    return float(loss.detach()), float((logits.argmax(-1) == labels).float().mean())


class TrainState:
    """Networks, optimisers, buffers, generators and records of one run (see the module's docstring)."""

    def __init__(self, recipe: Recipe, out: Path, device: str = "cpu", object_dir: str | None = None,
                 tensorboard: bool = True, backend: str = "process", address: str | None = None):
        self.recipe, self.out, self.device, self.object_dir = recipe, Path(out), torch.device(device), object_dir
        self.backend, self.address = backend, address  # where rollout and validation episodes run
        torch.manual_seed(recipe.seed)  # the networks' first weights too come from the run seed
        self.discriminator = Discriminator(num_objects=len(recipe.object_ids) or 10).to(self.device)
        num_actions = 12 + (self.discriminator.num_objects if recipe.all_in_one else 0)
        self.explorer = Explorer(num_actions=num_actions, recency=recipe.recency, counters=recipe.counters
                                 ).to(self.device)
        self.num_actions = num_actions
        self.optimizer = torch.optim.Adam(self.explorer.parameters(), lr=3e-4, eps=1e-5)
        self.disc_optimizer = torch.optim.Adam(self.discriminator.parameters(), lr=recipe.disc_learning_rate)
        self.buffer = CloudBuffer(recipe.disc_buffer, recipe.max_points)
        self.dagger = DaggerBuffer(recipe.max_points + 1, self.explorer.channels)
        self.generator = torch.Generator().manual_seed(recipe.seed)
        self.rng = np.random.default_rng(recipe.seed)
        self.global_step = 0
        self.history: list[dict] = []
        self.phases: list[dict] = []  # finished phases: {"name", "env_steps", "wall_s"}
        self.lineage: list[dict] = []  # the runs this one's networks started from (--init), earliest first
        self.phase, self.progress = "", {}  # the phase under way and how far it got
        self.extra: dict = {}  # a phase's own tensors to resume with (e.g. the start policy)
        self.demos: list[dict] = []
        self.trajectories: list[dict] = []
        self.held_out: list[dict] = []
        self.seeds: dict[str, list[int]] = {}  # episode seeds played, per phase: [first, last, count]
        self.writer = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(str(self.out / "tensorboard"))

    # ------------------------------------------------------------------ records
    def played(self, phase: str, seeds) -> None:
        """Record the episode seeds a phase played (its range is checked by the tests)."""
        seeds = [int(s) for s in np.asarray(seeds).reshape(-1)]
        if not seeds:
            return
        first, last, count = self.seeds.get(phase, [min(seeds), max(seeds), 0])
        self.seeds[phase] = [min(first, *seeds), max(last, *seeds), count + len(seeds)]

    def log(self, **row) -> None:
        """One progress row: progress.csv, tensorboard and the state's history."""
        row = {k: (float(v) if isinstance(v, (float, np.floating)) else v) for k, v in row.items()}
        unknown = set(row) - set(PROGRESS_FIELDS)
        if unknown:
            raise KeyError(f"progress fields {sorted(unknown)} are not in PROGRESS_FIELDS")
        row.setdefault("global_step", self.global_step)
        self.history.append(row)
        path = self.out / "progress.csv"
        new = not path.is_file()
        with open(path, "a", newline="") as f:
            writer = csv.writer(f)
            if new:
                writer.writerow(PROGRESS_FIELDS)
            writer.writerow([row.get(k, "") for k in PROGRESS_FIELDS])
        if self.writer is not None:
            for key, value in row.items():
                if key not in ("phase", "iteration", "global_step") and isinstance(value, (int, float)):
                    self.writer.add_scalar(f"{row['phase']}/{key}", value, row["global_step"])

    def networks(self) -> dict:
        """The networks and what evaluation needs to run them."""
        return dict(explorer=self.explorer.state_dict(), discriminator=self.discriminator.state_dict(),
                    noise=self.recipe.noise, threshold=self.recipe.threshold, max_points=self.recipe.max_points,
                    explorer_recency=self.recipe.recency, explorer_counters=self.recipe.counters,
                    num_actions=self.num_actions, object_ids=list(self.recipe.object_ids))

    # ------------------------------------------------------------------ saving
    def save(self, phase: str, **progress) -> None:
        """Write everything a resumed run needs to state.pt, atomically, with the phase and its progress.  The
        numpy generator goes on from a seed drawn here, so a resumed run continues as the saved one would."""
        numpy_seed = int(self.rng.integers(2**31))
        self.rng = np.random.default_rng(numpy_seed)
        self.phase, self.progress = phase, dict(progress)
        save_checkpoint(self.out / "state.pt", dict(
            **self.networks(), optimizer=self.optimizer.state_dict(), disc_optimizer=self.disc_optimizer.state_dict(),
            buffer=self.buffer.state(), dagger=self.dagger.state(), generator=self.generator.get_state(),
            torch_rng=torch.get_rng_state(), numpy_seed=numpy_seed, global_step=self.global_step,
            history=json.dumps(self.history), phases=json.dumps(self.phases), lineage=json.dumps(self.lineage),
            phase=phase, progress=json.dumps(self.progress), seeds=json.dumps(self.seeds), extra=self.extra,
            recipe=json.dumps(to_dict(self.recipe))))
        self._rewrite_progress_csv()

    def _rewrite_progress_csv(self) -> None:
        """progress.csv holds exactly the saved history (rows logged after the last save are gone on resume)."""
        text = io.StringIO()
        writer = csv.writer(text)
        writer.writerow(PROGRESS_FIELDS)
        for row in self.history:
            writer.writerow([row.get(k, "") for k in PROGRESS_FIELDS])
        atomic_write_bytes(self.out / "progress.csv", text.getvalue().encode())

    def load(self) -> None:
        path = self.out / "state.pt"
        data = load_checkpoint(path, require=("explorer", "discriminator", "optimizer", "phase", "progress"))
        load_state(self.explorer, data["explorer"], "explorer", path)
        load_state(self.discriminator, data["discriminator"], "discriminator", path)
        self.optimizer.load_state_dict(data["optimizer"])
        self.disc_optimizer.load_state_dict(data["disc_optimizer"])
        self.buffer.load(data["buffer"])
        self.dagger.load(data["dagger"])
        self.generator.set_state(data["generator"])
        torch.set_rng_state(data["torch_rng"])
        self.rng = np.random.default_rng(int(data["numpy_seed"]))
        self.global_step = int(data["global_step"])
        self.history = list(json.loads(data["history"]))
        self.phases = list(json.loads(data["phases"]))
        self.lineage = list(json.loads(data.get("lineage", "[]")))
        self.phase, self.progress = str(data["phase"]), dict(json.loads(data["progress"]))
        self.seeds = dict(json.loads(data["seeds"]))
        self.extra = dict(data["extra"])
        self._rewrite_progress_csv()

    def finish_phase(self, name: str, env_steps: int, wall_s: float) -> None:
        """Record a finished phase (in the exports' ``phases``) and save."""
        self.phases.append(dict(name=name, env_steps=int(env_steps), wall_s=round(float(wall_s), 1)))
        self.extra = {}
        self.save(name, done=True)

    def done(self, name: str) -> bool:
        return any(p["name"] == name for p in self.phases)

    def resumed(self, name: str) -> dict:
        """The saved progress of phase `name` when the run was stopped inside it, else {}."""
        return dict(self.progress) if self.phase == name and not self.progress.get("done") else {}


class PhaseClock:
    """Wall time and env steps of one phase, across resumes (kept in the phase's progress)."""

    def __init__(self, state: TrainState, name: str):
        saved = state.resumed(name)
        self.state, self.name = state, name
        self.wall, self.env_steps = float(saved.get("wall_s", 0.0)), int(saved.get("env_steps", 0))
        self.start = time.perf_counter()

    def elapsed(self) -> float:
        return self.wall + time.perf_counter() - self.start

    def save(self, **progress) -> None:
        self.state.save(self.name, wall_s=self.elapsed(), env_steps=self.env_steps, **progress)

    def finish(self) -> None:
        self.state.finish_phase(self.name, self.env_steps, self.elapsed())
