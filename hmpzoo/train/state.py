"""Training state on disk, safetensors only: models, optimizer, iteration. One state per run, overwritten.

Files in the run folder:
  training_state.safetensors   actor.* critic.* (or student.*), env.* (what the env must carry over, e.g. the
                               adaptive motion sampler's EMAs), optim.<param index>.<exp_avg|exp_avg_sq|step>
  training_state.json          iteration, learning rate, optimizer param groups, spec name
Both are written to temporary names and renamed, so an interrupted save leaves the last one intact.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Protocol

import torch
from safetensors.torch import load_file, save_file

STATE_FILE, META_FILE = "training_state.safetensors", "training_state.json"


class Stateful(Protocol):
    """What a training state saves: an `nn.Module`, or anything with the same two methods (the env)."""

    def state_dict(self) -> dict[str, torch.Tensor]: ...

    def load_state_dict(self, state: dict[str, torch.Tensor], strict: bool = True) -> object: ...


def optimizer_tensors(opt: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], list[dict]]:
    """Flatten an optimizer's state into named tensors and JSON-able param groups."""
    sd = opt.state_dict()
    tensors = {
        f"optim.{i}.{k}": (v if torch.is_tensor(v) else torch.tensor(v)).detach().contiguous()
        for i, st in sd["state"].items()
        for k, v in st.items()
    }
    return tensors, sd["param_groups"]


def load_optimizer(opt: torch.optim.Optimizer, tensors: dict[str, torch.Tensor], groups: list[dict]) -> None:
    state: dict[int, dict] = {}
    for name, v in tensors.items():
        if name.startswith("optim."):
            _, i, k = name.split(".", 2)
            state.setdefault(int(i), {})[k] = v
    opt.load_state_dict({"state": state, "param_groups": groups})


def save_training_state(run_dir: Path, models: dict[str, Stateful], opt: torch.optim.Optimizer,
                        meta: dict) -> None:  # fmt: skip
    """Write the state dicts of `models`, the optimizer and `meta` (iteration, ...) atomically into run_dir."""
    run_dir.mkdir(parents=True, exist_ok=True)
    tensors = {f"{m}.{k}": v.detach().contiguous() for m, mod in models.items() for k, v in mod.state_dict().items()}
    opt_tensors, groups = optimizer_tensors(opt)
    tensors.update(opt_tensors)
    tmp = run_dir / f".{STATE_FILE}.tmp"
    save_file({k: v.cpu() for k, v in tensors.items()}, str(tmp))
    meta_tmp = run_dir / f".{META_FILE}.tmp"
    meta_tmp.write_text(json.dumps({**meta, "param_groups": groups}, indent=2))
    os.replace(tmp, run_dir / STATE_FILE)
    os.replace(meta_tmp, run_dir / META_FILE)


def load_training_state(run_dir: Path, models: dict[str, Stateful], opt: torch.optim.Optimizer,
                        optional: tuple[str, ...] = ()) -> dict:  # fmt: skip
    """Restore models and optimizer from run_dir (strict keys and shapes); returns the saved meta.

    A name in `optional` that the state does not hold at all (a state written before it was saved) keeps its
    fresh state; `meta["not_restored"]` lists those names (not those that keep nothing, e.g. an env whose
    task has no state). Tensors are read on the CPU and copied into the
    models' (and optimizer's) devices. A part whose keys or shapes do not fit is a `UserError` naming it.
    """
    from hmpzoo.cli.errors import UserError

    meta = json.loads((run_dir / META_FILE).read_text())
    tensors = load_file(str(run_dir / STATE_FILE), device="cpu")
    meta["not_restored"] = []
    for m, mod in models.items():
        prefix = f"{m}."
        sd = {k[len(prefix) :]: v for k, v in tensors.items() if k.startswith(prefix)}
        if not sd:
            if not mod.state_dict():  # keeps nothing (an env whose task has no state): nothing to restore
                continue
            if m not in optional:
                raise KeyError(f"{run_dir / STATE_FILE} holds no '{m}.*' tensors")
            meta["not_restored"].append(m)
            continue
        try:
            mod.load_state_dict(sd, strict=True)
        except (KeyError, ValueError, RuntimeError) as e:  # torch's strict load: RuntimeError, several lines
            reason = str(e).strip("'\"").splitlines()[0]
            raise UserError(f"{run_dir / STATE_FILE}: its '{m}' state does not fit this run ({reason}); "
                            "resume with the code and spec that wrote it, or start a new run") from None  # fmt: skip
    load_optimizer(opt, tensors, meta.pop("param_groups"))
    return meta


def saved_iteration(run_dir: Path) -> int:
    """The iteration the run folder's training state was saved at (0 when there is none)."""
    if not has_training_state(run_dir):
        return 0
    return int(json.loads((run_dir / META_FILE).read_text())["iteration"])


def has_training_state(run_dir: Path) -> bool:
    return (run_dir / STATE_FILE).exists() and (run_dir / META_FILE).exists()
