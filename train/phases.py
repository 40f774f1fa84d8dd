"""The imitation phases of a recipe, each a function of the shared ``TrainState``, in the order they run.

demonstrations -> warm_start -> behaviour_cloning -> dagger -> trajectories (then ``train.ppo.ppo``,
``train.final_trajectories.final_trajectories`` and ``train.robustness.noise_fine_tune``, which share the
pieces below).
Each phase returns at once when its recipe size is 0 or when it finished before a resume, saves its
progress to state.pt every checkpoint interval, and picks up from there when the run is resumed.
"""
from __future__ import annotations

import json
import os

import numpy as np
import torch
from torch import nn

from tandem3d_ms.baselines.explorers import ContourExplorer
from tandem3d_ms.env.noise import displace_readings, make_noise
from tandem3d_ms.env.objects import YCB10, resolve_objects
from tandem3d_ms.env.seeds import training_seeds
from tandem3d_ms.experiments.methods import method_spec, run_episodes
from tandem3d_ms.experiments.recognisers import make_recognition_envs
from tandem3d_ms.learner.checkpoint import load_checkpoint, load_state, save_checkpoint
from tandem3d_ms.learner.models import trim
from tandem3d_ms.learner.recognition import explorer_batch, readings_batch
from tandem3d_ms.learner.synthetic import TouchSampler
from tandem3d_ms.train.demonstrations import (cloud_batch, label_returns, load_demonstrations, record_demonstrations,
                                        save_demonstrations, step_batch)
from tandem3d_ms.train.recipes import SCHEDULES, to_dict
from tandem3d_ms.train.rollout import RolloutWorker
from tandem3d_ms.train.state import PhaseClock, TrainState, discriminator_step
from tandem3d_ms.train.trajectories import (all_prefixes, load_trajectories, prefix_batch, record_trajectories,
                                      save_trajectories, stopping_summary)

FAILURE_COST = 500.0  # held-out and validation score: mean #actions + this x failure rate (lower is better)


def selection_score(success_rate: float, actions_mean: float) -> float:
    """What model choices minimise (WiSE-FT share, PPO's best validation): #actions + FAILURE_COST x failures."""
    return actions_mean + FAILURE_COST * (1.0 - success_rate)


# ---------------------------------------------------------------------- shared pieces
def env_kwargs(state: TrainState) -> dict:
    """The env's settings for every phase: noise, objects."""
    recipe = state.recipe
    kwargs = dict(noise=recipe.noise, object_dir=state.object_dir)
    kwargs.update({k: getattr(recipe, k) for k in ("contact_prob", "localization_mean") if getattr(recipe, k) is not None})
    if recipe.object_ids:
        kwargs["object_ids"] = tuple(recipe.object_ids)
    if recipe.noise_levels is not None:
        kwargs["noise_levels"] = tuple(recipe.noise_levels)
    return kwargs


