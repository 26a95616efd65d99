"""Where the learner computes: devices, precision, memory layout, threads, and what crosses to the device.

CUDA tests skip where torch sees no GPU; everything else runs on the CPU.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import os

import numpy as np
import pytest
import torch

import eme_nav.rl.hardware as hardware_module
from eme_nav.bonus.registry import BONUSES, BonusSpec, make_bonus, registration
from eme_nav.env.core import EnvConfig
from eme_nav.env.vector import ExploreVectorEnv
from eme_nav.errors import ConfigError
from eme_nav.render.camera import CameraConfig
from eme_nav.rl.encoder import EncoderConfig, decode_observations, pack_observations
from eme_nav.rl.hardware import CoreMeter, Hardware, available_cores, native_bf16, place, resolve_device, torch_threads
from eme_nav.rl.policy import ActorCritic
from eme_nav.rl.ppo import PPOConfig
from eme_nav.rl.storage import RolloutStorage, Transitions
from eme_nav.sim.simulator import SimConfig
from eme_nav.training.config import EnvSettings, EvalSettings, PolicySettings, RunSettings, TrainConfig
from eme_nav.training.rollout import Rollout
from eme_nav.training.run_folder import load_checkpoint, read_metrics
from eme_nav.training.train import train

RES, T, N, A = 64, 32, 4, 3
CUDA = pytest.mark.skipif(not torch.cuda.is_available(), reason="torch sees no CUDA device on this machine")
# EME (the default bonus) on the default policy (the GRU), 2 updates of 2 envs x 16 steps, a checkpoint after each
TINY = TrainConfig(
    env=EnvSettings(scenes="scenes/train/train_000", num_envs=2, resolution=RES),
    policy=PolicySettings(recurrent=True),
    ppo=PPOConfig(num_steps=16, num_minibatches=2),
    run=RunSettings(total_steps=64, checkpoint_every=1),
)
# a bonus and the variants that only fix some of its settings share its networks: one of each family
FAMILIES = [b for b in BONUSES if b != "none" and registration(b).base is None]


@pytest.fixture(autouse=True)
def one_thread():
    """torch on one thread outside the runs that set their own: on cores other processes share, an OpenMP
    team waits at every barrier for its busy thread (eme_nav.rl.hardware)."""
    with torch_threads(1):
        yield


@pytest.fixture(scope="module")
def _rollout() -> Transitions:
    """A real rollout (episodes end inside it) from a fixed random policy on a shipped house."""
    cfg = EnvConfig(sim=SimConfig(camera=CameraConfig(width=RES, height=RES)), episode_steps=20)
    envs = ExploreVectorEnv(N, "scenes/train/train_001", cfg)
    enc = EncoderConfig()
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        policy = ActorCritic(enc, RES, RES, A)
    storage = RolloutStorage(T, N, (enc.channels, RES, RES), A)
    Rollout(envs, enc, seed=0, hidden=policy.initial_hidden(N)).collect(
        policy, storage, torch.Generator().manual_seed(0)
    )
    return storage.transitions()


@pytest.fixture
def rollout(_rollout) -> Transitions:
    """The module's rollout, copied for the test (a bonus or the test may change its tensors)."""
    return copy.deepcopy(_rollout)


@pytest.fixture(scope="module")
def _fp32_run(tmp_path_factory):
    """TINY trained on the CPU in fp32 at one torch thread: its metrics and checkpoint (read-only)."""
    run = tmp_path_factory.mktemp("fp32")
    with torch_threads(1):  # as the tests around it (the networks' first weights depend on it: see below)
        train(TINY, run, progress=False, hardware=Hardware(device="cpu", torch_threads=1))
    return run


@pytest.fixture
def fp32_run(_fp32_run):
    return read_metrics(_fp32_run / "metrics.csv"), load_checkpoint(_fp32_run / "ckpt.pt"), _fp32_run / "ckpt.pt"


# ----------------------------------------------------------------------------- devices


