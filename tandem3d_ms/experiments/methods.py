"""The methods of the paper's Table I, each an explorer + discriminator pair selectable by name, and one loop
that evaluates any of them.

=============  ====================================  ============================================
method         explorer                              discriminator
=============  ====================================  ============================================
random-walk    uniformly random moves                learned, trained on its own episodes
not-go-back    random move to an unvisited pose      learned, trained on its own episodes
info-gain      entropy heuristic (H(p) - H(p_c))     learned, trained on its own episodes
edge-follower  horizontal contour following          learned, trained without contact noise
edge-icp       horizontal contour following          ICP (``tandem3d_ms.baselines.icp``)
ppo-icp        the TANDEM3D explorer                 ICP
all-in-one     one network, 12 moves + 10 guesses    (the same network: a guess ends the episode)
tandem3d       the TANDEM3D explorer                 the co-trained TANDEM3D discriminator
=============  ====================================  ============================================

Weights live in ``assets/checkpoints/<method>_<noise>.pt``; Edge-ICP needs none.  PPO-ICP's file holds the
TANDEM3D explorer (``ppo-icp_<noise>.pt`` holds the explorer of ``tandem3d_<noise>.pt``, weight for weight;
ICP reads neither's discriminator).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import time
import uuid
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from tandem3d_ms.assets import ASSET_DIR
from tandem3d_ms.baselines.explorers import EXPLORERS, InitialContact, recovery_action
from tandem3d_ms.env.objects import YCB10
from tandem3d_ms.env.ray_backend import ray_episodes
from tandem3d_ms.env.vector import check_backend
from tandem3d_ms.env.wrappers import make_cpu_env
from tandem3d_ms.experiments.recognisers import recognition_env
from tandem3d_ms.experiments.viz import save_eval_plots
from tandem3d_ms.learner.checkpoint import (CheckpointError, check_recovery_after, discriminator_of, load_agent,
                                            load_checkpoint)
from tandem3d_ms.learner.recognition import DEFAULT_THRESHOLD, MAX_POINTS, explorer_batch

CHECKPOINT_DIR = ASSET_DIR / "checkpoints"  # inside the installed package (package data), editable or not
MAX_BELIEFS = 32  # readings per episode whose confidence an evaluation records (for its reliability plot)


@dataclass(frozen=True)
class Method:
    name: str
    explorer: str
    """a scripted explorer of ``tandem3d_ms.baselines.explorers.EXPLORERS``, or "network" (a checkpoint's explorer)"""
    discriminator: str
    """"network" (a checkpoint's discriminator), "icp", or "none" (all-in-one: the explorer guesses)"""
    weights: str | None
    """the method whose checkpoint holds the weights (None: no weights)"""
    paper: dict | None = None
    """the paper's Table I numbers: {noise: (actions mean, std, points mean, std, success rate)}"""


def _paper(low, high):
    return dict(low=low, high=high)


METHODS = {m.name: m for m in [
    Method("random-walk", "random", "network", "random-walk"),
    Method("not-go-back", "not-go-back", "network", "not-go-back",
           _paper((360.6, 315.9, 4.666, 2.847, 0.68), (294.2, 289.9, 4.677, 2.579, 0.52))),
    Method("info-gain", "info-gain", "network", "info-gain",
           _paper((678.2, 318.1, 2.486, 1.725, 0.29), (536.7, 336.2, 2.988, 1.875, 0.23))),
    Method("edge-follower", "edge-follower", "network", "edge-follower",
           _paper((57.80, 133.4, 12.21, 27.10, 0.89), (59.22, 142.2, 10.43, 20.56, 0.83))),
    Method("edge-icp", "edge-follower", "icp", None,
           _paper((85.30, 126.7, 20.92, 16.75, 0.26), (93.77, 162.2, 19.84, 14.52, 0.26))),
    Method("ppo-icp", "network", "icp", "ppo-icp",
           _paper((117.4, 141.8, 16.95, 11.09, 0.13), (109.0, 126.4, 16.29, 9.550, 0.14))),
    Method("all-in-one", "network", "none", "all-in-one",
           _paper((118.3, 268.8, 6.613, 2.277, 0.13), (94.65, 162.9, 6.669, 2.114, 0.12))),
    Method("tandem3d", "network", "network", "tandem3d",
           _paper((45.73, 96.88, 9.416, 9.831, 0.98), (43.02, 71.08, 9.806, 10.61, 0.93))),
]}


def _shown(path: Path) -> str:
    """A checkpoint's path as results record it: relative to the project for a shipped one (no machine paths)."""
    try:
        return "assets/checkpoints/" + str(Path(path).resolve().relative_to(CHECKPOINT_DIR))
    except ValueError:
        return str(path)


def checkpoint_path(method: str, noise: str, checkpoint_dir: str | Path | None = None) -> Path | None:
    weights = METHODS[method].weights
    return None if weights is None else Path(checkpoint_dir or CHECKPOINT_DIR) / f"{weights}_{noise}.pt"


@dataclass(frozen=True)
class EpisodeSpec:
    """What a worker process needs to run one method's recognition episodes (small and picklable)."""

    method: str
    checkpoint: str | None
    threshold: float
    max_points: int
    greedy: bool
    env_kwargs: tuple[tuple[str, object], ...]
    recovery_after: int | None = None
    """a network explorer's steps without a reading before ``explorers.recovery_action`` takes over (None: never)"""
    recovery_unstick: bool = False
    """the recovery also backs off after a move that touched at once and steps away from the object on its way
    up (``explorers.recovery_action``)"""
    recovery_new_point: bool = False
    """the recovery counts its steps from the newest new point, not the newest reading
    (``explorers.recovery_action``)"""
    initial_contact: bool = False
    """a scripted explorer starts by going down at the centre to its first reading (``explorers.InitialContact``)"""


def episode_spec(method: str, checkpoint: str | Path | None, data: dict, threshold: float | None = None,
                 greedy: bool | None = None, recovery_after: int | None = None, **env_kwargs) -> EpisodeSpec:
    """The spec of `method` with `checkpoint` (`data`: its loaded dict, {} without one): the threshold,
    number of points read, move selection and recovery the checkpoint records, unless given
    (`recovery_after` 0: no recovery)."""
    threshold = float(data.get("threshold", DEFAULT_THRESHOLD)) if threshold is None else threshold
    if greedy is None:  # the checkpoint's own way of picking moves (sampled when it says none)
        greedy = bool(data.get("greedy", False))
    if recovery_after is None:  # the checkpoint's own (none when it says none)
        recovery_after = data.get("recovery_after")
    recovery_after = check_recovery_after(recovery_after)
    return EpisodeSpec(method, None if checkpoint is None else str(checkpoint), threshold,
                       int(data.get("max_points", MAX_POINTS)), greedy, tuple(sorted(env_kwargs.items())),
                       recovery_after or None, bool(recovery_after) and bool(data.get("recovery_unstick", False)),
                       bool(recovery_after) and bool(data.get("recovery_new_point", False)))


class EpisodeRunner:
    """One worker's recognition env and method.  It runs whole episodes, each from its own seed: the env is
    reset with it and the explorer's randomness is seeded with it, so an episode depends on its seed alone
    and not on which worker runs it or how many there are.  Running whole episodes in the worker, rather
    than stepping envs from the main process, keeps the observation dicts out of inter-process pipes,
    which cost more than the simulation itself."""

    def __init__(self, spec: EpisodeSpec):
        torch.set_num_threads(1)  # one core per worker process
        method = METHODS[spec.method]
        self.spec, self.network, discriminator = spec, None, None
        if spec.checkpoint is not None:
            if method.explorer == "network":
                self.network, discriminator, _ = load_agent(spec.checkpoint, all_in_one=method.discriminator == "none")
            else:
                discriminator = discriminator_of(load_checkpoint(spec.checkpoint), spec.checkpoint)
        env = make_cpu_env(**dict(spec.env_kwargs))
        self.env = recognition_env(env, method.discriminator, discriminator, spec.threshold, spec.max_points)
        self.discriminator = discriminator

    def explorer(self, seed: int):
        """The method's explorer for one episode: observation (unbatched) -> action."""
        if self.network is None:
            name = METHODS[self.spec.method].explorer
            kwargs = dict(discriminator=self.discriminator, max_points=self.spec.max_points) if name == "info-gain" else {}
            explorer = EXPLORERS[name](seed=seed, **kwargs)
            return (InitialContact(explorer) if self.spec.initial_contact else explorer).act
        generator = torch.Generator().manual_seed(seed)

        def act(obs: dict) -> int:
            if self.spec.recovery_after is not None:
                move = recovery_action(obs, self.spec.recovery_after, self.spec.recovery_unstick,
                                       self.spec.recovery_new_point)
                if move is not None:
                    return move
            points, mask = explorer_batch({k: np.asarray(v)[None] for k, v in obs.items()}, self.spec.max_points,
                                          recency=self.network.recency, counters=self.network.counters)
            with torch.no_grad():
                logits, _ = self.network(points, mask)
            if self.spec.greedy:
                return int(logits[0].argmax())
            return int(torch.multinomial(logits[0].softmax(-1), 1, generator=generator))

        return act

    def play(self, seed: int, beliefs: list | None = None) -> tuple[dict, bool, dict]:
        """One episode to its end: the last observation, whether the method's own decision ended it
        (terminated, not truncated), and the last info.  With `beliefs`, [readings, confidence, right]
        after each of the first MAX_BELIEFS readings is appended to it."""
        obs, _ = self.env.reset(seed=seed)
        act = self.explorer(seed)
        count = 0
        while True:
            obs, _, terminated, truncated, info = self.env.step(act(obs))
            if beliefs is not None and int(obs["num_readings"]) != count and len(beliefs) < MAX_BELIEFS:
                count = int(obs["num_readings"])
                beliefs.append([count, round(float(info["confidence"]), 3),
                                int(int(info["prediction"]) == int(info["object_id"]))])
            if terminated or truncated:
                return obs, bool(terminated), info

    def run(self, seed: int) -> dict:
        """One episode: object_id, prediction, success, terminated (by the method's own decision), actions,
        points, and beliefs (the discriminator's confidence after each reading, and whether its guess was
        right then: ``play``)."""
        beliefs = []
        _, terminated, info = self.play(seed, beliefs)
        return dict(seed=seed, object_id=int(info["object_id"]), prediction=int(info["prediction"]),
                    success=bool(info["success"]), terminated=terminated, actions=int(info["count_steps"]),
                    points=int(info["num_readings"]), beliefs=beliefs)


_RUNNER: EpisodeRunner | None = None  # the worker process's runner, built by its first episode


def worker_runner(spec: EpisodeSpec) -> EpisodeRunner:
    """This worker process's runner for `spec`, built on first use (and again for another spec)."""
    # Built here rather than in a pool initializer, so that an error (a missing asset, a bad checkpoint)
    # comes back as this episode's exception instead of a worker that dies and is restarted forever.
    global _RUNNER
    if _RUNNER is None or _RUNNER.spec != spec:
        _RUNNER = EpisodeRunner(spec)
    return _RUNNER


def _run_episode(spec: EpisodeSpec, seed: int) -> dict:
    return worker_runner(spec).run(seed)


def summarise(episodes: list[dict], object_names=YCB10) -> dict:
    k = len(object_names)
    actions = np.array([e["actions"] for e in episodes], dtype=float)
    points = np.array([e["points"] for e in episodes], dtype=float)
    confusion = np.zeros((k, k), dtype=int)
    for e in episodes:
        if e["prediction"] >= 0:  # an all-in-one episode that never guessed has none
            confusion[e["object_id"], e["prediction"]] += 1
    counts = np.bincount([e["object_id"] for e in episodes], minlength=k)
    per_object = {name: {"episodes": int(counts[i]),
                         "accuracy": float(confusion[i, i] / counts[i]) if counts[i] else None}
                  for i, name in enumerate(object_names)}
    return dict(episodes=len(episodes), success_rate=float(np.mean([e["success"] for e in episodes])),
                actions_mean=float(actions.mean()), actions_std=float(actions.std()),
                points_mean=float(points.mean()), points_std=float(points.std()),
                terminated_by_confidence=float(np.mean([e["terminated"] for e in episodes])),
                per_object=per_object, confusion=confusion.tolist(), objects=list(object_names))


def spec_key(spec: EpisodeSpec) -> str:
    """What a set of episodes (a journal's, a saved table cell's) was run with: the spec, with the
    checkpoint's content in place of its path (a file retrained under the same name must not pass its old
    episodes off as new ones, and the same file elsewhere is the same method)."""
    digest = None if spec.checkpoint is None else hashlib.sha256(Path(spec.checkpoint).read_bytes()).hexdigest()[:16]
    fields = (spec.method, digest, spec.threshold, spec.max_points, spec.greedy, spec.env_kwargs)
    if spec.recovery_after is not None:  # only then, so journals from before the field keep their key
        fields += (spec.recovery_after,)
    if spec.recovery_unstick:  # likewise
        fields += ("unstick",)
    if spec.recovery_new_point:  # likewise
        fields += ("new_point",)
    if spec.initial_contact:  # likewise
        fields += ("initial_contact",)
    if METHODS[spec.method].discriminator == "icp":  # ICP from the heights as read (``icp``), not the old centroids
        fields += ("icp_heights",)
    fields += ("sorted_contacts",)  # the env chooses among equal contacts by their own order (not PhysX's)
    spec_text = repr(fields)
    return hashlib.sha256(spec_text.encode()).hexdigest()[:20]  # short: one is written on every line


class JournalError(ValueError):
    pass


def _read_journal(journal: Path, key: str) -> tuple[dict[int, dict], float, bool]:
    """The finished episodes of `journal` run with `key` (by seed), the wall time their runs took, and
    whether its last line was cut short (lines run with another key are kept, not used).  A line cut short
    by a crash is skipped with a warning (its episode runs again); a line that parses but is not a journal
    entry is refused: the file is not what it should be."""
    import sys

    done, walls, text = {}, {}, journal.read_text() if journal.is_file() else ""
    lines = text.splitlines()
    for number, line in enumerate(lines, 1):
        try:
            entry = json.loads(line)
        except json.JSONDecodeError:
            where = "its last line" if number == len(lines) else f"line {number}"
            print(f"journal {journal}: {where} was cut short (a crash while writing it); its episode runs again",
                  file=sys.stderr)
            continue
        missing = [k for k in ("key", "run", "elapsed_s", "episode") if not isinstance(entry, dict) or k not in entry]
        if not missing and "seed" not in entry["episode"]:
            missing = ["episode.seed"]
        if missing:
            raise JournalError(f"journal {journal} line {number} lacks {missing}; expected lines written by "
                               "tandem3d (key, run, elapsed_s, episode): move the file away or fix that line")
        if entry["key"] == key:
            done[entry["episode"]["seed"]] = entry["episode"]
            walls[entry["run"]] = max(walls.get(entry["run"], 0.0), entry["elapsed_s"])
    return done, sum(walls.values()), bool(text) and not text.endswith("\n")


def run_episodes(spec: EpisodeSpec, episodes: int, seed: int, num_workers: int, progress: bool = True,
                 journal: str | Path | None = None, backend: str = "process",
                 address: str | None = None) -> tuple[list[dict], float]:
    """Episodes with seeds seed, seed + 1, ..., seed + episodes - 1, in `num_workers` worker processes (or,
    with ``backend="ray"``, as Ray tasks: ``tandem3d_ms.env.ray_backend``; `address` joins a cluster): one dict
    per episode (``EpisodeRunner.run``), in seed order, and the wall time in seconds.

    With a `journal` (a JSON-lines file) every finished episode is appended to it as it comes, and a run
    interrupted at any point (kill -9 included) continues from there: episodes already in the journal
    are not run again, and the wall time adds up over the runs.  Since episode i depends on its seed
    alone, a longer run with the same seed continues a shorter one's journal."""
    check_backend(backend)
    start = time.perf_counter()
    seeds = range(seed, seed + episodes)
    done, earlier_wall = {}, 0.0
    if journal is not None:
        journal, key, run = Path(journal), spec_key(spec), uuid.uuid4().hex
        journal.parent.mkdir(parents=True, exist_ok=True)
        done, earlier_wall, cut_short = _read_journal(journal, key)
        if cut_short:
            with journal.open("a") as f:  # end a line cut short, so the next episode's starts afresh
                f.write("\n")
    results = [done[s] for s in seeds if s in done]
    todo = [s for s in seeds if s not in done]
    bar = None
    if progress:
        bar = tqdm(total=episodes, initial=len(results), unit="episode", dynamic_ncols=True)
    finished = (_ray_episodes if backend == "ray" else _process_episodes)(spec, todo, num_workers, address)
    try:
        for episode in finished:
            results.append(episode)
            if journal is not None:
                with journal.open("a") as f:  # one line per episode: a crash cuts at most the last one
                    f.write(json.dumps(dict(key=key, run=run, elapsed_s=time.perf_counter() - start,
                                            episode=episode)) + "\n")
            if bar is not None:
                bar.update(1)
                bar.set_postfix(success=f"{np.mean([r['success'] for r in results]):.3f}")
    finally:
        finished.close()
        if bar is not None:
            bar.close()
    return sorted(results, key=lambda r: r["seed"]), earlier_wall + time.perf_counter() - start


def _process_episodes(spec: EpisodeSpec, seeds: list[int], num_workers: int, address: str | None = None):
    """The episodes of `seeds` as they finish, in a pool of worker processes (`address` unused)."""
    if not seeds:
        return
    # forkserver: SAPIEN and torch are not fork-safe once loaded; the workers are not daemons, so CoACD
    # (which starts processes) can run in them when an object's decomposition is not cached yet.
    pool = ProcessPoolExecutor(max(1, min(num_workers, len(seeds))), mp_context=get_context("forkserver"))
    try:
        futures = [pool.submit(_run_episode, spec, s) for s in seeds]
        for future in as_completed(futures):
            yield future.result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _ray_episodes(spec: EpisodeSpec, seeds: list[int], num_workers: int, address: str | None = None):
    if seeds:
        yield from ray_episodes(_run_episode, spec, seeds, num_workers, address)


def method_spec(method: str, noise: str = "low", checkpoint: str | Path | None = None,
                checkpoint_dir: str | Path | None = None, threshold: float | None = None,
                object_dir: str | None = None, max_episode_steps: int = 2000, greedy: bool | None = None,
                recovery_after: int | None = None, initial_contact: bool = False, **noise_kwargs
                ) -> tuple[EpisodeSpec, Path | None]:
    """The spec that runs `method` under `noise`, and its checkpoint (the given one, else the shipped one);
    the checkpoint is loaded here, so that a bad one is refused before any worker starts.  With
    `initial_contact` a scripted explorer starts with ``explorers.InitialContact``."""
    if method not in METHODS:
        raise ValueError(f"method={method!r}; expected one of {list(METHODS)}")
    spec = METHODS[method]
    path = Path(checkpoint) if checkpoint is not None else checkpoint_path(method, noise, checkpoint_dir)
    data = {}
    if path is not None:
        if not path.is_file():
            hint = "pass an existing --checkpoint" if checkpoint is not None else \
                "train it as docs/results.md describes, or pass --checkpoint-dir"
            raise CheckpointError(f"{method} under {noise} noise needs {path}, which does not exist; {hint}")
        if spec.explorer == "network":
            _, _, data = load_agent(path, all_in_one=spec.discriminator == "none")
        else:  # a scripted explorer: the checkpoint's discriminator only
            data = load_checkpoint(path, require=("discriminator",))
            discriminator_of(data, path)
    if data.get("object_ids"):  # trained on a user's own objects: episodes on those
        noise_kwargs = dict(noise_kwargs, object_ids=tuple(data["object_ids"]))
    run_spec = episode_spec(method, path, data, threshold, greedy, recovery_after, noise=noise,
                            object_dir=object_dir, max_episode_steps=max_episode_steps, **noise_kwargs)
    if initial_contact:
        if spec.explorer == "network":
            raise ValueError(f"initial_contact=True with method={method!r}; expected a scripted explorer "
                             "(a network explorer makes its own first contact)")
        run_spec = dataclasses.replace(run_spec, initial_contact=True)
    return run_spec, path


def evaluate_method(method: str, noise: str = "low", episodes: int = 1000, seed: int = 0,
                    num_envs: int | None = None, progress: bool = True, journal: str | Path | None = None,
                    backend: str = "process", address: str | None = None, plots: str | Path | None = None,
                    **spec_kwargs) -> dict:
    """Table I numbers of one method under one noise (``evaluate_spec``), `spec_kwargs` going to
    ``method_spec`` (checkpoint, checkpoint_dir, threshold, object_dir, max_episode_steps, greedy,
    recovery_after, noise overrides)."""
    run_spec, path = method_spec(method, noise, **spec_kwargs)
    return evaluate_spec(run_spec, path, episodes, seed, num_envs, progress, journal, backend, address, plots)


def evaluate_spec(run_spec: EpisodeSpec, path: Path | None, episodes: int = 1000, seed: int = 0,
                  num_envs: int | None = None, progress: bool = True, journal: str | Path | None = None,
                  backend: str = "process", address: str | None = None, plots: str | Path | None = None) -> dict:
    """``summarise``'s dict of `run_spec`'s episodes (`path`: its checkpoint, from ``method_spec``),
    plus the method, settings and the key of what it ran (``spec_key``), over the episodes with seeds
    seed .. seed + episodes - 1, in `num_envs` worker processes (default: one per core; the numbers do not
    depend on it).  With a `journal` an interrupted evaluation continues where it stopped
    (``run_episodes``)."""
    num_envs = num_envs or max(1, min(os.cpu_count() or 1, episodes))
    results, wall = run_episodes(run_spec, episodes, seed, num_envs, progress, journal, backend, address)
    env_kwargs = dict(run_spec.env_kwargs)
    summary = summarise(results, **({"object_names": tuple(env_kwargs["object_ids"])} if "object_ids" in env_kwargs
                                    else {}))
    summary["wall_s"] = round(wall, 1)
    noise_kwargs = {k: float(env_kwargs[k]) for k in ("contact_prob", "localization_mean") if k in env_kwargs}
    summary.update(method=run_spec.method, checkpoint=None if path is None else _shown(path),
                   noise=env_kwargs["noise"], seed=seed, num_envs=num_envs, threshold=run_spec.threshold,
                   greedy=run_spec.greedy, recovery_after=run_spec.recovery_after,
                   recovery_unstick=run_spec.recovery_unstick,
                   recovery_new_point=run_spec.recovery_new_point, initial_contact=run_spec.initial_contact,
                   spec_key=spec_key(run_spec),
                   **noise_kwargs)
    if plots is not None:
        summary["plots"] = [str(p) for p in save_eval_plots(results, summary, plots)]
    return summary
