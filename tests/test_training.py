"""The trainer: one command runs a recipe's phases end to end, resumes after a kill, keeps training seeds
apart from evaluation's, refuses bad input and run folders it would overwrite; PPO's pieces."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

from conftest import requires_objects
from tandem3d_ms.env.seeds import BLOCK, EVAL_SEEDS, PHASES, TRAIN_SEEDS, check_eval_seeds, training_seeds
from tandem3d_ms.learner.checkpoint import load_checkpoint
from tandem3d_ms.train.recipes import PRESETS, check, preset, to_dict

TRAIN = [sys.executable, "-W", "ignore", "-m", "tandem3d_ms.cli", "train"]
PHASE_NAMES = ["demonstrations", "warm_start", "behaviour_cloning", "dagger", "trajectories", "ppo", "final_trajectories",
               "noise_fine_tune"]
# The seed block each recorded phase plays from (the trainer's own phase name -> ``seeds.PHASES`` block).
SEED_BLOCKS = {"demonstrations": "demonstrations", "dagger": "dagger", "ppo": "ppo", "trajectories": "trajectories",
               "held-out": "held-out", "validation": "validation"}

pytestmark = pytest.mark.slow


def _train(*args, check_rc=True, **kwargs):
    result = subprocess.run([*TRAIN, *map(str, args)], capture_output=True, text=True, **kwargs)
    if check_rc:
        assert result.returncode == 0, result.stderr[-3000:]
    return result


def _kill_once(out, sizes, phase: str, key: str):
    """Start a run in `out` and kill -9 its process group once state.pt is in `phase` with `key` >= 1."""
    process = subprocess.Popen([*TRAIN, *sizes, "--out", str(out)], stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + 600
    while time.time() < deadline:
        try:
            state = load_checkpoint(out / "state.pt", require=("phase", "progress"))
            if state["phase"] == phase and json.loads(state["progress"]).get(key, 0) >= 1:
                break
        except Exception:  # not written yet
            pass
        time.sleep(0.05)
    os.killpg(process.pid, signal.SIGKILL)
    process.wait()


def _same_networks(whole, killed) -> dict:
    """The export of `killed` (returned) holds the networks and the phases of `whole`'s."""
    a = torch.load(whole / "export.pt", weights_only=True)
    b = torch.load(killed / "export.pt", weights_only=True)
    for part in ("explorer", "discriminator"):
        for key in a[part]:
            assert torch.equal(a[part][key], b[part][key]), (part, key)
    assert [p["name"] for p in b["phases"]] == [p["name"] for p in a["phases"]]
    return b


# ---------------------------------------------------------------------- seeds
def test_training_seed_blocks_lie_in_the_training_half_and_never_overlap():
    blocks = [training_seeds(phase, run_seed, BLOCK) for phase in PHASES for run_seed in (0, 1, 63)]
    for block in blocks:
        assert block.start >= TRAIN_SEEDS.start and block.stop <= TRAIN_SEEDS.stop
    starts = sorted(b.start for b in blocks)
    assert all(later - earlier >= BLOCK for earlier, later in zip(starts, starts[1:]))
    with pytest.raises(ValueError, match="seed=64"):
        training_seeds("ppo", 64, 1)
    with pytest.raises(ValueError, match="at most"):
        training_seeds("ppo", 0, BLOCK + 1)
    check_eval_seeds(0, 1000)
    check_eval_seeds(EVAL_SEEDS.stop - 10, 10)
    with pytest.raises(ValueError, match="2\\^31"):
        check_eval_seeds(EVAL_SEEDS.stop - 10, 11)
    with pytest.raises(ValueError, match="--seed=-1"):
        check_eval_seeds(-1, 5)


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_every_phase_of_every_recipe_plays_training_seeds(name):
    """The episodes each phase of a preset will play, by its sizes: all in [2^31, 2^32), none shared."""
    recipe = preset(name)
    batch = recipe.num_envs * recipe.ppo.num_steps
    sizes = dict(demonstrations=recipe.demonstrations.episodes,
                 dagger=recipe.dagger.rounds * 10_000,  # each round's seeds start 10,000 after the last's
                 ppo=recipe.ppo.total_timesteps // batch * batch,  # at most one episode per step
                 trajectories=recipe.trajectories.episodes + recipe.final_trajectories.episodes,  # one after the other
                 **{"held-out": recipe.trajectories.val_episodes},
                 validation=max(recipe.ppo.validation_episodes, recipe.noise_fine_tune.validation_episodes,
                                recipe.ppo.validation_episodes + recipe.final_trajectories.validation_episodes))
    played = [training_seeds(phase, recipe.seed, count) for phase, count in sizes.items()]
    for seeds in played:
        assert seeds.start >= 2**31 and seeds.stop <= 2**32
    assert sum(len(s) for s in played) == len(set().union(*map(set, played)))


# ---------------------------------------------------------------------- the smoke recipe, end to end
@requires_objects
def test_the_smoke_recipe_runs_every_phase_and_its_export_evaluates(tmp_path):
    out = tmp_path / "smoke"
    _train("--recipe", "smoke", "--out", out, "--no-tensorboard", timeout=900)
    export = torch.load(out / "export.pt", map_location="cpu", weights_only=True)
    assert export["recipe"] == "smoke"
    assert [p["name"] for p in export["phases"]] == PHASE_NAMES
    steps = {p["name"]: p["env_steps"] for p in export["phases"]}
    recipe = preset("smoke")
    assert steps["demonstrations"] == recipe.demonstrations.episodes * recipe.demonstrations.steps
    assert steps["dagger"] == recipe.dagger.rounds * recipe.dagger.steps * recipe.num_envs
    assert steps["trajectories"] == (recipe.trajectories.episodes * recipe.trajectories.steps
                                     + recipe.trajectories.val_episodes * recipe.trajectories.val_steps)
    assert steps["ppo"] == recipe.ppo.total_timesteps
    assert steps["final_trajectories"] == recipe.final_trajectories.episodes * recipe.final_trajectories.steps
    assert all(p["wall_s"] > 0 for p in export["phases"])
    assert export["greedy"] and export["recovery_after"] == 20 and export["recovery_unstick"] and not export["recovery_new_point"]
    for name in ("imitation.pt", "best.pt", "progress.csv", "recipe.json"):
        assert (out / name).is_file(), name
    # Every episode any phase played had a seed of that phase's block, in the training half.
    state = load_checkpoint(out / "state.pt", require=("seeds",))
    seeds = json.loads(state["seeds"])
    assert set(seeds) == set(SEED_BLOCKS)
    for phase, (first, last, count) in seeds.items():
        block = training_seeds(SEED_BLOCKS[phase], recipe.seed, BLOCK)
        assert block.start <= first <= last < block.stop and count >= 1, phase
    # PPO logged what it should, and the progress file holds every phase's rows.
    rows = [row for row in json.loads(state["history"]) if row["phase"] == "ppo"]
    assert len(rows) == recipe.ppo.total_timesteps // (recipe.num_envs * recipe.ppo.num_steps)
    for key in ("approx_kl", "clip_fraction", "explained_variance", "entropy", "kl_to_start", "rotation_share"):
        assert all(key in row for row in rows), key
    assert sum("val_success_rate" in row for row in rows) == 2
    logged = (out / "progress.csv").read_text()
    assert all(f"\n{name}," in logged for name in ("warm_start", "behaviour_cloning", "dagger", "trajectories", "ppo",
                                                  "final_trajectories-robustness"))
    # export.pt is what eval loads.
    from tandem3d_ms.cli import Eval, run_eval

    summary = run_eval(Eval(checkpoint=out / "export.pt", episodes=2, num_envs=1, max_episode_steps=40))
    assert summary["episodes"] == 2
    # The folder holds a run: starting again without --resume or --overwrite is refused, in one line.
    again = _train("--recipe", "smoke", "--out", out, check_rc=False)
    assert again.returncode == 2 and "holds a run" in again.stderr and again.stderr.count("\n") == 1
    assert (out / "export.pt").stat().st_size > 0


