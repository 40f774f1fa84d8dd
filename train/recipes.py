"""Training recipes: every phase's settings in one dataclass, and the presets ``tandem3d train --recipe`` runs.

A recipe runs its phases in this order, each skipped when its size is 0:

=================  ======================================================================================
demonstrations     episodes of a scripted explorer (the contour expert), no network in the loop
warm_start         the discriminator on the demonstrations' clouds and synthetic touches
behaviour_cloning  the explorer's actor on the demonstrations' moves, its critic on their returns
dagger             the explorer runs, the expert labels every state it visits, the explorer learns them
trajectories       the explorer's own uncut episodes; the discriminator is fine-tuned on their prefixes
(imitation)        the networks so far are exported as ``imitation.pt``: what PPO has to beat
ppo                PPO co-training on the paper's reward, the discriminator learning the explorer's clouds
final_trajectories PPO's explorer's own uncut episodes; the discriminator is fine-tuned on their prefixes and
                   moved back towards PPO's by validation (WiSE-FT)
noise_fine_tune    the discriminator fine-tuned on clouds displaced as localisation noise displaces readings
                   (robustness to the paper's noise sweep), moved back towards PPO's result by validation
=================  ======================================================================================

``low`` and ``high`` rebuild the shipped TANDEM3D checkpoints; ``smoke`` runs every phase at tiny sizes (CI);
``random-walk``, ``not-go-back``, ``info-gain``, ``edge-follower`` and ``all-in-one`` train Table I's learned
baselines (``--noise high`` for their high-noise checkpoints).
Override any field on the command line, e.g. ``tandem3d train --recipe low --ppo.total-timesteps 400000``.
"""
from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass, field
from typing import Literal, Optional

from tandem3d_ms.env.noise import check_noise_levels
from tandem3d_ms.env.seeds import check_run_seed


@dataclass
class Demonstrations:
    episodes: int = 0
    """scripted episodes (0: no demonstrations)"""
    steps: int = 150
    """moves per episode"""
    explorer: Literal["contour", "edge-follower", "touch-seeking", "random", "not-go-back", "info-gain"] = "contour"
    epsilon: float = 0.05
    """share of uniformly random moves (contour and edge-follower)"""
    tangent_steps: int = 1
    """the contour expert's steps along the surface between side readings (also its DAgger labels)"""
    back_off: bool = False
    """the contour expert backs off after every reading (False: only after one that came at once)"""
    chunk: int = 200
    """episodes recorded between saves (a killed run loses at most one chunk)"""
    initial_contact: bool = False
    """the explorer first goes down at the workspace centre to its first reading (``explorers.InitialContact``),
    as ``tandem3d table --initial-contact`` runs the baselines"""


@dataclass
class WarmStart:
    steps: int = 0
    """discriminator steps, the learning rate decaying (cosine) to a tenth"""
    learning_rate: float = 1e-3
    checkpoint_every: int = 500


@dataclass
class BehaviourCloning:
    steps: int = 0
    """explorer steps on demonstration (input, move) pairs; the critic on their returns"""
    batch: int = 128
    checkpoint_every: int = 500


@dataclass
class Dagger:
    rounds: int = 0
    steps: int = 256
    """rollout steps per env and round"""
    bc_steps: int = 300
    """explorer steps per round (half on the expert's labels, half on demonstrations)"""
    beta: float = 0.2
    """share of the expert's own moves executed in the first round, falling linearly to 0 in the last"""
    disc_updates: int = 64
    """discriminator steps per round, on the clouds the rollouts collected"""


@dataclass
class Trajectories:
    episodes: int = 0
    """trajectories of the explorer as evaluation moves it (greedy, with the recovery), nothing ending them"""
    steps: int = 100
    val_episodes: int = 0
    """held-out trajectories: the discriminator as their stopper is scored on them"""
    val_steps: int = 200
    disc_steps: int = 4000
    learning_rate: float = 1e-4
    interpolation: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75, 1.0)
    """the fine-tuned weights' share after the last step (WiSE-FT; 1: the fine-tuned weights alone, 0: the
    start's); of several, the one that stops the held-out trajectories best (#actions + 500 x failure rate)"""
    eval_every: int = 500
    chunk: int = 250
    """trajectories recorded between saves"""
    jitter: Optional[float] = None
    """the fine-tune's clouds are moved along the surface as ``--jitter`` moves them, by up to this (metres;
    None: ``--jitter``)"""


