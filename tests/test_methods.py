"""The Table I methods: the All-in-one episode, the ICP recognition wrapper, and `tandem3d table` /
`tandem3d noise-sweep` on a tiny budget."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from conftest import make_env, requires_objects
from tandem3d_ms.experiments.methods import METHODS
from tandem3d_ms.learner.checkpoint import load_checkpoint, save_checkpoint
from tandem3d_ms.learner.models import Discriminator, Explorer
from tandem3d_ms.learner.recognition import AllInOneWrapper


@requires_objects
def test_all_in_one_ends_on_a_prediction_and_pays_only_a_right_one():
    env = AllInOneWrapper(make_env(max_episode_steps=50))
    assert env.action_space.n == 22
    for guess_right in (True, False):
        obs, info = env.reset(seed=4)
        obs, reward, terminated, truncated, info = env.step(5)  # a move: the episode goes on
        assert not terminated and not truncated and reward == 0.0 and info["prediction"] == -1
        steps = int(info["count_steps"])
        guess = int(info["object_id"]) if guess_right else (int(info["object_id"]) + 1) % 10
        obs, reward, terminated, truncated, info = env.step(12 + guess)
        assert terminated and not truncated and info["prediction"] == guess
        assert info["success"] is guess_right and reward == float(guess_right)
        assert int(info["count_steps"]) == steps  # a guess is not a move
    for bad in (22, -1, 2.5, np.array([1, 2])):
        with pytest.raises(ValueError, match=r"action .*expected (an|one) integer in \[0, 22\)"):
            env.step(bad)
    env.close()


def _tiny_checkpoints(folder):
    """Untrained weights in every method's checkpoint slot: enough to run the whole table."""
    for spec in METHODS.values():
        if spec.weights is None:
            continue
        for noise in ("low", "high"):
            all_in_one = spec.discriminator == "none"
            explorer = Explorer(num_actions=22 if all_in_one else 12, recency=True)
            weights = dict(explorer=explorer.state_dict(), discriminator=Discriminator().state_dict(), noise=noise,
                           threshold=0.98, max_points=16, explorer_recency=True, num_actions=22 if all_in_one else 12)
            if spec.explorer != "network":  # as `tandem3d export --discriminator-only` ships them
                del weights["explorer"]
            save_checkpoint(folder / f"{spec.weights}_{noise}.pt", weights)