@requires_objects
def test_a_run_killed_anywhere_before_ppo_resumes_to_the_same_networks(tmp_path):
    """kill -9 in the DAgger rounds, then --resume: the same networks as a run never killed."""
    sizes = ["--recipe", "smoke", "--no-tensorboard", "--dagger.rounds", "4", "--ppo.total-timesteps", "0",
             "--trajectories.episodes", "0", "--final-trajectories.episodes", "0", "--noise-fine-tune.steps", "0"]
    whole = tmp_path / "whole"
    _train(*sizes, "--out", whole, timeout=900)
    killed = tmp_path / "killed"
    _kill_once(killed, sizes, "dagger", "round")
    assert not (killed / "export.pt").exists()
    from tandem3d_ms.train.pipeline import begun_phases
    begun = begun_phases(killed)
    assert {"demonstrations", "dagger"} <= begun and not begun & {"trajectories", "ppo"}
    changed = _train(*sizes, "--dagger.rounds", "5", "--out", killed, "--resume", check_rc=False, timeout=120)
    assert changed.returncode == 2 and "dagger.rounds=4" in changed.stderr  # a begun phase keeps its settings
    _train(*sizes, "--out", killed, "--resume", timeout=900)
    b = _same_networks(whole, killed)
    rounds = [r["iteration"] for r in json.loads(b["history"]) if r["phase"] == "dagger"]
    assert rounds == [1, 2, 3, 4]


@requires_objects
def test_a_run_killed_in_the_final_trajectories_phase_resumes_to_the_same_networks(tmp_path):
    """kill -9 between two chunks of PPO's explorer's trajectories, then --resume: the phase goes on from
    the saved chunks, not from PPO's start again, and ends with the networks of a run never killed."""
    sizes = ["--recipe", "smoke", "--no-tensorboard", "--dagger.rounds", "1", "--trajectories.episodes", "0",
             "--noise-fine-tune.steps", "0", "--ppo.total-timesteps", "32", "--final-trajectories.episodes", "4",
             "--final-trajectories.disc-steps", "4"]
    whole = tmp_path / "whole"
    _train(*sizes, "--out", whole, timeout=900)
    killed = tmp_path / "killed"
    _kill_once(killed, sizes, "final_trajectories", "recorded")
    from tandem3d_ms.train.pipeline import begun_phases
    assert {"ppo", "final_trajectories"} <= begun_phases(killed)
    assert json.loads(load_checkpoint(killed / "state.pt")["progress"]).get("step", 0) < 4  # killed before its end
    _train(*sizes, "--out", killed, "--resume", timeout=900)
    b = _same_networks(whole, killed)
    assert [p["name"] for p in b["phases"]][-2:] == ["ppo", "final_trajectories"]
    kept = [r["interpolation"] for r in json.loads(b["history"]) if r["phase"] == "final_trajectories-kept"]
    assert len(kept) == 1


@requires_objects
def test_a_recipe_trains_and_evaluates_on_the_objects_it_is_given(tmp_path):
    """--object-ids: the discriminator names only those objects, and eval plays episodes on them alone."""
    out, ids = tmp_path / "two", ["005_tomato_soup_can", "025_mug"]
    _train("--recipe", "smoke", "--out", out, "--no-tensorboard", "--object-ids", *ids, "--dagger.rounds", "1",
           "--trajectories.episodes", "0", "--ppo.total-timesteps", "0", "--final-trajectories.episodes", "0", "--noise-fine-tune.steps", "0", timeout=900)
    export = torch.load(out / "export.pt", weights_only=True)
    assert export["object_ids"] == ids and export["discriminator"]["head.4.bias"].shape == (2,)
    from tandem3d_ms.cli import Eval, run_eval

    summary = run_eval(Eval(checkpoint=out / "export.pt", episodes=4, num_envs=1, max_episode_steps=30))
    assert summary["objects"] == ids and sum(row["episodes"] for row in summary["per_object"].values()) == 4


@requires_objects
def test_a_run_on_ray_trains_the_networks_of_a_run_on_worker_processes(tmp_path):
    """--backend ray: demonstrations and trajectories recorded as Ray tasks, DAgger and PPO rolled out in Ray
    actors, PPO validated in Ray tasks beside them; the networks and every validation come out as with
    worker processes."""
    pytest.importorskip("ray")
    sizes = ["--recipe", "smoke", "--no-tensorboard", "--dagger.rounds", "1", "--final-trajectories.episodes", "0", "--noise-fine-tune.steps", "0",
             "--ppo.total-timesteps", "32"]
    for backend in ("process", "ray"):
        _train(*sizes, "--backend", backend, "--out", tmp_path / backend, timeout=900)
    a = torch.load(tmp_path / "process" / "export.pt", weights_only=True)
    b = torch.load(tmp_path / "ray" / "export.pt", weights_only=True)
    for part in ("explorer", "discriminator"):
        for key in a[part]:
            assert torch.equal(a[part][key], b[part][key]), (part, key)
    rows = [[r for r in json.loads(load_checkpoint(tmp_path / backend / "state.pt")["history"]) if r["phase"] == "ppo"]
            for backend in ("process", "ray")]
    assert len(rows[0]) == 2 and "val_success_rate" in rows[0][-1]
    for key in ("episodes", "val_success_rate", "val_actions_mean", "policy_loss", "disc_loss"):
        assert json.dumps([r.get(key) for r in rows[0]]) == json.dumps([r.get(key) for r in rows[1]]), key


