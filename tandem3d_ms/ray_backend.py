"""Whole recognition episodes as Ray tasks, for ``--backend ray`` (``pip install tandem3d-ms[ray]``).

Each task runs one episode in a Ray worker process, which keeps one env (``methods.worker_runner``) for
every later episode of the same spec, as the process backend's workers do; an episode depends on its seed
alone, so both backends give the same episodes.  The checkpoint's bytes travel through Ray's object store,
so a worker on another machine needs the installed package (with its meshes) but not the file; a folder
given as ``object_dir`` must exist on every machine.  ``address=None`` starts a local Ray with
`num_workers` CPUs; ``address="auto"`` (or ``ray://host:10001``) joins a running cluster (``ray start --head``).
"""
from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path
from typing import Iterator

_LOCAL_CHECKPOINTS: dict[str, str] = {}  # digest -> a file with those bytes on this worker's machine


def _local_checkpoint(path: str, digest: str, blob_ref: list) -> str:
    """A file on this machine with the checkpoint's bytes: `path` itself if it holds them, else a copy in
    the cache folder, written once per machine from the object store."""
    if digest in _LOCAL_CHECKPOINTS:
        return _LOCAL_CHECKPOINTS[digest]
    local = Path(path)
    if not (local.is_file() and hashlib.sha256(local.read_bytes()).hexdigest() == digest):
        import ray

        from tandem3d_ms.objects import atomic_write_bytes, cache_dir

        local = cache_dir() / "checkpoints" / f"{digest}.pt"
        if not local.is_file():
            atomic_write_bytes(local, ray.get(blob_ref[0]))
    _LOCAL_CHECKPOINTS[digest] = str(local)
    return str(local)


def _run_episode(spec, seed: int, digest: str | None, blob_ref: list) -> dict:
    from tandem3d_ms.methods import worker_runner

    if spec.checkpoint is not None:
        spec = dataclasses.replace(spec, checkpoint=_local_checkpoint(spec.checkpoint, digest, blob_ref))
    return worker_runner(spec).run(seed)


def ray_episodes(spec, seeds: list[int], num_workers: int, address: str | None = None) -> Iterator[dict]:
    """The episodes of `seeds`, each as it finishes (in any order), run as Ray tasks of one CPU each."""
    try:
        import ray
    except ImportError:
        raise ImportError("--backend ray needs Ray: pip install 'tandem3d-ms[ray]'") from None
    if not ray.is_initialized():
        kwargs = dict(include_dashboard=False, log_to_driver=False)
        ray.init(address=address, **kwargs) if address else ray.init(num_cpus=num_workers, **kwargs)
    digest, blob_ref = None, [None]
    if spec.checkpoint is not None:
        data = Path(spec.checkpoint).read_bytes()
        digest, blob_ref = hashlib.sha256(data).hexdigest(), [ray.put(data)]  # a list: resolved only when needed
    task = ray.remote(num_cpus=1, max_retries=0)(_run_episode)
    pending = [task.remote(spec, s, digest, blob_ref) for s in seeds]
    try:
        while pending:
            finished, pending = ray.wait(pending, num_returns=1)
            yield ray.get(finished[0])
    finally:
        for ref in pending:  # stopped early (an error, a kill): nothing keeps running
            ray.cancel(ref, force=True)
