"""Checkpoint IO: a checkpoint is a folder holding `config.json` + `model.safetensors`, nothing else.

Loading is strict and never unpickles anything:

- the safetensors header is parsed and validated here, byte by byte, before the
  safetensors library sees the file (`inspect_safetensors`): header length sane
  against the file size, a JSON object, known dtypes, data offsets contiguous,
  in bounds and equal to shape x itemsize, and together covering the file exactly;
- a pickle or zip payload (what `torch.save` writes), a `.pt`/`.bin`/`.pkl`/...
  file in the folder, NaN or Inf weights, missing or unexpected keys, and shapes
  or dtypes other than the expected ones are refused with one `CheckpointError`
  line that names the file and the tensor. The one dtype difference accepted is a
  float16 or bfloat16 tensor where the model holds float32 (weights shipped at half
  size, `hmpzoo zoo add --fp16`): it is cast up to float32 on load.

Saving writes each file to a temporary file in the same folder and renames it
into place, so a reader never sees half a file.

Model classes that want `save_module` / `load_module` provide
`from_config(config: dict) -> Module` (the config is what `config.json` holds).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import struct
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

import torch
from pydantic import ValidationError
from torch import Tensor, nn

from hmpzoo.utils.files import atomic_write_bytes

CONFIG_NAME = "config.json"
WEIGHTS_NAME = "model.safetensors"
MAX_HEADER_BYTES = 100_000_000  # the safetensors library's own limit
MAX_CONFIG_BYTES = 10_000_000
# Weight formats refused on sight: all of them are (or may be) pickle-based.
PICKLE_SUFFIXES = (".pt", ".pth", ".bin", ".pkl", ".pickle", ".ckpt", ".tar", ".zip", ".joblib", ".npy")

# safetensors dtype name -> (torch dtype, bytes per element)
DTYPES: dict[str, tuple[torch.dtype, int]] = {
    "F64": (torch.float64, 8),
    "F32": (torch.float32, 4),
    "F16": (torch.float16, 2),
    "BF16": (torch.bfloat16, 2),
    "I64": (torch.int64, 8),
    "I32": (torch.int32, 4),
    "I16": (torch.int16, 2),
    "I8": (torch.int8, 1),
    "U8": (torch.uint8, 1),
    "BOOL": (torch.bool, 1),
}
_NAME_OF = {dt: name for name, (dt, _) in DTYPES.items()}
# stored dtype -> the model dtype it is cast up to on load; every other mismatch is refused
UPCASTS: dict[torch.dtype, torch.dtype] = {torch.float16: torch.float32, torch.bfloat16: torch.float32}

Expected = Mapping[str, tuple[tuple[int, ...], torch.dtype]]


class CheckpointError(ValueError):
    """A checkpoint that cannot be trusted or does not fit; str() is one line for the user."""


# ----------------------------------------------------------------------------- hashing, atomic write


# ----------------------------------------------------------------------------- header validation


def _sniff(head: bytes) -> str | None:
    """Name a known non-safetensors format from the first bytes, or None."""
    if head[:4] == b"PK\x03\x04":
        return "a zip archive (the torch.save format, which holds a pickle)"
    if len(head) >= 2 and head[0] == 0x80 and 2 <= head[1] <= 5:
        return "a pickle"
    if head[:6] == b"\x93NUMPY":
        return "a numpy .npy file"
    return None


def _not_safetensors(name: str, head: bytes, why: str) -> CheckpointError:
    kind = _sniff(head)
    if kind is not None:
        return CheckpointError(f"{name}: is {kind}, not safetensors; pickle-based weights are refused")
    return CheckpointError(f"{name}: not a valid safetensors file: {why}")


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in pairs:
        if k in out:
            raise ValueError(f"duplicate key {k!r}")
        out[k] = v
    return out


def _reject_constant(c: str) -> Any:
    raise ValueError(f"{c} is not valid JSON")


def _parse_json(data: bytes) -> Any:
    return json.loads(data.decode("utf-8"), object_pairs_hook=_no_duplicates, parse_constant=_reject_constant)


def _validate_header(name: str, head: bytes, file_size: int) -> tuple[int, dict[str, Any]]:
    """`head`: the file's first bytes (at least 8 + header length, or the whole file).

    Returns (header length n, parsed header). Raises CheckpointError.
    """
    if file_size < 8 or len(head) < 8:
        raise _not_safetensors(name, head, f"only {file_size} bytes")
    (n,) = struct.unpack("<Q", head[:8])
    if n < 2 or n > MAX_HEADER_BYTES or 8 + n > file_size:
        raise _not_safetensors(name, head, f"header length {n} does not fit a file of {file_size} bytes")
    raw = head[8 : 8 + n]
    if len(raw) < n:
        raise CheckpointError(f"{name}: truncated header")
    if raw[:1] != b"{":
        raise _not_safetensors(name, head, "header is not a JSON object")
    try:
        header = _parse_json(raw)
    except (UnicodeDecodeError, ValueError) as e:
        raise CheckpointError(f"{name}: header is not valid JSON: {e}") from None
    if not isinstance(header, dict):
        raise CheckpointError(f"{name}: header is not a JSON object")
    data_size = file_size - 8 - n
    spans: list[tuple[int, int, str]] = []
    for key, info in header.items():
        if key == "__metadata__":
            if not isinstance(info, dict) or not all(
                isinstance(k, str) and isinstance(v, str) for k, v in info.items()
            ):
                raise CheckpointError(f"{name}: __metadata__ must map strings to strings")
            continue
        if not isinstance(info, dict) or set(info) != {"dtype", "shape", "data_offsets"}:
            raise CheckpointError(f"{name}: tensor {key!r}: entry must have dtype, shape, data_offsets")
        dtype, shape, offsets = info["dtype"], info["shape"], info["data_offsets"]
        if dtype not in DTYPES:
            raise CheckpointError(f"{name}: tensor {key!r}: unknown dtype {dtype!r}")
        if not isinstance(shape, list) or not all(
            isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in shape
        ):
            raise CheckpointError(f"{name}: tensor {key!r}: shape {shape!r} is not a list of sizes")
        if (
            not isinstance(offsets, list)
            or len(offsets) != 2
            or not all(isinstance(o, int) and not isinstance(o, bool) for o in offsets)
            or not 0 <= offsets[0] <= offsets[1] <= data_size
        ):
            raise CheckpointError(f"{name}: tensor {key!r}: data_offsets {offsets!r} outside the {data_size}-byte data")
        nbytes = math.prod(shape) * DTYPES[dtype][1]
        if offsets[1] - offsets[0] != nbytes:
            raise CheckpointError(
                f"{name}: tensor {key!r}: header says {offsets[1] - offsets[0]} bytes, "
                f"but {dtype} {tuple(shape)} needs {nbytes}"
            )
        spans.append((offsets[0], offsets[1], key))
    spans.sort()
    end = 0
    for begin, stop, key in spans:
        if begin != end:
            raise CheckpointError(f"{name}: tensor {key!r} starts at byte {begin}, expected {end} (gap or overlap)")
        end = stop
    if end != data_size:
        raise CheckpointError(f"{name}: tensors cover {end} bytes but the file holds {data_size} bytes of data")
    return n, header


def inspect_safetensors(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Validate a safetensors file's header without loading its data.

    Returns {"tensors": {name: {"dtype": torch.dtype, "shape": tuple, "data_offsets": (a, b)}},
    "metadata": dict[str, str], "header_bytes": n, "file_bytes": size}. Raises CheckpointError.
    """
    path = Path(path)
    name = str(path)
    if not path.is_file():
        raise CheckpointError(f"{name}: no such file")
    size = path.stat().st_size
    with open(path, "rb") as f:
        head = f.read(8)
        if len(head) == 8:
            (n,) = struct.unpack("<Q", head)
            if 8 + n <= size and n <= MAX_HEADER_BYTES:
                head += f.read(n)
    n, header = _validate_header(name, head, size)
    return _describe(header, n, size)


