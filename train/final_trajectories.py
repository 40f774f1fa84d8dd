"""A recipe's phase after PPO: the discriminator fine-tuned on the episodes of PPO's own explorer.

PPO changes where the explorer touches, so the clouds it collects are no longer those of the imitation
explorer the trajectories phase recorded.  This phase records trajectories of PPO's best validated explorer
as evaluation moves it (greedy, the recovery, the recipe's noise preset, no discriminator ending them),
fine-tunes the discriminator on their prefixes alone, and moves its weights back towards PPO's (WiSE-FT) by
the share of `interpolation` whose validation score (#actions + 500 x failure rate, greedy episodes on
validation seeds PPO's choice of its best networks did not play) is lowest.  Share 0, PPO's discriminator,
is always among them, so validation can only keep PPO's result or a better one; the explorer is left as it
is.  Measured on recorded episodes, a full fine-tune shortens episodes by about a tenth and costs success
under high noise, which the share chosen trades back (docs/results.md).
"""
from __future__ import annotations

from tandem3d_ms.env.seeds import training_seeds
from tandem3d_ms.train.phases import (DiscriminatorBatches, compute_threads, env_kwargs, export, fine_tune_steps,
                                      load_best, record_in_chunks, trajectory_prefixes, validate_shares, wise_mixer)
from tandem3d_ms.train.state import PhaseClock, TrainState
from tandem3d_ms.train.trajectories import load_trajectories, save_trajectories

FILE = "final_trajectories.pt"


def final_trajectories(state: TrainState) -> None:
    cfg, recipe, path = state.recipe.final_trajectories, state.recipe, state.out / FILE
    if cfg.episodes == 0 or state.done("final_trajectories"):
        return
    clock = PhaseClock(state, "final_trajectories")
    saved = state.resumed("final_trajectories")
    if "final_start" not in state.extra:  # PPO's result: its best validated networks, as export.pt holds them
        load_best(state)
        state.disc_optimizer.state.clear()  # Adam's moments start afresh at this phase's learning rate
        state.extra["final_start"] = {k: v.detach().clone().cpu() for k, v in state.discriminator.state_dict().items()}
    recorded = int(saved.get("recorded", 0))
    own = load_trajectories(path)[0][:recorded] if recorded else []
    explorer_file = export(state, state.out / "final_explorer.pt")
    # after the trajectories phase's own episodes in the same seed block
    seeds = training_seeds("trajectories", recipe.seed, cfg.episodes, first=recipe.trajectories.episodes)
    kwargs = {k: v for k, v in env_kwargs(state).items() if k != "noise_levels"}  # the noise evaluation plays

    def save():
        save_trajectories(path, own, [])
        clock.save(recorded=len(own))

    record_in_chunks(state, clock, explorer_file, own, seeds, cfg.steps, cfg.chunk, "trajectories",
                     "final trajectories", save, **kwargs)
    compute_threads(state, alone=True)
    batches = DiscriminatorBatches(state, demo_share=0.0, synthetic_share=0.0, jitter=0.0,
                                   localization=(cfg.localization_share, cfg.localization) if cfg.localization_share else None)
    fine_tune_steps(state, clock, batches, trajectory_prefixes(state, own), cfg.disc_steps, cfg.checkpoint_every,
                    lambda step: choose_share(state, step, clock), learning_rate=cfg.learning_rate,
                    schedule=cfg.schedule, recorded=len(own))
    clock.finish()


def choose_share(state: TrainState, step: int, clock: PhaseClock) -> float:
    """Set the discriminator to the WiSE-FT share with the lowest validation score (on validation seeds past the
    200 that chose best.pt; see the module's docstring) and log the kept one.  With `robustness_tolerance`,
    each share is also validated under `validation_localization` of localisation noise, and only the shares
    whose success there is at most that tolerance below share 0's may be kept (share 0 always may)."""
    cfg, recipe = state.recipe.final_trajectories, state.recipe
    mix = wise_mixer(state, state.extra["final_start"])
    guarded = cfg.robustness_tolerance is not None
    rows = validate_shares(state, mix, cfg.interpolation, step, clock, "final_trajectories", cfg.validation_episodes,
                           cfg.validation_steps, first=recipe.ppo.validation_episodes,
                           localization=cfg.validation_localization if guarded else None)
    floor = rows[0.0][1]["success_rate"] - cfg.robustness_tolerance if guarded else None
    allowed = [s for s, (_, noisy) in rows.items() if floor is None or noisy["success_rate"] >= floor - 1e-9]
    share = min(allowed, key=lambda s: (rows[s][0]["score"], s))  # ties: the smaller move
    mix(share)
    state.extra["interpolation"] = float(share)
    kept = rows[share][0]
    print(f"WiSE-FT: share {share:.2f} kept")
    state.log(phase="final_trajectories-kept", iteration=step, wall_time=round(clock.elapsed(), 1),
              interpolation=float(share), val_success_rate=kept["success_rate"], val_actions_mean=kept["actions_mean"])
    return float(share)
