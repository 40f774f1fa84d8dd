"""``tandem3d table`` (the paper's Table I, every method under both noises) and ``tandem3d noise-sweep``
(Fig. 4: TANDEM3D and Edge-follower, trained under low noise, tested under more).

Both are resumable: every cell (method, noise condition) is written to its own JSON as soon as it is done
and kept whole by later runs asked for as many episodes or fewer with the same seed and spec (a cell run
with another spec is moved aside, never deleted), and a cell's episodes are journalled as they
finish (<cell>.episodes.jsonl), so an interrupted run (kill -9 included) loses at most the episodes that
were running, and a run with more episodes extends a finished cell instead of starting again.
"""
from __future__ import annotations

import io
import json
from pathlib import Path

from tandem3d_ms.env.noise import CONTACT_SWEEP, LOCALIZATION_SWEEP, NOISE_PRESETS
from tandem3d_ms.env.objects import atomic_write_bytes
from tandem3d_ms.experiments.methods import METHODS, evaluate_spec, method_spec, spec_key

ROW_KEYS = ("method", "noise", "episodes", "success_rate", "actions_mean", "actions_std", "points_mean", "points_std")


def _write_atomically(path: Path, text: str) -> Path:
    atomic_write_bytes(path, text.encode())
    return path


def cached_cell(path: Path, episodes: int, seed: int, key: str) -> dict | None:
    """The cell saved at `path` if it ran at least these episodes from this seed with the spec whose key is
    `key` (``methods.spec_key``: method, checkpoint content, noise, ...), else None.  A cell holding more
    episodes than asked is kept whole (its row says how many it holds)."""
    if not path.is_file():
        return None
    try:
        cell = json.loads(path.read_text())
    except json.JSONDecodeError:
        return None
    same = cell.get("episodes", 0) >= episodes and cell.get("seed") == seed and cell.get("spec_key") == key
    return cell if same else None


def keep_replaced(path: Path, new: dict) -> Path | None:
    """Move a saved cell that `new` is about to replace to <cell>.<its spec key>-<seed>-<episodes>.json,
    so that no finished cell is ever lost; None when there is none, or `new` extends it (same spec and seed:
    its episodes are among the new cell's)."""
    if not path.is_file():
        return None
    try:
        cell = json.loads(path.read_text())
        tag = f"{cell.get('spec_key', 'unknown')}-{cell.get('seed')}-{cell.get('episodes')}"
    except json.JSONDecodeError:
        cell, tag = {}, "unreadable"
    if (cell.get("spec_key"), cell.get("seed")) == (new["spec_key"], new["seed"]) and \
            cell.get("episodes", 0) <= new["episodes"]:
        return None
    kept = path.with_name(f"{path.stem}.{tag}.json")
    if kept.exists():  # the same cell kept before: nothing new to keep
        path.unlink()
        return kept
    path.rename(kept)
    return kept


def run_cell(path: Path, method: str, noise: str, episodes: int, seed: int, num_envs: int | None = None,
             backend: str = "process", address: str | None = None, **spec_kwargs) -> dict:
    """Evaluate one cell, or return it from `path` when already done with the same spec (`spec_kwargs`:
    ``methods.method_spec``'s)."""
    run_spec, checkpoint = method_spec(method, noise, **spec_kwargs)
    cell = cached_cell(path, episodes, seed, spec_key(run_spec))
    if cell is not None:
        more = f", {cell['episodes']} episodes, more than the {episodes} asked" if cell["episodes"] > episodes else ""
        print(f"{method:14s} {noise:5s} kept ({path}{more})")
        return cell
    # Every finished episode of the cell, kept: an interrupted cell continues from it, a longer one (same
    # seed) extends it, and it records each episode's seed, object, prediction, #actions and #points.
    journal = path.with_suffix(".episodes.jsonl")
    summary = evaluate_spec(run_spec, checkpoint, episodes, seed, num_envs, journal=journal, backend=backend,
                            address=address)
    kept = keep_replaced(path, summary)
    if kept is not None:
        print(f"{method:14s} {noise:5s} the cell it replaces is kept as {kept}")
    _write_atomically(path, json.dumps(summary, indent=2))
    print(f"{method:14s} {noise:5s} success {summary['success_rate']:.3f}, #actions {summary['actions_mean']:.1f}, "
          f"#points {summary['points_mean']:.2f} ({episodes} episodes, {summary['wall_s']:.0f} s)")
    return summary


def _paper_cells(method: str, noise: str) -> str:
    paper = (METHODS[method].paper or {}).get(noise)
    if paper is None:
        return "| - | - | - "
    a, a_std, p, p_std, success = paper
    return f"| {a:.1f} ± {a_std:.1f} | {p:.2f} ± {p_std:.2f} | {success:.2f} "


