"""The gymnasium environment and the learner wrapper (docs/model.md §4.2, §10)."""

from __future__ import annotations

import warnings
from typing import Any

import gymnasium
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env as gym_check_env
from reference import control_law, flockmate_counts
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import flockctl
from flockctl.envs import FlockEnv, LearnerView

STATE_KEYS = {"positions", "velocities", "destinations", "landed", "flockmates"}
STEP_KEYS = STATE_KEYS | {
    "gains",
    "u",
    "guidance",
    "reward_terms",
    "obstacle_vector",
    "inside",
    "wind",
}
TERM_KEYS = {"flock", "endpoint", "penalty", "arrival", "incursion", "collision", "total"}


def flat_info(info: dict[str, Any]) -> dict[str, Any]:
    out = {k: v for k, v in info.items() if k != "reward_terms"}
    out.update({f"reward_terms.{k}": v for k, v in info.get("reward_terms", {}).items()})
    return out


# --------------------------------------------------------------------------------------------
# registration and spaces


def test_import_registers_the_env() -> None:
    assert flockctl.ENV_ID == "flockctl/Flock-v0"
    assert "flockctl/Flock-v0" in gymnasium.registry


def test_make_with_overrides() -> None:
    env = gymnasium.make("flockctl/Flock-v0", overrides=["env.n_drones=3", "reward=paper"])
    inner = env.unwrapped
    assert isinstance(inner, FlockEnv)
    assert inner.config.env.n_drones == 3
    assert inner.config.reward.preset == "paper"
    act = env.action_space
    assert isinstance(act, spaces.Box)
    assert act.shape == (3, 5) and act.dtype == np.float32
    np.testing.assert_array_equal(act.low, np.zeros((3, 5)))
    np.testing.assert_array_equal(act.high, np.full((3, 5), 20.0))
    obs_space = env.observation_space
    assert isinstance(obs_space, spaces.Box)
    assert obs_space.shape == (3, 15) and obs_space.dtype == np.float32
    obs, _ = env.reset(seed=0)
    assert obs.shape == (3, 15) and obs.dtype == np.float32
    obs, reward, terminated, truncated, _ = env.step(act.sample())
    assert obs.shape == (3, 15) and obs.dtype == np.float32
    assert isinstance(reward, float)
    assert terminated is False and truncated is False


def test_action_space_follows_gain_limits() -> None:
    env = FlockEnv(
        overrides=[
            "env.n_drones=2",
            "env.action.low=[1,0,0.5,0,2]",
            "env.action.high=[9,8,7,6,5]",
            "baseline.gains=[5,5,1,0.1,3]",  # inside the limits, or the config is refused
        ]
    )
    assert isinstance(env.action_space, spaces.Box)
    np.testing.assert_array_equal(env.action_space.low, [[1, 0, 0.5, 0, 2]] * 2)
    np.testing.assert_array_equal(env.action_space.high, [[9, 8, 7, 6, 5]] * 2)


def test_relative_frame_observation_space() -> None:
    env = FlockEnv(overrides=["env.n_drones=4", "env.obs.frame=relative"])
    assert env.observation_space.shape == (4, 13)
    obs, _ = env.reset(seed=1)
    assert obs.shape == (4, 13)
    assert env.observation_space.contains(obs)


# --------------------------------------------------------------------------------------------
# env checkers, warnings as errors


@pytest.mark.parametrize("n", [1, 3, 9])
def test_gymnasium_env_checker(n: int) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gymnasium.make("flockctl/Flock-v0", overrides=[f"env.n_drones={n}"])
        gym_check_env(env.unwrapped)


@pytest.mark.parametrize("n", [1, 3, 9])
def test_sb3_env_checker(n: int) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_check_env(LearnerView(FlockEnv(overrides=[f"env.n_drones={n}"])))


def test_checkers_in_the_swarm_world() -> None:
    """A tiled map of 400 drones (4 × 4 tiles): observations stay inside their bounds, the
    flockmate count's included, which a tile's share scales and a drone may exceed."""
    overrides = ["env=swarm", "env.n_drones=400", "env.t_max=20"]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check_env(FlockEnv(overrides=overrides), skip_render_check=True)
        sb3_check_env(LearnerView(FlockEnv(overrides=overrides)))
    env = FlockEnv(overrides=overrides)
    obs, _ = env.reset(seed=1)
    assert obs.shape == (400, 13) and env.observation_space.contains(obs)


# --------------------------------------------------------------------------------------------
# info (docs/model.md §10)