# ---------------------------------------------------------------------- refusals
def test_bad_settings_are_refused_in_one_line_before_any_work(tmp_path):
    for args, says in [(["--recipe", "nope"], "--recipe='nope'"), (["--seed", "64"], "seed=64"),
                       (["--ppo.total-timesteps", "-5"], "--ppo.total-timesteps=-5"),
                       (["--dagger.beta", "1.5"], "--dagger.beta=1.5"),
                       (["--ppo.temperature", "0"], "--ppo.temperature=0.0"),
                       (["--synthetic-fraction", "0.8", "--demo-fraction", "0.5"], "at most 1"),
                       (["--noise-fine-tune.share", "2"], "--noise-fine-tune.share=2.0"),
                       (["--trajectories.episodes", "0"], "--noise-fine-tune.steps=2"),
                       (["--final-trajectories.interpolation", "0.5", "1.0"], "include 0"),
                       (["--final-trajectories.disc-steps", "0"], "--final-trajectories.disc-steps=0"),
                       (["--final-trajectories.schedule", "linear"], "--final-trajectories.schedule='linear'"),
                       (["--final-trajectories.localization-share", "1.5"],
                        "--final-trajectories.localization-share=1.5"),
                       (["--final-trajectories.robustness-tolerance", "-0.1"],
                        "--final-trajectories.robustness-tolerance=-0.1"),
                       (["--init", str(tmp_path / "missing.pt")], "does not exist"),
                       (["--address", "auto"], "--address auto needs --backend ray")]:
        result = _train("--recipe", "smoke", "--out", tmp_path / "run", *args, check_rc=False, timeout=120)
        assert result.returncode == 2, (args, result.stderr[-500:])
        assert says in result.stderr and result.stderr.strip().count("\n") == 0, (args, result.stderr)
    assert not (tmp_path / "run").exists()  # nothing was started
    resume = _train("--recipe", "smoke", "--out", tmp_path / "empty", "--resume", check_rc=False, timeout=120)
    assert resume.returncode == 2 and "holds no run to resume" in resume.stderr


@pytest.mark.parametrize("phase, field, value, says", [
    ("final_trajectories", "localization", 0.0, "--final-trajectories.localization=0.0; expected metres in (0, 0.05)"),
    ("final_trajectories", "validation_localization", 0.0,
     "--final-trajectories.validation-localization=0.0; expected metres in (0, 0.05)"),
    ("noise_fine_tune", "localization", 0.05, "--noise-fine-tune.localization=0.05; expected metres in (0, 0.05)"),
    ("noise_fine_tune", "validation_localization", -0.001,
     "--noise-fine-tune.validation-localization=-0.001; expected metres in [0, 0.05)"),
    ("noise_fine_tune", "validation_localization", float("nan"), "expected metres in [0, 0.05)")])
def test_distances_outside_their_range_are_refused(phase, field, value, says):
    recipe = preset("smoke")
    setattr(getattr(recipe, phase), field, value)
    with pytest.raises(ValueError) as refused:
        check(recipe)
    assert says in str(refused.value)


def test_the_noise_fine_tune_may_validate_without_localisation_noise():
    recipe = preset("smoke")
    recipe.noise_fine_tune.validation_localization = 0.0
    assert check(recipe) is recipe


def test_a_resumed_run_must_have_its_recipe(tmp_path):
    from tandem3d_ms.train.pipeline import RunFolderError, check_run_folder
    from tandem3d_ms.train.recipes import to_dict

    recipe = preset("smoke")
    (tmp_path / "recipe.json").write_text(json.dumps(to_dict(recipe)))
    check_run_folder(tmp_path, recipe, resume=True, overwrite=False)
    import dataclasses

    longer = dataclasses.replace(recipe, ppo=dataclasses.replace(recipe.ppo, total_timesteps=10_000))
    check_run_folder(tmp_path, longer, resume=True, overwrite=False)  # training on for longer is fine
    more_rounds = dataclasses.replace(recipe, dagger=dataclasses.replace(recipe.dagger, rounds=7))
    check_run_folder(tmp_path, more_rounds, resume=True, overwrite=False)  # no phase begun: all may change
    other = dataclasses.replace(recipe, noise="high")
    with pytest.raises(RunFolderError, match="noise='low'"):
        check_run_folder(tmp_path, other, resume=True, overwrite=False)
    with pytest.raises(RunFolderError, match="holds a run"):
        check_run_folder(tmp_path, recipe, resume=False, overwrite=False)
    # a run from before a setting existed ran as its default: it resumes at the default, not otherwise
    older = {k: v for k, v in to_dict(recipe).items() if k != "all_in_one"}
    (tmp_path / "recipe.json").write_text(json.dumps(older))
    check_run_folder(tmp_path, recipe, resume=True, overwrite=False)
    with pytest.raises(RunFolderError, match="all_in_one=False, not True"):
        check_run_folder(tmp_path, dataclasses.replace(recipe, all_in_one=True), resume=True, overwrite=False)


def test_a_resumed_run_keeps_the_settings_of_the_phases_before_the_one_it_is_in(tmp_path):
    """A run that skipped its first phases (set to 0, starting from --init) and is in PPO cannot be resumed
    with them switched on: they would run again before PPO goes on, over PPO's networks."""
    import dataclasses

    from tandem3d_ms.learner.checkpoint import save_checkpoint
    from tandem3d_ms.train.pipeline import RunFolderError, check_run_folder
    from tandem3d_ms.train.recipes import to_dict

    smoke = preset("smoke")
    skipped = dataclasses.replace(smoke, demonstrations=dataclasses.replace(smoke.demonstrations, episodes=0),
                                  warm_start=dataclasses.replace(smoke.warm_start, steps=0))
    (tmp_path / "recipe.json").write_text(json.dumps(to_dict(skipped)))
    save_checkpoint(tmp_path / "state.pt", dict(phases=json.dumps([dict(name="init", env_steps=0, wall_s=0.0)]),
                                                phase="ppo", progress=json.dumps(dict(iteration=3))))
    with pytest.raises(RunFolderError, match="demonstrations.episodes=0, not 4"):
        check_run_folder(tmp_path, smoke, resume=True, overwrite=False)
    check_run_folder(tmp_path, skipped, resume=True, overwrite=False)
    later = dataclasses.replace(skipped, noise_fine_tune=dataclasses.replace(skipped.noise_fine_tune, steps=5))
    check_run_folder(tmp_path, later, resume=True, overwrite=False)  # the phase after PPO has not run yet
    final = dataclasses.replace(skipped, final_trajectories=dataclasses.replace(skipped.final_trajectories,
                                                                                 episodes=2500))
    check_run_folder(tmp_path, final, resume=True, overwrite=False)  # nor has the final trajectories phase


