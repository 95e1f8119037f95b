"""On-disk stage cache: one folder per stage with result.npz, metrics.json, artifacts and manifest.json.

A folder is trusted only when its manifest's key matches the requested key and every file listed in
the manifest still has its recorded sha256. Folders are built under a temporary name and swapped in
with renames, and the manifest is written last, so an interrupted write is never trusted.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
import warnings
from pathlib import Path

import numpy as np

from .errors import CacheWarning

MANIFEST = "manifest.json"
RESULT = "result.npz"


def array_digest(a) -> str:
    """sha256 of an array's dtype, shape and C-order bytes."""
    a = np.ascontiguousarray(a)
    h = hashlib.sha256()
    h.update(str(a.dtype).encode())
    h.update(repr(a.shape).encode())
    h.update(a.tobytes())
    return h.hexdigest()


def file_digest(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def stage_key(name: str, version: int, params: dict, input_digests: dict) -> str:
    blob = json.dumps(
        {"stage": name, "version": version, "params": params, "inputs": input_digests},
        sort_keys=True, default=str,
    )
    return hashlib.sha256(blob.encode()).hexdigest()


def read_manifest(folder) -> dict | None:
    try:
        return json.loads((Path(folder) / MANIFEST).read_text())
    except (OSError, ValueError):
        return None


def verify(folder, key: str) -> str:
    """'fresh', 'stale' (other key), 'missing' or 'corrupt' (files do not match the manifest)."""
    man = read_manifest(folder)
    if man is None:
        return "missing"
    if man.get("key") != key:
        return "stale"
    for name, digest in man.get("files", {}).items():
        p = Path(folder) / name
        if not p.is_file() or file_digest(p) != digest:
            return "corrupt"
    return "fresh"


def load_arrays(folder) -> dict[str, np.ndarray]:
    """Arrays of a cached result, read-only."""
    with np.load(Path(folder) / RESULT, allow_pickle=False) as z:
        out = {k: z[k] for k in z.files}
    for a in out.values():
        a.flags.writeable = False
    return out


class StageWriter:
    """Builds a stage folder under a temporary name; ``commit`` swaps it in atomically."""

    def __init__(self, folder):
        self.folder = Path(folder)
        self.folder.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = Path(tempfile.mkdtemp(prefix=f".{self.folder.name}.", dir=self.folder.parent))

    def save_arrays(self, arrays: dict):
        np.savez(self.tmp / RESULT, **{k: np.ascontiguousarray(v) for k, v in arrays.items()})

    def commit(self, manifest: dict):
        files = {
            str(p.relative_to(self.tmp)): file_digest(p)
            for p in sorted(self.tmp.rglob("*")) if p.is_file() and p.name != MANIFEST
        }
        manifest = dict(manifest, files=files)
        (self.tmp / MANIFEST).write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
        trash = None
        if self.folder.exists():
            trash = Path(tempfile.mkdtemp(prefix=f".{self.folder.name}.old.", dir=self.folder.parent))
            os.replace(self.folder, trash / "x")
        os.replace(self.tmp, self.folder)
        if trash is not None:
            shutil.rmtree(trash, ignore_errors=True)
        return manifest

    def abort(self):
        shutil.rmtree(self.tmp, ignore_errors=True)


def swap_folders(a, b):
    """Exchange the names of folders ``a`` and ``b`` (or move ``a`` to ``b`` when there is no ``b``). An
    interrupted swap leaves at most a hidden temporary folder, which :func:`clean_temporaries` removes."""
    a, b = Path(a), Path(b)
    if not b.exists():
        os.replace(a, b)
        return
    parking = Path(tempfile.mkdtemp(prefix=f".{a.name}.swap.", dir=a.parent))
    os.replace(a, parking / "x")
    os.replace(b, a)
    os.replace(parking / "x", b)
    parking.rmdir()


def warn_corrupt(name: str, folder):
    warnings.warn(f"cached stage {name} in {folder} does not match its manifest; recomputing it.",
                  CacheWarning, stacklevel=2)


def clean_temporaries(out_dir):
    """Remove leftovers of interrupted writes (hidden temporary folders) in a run folder."""
    for p in Path(out_dir).glob(".*"):
        if p.is_dir():
            shutil.rmtree(p, ignore_errors=True)