@pytest.mark.slow
@requires_objects
def test_table_and_noise_sweep_on_a_tiny_budget_are_well_formed_and_resumable(tmp_path, capsys):
    from tandem3d_ms.experiments.table import make_table, noise_sweep

    _tiny_checkpoints(tmp_path)
    kwargs = dict(num_envs=1, checkpoint_dir=tmp_path, max_episode_steps=25)
    table = make_table(list(METHODS), ["low", "high"], episodes=2, seed=1, out=tmp_path / "results", **kwargs)
    saved = json.loads((tmp_path / "results" / "table1.json").read_text())
    assert saved["rows"] == table["rows"] and len(saved["rows"]) == 2 * len(METHODS)
    assert {(r["method"], r["noise"]) for r in saved["rows"]} == {(m, n) for m in METHODS for n in ("low", "high")}
    for row in saved["rows"]:
        assert row["episodes"] == 2 and 0.0 <= row["success_rate"] <= 1.0
        assert 1 <= row["actions_mean"] <= 25 and row["actions_std"] >= 0 and row["points_mean"] >= 0
    markdown = (tmp_path / "results" / "table1.md").read_text()
    assert markdown.count("\n| ") == 2 * len(METHODS) + 1  # the header and one line per cell
    assert "| tandem3d | low | 2 |" in markdown and "45.7 ± 96.9" in markdown  # the paper's number beside ours
    journal = tmp_path / "results" / "table1_cells" / "random-walk_low.episodes.jsonl"
    assert [json.loads(line)["episode"]["seed"] for line in journal.read_text().splitlines()] in ([1, 2], [2, 1])
    capsys.readouterr()
    # A second run keeps every finished cell instead of evaluating it again.
    make_table(list(METHODS), ["low", "high"], episodes=2, seed=1, out=tmp_path / "results", **kwargs)
    assert capsys.readouterr().out.count(" kept (") == 2 * len(METHODS)
    # A retrained checkpoint makes its cells stale: they run again, the others are kept (PPO-ICP reads its own
    # file, ppo-icp_low.pt, which holds the TANDEM3D explorer).
    from tandem3d_ms.learner.checkpoint import export_weights
    export_weights(tmp_path / "tandem3d_low.pt", tmp_path / "tandem3d_low.pt", recovery_after=5)
    make_table(["tandem3d", "ppo-icp", "random-walk"], ["low"], episodes=2, seed=1, out=tmp_path / "results", **kwargs)
    printed = capsys.readouterr().out
    assert "tandem3d       low   success" in printed and printed.count(" kept (") == 2
    assert "ppo-icp        low   kept (" in printed and "random-walk    low   kept (" in printed
    assert json.loads((tmp_path / "results" / "table1_cells" / "tandem3d_low.json").read_text())["recovery_after"] == 5
    replaced = list((tmp_path / "results" / "table1_cells").glob("tandem3d_low.*-1-2.json"))
    assert len(replaced) == 1 and json.loads(replaced[0].read_text())["recovery_after"] != 5  # moved aside, not lost
    # Fewer episodes than a cell holds: the cell is kept whole, and its row says how many it holds.
    make_table(["random-walk"], ["low"], episodes=1, seed=1, out=tmp_path / "results", **kwargs)
    printed = capsys.readouterr().out
    assert "kept (" in printed and "2 episodes, more than the 1 asked" in printed
    assert "| random-walk | low | 2 |" in (tmp_path / "results" / "table1.md").read_text()
    export_weights(tmp_path / "ppo-icp_low.pt", tmp_path / "ppo-icp_low.pt", recovery_after=5)
    make_table(["ppo-icp"], ["low"], episodes=2, seed=1, out=tmp_path / "results", **kwargs)
    assert "ppo-icp        low   success" in capsys.readouterr().out
    sweep = noise_sweep(2, seed=1, out=tmp_path / "results", contact=(0.00025, 0.024), localization=(0.01,), **kwargs)
    for method in ("tandem3d", "edge-follower"):
        assert [p["value"] for p in sweep["results"][method]["contact_prob"]] == [0.00025, 0.024]
        assert [p["value"] for p in sweep["results"][method]["localization_mean"]] == [0.01]
    assert (tmp_path / "results" / "noise_sweep.png").stat().st_size > 1000
    cell = json.loads((tmp_path / "results" / "noise_sweep_cells" / "edge-follower_contact_prob_0.024.json").read_text())
    assert cell["contact_prob"] == 0.024 and cell["localization_mean"] == 0.0005


@requires_objects
def test_a_missing_checkpoint_names_the_file(tmp_path):
    from tandem3d_ms.learner.checkpoint import CheckpointError
    from tandem3d_ms.experiments.methods import evaluate_method

    with pytest.raises(CheckpointError, match="not-go-back_low.pt, which does not exist.*--checkpoint-dir"):
        evaluate_method("not-go-back", "low", episodes=1, checkpoint_dir=tmp_path)
    with pytest.raises(ValueError, match="method='greedy'"):
        evaluate_method("greedy", "low", episodes=1)


