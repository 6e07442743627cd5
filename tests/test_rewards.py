"""Tests of the reward (docs/model.md §3): ``kernels.rewards`` and the constants of ``SimParams``.

The reward constants k_f, k_e, k_p; both presets (``paper``, ``delivery``) worked out by hand
on posed scenes; the penalty schedule; the episodic arrival term; the ``flockmates``
normaliser; and a hypothesis property of ``delivery`` (flying costs, the ground is free).
The float32 pairwise flocking pass is accurate to ~1e-6 relative, hence ``RTOL_F32`` on r_f.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from reference import H_DEFAULT, LN20, RTOL_F32, hand_terms, make_sim, pose, zero_gains

from flockctl.sim import FlockSim
from flockctl.sim import kernels as K

# --------------------------------------------------------------------------------------------
# reward (docs/model.md §3)


def test_reward_constants() -> None:
    sim = make_sim(3)
    h = H_DEFAULT
    assert sim.params.h == pytest.approx(h)
    assert sim.params.k_f == pytest.approx(LN20 / (0.2 * h), rel=1e-12)
    assert sim.params.k_e == pytest.approx(LN20 / (0.6 * h), rel=1e-12)
    assert sim.params.k_p == pytest.approx(math.log(2 / 0.01) / 800, rel=1e-12)
    # numerically: the corrected constants are positive
    assert sim.params.k_f == pytest.approx(0.10591513, rel=1e-7)
    assert sim.params.k_e == pytest.approx(0.0353052, rel=1e-5)
    assert sim.params.k_p == pytest.approx(0.00662290, rel=1e-5)

    sim = make_sim(3, env={"width": 60, "height": 80, "t_max": 50}, reward={"r_t": 0.1, "a": 0.5})
    assert sim.params.h == pytest.approx(100.0)
    assert sim.params.k_f == pytest.approx(math.log(10) / 20)
    assert sim.params.k_e == pytest.approx(math.log(10) / 60)
    assert sim.params.k_p == pytest.approx(math.log(4) / 50)

    sim = make_sim(3, reward={"k_f": 0.3, "k_e": 0.02})
    assert (sim.params.k_f, sim.params.k_e) == (0.3, 0.02)


REWARD_P = np.array([(10.0, 10.0), (20.0, 10.0), (10.0, 50.0)])
REWARD_G = np.array([(90.0, 90.0), (10.0, 90.0), (90.0, 10.0)])


def test_paper_reward_by_hand() -> None:
    sim = make_sim(3, reward={"preset": "paper"})
    pose(sim, REWARD_P, REWARD_G)
    sim.step(zero_gains(sim))  # nobody moves
    np.testing.assert_array_equal(sim.positions[0], REWARD_P)
    k_f, k_e = LN20 / (0.2 * H_DEFAULT), LN20 / (0.6 * H_DEFAULT)
    d12 = math.hypot(10, 40)
    r_f = np.array(
        [
            (math.exp(-k_f * 10) + math.exp(-k_f * 40)) / 2,
            (math.exp(-k_f * 10) + math.exp(-k_f * d12)) / 2,
            (math.exp(-k_f * 40) + math.exp(-k_f * d12)) / 2,
        ]
    )
    r_e = np.exp(-k_e * np.array([math.hypot(80, 80), math.hypot(10, 80), math.hypot(80, 40)]))
    pen = 0.01 * math.exp(math.log(200) / 800 * 1)
    assert sim.penalty[0] == pytest.approx(pen, rel=1e-12)
    assert pen == pytest.approx(0.0100664, rel=1e-5)
    terms = sim.terms[0]
    np.testing.assert_allclose(terms[:, K.TERM_FLOCK], r_f, rtol=RTOL_F32)
    np.testing.assert_allclose(terms[:, K.TERM_ENDPOINT], r_e, rtol=1e-12)
    np.testing.assert_array_equal(terms[:, K.TERM_ARRIVAL], 0.0)
    np.testing.assert_allclose(terms[:, K.TERM_TOTAL], r_f + r_e - pen, rtol=RTOL_F32)
    assert sim.reward[0] == pytest.approx(np.mean(r_f + r_e - pen), rel=RTOL_F32)
    assert sim.reward[0] == pytest.approx(terms[:, K.TERM_TOTAL].mean(), rel=1e-12)


def test_penalty_schedule_reaches_two_at_t_max() -> None:
    sim = make_sim(2, env={"t_max": 7}, reward={"a": 0.05})
    pose(sim, [(10, 10), (20, 20)], [(90, 90), (90, 10)])
    k_p = math.log(2 / 0.05) / 7
    for t in range(1, 8):
        sim.step(zero_gains(sim))
        assert sim.t[0] == t
        assert sim.penalty[0] == pytest.approx(0.05 * math.exp(k_p * t), rel=1e-12)
    assert sim.penalty[0] == pytest.approx(2.0, rel=1e-12)


def test_single_drone_has_no_flocking_reward() -> None:
    sim = make_sim(1, reward={"preset": "paper"})
    pose(sim, [(10, 10)], [(90, 90)])
    sim.step(zero_gains(sim))
    assert sim.terms[0, 0, K.TERM_FLOCK] == 0.0
    r_e = math.exp(-LN20 / (0.6 * H_DEFAULT) * math.hypot(80, 80))
    assert sim.terms[0, 0, K.TERM_TOTAL] == pytest.approx(r_e - sim.penalty[0], rel=1e-12)


def test_paper_episodic_arrival_only_on_last_step() -> None:
    sim = make_sim(3, env={"t_max": 3}, reward={"preset": "paper", "w_arrival": 0.7})
    g = REWARD_G.copy()
    g[0] = REWARD_P[0]  # drone 0 lands on step 1
    pose(sim, REWARD_P, g)
    k_f, k_e = LN20 / (0.2 * H_DEFAULT), LN20 / (0.6 * H_DEFAULT)
    r_f, r_e = hand_terms(REWARD_P, g, k_f, k_e)
    assert r_e[0] == 1.0
    for t in (1, 2, 3):
        sim.step(zero_gains(sim))
        assert sim.landed[0].tolist() == [True, False, False]
        pen = 0.01 * math.exp(math.log(200) / 3 * t)
        last = t == 3
        assert bool(sim.truncated[0]) is last and not sim.terminated[0]
        arrival = np.array([0.7, 0, 0]) if last else np.zeros(3)
        terms = sim.terms[0]
        np.testing.assert_array_equal(terms[:, K.TERM_ARRIVAL], arrival)
        # every drone, landed or not, earns r_f + r_e − r_p
        np.testing.assert_allclose(terms[:, K.TERM_FLOCK], r_f, rtol=RTOL_F32)
        np.testing.assert_allclose(terms[:, K.TERM_ENDPOINT], r_e, rtol=1e-12)
        total = r_f + r_e - pen + arrival
        # atol: near t_max the total crosses 0, where the float32 r_f error is absolute
        np.testing.assert_allclose(terms[:, K.TERM_TOTAL], total, rtol=RTOL_F32, atol=1e-6)
        # team: mean of totals = mean(r) + w·(1/N)·Σ landed on the last step
        assert sim.reward[0] == pytest.approx(
            np.mean(r_f + r_e - pen) + (0.7 / 3 if last else 0.0), rel=RTOL_F32
        )


def test_paper_episodic_arrival_on_termination() -> None:
    sim = make_sim(2, reward={"preset": "paper", "w_arrival": 0.7})
    p = [(10, 10), (60, 60)]
    pose(sim, p, p)
    sim.step(zero_gains(sim))
    assert sim.terminated[0] and not sim.truncated[0]
    np.testing.assert_array_equal(sim.terms[0, :, K.TERM_ARRIVAL], [0.7, 0.7])


def test_delivery_reward_by_hand() -> None:
    w_f, w_e, bonus = 0.5, 2.0, 3.0
    sim = make_sim(3, reward={"flock_weight": w_f, "endpoint_weight": w_e, "landing_bonus": bonus})
    assert sim.params.reward.preset == "delivery"  # the default
    g = REWARD_G.copy()
    g[0] = REWARD_P[0] + (1.0, 1.0)  # within 2 m: drone 0 lands on step 1
    pose(sim, REWARD_P, g)
    k_f, k_e = LN20 / (0.2 * H_DEFAULT), LN20 / (0.6 * H_DEFAULT)
    r_f, r_e = hand_terms(REWARD_P, g, k_f, k_e)
    for t in (1, 2, 3):
        sim.step(zero_gains(sim))
        pen = 0.01 * math.exp(math.log(200) / 800 * t)
        cost = w_f * r_f + w_e * r_e - pen - (w_f + w_e)
        assert (cost < 0).all()
        terms = sim.terms[0]
        if t == 1:
            arrival = np.array([bonus, 0, 0])
            total = cost + arrival  # the landing step pays its cost and earns the bonus
        else:
            arrival = np.zeros(3)
            total = np.array([0.0, cost[1], cost[2]])  # on the ground: exactly 0
            assert terms[0, K.TERM_TOTAL] == 0.0
        np.testing.assert_array_equal(terms[:, K.TERM_ARRIVAL], arrival)
        np.testing.assert_allclose(terms[:, K.TERM_TOTAL], total, rtol=RTOL_F32, atol=1e-12)
        assert sim.reward[0] == pytest.approx(total.mean(), rel=RTOL_F32)
        assert not sim.terminated[0] and not sim.truncated[0]


def test_delivery_has_no_end_of_episode_term() -> None:
    sim = make_sim(2, env={"t_max": 2})
    pose(sim, [(10, 10), (60, 60)], [(10, 11), (90, 10)])
    sim.step(zero_gains(sim))
    np.testing.assert_array_equal(sim.terms[0, :, K.TERM_ARRIVAL], [10.0, 0.0])
    sim.step(zero_gains(sim))
    assert sim.truncated[0]
    np.testing.assert_array_equal(sim.terms[0, :, K.TERM_ARRIVAL], 0.0)
    assert sim.terms[0, 0, K.TERM_TOTAL] == 0.0


def test_flock_norm_flockmates() -> None:
    p = np.array([(10.0, 10.0), (20.0, 10.0), (10.0, 50.0)])  # 0-1 mates, 2 alone
    k_f = LN20 / (0.2 * H_DEFAULT)
    sim = make_sim(3, reward={"preset": "paper", "flock_norm": "flockmates"})
    pose(sim, p, REWARD_G)
    sim.step(zero_gains(sim))
    np.testing.assert_array_equal(sim.flockmates[0], [1, 1, 0])
    e = math.exp(-k_f * 10)
    np.testing.assert_allclose(sim.terms[0, :, K.TERM_FLOCK], [e, e, 0.0], rtol=1e-12)

    # three mutual mates: mean over the two mates each
    p3 = np.array([(10.0, 10.0), (20.0, 10.0), (10.0, 25.0)])
    pose(sim, p3, REWARD_G)
    sim.step(zero_gains(sim))
    d = np.linalg.norm(p3[:, None] - p3[None], axis=-1)
    expect = (np.exp(-k_f * d).sum(axis=1) - 1) / 2
    np.testing.assert_allclose(sim.terms[0, :, K.TERM_FLOCK], expect, rtol=1e-12)


# --------------------------------------------------------------------------------------------
# property: under delivery, flying costs and the ground is free (docs/model.md §3.2)

_SIMS: dict[int, FlockSim] = {}


@st.composite
def delivery_scene(draw: st.DrawFn) -> tuple[np.ndarray, ...]:
    n = draw(st.integers(2, 6))
    coord = st.floats(0.0, 100.0, allow_nan=False)
    speed = st.floats(-10.0, 10.0, allow_nan=False)
    p = np.array(draw(st.lists(st.tuples(coord, coord), min_size=n, max_size=n)))
    v = np.array(draw(st.lists(st.tuples(speed, speed), min_size=n, max_size=n)))
    near = st.tuples(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0))
    g = np.array(
        [
            p[i] + draw(near) if draw(st.booleans()) else draw(st.tuples(coord, coord))
            for i in range(n)
        ]
    )
    gain = st.floats(0.0, 20.0, allow_nan=False)
    k = np.array(draw(st.lists(st.tuples(*[gain] * 5), min_size=n, max_size=n)))
    return p, v, g, k


@settings(max_examples=60, deadline=None)
@given(delivery_scene())
def test_delivery_airborne_costs_landed_free(scene: tuple[np.ndarray, ...]) -> None:
    p, v, g, k = scene
    n = p.shape[0]
    if n not in _SIMS:
        _SIMS[n] = make_sim(n, env={"t_max": 1000})
    sim = _SIMS[n]
    pose(sim, p, g, v)
    bonus = sim.params.reward.landing_bonus
    for _ in range(6):
        before = sim.landed[0].copy()
        sim.step(k[None])
        terms = sim.terms[0]
        new = sim.landed[0] & ~before
        for i in range(n):
            total = terms[i, K.TERM_TOTAL]
            if before[i]:
                assert total == 0.0
                assert terms[i, K.TERM_ARRIVAL] == 0.0
            elif new[i]:
                assert terms[i, K.TERM_ARRIVAL] == bonus
                assert total - bonus < 0.0
            else:
                assert terms[i, K.TERM_ARRIVAL] == 0.0
                assert total < 0.0
        if sim.terminated[0]:
            break


@pytest.mark.parametrize("r_p", [25.0, 0.2])  # contacts from the neighbour sweep; all pairs
def test_the_collision_penalty_by_hand(r_p: float) -> None:
    """delivery's reward.collision_penalty: an airborne drone pays it for every other airborne
    drone closer than env.collision_radius (0.5 m) after the step; with it at 0 (the default)
    the rewards are the same bit for bit, and the paper's preset has no such key. Within r_p
    the guidance's sweep counts the contacts, past it the reward visits every pair."""
    p = np.array([(10.0, 10.0), (10.3, 10.0), (10.0, 10.4), (10.0, 9.8)])
    g = np.array([(90.0, 90.0), (10.0, 90.0), (90.0, 10.0), (10.0, 9.9)])  # drone 3 lands
    env = {"perception_radius": r_p}
    priced = make_sim(4, env=env, reward={"collision_penalty": 2.0})
    free = make_sim(4, env=env, reward={"collision_penalty": 0.0})
    for s in (priced, free):
        pose(s, p, g)
        s.step(zero_gains(s))
    # 0–1 at 0.3 m and 0–2 at 0.4 m are in contact, 1–2 at 0.5 m is not (strictly closer);
    # drone 3, 0.2 m from drone 0, lands in this step: on the ground it touches no one
    np.testing.assert_array_equal(priced.terms[0, :, K.TERM_COLLISION], [4.0, 2.0, 2.0, 0.0])
    assert free.terms[0, :, K.TERM_COLLISION].tolist() == [0.0] * 4
    np.testing.assert_allclose(
        priced.drone_rewards[0], free.drone_rewards[0] - [4.0, 2.0, 2.0, 0.0], rtol=0, atol=1e-12
    )
    paper = make_sim(4, reward={"preset": "paper"})  # no such term: the paper's reward
    pose(paper, p, g)
    paper.step(zero_gains(paper))
    assert paper.terms[0, :, K.TERM_COLLISION].tolist() == [0.0] * 4
    with pytest.raises(Exception, match="collision_penalty"):
        make_sim(4, reward={"preset": "paper", "collision_penalty": 1.0})