def test_a_run_started_from_another_runs_networks_keeps_that_runs_record(tmp_path):
    """With --init the export's ``lineage`` holds the record of the runs that made its start, earliest first
    (recipe, settings, phases), and a resumed run keeps it: a checkpoint made in two runs still says which
    recipes and phases made it."""
    import dataclasses

    from tandem3d_ms.learner.checkpoint import save_checkpoint
    from tandem3d_ms.train.pipeline import run
    from tandem3d_ms.train.state import TrainState

    smoke, replace = preset("smoke"), dataclasses.replace
    nothing = replace(smoke, demonstrations=replace(smoke.demonstrations, episodes=0),
                      warm_start=replace(smoke.warm_start, steps=0),
                      behaviour_cloning=replace(smoke.behaviour_cloning, steps=0),
                      dagger=replace(smoke.dagger, rounds=0),
                      trajectories=replace(smoke.trajectories, episodes=0, val_episodes=0),
                      ppo=replace(smoke.ppo, total_timesteps=0),
                      final_trajectories=replace(smoke.final_trajectories, episodes=0),
                      noise_fine_tune=replace(smoke.noise_fine_tune, steps=0))
    start = torch.load(run(nothing, tmp_path / "first", tensorboard=False), weights_only=True)
    earlier = [dict(name="demonstrations", env_steps=5, wall_s=1.5)]
    start.update(recipe="low", phases=earlier, explorer={k: v + 1 for k, v in start["explorer"].items()})
    save_checkpoint(tmp_path / "start.pt", {k: v for k, v in start.items() if k not in ("format", "version")})
    second = run(nothing, tmp_path / "second", init=tmp_path / "start.pt", tensorboard=False)
    third = torch.load(run(nothing, tmp_path / "third", init=second, tensorboard=False), weights_only=True)
    assert [r["recipe"] for r in third["lineage"]] == ["low", "smoke"]
    assert third["lineage"][0]["phases"] == earlier and third["lineage"][1]["phases"] == []
    assert json.loads(third["lineage"][1]["recipe_settings"])["ppo"]["total_timesteps"] == 0
    assert third["lineage"][0]["recipe_settings"] == start["recipe_settings"]
    assert all(torch.equal(third["explorer"][k], v) for k, v in start["explorer"].items())
    resumed = TrainState(nothing, tmp_path / "third", tensorboard=False)
    resumed.load()
    assert resumed.lineage == third["lineage"]
    assert torch.load(tmp_path / "first" / "export.pt", weights_only=True)["lineage"] == []


def test_every_shipped_learned_checkpoint_has_a_recipe():
    """Each method with weights is rebuilt by a preset that trains what the method runs: a baseline's
    discriminator on its own scripted explorer's episodes, All-in-one as one network, TANDEM3D (and PPO-ICP,
    its explorer) by low / high."""
    from tandem3d_ms.experiments.methods import METHODS

    for method in METHODS.values():
        if method.weights in ("tandem3d", "ppo-icp"):
            assert {"low", "high"} <= PRESETS.keys() and not PRESETS["low"].all_in_one
        elif method.weights is not None:
            recipe = PRESETS[method.weights]
            assert recipe.all_in_one == (method.discriminator == "none"), method.name
            if method.explorer != "network":
                assert recipe.demonstrations.explorer == method.explorer, method.name
                assert recipe.warm_start.steps > 0 and recipe.ppo.total_timesteps == 0, method.name


@pytest.mark.parametrize("noise", ["low", "high"])
def test_the_shipped_tandem3d_checkpoints_are_their_recipes_exports(noise):
    """tandem3d_<noise>.pt is `tandem3d train --recipe <noise>`'s export: its metadata names the recipe, every
    phase ran (PPO for at least 200,000 env steps), and each setting it was trained with is the preset's
    today (a phase or setting added since, absent from its record, apart: it ran as its default), so the
    README's command rebuilds it.  Where it was made in two runs of the recipe, the second starting from the
    first's export (``--init``, its earlier phases set to 0), the two runs' phases are the recipe's in order
    and each phase ran with the preset's settings in the run that ran it."""
    from tandem3d_ms.experiments.methods import checkpoint_path
    from tandem3d_ms.train.pipeline import _flat

    shipped = torch.load(checkpoint_path("tandem3d", noise), weights_only=True, map_location="cpu")
    runs = [*shipped.get("lineage", []), shipped]
    phases = [p for r in runs for p in r["phases"]]
    assert [p["name"] for p in phases] == PHASE_NAMES[:len(phases)]
    steps = {p["name"]: p["env_steps"] for p in phases}
    assert steps["ppo"] >= 200_000 and all(p["wall_s"] > 0 for p in phases)
    today = _flat(json.loads(json.dumps(to_dict(preset(noise)))))
    for r in runs:
        assert r["recipe"] == noise
        ran = {p["name"] for p in r["phases"]}
        trained = {k: v for k, v in _flat(json.loads(r["recipe_settings"])).items()
                   if k.split(".")[0] not in PHASE_NAMES or k.split(".")[0] in ran}
        assert {k: v for k, v in today.items() if k in trained} == trained


@pytest.mark.parametrize("noise", ["low", "high"])
def test_ppo_icp_moves_as_the_shipped_tandem3d_explorer_moves(noise):
    """PPO-ICP's checkpoint holds the shipped TANDEM3D explorer and moves it as TANDEM3D's does (ICP reads
    no discriminator), so its Table I cell is the explorer of the TANDEM3D row."""
    from tandem3d_ms.experiments.methods import checkpoint_path

    tandem, icp = (torch.load(checkpoint_path(m, noise), weights_only=True, map_location="cpu")
                   for m in ("tandem3d", "ppo-icp"))
    assert tandem["explorer"].keys() == icp["explorer"].keys()
    assert all(torch.equal(tandem["explorer"][k], icp["explorer"][k]) for k in tandem["explorer"])
    for key in ("noise", "max_points", "explorer_recency", "explorer_counters", "num_actions", "greedy",
                "recovery_after", "recovery_unstick", "recovery_new_point"):
        assert tandem.get(key) == icp.get(key), key


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_presets_pass_their_own_checks(name):
    assert check(preset(name)).name == name


