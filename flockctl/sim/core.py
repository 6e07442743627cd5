"""The batched simulator: B flocks of N drones stepped together by the compiled kernels.

``FlockSim`` owns the state and every output buffer, so a step allocates nothing; the
environments (gymnasium, SB3 VecEnvs, PettingZoo) are thin glue over one instance. Outputs are
views into buffers that the next step overwrites: copy what you keep.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numba
import numpy as np

from flockctl.config.schema import GAIN_NAMES
from flockctl.errors import UserError
from flockctl.sim import kernels as K
from flockctl.sim import params as P
from flockctl.sim.cells import grid_ints
from flockctl.sim.layout import N_GAINS
from flockctl.sim.params import SimParams
from flockctl.sim.scene import make_scene, max_obstacles
from flockctl.sim.stages import STALL_BEST, STALL_SINCE
from flockctl.sim.world import AVO_BEAM, AVO_NEAR, N_AVO, N_OBST_COLS, tiled_ints
from flockctl.types import BoolArray, Float32Array, FloatArray, IntArray

THREADED_MIN_DRONES = 256
"""B·N from which a step or reset runs on numba's threads; below it, on one. Measured with
sleeping OpenMP workers (benchmarks/busy.py): at (9, 8) a second thread gained 2 % on an
idle machine and lost 12 % on a busy one; at (9, 64) it gains 25 % idle and breaks even busy.
Training's batches (8 flocks of 9) are below it."""


class OneThreadBelow:
    """A reusable ``with`` block whose kernels run on one numba thread when the work,
    ``drones`` drones in all, is below ``minimum``: there waking a second thread costs more
    than it saves (a sleeping OpenMP worker takes tens of µs to wake). The caller's count is
    back afterwards. Made once per batch, so a step pays nothing when it does not pin (the
    switch itself, two ``numba.set_num_threads`` calls, costs ~6 µs)."""

    def __init__(self, drones: int, minimum: int) -> None:
        self.pins = drones < minimum
        self._before = 1

    def __enter__(self) -> None:
        if self.pins:
            self._before = numba.get_num_threads()
            numba.set_num_threads(1)

    def __exit__(self, *exc: object) -> None:
        if self.pins:
            numba.set_num_threads(self._before)


def set_threads(n: int | None = None) -> int:
    """Run the simulator's kernels (and ``metrics.pair_stats``) on ``n`` threads, all of
    numba's pool when None; returns the previous count.

    The kernels split a batch over flocks, or one large flock over its drones, on
    ``numba.get_num_threads()`` threads, by default every core (``NUMBA_NUM_THREADS``, read
    once at import, caps the pool). A process that already runs one simulation per core,
    such as a sweep worker, pins one thread with ``set_threads(1)``. Numbers do not depend
    on the count. Like ``numba.set_num_threads``, which it calls, it applies to the calling
    thread.
    """
    pool = int(numba.config.NUMBA_NUM_THREADS)  # type: ignore[attr-defined]
    want = pool if n is None else int(n)
    if not 1 <= want <= pool:
        raise ValueError(f"threads must be in 1..{pool} (NUMBA_NUM_THREADS), got {n}")
    previous = int(numba.get_num_threads())
    numba.set_num_threads(want)
    return previous


def compiled() -> bool:
    """Whether the fused step's machine code is in numba's cache on disk. When it is not (a
    fresh install, or the kernels changed), the first step compiles them (``flockctl.warm``)."""
    dispatcher: Any = K.step_batch
    try:
        return bool(dispatcher._cache._cache_file._load_index())
    except Exception:  # numba internals: if they change, claim nothing
        return True


class SimulationDiverged(UserError, RuntimeError):
    """The state became non-finite or exploded, or an action was not finite."""


