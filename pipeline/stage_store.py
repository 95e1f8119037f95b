"""A computed stage's folder (outputs, metrics, artifacts, manifest) and a stage's remembered failure.

Written by the runner, and by the child process of :mod:`pipeline.alongside`, the same way.
"""
from __future__ import annotations

import dataclasses
import datetime as dt
from pathlib import Path

import numpy as np

from . import cache, reports
from .files import read_json, write_json


def result_arrays(result) -> dict:
    """The array fields of a stage result (its outputs, by field name)."""
    return {
        f.name: getattr(result, f.name)
        for f in dataclasses.fields(result) if f.name != "metrics" and isinstance(getattr(result, f.name), np.ndarray)
    }


def store(stage, result, kwargs, params, key, inputs, folder, wall) -> tuple[dict, dict, dict]:
    """Write ``result`` of ``stage`` (run on ``kwargs`` with ``params``, cache ``key``, input digests
    ``inputs``) into ``folder``: arrays, ``metrics.json`` with the wall time, the stage's artifacts, and
    the manifest last, all swapped in at once. Returns (arrays, their digests, the flattened metrics)."""
    arrays = result_arrays(result)
    digests = {k: cache.array_digest(v) for k, v in arrays.items()}
    flat = reports.flatten(stage.name, result.metrics)
    w = cache.StageWriter(folder)
    try:
        w.save_arrays(arrays)
        write_json(w.tmp / "metrics.json", dict(flat, wall_s=wall))
        writer = stage.writer()
        if writer is not None:
            writer(result, kwargs, w.tmp)
        w.commit({
            "stage": stage.name, "version": stage.version, "key": key, "params": params,
            "inputs": inputs, "outputs": digests,
            "created": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        })
    except BaseException:
        w.abort()
        raise
    return arrays, digests, flat


def failure_file(folder) -> Path:
    return Path(folder).with_name(f"{Path(folder).name}.failed.json")


def remember_failure(folder, key, exc, wall, **extra):
    """Record that the stage failed on the inputs and parameters of ``key`` (next to its folder), so a
    rerun falls back at once instead of repeating a failing solve that can take minutes."""
    write_json(failure_file(folder), {"key": key, "type": type(exc).__name__, "error": str(exc), "wall_s": wall,
                                      **extra})


def known_failure(folder, key):
    """The recorded failure of the stage for ``key`` (see :func:`remember_failure`), or None."""
    data = read_json(failure_file(folder))
    return data if data is not None and data.get("key") == key else None
