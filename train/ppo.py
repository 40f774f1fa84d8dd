"""PPO co-training of the TANDEM3D explorer and discriminator (CleanRL's ppo.py structure).

Each iteration: ``num_envs`` worker processes run ``num_steps`` steps of the recognition episode (the
discriminator inside each worker ends episodes at its confidence threshold); the explorer is updated by
PPO on that rollout, the discriminator on labelled clouds the explorer collected (paper, Method C), and
its new weights go to the workers.

Additions over the paper's recipe, each a switch (``--paper`` turns them all off):
  --demo-episodes      episodes of a scripted explorer (--demo-explorer) recorded before PPO (no networks in
                       the loop, so hundreds of steps per second): labelled clouds and (input, action) pairs
  --warm-start-steps   discriminator pre-training on the demonstrations' clouds and synthetic touches
  --bc-steps           explorer pre-training on the demonstrations: actor by behaviour cloning, critic on
                       the returns the warm-started discriminator would have given
  --synthetic-fraction, --demo-fraction
                       shares of synthetic / demonstration clouds in each later discriminator batch
  --trajectory-episodes
                       the explorer's own episodes, recorded as evaluation runs them but uncut by the
                       discriminator; the discriminator is fine-tuned on every prefix of their clouds
                       (``tandem3d_ms.trajectories``), scored as the stopper of held-out ones
  --touch-reward       reward for a step that produced a true reading (the paper's reward stays the objective)
  --recency            the explorer also reads how recent each reading is
  --init               start both networks from another run's checkpoint (e.g. a high-noise run from the
                       low-noise one)

usage: python -m tandem3d_ms.train.ppo --noise low --total-timesteps 200000 --out runs/low
"""
from __future__ import annotations

import csv
import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Optional

import numpy as np
import torch
import tyro
from torch import nn

from tandem3d_ms.checkpoint import load_checkpoint, load_state, save_checkpoint
from tandem3d_ms.demonstrations import (cloud_batch, label_returns, last_is_novel, load_demonstrations,
                                        record_demonstrations, save_demonstrations, step_batch)
from tandem3d_ms.models import Discriminator, Explorer, trim
from tandem3d_ms.noise import make_noise
from tandem3d_ms.recognition import DEFAULT_THRESHOLD, explorer_batch, make_recognition_envs, readings_batch


