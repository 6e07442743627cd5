"""flockctl/learn/agents.py over every algorithm and control structure: build, learn a few
steps, save, load, and an untrained policy that flies baseline.gains."""

from __future__ import annotations

import io
import json
import pickle
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from flockctl.config import ConfigError, load_config
from flockctl.envs.vec import make_vec_env
from flockctl.learn.agents import build_model, controller, model_arguments
from flockctl.learn.checkpoint import (
    LAYOUT_MEMBER,
    CheckpointError,
    LayoutMismatch,
    PolicyLayout,
    checkpoints,
    load_weights,
    read_layout,
    restore,
    save_checkpoint,
    save_state,
)
from flockctl.sim import FlockSim, SimParams

SMOKE = str(Path(__file__).resolve().parents[1] / "conf" / "smoke.yaml")
ALGOS = ["a2c", "ppo", "sac", "td3"]
CONTROLS = ["central", "shared"]
START_TOLERANCE = 0.05
"""|gain − baseline.gains| an untrained policy may show [gain units]: 0.25 % of the 0–20 box."""


def _cfg(algo: str, control: str, *more: str) -> object:
    small = ["agent.params.learning_starts=16", "agent.params.buffer_size=500"]
    off_policy = small if algo in ("sac", "td3") else []
    return load_config(SMOKE, [f"agent={algo}", f"env.control={control}", *off_policy, *more])


@pytest.mark.parametrize("control", CONTROLS)
@pytest.mark.parametrize("algo", ALGOS)
def test_build_learn_save_load(tmp_path: Path, algo: str, control: str) -> None:
    cfg = _cfg(algo, control)
    model = build_model(cfg, make_vec_env(cfg))  # type: ignore[arg-type]
    model.learn(64)
    path = tmp_path / "m.zip"
    save_checkpoint(model, path, cfg)  # type: ignore[arg-type]
    assert read_layout(path) == PolicyLayout.of(cfg)  # type: ignore[arg-type]
    fresh = build_model(cfg, make_vec_env(cfg))  # type: ignore[arg-type]
    load_weights(fresh, path, cfg)  # type: ignore[arg-type]
    for a, b in zip(
        model.policy.state_dict().values(), fresh.policy.state_dict().values(), strict=True
    ):
        assert torch.equal(a, b)


@pytest.mark.parametrize("control", CONTROLS)
@pytest.mark.parametrize("algo", ALGOS)
def test_an_untrained_policy_flies_baseline_gains(algo: str, control: str) -> None:
    """agent.init_gains=baseline: every gain within START_TOLERANCE of baseline.gains along
    real episodes (the ±0.97 clip of SAC/TD3 had started K_c at 0.3 instead of 0.1)."""
    cfg = _cfg(algo, control)
    model = build_model(cfg, make_vec_env(cfg, n_flocks=1))  # type: ignore[arg-type]
    sim = FlockSim(SimParams.from_config(cfg), batch=4)  # type: ignore[arg-type]
    sim.reset([np.random.default_rng(k) for k in range(4)])
    act = controller(model, cfg)  # type: ignore[arg-type]
    base = np.array(cfg.baseline.gains)  # type: ignore[attr-defined]
    for _ in range(60):
        gains = act(sim)
        assert np.abs(gains - base).max() < START_TOLERANCE
        sim.step(gains)


@pytest.mark.parametrize("algo", ["ppo", "a2c"])
def test_a_reference_start_is_the_given_gains_for_every_observation(algo: str) -> None:
    """agent.init_gains=reference: the mean action is the reference gains, to rounding, for
    any observation (the output layer's weights are zero), inside the box at its edges."""
    cfg = load_config(SMOKE, [f"agent={algo}", "agent.init_gains=reference"])
    gains = (0.0, 20.0, 1.0, 0.3, 0.25)  # K_a at its lower limit, K_s at its upper
    model = build_model(cfg, make_vec_env(cfg, n_flocks=1), reference=gains)
    # PPO's preset squashes: an edge gain starts 5e-5 of the box inside it (docs/model.md §5.1)
    edge = 1.1e-3 if cfg.agent.squashed else 1e-5
    obs = np.random.default_rng(0).normal(0.0, 50.0, (64, *model.observation_space.shape))
    act = controller(model, cfg)  # type: ignore[arg-type]
    sim = FlockSim(SimParams.from_config(cfg), batch=4)  # type: ignore[arg-type]
    sim.reset([np.random.default_rng(k) for k in range(4)])
    np.testing.assert_allclose(act(sim), np.broadcast_to(gains, (4, 9, 5)), atol=edge)
    mean, _ = model.predict(obs.astype(np.float32), deterministic=True)
    assert np.ptp(mean, axis=0).max() == 0.0  # the same action whatever the observation


