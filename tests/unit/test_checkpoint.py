"""Checkpoint IO: bit-exact round trips, and every kind of bad file refused with a clear line."""

from __future__ import annotations

import json
import pickle
import struct
from pathlib import Path

import pytest
import torch
from safetensors.torch import save as st_save
from torch import nn

from hmpzoo.utils.files import sha256_file
from hmpzoo.zoo.checkpoint import (
    CONFIG_NAME,
    WEIGHTS_NAME,
    CheckpointError,
    inspect_safetensors,
    load_module,
    load_pretrained,
    module_state,
    save_module,
    save_pretrained,
)


def _tensors() -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    return {
        "a.weight": torch.randn(4, 3, generator=g),
        "a.bias": torch.randn(3, generator=g, dtype=torch.float64),
        "half": torch.randn(5, generator=g).to(torch.bfloat16),
        "count": torch.arange(7, dtype=torch.int64),
        "mask": torch.tensor([True, False, True]),
        "empty": torch.zeros(0, 2),
        "scalar": torch.tensor(3.5),
    }


def _bytes(t: torch.Tensor) -> bytes:
    return t.reshape(-1).view(torch.uint8).numpy().tobytes()


def _write_raw(path: Path, header: dict, data: bytes, pad_to: int | None = None) -> None:
    """A safetensors file written by hand: 8-byte LE length, JSON header, data."""
    raw = json.dumps(header).encode()
    if pad_to is not None:
        raw = raw + b" " * (pad_to - len(raw))
    path.write_bytes(struct.pack("<Q", len(raw)) + raw + data)


def _ckpt(tmp_path: Path, blob: bytes) -> Path:
    d = tmp_path / "ckpt"
    d.mkdir(exist_ok=True)
    (d / CONFIG_NAME).write_text("{}")
    (d / WEIGHTS_NAME).write_bytes(blob)
    return d


def test_round_trip_is_bit_exact_and_hashes_match(tmp_path: Path) -> None:
    t = _tensors()
    cfg = {"model_type": "toy", "dims": [1, 2], "nested": {"x": 0.1}}
    hashes = save_pretrained(tmp_path / "m", cfg, t)
    assert hashes == {
        CONFIG_NAME: sha256_file(tmp_path / "m" / CONFIG_NAME),
        WEIGHTS_NAME: sha256_file(tmp_path / "m" / WEIGHTS_NAME),
    }
    expected = {k: (tuple(v.shape), v.dtype) for k, v in t.items()}
    cfg2, t2 = load_pretrained(tmp_path / "m", expected=expected)
    assert cfg2 == cfg
    assert set(t2) == set(t)
    for k in t:
        assert t2[k].dtype == t[k].dtype and t2[k].shape == t[k].shape
        assert _bytes(t2[k]) == _bytes(t[k])
    # No temporary files left behind; saving again is deterministic.
    assert sorted(p.name for p in (tmp_path / "m").iterdir()) == [CONFIG_NAME, WEIGHTS_NAME]
    assert save_pretrained(tmp_path / "m", cfg, t) == hashes


def test_shared_storage_and_views_are_saved(tmp_path: Path) -> None:
    w = torch.randn(4, 4)
    save_pretrained(tmp_path, {}, {"w": w, "tied": w, "view": w[:, 1]})
    _, t = load_pretrained(tmp_path)
    assert torch.equal(t["tied"], w) and torch.equal(t["view"], w[:, 1])


def test_inspect_reports_header(tmp_path: Path) -> None:
    save_pretrained(tmp_path, {}, {"x": torch.zeros(2, 3), "y": torch.zeros(4, dtype=torch.int32)})
    info = inspect_safetensors(tmp_path / WEIGHTS_NAME)
    assert info["tensors"]["x"]["shape"] == (2, 3) and info["tensors"]["x"]["dtype"] == torch.float32
    assert info["tensors"]["y"]["dtype"] == torch.int32
    assert info["file_bytes"] == (tmp_path / WEIGHTS_NAME).stat().st_size