def test_auto_is_the_cpu_without_a_gpu_and_bad_names_are_refused():
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    assert resolve_device("cpu") == torch.device("cpu")
    for bad in ("gpu", "cuda:x", "tpu"):
        with pytest.raises(ConfigError, match="use auto, cpu, cuda or cuda:N"):
            Hardware(device=bad)
    with pytest.raises(ConfigError, match="--precision"):
        Hardware(precision="fp16")
    with pytest.raises(ConfigError, match="--torch-threads"):
        Hardware(torch_threads=0)


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a GPU: asking for CUDA is not an error")
def test_cuda_asked_for_where_there_is_none_is_one_clear_error(tmp_path, capsys):
    from eme_nav.cli import main

    with pytest.raises(ConfigError, match="torch sees no CUDA device.*use --device cpu"):
        Hardware(device="cuda").torch_device()
    assert main(["train", "--device", "cuda", "--total-steps", "2048", "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert "--device cuda: torch sees no CUDA device" in err and "Traceback" not in err
    assert not (tmp_path / "run").exists()  # refused before anything is written


def test_place_puts_every_convolution_channels_last_at_the_asked_precision():
    net = place(make_bonus("eme", BonusSpec(4, RES, RES, A, 2)), torch.device("cpu"), "bf16")
    convs = [m for m in net.modules() if isinstance(m, torch.nn.Conv2d)]
    assert convs and all(m.weight.is_contiguous(memory_format=torch.channels_last) for m in convs)
    trunks = [m for m in net.modules() if type(m).__name__ == "Convolutions"]
    assert trunks and all(m.autocast_dtype is torch.bfloat16 for m in trunks)
    assert all(p.dtype is torch.float32 for p in net.parameters())  # the weights (and Adam's state) stay fp32
    place(net, torch.device("cpu"), "fp32")
    assert all(m.autocast_dtype is None for m in trunks)


# ----------------------------------------------------------------------------- what crosses


def test_observations_cross_packed_as_uint8_and_decode_to_the_network_input():
    rng = np.random.default_rng(0)
    obs = {
        "rgb": rng.integers(0, 256, (3, 8, 8, 3), dtype=np.uint8),
        "depth": rng.uniform(0, 12, (3, 8, 8, 1)).astype(np.float32),
        "category": rng.integers(-1, 40, (3, 8, 8, 1)).astype(np.int32),
    }
    enc = EncoderConfig(semantic=True, semantic_channels=5)
    packed = pack_observations(obs, enc)
    assert packed.dtype == torch.uint8 and packed.shape == (3, 8, 8, enc.packed_channels)
    x = decode_observations(packed, enc)
    assert x.shape == (3, enc.channels, 8, 8) and x.is_contiguous(memory_format=torch.channels_last)
    assert torch.allclose(x[:, :3], torch.from_numpy(obs["rgb"]).permute(0, 3, 1, 2).float() / 255, rtol=0, atol=1e-7)
    depth = np.clip(obs["depth"][..., 0] / enc.max_depth, 0, 1)
    assert np.abs(x[:, 3].numpy() - depth).max() <= 0.5 / 65535 + 1e-7  # 16 bits: 0.08 mm at 10 m
    cat = torch.from_numpy(obs["category"][..., 0]).long()
    onehot = x[:, 4:].permute(0, 2, 3, 1)
    assert torch.equal(onehot.sum(-1), (cat >= 0).float())
    assert torch.equal(onehot.argmax(-1)[cat >= 0], (cat % 5)[cat >= 0])


def test_rollout_storage_is_channels_last_and_flattens_without_copies(rollout):
    x = rollout.flat("x")
    assert x.is_contiguous(memory_format=torch.channels_last) and x.data_ptr() == rollout.x.data_ptr()
    assert x[torch.tensor([5, 1, 7])].is_contiguous(memory_format=torch.channels_last)  # minibatches stay so
    assert rollout.logits.shape == (T, N, A)


# ----------------------------------------------------------------------------- precision

# bf16 convolutions against fp32 on a real rollout; measured (docs/benchmarks.md): ratio 0.17 % mean,
# 0.53 % max; value 1.5 % mean, 5.1 % max of the mean |value|; bonuses 0.05-1.4 % mean, correlation > 0.9999
RATIO_TOL, VALUE_MEAN_TOL, VALUE_MAX_TOL, BONUS_MEAN_TOL, BONUS_CORR = 0.02, 0.03, 0.10, 0.03, 0.999


def _policy_outputs(precision: str, rollout: Transitions):
    """Log-probabilities of the actions taken and values, from a policy with logits of order 1
    (a fresh policy's head, gain 0.01, would make every ratio 1 whatever the precision)."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        policy = ActorCritic(EncoderConfig(), RES, RES, A)
        torch.nn.init.orthogonal_(policy.actor.weight, 1.0)
        policy = place(policy, torch.device("cpu"), precision)
    x = rollout.flat("x")
    with torch.no_grad():
        logp, _, value, _ = policy.evaluate(x, policy.initial_hidden(0), torch.zeros(len(x)), rollout.flat("actions"))
    return logp, value


def test_bf16_and_fp32_agree_on_the_ppo_ratio_and_the_value(rollout):
    logp32, v32 = _policy_outputs("fp32", rollout)
    logp16, v16 = _policy_outputs("bf16", rollout)
    ratio = (logp16 - logp32).exp()
    assert (ratio - 1).abs().max() < RATIO_TOL, (ratio - 1).abs().max()
    error = (v16 - v32).abs() / v32.abs().mean()
    assert error.mean() < VALUE_MEAN_TOL and error.max() < VALUE_MAX_TOL, (error.mean(), error.max())
    assert not torch.equal(v16, v32) and not torch.equal(logp16, logp32)  # bf16 really ran


@pytest.mark.parametrize("name", FAMILIES)
def test_bf16_and_fp32_agree_on_every_bonus(rollout, name):
    spec = BonusSpec(4, RES, RES, A, N, seed=1)
    b32 = place(make_bonus(name, spec), torch.device("cpu"), "fp32").compute(rollout).reshape(-1)
    b16 = place(make_bonus(name, spec), torch.device("cpu"), "bf16").compute(rollout).reshape(-1)
    error = (b16 - b32).abs().mean() / b32.abs().mean()
    assert error < BONUS_MEAN_TOL, error
    assert torch.corrcoef(torch.stack([b16, b32]))[0, 1] > BONUS_CORR
    assert not torch.equal(b16, b32)  # bf16 really ran


def test_training_in_bf16_runs_end_to_end_and_records_its_settings(tmp_path, fp32_run):
    ckpt = train(
        TINY, tmp_path / "run", progress=False, hardware=Hardware(device="cpu", precision="bf16", torch_threads=1)
    )
    rows = read_metrics(tmp_path / "run" / "metrics.csv")
    assert len(rows) == 2
    assert all(math.isfinite(float(r[k])) for r in rows for k in ("policy_loss", "value_loss", "bonus_metric_loss"))
    fp32_rows, _, _ = fp32_run
    assert rows[0]["value_loss"] != fp32_rows[0]["value_loss"]  # the same run in fp32 rounds otherwise: bf16 ran
    hardware = json.loads((tmp_path / "run" / "config.json").read_text())["hardware"]
    assert hardware["precision"] == "bf16" and hardware["device"] == "cpu" and hardware["torch_threads"] == 1
    state = load_checkpoint(ckpt)
    assert all(v.dtype == torch.float32 for v in state["policy"].values())  # the weights stay fp32


# ----------------------------------------------------------------------------- threads


def test_the_same_seed_and_threads_give_identical_runs_and_another_thread_count_rounds_differently(tmp_path, fp32_run):
    rows_a, ckpt_a, _ = fp32_run  # one thread
    runs = {}
    for name, threads in (("b", 1), ("c", 2)):
        train(TINY, tmp_path / name, progress=False, hardware=Hardware(device="cpu", torch_threads=threads))
        runs[name] = (read_metrics(tmp_path / name / "metrics.csv"), load_checkpoint(tmp_path / name / "ckpt.pt"))
    keys = ["policy_loss", "value_loss", "approx_kl", "bonus_raw_mean", "bonus_metric_loss"]
    (rows_b, ckpt_b), (rows_c, ckpt_c) = runs["b"], runs["c"]
    assert [[r[k] for k in keys] for r in rows_a] == [[r[k] for k in keys] for r in rows_b]
    assert all(torch.equal(ckpt_a["policy"][k], ckpt_b["policy"][k]) for k in ckpt_a["policy"])
    assert [r["torch_threads"] for r in rows_c] == ["2", "2"] and [r["torch_threads"] for r in rows_a] == ["1", "1"]
    # two threads split oneDNN's and MKL's reductions differently: last-bit differences, nothing more
    first_a, first_c = rows_a[0], rows_c[0]
    for k in ("value_loss", "bonus_raw_mean", "bonus_metric_loss"):
        assert float(first_c[k]) == pytest.approx(float(first_a[k]), rel=1e-3)
    diff = max((ckpt_a["policy"][k] - ckpt_c["policy"][k]).abs().max().item() for k in ckpt_a["policy"])
    assert diff < 1e-3


def test_the_first_weights_do_not_depend_on_the_thread_count_they_are_built_at():
    from eme_nav.training.train import bonus_spec, build_policy

    built = []
    for threads in (1, 2):
        with torch_threads(threads):
            built.append(
                [build_policy(TINY, A).state_dict(), make_bonus("eme", bonus_spec(TINY, A)).state_dict()]
            )  # as train() builds them
    (policy_1, bonus_1), (policy_2, bonus_2) = built
    assert all(torch.equal(policy_1[k], policy_2[k]) for k in policy_1)
    assert all(torch.equal(bonus_1[k], bonus_2[k]) for k in bonus_1 if torch.is_tensor(bonus_1[k]))


def test_torch_threads_are_set_for_a_block_and_restored():
    before = torch.get_num_threads()
    other = 2 if before == 1 else 1
    with torch_threads(other):
        assert torch.get_num_threads() == other
    assert torch.get_num_threads() == before
    with pytest.raises(KeyError), torch_threads(other):  # restored however the block ends
        raise KeyError
    assert torch.get_num_threads() == before


# ----------------------------------------------------------------------------- checkpoints


def test_a_checkpoint_loads_without_unpickling_and_evaluates_on_the_cpu(fp32_run):
    from eme_nav.training.evaluate import PolicyAgent

    _, state, ckpt = fp32_run  # read with weights_only=True: tensors, numbers and containers only
    assert state["update"] == 2
    agent = PolicyAgent(ckpt, Hardware(device="cpu", precision="bf16"))
    assert agent.bonus() is not None and agent.policy.device.type == "cpu"
    assert agent.config == TINY


@CUDA
def test_training_on_cuda_and_evaluating_the_checkpoint_on_the_cpu(tmp_path):
    from eme_nav.training.evaluate import PolicyAgent, evaluate

    ckpt = train(TINY, tmp_path / "run", progress=False, hardware=Hardware(device="cuda"))
    assert load_checkpoint(ckpt)["policy"]["actor.weight"].device.type == "cpu"
    for device in ("cpu", "cuda"):
        settings = EvalSettings(scenes="scenes/test/test_000", episodes=1, episode_steps=8)
        result = evaluate(PolicyAgent(ckpt, Hardware(device=device)), settings, TINY.env_config(), progress=False)
        assert 0 < result.overall.coverage.mean <= 1


@CUDA
def test_cuda_and_cpu_agree_in_fp32_on_the_policy_and_every_bonus(rollout):
    for name in [b for b in BONUSES if b != "none"]:
        spec = BonusSpec(4, RES, RES, A, N, seed=1)
        cpu = place(make_bonus(name, spec), torch.device("cpu")).compute(rollout)
        moved = Transitions(
            **{
                f.name: getattr(rollout, f.name).to("cuda")
                if isinstance(getattr(rollout, f.name), torch.Tensor) and f.name not in ("poses", "next_poses")
                else getattr(rollout, f.name)
                for f in dataclasses.fields(rollout)
            }
        )
        gpu = place(make_bonus(name, spec), torch.device("cuda")).compute(moved).cpu()
        assert torch.allclose(gpu, cpu, rtol=1e-3, atol=1e-4 * cpu.abs().mean().item()), name


@CUDA
def test_bf16_on_cuda_needs_native_support():
    assert native_bf16(torch.device("cuda")) == torch.cuda.is_bf16_supported()


def test_the_core_meter_counts_the_cores_other_processes_kept_busy(monkeypatch):
    # (machine busy core-seconds, this process's CPU seconds, wall clock) at each reading
    readings = iter([(100.0, 10.0, 50.0), (106.0, 11.0, 52.0), (106.5, 11.0, 52.01), None, (200.0, 20.0, 60.0),
                     (201.0, 25.0, 61.0)])  # fmt: skip
    monkeypatch.setattr(CoreMeter, "_now", staticmethod(lambda: next(readings)))
    meter = CoreMeter()
    assert meter.busy_elsewhere() == pytest.approx(2.5)  # 6 busy core-seconds over 2 s, 1 of them this process's
    assert meter.busy_elsewhere() == 0.0  # 10 ms apart: too short to tell
    assert meter.busy_elsewhere() == 0.0  # no /proc/stat: the learner takes every core
    assert meter.busy_elsewhere() == 0.0  # nothing to compare with
    assert meter.busy_elsewhere() == 0.0  # this process's own threads are never someone else's load
    monkeypatch.setattr(hardware_module, "available_cores", lambda: 4)
    auto = Hardware(torch_threads=None)
    assert [auto.learner_threads(busy) for busy in (0.0, 0.4, 1.6, 3.0, 9.0)] == [4, 4, 2, 1, 1]
    assert Hardware(torch_threads=3).learner_threads(9.0) == 3


def test_the_core_meter_reads_this_machine():
    reading = CoreMeter._now()
    if reading is None:
        pytest.skip("no /proc/stat on this system: the meter reads 0 and the learner takes every core")
    busy, own, _ = reading
    assert busy >= own > 0  # the machine's busy time since boot includes this process's
    assert 1 <= available_cores() <= (os.cpu_count() or 1)