EDGE_GAINS = (0.0, 20.0, 1.0, 0.1, 0.25)
"""K_a at its lower limit, K_s at its upper, K_c and K_d a few hundredths of the box above 0."""


@pytest.mark.parametrize("algo", ["ppo", "a2c"])
def test_a_squashed_policy_samples_inside_the_box_around_its_mean(algo: str) -> None:
    """agent.distribution=squashed: the mean action is the reference (to 5e-5 of the box at
    its edges), samples lie inside the box with finite log-probabilities (no NaN at an edge),
    their median is the mean action and nothing is clipped: the rollouts fly the law that
    ``eval`` judges, with noise that shrinks toward an edge."""
    cfg = load_config(
        SMOKE, [f"agent={algo}", "agent.init_gains=reference", "agent.distribution=squashed"]
    )
    model = build_model(cfg, make_vec_env(cfg, n_flocks=1), reference=EDGE_GAINS)
    obs = torch.as_tensor(
        np.random.default_rng(0).normal(0.0, 50.0, (4000, *model.observation_space.shape)),
        dtype=torch.float32,
    )
    with torch.no_grad():
        dist = model.policy.get_distribution(obs)
        mean = dist.mode()
        samples = dist.sample()
        logp = model.policy.get_distribution(obs).log_prob(samples)
    gains = lambda a: 10.0 * (a.numpy().reshape(-1, 9, 5) + 1.0)  # noqa: E731 (0-20 box)
    np.testing.assert_allclose(gains(mean), np.broadcast_to(EDGE_GAINS, (4000, 9, 5)), atol=1.1e-3)
    assert torch.all(samples.abs() <= 1.0) and torch.isfinite(logp).all()
    g = gains(samples)
    np.testing.assert_allclose(np.median(g, axis=(0, 1)), EDGE_GAINS, rtol=0.05, atol=1.1e-3)
    assert g[..., 3].min() > 0.0 and g[..., 1].max() <= 20.0  # K_c never clipped to 0
    spread = np.percentile(g, 90, axis=(0, 1)) - np.percentile(g, 10, axis=(0, 1))
    assert spread[3] < 0.2 * spread[2]  # K_c = 0.1 is shaken a fraction of what K_al = 1 is


def test_a_squashed_checkpoint_is_not_flown_as_a_gaussian_one(tmp_path: Path) -> None:
    squashed = load_config(SMOKE, ["agent.distribution=squashed"])
    model = build_model(squashed, make_vec_env(squashed, n_flocks=1))
    save_checkpoint(model, tmp_path / "s.zip", squashed)
    plain = load_config(SMOKE, ["agent.distribution=gaussian"])
    with pytest.raises(LayoutMismatch, match="trained for ppo, squashed actions, central"):
        load_weights(build_model(plain, make_vec_env(plain, n_flocks=1)), tmp_path / "s.zip", plain)
    load_weights(
        build_model(squashed, make_vec_env(squashed, n_flocks=1)), tmp_path / "s.zip", squashed
    )


def test_sac_cannot_be_asked_for_an_unsquashed_gaussian() -> None:
    with pytest.raises(ConfigError, match="distribution: sac always squashes"):
        load_config(SMOKE, ["agent=sac", "agent.distribution=gaussian"])
    cfg = _cfg("sac", "central", "agent.distribution=squashed")  # what SAC does anyway
    model = build_model(cfg, make_vec_env(cfg, n_flocks=1))  # type: ignore[arg-type]
    assert type(model.policy).__name__ == "SACPolicy"


def test_model_arguments_record_the_batch_size_sb3_gets() -> None:
    cfg = load_config(None, ["agent.params.batch_size=1100"])
    args = model_arguments(cfg, num_envs=72)  # 8 flocks × 9 drones
    assert args["algo"] == "PPO" and args["n_steps"] == 128
    assert args["batch_size"] == 1152  # 9216 samples in 8 equal minibatches
    model = build_model(cfg, make_vec_env(cfg, n_flocks=8))
    assert model.batch_size == args["batch_size"]  # type: ignore[attr-defined]
    json.dumps(args)  # JSON-ready for run.json