# ---------------------------------------------------------------------- PPO's pieces
def test_the_dagger_buffer_keeps_every_state_in_order_across_growth_and_a_save():
    from tandem3d_ms.train.state import DaggerBuffer

    buffer, rows = DaggerBuffer(width=5, features=3), []
    for step in range(700):  # past the first capacity (1,024 states), two at a time
        points = torch.full((2, 5, 3), float(step))
        buffer.add(points, torch.ones(2, 5, dtype=torch.bool), [step % 12, (step + 1) % 12])
        rows += [step, step]
    assert buffer.size == 1400 and torch.equal(buffer.points[:, 0, 0], torch.tensor(rows, dtype=torch.float32))
    assert buffer.actions[-2:].tolist() == [699 % 12, 700 % 12]
    again = DaggerBuffer(width=5, features=3)
    again.load(buffer.state())
    a, b = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    for x, y in zip(buffer.sample(a, 64), again.sample(b, 64)):
        assert torch.equal(x, y)
    assert buffer.state()["points"].shape == (1400, 5, 3)  # saved without the spare storage


def test_a_softened_start_policy_keeps_its_greedy_moves_and_samples_more_widely():
    from tandem3d_ms.learner.models import Explorer
    from tandem3d_ms.train.ppo import soften
    from tandem3d_ms.train.rollout import policy

    torch.manual_seed(0)
    explorer = Explorer(num_actions=12, recency=True)
    with torch.no_grad():
        explorer.actor[-1].weight.mul_(300.0)  # near-certain, as behaviour cloning leaves it
    points, mask = torch.randn(8, 17, explorer.channels), torch.ones(8, 17, dtype=torch.bool)
    before = policy(explorer, points, mask, True, False)[0]
    soften(explorer, 3.0)
    after = policy(explorer, points, mask, True, False)[0]
    entropy = lambda logits: torch.distributions.Categorical(logits=logits).entropy()  # noqa: E731
    assert torch.equal(before.argmax(-1), after.argmax(-1))
    assert (entropy(after) > entropy(before)).all()


def test_bf16_runs_the_learners_networks_in_bfloat16_and_hands_back_float32():
    """``--ppo.bf16``: inside `learner_precision` the encoder's layers compute in bfloat16 (the logits move by
    about 1e-2), yet the policy's logits and values come back float32, and without it nothing changes."""
    from tandem3d_ms.learner.models import Explorer
    from tandem3d_ms.train.ppo import learner_precision
    from tandem3d_ms.train.rollout import policy

    torch.manual_seed(0)
    explorer = Explorer(recency=True, counters=True)
    points, mask = torch.randn(6, 21, explorer.channels) * 0.05, torch.ones(6, 21, dtype=torch.bool)
    reference = policy(explorer, points, mask, True, False)
    with learner_precision(torch.device("cpu"), False):
        off = policy(explorer, points, mask, True, False)
    with learner_precision(torch.device("cpu"), True):
        on = policy(explorer, points, mask, True, False)
        encoded = explorer.encoder(points[..., :explorer.point_channels], mask)
    assert encoded.dtype == torch.bfloat16
    for a, b, c in zip(reference, off, on):
        assert torch.equal(a, b) and c.dtype == torch.float32
        assert not torch.equal(a, c) and torch.allclose(a, c, atol=0.1)


def test_the_critic_can_be_kept_from_moving_the_policy():
    from tandem3d_ms.learner.models import Explorer
    from tandem3d_ms.train.rollout import policy

    explorer = Explorer(recency=True, counters=True)
    points = torch.randn(4, 9, explorer.channels)
    mask = torch.ones(4, 9, dtype=torch.bool)
    _, value = policy(explorer, points, mask, detach_critic=True, mask_rotations=False)
    value.sum().backward()
    assert all(p.grad is None or not p.grad.any() for p in explorer.encoder.parameters())
    assert all(p.grad is None or not p.grad.any() for p in explorer.actor.parameters())
    explorer.zero_grad()
    _, value = policy(explorer, points, mask, detach_critic=False, mask_rotations=False)
    value.sum().backward()
    assert any(p.grad is not None and p.grad.any() for p in explorer.encoder.parameters())
    logits, _ = policy(explorer, points, mask, detach_critic=True, mask_rotations=True)
    probs = logits.softmax(-1)
    assert probs[:, 6:].max() < 1e-6 and torch.allclose(probs[:, :6].sum(-1), torch.ones(4))


def test_the_recovery_can_count_from_the_newest_new_point():
    """Pressing one spot again and again gives readings but no new point: with new_point the recovery
    starts `lost_after` steps after the last new point; without it, it waits for a step without a reading."""
    from tandem3d_ms.baselines.explorers import START_HEIGHT, UP, newest_point_step, recovery_action

    readings = np.zeros((8, 6), np.float32)
    readings[:, 3:] = [1.0, 0.0, 0.0]  # a side
    readings[0, :3] = [0.05, 0.0, 0.10]
    readings[1:, :3] = [0.0, 0.0, 0.10]  # the second reading 5 cm from the first, the rest on its spot
    readings[2:, 0] += 0.0005
    obs = dict(num_readings=np.array(8), readings=readings, reading_steps=np.arange(1, 9) * 3,  # steps 3 .. 24
               steps=np.array(25), tip_pos=np.array([0.05, 0.0, START_HEIGHT - 0.1]), tip_axis=np.array([0, 0, 1.0]))
    assert newest_point_step(obs, 0.01) == 6
    assert recovery_action(obs, 20) is None and recovery_action(obs, 20, new_point=True) is None  # 19 steps
    obs["steps"] = np.array(26)  # 20 steps since the last new point, 2 since the last reading
    assert recovery_action(obs, 20, new_point=True) == UP
    assert recovery_action(obs, 20) is None
    readings[7, 0] = -0.05  # the newest reading is a new point after all
    assert newest_point_step(obs, 0.01) == 24 and recovery_action(obs, 20, new_point=True) is None