def _describe(header: dict[str, Any], n: int, size: int) -> dict[str, Any]:
    tensors = {
        k: {
            "dtype": DTYPES[v["dtype"]][0],
            "shape": tuple(v["shape"]),
            "data_offsets": tuple(v["data_offsets"]),
        }
        for k, v in header.items()
        if k != "__metadata__"
    }
    return {
        "tensors": tensors,
        "metadata": dict(header.get("__metadata__", {})),
        "header_bytes": n,
        "file_bytes": size,
    }


# ----------------------------------------------------------------------------- folder checks


def _checkpoint_dir(directory: str | os.PathLike[str]) -> Path:
    d = Path(directory)
    if d.is_file():
        if d.suffix.lower() in PICKLE_SUFFIXES:
            raise CheckpointError(
                f"{d}: {d.suffix} weight files may hold pickles and are refused; "
                f"hmpzoo loads only a folder with {CONFIG_NAME} + {WEIGHTS_NAME}"
            )
        raise CheckpointError(f"{d}: is a file; a checkpoint is a folder with {CONFIG_NAME} + {WEIGHTS_NAME}")
    if not d.is_dir():
        raise CheckpointError(f"{d}: no such checkpoint folder")
    bad = sorted(p.name for p in d.iterdir() if p.suffix.lower() in PICKLE_SUFFIXES)
    if bad:
        raise CheckpointError(
            f"{d}: holds {', '.join(bad)}: pickle-based weight files are refused; "
            f"a checkpoint folder holds only {CONFIG_NAME} + {WEIGHTS_NAME}"
        )
    for needed in (CONFIG_NAME, WEIGHTS_NAME):
        if not (d / needed).is_file():
            raise CheckpointError(f"{d}: no {needed}")
    return d


