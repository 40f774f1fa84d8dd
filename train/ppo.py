"""PPO co-training of the explorer and discriminator on the paper's reward (CleanRL's ppo.py structure).

Each iteration: ``num_envs`` worker processes each play ``num_steps`` moves of the recognition episode with
a copy of the explorer (``rollout.RolloutWorker``; each worker's discriminator ends an episode when its
confidence passes the threshold, reward 1); the explorer is updated by PPO on that rollout and the
discriminator on the labelled clouds the explorer collected (paper, Method C), and both networks' new
weights then go to the workers.  The discriminator's steps run in a thread of the main process while the
workers play the rollout (on the clouds collected up to the previous rollout), filling the cores a worker
leaves idle once it is done and the other is not; its new weights reach the workers after the rollout, as
before.

Starting from an imitation policy, three things keep PPO from undoing it before the critic knows anything:
the first ``critic_warmup_iterations`` train the critic alone; the loss holds a KL(start policy || policy)
term whose weight anneals from ``kl_coef`` to ``kl_coef_final``; an iteration's epochs stop once approx_kl
passes ``target_kl``.  The critic reads the encoder's features detached (``detach_critic``), so value
learning does not move the policy.  Truncated episodes are bootstrapped from the critic's value of their
last observation (as ManiSkill's ppo.py does).  With ``belief_critic`` the value adds a ``rollout.BeliefCritic``
of the discriminator's confidence and whether its guess is right, learning at its own rate: the actor reads
what it always read, the advantages become less noisy.  Every ``validate_every`` iterations the explorer is
validated as evaluation runs it (greedy, the recovery, 2,000-step episodes) on validation seeds, and the
best validated networks are kept in best.pt.  With ``bf16`` the update and the discriminator steps run
under bfloat16 autocast; the rollout's log-probabilities stay float32.
"""
from __future__ import annotations

import copy
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import torch

from tandem3d_ms.env.seeds import training_seeds
from tandem3d_ms.learner.models import trim
from tandem3d_ms.train.phases import (DiscriminatorBatches, compute_threads, episode_stats, export,
                                      recognition_envs, send_discriminator, set_lr, validate)
from tandem3d_ms.train.rollout import ROTATIONS, BeliefCritic, policy
from tandem3d_ms.train.state import PhaseClock, TrainState


def gae(rewards, values, dones, next_value, next_done, gamma, lam):
    """Generalised advantage estimation over a rollout (T, E); returns (advantages, returns).
    `dones[t]` marks that step t's observation began a new episode."""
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


def ppo_loss(new_logprob, old_logprob, advantages, new_value, returns, entropy, clip_coef, ent_coef, vf_coef,
             old_value=None):
    """Clipped PPO objective (CleanRL): (total, policy, value, entropy) losses; with `old_value` the value loss
    is clipped too."""
    ratio = (new_logprob - old_logprob).exp()
    policy = torch.max(-advantages * ratio, -advantages * ratio.clamp(1 - clip_coef, 1 + clip_coef)).mean()
    if old_value is None:
        value = 0.5 * ((new_value - returns) ** 2).mean()
    else:
        clipped = old_value + (new_value - old_value).clamp(-clip_coef, clip_coef)
        value = 0.5 * torch.max((new_value - returns) ** 2, (clipped - returns) ** 2).mean()
    entropy = entropy.mean()
    return policy - ent_coef * entropy + vf_coef * value, policy, value, entropy


def learner_precision(device: torch.device, bf16: bool):
    """bfloat16 autocast around the learner's networks (``PPO.bf16``); a context that does nothing when off."""
    return torch.autocast(device.type, torch.bfloat16, enabled=bf16)


def soften(explorer, temperature: float) -> None:
    """Divide the actor's logits by `temperature`: the same greedy moves, a softer policy to sample (above
    1, rollouts from a near-certain imitation policy stray often enough for PPO to weigh other moves)."""
    if temperature != 1.0:
        with torch.no_grad():
            explorer.actor[-1].weight.div_(temperature)
            explorer.actor[-1].bias.div_(temperature)