@pytest.mark.slow
@requires_objects
def test_an_episode_depends_on_its_seed_alone_not_on_the_workers(tmp_path, capsys):
    """Episodes run whole in worker processes; the same seeds give the same episodes with one worker or
    two, and other seeds give other episodes."""
    from tandem3d_ms.experiments.methods import EpisodeSpec, run_episodes

    _tiny_checkpoints(tmp_path)
    spec = EpisodeSpec("tandem3d", str(tmp_path / "tandem3d_low.pt"), 0.98, 16, False,
                       (("max_episode_steps", 30), ("noise", "low")))
    one, _ = run_episodes(spec, 4, seed=5, num_workers=1, progress=False)
    two, _ = run_episodes(spec, 4, seed=5, num_workers=2, progress=False)
    assert one == two and [e["seed"] for e in one] == [5, 6, 7, 8]
    other, _ = run_episodes(spec, 4, seed=50, num_workers=2, progress=False)
    assert [(e["object_id"], e["points"]) for e in other] != [(e["object_id"], e["points"]) for e in one]

    # A journalled run cut short (its last line half written) continues with the missing episodes only.
    journal = tmp_path / "cell.episodes.jsonl"
    run_episodes(spec, 2, seed=5, num_workers=2, progress=False, journal=journal)
    lines = journal.read_text().splitlines()
    kept = json.loads(lines[0])["episode"]["seed"]  # episodes finish in any order
    journal.write_text(lines[0] + "\n" + lines[1][:40])
    resumed, wall = run_episodes(spec, 4, seed=5, num_workers=2, progress=False, journal=journal)
    assert "its last line was cut short" in capsys.readouterr().err  # said, not skipped without a word
    assert resumed == one and wall > 0
    entries = [json.loads(line) for line in journal.read_text().splitlines()[2:]]
    assert sorted(e["episode"]["seed"] for e in entries) == sorted({5, 6, 7, 8} - {kept})  # not run again
    # Episodes of another spec (here another threshold) are not taken for this one's.
    other_spec = EpisodeSpec(**{**spec.__dict__, "threshold": 0.5})
    rerun, _ = run_episodes(other_spec, 1, seed=5, num_workers=1, progress=False, journal=journal)
    assert len(journal.read_text().splitlines()) == 6
    # A line that parses but is no journal entry is refused, naming the line and what it lacks.
    from tandem3d_ms.experiments.methods import JournalError
    journal.write_text(journal.read_text() + json.dumps({"key": "x", "episode": {"seed": 9}}) + "\n")
    with pytest.raises(JournalError, match=r"line 7 lacks \['run', 'elapsed_s'\]"):
        run_episodes(spec, 4, seed=5, num_workers=1, progress=False, journal=journal)


@pytest.mark.slow
@requires_objects
def test_a_checkpoint_records_how_its_moves_are_picked_and_render_shows_eval_episodes(tmp_path):
    """`tandem3d export --greedy` records argmax moves; eval then uses them unless told otherwise, and render
    runs the evaluation's episodes (same seed, same moves) into an mp4 and a PNG."""
    from tandem3d_ms.learner.checkpoint import export_weights
    from tandem3d_ms.cli import Render, render
    from tandem3d_ms.experiments.methods import evaluate_method

    _tiny_checkpoints(tmp_path)
    greedy = export_weights(tmp_path / "tandem3d_low.pt", tmp_path / "greedy.pt", greedy=True)
    kwargs = dict(episodes=2, seed=3, num_envs=1, max_episode_steps=20, progress=False)
    assert evaluate_method("tandem3d", checkpoint=greedy, **kwargs)["greedy"] is True
    assert evaluate_method("tandem3d", checkpoint=greedy, greedy=False, **kwargs)["greedy"] is False
    assert evaluate_method("tandem3d", checkpoint=tmp_path / "tandem3d_low.pt", **kwargs)["greedy"] is False
    written = render(Render(checkpoint=greedy, episodes=1, out=tmp_path / "render", seed=3, max_steps=6))
    assert [p.suffix for p in written] == [".mp4", ".png"] and all(p.stat().st_size > 1000 for p in written)