@dataclass
class PPO:
    total_timesteps: int = 0
    """env steps of co-training (0: no PPO)"""
    num_steps: int = 256
    """rollout steps per env and iteration"""
    learning_rate: float = 3e-5
    anneal_lr: bool = True
    gamma: float = 0.995
    """discount: with 0.995 an episode 4 steps shorter is worth 2 % more return"""
    gae_lambda: float = 0.95
    num_minibatches: int = 4
    update_epochs: int = 2
    clip_coef: float = 0.1
    clip_vloss: bool = True
    ent_coef: float = 0.003
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    target_kl: Optional[float] = 0.02
    """stop an iteration's epochs once approx_kl passes this (None: never)"""
    critic_warmup_iterations: int = 10
    """iterations at the start in which only the critic learns (the actor frozen)"""
    kl_coef: float = 1.0
    """weight of KL(start policy || policy) in the loss, falling linearly to `kl_coef_final`"""
    kl_coef_final: float = 0.05
    detach_critic: bool = True
    """the critic's gradients stop at the shared encoder, so value learning does not move the policy"""
    belief_critic: bool = False
    """the value also reads the discriminator's belief before each move (its confidence, whether its guess is
    right) through a small network of its own (``rollout.BeliefCritic``), learning at
    `belief_critic_learning_rate`; the actor does not read it (an asymmetric critic)"""
    belief_critic_learning_rate: float = 1e-3
    max_episode_steps: int = 200
    """training episodes are cut here (bootstrapped from the critic); validation runs the full 2,000"""
    temperature: float = 1.0
    """the start policy's logits are divided by this (its greedy moves unchanged): above 1 the sampled
    rollouts stray from an imitation policy's near-certain moves often enough for PPO to weigh them"""
    disc_updates: int = 4
    """discriminator steps per iteration, on the explorer's labelled clouds"""
    disc_learning_rate: float = 3e-5
    mask_rotations: bool = False
    """forbid the six rotation moves (the ablation of the explorer's rotations)"""
    bf16: bool = False
    """run the update's and the discriminator steps' networks under bfloat16 autocast (rollouts, validation and
    exports stay float32): 1.7x faster training steps where the CPU has AMX or on a GPU, at a logit error of
    about 0.01.  Off in the shipped recipes, which were trained in float32"""
    validate_every: int = 20
    """iterations between greedy validations (with the recovery, 2,000-step episodes, validation seeds)"""
    validation_episodes: int = 200
    """(0: no validation; the last networks are the result)"""
    validation_steps: int = 2000
    """the validation episodes' cap (evaluation's is 2,000)"""
    checkpoint_every: int = 2


SCHEDULES = ("constant", "cosine")
"""learning-rate schedules of a fine-tune's steps (``phases.scheduled_lr``)"""


@dataclass
class FinalTrajectories:
    episodes: int = 0
    """trajectories of PPO's best explorer (without PPO: the networks so far) as evaluation moves it (greedy,
    the recovery, the recipe's noise preset), nothing ending them (0: no such phase)"""
    steps: int = 100
    disc_steps: int = 4000
    """discriminator steps on batches of these trajectories' prefixes alone"""
    learning_rate: float = 1e-4
    schedule: str = "constant"
    """the learning rate over the steps: `learning_rate` throughout, or a cosine from it down to 0 at the last"""
    interpolation: tuple[float, ...] = (0.0, 0.5, 0.75, 1.0)
    """WiSE-FT shares tried (0: PPO's discriminator, 1: the fine-tuned one); kept is the one whose validation
    score (greedy, the recovery, validation seeds after PPO's: #actions + 500 x failure rate) is lowest"""
    validation_episodes: int = 500
    validation_steps: int = 2000
    localization_share: float = 0.0
    """share of the fine-tune's clouds displaced as localisation noise displaces readings, each cloud by a mean
    drawn up to `localization` (``noise.displace_readings``; 0: the clean prefixes alone)"""
    localization: float = 0.012
    """metres"""
    robustness_tolerance: Optional[float] = None
    """with it, each share is also validated under `validation_localization` of localisation noise, and a share
    whose success there falls more than this below share 0's is not kept (None: no such validation)"""
    validation_localization: float = 0.010
    """metres: the paper's sweep end"""
    chunk: int = 250
    """trajectories recorded between saves"""
    checkpoint_every: int = 500


