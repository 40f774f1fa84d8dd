"""The last phase of a recipe: the discriminator made robust to the paper's noise sweep (its Fig. 4).

Localisation noise moves a reading along the finger and turns its normal with the finger's surface, so a
cloud under 10 mm of it no longer lies on the object; a discriminator that learned only clean clouds ends
such episodes sure and wrong.  After PPO (and the final trajectories phase, where it runs), the
discriminator learns from the trajectories phase's batches, a share of whose clouds are displaced as that
noise displaces readings (``noise.displace_readings``); the explorer is left as PPO made it.  Learning
noisy clouds makes the discriminator less sure of clean ones too, so its weights are then moved back
towards PPO's (WiSE-FT): of the shares tried, validation keeps the one most often right under the sweep's
end whose score under the recipe's own noise stays within `tolerance` of PPO's discriminator's.
"""
from __future__ import annotations

from tandem3d_ms.train.phases import (DiscriminatorBatches, compute_threads, fine_tune_steps, load_best,
                                      trajectory_prefixes, validate_shares, wise_mixer)
from tandem3d_ms.train.state import PhaseClock, TrainState


def noise_fine_tune(state: TrainState) -> None:
    cfg = state.recipe.noise_fine_tune
    if cfg.steps == 0 or state.done("noise_fine_tune"):
        return
    clock = PhaseClock(state, "noise_fine_tune")
    compute_threads(state, alone=True)
    if "noise_start" not in state.extra:
        if not state.done("final_trajectories"):  # else the networks that phase left
            load_best(state)  # PPO's result: its best validated networks, as export.pt holds them
        state.extra["noise_start"] = {k: v.detach().clone().cpu() for k, v in state.discriminator.state_dict().items()}
    batches = DiscriminatorBatches(state, localization=(cfg.share, cfg.localization))
    fine_tune_steps(state, clock, batches, trajectory_prefixes(state), cfg.steps, cfg.checkpoint_every,
                    lambda step: choose_share(state, step, clock), learning_rate=cfg.learning_rate)
    clock.finish()


def choose_share(state: TrainState, step: int, clock: PhaseClock) -> float:
    """Set the discriminator to the WiSE-FT share kept by validation (see the module's docstring)."""
    cfg = state.recipe.noise_fine_tune
    mix = wise_mixer(state, state.extra["noise_start"])

    rows = validate_shares(state, mix, cfg.interpolation, step, clock, "noise_fine_tune", cfg.validation_episodes,
                           cfg.validation_steps, localization=cfg.validation_localization)
    limit = rows[0.0][0]["score"] * (1.0 + cfg.tolerance)
    allowed = [share for share, (plain, _) in rows.items() if plain["score"] <= limit]  # share 0 always is
    share = max(allowed, key=lambda s: (rows[s][1]["success_rate"], -s))  # ties: the smaller move
    mix(share)
    state.extra["noise_interpolation"] = float(share)
    print(f"WiSE-FT: share {share:.2f} kept")
    return float(share)