class DiscriminatorBatches:
    """Discriminator batches mixed from sources by share: `batch(main)` takes `recipe.synthetic_fraction` from
    synthetic touches and `recipe.demo_fraction` from demonstrations, `main` (n -> batch) filling the rest;
    every reading is then moved along the surface by a mean distance drawn up to `jitter` (default
    `recipe.jitter`); `demo_share` and `synthetic_share` replace the recipe's shares.  With `localization`
    (share, metres) that share of the clouds is displaced as localisation noise displaces readings, along the
    finger, each cloud by a mean drawn up to those metres."""

    def __init__(self, state: TrainState, demo_share: float | None = None, jitter: float | None = None,
                 localization: tuple[float, float] | None = None, synthetic_share: float | None = None):
        self.state, recipe = state, state.recipe
        self.demo_share = recipe.demo_fraction if demo_share is None else demo_share
        self.synthetic_share = recipe.synthetic_fraction if synthetic_share is None else synthetic_share
        self.jitter = recipe.jitter if jitter is None else jitter
        self.localization = localization
        self.sampler = None
        if self.synthetic_share > 0:
            ids = list(recipe.object_ids) or list(YCB10)
            self.sampler = TouchSampler([a.surface for a in resolve_objects(ids, state.object_dir)], seed=recipe.seed)
            self.noise = make_noise(recipe.noise, **{k: v for k, v in env_kwargs(state).items()
                                                     if k in ("contact_prob", "localization_mean")})

    def synthetic(self, n):
        clouds, mask, labels = self.sampler.sample(self.state.rng, n, self.noise, max_points=self.state.recipe.max_points)
        return torch.from_numpy(clouds), torch.from_numpy(mask), torch.from_numpy(labels)

    def demonstrations(self, n):
        return cloud_batch(self.state.demos, self.state.rng, n, self.state.recipe.max_points)

    def batch(self, main):
        recipe, parts, left = self.state.recipe, [], self.state.recipe.disc_batch
        has_demo_clouds = any(len(d["readings"]) for d in self.state.demos)
        for share, draw in [(self.synthetic_share if self.sampler else 0.0, self.synthetic),
                            (self.demo_share if has_demo_clouds else 0.0, self.demonstrations)]:
            n = min(left, int(round(recipe.disc_batch * share)))
            if n > 0:
                parts.append(draw(n))
                left -= n
        if left > 0:
            parts.insert(0, main(left))
        width = max(part[0].shape[1] for part in parts)  # sources trim their clouds to their longest: pad
        pad = lambda t: torch.nn.functional.pad(t, (0, 0, 0, width - t.shape[1]) if t.dim() == 3 else  # noqa: E731
                                                (0, width - t.shape[1]))
        clouds, mask, labels = torch.cat([pad(p[0]) for p in parts]), torch.cat([pad(p[1]) for p in parts]), \
            torch.cat([p[2] for p in parts])
        if self.jitter > 0:  # along the surface (perpendicular to the normal), Rayleigh-distributed distances
            g = self.state.generator
            mean = torch.rand(len(clouds), 1, 1, generator=g) * self.jitter
            normals = clouds[..., 3:]
            step = torch.randn(*clouds.shape[:2], 3, generator=g)
            step = step - (step * normals).sum(-1, keepdim=True) * normals  # onto the tangent plane
            step = step / step.norm(dim=-1, keepdim=True).clamp_min(1e-9)
            distance = (mean / np.sqrt(np.pi / 2)) * torch.sqrt(-2 * torch.log(torch.rand(*clouds.shape[:2], 1,
                                                                                            generator=g).clamp_min(1e-9)))
            clouds = torch.cat([clouds[..., :3] + distance * step, normals], -1) * mask[..., None]
        if self.localization is not None:
            clouds = self.displaced(clouds, mask)
        return clouds, mask, labels

    def displaced(self, clouds, mask):
        share, level = self.localization
        rng = self.state.rng
        pick = np.flatnonzero(rng.random(len(clouds)) < share)
        if len(pick) == 0:
            return clouds
        picked, picked_mask = clouds[pick].clone(), mask[pick]
        means = np.repeat(rng.uniform(0.0, level, len(pick)), picked_mask.sum(1).numpy())  # per cloud
        moved = displace_readings(rng, picked[picked_mask].numpy(), means)
        picked[picked_mask] = torch.from_numpy(moved.astype(np.float32))
        clouds = clouds.clone()
        clouds[pick] = picked
        return clouds

    def step(self, main) -> tuple[float, float]:
        clouds, mask, labels = self.batch(main)
        device = self.state.device
        return discriminator_step(self.state.discriminator, self.state.disc_optimizer, clouds.to(device),
                                  mask.to(device), labels.to(device))

    def buffer_steps(self, updates: int) -> list[tuple[float, float]]:
        """`updates` steps whose batches are filled from the explorer's labelled clouds (``TrainState.buffer``);
        none while the buffer is empty."""
        state = self.state
        return [self.step(lambda n: state.buffer.sample(state.generator, n))
                for _ in range(updates if state.buffer.size else 0)]


def compute_threads(state: TrainState, alone: bool) -> None:
    """Torch threads of the main process: every core while no worker steps (`alone`: between rollouts the
    workers wait on their pipes), else the recipe's."""
    torch.set_num_threads((os.cpu_count() or 1) if alone else state.recipe.threads)


def set_lr(optimizer, lr: float) -> None:
    for group in optimizer.param_groups:
        group["lr"] = float(lr)


def explorer_step(state: TrainState, loss) -> None:
    state.optimizer.zero_grad()
    loss.backward()
    nn.utils.clip_grad_norm_(state.explorer.parameters(), state.recipe.ppo.max_grad_norm)
    state.optimizer.step()


