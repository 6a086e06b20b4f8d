"""Several ranks on the CPU (gloo, two processes): training keeps the ranks' models bitwise identical, the
RVQ and normalisers reduce their statistics over the ranks, and a sharded evaluation equals the merge of
the one-process run of all its envs row for row and in its aggregates.

Ranks are started with `torch.multiprocessing` (spawn) calling the library, and with torchrun
(`python -m torch.distributed.run`) calling the CLI. Workers write what they saw to JSON files.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
import torch.multiprocessing as mp

ROOT = Path(__file__).resolve().parents[2]
MOTIONS = ROOT / "specs/motions/synthetic_tiny.yaml"
WORLD = 2


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _join_rank(rank: int, port: int) -> None:
    """Set torchrun's variables for `rank` of WORLD on this host (what torchrun does for its workers)."""
    os.environ.update({"WORLD_SIZE": str(WORLD), "RANK": str(rank), "LOCAL_RANK": str(rank),
                       "LOCAL_WORLD_SIZE": str(WORLD), "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(port),
                       "OMP_NUM_THREADS": "1"})  # fmt: skip
    torch.set_num_threads(1)


def _spawn(fn, *args, timeout_s: float = 120.0) -> None:
    """Run fn(rank, port, *args) in WORLD spawned processes; re-raise a worker's error; kill them on timeout."""
    ctx = mp.start_processes(fn, args=(_free_port(), *args), nprocs=WORLD, join=False, start_method="spawn")
    deadline = time.monotonic() + timeout_s
    while not ctx.join(timeout=1.0):
        if time.monotonic() > deadline:
            for p in ctx.processes:
                p.kill()
            pytest.fail(f"{fn.__name__}: the ranks did not finish in {timeout_s:.0f} s")


# ----------------------------------------------------------------------------- helpers and models


def _helpers_worker(rank: int, port: int, out: Path) -> None:
    _join_rank(rank, port)
    from hmpzoo import distributed
    from hmpzoo.models.config import RVQSpec
    from hmpzoo.models.normalizer import RunningNorm
    from hmpzoo.models.rvq import ResidualVQ

    with distributed.session("cpu") as ranks:
        rec: dict = {"rank": ranks.rank, "world": ranks.world_size, "seed": distributed.rank_seed(5),
                     "offset": distributed.env_offset(3)}  # fmt: skip
        # gather of tensors of different lengths, broadcast of a bool tensor, gradient mean
        g = distributed.gather_tensors(torch.full((rank + 1, 2), float(rank)))
        rec["gathered"] = None if g is None else g.tolist()
        flag = distributed.broadcast_(torch.tensor([rank == 0, rank == 1]))
        rec["flag"] = flag.tolist()
        lin = torch.nn.Linear(2, 1)
        lin.weight.grad = torch.full_like(lin.weight, float(rank))
        lin.bias.grad = torch.full_like(lin.bias, 2.0 * rank)
        distributed.all_reduce_gradients_(lin.parameters())
        rec["grads"] = [lin.weight.grad.tolist(), lin.bias.grad.tolist()]
        try:
            distributed.check_same(f"digest of rank {rank}", "test digests")
            rec["check_same"] = "passed"
        except distributed.DistributedError as e:
            rec["check_same"] = str(e)

        # RVQ and RunningNorm, synchronized, each rank feeding its own batches, against one unsynchronized
        # module fed both ranks' batches concatenated (computed on every rank, no collectives involved).
        gen = torch.Generator().manual_seed(7)
        batches = [[torch.randn(64, 4, generator=gen) for _ in range(WORLD)] for _ in range(3)]  # [step][rank]
        ema = RVQSpec(stages=2, codes=16, dim=4, dropout=False, dead_code_threshold=0.0)
        start = ResidualVQ(ema)
        start.embed.copy_(torch.randn(2, 16, 4, generator=gen))
        start.embed_sum.copy_(start.embed)
        start.initialised.fill_(True)
        q, ref_q = ResidualVQ(ema).train(), ResidualVQ(ema).train()
        q.load_state_dict(start.state_dict())
        ref_q.load_state_dict(start.state_dict())
        n, ref_n = RunningNorm(4).train(), RunningNorm(4).train()
        q.synchronized = n.synchronized = True
        for step in batches:
            out_q, ref_out = q(step[rank]), ref_q(torch.cat(step))
            n.update(step[rank])
            ref_n.update(torch.cat(step))
        rec["ema"] = {k: v.tolist() for k, v in q.state_dict().items() if k != "initialised"}
        rec["ref_ema"] = {k: v.tolist() for k, v in ref_q.state_dict().items() if k != "initialised"}
        rec["perplexity"], rec["ref_perplexity"] = out_q.perplexity.tolist(), ref_out.perplexity.tolist()
        rec["norm"] = [n.mean.tolist(), n.var.tolist(), int(n.count)]
        rec["ref_norm"] = [ref_n.mean.tolist(), ref_n.var.tolist(), int(ref_n.count)]
        # codes initialised at first use, dead-code refills and quantizer dropout, from different torch seeds:
        # rank 0's draws must win everywhere
        torch.manual_seed(distributed.rank_seed(0))
        full = ResidualVQ(RVQSpec(stages=4, codes=32, dim=4, decay=0.5, dead_code_threshold=0.6)).train()
        full.synchronized = True
        distributed.broadcast_module_(full)  # as distillation starts: rank 0's (random, unused) codes everywhere
        depths, revived = [], 0
        for step in batches:
            o = full(step[rank])
            depths.append(o.depth)
            revived += int(o.revived.sum())
        rec["full_sha"], rec["depths"], rec["revived"] = distributed.state_sha256({"q": full}), depths, revived
        (out / f"helpers{rank}.json").write_text(json.dumps(rec))