def test_header_length_starting_like_a_pickle_is_still_accepted(tmp_path: Path) -> None:
    # A header of 0x0280 bytes starts the file with b"\x80\x02", a pickle's magic.
    data = torch.arange(3, dtype=torch.float32).numpy().tobytes()
    _write_raw(tmp_path / "ok.safetensors", {"x": {"dtype": "F32", "shape": [3], "data_offsets": [0, 12]}}, data, 640)
    assert (tmp_path / "ok.safetensors").read_bytes()[:2] == b"\x80\x02"
    assert inspect_safetensors(tmp_path / "ok.safetensors")["tensors"]["x"]["shape"] == (3,)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_weights_refused_on_save_and_load(tmp_path: Path, bad: float) -> None:
    x = torch.ones(3)
    x[1] = bad
    with pytest.raises(CheckpointError, match="'x' holds 1 NaN or Inf"):
        save_pretrained(tmp_path / "s", {}, {"x": x})
    assert not (tmp_path / "s" / WEIGHTS_NAME).exists()
    d = _ckpt(tmp_path, st_save({"x": x}))
    with pytest.raises(CheckpointError, match="NaN or Inf"):
        load_pretrained(d)


def test_torch_save_payload_refused(tmp_path: Path) -> None:
    d = tmp_path / "ckpt"
    d.mkdir()
    (d / CONFIG_NAME).write_text("{}")
    torch.save({"x": torch.ones(2)}, d / WEIGHTS_NAME)
    with pytest.raises(CheckpointError, match=r"model\.safetensors: is a zip archive .*refused"):
        load_pretrained(d)


def test_raw_pickle_payload_refused(tmp_path: Path) -> None:
    d = _ckpt(tmp_path, pickle.dumps({"x": [1.0, 2.0]}, protocol=4))
    with pytest.raises(CheckpointError, match="is a pickle, not safetensors"):
        load_pretrained(d)
    with pytest.raises(CheckpointError, match="is a pickle"):
        inspect_safetensors(d / WEIGHTS_NAME)


@pytest.mark.parametrize("name", ["pytorch_model.bin", "model.pt", "weights.pkl", "x.ckpt"])
def test_pickle_weight_files_refused(tmp_path: Path, name: str) -> None:
    save_pretrained(tmp_path, {}, {"x": torch.ones(1)})
    (tmp_path / name).write_bytes(pickle.dumps(1))
    with pytest.raises(CheckpointError, match=f"holds {name}: pickle-based weight files are refused"):
        load_pretrained(tmp_path)
    with pytest.raises(CheckpointError, match="may hold pickles and are refused"):
        load_pretrained(tmp_path / name)


def test_missing_files(tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match="no such checkpoint folder"):
        load_pretrained(tmp_path / "nope")
    (tmp_path / CONFIG_NAME).write_text("{}")
    with pytest.raises(CheckpointError, match="no model.safetensors"):
        load_pretrained(tmp_path)


def test_bad_config_json(tmp_path: Path) -> None:
    save_pretrained(tmp_path, {"a": 1}, {"x": torch.ones(1)})
    (tmp_path / CONFIG_NAME).write_text('{"a": 1, "a": 2}')
    with pytest.raises(CheckpointError, match="duplicate key 'a'"):
        load_pretrained(tmp_path)
    (tmp_path / CONFIG_NAME).write_text('{"a": NaN}')
    with pytest.raises(CheckpointError, match="NaN is not valid JSON"):
        load_pretrained(tmp_path)
    (tmp_path / CONFIG_NAME).write_text("[1]")
    with pytest.raises(CheckpointError, match="must hold a JSON object"):
        load_pretrained(tmp_path)
    with pytest.raises(CheckpointError, match="not JSON-serialisable"):
        save_pretrained(tmp_path, {"a": float("nan")}, {"x": torch.ones(1)})


F32x3 = torch.arange(3, dtype=torch.float32).numpy().tobytes()