def demo_losses(state: TrainState, n: int):
    """Behaviour-cloning loss of the actor and the critic's loss on the labelled returns, on n demonstration
    steps (the critic's is 0 where no step has a return)."""
    recipe = state.recipe
    points, mask, actions, returns = step_batch(state.demos, state.rng, n, recipe.max_points, recipe.recency,
                                                guesses=recipe.all_in_one, counters=recipe.counters)
    logits, value = state.explorer(points.to(state.device), mask.to(state.device))
    returns, actions = returns.to(state.device), actions.to(state.device)
    known = ~torch.isnan(returns)
    value_loss = 0.5 * ((value[known] - returns[known]) ** 2).mean() if known.any() else value.sum() * 0
    return nn.functional.cross_entropy(logits, actions), value_loss


def ensure_returns(state: TrainState) -> None:
    """Label the demonstrations' returns with the discriminator as it is now (critic targets), once."""
    if state.demos and "returns" not in state.demos[0]:
        ended = label_returns(state.discriminator.cpu().eval(), state.demos, state.recipe.threshold,
                              state.recipe.ppo.gamma, state.recipe.max_points)
        state.discriminator.to(state.device).train()
        save_demonstrations(state.out / "demonstrations.pt", state.demos)  # a resumed run reads the same targets
        print(f"the discriminator ends {ended:.0%} of the demonstrations")


def export(state: TrainState, path, **keys):
    """A checkpoint evaluation can run: the networks, how the explorer moves, and the run's record."""
    recipe = state.recipe
    extra = dict(recovery_after=recipe.recovery_after, recovery_unstick=recipe.recovery_unstick,
                 recovery_new_point=recipe.recovery_new_point) if recipe.recovery_after else {}
    return save_checkpoint(path, dict(
        {k: (v.cpu() if torch.is_tensor(v) else v) for k, v in state.networks().items()}, greedy=True, **extra,
        recipe=recipe.name, recipe_settings=json.dumps(to_dict(recipe)), phases=list(state.phases),
        lineage=list(state.lineage), global_step=state.global_step, history=json.dumps(state.history), **keys))


def load_best(state: TrainState) -> None:
    """Set the networks to PPO's best validated ones (best.pt, which export.pt holds), where PPO wrote one."""
    best = state.out / "best.pt"
    if best.is_file():
        data = load_checkpoint(best, require=("explorer", "discriminator"))
        load_state(state.explorer, data["explorer"], "explorer", best)
        load_state(state.discriminator, data["discriminator"], "discriminator", best)


# ---------------------------------------------------------------------- 1. demonstrations
def demonstrations(state: TrainState) -> None:
    cfg, recipe, path = state.recipe.demonstrations, state.recipe, state.out / "demonstrations.pt"
    if cfg.episodes == 0:
        return
    if state.done("demonstrations"):
        state.demos = load_demonstrations(path)
        return
    clock = PhaseClock(state, "demonstrations")
    recorded = int(state.resumed("demonstrations").get("recorded", 0))
    state.demos = load_demonstrations(path)[:recorded] if recorded else []
    seeds = training_seeds("demonstrations", recipe.seed, cfg.episodes)
    kwargs = dict(epsilon=cfg.epsilon) if cfg.explorer in ("contour", "edge-follower") else {}
    if cfg.explorer == "contour":
        kwargs.update(tangent_steps=cfg.tangent_steps, back_off=cfg.back_off)
    if cfg.explorer == "info-gain":
        kwargs = dict(discriminator=state.discriminator.cpu().eval(), max_points=recipe.max_points)
    while len(state.demos) < cfg.episodes:
        first = len(state.demos)
        count = min(cfg.chunk, cfg.episodes - first)
        state.demos += record_demonstrations(count, cfg.steps, recipe.num_envs, explorer=cfg.explorer,
                                             explorer_kwargs=kwargs, seed=seeds[first],
                                             initial_contact=cfg.initial_contact, backend=state.backend,
                                             address=state.address, **env_kwargs(state))
        state.played("demonstrations", seeds[first:first + count])
        save_demonstrations(path, state.demos)
        clock.env_steps += count * cfg.steps
        state.global_step += count * cfg.steps
        clock.save(recorded=len(state.demos))
        print(f"demonstrations: {len(state.demos)}/{cfg.episodes} ({clock.elapsed():.0f} s)")
    state.discriminator.to(state.device).train()
    clock.finish()