def test_truncated_episodes_are_bootstrapped_and_terminated_ones_are_not():
    """GAE on a rollout where env 0's episode is cut (its reward holds gamma * V(final obs), as the trainer
    adds) and env 1's terminates: the cut one's advantage sees the value beyond the cut."""
    from tandem3d_ms.train.ppo import gae

    gamma = 0.9
    rewards = torch.tensor([[0.0, 0.0], [gamma * 2.0, 1.0]])  # step 1: env 0 cut (V(final) = 2), env 1 ends
    values = torch.tensor([[1.0, 1.0], [1.5, 0.5]])
    dones = torch.zeros(2, 2)
    advantages, returns = gae(rewards, values, dones, torch.tensor([7.0, 7.0]), torch.tensor([1.0, 1.0]), gamma, 1.0)
    assert returns[1].tolist() == pytest.approx([1.8, 1.0])
    assert returns[0].tolist() == pytest.approx([gamma * 1.8, gamma * 1.0])


def test_wise_ft_keeps_the_share_that_stops_the_held_out_trajectories_best():
    """Of the recipe's WiSE-FT shares, the discriminator ends at the one whose held-out score is lowest, each
    share's score logged; a recipe cannot ask for a choice without held-out trajectories."""
    from types import SimpleNamespace

    from tandem3d_ms.train.phases import interpolate

    net = torch.nn.Linear(3, 2)
    torch.nn.init.constant_(net.weight, 1.0), torch.nn.init.constant_(net.bias, 1.0)  # the fine-tuned weights
    rows = []
    state = SimpleNamespace(discriminator=net, extra=dict(start={k: torch.zeros_like(v) for k, v in net.state_dict().items()}),
                            log=lambda **row: rows.append(row))
    # a held-out score that is best where the weights are 0.25 of the way from the start
    def scores():
        return dict(val_success_rate=1.0, val_actions_mean=abs(net.weight.detach().mean().item() - 0.25) * 100)
    share = interpolate(state, (0.0, 0.25, 0.5, 1.0), scores, 10, SimpleNamespace(elapsed=lambda: 0.0))
    assert share == 0.25 and state.extra["interpolation"] == 0.25
    assert torch.allclose(net.weight, torch.full_like(net.weight, 0.25))
    assert [r["interpolation"] for r in rows] == [0.0, 0.25, 0.5, 1.0]
    recipe = preset("smoke")
    recipe.trajectories.val_episodes = 0  # a copy: the preset itself stays as it is
    with pytest.raises(ValueError, match="held-out"):
        check(recipe)
    assert preset("smoke").trajectories.val_episodes > 0


def test_jitter_moves_readings_along_the_surface_and_only_where_asked(tmp_path):
    """Jittered discriminator clouds: each reading moved perpendicular to its normal (as localisation noise
    moves a reading along the surface), by about the asked mean at most, normals and padding unchanged."""
    from tandem3d_ms.train.phases import DiscriminatorBatches
    from tandem3d_ms.train.state import TrainState

    recipe = preset("smoke")
    recipe.synthetic_fraction = recipe.demo_fraction = 0.0
    recipe.jitter, recipe.disc_batch = 0.0, 256
    state = TrainState(recipe, tmp_path, tensorboard=False)
    state.demos = []
    normals = torch.nn.functional.normalize(torch.randn(256, 8, 3), dim=-1)
    clouds = torch.cat([torch.randn(256, 8, 3) * 0.05, normals], -1)
    mask = torch.ones(256, 8, dtype=torch.bool)
    mask[:, 6:] = False
    clouds[:, 6:] = 0
    main = lambda n: (clouds[:n].clone(), mask[:n].clone(), torch.zeros(n, dtype=torch.long))  # noqa: E731
    assert torch.equal(DiscriminatorBatches(state).batch(main)[0], clouds)  # no jitter asked: untouched
    moved, moved_mask, _ = DiscriminatorBatches(state, jitter=0.01).batch(main)
    step = (moved[..., :3] - clouds[..., :3])[mask]
    assert torch.equal(moved_mask, mask) and torch.equal(moved[..., 3:][mask], normals[mask])
    assert (moved[~mask] == 0).all()
    assert (step * normals[mask]).sum(-1).abs().max() < 1e-6  # along the surface
    assert 0.002 < step.norm(dim=-1).mean() < 0.0075  # means drawn up to 10 mm: about 5 mm on average
    recipe.trajectories.jitter = -0.001
    with pytest.raises(ValueError, match="trajectories.jitter"):
        check(recipe)


def test_localisation_share_displaces_that_share_of_the_clouds_along_the_finger(tmp_path):
    """The noise fine-tune's batches: about `share` of the clouds moved (their padding untouched), the rest
    exactly as they came; a moved reading's normal turns with the finger's surface."""
    from tandem3d_ms.train.phases import DiscriminatorBatches
    from tandem3d_ms.train.state import TrainState

    recipe = preset("smoke")
    recipe.synthetic_fraction = recipe.demo_fraction = recipe.jitter = 0.0
    recipe.disc_batch = 400
    state = TrainState(recipe, tmp_path, tensorboard=False)
    state.demos = []
    clouds = torch.zeros(400, 8, 6)
    clouds[..., :3] = torch.randn(400, 8, 3) * 0.05
    clouds[..., 5] = 1.0  # faces looking up: the tip touched them
    mask = torch.ones(400, 8, dtype=torch.bool)
    mask[:, 5:] = False
    clouds[:, 5:] = 0
    main = lambda n: (clouds[:n].clone(), mask[:n].clone(), torch.zeros(n, dtype=torch.long))  # noqa: E731
    moved, moved_mask, _ = DiscriminatorBatches(state, localization=(0.3, 0.01)).batch(main)
    changed = (moved - clouds).abs().amax(dim=(1, 2)) > 0
    assert 0.22 < changed.float().mean() < 0.38
    assert torch.equal(moved[~changed], clouds[~changed]) and torch.equal(moved_mask, mask)
    assert (moved[~mask] == 0).all()
    turned = moved[changed][mask[changed]][:, 5] < 1.0 - 1e-4  # the normal follows the finger's surface
    assert turned.float().mean() > 0.9


