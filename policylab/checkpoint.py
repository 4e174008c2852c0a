"""Checkpoint directories: atomic, checksummed, and never unpickled.

A checkpoint is a directory of plain files: ``config.json`` (algorithm, config, spaces),
``*.safetensors`` (weights), ``*.npz`` (NumPy arrays, loaded with ``allow_pickle=False``),
``*.pt`` (optimizer states, loaded with ``torch.load(weights_only=True)``), ``*.json``, and
``manifest.json`` — the size and SHA-256 of every other file, written last.

Writes are atomic: everything goes to a fresh sibling directory which then replaces the old one
by two renames; a crash between them leaves ``<dir>.old``, which :func:`resolve` still finds.
Reads verify the manifest, so a truncated or edited file gives one clear sentence.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import shutil
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load as st_load
from safetensors.torch import save as st_save

from policylab.errors import CheckpointError
from policylab.io import _UMASK, atomic_write_bytes, atomic_write_text  # noqa: F401 (re-export)

MANIFEST = "manifest.json"
FORMAT = 1


# ---------------------------------------------------------------------------- encoders
def encode_tensors(tensors: Mapping[str, torch.Tensor]) -> bytes:
    """Safetensors bytes of a flat name → tensor mapping (contiguous CPU copies)."""
    # clones: parameters may be views of one flat buffer, which safetensors refuses to save
    return st_save({k: v.detach().cpu().clone(memory_format=torch.contiguous_format)
                    for k, v in tensors.items()})


COMPRESS_BYTES = 1 << 16
"""``.npz`` files holding a uint8 or bool array of at least this size are deflated: stored
frames (a MinAtar replay's boolean grids: 80 MB for 100,000 transitions) shrink ~50×, floats
would barely shrink and only cost the time."""


def encode_arrays(arrays: Mapping[str, np.ndarray]) -> bytes:
    """``.npz`` bytes (deflated where :data:`COMPRESS_BYTES` says); object arrays are refused so
    the file never needs pickle. ``np.load`` reads either form."""
    buf = io.BytesIO()
    clean = {}
    for k, v in arrays.items():
        a = np.asarray(v)
        if a.dtype == object:
            raise TypeError(f"array {k!r} has dtype object and cannot be saved without pickle")
        clean[k] = a
    frames = any(a.dtype in (np.uint8, np.bool_) and a.nbytes >= COMPRESS_BYTES
                 for a in clean.values())
    (np.savez_compressed if frames else np.savez)(buf, **clean)
    return buf.getvalue()


def encode_torch(obj: Any) -> bytes:
    """``torch.save`` bytes of tensors/containers that ``weights_only=True`` can read back."""
    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()


def encode_json(obj: Any) -> bytes:
    return (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode()


# ---------------------------------------------------------------------------- directories
def write_dir(path: str | Path, files: Mapping[str, bytes]) -> Path:
    """Atomically replace directory ``path`` with ``files`` plus a manifest."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.tmp-", dir=path.parent))
    try:
        os.chmod(tmp, 0o777 & ~_UMASK)
        manifest = {"format": FORMAT, "files": {}}
        for name, data in files.items():
            (tmp / name).parent.mkdir(parents=True, exist_ok=True)
            with open(tmp / name, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
            manifest["files"][name] = {"size": len(data),
                                       "sha256": hashlib.sha256(data).hexdigest()}
        (tmp / MANIFEST).write_bytes(encode_json(manifest))
        old = path.with_name(path.name + ".old")
        if old.exists():
            shutil.rmtree(old)
        if path.exists():
            os.replace(path, old)
        os.replace(tmp, path)
        if old.exists():
            shutil.rmtree(old)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return path


def resolve(path: str | Path) -> Path:
    """The checkpoint directory for ``path``: itself, its ``checkpoint/``, or a leftover ``.old``.
    """
    p = Path(path)
    for cand in (p, p / "checkpoint", p.with_name(p.name + ".old"), p / "checkpoint.old"):
        if (cand / MANIFEST).is_file():
            return cand
    if not p.exists():
        raise CheckpointError(
            f"no checkpoint at {str(p)!r}: the path does not exist; pass a directory written by "
            "agent.save() or `policylab train --run-dir`."
        )
    raise CheckpointError(
        f"no checkpoint at {str(p)!r}: it has no {MANIFEST}; pass a directory written by "
        "agent.save() or `policylab train --run-dir` (an interrupted first save leaves none)."
    )


class CheckpointReader:
    """Verified access to the files of one checkpoint directory."""

    def __init__(self, path: str | Path) -> None:
        self.path = resolve(path)
        try:
            manifest = json.loads((self.path / MANIFEST).read_text())
            self._files = dict(manifest["files"])
        except (ValueError, KeyError, TypeError):
            raise CheckpointError(
                f"checkpoint {str(self.path)!r} has a corrupted {MANIFEST}; save the agent again."
            ) from None

    def has(self, name: str) -> bool:
        return name in self._files

    def read(self, name: str) -> bytes:
        """The bytes of ``name`` after checking its size and checksum."""
        where = str(self.path)
        if name not in self._files:
            raise CheckpointError(
                f"checkpoint {where!r} has no {name!r}; it was written by another version or "
                "algorithm — save it again."
            )
        f = self.path / name
        if not f.is_file():
            raise CheckpointError(
                f"checkpoint {where!r} is incomplete: {name!r} is missing; restore the file or "
                "save the agent again."
            )
        data = f.read_bytes()
        entry = self._files[name]
        if len(data) != entry.get("size") or hashlib.sha256(data).hexdigest() != entry.get(
                "sha256"):
            raise CheckpointError(
                f"checkpoint file {str(f)!r} was truncated or modified after it was written "
                "(checksum mismatch); restore it or save the agent again."
            )
        return data

    def json(self, name: str) -> Any:
        try:
            return json.loads(self.read(name))
        except ValueError:
            raise CheckpointError(
                f"checkpoint file {str(self.path / name)!r} is not valid JSON; save it again."
            ) from None

    def tensors(self, name: str) -> dict[str, torch.Tensor]:
        try:
            return st_load(self.read(name))
        except CheckpointError:
            raise
        except Exception:
            raise CheckpointError(
                f"checkpoint file {str(self.path / name)!r} is not a valid safetensors file; "
                "save it again."
            ) from None

    def arrays(self, name: str) -> dict[str, np.ndarray]:
        try:
            with np.load(io.BytesIO(self.read(name)), allow_pickle=False) as z:
                return {k: z[k] for k in z.files}
        except CheckpointError:
            raise
        except Exception:
            raise CheckpointError(
                f"checkpoint file {str(self.path / name)!r} is not a valid .npz archive; "
                "save it again."
            ) from None

    def torch(self, name: str) -> Any:
        try:
            return torch.load(io.BytesIO(self.read(name)), weights_only=True)
        except CheckpointError:
            raise
        except Exception:
            raise CheckpointError(
                f"checkpoint file {str(self.path / name)!r} holds something other than plain "
                "tensors (refused without unpickling); save it again."
            ) from None