@dataclass
class NoiseFineTune:
    steps: int = 0
    """discriminator steps after PPO (0: none), from PPO's best validated networks, on batches mixed as the
    trajectories phase mixes them, `share` of whose clouds are displaced as localisation noise of a mean drawn
    up to `localization` displaces readings (``noise.displace_readings``); the explorer is left as it is"""
    share: float = 0.5
    localization: float = 0.012
    """metres"""
    learning_rate: float = 3e-5
    interpolation: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75, 1.0)
    """WiSE-FT shares tried (0: PPO's discriminator, 1: the fine-tuned one).  Each is validated (greedy, the
    recovery, validation seeds) under the recipe's noise and with `validation_localization`; kept is the one
    with the highest success there among those whose score under the recipe's noise (#actions + 500 x
    failure rate) is at most `tolerance` above share 0's"""
    validation_localization: float = 0.010
    """the localisation noise (metres) of the robustness validation: the paper's sweep end"""
    tolerance: float = 0.05
    validation_episodes: int = 200
    validation_steps: int = 2000
    checkpoint_every: int = 250


@dataclass
class Recipe:
    """Every setting of a training run."""

    name: str = "custom"
    noise: Literal["none", "low", "high"] = "low"
    contact_prob: Optional[float] = None
    localization_mean: Optional[float] = None
    object_ids: tuple[str, ...] = ()
    """objects to train on (default: the YCB10 set)"""
    seed: int = 0
    """run seed in [0, 64): every phase plays episodes of its own seed block (``tandem3d_ms.env.seeds``)"""
    num_envs: int = 2
    """worker processes (one env each)"""
    threads: int = 1
    """torch threads of the main process (the workers take one core each)"""
    max_points: int = 64
    """most recent readings the networks read"""
    threshold: float = 0.98
    recency: bool = True
    counters: bool = True
    all_in_one: bool = False
    """train the paper's All-in-one baseline: 12 moves and one guess per object, a guess ending the episode"""
    disc_learning_rate: float = 1e-3
    disc_batch: int = 64
    disc_buffer: int = 4000
    synthetic_fraction: float = 0.25
    """share of synthetic touches in discriminator batches (warm start, DAgger, trajectories)"""
    demo_fraction: float = 0.25
    """share of demonstration clouds in discriminator batches after the warm start"""
    jitter: float = 0.0
    """discriminator clouds' readings are moved along the surface by a mean distance drawn up to this (metres),
    as localisation noise moves them"""
    noise_levels: Optional[tuple[float, float, float]] = None
    """(share, contact_prob, localization_mean): in that share of every phase's episodes one kind of noise is
    raised to a level drawn up to the given one (robustness to the paper's noise sweep; None: the preset's)"""
    recovery_after: int = 20
    """exports: steps without a new point before the recovery brings the finger back (0: none)"""
    recovery_unstick: bool = True
    recovery_new_point: bool = False
    """count the recovery's steps from the newest new point (a reading 1 cm from every earlier one) instead of
    the newest reading.  Off: the recovery's way back ends on the centre column's top, a spot already read,
    so no new point comes and the recovery starts again at once (measured: the shipped low-noise networks
    validate at 0.905 success with 304 actions with it, against about 0.99 and 40 without)"""
    demonstrations: Demonstrations = field(default_factory=Demonstrations)
    warm_start: WarmStart = field(default_factory=WarmStart)
    behaviour_cloning: BehaviourCloning = field(default_factory=BehaviourCloning)
    dagger: Dagger = field(default_factory=Dagger)
    trajectories: Trajectories = field(default_factory=Trajectories)
    ppo: PPO = field(default_factory=PPO)
    final_trajectories: FinalTrajectories = field(default_factory=FinalTrajectories)
    noise_fine_tune: NoiseFineTune = field(default_factory=NoiseFineTune)