# ---------------------------------------------------------------------- 2. discriminator warm start
def warm_start(state: TrainState) -> None:
    cfg = state.recipe.warm_start
    if cfg.steps == 0 or state.done("warm_start"):
        return
    clock = PhaseClock(state, "warm_start")
    compute_threads(state, alone=True)
    batches = DiscriminatorBatches(state, demo_share=0.0)
    has_clouds = any(len(d["readings"]) for d in state.demos)
    if not has_clouds and batches.sampler is None:
        raise ValueError("--warm-start.steps needs demonstrations with readings or --synthetic-fraction > 0")
    main = batches.demonstrations if has_clouds else batches.synthetic
    losses = []
    for step in range(int(state.resumed("warm_start").get("step", 0)) + 1, cfg.steps + 1):
        progress = (step - 1) / max(1, cfg.steps - 1)  # cosine decay to a tenth
        set_lr(state.disc_optimizer, cfg.learning_rate * (0.1 + 0.45 * (1 + np.cos(np.pi * progress))))
        losses.append(batches.step(main))
        if step % cfg.checkpoint_every == 0 or step == cfg.steps:
            loss, accuracy = map(float, np.mean(losses, axis=0))
            losses = []
            state.log(phase="warm_start", iteration=step, wall_time=round(clock.elapsed(), 1), disc_loss=loss,
                      disc_accuracy=accuracy)
            print(f"discriminator warm start {step}/{cfg.steps}: loss {loss:.3f}, accuracy {accuracy:.2f}")
            clock.save(step=step)
    clock.finish()


# ---------------------------------------------------------------------- 3. behaviour cloning
def behaviour_cloning(state: TrainState) -> None:
    cfg, recipe = state.recipe.behaviour_cloning, state.recipe
    if cfg.steps == 0 or state.done("behaviour_cloning"):
        return
    clock = PhaseClock(state, "behaviour_cloning")
    compute_threads(state, alone=True)
    ensure_returns(state)
    set_lr(state.optimizer, 3e-4)
    actor_losses, value_losses = [], []
    for step in range(int(state.resumed("behaviour_cloning").get("step", 0)) + 1, cfg.steps + 1):
        actor_loss, value_loss = demo_losses(state, cfg.batch)
        explorer_step(state, actor_loss + recipe.ppo.vf_coef * value_loss)
        actor_losses.append(float(actor_loss.detach()))
        value_losses.append(float(value_loss.detach()))
        if step % cfg.checkpoint_every == 0 or step == cfg.steps:
            state.log(phase="behaviour_cloning", iteration=step, wall_time=round(clock.elapsed(), 1),
                      policy_loss=float(np.mean(actor_losses)), value_loss=float(np.mean(value_losses)))
            print(f"behaviour cloning {step}/{cfg.steps}: actor loss {np.mean(actor_losses):.3f}, "
                  f"value loss {np.mean(value_losses):.4f}")
            actor_losses, value_losses = [], []
            clock.save(step=step)
    clock.finish()


# ---------------------------------------------------------------------- shared by DAgger and PPO
def book_step(state: TrainState, obs: dict, info: dict, done: np.ndarray, episodes: list, phase: str) -> None:
    """Book a vector-env step: finished episodes' stats, the seeds of the episodes that started, and the
    labelled cloud of every env that touched or finished, for the discriminator's buffer."""
    final = info.get("final_info", {})
    step_obs = {k: np.array(v) for k, v in obs.items()}
    labels = np.asarray(info["object_id"]).copy()
    for i in np.flatnonzero(done):
        for key in ("readings", "num_readings"):
            step_obs[key][i] = info["final_obs"][i][key]
        labels[i] = final["object_id"][i]
        episodes.append(dict(success=bool(final["success"][i]), length=int(final["count_steps"][i]),
                             points=int(final["num_readings"][i])))
    if done.any():
        state.played(phase, np.asarray(info["episode_seed"])[done])
    fresh = np.flatnonzero((np.asarray(step_obs["num_readings"]) > 0) & (np.asarray(info["touched_object"]) | done))
    if len(fresh):
        clouds, mask = readings_batch(step_obs["readings"][fresh], step_obs["num_readings"][fresh],
                                      state.recipe.max_points)
        state.buffer.add(clouds, mask, labels[fresh])


def episode_stats(episodes: list[dict]) -> dict:
    """Mean success, length and readings of finished episodes (NaN when none finished)."""
    mean = lambda key: float(np.mean([e[key] for e in episodes])) if episodes else float("nan")  # noqa: E731
    return dict(success_rate=mean("success"), episode_length=mean("length"), episode_points=mean("points"))