def test_a_checkpoint_of_another_algorithm_is_refused_naming_both(tmp_path: Path) -> None:
    a2c = load_config(SMOKE, ["agent=a2c"])
    model = build_model(a2c, make_vec_env(a2c, n_flocks=1))
    save_checkpoint(model, tmp_path / "a2c.zip", a2c)
    ppo = load_config(SMOKE)
    target = build_model(ppo, make_vec_env(ppo, n_flocks=1))
    with pytest.raises(LayoutMismatch) as info:
        load_weights(target, tmp_path / "a2c.zip", ppo)
    msg = str(info.value)
    assert "trained for a2c, central control, N = 9, observation paper-15" in msg
    assert "asks for ppo, squashed actions, central control, N = 9, observation paper-15" in msg
    shared = load_config(SMOKE, ["env.control=shared", "env.obs.frame=relative"])
    with pytest.raises(LayoutMismatch, match="shared control, observation relative-13"):
        load_weights(
            build_model(shared, make_vec_env(shared, n_flocks=1)), tmp_path / "a2c.zip", shared
        )


def _with_member(src: Path, dst: Path, name: str, body: bytes) -> Path:
    with zipfile.ZipFile(src) as a, zipfile.ZipFile(dst, "w") as b:
        for item in a.infolist():
            b.writestr(item, body if item.filename == name else a.read(item.filename))
    return dst


def test_a_pickle_payload_is_refused_and_never_runs(tmp_path: Path) -> None:
    cfg = load_config(SMOKE)
    model = build_model(cfg, make_vec_env(cfg, n_flocks=1))
    good = tmp_path / "good.zip"
    save_checkpoint(model, good, cfg)
    marker = tmp_path / "pwned"

    class Payload:
        def __reduce__(self) -> tuple[object, tuple[str]]:
            import os

            return (os.system, (f"touch {marker}",))

    evil = _with_member(good, tmp_path / "evil.zip", "policy.pth", pickle.dumps(Payload()))
    with pytest.raises(CheckpointError, match=r"truncated or corrupt"):
        load_weights(build_model(cfg, make_vec_env(cfg, n_flocks=1)), evil, cfg)
    assert not marker.exists()
    data = _with_member(good, tmp_path / "data.zip", "data", pickle.dumps(Payload()))
    load_weights(build_model(cfg, make_vec_env(cfg, n_flocks=1)), data, cfg)  # data: never read
    assert not marker.exists()
    buf = io.BytesIO()
    torch.save({"x": torch.zeros(1)}, buf)
    odd = _with_member(good, tmp_path / "odd.zip", "policy.pth", buf.getvalue())
    with pytest.raises(CheckpointError, match="does not fit"):
        load_weights(build_model(cfg, make_vec_env(cfg, n_flocks=1)), odd, cfg)


def test_old_checkpoints_without_a_layout_still_load(tmp_path: Path) -> None:
    cfg = load_config(SMOKE)
    model = build_model(cfg, make_vec_env(cfg, n_flocks=1))
    model.save(tmp_path / "plain.zip")  # SB3's own save: no flockctl.json
    assert read_layout(tmp_path / "plain.zip") is None
    with zipfile.ZipFile(tmp_path / "plain.zip") as z:
        assert LAYOUT_MEMBER not in z.namelist()
    load_weights(build_model(cfg, make_vec_env(cfg, n_flocks=1)), tmp_path / "plain.zip", cfg)


def test_checkpoints_are_pruned_to_the_newest_k(tmp_path: Path) -> None:
    cfg = load_config(SMOKE, ["train.keep_checkpoints=3"])
    model = build_model(cfg, make_vec_env(cfg))
    (tmp_path / "ckpt_000000000007.tmp.zip").write_bytes(b"PK")  # a dead save
    for k in range(1, 7):
        model.num_timesteps = 100 * k
        save_state(model, tmp_path, cfg)
    assert [s for s, _ in checkpoints(tmp_path)] == [400, 500, 600]
    assert not list(tmp_path.glob("*.tmp.zip"))


def test_off_policy_resume_restores_the_replay_buffer(tmp_path: Path) -> None:
    cfg = load_config(
        SMOKE, ["agent=sac", "agent.params.buffer_size=2000", "agent.params.learning_starts=50"]
    )
    model = build_model(cfg, make_vec_env(cfg))
    model.learn(200)
    save_state(model, tmp_path, cfg)
    fresh = build_model(cfg, make_vec_env(cfg))
    assert restore(fresh, tmp_path, cfg) == model.num_timesteps
    a, b = model.replay_buffer, fresh.replay_buffer
    assert a is not None and b is not None and a.pos == b.pos and a.pos > 0
    assert (a.observations == b.observations).all() and (a.rewards == b.rewards).all()


def test_even_minibatch_splits_the_rollout() -> None:
    from flockctl.learn.agents import even_minibatch

    assert even_minibatch(9216, 1152) == 1152  # 8 flocks × 9 drones × 128 steps
    assert even_minibatch(1024, 1152) == 1024  # central: one minibatch
    assert even_minibatch(2304, 1024) == 1152
    assert all(r % even_minibatch(r, t) == 0 for r in (640, 1000, 4608) for t in (64, 300))