def table_markdown(rows: list[dict]) -> str:
    lines = ["| method | noise | episodes | #actions | #points | success rate | paper #actions | paper #points "
             "| paper success rate | wall time |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for row in rows:
        lines.append(f"| {row['method']} | {row['noise']} | {row['episodes']} | {row['actions_mean']:.1f} ± "
                     f"{row['actions_std']:.1f} | {row['points_mean']:.2f} ± {row['points_std']:.2f} | "
                     f"{row['success_rate']:.3f} " + _paper_cells(row['method'], row['noise'])
                     + f"| {row.get('wall_s', 0) / 60:.1f} min |")
    return "\n".join(lines) + "\n"


INITIAL_CONTACT_METHODS = ("random-walk", "not-go-back", "info-gain")  # scripted explorers that never seek the object


def make_table(methods: list[str], noises: list[str], episodes: int, seed: int = 0,
               out: str | Path = "results", initial_contact: bool = False, **kwargs) -> dict:
    """Evaluate the (method, noise) cells asked for (cells in <out>/table1_cells, kept when done), then write
    <out>/table1.json and <out>/table1.md with every finished cell there, in Table I order, so that cells
    may be run with different budgets (each row says its episodes).  With `initial_contact` the
    INITIAL_CONTACT_METHODS start by going down to their first reading (``explorers.InitialContact``)."""
    for method in methods:
        if method not in METHODS:
            raise ValueError(f"method={method!r}; expected one of {list(METHODS)}")
    for noise in noises:
        if noise not in ("low", "high"):
            raise ValueError(f"noise={noise!r}; expected 'low' or 'high'")
    out = Path(out)
    cells = out / "table1_cells"
    for method in methods:
        for noise in noises:
            start = dict(initial_contact=True) if initial_contact and method in INITIAL_CONTACT_METHODS else {}
            run_cell(cells / f"{method}_{noise}.json", method, noise, episodes, seed, **start, **kwargs)
    rows = []
    for method in METHODS:
        for noise in ("low", "high"):
            path = cells / f"{method}_{noise}.json"  # kept replaced cells (<cell>.<key>.json) are not rows
            if path.is_file():
                cell = json.loads(path.read_text())
                rows.append({**{k: cell[k] for k in ROW_KEYS}, "seed": cell.get("seed"), "wall_s": cell.get("wall_s", 0.0),
                             "terminated_by_decision": cell.get("terminated_by_confidence")})
    table = dict(rows=rows, paper={m: METHODS[m].paper for m in METHODS})
    _write_atomically(out / "table1.json", json.dumps(table, indent=2))
    markdown = ("# Table I: tactile recognition of the 10 YCB objects\n\n"
                "Episodes truncate at 2,000 steps; each row says how many episodes it ran. The paper's numbers "
                "(1,000 trials) are beside ours.\n\n" + table_markdown(rows))
    _write_atomically(out / "table1.md", markdown)
    print(markdown)
    return table


def noise_sweep(episodes: int, seed: int = 0, methods: tuple[str, ...] = ("tandem3d", "edge-follower"),
                out: str | Path = "results", contact=CONTACT_SWEEP, localization=LOCALIZATION_SWEEP,
                **kwargs) -> dict:
    """The low-noise checkpoints of `methods` under more contact noise (localisation kept at low) and more
    localisation noise (contact kept at low): <out>/noise_sweep.json and <out>/noise_sweep.png."""
    low = NOISE_PRESETS["low"]
    out = Path(out)
    results = {}
    for method in methods:
        for axis, values in (("contact_prob", contact), ("localization_mean", localization)):
            for value in values:
                condition = dict(contact_prob=float(low.contact_prob), localization_mean=float(low.localization_mean))
                condition[axis] = float(value)
                path = out / "noise_sweep_cells" / f"{method}_{axis}_{value:g}.json"
                cell = run_cell(path, method, "low", episodes, seed, **condition, **kwargs)
                results.setdefault(method, {}).setdefault(axis, []).append(
                    dict(value=float(value), success_rate=cell["success_rate"], actions_mean=cell["actions_mean"],
                         episodes=cell["episodes"]))
    sweep = dict(results=results, seed=seed, episodes=episodes, trained_under="low")
    _write_atomically(out / "noise_sweep.json", json.dumps(sweep, indent=2))
    plot_noise_sweep(sweep, out / "noise_sweep.png")
    print(f"wrote {out / 'noise_sweep.json'} and {out / 'noise_sweep.png'}")
    return sweep


def plot_noise_sweep(sweep: dict, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    for axis, ax, scale, label in (("contact_prob", axes[0], 100, "contact noise (%)"),
                                   ("localization_mean", axes[1], 1000, "localisation noise (mm)")):
        for method, series in sweep["results"].items():
            points = series.get(axis, [])
            ax.plot([p["value"] * scale for p in points], [p["success_rate"] for p in points], "o-", label=method)
        ax.set_xlabel(label)
        ax.set_ylabel("success rate")
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
    axes[0].legend()
    figure.suptitle(f"trained under low noise, tested under more ({sweep['episodes']} episodes per point)")
    figure.tight_layout()
    png = io.BytesIO()
    figure.savefig(png, format="png", dpi=120)
    plt.close(figure)
    atomic_write_bytes(path, png.getvalue())
    return path