@pytest.mark.parametrize(
    ("header", "data", "message"),
    [
        # data_offsets claim more bytes than shape x itemsize
        ({"x": {"dtype": "F32", "shape": [2], "data_offsets": [0, 12]}}, F32x3, "header says 12 bytes, but F32"),
        # offsets beyond the end of the file
        ({"x": {"dtype": "F32", "shape": [6], "data_offsets": [0, 24]}}, F32x3, "outside the 12-byte data"),
        # trailing bytes nobody accounts for
        ({"x": {"dtype": "F32", "shape": [2], "data_offsets": [0, 8]}}, F32x3, "cover 8 bytes but the file holds 12"),
        # a gap between tensors
        (
            {
                "x": {"dtype": "F32", "shape": [1], "data_offsets": [0, 4]},
                "y": {"dtype": "F32", "shape": [1], "data_offsets": [8, 12]},
            },
            F32x3,
            "starts at byte 8, expected 4",
        ),
        # two tensors on the same bytes
        (
            {
                "x": {"dtype": "F32", "shape": [3], "data_offsets": [0, 12]},
                "y": {"dtype": "F32", "shape": [3], "data_offsets": [0, 12]},
            },
            F32x3,
            "gap or overlap",
        ),
        ({"x": {"dtype": "F99", "shape": [3], "data_offsets": [0, 12]}}, F32x3, "unknown dtype 'F99'"),
        ({"x": {"dtype": "F32", "shape": [-3], "data_offsets": [0, 12]}}, F32x3, "is not a list of sizes"),
        ({"x": {"dtype": "F32", "shape": [3]}}, F32x3, "entry must have dtype, shape, data_offsets"),
        ({"__metadata__": {"a": 1}}, b"", "__metadata__ must map strings to strings"),
    ],
)
def test_lying_headers_refused(tmp_path: Path, header: dict, data: bytes, message: str) -> None:
    _write_raw(tmp_path / "bad.safetensors", header, data)
    with pytest.raises(CheckpointError, match=message):
        inspect_safetensors(tmp_path / "bad.safetensors")
    d = _ckpt(tmp_path, (tmp_path / "bad.safetensors").read_bytes())
    with pytest.raises(CheckpointError, match=message):
        load_pretrained(d)


def test_header_length_lies(tmp_path: Path) -> None:
    blob = bytearray(st_save({"x": torch.ones(3)}))
    p = tmp_path / "f.safetensors"
    p.write_bytes(struct.pack("<Q", len(blob) * 10) + blob[8:])
    with pytest.raises(CheckpointError, match="does not fit a file of"):
        inspect_safetensors(p)
    p.write_bytes(struct.pack("<Q", 2**63) + blob[8:])
    with pytest.raises(CheckpointError, match="does not fit a file of"):
        inspect_safetensors(p)
    p.write_bytes(b"\x01\x02")
    with pytest.raises(CheckpointError, match="only 2 bytes"):
        inspect_safetensors(p)
    # header shorter than stated: the JSON is cut
    (n,) = struct.unpack("<Q", bytes(blob[:8]))
    p.write_bytes(struct.pack("<Q", n - 5) + blob[8:])
    with pytest.raises(CheckpointError, match="not valid JSON|outside|cover"):
        inspect_safetensors(p)


def test_expected_keys_shapes_dtypes(tmp_path: Path) -> None:
    save_pretrained(tmp_path, {}, {"w": torch.zeros(3, 4), "b": torch.zeros(4)})
    ok = {"w": ((3, 4), torch.float32), "b": ((4,), torch.float32)}
    load_pretrained(tmp_path, expected=ok)
    with pytest.raises(CheckpointError, match="tensor 'w' has shape \\(3, 4\\), the model expects \\(4, 3\\)"):
        load_pretrained(tmp_path, expected={**ok, "w": ((4, 3), torch.float32)})
    with pytest.raises(CheckpointError, match="tensor 'b' has dtype torch.float32, the model expects torch.float64"):
        load_pretrained(tmp_path, expected={**ok, "b": ((4,), torch.float64)})
    with pytest.raises(CheckpointError, match="missing c"):
        load_pretrained(tmp_path, expected={**ok, "c": ((1,), torch.float32)})
    with pytest.raises(CheckpointError, match="unexpected b"):
        load_pretrained(tmp_path, expected={"w": ok["w"]})


class _Toy(nn.Module):
    def __init__(self, width: int) -> None:
        super().__init__()
        self.width = width
        self.lin = nn.Linear(2, width)
        self.register_buffer("steps", torch.zeros((), dtype=torch.int64))

    @classmethod
    def from_config(cls, config: dict) -> _Toy:
        if not isinstance(config.get("width"), int):
            raise ValueError("width must be an int")
        return cls(config["width"])


def test_save_and_load_module(tmp_path: Path) -> None:
    m = _Toy(5)
    m.steps += 3
    save_module(tmp_path, m, {"width": 5})
    m2 = load_module(_Toy, tmp_path)
    assert module_state(m2) == module_state(m)
    for k, v in m.state_dict().items():
        assert torch.equal(v, m2.state_dict()[k])
    (tmp_path / CONFIG_NAME).write_text('{"width": 6}')
    with pytest.raises(CheckpointError, match="'lin.weight' has shape \\(5, 2\\), the model expects \\(6, 2\\)"):
        load_module(_Toy, tmp_path)
    (tmp_path / CONFIG_NAME).write_text('{"width": "x"}')
    with pytest.raises(CheckpointError, match="not a valid _Toy config: width must be an int"):
        load_module(_Toy, tmp_path)