def test_info_keys_and_shapes() -> None:
    n = 4
    env = FlockEnv(overrides=[f"env.n_drones={n}"])
    _, info = env.reset(seed=3)
    assert set(info) == STATE_KEYS
    for key in ("positions", "velocities", "destinations"):
        assert info[key].shape == (n, 2)
    assert info["landed"].shape == (n,) and info["landed"].dtype == np.bool_
    assert info["flockmates"].shape == (n,)

    _, reward, _, _, info = env.step(env.action_space.sample())
    assert set(info) == STEP_KEYS
    for key in ("positions", "velocities", "destinations", "u"):
        assert info[key].shape == (n, 2)
    assert info["landed"].shape == (n,) and info["landed"].dtype == np.bool_
    assert info["gains"].shape == (n, 5)
    assert info["guidance"].shape == (n, 5, 2)
    assert info["flockmates"].shape == (n,)
    assert info["obstacle_vector"].shape == (n, 2) and info["inside"].shape == (n,)
    assert info["wind"].shape == (2,)
    terms = info["reward_terms"]
    assert set(terms) == TERM_KEYS
    for key in TERM_KEYS - {"penalty"}:
        assert terms[key].shape == (n,)
    assert isinstance(terms["penalty"], float)
    assert reward == pytest.approx(float(np.mean(terms["total"])))


def test_reset_info_is_the_posed_state() -> None:
    env = FlockEnv(overrides=["env.n_drones=3"])
    p = np.array([(10.0, 10.0), (20.0, 10.0), (80.0, 80.0)])
    v = np.array([(1.0, 0.0), (0.0, 1.0), (0.0, 0.0)])
    g = np.array([(90.0, 90.0), (10.0, 90.0), (10.0, 10.0)])
    _, info = env.reset(seed=0, options={"positions": p, "velocities": v, "destinations": g})
    np.testing.assert_array_equal(info["positions"], p)
    np.testing.assert_array_equal(info["velocities"], v)
    np.testing.assert_array_equal(info["destinations"], g)
    np.testing.assert_array_equal(info["landed"], False)
    np.testing.assert_array_equal(info["flockmates"], [1, 1, 0])


def test_step_info_guidance_is_pre_step() -> None:
    n = 6
    env = FlockEnv(overrides=[f"env.n_drones={n}", "scenario=corridor"])  # a tight flock
    r_p = env.config.env.perception_radius
    a_max = env.config.env.a_max
    assert a_max is not None
    rng = np.random.default_rng(5)
    _, prev = env.reset(seed=4)
    prev_guidance = env.sim.guidance[0].copy()
    assert prev["flockmates"].sum() > 0
    differs = False
    for _ in range(60):
        action = rng.uniform(0, 20, (n, 5)).astype(np.float32)
        _, _, terminated, truncated, info = env.step(action)
        # flockmates and guidance of the state before the step
        np.testing.assert_array_equal(info["flockmates"], prev["flockmates"])
        np.testing.assert_array_equal(
            info["flockmates"], flockmate_counts(prev["positions"], prev["landed"], r_p)
        )
        np.testing.assert_array_equal(info["guidance"], prev_guidance)
        to_goal = prev["destinations"] - prev["positions"]
        unit = to_goal / np.linalg.norm(to_goal, axis=1, keepdims=True)
        airborne = ~prev["landed"]
        np.testing.assert_allclose(info["guidance"][airborne, 0], unit[airborne], atol=1e-12)
        np.testing.assert_array_equal(info["guidance"][:, 4], prev["velocities"])
        # gains as applied, u from those gains and that guidance
        expect_gains = np.where(prev["landed"][:, None], 0.0, action.astype(np.float64))
        np.testing.assert_array_equal(info["gains"], expect_gains)
        expect_u = control_law(info["gains"], info["guidance"], a_max)
        np.testing.assert_allclose(info["u"], expect_u, rtol=1e-12, atol=1e-12)
        # the new state's guidance is a different thing
        differs |= not np.allclose(env.sim.guidance[0], info["guidance"])
        prev, prev_guidance = info, env.sim.guidance[0].copy()
        if terminated or truncated:
            break
    assert differs


# --------------------------------------------------------------------------------------------
# reproducibility


def rollout(seed: int, gains: np.ndarray) -> list[tuple[Any, ...]]:
    env = FlockEnv(overrides=[f"env.n_drones={gains.shape[1]}"])
    obs, info = env.reset(seed=seed)
    record: list[tuple[Any, ...]] = [(obs, 0.0, False, False, flat_info(info))]
    for action in gains:
        obs, reward, terminated, truncated, info = env.step(action)
        record.append((obs, reward, terminated, truncated, flat_info(info)))
        if terminated or truncated:
            obs, info = env.reset()
            record.append((obs, 0.0, False, False, flat_info(info)))
    return record


