"""What a call into a compiled kernel costs from Python, by how its arrays are passed.

``kernels.step_batch`` takes its arrays one by one (33 when this was measured, 36 now) and
groups them into tuples inside (kernels.py, "the argument groups"). This prices the
alternative: 33 arrays passed as six tuples, prebuilt or built per call, against the flat
list, each to a kernel that does nothing. A (9, 1) step costs about 15 µs, so a few µs
here are a tenth of it.

    python benchmarks/dispatch.py

Figures are the best and the median of ``--repeats`` runs of ``--calls`` calls, the cases
taking turns, in µs per call.
"""

from __future__ import annotations

import argparse
import itertools
import statistics
import timeit

import numba as nb
import numpy as np

B, N = 8, 9
ARRAYS = [np.zeros((B, N, 2)) for _ in range(30)] + [
    np.zeros((B, N), dtype=np.bool_),
    np.zeros(B, dtype=np.int64),
    np.zeros((B, 2, N), dtype=np.float32),
]
CUTS = (0, 5, 8, 11, 15, 19, 33)  # six groups, of the sizes step_batch's are


@nb.njit
def flat(
    a0, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11, a12, a13, a14, a15, a16,
    a17, a18, a19, a20, a21, a22, a23, a24, a25, a26, a27, a28, a29, a30, a31, a32,
):  # type: ignore[no-untyped-def]  # fmt: skip
    return a0[0, 0, 0]


@nb.njit
def grouped(g0, g1, g2, g3, g4, g5):  # type: ignore[no-untyped-def]
    return g0[0][0, 0, 0]


def groups() -> list[tuple[np.ndarray, ...]]:
    return [tuple(ARRAYS[a:b]) for a, b in itertools.pairwise(CUTS)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--calls", type=int, default=5_000)
    ap.add_argument("--repeats", type=int, default=21)
    args = ap.parse_args()
    prebuilt = groups()
    flat(*ARRAYS)
    grouped(*prebuilt)  # compile both first
    cases = {
        "33 arrays, one by one (step_batch)": lambda: flat(*ARRAYS),
        "6 tuples, prebuilt": lambda: grouped(*prebuilt),
        "6 tuples, built per call": lambda: grouped(*groups()),
    }
    times: dict[str, list[float]] = {name: [] for name in cases}
    for _ in range(args.repeats):  # the cases take turns, so a busy spell hits them alike
        for name, call in cases.items():
            times[name].append(timeit.timeit(call, number=args.calls) / args.calls)
    print(f"{'how the arrays are passed':<38} {'best µs':>8} {'median µs':>10} {'median':>7}")
    base = statistics.median(times[next(iter(cases))])
    for name, runs in times.items():
        best, median = min(runs), statistics.median(runs)
        print(f"{name:<38} {best * 1e6:8.2f} {median * 1e6:10.2f} {median / base:6.2f}x")


if __name__ == "__main__":
    main()