def read_config(directory: str | os.PathLike[str]) -> dict[str, Any]:
    """Parse `config.json` of a checkpoint folder (a JSON object; NaN/duplicate keys refused)."""
    path = Path(directory) / CONFIG_NAME
    if not path.is_file():
        raise CheckpointError(f"{Path(directory)}: no {CONFIG_NAME}")
    if path.stat().st_size > MAX_CONFIG_BYTES:
        raise CheckpointError(f"{path}: larger than {MAX_CONFIG_BYTES} bytes")
    try:
        config = _parse_json(path.read_bytes())
    except (UnicodeDecodeError, ValueError) as e:
        raise CheckpointError(f"{path}: not valid JSON: {e}") from None
    if not isinstance(config, dict):
        raise CheckpointError(f"{path}: must hold a JSON object")
    return config


# ----------------------------------------------------------------------------- save / load


def _check_tensors(tensors: Mapping[str, Tensor], where: str) -> None:
    for key, t in tensors.items():
        if not isinstance(key, str) or not key or key == "__metadata__":
            raise CheckpointError(f"{where}: bad tensor name {key!r}")
        if not isinstance(t, Tensor):
            raise CheckpointError(f"{where}: {key!r} is a {type(t).__name__}, not a tensor")
        if t.dtype not in _NAME_OF:
            raise CheckpointError(f"{where}: {key!r}: dtype {t.dtype} is not supported")
        if t.is_floating_point() and t.numel() and not bool(torch.isfinite(t).all()):
            bad = int((~torch.isfinite(t)).sum())
            raise CheckpointError(f"{where}: tensor {key!r} holds {bad} NaN or Inf values")


def save_pretrained(
    directory: str | os.PathLike[str], config: Mapping[str, Any], tensors: Mapping[str, Tensor]
) -> dict[str, str]:
    """Write `config.json` and `model.safetensors` into `directory` (created), each atomically.

    config: JSON-serialisable (no NaN). tensors: name -> tensor (any device; written
    from CPU copies). Non-finite weights are refused. Returns {file name: sha256 hex}.
    """
    from safetensors.torch import save

    d = Path(directory)
    _check_tensors(tensors, str(d / WEIGHTS_NAME))
    try:
        text = json.dumps(dict(config), indent=2, sort_keys=True, allow_nan=False) + "\n"
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"{d / CONFIG_NAME}: config is not JSON-serialisable: {e}") from None
    # Copies: safetensors refuses tensors sharing storage (tied weights, views).
    cpu = {k: t.detach().to("cpu").contiguous().clone() for k, t in tensors.items()}
    blob = save(cpu, metadata={"format": "pt"})
    d.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(d / WEIGHTS_NAME, blob)
    atomic_write_bytes(d / CONFIG_NAME, text.encode())
    return {
        CONFIG_NAME: hashlib.sha256(text.encode()).hexdigest(),
        WEIGHTS_NAME: hashlib.sha256(blob).hexdigest(),
    }