def test_noise_fine_tune_keeps_the_most_robust_share_within_the_tolerance(monkeypatch):
    """Of the WiSE-FT shares, the one most often right under the sweep's end whose score under the recipe's
    noise is within the tolerance of share 0's; the discriminator is left at that share."""
    from types import SimpleNamespace

    from tandem3d_ms.train import phases, robustness

    net = torch.nn.Linear(3, 2)
    torch.nn.init.constant_(net.weight, 1.0), torch.nn.init.constant_(net.bias, 1.0)  # the fine-tuned weights
    recipe = preset("smoke")
    recipe.noise_fine_tune.interpolation, recipe.noise_fine_tune.tolerance = (0.0, 0.25, 0.5, 1.0), 0.05
    # by share: (score-relevant #actions under the recipe's noise, success under 10 mm)
    table = {0.0: (34.0, 0.77), 0.25: (35.0, 0.84), 0.5: (35.6, 0.86), 1.0: (42.0, 0.90)}

    def validate(state, episodes, steps, first=0, **noise):
        share = round(float(net.weight.detach().mean()), 2)
        actions, robust = table[share]
        success = robust if noise else 1.0
        return dict(success_rate=success, actions_mean=actions, score=actions + 500 * (1 - success))

    monkeypatch.setattr(phases, "validate", validate)  # validate_shares plays every share
    rows = []
    state = SimpleNamespace(recipe=recipe, discriminator=net, log=lambda **row: rows.append(row),
                            extra=dict(noise_start={k: torch.zeros_like(v) for k, v in net.state_dict().items()}))
    share = robustness.choose_share(state, 10, SimpleNamespace(elapsed=lambda: 0.0))
    assert share == 0.5  # 1.0 is more robust, but 42 actions are over 34 x 1.05
    assert torch.allclose(net.weight, torch.full_like(net.weight, 0.5))
    assert sorted({r["interpolation"] for r in rows}) == [0.0, 0.25, 0.5, 1.0]
    recipe.noise_fine_tune.interpolation = (0.5, 1.0)
    with pytest.raises(ValueError, match="include 0"):
        check(recipe)


def test_the_final_trajectories_phase_keeps_the_share_with_the_lowest_validation_score(monkeypatch):
    """Of the WiSE-FT shares, the one whose validation score (#actions + 500 x failures) is lowest, each
    validated on the same validation seeds, after those PPO chose its best networks on; the discriminator is
    left at that share, and PPO's own (share 0) is kept when no fine-tuned share scores better."""
    from types import SimpleNamespace

    from tandem3d_ms.train import final_trajectories as F
    from tandem3d_ms.train import phases

    recipe = preset("smoke")
    recipe.final_trajectories.interpolation = (0.0, 0.5, 0.75, 1.0)
    recipe.final_trajectories.robustness_tolerance = None  # no validation under localisation noise

    def choose(table):
        """choose_share with validation read from `table` (share -> (success, #actions))."""
        net = torch.nn.Linear(3, 2)
        torch.nn.init.constant_(net.weight, 1.0), torch.nn.init.constant_(net.bias, 1.0)  # the fine-tuned weights
        firsts, rows = [], []

        def validate(state, episodes, steps, first=0, **noise):
            assert not noise and episodes == recipe.final_trajectories.validation_episodes
            firsts.append(first)
            success, actions = table[round(float(net.weight.detach().mean()), 2)]
            return dict(success_rate=success, actions_mean=actions, score=actions + 500 * (1 - success))

        monkeypatch.setattr(phases, "validate", validate)
        state = SimpleNamespace(recipe=recipe, discriminator=net, log=lambda **row: rows.append(row),
                                extra=dict(final_start={k: torch.zeros_like(v) for k, v in net.state_dict().items()}))
        share = F.choose_share(state, 10, SimpleNamespace(elapsed=lambda: 0.0))
        assert torch.allclose(net.weight, torch.full_like(net.weight, share))
        assert firsts == [recipe.ppo.validation_episodes] * 4
        assert [r["interpolation"] for r in rows if r["phase"] == "final_trajectories-kept"] == [share]
        return share

    # the full fine-tune is shortest but fails more often: its 35.0 actions cost 10 of score, 0.75's 36.2 only 7
    assert choose({0.0: (0.990, 39.2), 0.5: (0.988, 37.3), 0.75: (0.986, 36.2), 1.0: (0.970, 35.0)}) == 0.75
    assert choose({0.0: (0.990, 39.2), 0.5: (0.970, 37.3), 0.75: (0.960, 36.2), 1.0: (0.950, 35.0)}) == 0.0


def test_the_final_trajectories_phase_can_refuse_a_share_that_loses_success_under_localisation_noise(monkeypatch):
    """With `robustness_tolerance` every share is also validated under `validation_localization`, on the same
    validation seeds, and a share more than the tolerance below share 0's success there is not kept, however
    short its episodes under the recipe's noise."""
    from types import SimpleNamespace

    from tandem3d_ms.train import final_trajectories as F
    from tandem3d_ms.train import phases

    recipe = preset("smoke")
    cfg = recipe.final_trajectories
    cfg.interpolation, cfg.robustness_tolerance, cfg.validation_localization = (0.0, 0.5, 0.75, 1.0), 0.02, 0.01
    plain = {0.0: (0.990, 33.6), 0.5: (0.990, 32.0), 0.75: (0.990, 31.0), 1.0: (0.985, 30.0)}
    noisy = {0.0: (0.800, 100.0), 0.5: (0.790, 95.0), 0.75: (0.770, 90.0), 1.0: (0.700, 80.0)}
    net = torch.nn.Linear(3, 2)
    torch.nn.init.constant_(net.weight, 1.0), torch.nn.init.constant_(net.bias, 1.0)
    calls, rows = [], []

    def validate(state, episodes, steps, first=0, **noise):
        calls.append((first, noise))
        success, actions = (noisy if noise else plain)[round(float(net.weight.detach().mean()), 2)]
        return dict(success_rate=success, actions_mean=actions, score=actions + 500 * (1 - success))

    monkeypatch.setattr(phases, "validate", validate)
    state = SimpleNamespace(recipe=recipe, discriminator=net, log=lambda **row: rows.append(row),
                            extra=dict(final_start={k: torch.zeros_like(v) for k, v in net.state_dict().items()}))
    assert F.choose_share(state, 10, SimpleNamespace(elapsed=lambda: 0.0)) == 0.5  # 0.75 loses 0.03 at 10 mm
    assert torch.allclose(net.weight, torch.full_like(net.weight, 0.5))
    assert calls == [(recipe.ppo.validation_episodes, {}), (recipe.ppo.validation_episodes,
                                                            {"localization_mean": 0.01})] * 4
    assert [r["interpolation"] for r in rows if r["phase"] == "final_trajectories-robustness"] == [0.0, 0.5, 0.75, 1.0]
    cfg.robustness_tolerance = None  # the plain rule: the lowest score (1.0 pays 2.5 for its failures)
    calls.clear()
    torch.nn.init.constant_(net.weight, 1.0), torch.nn.init.constant_(net.bias, 1.0)
    assert F.choose_share(state, 10, SimpleNamespace(elapsed=lambda: 0.0)) == 0.75
    assert all(not noise for _, noise in calls)