@pytest.mark.slow
@requires_objects
def test_a_checkpoint_records_its_recovery_and_the_runner_moves_by_it_once_lost(tmp_path):
    """`tandem3d export --recovery-after N` records the recovery; eval uses it unless told otherwise (0: off);
    the episode runner's explorer then makes the recovery's move on a lost observation, and a bad value is
    refused with its name."""
    from tandem3d_ms.learner.checkpoint import export_weights, load_checkpoint
    from tandem3d_ms.baselines.explorers import recovery_action
    from tandem3d_ms.experiments.methods import EpisodeRunner, episode_spec, evaluate_method

    _tiny_checkpoints(tmp_path)
    plain = tmp_path / "tandem3d_low.pt"
    recovering = export_weights(plain, tmp_path / "recovering.pt", greedy=True, recovery_after=3)
    kwargs = dict(episodes=1, seed=3, num_envs=1, max_episode_steps=20, progress=False)
    assert evaluate_method("tandem3d", checkpoint=recovering, **kwargs)["recovery_after"] == 3
    assert evaluate_method("tandem3d", checkpoint=recovering, recovery_after=0, **kwargs)["recovery_after"] is None
    assert evaluate_method("tandem3d", checkpoint=plain, **kwargs)["recovery_after"] is None
    assert "recovery_after" not in load_checkpoint(export_weights(recovering, tmp_path / "off.pt", recovery_after=0))
    unsticking = export_weights(recovering, tmp_path / "unsticking.pt", recovery_unstick=True)
    assert evaluate_method("tandem3d", checkpoint=unsticking, **kwargs)["recovery_unstick"] is True
    assert evaluate_method("tandem3d", checkpoint=recovering, **kwargs)["recovery_unstick"] is False
    assert evaluate_method("tandem3d", checkpoint=unsticking, recovery_after=0, **kwargs)["recovery_unstick"] is False
    for bad in (-1, 2.5, "20", True):
        with pytest.raises(ValueError, match=f"recovery_after={bad!r}; expected a number of steps"):
            export_weights(plain, tmp_path / "bad.pt", recovery_after=bad)

    runner = EpisodeRunner(episode_spec("tandem3d", recovering, load_checkpoint(recovering), max_episode_steps=20))
    obs, _ = runner.env.reset(seed=3)
    act = runner.explorer(seed=3)
    lost = dict(obs, num_readings=np.int32(1), steps=np.int32(9), reading_steps=np.array([5] + [0] * 63))
    for tip in ([0.05, 0.0, 0.1], [0.05, -0.02, 0.3], [0.0, -0.05, 0.3], [0.0, 0.0, 0.2]):
        observed = dict(lost, tip_pos=np.asarray(tip, dtype=np.float32))
        assert act(observed) == recovery_action(observed, 3)
    runner.env.close()


@pytest.mark.parametrize("noise", ["low", "high"])
def test_ppo_icp_moves_with_the_shipped_tandem3d_explorer(noise):
    """PPO-ICP is the TANDEM3D explorer with ICP: its checkpoint's explorer must be TANDEM3D's, weight for weight,
    and move as TANDEM3D's does."""
    from tandem3d_ms.experiments.methods import checkpoint_path

    ours = load_checkpoint(checkpoint_path("ppo-icp", noise), require=("explorer",))
    tandem3d = load_checkpoint(checkpoint_path("tandem3d", noise), require=("explorer",))
    assert ours["explorer"].keys() == tandem3d["explorer"].keys()
    assert all(torch.equal(ours["explorer"][k], tandem3d["explorer"][k]) for k in tandem3d["explorer"])
    for key in ("greedy", "recovery_after", "max_points", "explorer_recency", "explorer_counters"):
        assert ours[key] == tandem3d[key], key


@pytest.mark.slow
@requires_objects
def test_initial_contact_goes_down_to_the_first_reading_then_hands_over(tmp_path):
    """The paper's setup: the finger first makes its initial contact at the centre. The spec says so in its
    key (a table cell run without it is another cell), and a network explorer, which makes its own
    contact, refuses it."""
    from tandem3d_ms.baselines.explorers import DOWN, InitialContact, NotGoBackExplorer
    from tandem3d_ms.experiments.methods import method_spec, spec_key
    from tandem3d_ms.env.wrappers import make_cpu_env

    env = make_cpu_env(object_ids=["025_mug"])
    obs, _ = env.reset(seed=4)
    explorer, moves = InitialContact(NotGoBackExplorer(seed=0)), []
    while int(obs["num_readings"]) == 0:
        moves.append(explorer.act(obs))
        obs, *_ = env.step(moves[-1])
    assert set(moves) == {DOWN} and len(moves) > 10  # straight down from 0.30 m onto the mug
    after = [explorer.act(obs)]
    for _ in range(30):
        obs, *_ = env.step(after[-1])
        after.append(explorer.act(obs))
    assert len(set(after)) > 2  # Not-go-back's own moves from there
    env.close()
    plain, _ = method_spec("not-go-back")
    touching, _ = method_spec("not-go-back", initial_contact=True)
    assert touching.initial_contact and spec_key(plain) != spec_key(touching)
    with pytest.raises(ValueError, match="initial_contact=True with method='tandem3d'"):
        method_spec("tandem3d", initial_contact=True)