def test_helpers_and_synchronized_statistics(tmp_path: Path) -> None:
    _spawn(_helpers_worker, tmp_path)
    r0, r1 = (json.loads((tmp_path / f"helpers{r}.json").read_text()) for r in range(WORLD))
    assert (r0["world"], r0["seed"], r1["seed"], r0["offset"], r1["offset"]) == (2, 5, 6, 0, 3)
    assert r0["gathered"] == [[0.0, 0.0], [1.0, 1.0], [1.0, 1.0]] and r1["gathered"] is None
    assert r0["flag"] == r1["flag"] == [True, False]
    assert r0["grads"] == r1["grads"] == [[[0.5, 0.5]], [1.0]]
    assert "differ across ranks" in r0["check_same"] and r0["check_same"] == r1["check_same"]
    # EMA statistics, perplexity and normaliser moments: identical across ranks, those of the union of the batches
    for k in ("ema", "perplexity", "norm"):
        assert r0[k] == r1[k], k
    for k, v in r0["ema"].items():
        assert torch.allclose(torch.tensor(v), torch.tensor(r0["ref_ema"][k]), rtol=1e-5, atol=1e-6), k
    assert r0["perplexity"] == pytest.approx(r0["ref_perplexity"], rel=1e-6)
    assert r0["norm"][2] == r0["ref_norm"][2] == 3 * 128
    for got, want in zip(r0["norm"][:2], r0["ref_norm"][:2], strict=True):
        assert got == pytest.approx(want, rel=1e-5, abs=1e-6)
    # rank 0's code initialisations, refills and depths: the codebooks stay bitwise identical
    assert r0["full_sha"] == r1["full_sha"] and r0["depths"] == r1["depths"] and r0["revived"] == r1["revived"]
    assert r0["revived"] > 0 and len(set(r0["depths"])) > 1, (r0["revived"], r0["depths"])


# ----------------------------------------------------------------------------- training and distillation


