"""The VecEnvs and the PettingZoo env agree with the single gymnasium env step for step."""

from __future__ import annotations

import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test
from pettingzoo.utils.conversions import parallel_to_aec

from flockctl.config import load_config
from flockctl.envs import FlockEnv
from flockctl.envs.parallel import FlockParallelEnv
from flockctl.envs.vec import CentralVecEnv, SharedVecEnv, make_vec_env

OVR = ["env.n_drones=3", "env.t_max=60"]


def _twin(vec: CentralVecEnv | SharedVecEnv, b: int) -> tuple[FlockEnv, np.ndarray]:
    """A FlockEnv posed exactly as flock b of ``vec`` after its reset."""
    env = FlockEnv(config=vec.cfg)
    s = vec.sim
    obs, _ = env.reset(options={"positions": s.positions[b], "destinations": s.destinations[b]})
    return env, obs


@pytest.mark.parametrize("cls", [CentralVecEnv, SharedVecEnv])
def test_vec_env_matches_gym_env(cls: type[CentralVecEnv]) -> None:
    cfg = load_config(None, [*OVR, "reward.credit_lambda=1"])
    vec = cls(cfg, n_flocks=2, seed=3)
    obs = vec.reset()
    n = cfg.env.n_drones
    twins = [_twin(vec, b) for b in range(2)]
    for b, (_, o) in enumerate(twins):
        np.testing.assert_array_equal(obs.reshape(2, n, -1)[b], o)
    rng = np.random.default_rng(0)
    last: dict[int, tuple[np.ndarray, bool]] = {}
    for _ in range(cfg.env.t_max):
        act = rng.uniform(-1, 1, size=(2, n, 5)).astype(np.float32)
        obs, rew, dones, infos = vec.step(act.reshape(vec.num_envs, *vec.action_space.shape))
        for b, (env, _) in enumerate(twins):
            o, r, term, trunc, info = env.step(vec.scale(act[b]))
            last[b] = (o, bool(trunc and not term))
            got = obs.reshape(2, n, -1)[b] if not (term or trunc) else None
            if got is not None:
                np.testing.assert_allclose(got, o, rtol=1e-6, atol=1e-7)
            if cls is CentralVecEnv:
                assert rew[b] == pytest.approx(r)
                assert dones[b] == (term or trunc)
            else:
                np.testing.assert_allclose(
                    rew[b * n : (b + 1) * n], info["reward_terms"]["total"], rtol=1e-6
                )
                assert dones[b * n : (b + 1) * n].tolist() == [term or trunc] * n
        if dones.all():
            break
    assert dones.all()  # t_max truncates both flocks together
    per = vec.num_envs // 2
    for b in range(2):
        first = infos[b * per]
        final_obs, cut = last[b]
        assert first["TimeLimit.truncated"] is cut  # truncated at t_max, not all landed
        terminal = np.stack([infos[b * per + k]["terminal_observation"] for k in range(per)])
        np.testing.assert_allclose(
            terminal.reshape(final_obs.shape), final_obs, rtol=1e-6, atol=1e-7
        )
        assert first["episode"]["l"] == cfg.env.t_max
        assert all("episode" not in infos[b * per + k] for k in range(1, per))  # counted once


def test_shared_vec_env_is_one_slot_per_drone_and_credit_mixes() -> None:
    cfg = load_config(None, [*OVR, "env.control=shared", "reward.credit_lambda=0.25"])
    vec = make_vec_env(cfg, n_flocks=4)
    assert isinstance(vec, SharedVecEnv) and vec.num_envs == 12
    assert vec.observation_space.shape == (15,) and vec.action_space.shape == (5,)
    vec.reset()
    _, rew, _, _ = vec.step(np.zeros((12, 5), dtype=np.float32))
    own = vec.sim.terms[:, :, 3]
    expect = 0.25 * own + 0.75 * vec.sim.reward[:, None]
    np.testing.assert_allclose(rew, expect.reshape(-1), rtol=1e-6)


def test_vec_env_seeding_is_reproducible() -> None:
    cfg = load_config(None, OVR)
    a, b, c = CentralVecEnv(cfg, 2, seed=1), CentralVecEnv(cfg, 2, seed=1), CentralVecEnv(cfg, 2, 2)
    np.testing.assert_array_equal(a.reset(), b.reset())
    assert not np.array_equal(a.reset(), c.reset())


def test_pettingzoo_parallel_and_aec_api() -> None:
    parallel_api_test(FlockParallelEnv(overrides=OVR), num_cycles=100)
    api_test(parallel_to_aec(FlockParallelEnv(overrides=OVR)), num_cycles=100)


def test_parallel_env_matches_gym_env() -> None:
    par = FlockParallelEnv(overrides=OVR)
    env = FlockEnv(overrides=OVR)
    obs, _ = par.reset(seed=5)
    o, _ = env.reset(seed=5)
    np.testing.assert_array_equal(np.stack([obs[a] for a in par.possible_agents]), o)
    gains = np.tile(np.array([5, 20, 1, 0.1, 0.25], dtype=np.float32), (3, 1))
    obs, rew, *_ = par.step({a: gains[i] for i, a in enumerate(par.agents)})
    o, _, _, _, info = env.step(gains)
    np.testing.assert_array_equal(np.stack([obs[a] for a in par.possible_agents]), o)
    np.testing.assert_allclose([rew[a] for a in par.possible_agents], info["reward_terms"]["total"])
