"""The grid route (gridmesh, then postprocess on its mesh) in a child process, alongside the polycube
mesh's postprocess.

A mapped-back polycube mesh with inverted hexes makes postprocess slow (fold release, untangling) and
often ends on the grid route anyway: a fallback, or the comparison of ``pipeline.compare_grid_below``
(of the 13 bench models whose mapped-back mesh had inverted hexes, 7 needed the grid mesh). With a second
core, the grid route then runs meanwhile and stores its stages where the runner looks for them (the
postprocess one in the runner-up folder, the one the polycube mesh does not take), so the runner finds
them in the cache. When neither a fallback nor a comparison comes, the child is stopped and what it
wrote is removed.

The child is forked (it inherits the arrays and the compiled loops). Where no child can be forked (one
core, no ``fork``, or a daemonic process such as a dask worker of ``hexcube bench``), nothing runs
alongside and the runner computes the grid route when it needs it, as without this module.
"""
from __future__ import annotations

import multiprocessing
import shutil
import signal
import time
from pathlib import Path

from . import cache, stage_store
from stages.mesh.errors import HexcubeError
from stages.mesh.processes import can_fork_two


class GridAlongside:
    """A child process computing the grid route; see :func:`start`."""

    def __init__(self, process, before):
        self._process = process
        self._before = before  # folder -> the cache key it held before the child started (or None)
        self.made: dict[str, str] = {}  # folder -> cache key of what the child stored (after :meth:`wait`)

    @property
    def finished(self) -> bool:
        """Whether :meth:`wait` (or :meth:`discard`) has collected the child."""
        return self._process is None

    def wait(self):
        """Wait for the child to finish, then read what it stored (idempotent)."""
        if self._process is None:
            return
        self._process.join()
        self._collect()
        self._process = None

    def discard(self):
        """Stop the child if it still runs and remove the folders it stored and its temporary ones."""
        if self._process is not None:
            self._process.terminate()
            self._process.join()
            self._collect()
            self._process = None
        for folder in map(Path, self._before):
            if str(folder) in self.made:
                shutil.rmtree(folder, ignore_errors=True)
            for tmp in folder.parent.glob(f".{folder.name}.*"):  # an interrupted write
                shutil.rmtree(tmp, ignore_errors=True)
        self.made = {}

    def _collect(self):
        """What the child stored: the folders whose manifest changed (read from the folders themselves, so
        a child stopped right after a commit is seen too)."""
        for folder, before in self._before.items():
            key = _key(folder)
            if key is not None and key != before:
                self.made[folder] = key


def _key(folder):
    manifest = cache.read_manifest(folder)
    return None if manifest is None else manifest.get("key")


def start(grid, grid_params, grid_kwargs, grid_inputs, grid_folder, post, post_params, post_kwargs, post_inputs,
          post_folder) -> GridAlongside | None:
    """Start the grid route in a child process, or return None where none can run (see the module).

    ``grid`` (registry.FALLBACK) runs on ``grid_kwargs`` (input digests ``grid_inputs``) into
    ``grid_folder`` unless it is cached there; ``post`` (the postprocess stage reading the grid mesh,
    :func:`registry.with_fallback`) then runs on its mesh and ``post_kwargs`` (its other inputs,
    ``post_inputs`` their digests) into ``post_folder``, unless it holds it already.
    A :class:`stages.mesh.errors.HexcubeError` of either stage is remembered next to its folder
    (:func:`stage_store.remember_failure`), as the runner does.
    """
    if not can_fork_two():
        return None
    ctx = multiprocessing.get_context("fork")
    args = (grid, grid_params, grid_kwargs, grid_inputs, grid_folder, post, post_params, post_kwargs,
            post_inputs, post_folder)
    process = ctx.Process(target=_grid_route, args=args, name="hexcube-grid-alongside", daemon=True)
    before = {str(folder): _key(folder) for folder in (grid_folder, post_folder)}
    process.start()
    return GridAlongside(process, before)


def _grid_route(grid, grid_params, grid_kwargs, grid_inputs, grid_folder, post, post_params, post_kwargs,
                post_inputs, post_folder):
    """The child: both stages, each stored (or its failure remembered) as the runner would."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole group: the parent stops the child
    grid_key = cache.stage_key(grid.name, grid.version, grid_params, grid_inputs)
    if cache.verify(grid_folder, grid_key) == "fresh":
        mesh = cache.load_arrays(grid_folder)
        digests = cache.read_manifest(grid_folder)["outputs"]
    else:
        done = _compute(grid, grid_kwargs, grid_params, grid_key, grid_inputs, grid_folder)
        if done is None:
            return
        mesh, digests = done
    prefix = f"{grid.name}."
    for arg, ref in post.inputs.items():
        if ref.startswith(prefix):
            post_kwargs[arg], post_inputs[arg] = mesh[ref[len(prefix):]], digests[ref[len(prefix):]]
    post_key = cache.stage_key(post.name, post.version, post_params, post_inputs)
    if cache.verify(post_folder, post_key) != "fresh":
        _compute(post, post_kwargs, post_params, post_key, post_inputs, post_folder)


def _compute(stage, kwargs, params, key, inputs, folder):
    """Run and store one stage; returns (arrays, digests), or None when it failed (remembered)."""
    t0 = time.perf_counter()
    try:
        result = stage.func(**kwargs, **params)
    except HexcubeError as exc:
        stage_store.remember_failure(folder, key, exc, time.perf_counter() - t0)
        return None
    arrays, digests, _ = stage_store.store(stage, result, kwargs, params, key, inputs, folder,
                                           time.perf_counter() - t0)
    return arrays, digests