def load_pretrained(
    directory: str | os.PathLike[str], expected: Expected | None = None, device: str | torch.device = "cpu"
) -> tuple[dict[str, Any], dict[str, Tensor]]:
    """Read a checkpoint folder: (config dict, tensors) after every check in the module docstring.

    expected: name -> (shape, dtype); when given, the file must hold exactly those
    keys with exactly those shapes and dtypes (float16/bfloat16 where float32 is expected
    is accepted and returned cast to float32: `UPCASTS`).
    """
    from safetensors.torch import load

    d = _checkpoint_dir(directory)
    config = read_config(d)
    path = d / WEIGHTS_NAME
    data = path.read_bytes()  # one read: what is validated is what is loaded
    n, header = _validate_header(str(path), data, len(data))
    described = _describe(header, n, len(data))["tensors"]
    if expected is not None:
        _check_expected(str(path), described, expected)
    try:
        tensors = load(data)
    except Exception as e:  # the header passed our checks; anything else is still a bad file
        raise CheckpointError(f"{path}: safetensors refused the file: {e}") from None
    _check_tensors(tensors, str(path))
    if expected is not None:  # only the UPCASTS that _check_expected let through differ
        tensors = {k: t if t.dtype == expected[k][1] else t.to(expected[k][1]) for k, t in tensors.items()}
    return config, {k: t.to(device) for k, t in tensors.items()}


def _check_expected(where: str, found: Mapping[str, Mapping[str, Any]], expected: Expected) -> None:
    missing = sorted(set(expected) - set(found))
    unexpected = sorted(set(found) - set(expected))
    if missing or unexpected:
        parts = []
        if missing:
            parts.append(f"missing {_few(missing)}")
        if unexpected:
            parts.append(f"unexpected {_few(unexpected)}")
        raise CheckpointError(f"{where}: tensors do not match the model: {'; '.join(parts)}")
    for key, (shape, dtype) in expected.items():
        got_shape, got_dtype = found[key]["shape"], found[key]["dtype"]
        if tuple(got_shape) != tuple(shape):
            raise CheckpointError(
                f"{where}: tensor {key!r} has shape {tuple(got_shape)}, the model expects {tuple(shape)}"
            )
        if got_dtype != dtype and UPCASTS.get(got_dtype) != dtype:
            raise CheckpointError(f"{where}: tensor {key!r} has dtype {got_dtype}, the model expects {dtype}")


def _few(keys: list[str], k: int = 4) -> str:
    more = f" (+{len(keys) - k} more)" if len(keys) > k else ""
    return ", ".join(keys[:k]) + more


# ----------------------------------------------------------------------------- modules


def module_state(module: nn.Module) -> dict[str, tuple[tuple[int, ...], torch.dtype]]:
    """What `load_pretrained` must find for `module`: state-dict key -> (shape, dtype)."""
    return {k: (tuple(v.shape), v.dtype) for k, v in module.state_dict().items()}


M = TypeVar("M", bound=nn.Module)


def save_module(directory: str | os.PathLike[str], module: nn.Module, config: Mapping[str, Any]) -> dict[str, str]:
    """save_pretrained(directory, config, module.state_dict())."""
    return save_pretrained(directory, config, module.state_dict())


def load_module(cls: type[M], directory: str | os.PathLike[str], device: str | torch.device = "cpu") -> M:
    """Rebuild `cls.from_config(config.json)`, then load its weights strictly (keys, shapes, dtypes)."""
    d = _checkpoint_dir(directory)
    config = read_config(d)
    try:
        module = cls.from_config(config)  # type: ignore[attr-defined]
    except CheckpointError as e:
        raise CheckpointError(f"{d / CONFIG_NAME}: {e}") from None
    except ValidationError as e:
        err = e.errors()[0]
        loc = ".".join(str(x) for x in err["loc"]) or "(top)"
        raise CheckpointError(f"{d / CONFIG_NAME}: {loc}: {err['msg']}") from None
    except (ValueError, TypeError, KeyError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise CheckpointError(f"{d / CONFIG_NAME}: not a valid {cls.__name__} config: {first}") from None
    _, tensors = load_pretrained(d, expected=module_state(module), device="cpu")
    module.load_state_dict(tensors, strict=True)
    return module.to(device)