def _paper_recipe(noise: str) -> Recipe:
    """Imitation of the sliding contour expert, a discriminator fine-tuned on the explorer's own episodes,
    then PPO on the paper's reward."""
    return Recipe(
        name=noise, noise=noise, noise_levels=(0.4, 0.024, 0.010),
        demonstrations=Demonstrations(episodes=3000, steps=150),
        warm_start=WarmStart(steps=12000),  # at 3,000 steps its held-out accuracy was still rising (0.81)
        behaviour_cloning=BehaviourCloning(steps=3000),
        dagger=Dagger(rounds=16, steps=1024, bc_steps=400),
        trajectories=Trajectories(episodes=2500, steps=100, val_episodes=300, disc_steps=6000),
        # the critic reads the discriminator's belief, which lets GAE lean on it (lambda 0.8) and the policy
        # learn at 1e-4 (docs/results.md, the fourth low run and the second high run)
        ppo=PPO(total_timesteps=250_000, belief_critic=True, gae_lambda=0.8, learning_rate=1e-4),
        # the discriminator's last fine-tune, a tenth of its clouds displaced; under low noise its share is
        # guarded under 10 mm of localisation noise, under high noise it has twice the episodes and steps and
        # its share is chosen on 1,500 validation episodes (docs/results.md, "low, the final phase with
        # displaced clouds" and "high: twice the final phase, its share chosen on 1,500 episodes")
        final_trajectories=FinalTrajectories(schedule="cosine", localization_share=0.1, **(
            dict(episodes=2500, disc_steps=12000, robustness_tolerance=0.02) if noise == "low" else
            dict(episodes=5000, disc_steps=20000, validation_episodes=1500))),
        # no noise_fine_tune: on validation episodes it traded low-noise #actions for 10 mm success about one
        # for one (docs/results.md); --noise-fine-tune.steps 2000 turns it on
    )


def _smoke() -> Recipe:
    return Recipe(
        name="smoke", noise="low", max_points=16, jitter=0.004, noise_levels=(0.5, 0.024, 0.010),
        demonstrations=Demonstrations(episodes=4, steps=40, chunk=2),
        warm_start=WarmStart(steps=4, checkpoint_every=2),
        behaviour_cloning=BehaviourCloning(steps=4, batch=16, checkpoint_every=2),
        dagger=Dagger(rounds=2, steps=8, bc_steps=2, disc_updates=2),
        trajectories=Trajectories(episodes=2, steps=30, val_episodes=2, val_steps=30, disc_steps=4, eval_every=2,
                                  chunk=1),
        ppo=PPO(total_timesteps=64, num_steps=8, max_episode_steps=30, disc_updates=1, critic_warmup_iterations=1,
                validate_every=2, validation_episodes=2, validation_steps=50, checkpoint_every=1, belief_critic=True),
        final_trajectories=FinalTrajectories(episodes=2, steps=30, disc_steps=2, schedule="cosine",
                                             interpolation=(0.0, 1.0), validation_episodes=2, validation_steps=50,
                                             localization_share=0.5, robustness_tolerance=0.5, chunk=1,
                                             checkpoint_every=1),
        noise_fine_tune=NoiseFineTune(steps=2, interpolation=(0.0, 1.0), validation_episodes=2, validation_steps=50,
                                      checkpoint_every=1),
    )


def _baseline(method: str) -> Recipe:
    """A Table I baseline's discriminator (its explorer is scripted): episodes of that explorer, then the
    discriminator learns their clouds.  Under ``--noise high`` for the high-noise checkpoint; Edge-follower's
    episodes have no contact noise (paper, "Edge-follower").  Not-go-back and Info-gain start with the
    initial contact of the paper's setup; Info-gain's moves read the discriminator, so its recipe starts
    from a trained one (``--init``)."""
    explorer = {"random-walk": "random"}.get(method, method)
    episodes, steps = {"edge-follower": (2000, 150), "info-gain": (200, 1000)}.get(method, (1000, 1000))
    return Recipe(
        name=method, noise="low", contact_prob=0.0 if method == "edge-follower" else None,
        demonstrations=Demonstrations(episodes=episodes, steps=steps, explorer=explorer,
                                      initial_contact=method in ("not-go-back", "info-gain")),
        warm_start=WarmStart(steps=6000),
    )


def _all_in_one() -> Recipe:
    """The paper's All-in-one: one network of 12 moves and 10 guesses, imitation as in the paper recipe
    (a guess is labelled once the warm-started teacher discriminator is sure), no trajectory phase."""
    paper = _paper_recipe("low")
    return dataclasses.replace(paper, name="all-in-one", all_in_one=True, noise_levels=None,
                               trajectories=Trajectories(), ppo=PPO(), final_trajectories=FinalTrajectories(),
                               noise_fine_tune=NoiseFineTune())


PRESETS = {"low": _paper_recipe("low"), "high": _paper_recipe("high"), "smoke": _smoke(),
           **{m: _baseline(m) for m in ("random-walk", "not-go-back", "info-gain", "edge-follower")},
           "all-in-one": _all_in_one()}


def preset(name: str) -> Recipe:
    if name not in PRESETS:
        raise ValueError(f"--recipe={name!r}; expected one of {sorted(PRESETS)}")
    return copy.deepcopy(PRESETS[name])  # its phases' settings too: a caller's changes stay its own