def _expert_spec(out: Path, iterations: int):
    from hmpzoo.specs.loader import load_spec
    from hmpzoo.train.config import TrainSpec

    return load_spec(TrainSpec, ROOT / "specs/train/expert_smoke_cpu.yaml",
                     [f"out_dir={out}", f"iterations={iterations}", "sim.num_envs=16", "sim.threads=1",
                      "resume_warmup_s=0.1", f"task.motions={MOTIONS}"])  # fmt: skip


def _distill_spec(out: Path):
    from hmpzoo.specs.loader import load_spec
    from hmpzoo.train.distill_config import DistillSpec

    return load_spec(DistillSpec, ROOT / "specs/train/hmp_smoke_cpu.yaml",
                     [f"out_dir={out}", f"expert={out / 'expert_smoke_cpu/policy'}", "iterations=2",
                      "sim.num_envs=8", "sim.threads=1", f"task.motions={MOTIONS}"])  # fmt: skip


def _train_worker(rank: int, port: int, out: Path) -> None:
    _join_rank(rank, port)
    from hmpzoo import distributed
    from hmpzoo.train.distill import distill
    from hmpzoo.train.ppo import train

    with distributed.session("cpu"):
        s = train(_expert_spec(out, 2), quiet=True)  # 2 ranks x 8 envs
        r = train(_expert_spec(out, 3), resume=True, quiet=True)  # every rank loads rank 0's state
        d = distill(_distill_spec(out), quiet=True)  # 2 ranks x 4 envs, from the expert just trained
    rec = {k: [c.first_iteration, c.last_iteration, c.state_sha256] for k, c in (("train", s), ("resume", r),
                                                                                 ("distill", d))}  # fmt: skip
    (out / f"train{rank}.json").write_text(json.dumps(rec))


def test_training_keeps_ranks_identical_and_rank0_writes(tmp_path: Path) -> None:
    from hmpzoo import distributed
    from hmpzoo.models.hmp import HMP
    from hmpzoo.train.distill import HMP_DIR
    from hmpzoo.train.distill import LOG_FILE as DISTILL_LOG
    from hmpzoo.train.ppo import LOG_FILE, build
    from hmpzoo.train.state import META_FILE, load_training_state

    _spawn(_train_worker, tmp_path, timeout_s=240)
    r0, r1 = (json.loads((tmp_path / f"train{r}.json").read_text()) for r in range(WORLD))
    assert r0["train"][:2] == [0, 2] and r0["resume"][:2] == [2, 3] and r0["distill"][:2] == [0, 2]
    for k in ("train", "resume", "distill"):  # actor + critic, and the HMP student with its codebooks
        assert r0[k][2] is not None and r0[k][2] == r1[k][2], k
    assert r0["train"][2] != r0["resume"][2]

    run = tmp_path / "expert_smoke_cpu"
    assert (run / LOG_FILE).read_text().count("\n") == 1 + 3  # header + one row an iteration: rank 0 alone wrote
    meta = json.loads((run / META_FILE).read_text())
    assert (meta["iteration"], meta["num_envs"], meta["world_size"]) == (3, 16, 2)
    # the saved state is what the ranks held: rebuilt here in one process, its digest is theirs
    torch.set_num_threads(1)
    env, alg, _ = build(_expert_spec(tmp_path, 3))
    env.sim.close()
    load_training_state(run, {"actor": alg.actor, "critic": alg.critic}, alg.optimizer)
    assert distributed.state_sha256({"actor": alg.actor, "critic": alg.critic}) == r0["resume"][2]

    hrun = tmp_path / "hmp_smoke_cpu"
    assert (hrun / DISTILL_LOG).read_text().count("\n") == 1 + 2
    assert json.loads((hrun / META_FILE).read_text())["num_envs"] == 8
    hmp = HMP.from_pretrained(hrun / HMP_DIR)
    assert distributed.state_sha256({"student": hmp}) == r0["distill"][2]