@dataclass
class Args:
    """Co-train the TANDEM3D explorer (PPO) and discriminator; checkpoints and logs go to --out."""

    out: Path = Path("runs/tandem3d")
    """run folder: checkpoints (latest.pt), progress.csv, tensorboard events"""
    noise: Literal["none", "low", "high"] = "low"
    contact_prob: Optional[float] = None
    """override the preset's contact noise (probability per step; e.g. 0 for the paper's Edge-follower)"""
    localization_mean: Optional[float] = None
    """override the preset's localisation noise (metres)"""
    all_in_one: bool = False
    """train the paper's All-in-one baseline instead: one network with 12 moves and 10 guesses, a guess ending
    the episode (reward 1 when right); the discriminator is then only a teacher for the warm start"""
    seed: int = 0
    num_envs: int = 2
    """worker processes (one env each)"""
    num_steps: int = 128
    """rollout steps per env and iteration"""
    total_timesteps: int = 100_000
    learning_rate: float = 3e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    num_minibatches: int = 4
    update_epochs: int = 2
    clip_coef: float = 0.2
    ent_coef: float = 0.01
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    threshold: float = DEFAULT_THRESHOLD
    """discriminator confidence that ends an episode"""
    max_points: int = 64
    """most recent readings the networks read"""
    max_episode_steps: int = 2000
    disc_learning_rate: float = 1e-3
    disc_updates: int = 8
    """discriminator gradient steps per iteration"""
    disc_batch: int = 64
    disc_buffer: int = 4000
    """labelled clouds kept from the explorer's episodes"""
    demo_episodes: int = 0
    """episodes of the scripted explorer (--demo-explorer) recorded before PPO (0: none, the paper's recipe)"""
    demo_steps: int = 100
    """moves per demonstration episode"""
    demo_explorer: Literal["contour", "edge-follower", "touch-seeking", "random", "not-go-back", "info-gain"] = "contour"
    """scripted explorer of the demonstrations (info-gain uses the discriminator as it is before the warm start,
    e.g. from --init)"""
    demo_epsilon: float = 0.05
    """share of uniformly random moves in the demonstrations (contour and edge-follower)"""
    expert_tangent_steps: int = 1
    """the contour expert's steps along the surface between its side readings (``explorers.ContourExplorer``),
    in its demonstrations and DAgger labels: more spreads the readings wider, one more move each"""
    expert_back_off: bool = True
    """the contour expert lifts off a top, or backs off a side, after every reading (False: only after a
    reading that came one step after the one before it; one move fewer per reading)"""
    warm_start_steps: int = 400
    """pre-training steps of the discriminator on demonstrations and synthetic touches, its learning rate
    decaying to a tenth, at which co-training continues (0: the paper's recipe)"""
    bc_steps: int = 0
    """behaviour-cloning steps of the explorer on the demonstrations (0: none, the paper's recipe)"""
    synthetic_fraction: float = 0.25
    """share of synthetic clouds in discriminator batches (0: the paper's recipe)"""
    demo_fraction: float = 0.0
    """share of demonstration clouds in discriminator batches after the warm start (0: the paper's recipe)"""
    dagger_iterations: int = 0
    """DAgger rounds after behaviour cloning (0: none, the paper's recipe): the explorer runs the recognition
    episode, the contour expert (``explorers.ContourExplorer``, a function of the observation) labels every
    state it visits, the explorer learns all labels so far and the discriminator the clouds it collected"""
    dagger_steps: int = 256
    """rollout steps per env and DAgger round"""
    dagger_bc_steps: int = 300
    """explorer gradient steps per DAgger round (half demonstration steps, half DAgger labels)"""
    dagger_beta: float = 0.2
    """share of the expert's own moves executed during DAgger rollouts"""
    trajectory_episodes: int = 0
    """episodes of the explorer moving as ``tandem3d eval`` moves it (greedy, with the recovery), recorded without
    the discriminator ending them, on every prefix of which the discriminator is then fine-tuned: the clouds
    its evaluation will show it (0: none, the paper's recipe; ``tandem3d_ms.trajectories``)"""
    trajectory_steps: int = 100
    """moves per recorded trajectory"""
    trajectory_val_episodes: int = 0
    """more trajectories (other seeds), held out: the discriminator's success rate and #actions as the episode's
    stopper on them are logged as it fine-tunes (phase "trajectory" in progress.csv)"""
    trajectory_disc_steps: int = 2000
    """discriminator gradient steps on the trajectories' prefixes (--synthetic-fraction and --demo-fraction of each
    batch still come from synthetic touches and demonstrations; 0 for the trajectories alone)"""
    trajectory_learning_rate: float = 1e-4
    trajectory_interpolation: float = 1.0
    """after the last fine-tuning step the discriminator's weights become this share of the fine-tuned ones plus
    the rest of those it started from (weight-space ensembling of a fine-tune with its start, WiSE-FT;
    1: the fine-tuned weights alone)"""
    trajectory_eval_every: int = 250
    """fine-tuning steps between checkpoints (and held-out scores)"""
    trajectories_from: tuple[Path, ...] = ()
    """load the trajectories (and held-out ones) from these files (an earlier run's trajectories.pt, or
    ``tandem3d trajectories``'), all together, instead of recording them"""
    demos_from: Optional[Path] = None
    """load demonstrations saved by an earlier run (its demonstrations.pt) instead of recording them"""
    init: Optional[Path] = None
    """start the explorer and discriminator from this checkpoint's weights (optimisers start afresh)"""
    init_explorer: bool = True
    """with --init, take the explorer's weights too (False: the discriminator only, e.g. from a run whose
    explorer had another input)"""
    touch_reward: float = 0.02
    """reward for a step whose true reading lies at least --novelty-radius from every earlier reading (0: the
    paper's recipe); pressing on one spot again earns nothing"""
    novelty_radius: float = 0.01
    """reward for a step with a new true reading (0: the paper's recipe)"""
    recency: bool = True
    """give the explorer each reading's recency (``models.Explorer``): a cloud alone does not say which reading
    just came (False: the paper's 7-d explorer input)"""
    counters: bool = False
    """also give the explorer the counts the contour expert's moves depend on (``models.explorer_counters``: steps
    since the newest reading, side readings, the run of top readings), which a set network cannot count"""
    paper: bool = False
    """the published recipe: no warm start, no synthetic data, no touch reward, no recency"""
    checkpoint_every: int = 5
    """iterations between checkpoints"""
    resume: bool = False
    """continue from <out>/latest.pt"""
    device: str = "cpu"
    object_dir: Optional[str] = None
    tensorboard: bool = True


TRAJECTORY_SEED = 1_000_000  # the first seed of --trajectory-episodes (per --seed: + seed * 100,000)


def gae(rewards, values, dones, next_value, next_done, gamma, lam):
    """Generalised advantage estimation over a rollout (T, E); returns (advantages, returns)."""
    steps = rewards.shape[0]
    advantages = torch.zeros_like(rewards)
    last = torch.zeros_like(next_value)
    for t in reversed(range(steps)):
        if t == steps - 1:
            not_done, following = 1.0 - next_done, next_value
        else:
            not_done, following = 1.0 - dones[t + 1], values[t + 1]
        delta = rewards[t] + gamma * following * not_done - values[t]
        last = delta + gamma * lam * not_done * last
        advantages[t] = last
    return advantages, advantages + values


def ppo_loss(new_logprob, old_logprob, advantages, new_value, returns, entropy, clip_coef, ent_coef, vf_coef):
    """Clipped PPO objective (CleanRL): (total, policy, value, entropy) losses."""
    ratio = (new_logprob - old_logprob).exp()
    policy = torch.max(-advantages * ratio, -advantages * ratio.clamp(1 - clip_coef, 1 + clip_coef)).mean()
    value = 0.5 * ((new_value - returns) ** 2).mean()
    entropy = entropy.mean()
    return policy - ent_coef * entropy + vf_coef * value, policy, value, entropy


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


def episode_stats(episodes: list[dict]) -> dict:
    """Mean success, length and readings of finished episodes (NaN when none finished)."""
    mean = lambda key: float(np.mean([e[key] for e in episodes])) if episodes else float("nan")
    return dict(success_rate=mean("success"), episode_length=mean("length"), episode_points=mean("points"))