def ppo(state: TrainState) -> None:
    recipe, cfg = state.recipe, state.recipe.ppo
    if cfg.total_timesteps == 0 or state.done("ppo"):
        return
    clock = PhaseClock(state, "ppo")
    compute_threads(state, alone=False)
    saved = state.resumed("ppo")
    explorer, device, num_envs = state.explorer, state.device, recipe.num_envs
    batch_size = num_envs * cfg.num_steps
    minibatch = batch_size // cfg.num_minibatches
    iterations = cfg.total_timesteps // batch_size
    if "start_policy" not in state.extra:
        soften(explorer, cfg.temperature)
        state.extra["start_policy"] = {k: v.detach().clone().cpu() for k, v in explorer.state_dict().items()}
    start_policy = copy.deepcopy(explorer).eval()
    start_policy.load_state_dict(state.extra["start_policy"])
    for parameter in start_policy.parameters():
        parameter.requires_grad_(False)
    belief_critic = belief_optimizer = None
    if cfg.belief_critic:
        belief_critic = BeliefCritic().to(device)
        belief_optimizer = torch.optim.Adam(belief_critic.parameters(), lr=cfg.belief_critic_learning_rate)
        if "belief_critic" in state.extra:
            belief_critic.load_state_dict(state.extra["belief_critic"])
            belief_optimizer.load_state_dict(state.extra["belief_optimizer"])
    batches = DiscriminatorBatches(state, demo_share=0.0)
    set_lr(state.disc_optimizer, cfg.disc_learning_rate)
    best = dict(saved.get("best", {}))
    if not best and cfg.validation_episodes:  # the start, validated as iteration 0: PPO's result is kept only where it validates better
        best = dict(validate(state, cfg.validation_episodes, cfg.validation_steps), iteration=0)
        export(state, state.out / "best.pt", iteration=0)
        print(f"PPO start, validation: success {best['success_rate']:.3f}, #actions {best['actions_mean']:.1f}")

    envs = recognition_envs(state, cfg.max_episode_steps, rollout_workers=True)
    send_discriminator(state, envs)
    ppo_seeds = training_seeds("ppo", recipe.seed, 1)
    first = state.seeds["ppo"][1] + 1 if "ppo" in state.seeds else ppo_seeds[0]  # after every seed played so far
    _, info = envs.reset(seed=[first + i for i in range(num_envs)])
    state.played("ppo", info["episode_seed"])
    config = dict(num_actions=explorer.actor[-1].out_features, recency=explorer.recency, counters=explorer.counters)

    def discriminator_steps() -> list:
        with learner_precision(device, cfg.bf16):  # autocast is per thread
            return batches.buffer_steps(cfg.disc_updates)

    beside = ThreadPoolExecutor(max_workers=1)
    try:
        for iteration in range(int(saved.get("iteration", 0)) + 1, iterations + 1):
            start = time.perf_counter()
            progress = (iteration - 1) / max(1, iterations - 1)
            lr = cfg.learning_rate * (1.0 - progress if cfg.anneal_lr else 1.0)
            set_lr(state.optimizer, max(lr, cfg.learning_rate * 0.05))
            kl_coef = cfg.kl_coef + (cfg.kl_coef_final - cfg.kl_coef) * progress
            warmup = iteration <= cfg.critic_warmup_iterations
            clock_parts = dict.fromkeys(("env", "inference", "update", "discriminator", "validation"), 0.0)

            # -- rollout: every worker plays its num_steps moves with this explorer (``rollout.RolloutWorker``),
            # while this process's thread takes the discriminator's steps on the clouds collected so far
            envs.call("set_explorer", config, {k: v.detach().cpu() for k, v in explorer.state_dict().items()},
                      None if belief_critic is None else {k: v.cpu() for k, v in belief_critic.state_dict().items()})
            disc_stats = beside.submit(discriminator_steps)
            parts = envs.call("rollout", cfg.num_steps, iteration, recipe.max_points, cfg.gamma, cfg.mask_rotations)
            rollout_done = time.perf_counter()
            stats = disc_stats.result()
            clock_parts["discriminator"] = time.perf_counter() - rollout_done  # its wait after the rollout
            stacked = lambda key: torch.stack([part[key] for part in parts], 1).to(device)  # noqa: E731  (T, E, ...)
            points_buf, mask_buf, actions, logprobs, values, rewards, dones, beliefs = map(
                stacked, ("points", "mask", "actions", "logprobs", "values", "rewards", "dones", "beliefs"))
            next_value = torch.tensor([part["next_value"] for part in parts], device=device)
            next_done = torch.tensor([part["next_done"] for part in parts], device=device)
            episodes = [episode for part in parts for episode in part["episodes"]]
            state.played("ppo", [seed for part in parts for seed in part["started"]])
            clouds = sorted(((step, env, cloud, mask, label) for env, part in enumerate(parts)
                             for step, cloud, mask, label in part["clouds"]), key=lambda c: c[:2])  # in move order
            if clouds:
                state.buffer.add([c[2] for c in clouds], [c[3] for c in clouds], [c[4] for c in clouds])
            clock_parts["inference"] = float(np.mean([part["inference_s"] for part in parts]))
            clock_parts["env"] = rollout_done - start - clock_parts["inference"]
            clock.env_steps += batch_size
            state.global_step += batch_size

            # -- advantages (the workers wait from here to the next rollout: the main process takes every core)
            compute_threads(state, alone=True)
            t0 = time.perf_counter()
            advantages, returns = gae(rewards, values, dones, next_value, next_done, cfg.gamma, cfg.gae_lambda)
            flat = lambda x: x.reshape(batch_size, *x.shape[2:])  # noqa: E731
            b_points, b_mask, b_actions, b_beliefs = flat(points_buf), flat(mask_buf), flat(actions), flat(beliefs)
            b_logprobs, b_advantages, b_returns, b_values = flat(logprobs), flat(advantages), flat(returns), flat(values)

            # -- update (the start policy's log-probabilities, for the KL to it, once per batch)
            with torch.no_grad(), learner_precision(device, cfg.bf16):
                chunks = [trim(b_points[i:i + minibatch], b_mask[i:i + minibatch])
                          for i in range(0, batch_size, minibatch)]
                start_logits = [policy(start_policy, points, mask, True, cfg.mask_rotations)[0]
                                for points, mask in chunks]
                b_start_logp = torch.log_softmax(torch.cat(start_logits), -1)
            kls, clip_fractions, kls_to_start = [], [], []
            stop = False
            for _ in range(cfg.update_epochs):
                order = torch.randperm(batch_size, generator=state.generator).to(device)
                for begin in range(0, batch_size, minibatch):
                    index = order[begin:begin + minibatch]
                    width = int(b_mask[index].sum(1).max())
                    points, mask = b_points[index, :width], b_mask[index, :width]
                    with learner_precision(device, cfg.bf16):
                        logits, value = policy(explorer, points, mask, cfg.detach_critic, cfg.mask_rotations,
                                               belief_critic, b_beliefs[index])
                    dist = torch.distributions.Categorical(logits=logits)
                    new_logprob = dist.log_prob(b_actions[index])
                    with torch.no_grad():
                        log_ratio = new_logprob - b_logprobs[index]
                        kls.append(float(((log_ratio.exp() - 1) - log_ratio).mean()))
                        clip_fractions.append(float(((log_ratio.exp() - 1).abs() > cfg.clip_coef).float().mean()))
                    adv = b_advantages[index]
                    adv = (adv - adv.mean()) / (adv.std() + 1e-8)
                    loss, policy_loss, value_loss, entropy = ppo_loss(
                        new_logprob, b_logprobs[index], adv, value, b_returns[index], dist.entropy(), cfg.clip_coef,
                        cfg.ent_coef, cfg.vf_coef, b_values[index] if cfg.clip_vloss else None)
                    start_logp = b_start_logp[index]
                    kl_to_start = (start_logp.exp() * (start_logp - torch.log_softmax(logits, -1))).sum(-1).mean()
                    kls_to_start.append(float(kl_to_start.detach()))
                    if warmup:  # the critic alone
                        loss = cfg.vf_coef * value_loss
                    else:
                        loss = loss + kl_coef * kl_to_start
                    state.optimizer.zero_grad()
                    if belief_optimizer is not None:
                        belief_optimizer.zero_grad()
                    loss.backward()
                    torch.nn.utils.clip_grad_norm_(explorer.parameters(), cfg.max_grad_norm)
                    state.optimizer.step()
                    if belief_optimizer is not None:
                        torch.nn.utils.clip_grad_norm_(belief_critic.parameters(), cfg.max_grad_norm)
                        belief_optimizer.step()
                    if cfg.target_kl is not None and not warmup and kls[-1] > cfg.target_kl:
                        stop = True
                        break
                if stop:
                    break
            t1 = time.perf_counter()
            disc_loss, disc_accuracy = map(float, np.mean(stats, axis=0)) if stats else (float("nan"),) * 2
            send_discriminator(state, envs)
            compute_threads(state, alone=False)
            clock_parts["update"] += t1 - t0
            clock_parts["discriminator"] += time.perf_counter() - t1
            variance = float(b_returns.var())
            explained = float("nan") if variance == 0 else 1.0 - float((b_returns - b_values).var()) / variance
            row = dict(phase="ppo", iteration=iteration, wall_time=round(clock.elapsed(), 1),
                       steps_per_s=round(batch_size / (time.perf_counter() - start), 1), episodes=len(episodes),
                       **episode_stats(episodes), disc_accuracy=disc_accuracy, disc_loss=disc_loss,
                       policy_loss=float(policy_loss.detach()), value_loss=float(value_loss.detach()),
                       entropy=float(entropy.detach()), approx_kl=float(np.mean(kls)),
                       clip_fraction=float(np.mean(clip_fractions)), explained_variance=explained,
                       kl_to_start=float(np.mean(kls_to_start)), learning_rate=state.optimizer.param_groups[0]["lr"],
                       rotation_share=float((b_actions >= ROTATIONS.start).float().mean()))
            if cfg.validation_episodes and (iteration % cfg.validate_every == 0 or iteration == iterations):
                t0 = time.perf_counter()
                score = validate(state, cfg.validation_episodes, cfg.validation_steps)
                clock_parts["validation"] += time.perf_counter() - t0
                row.update(val_success_rate=score["success_rate"], val_actions_mean=score["actions_mean"])
                if not best or score["score"] < best["score"]:
                    best = dict(score, iteration=iteration)
                    export(state, state.out / "best.pt", iteration=iteration)
            row.update({f"time_{k}": round(v, 3) for k, v in clock_parts.items()})
            state.log(**row)
            print(f"PPO {iteration}/{iterations}{' (critic warm-up)' if warmup else ''}: {len(episodes)} episodes, "
                  f"success {row['success_rate']:.2f}, length {row['episode_length']:.1f}, approx_kl "
                  f"{row['approx_kl']:.4f}, KL to start {row['kl_to_start']:.4f}, explained variance {explained:.2f}, "
                  f"{row['steps_per_s']} steps/s" + (f"; validation success {row['val_success_rate']:.3f}, "
                                                     f"#actions {row['val_actions_mean']:.1f}" if "val_success_rate" in row else ""))
            if iteration % cfg.checkpoint_every == 0 or iteration == iterations:
                if belief_critic is not None:
                    state.extra["belief_critic"] = copy.deepcopy(belief_critic.state_dict())
                    state.extra["belief_optimizer"] = copy.deepcopy(belief_optimizer.state_dict())
                clock.save(iteration=iteration, best=best)
    finally:
        beside.shutdown()
        envs.close()
    state.extra["best"] = best
    clock.finish()