def test_a_fine_tune_follows_its_learning_rate_schedule_and_a_resume_goes_on_along_it():
    """``phases.fine_tune_steps``: each step runs at the schedule's rate (cosine: the full rate first, half at the
    middle, falling to near 0 at the last); resumed after step 3, the steps left run at the rates they had."""
    from types import SimpleNamespace

    from tandem3d_ms.train.phases import fine_tune_steps, scheduled_lr

    def rates(schedule, resumed_at=0, steps=6):
        net = torch.nn.Linear(2, 2)
        optimizer = torch.optim.Adam(net.parameters(), lr=0.5)
        used, logged = [], []
        state = SimpleNamespace(disc_optimizer=optimizer, log=lambda **row: logged.append(row),
                                resumed=lambda name: dict(step=resumed_at) if resumed_at else {})
        batches = SimpleNamespace(step=lambda main: used.append(optimizer.param_groups[0]["lr"]) or (0.1, 0.9))
        clock = SimpleNamespace(name="final_trajectories", elapsed=lambda: 1.0, save=lambda **progress: None)
        fine_tune_steps(state, clock, batches, None, steps, 2, lambda step: None, learning_rate=1e-3,
                        schedule=schedule)
        assert [row["learning_rate"] for row in logged] == used[1 - resumed_at % 2::2]  # every 2nd step is logged
        return used

    cosine = rates("cosine")
    assert cosine[0] == pytest.approx(1e-3) and cosine[3] == pytest.approx(0.5e-3)
    assert all(a > b for a, b in zip(cosine, cosine[1:])) and 0 < cosine[-1] < 0.1e-3
    assert rates("cosine", resumed_at=3) == cosine[3:]
    assert rates("constant") == [pytest.approx(1e-3)] * 6
    assert scheduled_lr(1e-3, "cosine", 1, 6) == cosine[0]
    with pytest.raises(ValueError, match="schedule='linear'"):
        scheduled_lr(1e-3, "linear", 1, 6)


@requires_objects
def test_a_rollout_played_in_a_worker_is_what_the_main_process_would_compute_and_repeats_from_its_seed():
    """``rollout.RolloutWorker``: each step's log-probability and value are the policy's on the points it
    returns, a cut episode's reward holds the bootstrapped value of its last observation, the finished
    episodes and the seeds begun follow the episode starts, every labelled cloud is the object's, and the
    same iteration from the same episode seed plays the same moves (another iteration, other moves)."""
    from conftest import make_env
    from tandem3d_ms.env.vector import EpisodeSeeds
    from tandem3d_ms.experiments.recognisers import recognition_env
    from tandem3d_ms.learner.models import Explorer
    from tandem3d_ms.train.rollout import RolloutWorker, policy

    torch.manual_seed(0)
    explorer = Explorer(recency=True, counters=True)
    config = dict(num_actions=12, recency=True, counters=True)
    worker = RolloutWorker(EpisodeSeeds(recognition_env(make_env(max_episode_steps=12)), 1))

    def play(iteration):
        worker.reset(seed=TRAIN_SEEDS[0] + 5)
        worker.set_explorer(config, explorer.state_dict())
        return worker.rollout(num_steps=40, iteration=iteration, max_points=16, gamma=0.9, mask_rotations=False)

    out = play(1)
    with torch.no_grad():
        logits, values = policy(explorer, out["points"], out["mask"], True, False)
    logp = torch.log_softmax(logits, -1).gather(1, out["actions"][:, None])[:, 0]
    assert torch.allclose(logp, out["logprobs"], atol=1e-5) and torch.allclose(values, out["values"], atol=1e-5)
    starts = out["dones"][1:].nonzero()[:, 0]  # steps whose move ended an episode
    assert len(out["episodes"]) == len(out["started"]) == len(starts) >= 3  # 40 moves, episodes cut at 12
    assert out["started"] == [TRAIN_SEEDS[0] + 5 + k for k in range(1, len(starts) + 1)]
    cut = [int(s) for s, e in zip(starts, out["episodes"]) if e["length"] == 12 and not e["success"]]
    assert cut and all(out["rewards"][s] != 0 for s in cut)  # gamma x the critic's value of the last observation
    assert all(label in range(10) for *_, label in out["clouds"])
    again, other = play(1), play(2)
    assert torch.equal(again["actions"], out["actions"]) and not torch.equal(other["actions"], out["actions"])


def test_a_belief_critic_starts_at_the_explorers_value_and_reads_the_belief_the_worker_recorded():
    """``rollout.BeliefCritic``: zero at first (the explorer's critic alone); once its weights are not, a
    worker's values are the explorer's critic plus its reading of the belief recorded before each move, whose
    confidence is the discriminator's and whose second entry says whether its guess is the object."""
    from conftest import make_env
    from tandem3d_ms.env.vector import EpisodeSeeds
    from tandem3d_ms.experiments.recognisers import recognition_env
    from tandem3d_ms.learner.models import Explorer
    from tandem3d_ms.train.rollout import BeliefCritic, RolloutWorker, policy

    torch.manual_seed(0)
    explorer, critic = Explorer(recency=True, counters=True), BeliefCritic()
    belief = torch.tensor([[0.1, 0.0], [0.99, 1.0]])
    assert torch.equal(critic(belief), torch.zeros(2))
    for parameter in critic.parameters():
        torch.nn.init.normal_(parameter)
    assert not torch.allclose(critic(belief)[0], critic(belief)[1])
    worker = RolloutWorker(EpisodeSeeds(recognition_env(make_env(max_episode_steps=12)), 1))
    worker.reset(seed=TRAIN_SEEDS[0] + 5)
    worker.set_explorer(dict(num_actions=12, recency=True, counters=True), explorer.state_dict(), critic.state_dict())
    out = worker.rollout(num_steps=30, iteration=1, max_points=16, gamma=0.9, mask_rotations=False)
    with torch.no_grad():
        _, alone = policy(explorer, out["points"], out["mask"], True, False)
        _, values = policy(explorer, out["points"], out["mask"], True, False, critic, out["beliefs"])
    assert torch.allclose(values, out["values"], atol=1e-5) and not torch.allclose(alone, out["values"], atol=1e-3)
    confidence, right = out["beliefs"].T
    assert ((confidence > 0) & (confidence <= 1)).all() and set(right.tolist()) <= {0.0, 1.0}
    assert (confidence[out["dones"] == 1] == 0.1).all()  # an episode begins with no reading: 1 / 10 objects