class DaggerBuffer:
    """Explorer inputs the explorer itself visited, with the expert's move for each (all rounds kept)."""

    def __init__(self, capacity: int, width: int, features: int = 8):
        self.points = torch.zeros(capacity, width, features)
        self.mask = torch.zeros(capacity, width, dtype=torch.bool)
        self.actions = torch.zeros(capacity, dtype=torch.long)
        self.size = 0

    def add(self, points, mask, actions):
        n = min(len(actions), len(self.actions) - self.size)
        self.points[self.size:self.size + n] = points[:n, :self.points.shape[1]]
        self.mask[self.size:self.size + n] = mask[:n, :self.mask.shape[1]]
        self.actions[self.size:self.size + n] = actions[:n]
        self.size += n

    def sample(self, generator, n):
        index = torch.randint(self.size, (n,), generator=generator)
        return self.points[index], self.mask[index], self.actions[index]

    def state(self):
        return dict(points=self.points[:self.size].clone(), mask=self.mask[:self.size].clone(),
                    actions=self.actions[:self.size].clone())

    def load(self, state):
        self.size = 0
        self.add(state["points"], state["mask"], state["actions"])


def discriminator_step(discriminator, optimizer, clouds, mask, labels) -> tuple[float, float]:
    logits = discriminator(*trim(clouds, mask))
    loss = nn.functional.cross_entropy(logits, labels)
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()
    return float(loss.detach()), float((logits.argmax(-1) == labels).float().mean())


