"""Checkpoint directories: round trip, atomic replacement, tamper and truncation detection."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from policylab import checkpoint as ckpt
from policylab.errors import CheckpointError


def _files():
    return {
        "w.safetensors": ckpt.encode_tensors({"a": torch.arange(6.0).reshape(2, 3)}),
        "x.npz": ckpt.encode_arrays({"m": np.ones(3)}),
        "o.pt": ckpt.encode_torch({"state": {0: {"step": torch.tensor(3.0)}}, "lr": 0.1}),
        "meta.json": ckpt.encode_json({"k": [1, 2]}),
    }


def test_round_trip(tmp_path):
    ckpt.write_dir(tmp_path / "c", _files())
    r = ckpt.CheckpointReader(tmp_path / "c")
    assert torch.equal(r.tensors("w.safetensors")["a"], torch.arange(6.0).reshape(2, 3))
    np.testing.assert_array_equal(r.arrays("x.npz")["m"], np.ones(3))
    assert r.torch("o.pt")["lr"] == 0.1
    assert r.json("meta.json") == {"k": [1, 2]}


def test_replace_leaves_no_temporaries(tmp_path):
    ckpt.write_dir(tmp_path / "c", _files())
    ckpt.write_dir(tmp_path / "c", {"meta.json": ckpt.encode_json({"k": 2})})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c"]
    assert ckpt.CheckpointReader(tmp_path / "c").json("meta.json") == {"k": 2}


def test_crash_between_renames_is_recovered(tmp_path):
    ckpt.write_dir(tmp_path / "c", _files())
    (tmp_path / "c").rename(tmp_path / "c.old")  # what a crash mid-swap leaves
    assert ckpt.resolve(tmp_path / "c").name == "c.old"


def test_truncated_file_is_detected(tmp_path):
    ckpt.write_dir(tmp_path / "c", _files())
    f = tmp_path / "c" / "w.safetensors"
    f.write_bytes(f.read_bytes()[:-7])
    with pytest.raises(CheckpointError, match="truncated or modified"):
        ckpt.CheckpointReader(tmp_path / "c").tensors("w.safetensors")


def test_tampered_file_is_detected(tmp_path):
    ckpt.write_dir(tmp_path / "c", _files())
    f = tmp_path / "c" / "meta.json"
    f.write_text('{"k": 3}\n')
    with pytest.raises(CheckpointError, match="checksum mismatch"):
        ckpt.CheckpointReader(tmp_path / "c").json("meta.json")


def test_missing_file_and_dir(tmp_path):
    ckpt.write_dir(tmp_path / "c", _files())
    (tmp_path / "c" / "x.npz").unlink()
    with pytest.raises(CheckpointError, match="incomplete"):
        ckpt.CheckpointReader(tmp_path / "c").arrays("x.npz")
    with pytest.raises(CheckpointError, match="does not exist"):
        ckpt.CheckpointReader(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(CheckpointError, match="has no manifest.json"):
        ckpt.CheckpointReader(tmp_path / "empty")


def test_pickle_payload_is_refused(tmp_path):
    class Evil:
        def __reduce__(self):
            return (print, ("pwned",))

    import io

    buf = io.BytesIO()
    torch.save({"x": Evil()}, buf)
    ckpt.write_dir(tmp_path / "c", {"o.pt": buf.getvalue()})
    with pytest.raises(CheckpointError, match="refused without unpickling"):
        ckpt.CheckpointReader(tmp_path / "c").torch("o.pt")


def test_object_arrays_refused():
    with pytest.raises(TypeError, match="without pickle"):
        ckpt.encode_arrays({"o": np.array([object()])})


def test_written_files_get_the_usual_mode(tmp_path):
    import os
    import stat

    umask = os.umask(0)
    os.umask(umask)
    ckpt.atomic_write_text(tmp_path / "f.txt", "x")
    assert stat.S_IMODE((tmp_path / "f.txt").stat().st_mode) == 0o666 & ~umask
    ckpt.write_dir(tmp_path / "c", _files())
    assert stat.S_IMODE((tmp_path / "c").stat().st_mode) == 0o777 & ~umask