def to_dict(recipe: Recipe) -> dict:
    return dataclasses.asdict(recipe)


def check(recipe: Recipe) -> Recipe:
    """Refuse settings that cannot work, one line naming the value, before any work starts."""
    check_run_seed(recipe.seed)

    def positive(name, value, zero_ok=False):
        if isinstance(value, bool) or not isinstance(value, int) or value < (0 if zero_ok else 1):
            raise ValueError(f"--{name}={value!r}; expected {'0 or more' if zero_ok else 'a positive integer'}")

    def share(name, value):
        if not 0.0 <= value <= 1.0:
            raise ValueError(f"--{name}={value!r}; expected a share in [0, 1]")

    def metres(name, value, zero_ok=False):
        if not (0.0 <= value if zero_ok else 0.0 < value) or not value < 0.05:
            raise ValueError(f"--{name}={value!r}; expected metres in {'[' if zero_ok else '('}0, 0.05)")

    positive("num-envs", recipe.num_envs)
    positive("threads", recipe.threads)
    positive("max-points", recipe.max_points)
    positive("recovery-after", recipe.recovery_after, zero_ok=True)
    share("synthetic-fraction", recipe.synthetic_fraction)
    share("demo-fraction", recipe.demo_fraction)
    if recipe.synthetic_fraction + recipe.demo_fraction > 1.0:
        raise ValueError(f"--synthetic-fraction + --demo-fraction = {recipe.synthetic_fraction + recipe.demo_fraction}"
                         "; expected at most 1")
    if not 0.0 < recipe.threshold <= 1.0:
        raise ValueError(f"--threshold={recipe.threshold!r}; expected a confidence in (0, 1]")
    check_noise_levels(recipe.noise_levels)
    if recipe.jitter < 0:
        raise ValueError(f"--jitter={recipe.jitter!r}; expected metres >= 0")
    if recipe.trajectories.jitter is not None and recipe.trajectories.jitter < 0:
        raise ValueError(f"--trajectories.jitter={recipe.trajectories.jitter!r}; expected metres >= 0 or None")
    d, w, b, g, t, p, f, n = (recipe.demonstrations, recipe.warm_start, recipe.behaviour_cloning, recipe.dagger,
                              recipe.trajectories, recipe.ppo, recipe.final_trajectories, recipe.noise_fine_tune)
    for name, value in [("demonstrations.episodes", d.episodes), ("warm-start.steps", w.steps),
                        ("behaviour-cloning.steps", b.steps), ("dagger.rounds", g.rounds),
                        ("dagger.bc-steps", g.bc_steps), ("dagger.disc-updates", g.disc_updates),
                        ("trajectories.episodes", t.episodes), ("trajectories.val-episodes", t.val_episodes),
                        ("trajectories.disc-steps", t.disc_steps), ("ppo.total-timesteps", p.total_timesteps),
                        ("ppo.disc-updates", p.disc_updates), ("ppo.critic-warmup-iterations", p.critic_warmup_iterations),
                        ("ppo.validation-episodes", p.validation_episodes),
                        ("final-trajectories.episodes", f.episodes), ("noise-fine-tune.steps", n.steps)]:
        positive(name, value, zero_ok=True)
    for name, value in [("demonstrations.steps", d.steps), ("demonstrations.chunk", d.chunk),
                        ("demonstrations.tangent-steps", d.tangent_steps), ("warm-start.checkpoint-every",
                        w.checkpoint_every), ("behaviour-cloning.batch", b.batch), ("behaviour-cloning.checkpoint-every",
                        b.checkpoint_every), ("dagger.steps", g.steps), ("trajectories.steps", t.steps),
                        ("trajectories.val-steps", t.val_steps), ("trajectories.eval-every", t.eval_every),
                        ("trajectories.chunk", t.chunk), ("ppo.num-steps", p.num_steps),
                        ("ppo.num-minibatches", p.num_minibatches), ("ppo.update-epochs", p.update_epochs),
                        ("ppo.max-episode-steps", p.max_episode_steps), ("ppo.validate-every", p.validate_every), ("ppo.validation-steps", p.validation_steps),
                        ("ppo.checkpoint-every", p.checkpoint_every),
                        ("final-trajectories.steps", f.steps), ("final-trajectories.disc-steps", f.disc_steps),
                        ("final-trajectories.validation-episodes", f.validation_episodes),
                        ("final-trajectories.validation-steps", f.validation_steps),
                        ("final-trajectories.chunk", f.chunk),
                        ("final-trajectories.checkpoint-every", f.checkpoint_every),
                        ("noise-fine-tune.validation-episodes", n.validation_episodes),
                        ("noise-fine-tune.validation-steps", n.validation_steps),
                        ("noise-fine-tune.checkpoint-every", n.checkpoint_every)]:
        positive(name, value)
    share("dagger.beta", g.beta)
    share("noise-fine-tune.share", n.share)
    metres("noise-fine-tune.localization", n.localization)
    metres("noise-fine-tune.validation-localization", n.validation_localization, zero_ok=True)
    if not n.interpolation or 0.0 not in n.interpolation:
        raise ValueError(f"--noise-fine-tune.interpolation={n.interpolation}; expected shares in [0, 1] that "
                         "include 0 (PPO's discriminator, the baseline of the tolerance)")
    for value in n.interpolation:
        share("noise-fine-tune.interpolation", value)
    if n.tolerance < 0:
        raise ValueError(f"--noise-fine-tune.tolerance={n.tolerance!r}; expected a share >= 0")
    if n.steps and not t.episodes:
        raise ValueError(f"--noise-fine-tune.steps={n.steps} fine-tunes on the trajectories phase's trajectories; "
                         f"expected --trajectories.episodes > 0 (it is {t.episodes})")
    if not f.interpolation or 0.0 not in f.interpolation:
        raise ValueError(f"--final-trajectories.interpolation={f.interpolation}; expected shares in [0, 1] that "
                         "include 0 (PPO's discriminator: validation keeps it unless a share does better)")
    for value in f.interpolation:
        share("final-trajectories.interpolation", value)
    if not f.learning_rate > 0:
        raise ValueError(f"--final-trajectories.learning-rate={f.learning_rate!r}; expected a positive number")
    if f.schedule not in SCHEDULES:
        raise ValueError(f"--final-trajectories.schedule={f.schedule!r}; expected one of {', '.join(SCHEDULES)}")
    share("final-trajectories.localization-share", f.localization_share)
    metres("final-trajectories.localization", f.localization)
    if f.robustness_tolerance is not None and not 0.0 <= f.robustness_tolerance <= 1.0:
        raise ValueError(f"--final-trajectories.robustness-tolerance={f.robustness_tolerance!r}; expected a share "
                         "in [0, 1] or None")
    metres("final-trajectories.validation-localization", f.validation_localization)
    if not t.interpolation:
        raise ValueError("--trajectories.interpolation is empty; expected one or more shares in [0, 1]")
    for value in t.interpolation:
        share("trajectories.interpolation", value)
    if len(t.interpolation) > 1 and t.episodes and not t.val_episodes:
        raise ValueError(f"--trajectories.interpolation={t.interpolation} picks a share on held-out trajectories; "
                         "expected --trajectories.val-episodes > 0 or a single share")
    share("demonstrations.epsilon", d.epsilon)
    if (b.steps > 0 or recipe.demo_fraction > 0 and (w.steps or g.rounds)) and d.episodes < 1:
        raise ValueError(f"--behaviour-cloning.steps={b.steps} / --demo-fraction={recipe.demo_fraction} need "
                         f"demonstrations: --demonstrations.episodes={d.episodes!r}, expected a positive number")
    if g.rounds > 0 and not recipe.recency:
        raise ValueError(f"--dagger.rounds={g.rounds} needs --recency: the contour expert's moves depend on how "
                         "recent the newest reading is")
    if g.rounds > 0 and d.episodes > 0 and d.explorer != "contour":
        raise ValueError(f"--dagger.rounds={g.rounds} labels with the contour expert; --demonstrations.explorer="
                         f"{d.explorer!r} would teach another: expected 'contour'")
    if p.total_timesteps and p.total_timesteps < recipe.num_envs * p.num_steps:
        raise ValueError(f"--ppo.total-timesteps={p.total_timesteps}; expected 0 or at least one iteration "
                         f"(--num-envs x --ppo.num-steps = {recipe.num_envs * p.num_steps})")
    if not p.temperature > 0:
        raise ValueError(f"--ppo.temperature={p.temperature!r}; expected a positive number")
    if p.target_kl is not None and p.target_kl <= 0:
        raise ValueError(f"--ppo.target-kl={p.target_kl!r}; expected a positive KL or None")
    if (recipe.num_envs * p.num_steps) % p.num_minibatches:
        raise ValueError(f"--ppo.num-minibatches={p.num_minibatches}; expected a divisor of the batch "
                         f"({recipe.num_envs * p.num_steps})")
    return recipe