def train(args: Args) -> Path:
    if args.paper:
        args = dataclasses.replace(args, demo_episodes=0, warm_start_steps=0, bc_steps=0, dagger_iterations=0,
                                   trajectory_episodes=0, trajectories_from=(), synthetic_fraction=0.0,
                                   demo_fraction=0.0, touch_reward=0.0, init=None,
                                   recency=False, counters=False)
    for name in ("synthetic_fraction", "demo_fraction"):
        if not 0.0 <= getattr(args, name) <= 1.0:
            raise ValueError(f"--{name.replace('_', '-')}={getattr(args, name)!r}; expected a share in [0, 1]")
    if args.synthetic_fraction + args.demo_fraction > 1.0:
        raise ValueError(f"--synthetic-fraction + --demo-fraction = {args.synthetic_fraction + args.demo_fraction}; "
                         "expected at most 1")
    if (args.bc_steps > 0 or args.demo_fraction > 0) and args.demo_episodes < 1 and args.demos_from is None:
        raise ValueError(f"--bc-steps={args.bc_steps} / --demo-fraction={args.demo_fraction} need demonstrations: "
                         f"--demo-episodes={args.demo_episodes!r}, expected a positive number")
    if args.dagger_iterations > 0 and not args.recency:
        raise ValueError(f"--dagger-iterations={args.dagger_iterations} needs --recency: the contour expert's moves "
                         "depend on how recent the newest reading is")
    if args.dagger_iterations > 0 and (args.demo_episodes > 0 or args.demos_from) and args.demo_explorer != "contour":
        raise ValueError(f"--dagger-iterations={args.dagger_iterations} labels with the contour expert; "
                         f"--demo-explorer={args.demo_explorer!r} demonstrations would teach another: expected 'contour'")
    if isinstance(args.expert_tangent_steps, bool) or not isinstance(args.expert_tangent_steps, int) \
            or args.expert_tangent_steps < 1:
        raise ValueError(f"--expert-tangent-steps={args.expert_tangent_steps!r}; expected a positive integer")
    if not 0.0 <= args.dagger_beta <= 1.0:
        raise ValueError(f"--dagger-beta={args.dagger_beta!r}; expected a share in [0, 1]")
    for name in ("trajectory_episodes", "trajectory_val_episodes", "trajectory_disc_steps"):
        if getattr(args, name) < 0:
            raise ValueError(f"--{name.replace('_', '-')}={getattr(args, name)!r}; expected 0 (none) or more")
    if not 0.0 <= args.trajectory_interpolation <= 1.0:
        raise ValueError(f"--trajectory-interpolation={args.trajectory_interpolation!r}; expected a share in [0, 1]")
    for name in ("trajectory_steps", "trajectory_eval_every"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')}={getattr(args, name)!r}; expected a positive number")
    if args.total_timesteps < 0:
        raise ValueError(f"--total-timesteps={args.total_timesteps!r}; expected 0 (no PPO) or more")
    args.out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(args.seed)
    generator = torch.Generator().manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    batch_size = args.num_envs * args.num_steps
    minibatch = batch_size // args.num_minibatches
    iterations = 0 if args.total_timesteps == 0 else max(1, args.total_timesteps // batch_size)
    width = args.max_points + 1

    discriminator = Discriminator()
    num_actions = 12 + (discriminator.num_objects if args.all_in_one else 0)  # All-in-one: one guess per object
    explorer = Explorer(num_actions=num_actions, recency=args.recency, counters=args.counters)
    optimizer = torch.optim.Adam(explorer.parameters(), lr=args.learning_rate, eps=1e-5)
    disc_optimizer = torch.optim.Adam(discriminator.parameters(), lr=args.disc_learning_rate)
    buffer = CloudBuffer(args.disc_buffer, args.max_points)
    start_iteration, global_step, elapsed, history = 1, 0, 0.0, []
    checkpoint_path = args.out / "latest.pt"
    sampler = None
    if args.synthetic_fraction > 0 or (args.warm_start_steps > 0 and args.demo_episodes == 0):
        from tandem3d_ms.objects import YCB10, resolve_objects
        from tandem3d_ms.synthetic import TouchSampler

        sampler = TouchSampler([a.surface for a in resolve_objects(YCB10, args.object_dir)], seed=args.seed)
    noise_kwargs = {k: getattr(args, k) for k in ("contact_prob", "localization_mean") if getattr(args, k) is not None}
    noise_model = make_noise(args.noise, **noise_kwargs)
    demos: list[dict] = []
    demo_path = args.out / "demonstrations.pt"

    expert_kwargs = dict(tangent_steps=args.expert_tangent_steps, back_off=args.expert_back_off)

    def demo_explorer_kwargs():
        if args.demo_explorer == "contour":
            return dict(epsilon=args.demo_epsilon, **expert_kwargs)
        if args.demo_explorer == "edge-follower":
            return dict(epsilon=args.demo_epsilon)
        if args.demo_explorer == "info-gain":
            return dict(discriminator=discriminator.eval(), max_points=args.max_points)
        return {}

    def draw_synthetic(n):
        clouds, mask, labels = sampler.sample(rng, n, noise_model, max_points=args.max_points)
        return torch.from_numpy(clouds), torch.from_numpy(mask), torch.from_numpy(labels)

    def demo_losses(n):
        """Behaviour-cloning loss of the actor and critic loss on the labelled returns, on n demonstration
        steps (the critic's is 0 where no step has a return yet)."""
        points, mask, demo_actions, demo_returns = step_batch(demos, rng, n, args.max_points, args.recency,
                                                              guesses=args.all_in_one, counters=args.counters)
        logits, value = explorer(points, mask)
        known = ~torch.isnan(demo_returns)
        value_loss = 0.5 * ((value[known] - demo_returns[known]) ** 2).mean() if known.any() else value.sum() * 0
        return nn.functional.cross_entropy(logits, demo_actions), value_loss

    def explorer_step(loss):
        optimizer.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(explorer.parameters(), args.max_grad_norm)
        optimizer.step()

    def has_clouds(demos):  # (a short demonstration may end before its first touch)
        return any(len(d["readings"]) for d in demos)

    def draw_demo(n):
        return cloud_batch(demos, rng, n, args.max_points)

    def mixed_batch(sources):
        """A discriminator batch from [(share, draw), ...]; the first source fills what the others leave."""
        parts, left = [], args.disc_batch
        for share, draw in sources[1:]:
            n = min(left, int(round(args.disc_batch * share)))
            if n > 0:
                parts.append(draw(n))
                left -= n
        if left > 0:
            parts.insert(0, sources[0][1](left))
        return [torch.cat(tensors) for tensors in zip(*parts)]

    dagger_path = args.out / "dagger.pt"
    dagger = DaggerBuffer(args.dagger_iterations * args.dagger_steps * args.num_envs, width, explorer.channels)
    start_round = trajectory_step = 1
    trajectory_start = None  # the discriminator's weights before fine-tuning on trajectories
    trajectories_path, finetune_path = args.out / "trajectories.pt", args.out / "finetune.pt"
    resume_ppo = args.resume and checkpoint_path.is_file()
    def restore(path, progress_key):
        """Load everything `save_state` wrote to `path`; returns the checkpoint's dict."""
        nonlocal rng, global_step, elapsed, history
        data = load_checkpoint(path, require=("explorer", "discriminator", "optimizer", progress_key))
        load_state(explorer, data["explorer"], "explorer", path)
        load_state(discriminator, data["discriminator"], "discriminator", path)
        optimizer.load_state_dict(data["optimizer"])
        disc_optimizer.load_state_dict(data["disc_optimizer"])
        buffer.load(data["buffer"])
        generator.set_state(data["generator"])
        torch.set_rng_state(data["torch_rng"])
        rng = np.random.default_rng(int(data["numpy_seed"]))
        global_step, elapsed = int(data["global_step"]), float(data["elapsed"])
        history = list(json.loads(data["history"]))
        return data

    if resume_ppo:
        start_iteration = int(restore(checkpoint_path, "iteration")["iteration"]) + 1
        if args.demo_fraction > 0:
            demos = load_demonstrations(demo_path)
        print(f"resumed from {checkpoint_path} at iteration {start_iteration - 1}, step {global_step}")
    elif args.resume and finetune_path.is_file():
        data = restore(finetune_path, "trajectory_step")
        trajectory_step, trajectory_start = int(data["trajectory_step"]) + 1, data["trajectory_start"]
        start_round = args.dagger_iterations + 1  # the DAgger rounds, if any, came before
        demos = load_demonstrations(demo_path) if demo_path.is_file() else []
        print(f"resumed from {finetune_path} at fine-tuning step {trajectory_step - 1}")
    elif args.resume and dagger_path.is_file():
        data = restore(dagger_path, "round")
        dagger.load(data["dagger"])
        start_round = int(data["round"]) + 1
        demos = load_demonstrations(demo_path) if demo_path.is_file() else []
        print(f"resumed from {dagger_path} at DAgger round {start_round - 1}")
    else:
        if args.init is not None:
            data = load_checkpoint(args.init, require=("explorer", "discriminator"))
            if args.init_explorer:
                load_state(explorer, data["explorer"], "explorer", args.init)
            load_state(discriminator, data["discriminator"], "discriminator", args.init)
            print(f"initialised {'both networks' if args.init_explorer else 'the discriminator'} from {args.init}")
        start = time.perf_counter()
        if args.demos_from is not None:
            demos = load_demonstrations(args.demos_from)
            save_demonstrations(demo_path, demos)
            print(f"loaded {len(demos)} demonstrations from {args.demos_from}")
        elif args.demo_episodes > 0:
            demos = record_demonstrations(
                args.demo_episodes, args.demo_steps, args.num_envs, explorer=args.demo_explorer, seed=args.seed,
                explorer_kwargs=demo_explorer_kwargs(), noise=args.noise, object_dir=args.object_dir, **noise_kwargs)
            save_demonstrations(demo_path, demos)
            print(f"recorded {len(demos)} demonstrations ({len(demos) * args.demo_steps} env steps) in "
                  f"{time.perf_counter() - start:.0f} s")
        if args.warm_start_steps > 0 and (has_clouds(demos) or sampler is not None):
            sources = [(1.0 - args.synthetic_fraction, draw_demo), (args.synthetic_fraction, draw_synthetic)] \
                if has_clouds(demos) else [(1.0, draw_synthetic)]
            for step in range(args.warm_start_steps):
                # Cosine decay to a tenth of the learning rate; co-training goes on at that tenth.
                progress = step / max(1, args.warm_start_steps - 1)
                for group in disc_optimizer.param_groups:
                    group["lr"] = float(args.disc_learning_rate * (0.1 + 0.45 * (1 + np.cos(np.pi * progress))))
                loss, accuracy = discriminator_step(discriminator, disc_optimizer, *mixed_batch(sources))
                if step % 100 == 0 or step == args.warm_start_steps - 1:
                    print(f"discriminator warm start {step + 1}/{args.warm_start_steps}: loss {loss:.3f}, "
                          f"accuracy {accuracy:.2f}")
        if demos and args.bc_steps > 0:
            ended = label_returns(discriminator, demos, args.threshold, args.gamma, args.max_points, args.touch_reward,
                                  args.novelty_radius)
            print(f"the warm-started discriminator ends {ended:.0%} of the demonstrations")
            for step in range(args.bc_steps):
                actor_loss, value_loss = demo_losses(minibatch)
                explorer_step(actor_loss + args.vf_coef * value_loss)
                if step % 100 == 0 or step == args.bc_steps - 1:
                    print(f"explorer behaviour cloning {step + 1}/{args.bc_steps}: actor loss {actor_loss:.3f}, "
                          f"value loss {float(value_loss.detach()):.4f}")
        elapsed += time.perf_counter() - start

    envs = make_recognition_envs(args.num_envs, args.threshold, args.max_points,
                                 recogniser="none" if args.all_in_one else "network", noise=args.noise,
                                 object_dir=args.object_dir, max_episode_steps=args.max_episode_steps, **noise_kwargs)
    send_discriminator = lambda: None if args.all_in_one else envs.call(  # noqa: E731
        "set_discriminator_state", discriminator.state_dict())
    send_discriminator()

    def observe(obs, info, done, episodes):
        """Book a step of the vector env: finished episodes' stats, and the labelled cloud after the step of
        every env that touched or finished, for the discriminator."""
        final = info.get("final_info", {})
        step_obs = {k: np.array(v) for k, v in obs.items()}
        labels = np.asarray(info["object_id"]).copy()
        for i in np.flatnonzero(done):
            for key in ("readings", "num_readings"):
                step_obs[key][i] = info["final_obs"][i][key]
            labels[i] = final["object_id"][i]
            episodes.append(dict(success=bool(final["success"][i]), length=int(final["count_steps"][i]),
                                 points=int(final["num_readings"][i])))
        fresh = np.flatnonzero((np.asarray(step_obs["num_readings"]) > 0) & (np.asarray(info["touched_object"]) | done))
        if len(fresh):
            clouds, cloud_mask = readings_batch(step_obs["readings"][fresh], step_obs["num_readings"][fresh],
                                                args.max_points)
            buffer.add(clouds, cloud_mask, labels[fresh])

    def batch_sources(draw):
        """`mixed_batch`'s sources: `draw` (n -> a batch) fills what the synthetic and demonstration shares leave."""
        sources = [(1.0, draw)]
        if sampler is not None and args.synthetic_fraction > 0:
            sources.append((args.synthetic_fraction, draw_synthetic))
        if has_clouds(demos) and args.demo_fraction > 0:
            sources.append((args.demo_fraction, draw_demo))
        return sources

    def discriminator_updates(count):
        sources = batch_sources(lambda n: buffer.sample(generator, n))
        stats = [discriminator_step(discriminator, disc_optimizer, *mixed_batch(sources)) for _ in range(count)]
        return tuple(map(float, np.mean(stats, axis=0))) if stats else (float("nan"), float("nan"))

    def log_row(row):
        history.append({k: (float(v) if isinstance(v, (float, np.floating)) else v) for k, v in row.items()})
        with open(csv_path, "a", newline="") as f:
            csv.writer(f).writerow([row.get(k, "") for k in fields])
        if writer is not None:
            for key, value in row.items():
                if key not in ("iteration", "global_step", "phase"):
                    writer.add_scalar(f"{row['phase']}/{key}", value, row["global_step"])

    writer = None
    if args.tensorboard:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(str(args.out / "tensorboard"))
    csv_path = args.out / "progress.csv"
    fields = ["phase", "iteration", "global_step", "wall_time", "steps_per_s", "sim_fraction", "episodes",
              "success_rate", "episode_length", "episode_points", "disc_accuracy", "disc_loss", "policy_loss",
              "value_loss", "entropy"]
    if not csv_path.is_file() or not args.resume:
        with open(csv_path, "w", newline="") as f:
            csv.writer(f).writerow(fields)

    def networks():
        """The networks and what evaluation needs to run them: the common part of every checkpoint written here."""
        return dict(explorer=explorer.state_dict(), discriminator=discriminator.state_dict(), noise=args.noise,
                    threshold=args.threshold, max_points=args.max_points, explorer_recency=args.recency,
                    explorer_counters=args.counters, num_actions=num_actions)

    def save_state(path, rng, **progress):
        """Write everything a resumed run needs, atomically; returns the numpy generator to go on with."""
        numpy_seed = int(rng.integers(2**31))
        save_checkpoint(path, dict(
            **networks(), optimizer=optimizer.state_dict(), disc_optimizer=disc_optimizer.state_dict(),
            buffer=buffer.state(), generator=generator.get_state(), torch_rng=torch.get_rng_state(),
            numpy_seed=numpy_seed, global_step=global_step, elapsed=elapsed, history=json.dumps(history),
            args=json.dumps({k: str(v) for k, v in vars(args).items()}), **progress))
        return np.random.default_rng(numpy_seed)  # a resumed run continues from the same numpy state

    if not resume_ppo and start_round <= args.dagger_iterations:
        from tandem3d_ms.explorers import ContourExplorer

        expert = ContourExplorer(**expert_kwargs)
        obs, reset_info = envs.reset(seed=[args.seed * 1000 + 500 + start_round * 100 + i for i in range(args.num_envs)])
        object_ids = np.asarray(reset_info["object_id"]).copy()
        for round_ in range(start_round, args.dagger_iterations + 1):
            start, episodes = time.perf_counter(), []
            for _ in range(args.dagger_steps):
                points, mask = explorer_batch(obs, args.max_points, width=args.max_points, recency=True,
                                              counters=args.counters)
                with torch.no_grad():
                    logits, _ = explorer(points, mask)
                student = torch.distributions.Categorical(logits=logits).sample()
                labels = torch.tensor([expert.expert_action({k: v[i] for k, v in obs.items()})
                                       for i in range(args.num_envs)])
                if args.all_in_one:  # the teacher guesses the object once the discriminator is sure of it
                    clouds, cloud_mask = readings_batch(obs["readings"], obs["num_readings"], args.max_points)
                    _, _, confidence = discriminator.predict(clouds, cloud_mask)
                    sure = (confidence > args.threshold) & torch.as_tensor(np.asarray(obs["num_readings"]) > 0)
                    labels = torch.where(sure, 12 + torch.as_tensor(object_ids), labels)
                dagger.add(points, mask, labels)
                take = torch.where(torch.rand(args.num_envs, generator=generator) < args.dagger_beta, labels, student)
                obs, _, terminated, truncated, info = envs.step(take.numpy())
                observe(obs, info, np.logical_or(terminated, truncated), episodes)
                object_ids = np.asarray(info["object_id"]).copy()  # a finished env's entry is its next episode's
            global_step += args.dagger_steps * args.num_envs
            # With --dagger-bc-steps 0 the rounds train the discriminator alone, on the explorer's own clouds.
            bc_loss = value_loss = torch.tensor(float("nan"))
            for _ in range(args.dagger_bc_steps):
                # Half the batch from the expert's labels on the explorer's own states, half demonstrations
                # (whose critic targets keep the critic learning).
                points, mask, labels = dagger.sample(generator, max(1, minibatch // 2 if demos else minibatch))
                logits, _ = explorer(*trim(points, mask))
                bc_loss = nn.functional.cross_entropy(logits, labels)
                value_loss = torch.zeros(())
                if demos:
                    demo_actor_loss, value_loss = demo_losses(minibatch // 2)
                    bc_loss = 0.5 * (bc_loss + demo_actor_loss)
                explorer_step(bc_loss + args.vf_coef * value_loss)
            disc_loss, disc_accuracy = discriminator_updates(
                args.disc_updates * args.dagger_steps // args.num_steps if buffer.size > 0 else 0)
            send_discriminator()
            elapsed += time.perf_counter() - start
            row = dict(phase="dagger", iteration=round_, global_step=global_step, wall_time=round(elapsed, 1),
                       steps_per_s=round(args.dagger_steps * args.num_envs / (time.perf_counter() - start), 1),
                       episodes=len(episodes), **episode_stats(episodes), disc_accuracy=disc_accuracy,
                       disc_loss=disc_loss, policy_loss=float(bc_loss.detach()), value_loss=float(value_loss.detach()))
            log_row(row)
            print(f"DAgger round {round_}/{args.dagger_iterations}: {len(episodes)} episodes, success "
                  f"{row['success_rate']:.2f}, length {row['episode_length']:.0f}, imitation loss "
                  f"{row['policy_loss']:.3f}, discriminator accuracy {disc_accuracy:.2f}, {row['steps_per_s']} steps/s")
            rng = save_state(dagger_path, rng, round=round_, dagger=dagger.state())
    fine_tune = args.trajectory_episodes > 0 or bool(args.trajectories_from)
    if not resume_ppo and fine_tune and trajectory_step <= args.trajectory_disc_steps:
        from tandem3d_ms.trajectories import (all_prefixes, load_trajectories, prefix_batch, record_trajectories,
                                              save_trajectories, stopping_summary)

        start = time.perf_counter()
        if trajectory_step > 1:  # resumed: the trajectories this run recorded or loaded
            trajectories, held_out = load_trajectories(trajectories_path)
        elif args.trajectories_from:
            trajectories, held_out = [], []
            for path in args.trajectories_from:
                more, more_held_out = load_trajectories(path)
                trajectories, held_out = trajectories + more, held_out + more_held_out
            print(f"loaded {len(trajectories)} trajectories (+ {len(held_out)} held out) from "
                  f"{', '.join(map(str, args.trajectories_from))}")
        else:
            # The explorer as evaluation moves it; seeds far from evaluation's (0 ...).
            explorer_file = save_checkpoint(args.out / "trajectory_explorer.pt",
                                            dict(networks(), greedy=True, recovery_after=20))
            first = TRAJECTORY_SEED + args.seed * 100_000
            record = lambda episodes, seed: record_trajectories(  # noqa: E731
                explorer_file, episodes, args.trajectory_steps, seed, args.num_envs, args.noise, progress=True,
                object_dir=args.object_dir, **noise_kwargs) if episodes > 0 else []
            trajectories = record(args.trajectory_episodes, first)
            held_out = record(args.trajectory_val_episodes, first + args.trajectory_episodes)
            global_step += (args.trajectory_episodes + args.trajectory_val_episodes) * args.trajectory_steps
            print(f"recorded {len(trajectories)} + {len(held_out)} held-out trajectories of "
                  f"{args.trajectory_steps} steps in {time.perf_counter() - start:.0f} s")
        shared = sorted({int(t["seed"]) for t in trajectories} & {int(t["seed"]) for t in held_out})
        if shared:  # the same seed is the same object in the same pose: its score would not be held out
            raise ValueError(f"{len(shared)} held-out trajectories share their seed with training ones (e.g. "
                             f"{shared[0]}); expected held-out seeds the training trajectories do not use")
        if trajectory_step == 1:
            save_trajectories(trajectories_path, trajectories, held_out)
        prefixes = all_prefixes(trajectories)
        if len(prefixes) == 0:
            raise ValueError(f"the {len(trajectories)} trajectories hold no reading; record more or longer ones "
                             f"(--trajectory-episodes, --trajectory-steps={args.trajectory_steps})")
        sources = batch_sources(lambda n: prefix_batch(trajectories, prefixes[rng.integers(len(prefixes), size=n)],
                                                       args.max_points, rng))
        for group in disc_optimizer.param_groups:
            group["lr"] = args.trajectory_learning_rate
        if trajectory_start is None:
            trajectory_start = {k: v.clone() for k, v in discriminator.state_dict().items()}

        def score_row(step, **row):
            """A progress row of the fine-tune, with the held-out scores; and their text."""
            row = {**dict(phase="trajectory", iteration=step, global_step=global_step, wall_time=round(elapsed, 1)), **row}
            if not held_out:
                return row, ""
            score = stopping_summary(discriminator, held_out, args.threshold, args.max_points)
            row.update(episodes=score["episodes"], success_rate=score["success_rate"],
                       episode_length=score["actions_mean"])
            return row, f", held out: success {score['success_rate']:.3f}, #actions {score['actions_mean']:.1f}"

        losses = []
        for step in range(trajectory_step, args.trajectory_disc_steps + 1):
            losses.append(discriminator_step(discriminator, disc_optimizer, *mixed_batch(sources)))
            if step % args.trajectory_eval_every == 0 or step == args.trajectory_disc_steps:
                disc_loss, disc_accuracy = map(float, np.mean(losses, axis=0))
                losses = []
                elapsed += time.perf_counter() - start
                start = time.perf_counter()
                row, scores = score_row(step, disc_accuracy=disc_accuracy, disc_loss=disc_loss)
                log_row(row)
                print(f"discriminator fine-tuning {step}/{args.trajectory_disc_steps}: loss {disc_loss:.3f}, "
                      f"accuracy {disc_accuracy:.2f}{scores}")
                if step == args.trajectory_disc_steps and args.trajectory_interpolation < 1.0:
                    # Before the last save, so that a run killed in between redoes it on resuming.
                    share = args.trajectory_interpolation
                    discriminator.load_state_dict({
                        k: share * v + (1.0 - share) * trajectory_start[k] if v.is_floating_point() else v
                        for k, v in discriminator.state_dict().items()})
                    row, scores = score_row(step, phase="trajectory-interpolated")
                    log_row(row)
                    print(f"discriminator weights: {share} x fine-tuned + {1.0 - share:g} x its start{scores}")
                rng = save_state(finetune_path, rng, trajectory_step=step, trajectory_start=trajectory_start)
        send_discriminator()
    if not resume_ppo and (demos or args.warm_start_steps > 0 or args.dagger_iterations > 0 or fine_tune):
        # The warm-started networks, reusable with --init.
        save_checkpoint(args.out / "pretrained.pt", networks())
    obs, _ = envs.reset(seed=[args.seed * 1000 + start_iteration * 100 + i for i in range(args.num_envs)])
    next_done = torch.zeros(args.num_envs)
    points_buf = torch.zeros(args.num_steps, args.num_envs, width, explorer.channels)
    mask_buf = torch.zeros(args.num_steps, args.num_envs, width, dtype=torch.bool)
    actions = torch.zeros(args.num_steps, args.num_envs, dtype=torch.long)
    logprobs, rewards, dones, values = (torch.zeros(args.num_steps, args.num_envs) for _ in range(4))
    from tqdm import tqdm

    bar = tqdm(total=iterations * batch_size, initial=(start_iteration - 1) * batch_size, unit="step",
               dynamic_ncols=True)
    for iteration in range(start_iteration, iterations + 1):
        start = time.perf_counter()
        sim_time = net_time = 0.0  # this iteration's time in env steps and in networks (inference, updates)
        episodes = []
        for step in range(args.num_steps):
            t0 = time.perf_counter()
            points, mask = explorer_batch(obs, args.max_points, width=args.max_points, recency=args.recency,
                                          counters=args.counters)
            points_buf[step], mask_buf[step], dones[step] = points, mask, next_done
            with torch.no_grad():
                logits, value = explorer(points, mask)
            dist = torch.distributions.Categorical(logits=logits)
            action = dist.sample()
            actions[step], logprobs[step], values[step] = action, dist.log_prob(action), value
            t1 = time.perf_counter()
            obs, reward, terminated, truncated, info = envs.step(action.numpy())
            t2 = time.perf_counter()
            sim_time, net_time = sim_time + (t2 - t1), net_time + (t1 - t0)
            done = np.logical_or(terminated, truncated)
            shaped = np.asarray(reward, dtype=np.float64).copy()
            if args.touch_reward:
                for i in range(args.num_envs):  # (a touch can block without a reading: go by new_reading)
                    cloud = info["final_obs"][i] if done[i] else {k: obs[k][i] for k in
                                                                  ("readings", "num_readings", "new_reading")}
                    fake = (info["final_info"] if done[i] else info)["fake_reading"][i]
                    count = int(cloud["num_readings"])
                    if cloud["new_reading"] and not fake and count > 0:
                        shaped[i] += args.touch_reward * last_is_novel(cloud["readings"][:count], args.novelty_radius)
            rewards[step] = torch.as_tensor(shaped, dtype=torch.float32)
            next_done = torch.as_tensor(done, dtype=torch.float32)
            observe(obs, info, done, episodes)
        global_step += batch_size

        t0 = time.perf_counter()
        with torch.no_grad():
            next_points, next_mask = explorer_batch(obs, args.max_points, width=args.max_points,
                                                    recency=args.recency, counters=args.counters)
            next_value = explorer(next_points, next_mask)[1]
        advantages, returns = gae(rewards, values, dones, next_value, next_done, args.gamma, args.gae_lambda)
        flat = lambda x: x.reshape(batch_size, *x.shape[2:])
        b_points, b_mask, b_actions = flat(points_buf), flat(mask_buf), flat(actions)
        b_logprobs, b_advantages, b_returns = flat(logprobs), flat(advantages), flat(returns)
        for _ in range(args.update_epochs):
            order = torch.randperm(batch_size, generator=generator)
            for begin in range(0, batch_size, minibatch):
                index = order[begin:begin + minibatch]
                logits, value = explorer(*trim(b_points[index], b_mask[index]))
                dist = torch.distributions.Categorical(logits=logits)
                adv = b_advantages[index]
                adv = (adv - adv.mean()) / (adv.std() + 1e-8)
                loss, policy_loss, value_loss, entropy = ppo_loss(
                    dist.log_prob(b_actions[index]), b_logprobs[index], adv, value, b_returns[index], dist.entropy(),
                    args.clip_coef, args.ent_coef, args.vf_coef)
                explorer_step(loss)
        disc_loss, disc_accuracy = discriminator_updates(args.disc_updates if buffer.size > 0 else 0)
        send_discriminator()
        net_time += time.perf_counter() - t0
        elapsed += time.perf_counter() - start

        row = dict(phase="ppo", iteration=iteration, global_step=global_step, wall_time=round(elapsed, 1),
                   steps_per_s=round(batch_size / (time.perf_counter() - start), 1),
                   sim_fraction=round(sim_time / max(sim_time + net_time, 1e-9), 3), episodes=len(episodes),
                   **episode_stats(episodes), disc_accuracy=disc_accuracy, disc_loss=disc_loss,
                   policy_loss=float(policy_loss.detach()), value_loss=float(value_loss.detach()),
                   entropy=float(entropy.detach()))
        log_row(row)
        bar.update(batch_size)
        bar.set_postfix(success=f"{row['success_rate']:.2f}", length=f"{row['episode_length']:.0f}",
                        disc=f"{disc_accuracy:.2f}", sim=f"{row['sim_fraction']:.0%}")
        if iteration % args.checkpoint_every == 0 or iteration == iterations:
            rng = save_state(checkpoint_path, rng, iteration=iteration)
    if iterations == 0 and not resume_ppo:  # no PPO: the warm-started networks are the run's result
        rng = save_state(checkpoint_path, rng, iteration=0)
    bar.close()
    envs.close()
    if writer is not None:
        writer.close()
    print(f"done: {global_step} env steps in {elapsed:.0f} s; checkpoint {checkpoint_path}")
    return checkpoint_path


def main():
    train(tyro.cli(Args))


if __name__ == "__main__":  # worker processes and CoACD start processes: keep the entry point guarded
    main()