def recognition_envs(state: TrainState, max_episode_steps: int, rollout_workers: bool = False):
    """The phase's worker envs (with `rollout_workers`, each able to play PPO's rollouts itself:
    ``rollout.RolloutWorker``).  Built with the torch generator set aside: the vector env builds one env (and
    its discriminator) in this process too, and a resumed run must draw the same numbers as one never stopped."""
    recipe = state.recipe
    with torch.random.fork_rng(devices=[]):
        return make_recognition_envs(recipe.num_envs, recipe.threshold, recipe.max_points,
                                     recogniser="none" if recipe.all_in_one else "network", seeded=True,
                                     num_objects=state.discriminator.num_objects, backend=state.backend,
                                     address=state.address, max_episode_steps=max_episode_steps,
                                     outer=RolloutWorker if rollout_workers else None, **env_kwargs(state))


def send_discriminator(state: TrainState, envs) -> None:
    if not state.recipe.all_in_one:
        envs.call("set_discriminator_state", {k: v.cpu() for k, v in state.discriminator.state_dict().items()})


def explorer_inputs(state: TrainState, obs: dict):
    recipe = state.recipe
    points, mask = explorer_batch(obs, recipe.max_points, width=recipe.max_points, recency=recipe.recency,
                                  counters=recipe.counters)
    return points.to(state.device), mask.to(state.device)


def validate(state: TrainState, episodes: int, steps: int, first: int = 0, **noise) -> dict:
    """The explorer as evaluation runs it (greedy, the recovery, `steps`-step episodes) on `episodes` validation
    seeds from the block's `first`, under the recipe's noise preset alone or with `noise` (``contact_prob``,
    ``localization_mean``) raised: success rate, mean #actions and the selection score."""
    path = export(state, state.out / "validate.pt")
    kwargs = {k: v for k, v in env_kwargs(state).items() if k not in ("noise", "noise_levels")}
    spec, _ = method_spec("tandem3d", state.recipe.noise, checkpoint=path, max_episode_steps=steps,
                          **{**kwargs, **noise})
    seeds = training_seeds("validation", state.recipe.seed, episodes, first=first)
    results, _ = run_episodes(spec, episodes, seeds[0], state.recipe.num_envs, progress=False,
                              backend=state.backend, address=state.address)
    state.played("validation", seeds)
    success = float(np.mean([r["success"] for r in results]))
    actions = float(np.mean([r["actions"] for r in results]))
    return dict(success_rate=success, actions_mean=actions, score=selection_score(success, actions))