class FlockSim:
    """B independent flocks of N drones under the guidance law of docs/model.md §2, rewarded
    per §3, among the obstacles and in the wind of §11.

    State (float64): ``positions``, ``velocities``, ``destinations`` (B, N, 2), ``landed``
    (B, N), ``t`` (B,) steps taken, ``stall`` (B, N, 2) each drone's stall counter
    (``stages.STALL_*``, kept with ``env.obs.stall``), ``obstacles`` (B, M, 5) with
    ``n_obstacles`` (B,) rows used, ``wind`` (B, 6) (``kernels.WIND_*``). After ``step``:
    ``obs`` (B, N, D) float32, ``reward`` (B,) team reward, ``terms`` (B, N, 6) per-drone
    (r_f, r_e, arrival, total, incursion, collision), ``penalty`` (B,),
    ``terminated``/``truncated`` (B,), ``gains`` (B, N, 5) and ``u`` (B, N, 2) as applied,
    ``guidance_prev`` (B, N, 5, 2), ``flockmates_prev`` (B, N) and ``avoidance_prev``
    (B, N, 8) that produced this step's control; ``guidance``/``flockmates``/``avoidance``
    are those of the current state (``avoidance`` columns: V_O x, y, nearest obstacle
    distance, inside, the four beams; ``flockctl.sim.world``).

    ``reset`` and ``step`` run on numba's threads, every core by default (``set_threads``);
    the numbers do not depend on how many.
    """

    def __init__(self, params: SimParams, batch: int = 1) -> None:
        if batch < 1:
            raise ValueError(f"batch must be >= 1, got {batch}")
        self.params = params
        self.scenario = params.scenario  # the world's one source: SimParams.from_config
        self.batch = b = batch
        self.n = n = params.n_drones
        self._prm = params.pack()
        self._lo = params.gain_low
        self._hi = params.gain_high
        self.positions: FloatArray = np.zeros((b, n, 2))
        self.velocities: FloatArray = np.zeros((b, n, 2))
        self.destinations: FloatArray = np.zeros((b, n, 2))
        self.landed: BoolArray = np.zeros((b, n), dtype=np.bool_)
        self.t: IntArray = np.zeros(b, dtype=np.int64)
        # Each drone's stall counter (stages.STALL_*), kept while env.obs.stall is on.
        self.stall: FloatArray = np.zeros((b, n, 2))
        self._order: IntArray = np.tile(np.arange(n, dtype=np.int64), (b, 1))
        self._flock_all: FloatArray = np.zeros((b, n))
        self._flock_mates: FloatArray = np.zeros((b, n))
        self.gains: FloatArray = np.zeros((b, n, N_GAINS))
        self.u: FloatArray = np.zeros((b, n, 2))
        self.new_landed: BoolArray = np.zeros((b, n), dtype=np.bool_)
        self.terms: FloatArray = np.zeros((b, n, K.N_TERMS))
        self.penalty: FloatArray = np.zeros(b)
        self.reward: FloatArray = np.zeros(b)
        self.terminated: BoolArray = np.zeros(b, dtype=np.bool_)
        self.truncated: BoolArray = np.zeros(b, dtype=np.bool_)
        self._status: IntArray = np.zeros((b, 2), dtype=np.int64)
        # float32 positions for the flocking sums, one row pair per flock: flocks step on
        # different threads, so a shared buffer would be overwritten mid-sum.
        self._scratch: Float32Array = np.zeros((b, 2, n), dtype=np.float32)
        # Each drone's contacts, counted by the neighbour search for the collision price, and
        # the cell grid of the flocking sum cut to reward.flock_tolerance and of the grid
        # neighbour search (flockctl.sim.cells; one int per flock when neither is used).
        self._contacts: FloatArray = np.zeros((b, n))
        # On a tiled map the avoidance field sorts the circles by tile in the same buffer.
        gridded = self._prm[P.FLOCK_CUT] > 0 or self._prm[P.GRID_GUIDANCE] == 1.0
        ints = grid_ints(n) if gridded else 1
        drawn = max_obstacles(self.scenario, params.env)
        m = max(drawn, 1)
        tiles = int(self._prm[P.TILES_X] * self._prm[P.TILES_Y])  # the obstacles' grid
        if tiles > 1 and drawn:
            ints = max(ints, tiled_ints(m, tiles))
        self._grid: IntArray = np.zeros((b, ints), dtype=np.int64)
        self.obs: Float32Array = np.zeros((b, n, params.obs_dim), dtype=np.float32)
        # The world of docs/model.md §11: each flock's obstacles (rows of flockctl.sim.world;
        # at least one row, so the kernels' arrays are never empty), the wind state and the
        # gusts' draws. All zero without obstacles or wind.
        self.obstacles: FloatArray = np.zeros((b, m, N_OBST_COLS))
        self.n_obstacles: IntArray = np.zeros(b, dtype=np.int64)
        self.wind: FloatArray = np.zeros((b, K.N_WIND))
        gusty = params.env.wind.gust_std > 0
        self._noise: FloatArray = np.zeros((b, params.env.t_max if gusty else 1, 2))
        # Two buffers of the fields of a state (kernels.F_*: guidance, flockmates, the
        # obstacles' avoidance field): the current state's, which drive the next step's
        # control, and the ones a step fills with the new state's. They trade places every
        # step: ``_parity`` says which is current (the properties below).
        self._fields: tuple[tuple[FloatArray, FloatArray, FloatArray], ...] = tuple(
            (np.zeros((b, n, N_GAINS, 2)), np.zeros((b, n)), np.zeros((b, n, N_AVO)))
            for _ in range(2)
        )
        for fields in self._fields:
            fields[K.F_AVO][:, :, AVO_NEAR] = np.inf
            fields[K.F_AVO][:, :, AVO_BEAM:] = np.inf
        self._parity = 0
        # The kernels' arguments after the gains, in their groups (kernels.py, "the argument
        # groups"), for each parity: built once, as a call unpacking 29 attributes (32 now) cost a
        # (9, 1) step 6 %.
        state = (
            self.positions, self.velocities, self.destinations, self.landed, self.t, self.stall
        )  # fmt: skip
        work = (
            self._order, self._flock_all, self._flock_mates, self._scratch, self._contacts,
            self._grid,
        )  # fmt: skip
        world = (self.obstacles, self.n_obstacles, self.wind, self._noise)
        reports = (self.gains, self.u, self.new_landed, self.terms, self.penalty, self.reward)
        out = (*reports, self.terminated, self.truncated, self._status, self.obs)
        now, nxt = self._fields
        self._groups = (state, now, nxt, work, world, out)  # parity 0 (flockctl.warm reads them)
        self._step_args = (
            (*state, *now, *nxt, *work, *world, *out),
            (*state, *nxt, *now, *work, *world, *out),
        )
        self._refresh_args = (
            (*state, *now, *work, *world, self.obs),
            (*state, *nxt, *work, *world, self.obs),
        )
        # Below kernels.PARALLEL_MIN_DRONES the kernels run no parallel region: nothing to pin.
        parallel = b * n >= K.PARALLEL_MIN_DRONES
        self._threads = OneThreadBelow(b * n, THREADED_MIN_DRONES if parallel else 0)

    @property
    def guidance(self) -> FloatArray:
        """(B, N, 5, 2) the guidance vectors of the current state."""
        return self._fields[self._parity][K.F_V]

    @property
    def flockmates(self) -> FloatArray:
        """(B, N) each drone's flockmate count in the current state."""
        return self._fields[self._parity][K.F_CNT]

    @property
    def avoidance(self) -> FloatArray:
        """(B, N, 8) the obstacles' avoidance field of the current state (world.AVO_*)."""
        return self._fields[self._parity][K.F_AVO]

    @property
    def guidance_prev(self) -> FloatArray:
        """(B, N, 5, 2) the guidance that produced the last step's control."""
        return self._fields[1 - self._parity][K.F_V]

    @property
    def flockmates_prev(self) -> FloatArray:
        """(B, N) the flockmate counts that produced the last step's control."""
        return self._fields[1 - self._parity][K.F_CNT]

    @property
    def avoidance_prev(self) -> FloatArray:
        """(B, N, 8) the avoidance field that produced the last step's control."""
        return self._fields[1 - self._parity][K.F_AVO]

    @property
    def drone_rewards(self) -> FloatArray:
        """(B, N) each drone's own reward r_i of the last step (a view)."""
        return self.terms[:, :, K.TERM_TOTAL]

    def reset(
        self,
        rngs: Sequence[np.random.Generator],
        which: Sequence[int] | None = None,
        options: Mapping[str, Any] | None = None,
    ) -> None:
        """Start new episodes in flocks ``which`` (default all), one generator per flock.

        ``options`` may pose the scene (``positions``, ``velocities``, ``destinations``,
        arrays N×2); what it leaves out is sampled under docs/model.md §2.6.
        """
        idx = list(range(self.batch)) if which is None else list(which)
        if len(rngs) != len(idx):
            raise ValueError(f"reset needs one generator per flock: {len(idx)} != {len(rngs)}")
        mask = np.zeros(self.batch, dtype=np.bool_)
        env = self.params.env
        wind = env.wind
        for b, rng in zip(idx, rngs, strict=True):
            pos, vel, dest, obst = make_scene(rng, env, self.scenario, self.params.h, options)
            self.positions[b], self.velocities[b], self.destinations[b] = pos, vel, dest
            self.n_obstacles[b] = len(obst)
            self.obstacles[b, : len(obst)] = obst
            self.wind[b] = 0.0
            if wind.gust_std > 0:  # g_0 ~ N(0, σ² I), then every step's draw (§11.2)
                self.wind[b, K.WIND_GX : K.WIND_GY + 1] = rng.normal(0.0, wind.gust_std, 2)
                self._noise[b] = rng.standard_normal(self._noise[b].shape)
            self.wind[b, K.WIND_X] = wind.mean[0] + self.wind[b, K.WIND_GX]
            self.wind[b, K.WIND_Y] = wind.mean[1] + self.wind[b, K.WIND_GY]
            self.landed[b] = False
            self.t[b] = 0
            self.stall[b, :, STALL_BEST] = np.hypot(*(dest - pos).T)
            self.stall[b, :, STALL_SINCE] = 0.0
            self._order[b] = np.arange(self.n)
            mask[b] = True
        self.new_landed[mask] = False
        self.terms[mask] = 0.0
        self.reward[mask] = 0.0
        self.penalty[mask] = 0.0
        self.terminated[mask] = False
        self.truncated[mask] = False
        with self._threads:
            K.refresh_batch(self._prm, mask, *self._refresh_args[self._parity])

    def step(self, gains: FloatArray | Float32Array) -> None:
        """Advance every flock one step with ``gains`` (B, N, 5) in gain units (clipped).

        Raises ``SimulationDiverged`` naming the step, flock and drone if an action is not
        finite or the state becomes non-finite or explodes.
        """
        # One layout for the kernel, whatever the caller holds (a broadcast of constant gains
        # is read-only and strided): numba compiles a kernel per argument type, and the fused
        # step takes about a minute to compile, so a second layout would compile it again.
        gains = np.require(np.asarray(gains, dtype=np.float64), requirements=["C", "W"])
        if gains.shape != (self.batch, self.n, N_GAINS):
            raise ValueError(
                f"gains must have shape {(self.batch, self.n, N_GAINS)}, got {gains.shape}"
            )
        with self._threads:
            flagged = K.step_batch(
                self._prm, self._lo, self._hi, gains, *self._step_args[self._parity]
            )
        self._parity ^= 1  # the kernel filled the other buffers with the new state's fields
        if flagged:
            self._raise_status(gains)

    def _raise_status(self, gains: FloatArray) -> None:
        """Turn the kernel's status flags into one clear error."""
        b = int(np.flatnonzero(self._status[:, 0])[0])
        code, i = (int(x) for x in self._status[b])
        where = f"step {int(self.t[b])}, flock {b}, drone {i}"
        if code == K.STATUS_BAD_ACTION:
            shown = ", ".join(f"{n}={g:g}" for n, g in zip(GAIN_NAMES, gains[b, i], strict=True))
            raise SimulationDiverged(f"non-finite gains at {where}: {shown}")
        env = self.params.env
        limits = "off" if env.v_max is None or env.a_max is None else "on"
        k_max = float(self._hi.max())
        raise SimulationDiverged(
            f"simulation diverged at {where}: position {self.positions[b, i].tolist()}, "
            f"velocity {self.velocities[b, i].tolist()}. Likely cause: gain × dt too large "
            f"(max gain {k_max:g} × dt {env.dt:g} = {k_max * env.dt:g}) with the speed/"
            f"acceleration limits {limits} (env.v_max={env.v_max}, env.a_max={env.a_max})"
        )