def test_same_seed_same_episode() -> None:
    n = 5
    space = FlockEnv(overrides=[f"env.n_drones={n}"]).action_space
    gains = np.random.default_rng(99).uniform(space.low, space.high, (500, n, 5))
    gains = gains.astype(np.float32)
    a, b = rollout(7, gains), rollout(7, gains)
    assert len(a) == len(b) >= 501
    for (oa, ra, ta, ua, ia), (ob, rb, tb, ub, ib) in zip(a, b, strict=True):
        np.testing.assert_array_equal(oa, ob)
        assert ra == rb and ta == tb and ua == ub
        assert ia.keys() == ib.keys()
        for key in ia:
            np.testing.assert_array_equal(ia[key], ib[key], err_msg=key)

    c = rollout(8, gains)
    assert not np.array_equal(a[0][0], c[0][0])
    assert not np.array_equal(a[0][4]["positions"], c[0][4]["positions"])
    assert [r[1] for r in a[1:50]] != [r[1] for r in c[1:50]]


# --------------------------------------------------------------------------------------------
# observations stay inside the observation space


@pytest.mark.parametrize("policy", ["high", "random"])
def test_observations_stay_in_space(policy: str) -> None:
    env = FlockEnv()
    space = env.observation_space
    act = env.action_space
    rng = np.random.default_rng(11)
    obs, _ = env.reset(seed=0)
    episodes = 0
    for _ in range(2000):
        assert obs.dtype == np.float32
        assert np.isfinite(obs).all()
        assert space.contains(obs)
        action = act.high if policy == "high" else rng.uniform(act.low, act.high)
        obs, reward, terminated, truncated, _ = env.step(action.astype(np.float32))
        assert np.isfinite(reward)
        if terminated or truncated:
            episodes += 1
            obs, _ = env.reset()
    assert space.contains(obs)
    assert episodes >= 2  # 800-step episodes: some resets happened


def test_step_after_episode_end_raises() -> None:
    env = FlockEnv(overrides=["env.n_drones=2", "env.t_max=2"])
    env.reset(seed=0)
    action = np.zeros((2, 5), dtype=np.float32)
    env.step(action)
    _, _, _, truncated, _ = env.step(action)
    assert truncated
    with pytest.raises(RuntimeError):
        env.step(action)


# --------------------------------------------------------------------------------------------
# LearnerView


def test_learner_view_rescales_actions() -> None:
    low, high = [1, 0, 0.5, 0, 2], [9, 8, 7.5, 20, 5]
    env = LearnerView(
        FlockEnv(
            overrides=[
                "env.n_drones=3",
                f"env.action.low=[{','.join(map(str, low))}]",
                f"env.action.high=[{','.join(map(str, high))}]",
                "baseline.gains=[5,5,1,0.1,3]",
            ]
        )
    )
    assert isinstance(env.action_space, spaces.Box)
    assert env.action_space.shape == (3, 5) and env.action_space.dtype == np.float32
    np.testing.assert_array_equal(env.action_space.low, -1.0)
    np.testing.assert_array_equal(env.action_space.high, 1.0)
    assert env.observation_space.shape == (45,)
    lo = np.tile(np.array(low, np.float32), (3, 1))
    hi = np.tile(np.array(high, np.float32), (3, 1))
    mid = (np.tile(np.array(low, float), (3, 1)) + np.tile(np.array(high, float), (3, 1))) / 2
    np.testing.assert_allclose(env.to_gains(-np.ones((3, 5))), lo, rtol=1e-6)
    np.testing.assert_allclose(env.to_gains(np.ones((3, 5))), hi, rtol=1e-6)
    np.testing.assert_allclose(env.to_gains(np.zeros((3, 5))), mid, rtol=1e-6)
    np.testing.assert_allclose(env.to_gains(np.full((3, 5), 3.0)), hi, rtol=1e-6)  # clipped

    obs, _ = env.reset(seed=0)
    assert obs.shape == (45,)
    for action, expect in ((-1.0, lo), (1.0, hi), (0.0, mid)):
        obs, _, _, _, info = env.step(np.full((3, 5), action, dtype=np.float32))
        assert obs.shape == (45,) and env.observation_space.contains(obs)
        np.testing.assert_allclose(info["gains"], expect, rtol=1e-6)