# ---------------------------------------------------------------------- 4. DAgger
def dagger(state: TrainState) -> None:
    """The explorer runs recognition episodes; the contour expert (a function of the observation) labels every
    state it visits; the explorer learns all labels so far (half the batch) and the demonstrations (the
    other half, whose returns keep the critic learning); the discriminator learns the clouds collected."""
    cfg, recipe = state.recipe.dagger, state.recipe
    if cfg.rounds == 0 or state.done("dagger"):
        return
    clock = PhaseClock(state, "dagger")
    compute_threads(state, alone=False)
    ensure_returns(state)
    expert = ContourExplorer(tangent_steps=recipe.demonstrations.tangent_steps, back_off=recipe.demonstrations.back_off)
    batches = DiscriminatorBatches(state)
    set_lr(state.optimizer, 3e-4)
    set_lr(state.disc_optimizer, recipe.disc_learning_rate * 0.1)
    envs = recognition_envs(state, 2000)
    send_discriminator(state, envs)
    half = max(1, recipe.ppo.num_steps * recipe.num_envs // recipe.ppo.num_minibatches // 2)
    try:
        for round_ in range(int(state.resumed("dagger").get("round", 0)) + 1, cfg.rounds + 1):
            beta = cfg.beta * (1 - (round_ - 1) / max(1, cfg.rounds - 1))
            first = training_seeds("dagger", recipe.seed, 1, first=(round_ - 1) * 10_000)[0]
            obs, info = envs.reset(seed=[first + i for i in range(recipe.num_envs)])
            state.played("dagger", info["episode_seed"])
            object_ids = np.asarray(info["object_id"]).copy()
            episodes = []
            for _ in range(cfg.steps):
                points, mask = explorer_inputs(state, obs)
                with torch.no_grad():
                    logits, _ = state.explorer(points, mask)
                student = torch.distributions.Categorical(logits=logits).sample().cpu()
                labels = torch.tensor([expert.expert_action({k: v[i] for k, v in obs.items()})
                                       for i in range(recipe.num_envs)])
                if recipe.all_in_one:  # the teacher guesses the object once the discriminator is sure of it
                    clouds, cloud_mask = readings_batch(obs["readings"], obs["num_readings"], recipe.max_points)
                    _, _, confidence = state.discriminator.cpu().predict(clouds, cloud_mask)
                    state.discriminator.to(state.device)
                    sure = (confidence > recipe.threshold) & torch.as_tensor(np.asarray(obs["num_readings"]) > 0)
                    labels = torch.where(sure, 12 + torch.as_tensor(object_ids), labels)
                state.dagger.add(points.cpu(), mask.cpu(), labels)
                take = torch.where(torch.rand(recipe.num_envs, generator=state.generator) < beta, labels, student)
                obs, _, terminated, truncated, info = envs.step(take.numpy())
                book_step(state, obs, info, np.logical_or(terminated, truncated), episodes, "dagger")
                object_ids = np.asarray(info["object_id"]).copy()  # a finished env's entry is its next episode's
            clock.env_steps += cfg.steps * recipe.num_envs
            state.global_step += cfg.steps * recipe.num_envs
            compute_threads(state, alone=True)  # the workers wait while the networks learn
            bc_loss = value_loss = torch.tensor(float("nan"))
            for _ in range(cfg.bc_steps):
                points, mask, labels = state.dagger.sample(state.generator, half if state.demos else 2 * half)
                logits, _ = state.explorer(*(t.to(state.device) for t in trim(points, mask)))
                bc_loss = nn.functional.cross_entropy(logits, labels.to(state.device))
                value_loss = torch.zeros((), device=state.device)
                if state.demos:
                    demo_actor_loss, value_loss = demo_losses(state, half)
                    bc_loss = 0.5 * (bc_loss + demo_actor_loss)
                explorer_step(state, bc_loss + recipe.ppo.vf_coef * value_loss)
            stats = batches.buffer_steps(cfg.disc_updates)
            disc_loss, disc_accuracy = map(float, np.mean(stats, axis=0)) if stats else (float("nan"),) * 2
            send_discriminator(state, envs)
            compute_threads(state, alone=False)
            row = dict(phase="dagger", iteration=round_, wall_time=round(clock.elapsed(), 1), episodes=len(episodes),
                       **episode_stats(episodes), disc_accuracy=disc_accuracy, disc_loss=disc_loss,
                       policy_loss=float(bc_loss.detach()), value_loss=float(value_loss.detach()))
            state.log(**row)
            print(f"DAgger round {round_}/{cfg.rounds}: {len(episodes)} episodes, success {row['success_rate']:.2f}, "
                  f"length {row['episode_length']:.0f}, imitation loss {row['policy_loss']:.3f}, "
                  f"discriminator accuracy {disc_accuracy:.2f}")
            clock.save(round=round_)
    finally:
        envs.close()
    clock.finish()


# ---------------------------------------------------------------------- 5. trajectories
def record_in_chunks(state: TrainState, clock: PhaseClock, explorer_file, recorded: list, seeds: range, steps: int,
                     chunk: int, phase: str, label: str, save, **env) -> None:
    """Extend `recorded` with `steps`-move trajectories of `explorer_file` until it holds one per seed of
    `seeds`, `chunk` at a time: after each chunk its seeds are booked under `phase`, its env steps counted and
    `save()` called (a killed run loses at most one chunk)."""
    recipe = state.recipe
    while len(recorded) < len(seeds):
        first = len(recorded)
        count = min(chunk, len(seeds) - first)
        recorded += record_trajectories(explorer_file, count, steps, seeds[first], recipe.num_envs,
                                        recovery_after=recipe.recovery_after, backend=state.backend,
                                        address=state.address, **env)
        state.played(phase, seeds[first:first + count])
        clock.env_steps += count * steps
        state.global_step += count * steps
        save()
        print(f"{label}: {len(recorded)}/{len(seeds)} ({clock.elapsed():.0f} s)")


def trajectory_prefixes(state: TrainState, trajectories: list[dict] | None = None):
    """`main` for ``DiscriminatorBatches.batch``: n -> a batch of random prefixes of `trajectories` (default:
    the trajectories phase's)."""
    trajectories = state.trajectories if trajectories is None else trajectories
    prefixes = all_prefixes(trajectories)
    if len(prefixes) == 0:
        raise ValueError(f"the {len(trajectories)} trajectories hold no reading; record more or longer ones "
                         "(--trajectories.episodes / --final-trajectories.episodes, and their --*.steps)")
    return lambda n: prefix_batch(trajectories, prefixes[state.rng.integers(len(prefixes), size=n)],
                                  state.recipe.max_points, state.rng)


def trajectories(state: TrainState) -> None:
    """The explorer's own episodes as evaluation moves it (greedy, the recovery), nothing ending them; the
    discriminator is fine-tuned on every prefix of their clouds, scored as the stopper of held-out ones, and
    its weights finally moved back towards its start (WiSE-FT) by the share of `interpolation` that stops the
    held-out trajectories best."""
    cfg, recipe, path = state.recipe.trajectories, state.recipe, state.out / "trajectories.pt"
    if cfg.episodes == 0:
        return
    if state.done("trajectories"):
        state.trajectories, state.held_out = load_trajectories(path)
        return
    clock = PhaseClock(state, "trajectories")
    saved = state.resumed("trajectories")
    recorded, held = int(saved.get("recorded", 0)), int(saved.get("held", 0))
    if recorded or held:
        state.trajectories, state.held_out = load_trajectories(path)
        state.trajectories, state.held_out = state.trajectories[:recorded], state.held_out[:held]
    explorer_file = export(state, state.out / "trajectory_explorer.pt")

    def save():
        save_trajectories(path, state.trajectories, state.held_out)
        clock.save(recorded=len(state.trajectories), held=len(state.held_out))

    for kind, total, steps, phase in [("trajectories", cfg.episodes, cfg.steps, "trajectories"),
                                      ("held_out", cfg.val_episodes, cfg.val_steps, "held-out")]:
        record_in_chunks(state, clock, explorer_file, getattr(state, kind), training_seeds(phase, recipe.seed, total),
                         steps, cfg.chunk, phase, kind, save, **env_kwargs(state))
    compute_threads(state, alone=True)
    batches = DiscriminatorBatches(state, jitter=cfg.jitter)
    main = trajectory_prefixes(state)
    set_lr(state.disc_optimizer, cfg.learning_rate)
    if "start" not in state.extra:
        state.extra["start"] = {k: v.detach().clone().cpu() for k, v in state.discriminator.state_dict().items()}

    def scores():
        if not state.held_out:
            return {}
        score = stopping_summary(state.discriminator.cpu(), state.held_out, recipe.threshold, recipe.max_points)
        state.discriminator.to(state.device)
        return dict(episodes=score["episodes"], val_success_rate=score["success_rate"],
                    val_actions_mean=score["actions_mean"])

    losses = []
    for step in range(int(saved.get("step", 0)) + 1, cfg.disc_steps + 1):
        losses.append(batches.step(main))
        if step % cfg.eval_every == 0 or step == cfg.disc_steps:
            loss, accuracy = map(float, np.mean(losses, axis=0))
            losses = []
            row = dict(phase="trajectories", iteration=step, wall_time=round(clock.elapsed(), 1), disc_loss=loss,
                       disc_accuracy=accuracy, **scores())
            state.log(**row)
            print(f"discriminator fine-tuning {step}/{cfg.disc_steps}: loss {loss:.3f}, held out: success "
                  f"{row.get('val_success_rate', float('nan')):.3f}, #actions {row.get('val_actions_mean', float('nan')):.1f}")
            if step == cfg.disc_steps and tuple(cfg.interpolation) != (1.0,):  # before the save: a resume redoes neither
                interpolate(state, cfg.interpolation, scores, step, clock)
            clock.save(recorded=len(state.trajectories), held=len(state.held_out), step=step)
    clock.finish()


def scheduled_lr(learning_rate: float, schedule: str, step: int, steps: int) -> float:
    """The learning rate of fine-tuning step `step` of 1..`steps`: constant, or a cosine from `learning_rate` at
    step 1 down to 0 after the last."""
    if schedule == "constant":
        return float(learning_rate)
    if schedule == "cosine":
        return float(learning_rate * 0.5 * (1.0 + np.cos(np.pi * (step - 1) / steps)))
    raise ValueError(f"schedule={schedule!r}; expected one of {', '.join(SCHEDULES)}")


def fine_tune_steps(state: TrainState, clock: PhaseClock, batches: DiscriminatorBatches, main, steps: int,
                    every: int, at_end, learning_rate: float | None = None, schedule: str = "constant",
                    **progress) -> None:
    """The discriminator's steps of a fine-tuning phase (``clock.name``) from the saved one to `steps`, on
    `batches` filled by `main`: logged and saved (with `progress`) every `every` steps and at the last, where
    `at_end(step)` runs first (a resume redoes neither).  With `learning_rate`, each step's rate follows
    `schedule` (``scheduled_lr``; a resume goes on along it); without, the optimiser's rate stays."""
    losses = []
    for step in range(int(state.resumed(clock.name).get("step", 0)) + 1, steps + 1):
        if learning_rate is not None:
            set_lr(state.disc_optimizer, scheduled_lr(learning_rate, schedule, step, steps))
        losses.append(batches.step(main))
        if step % every == 0 or step == steps:
            loss, accuracy = map(float, np.mean(losses, axis=0))
            losses = []
            state.log(phase=clock.name, iteration=step, wall_time=round(clock.elapsed(), 1), disc_loss=loss,
                      disc_accuracy=accuracy, learning_rate=state.disc_optimizer.param_groups[0]["lr"])
            print(f"{clock.name.replace('_', ' ')} {step}/{steps}: loss {loss:.3f}, accuracy {accuracy:.3f}")
            if step == steps:
                at_end(step)
            clock.save(step=step, **progress)


def wise_mix(network: nn.Module, start: dict, tuned: dict, share: float) -> None:
    """WiSE-FT: set `network`'s weights to share x `tuned` + (1 - share) x `start` (state dicts)."""
    network.load_state_dict({k: share * v + (1.0 - share) * start[k].to(v.device) if v.is_floating_point() else v
                             for k, v in tuned.items()})


def wise_mixer(state: TrainState, start: dict):
    """`mix(share)`: WiSE-FT between `start` and the discriminator's weights as they are now (``wise_mix``)."""
    tuned = {k: v.detach().clone() for k, v in state.discriminator.state_dict().items()}
    return lambda share: wise_mix(state.discriminator, start, tuned, share)


def validate_shares(state: TrainState, mix, shares, step: int, clock: PhaseClock, phase: str, episodes: int,
                    steps: int, first: int = 0, localization: float | None = None) -> dict:
    """Each WiSE-FT share (``mix(share)``) validated on the same validation episodes, under the recipe's noise
    and, with `localization` (metres), again under that much localisation noise: {share: (plain, noisy or
    None)}, each row logged as `phase`-interpolated and `phase`-robustness."""
    rows = {}
    for share in sorted(set(shares)):
        mix(share)
        plain = validate(state, episodes, steps, first=first)
        noisy = None if localization is None else validate(state, episodes, steps, first=first,
                                                            localization_mean=localization)
        rows[share] = plain, noisy
        for name, row in ((f"{phase}-interpolated", plain), (f"{phase}-robustness", noisy)):
            if row is not None:
                state.log(phase=name, iteration=step, wall_time=round(clock.elapsed(), 1), interpolation=float(share),
                          val_success_rate=row["success_rate"], val_actions_mean=row["actions_mean"])
        print(f"WiSE-FT share {share:.2f}: validation success {plain['success_rate']:.3f}, #actions "
              f"{plain['actions_mean']:.1f}" + ("" if noisy is None else
              f"; with {1e3 * localization:g} mm localisation noise {noisy['success_rate']:.3f}, "
              f"#actions {noisy['actions_mean']:.1f}"))
    return rows


def interpolate(state: TrainState, shares, scores, step: int, clock: PhaseClock, start: dict | None = None,
                phase: str = "trajectories", scored_on: str = "held out") -> float:
    """WiSE-FT: the discriminator's weights set to share x fine-tuned + (1 - share) x `start` (default: the
    trajectories phase's), for the share whose score (#actions + FAILURE_COST x failure rate; `scores()`:
    the row of the weights as they are, on `scored_on`) is lowest; each share's row is logged under
    `phase`-interpolated."""
    mix = wise_mixer(state, state.extra["start"] if start is None else start)

    best = None
    for share in shares:
        mix(share)
        row = scores()
        state.log(phase=f"{phase}-interpolated", iteration=step, wall_time=round(clock.elapsed(), 1),
                  interpolation=float(share), **row)
        score = selection_score(row["val_success_rate"], row["val_actions_mean"]) if row else 0.0
        print(f"WiSE-FT share {share:.2f}: {scored_on}: success {row.get('val_success_rate', float('nan')):.3f}, "
              f"#actions {row.get('val_actions_mean', float('nan')):.1f}")
        if best is None or score < best[0]:
            best = (score, share)
    share = best[1]
    mix(share)
    state.extra["interpolation"] = float(share)
    print(f"WiSE-FT: share {share:.2f} kept")
    return float(share)
