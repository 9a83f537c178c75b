"""Checkpoints: a train state's leaves in an ``.npz``, with a checksum, written atomically.

A checkpoint ``ckpt_00001234.npz`` holds the flattened pytree leaves as
``leaf_00000``, ``leaf_00001``, ... (in ``jax.tree_util`` order) plus ``base_key``;
the tree structure comes from a freshly initialised state of the same config,
which the run directory's ``config.json`` pins. Beside it ``ckpt_00001234.json``
records the step, the leaf count, the sha256 of the ``.npz`` and ``run``, the
loop's host-side state at that step (learning-rate scale, restores, skipped
steps, log length: whatever the trainer passes); loading verifies the checksum,
and a corrupt or unreadable latest checkpoint falls back to the one before (with a
warning). No pickles: arrays are loaded with ``allow_pickle=False``.

Crash safety (a ``kill -9`` at any instant): both files are written under
temporary names, fsynced and renamed, the sidecar first. A checkpoint is listed
by its ``.npz``, so one is visible only once its sidecar is already in place;
a kill leaves at most stray temporary files or a sidecar without its ``.npz``,
which the next save removes.
"""

from __future__ import annotations

import json
import os
import re
import warnings
import zipfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, NamedTuple

import jax
import numpy as np

from ...rawio import sha256_of

_NAME = re.compile(r"^ckpt_(\d{8})\.npz$")
_SIDECAR = re.compile(r"^ckpt_(\d{8})\.json$")
_TEMPORARY = re.compile(r"^\.ckpt_\d{8}\.tmp\.(npz|json)$")


class Checkpoint(NamedTuple):
    """A loaded checkpoint: the state, the base key's data, its step and its sidecar's ``run`` record."""

    state: Any
    key_data: np.ndarray
    step: int
    run: dict[str, Any]
    path: Path


def _fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(directory: Path) -> None:
    # The renames themselves must survive a power cut too, not only a killed process.
    try:
        _fsync_file(directory)
    except OSError:
        pass  # not every platform can open a directory


def save_checkpoint(
    directory: Path, state: Any, base_key: jax.Array, step: int, keep: int = 3, run: Mapping[str, Any] | None = None
) -> Path:
    """Writes the state at ``step`` (with ``run`` in its sidecar); keeps the newest ``keep`` checkpoints."""
    directory.mkdir(parents=True, exist_ok=True)
    leaves = jax.tree_util.tree_leaves(state)
    arrays = {f"leaf_{i:05d}": np.asarray(x) for i, x in enumerate(leaves)}
    arrays["base_key"] = np.asarray(jax.random.key_data(base_key)) if _is_typed_key(base_key) else np.asarray(base_key)
    path = directory / f"ckpt_{step:08d}.npz"
    tmp = directory / f".ckpt_{step:08d}.tmp.npz"
    with open(tmp, "wb") as f:
        np.savez(f, **arrays)
        f.flush()
        os.fsync(f.fileno())
    meta = {"step": step, "leaves": len(leaves), "sha256": sha256_of(tmp), "run": dict(run or {})}
    meta_tmp = directory / f".ckpt_{step:08d}.tmp.json"
    meta_tmp.write_text(json.dumps(meta) + "\n")
    _fsync_file(meta_tmp)
    os.replace(meta_tmp, path.with_suffix(".json"))
    os.replace(tmp, path)
    _fsync_dir(directory)
    for old in list_checkpoints(directory)[:-keep]:
        old.unlink(missing_ok=True)
        old.with_suffix(".json").unlink(missing_ok=True)
    _remove_strays(directory)
    return path


def _remove_strays(directory: Path) -> None:
    """Deletes what an interrupted save or rotation left: temporary files, sidecars without an ``.npz``."""
    for p in directory.iterdir():
        if _TEMPORARY.match(p.name) or (_SIDECAR.match(p.name) and not p.with_suffix(".npz").exists()):
            p.unlink(missing_ok=True)


def _is_typed_key(key: Any) -> bool:
    return hasattr(key, "dtype") and jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key)


def list_checkpoints(directory: Path) -> list[Path]:
    """Checkpoint files, oldest first."""
    if not directory.is_dir():
        return []
    return sorted((p for p in directory.iterdir() if _NAME.match(p.name)), key=lambda p: p.name)


def _load_one(path: Path, template: Any) -> Checkpoint:
    try:
        meta = json.loads(path.with_suffix(".json").read_text())
    except FileNotFoundError:
        raise ValueError(f"its sidecar {path.with_suffix('.json').name} is missing") from None
    if not isinstance(meta, dict):
        raise ValueError("its sidecar is not a JSON object")
    if sha256_of(path) != meta["sha256"]:
        raise ValueError("checksum mismatch")
    leaves, treedef = jax.tree_util.tree_flatten(template)
    with np.load(path, allow_pickle=False) as data:
        if meta["leaves"] != len(leaves):
            raise ValueError(f"{meta['leaves']} leaves, the config expects {len(leaves)}")
        loaded = []
        for i, ref in enumerate(leaves):
            arr = data[f"leaf_{i:05d}"]
            if arr.shape != np.shape(ref) or arr.dtype != np.asarray(ref).dtype:
                raise ValueError(f"leaf {i} is {arr.shape} {arr.dtype}, expected {np.shape(ref)}")
            loaded.append(jax.numpy.asarray(arr))
        key = np.array(data["base_key"])
    return Checkpoint(jax.tree_util.tree_unflatten(treedef, loaded), key, int(meta["step"]), dict(meta.get("run", {})), path)


def _warn(message: str) -> None:
    warnings.warn(message, stacklevel=3)


def latest_checkpoint(directory: Path, template: Any, on_skip: Callable[[str], None] = _warn) -> Checkpoint | None:
    """The newest valid checkpoint, or None if there is none.

    A checkpoint that fails its checksum, lacks its sidecar or does not fit
    ``template`` is reported through ``on_skip`` (a warning by default) and the
    previous one is tried.
    """
    for path in reversed(list_checkpoints(directory)):
        try:
            return _load_one(path, template)
        except (OSError, ValueError, KeyError, TypeError, zipfile.BadZipFile) as exc:
            on_skip(f"{path}: unusable checkpoint ({exc}); falling back to the previous one")
    return None


def load_latest_checkpoint(directory: Path, template: Any) -> tuple[Any, np.ndarray, int] | None:
    """(state, base key data, step) of the newest valid checkpoint, or None (see :func:`latest_checkpoint`)."""
    found = latest_checkpoint(directory, template)
    return None if found is None else (found.state, found.key_data, found.step)