# ----------------------------------------------------------------------------- sharded evaluation


def _torchrun(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    env = {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "HOME": str(Path.home()), "OMP_NUM_THREADS": "1"}
    # --standalone: torchrun picks a free port itself (a port chosen here could be taken before it binds)
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc-per-node={WORLD}", "-m",
           "hmpzoo", *args]  # fmt: skip
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, env=env, timeout=180)


def test_sharded_eval_equals_the_one_process_run(tmp_path: Path) -> None:
    from hmpzoo.eval.protocol import load_protocol
    from hmpzoo.eval.results import read_result
    from hmpzoo.eval.runner import run_protocol
    from hmpzoo.models.config import JointPolicySpec
    from hmpzoo.models.joint_policy import JointPolicy
    from hmpzoo.sim.config import SimSpec
    from hmpzoo.specs.run import RunSpec

    # a random joint-space policy: its actions depend on each env's command, so the envs fall at different
    # steps and are reset by the env, each drawing for itself: what one shared random stream could not shard
    torch.manual_seed(1)  # with these weights the 4 envs fall at 1.78-1.82 s
    policy = JointPolicy(JointPolicySpec(hidden_dims=(32, 16), critic_dims=(16,)).expert_spec(), obs_dim=93,
                         command_dim=3, action_dim=29)  # fmt: skip
    policy.contract = {"training": {"task": "velocity (random init, untrained)"}}
    policy.save_pretrained(tmp_path / "policy")
    proto = tmp_path / "vt_tiny.yaml"
    proto.write_text(f"extends: {ROOT / 'specs/protocols/velocity_tracking.yaml'}\nname: vt_tiny\nnum_envs: 4\n"
                     "duration_s: 3.0\nvelocity_tracking: {commands: {resample_s: 1.0}}\n"
                     "bootstrap: {n_resamples: 500}\n")  # fmt: skip
    spec = tmp_path / "e.yaml"
    spec.write_text(f"kind: eval\nname: e\nsim: {{backend: mujoco, device: cpu, threads: 1}}\nprotocols: [{proto}]\n"
                    f"policies: [{tmp_path / 'policy'}]\nout_dir: {tmp_path / 'out'}\nreport: false\n")  # fmt: skip
    r = _torchrun("eval", str(spec))
    assert r.returncode == 0, r.stderr[-3000:]
    written = sorted((tmp_path / "out").rglob("result.json"))
    assert len(written) == 1 and r.stdout.count("wrote") == 1  # rank 0 alone printed and wrote
    sharded = read_result(written[0])
    assert sharded.provenance.seeds == [1] and "sharded over 2 ranks" in sharded.notes

    single = run_protocol(load_protocol(proto), str(tmp_path / "policy"), RunSpec(sim=SimSpec(threads=1)))
    episodes = single.tables["episodes"].rows
    assert [row["env"] for row in episodes] == [0, 1, 2, 3] and any(row["fell"] for row in episodes)
    assert len({row["survived_s"] for row in episodes}) > 1, episodes  # they fell at different steps
    for name in ("episodes", "segments"):
        assert sharded.tables[name].rows == single.tables[name].rows, name
    assert [a.model_dump() for a in sharded.aggregates] == [a.model_dump() for a in single.aggregates]


