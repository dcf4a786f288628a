"""Checkpoints: brax's PPO format plus a manifest that makes them verifiable.

Each checkpoint is a folder ``<root>/<step:012d>/`` written by brax's
``brax.training.agents.ppo.checkpoint.save`` (an orbax PyTree of the
``(normalizer, policy, value)`` parameters and ``ppo_network_config.json``),
so ``brax.training.agents.ppo.checkpoint.load_policy`` reads it. After brax
has written it, :func:`save` adds ``manifest.json`` last: the global
environment step, any extra metadata and the SHA-256 of every file. A folder
without a manifest is an unfinished save (the process died while writing) and
is never used; a folder whose files do not match their manifest is corrupted
and loading it raises :class:`CheckpointError` naming the file. Nothing is
ever deleted here.

What is saved: normalizer statistics, policy and value parameters and the
step. Brax 0.14.2's ``ppo.train`` exposes no optimizer state to its callbacks
(``policy_params_fn`` receives the parameters only), so a resumed run starts
Adam's moment estimates afresh.
"""

from __future__ import annotations

import hashlib
import json
import pathlib
from typing import Any

__all__ = ["CheckpointError", "save", "complete_checkpoints", "latest", "load", "verify",
           "run_folder", "MANIFEST"]

MANIFEST = "manifest.json"
_STEP_DIGITS = 12  # brax names checkpoint folders f"{step:012d}"


class CheckpointError(ValueError):
    """A checkpoint is missing, unfinished or corrupted (the message says which file)."""


def _sha256(path: pathlib.Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _files(folder: pathlib.Path) -> list[pathlib.Path]:
    return sorted(p for p in folder.rglob("*") if p.is_file() and p.name != MANIFEST)


def save(root: str | pathlib.Path, step: int, params: Any, network_config: Any,
         meta: dict[str, Any] | None = None) -> pathlib.Path:
    """Write checkpoint ``step`` under ``root`` and return its folder.

    ``params``: brax's ``(normalizer_params, policy_params, value_params)``.
    ``network_config``: ``brax...ppo.checkpoint.network_config(...)``.
    ``meta``: JSON-serializable extras stored in the manifest.
    """
    from brax.training.agents.ppo import checkpoint as ppo_checkpoint

    if int(step) < 0:
        raise ValueError(f"step must be >= 0, got {step!r}")
    root = pathlib.Path(root).resolve()  # orbax refuses relative paths
    ppo_checkpoint.save(root, int(step), params, network_config)
    folder = root / f"{int(step):0{_STEP_DIGITS}d}"
    files = {p.relative_to(folder).as_posix(): _sha256(p) for p in _files(folder)}
    manifest = {"step": int(step), "files": files, "meta": meta or {}}
    tmp = folder / (MANIFEST + ".tmp")
    tmp.write_text(json.dumps(manifest, indent=1, sort_keys=True))
    tmp.replace(folder / MANIFEST)  # atomic: the manifest appears whole or not at all
    return folder


def run_folder(checkpoint: str | pathlib.Path) -> pathlib.Path:
    """The run folder a checkpoint belongs to: ``<run>/<checkpoints|final>/<step>``."""
    return pathlib.Path(checkpoint).parent.parent


def complete_checkpoints(root: str | pathlib.Path) -> list[pathlib.Path]:
    """Checkpoint folders under ``root`` that have a manifest, by increasing step."""
    root = pathlib.Path(root)
    if not root.is_dir():
        return []
    found = [p for p in root.iterdir()
             if p.is_dir() and p.name.isdigit() and len(p.name) == _STEP_DIGITS
             and (p / MANIFEST).is_file()]
    return sorted(found, key=lambda p: int(p.name))


def latest(root: str | pathlib.Path) -> pathlib.Path:
    """The complete checkpoint with the largest step (``CheckpointError`` if none)."""
    found = complete_checkpoints(root)
    if not found:
        raise CheckpointError(f"no complete checkpoint (a folder with {MANIFEST}) under {root}")
    return found[-1]


def verify(folder: str | pathlib.Path) -> dict[str, Any]:
    """Check every file of checkpoint ``folder`` against its manifest; return the manifest."""
    folder = pathlib.Path(folder)
    if not folder.is_dir():
        raise CheckpointError(f"checkpoint {folder} does not exist")
    path = folder / MANIFEST
    if not path.is_file():
        raise CheckpointError(f"checkpoint {folder} has no {MANIFEST}: its save did not finish")
    try:
        manifest = json.loads(path.read_text())
        files = manifest["files"]
        step = int(manifest["step"])
    except (ValueError, KeyError, TypeError) as exc:
        raise CheckpointError(f"checkpoint {folder}: {MANIFEST} is unreadable ({exc})") from exc
    if not files:
        raise CheckpointError(f"checkpoint {folder}: {MANIFEST} lists no files")
    for name, digest in files.items():
        file = folder / name
        if not file.is_file():
            raise CheckpointError(f"checkpoint {folder}: file {name} is missing")
        if _sha256(file) != digest:
            raise CheckpointError(f"checkpoint {folder}: file {name} is corrupted "
                                  "(its SHA-256 differs from the manifest)")
    extra = sorted(set(p.relative_to(folder).as_posix() for p in _files(folder)) - set(files))
    if extra:
        raise CheckpointError(f"checkpoint {folder}: files not in the manifest: {extra}")
    manifest["step"] = step
    return manifest


def load(folder: str | pathlib.Path) -> tuple[list[Any], dict[str, Any]]:
    """``(params, manifest)`` of a verified checkpoint; ``CheckpointError`` otherwise.

    ``params`` is brax's ``[normalizer_params, policy_params, value_params]``
    with numpy leaves.
    """
    from brax.training.agents.ppo import checkpoint as ppo_checkpoint

    manifest = verify(folder)
    try:
        params = ppo_checkpoint.load(pathlib.Path(folder).resolve())
    except Exception as exc:  # orbax raises many types for unreadable data
        raise CheckpointError(f"checkpoint {folder} failed to load: {exc}") from exc
    return params, manifest