def test_gsde_and_the_squashed_distribution_are_not_combined() -> None:
    cfg = load_config(SMOKE, ["agent.distribution=squashed", "agent.params.use_sde=true"])
    with pytest.raises(ConfigError, match=r"agent\.params\.use_sde: gSDE brings its own"):
        build_model(cfg, make_vec_env(cfg, n_flocks=1))


@pytest.mark.parametrize("control", CONTROLS)
def test_the_squashed_policy_computes_sb3s_log_probabilities_and_values(control: str) -> None:
    """SquashedPolicy's own forward and evaluate_actions give the numbers SB3's generic path
    gives through torch.distributions (to float32 rounding), with trained-looking weights and
    actions up to a hair inside the box's edges; the same noise draws the same actions, in
    the action space's shape (N × 5 under central control)."""
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.common.preprocessing import get_action_dim

    cfg = load_config(None, [f"env.control={control}"])
    model = build_model(cfg, make_vec_env(cfg, n_flocks=1))
    policy = model.policy
    gen = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for p in policy.parameters():
            p.copy_(torch.randn(p.shape, generator=gen) * 0.3)
    obs = torch.randn(512, *model.observation_space.shape, generator=gen)
    dim = get_action_dim(model.action_space)
    actions = torch.tanh(torch.randn(512, dim, generator=gen) * 2.0)
    actions[0] = 1.0 - 1e-7  # stored at the edge: the clamp inside arctanh decides
    values, logp, entropy = policy.evaluate_actions(obs, actions)
    ref_values, ref_logp, ref_entropy = ActorCriticPolicy.evaluate_actions(policy, obs, actions)
    assert entropy is None and ref_entropy is None  # no closed form, as SB3's distribution
    torch.testing.assert_close(values, ref_values)
    torch.testing.assert_close(logp, ref_logp, rtol=1e-5, atol=2e-3)
    for deterministic in (False, True):
        torch.manual_seed(1)
        a, v, lp = policy.forward(obs, deterministic=deterministic)
        torch.manual_seed(1)
        ref_a, ref_v, ref_lp = ActorCriticPolicy.forward(policy, obs, deterministic=deterministic)
        torch.testing.assert_close(a, ref_a)
        torch.testing.assert_close(v, ref_v)
        torch.testing.assert_close(lp, ref_lp, rtol=1e-5, atol=1e-4)
    assert logp.requires_grad and values.requires_grad


def test_ppo_steps_with_sb3s_adam_fused() -> None:
    cfg = load_config(None, [])
    optimiser = build_model(cfg, make_vec_env(cfg, n_flocks=1)).policy.optimizer
    assert isinstance(optimiser, torch.optim.Adam)
    (group,) = optimiser.param_groups
    assert group["fused"] and group["eps"] == 1e-5 and group["lr"] == cfg.agent.learning_rate


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_a_linear_learning_rate_falls_from_its_value_to_zero_at_the_cap(algo: str) -> None:
    """``agent.lr_schedule=linear``: each update's learning rate is ``learning_rate`` times
    the share of the budget left (PPO: after each of 4 rollouts 3/4, 2/4, 1/4, 0 of it; SAC:
    falling at every step); ``constant`` keeps it."""
    from stable_baselines3.common.callbacks import BaseCallback

    class Rates(BaseCallback):
        """The learning rate in force at every step (set by the last update before it)."""

        def __init__(self) -> None:
            super().__init__()
            self.seen: list[float] = []

        def _on_step(self) -> bool:
            self.seen.append(_rate(self.model))
            return True

    def _rate(model: Any) -> float:
        opt = model.policy.optimizer if algo == "ppo" else model.actor.optimizer
        return float(opt.param_groups[0]["lr"])

    for schedule in ("linear", "constant"):
        cfg: Any = _cfg(algo, "shared", f"agent.lr_schedule={schedule}", "agent.learning_rate=1e-3")
        model = build_model(cfg, make_vec_env(cfg))
        total = 4 * 128 * model.n_envs if algo == "ppo" else 40 * model.n_envs
        rates = Rates()
        model.learn(total, callback=rates)
        if schedule == "constant":
            assert set(rates.seen) == {1e-3} and _rate(model) == 1e-3
        elif algo == "ppo":
            assert sorted(set(rates.seen)) == pytest.approx([2.5e-4, 5e-4, 7.5e-4, 1e-3])
            assert _rate(model) == 0.0
        else:
            assert rates.seen == sorted(rates.seen, reverse=True) and rates.seen[0] == 1e-3
            assert _rate(model) < 1e-3 * 2 / 40