def test_cli_train_under_torchrun(tmp_path: Path) -> None:
    common = ["train", "specs/train/expert_smoke_cpu.yaml", "--quiet", "--set", f"out_dir={tmp_path}",
              "--set", "sim.threads=1", "--set", f"task.motions={MOTIONS}", "--set", "iterations=1"]  # fmt: skip
    bad = _torchrun(*common, "--set", "sim.num_envs=15")
    assert bad.returncode != 0
    assert "error: num_envs 15 cannot be split across 2 ranks: choose a multiple of 2 (e.g. 14)" in bad.stderr
    assert not (tmp_path / "expert_smoke_cpu").exists()  # refused before anything was written
    # with an evaluation during training: every rank runs its shard of the protocol, rank 0 writes the result
    proto = tmp_path / "fidelity_tiny.yaml"
    proto.write_text(f"extends: {ROOT / 'specs/protocols/tracking_fidelity.yaml'}\nname: fidelity_tiny\n"
                     "num_envs: 4\nduration_s: 1.0\nbootstrap: {n_resamples: 200}\n"
                     "tracking_fidelity: {motion_set: motions/synthetic_tiny.yaml}\n")  # fmt: skip
    odd = tmp_path / "fidelity_odd.yaml"  # 3 envs: no even split, found before training starts
    odd.write_text(f"extends: {proto}\nname: fidelity_odd\nnum_envs: 3\n")
    bad = _torchrun(*common, "--set", "sim.num_envs=4", "--set", f"evaluation={{protocol: {odd}, interval: 1}}")
    assert bad.returncode != 0 and "num_envs 3 cannot be split across 2 ranks" in bad.stderr, bad.stderr[-2000:]
    assert not (tmp_path / "expert_smoke_cpu").exists()
    ok = _torchrun(*common, "--set", "sim.num_envs=4", "--set", f"evaluation={{protocol: {proto}, interval: 1}}")
    assert ok.returncode == 0, ok.stderr[-3000:]
    assert ok.stderr.count("iterations 0 -> 1") == 1 and "on 2 ranks" in ok.stderr  # rank 0 alone reports
    run = tmp_path / "expert_smoke_cpu"
    meta = json.loads((run / "training_state.json").read_text())
    assert (meta["num_envs"], meta["world_size"]) == (4, 2)
    assert (run / "eval_log.csv").read_text().count("\n") == 1 + 1 and (run / "eval_curves.png").is_file()
    from hmpzoo.eval.results import read_result

    result = read_result(run / "evals/fidelity_tiny/it000001/result.json")
    assert "sharded over 2 ranks" in result.notes and len(result.tables["episodes"].rows) == 4


def test_merge_shards_orders_rows_as_one_process_writes_them() -> None:
    from hmpzoo.eval.results import Column, Table
    from hmpzoo.eval.runner import merge_shards

    cols = [Column(name="env", type="int"), Column(name="v", type="float")]

    def speed(seed: int) -> Table:  # two rows an env (v* = 0, then v* = 1), as speed_progression writes them
        return Table(columns=cols, rows=[{"env": e, "v": 10.0 * seed + v} for v in (0.0, 1.0) for e in range(2)])

    merged = merge_shards([{"speed": speed(0)}, {"speed": speed(1)}], 2)
    assert [(r["env"], r["v"]) for r in merged["speed"].rows] == [(0, 0.0), (1, 0.0), (2, 10.0), (3, 10.0),
                                                                 (0, 1.0), (1, 1.0), (2, 11.0), (3, 11.0)]  # fmt: skip
    # one process's table, listed env by env (as recovery's falls are): put in the same (k, env) order
    env_major = Table(columns=cols, rows=[{"env": e, "v": float(k)} for e in range(2) for k in range(2)])
    assert [(r["env"], r["v"]) for r in merge_shards([{"falls": env_major}], 2)["falls"].rows] == [
        (0, 0.0), (1, 0.0), (0, 1.0), (1, 1.0)]  # fmt: skip
    pooled = Table(columns=[Column(name="x", type="float")], rows=[{"x": 1.0}])
    assert merge_shards([{"seg": pooled}], 2)["seg"].rows == [{"x": 1.0}]  # one shard: kept as it is
    with pytest.raises(ValueError, match="no env column"):
        merge_shards([{"seg": pooled}, {"seg": pooled}], 2)
    with pytest.raises(ValueError, match="outside 0..1"):
        merge_shards([{"speed": speed(0)}, {"speed": Table(columns=cols, rows=[{"env": 2, "v": 0.0}])}], 2)
