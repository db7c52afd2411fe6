"""Camera model throughput on 100k points (the solver's per-iteration load).

Baselines measured in the same run: cv2.projectPoints (radtan) and cv2.fisheye.projectPoints (kb),
which compute projection and both Jacobians in C++.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from functools import partial

import numpy as np

N = 100_000
TYPICAL: dict[str, list[float]] = {
    "pinhole": [1200, 1210, 512, 384],
    "eucm": [0.55, 1.1, 1200, 1210, 520, 380],
    "ucm": [0.3, 1200, 1210, 520, 380],
    "mei": [0.3, -0.1, 0.02, 0.001, 0.001, -0.0015, 1200, 1210, 520, 380],
    "radtan": [1200, 1210, 520, 380, -0.12, 0.05, 0.001, -0.002, 0.01],
    "kb": [1200, 1210, 520, 380, 0.05, -0.01, 0.003, -0.001],
    "ds": [1200, 1210, 520, 380, -0.1, 0.55],
}


def best(fn: Callable[[], object], repeat: int = 5) -> float:
    """Best wall time of ``repeat`` calls, seconds."""
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def main() -> None:
    import cv2

    from pixart_cli import cameras

    rng = np.random.default_rng(0)
    X = np.column_stack([rng.uniform(-0.4, 0.4, (N, 2)), rng.uniform(1, 3, N)])
    Xcv = X.reshape(-1, 1, 3)
    z3 = np.zeros(3)
    base: dict[str, float] = {}
    for name in ("radtan", "kb"):
        v = np.array(TYPICAL[name])
        K = np.array([[v[0], 0, v[2]], [0, v[1], v[3]], [0, 0, 1.0]])
        if name == "radtan":
            dist = v[[4, 5, 6, 7, 8]]
            base[name] = best(partial(cv2.projectPoints, Xcv, z3, z3, K, dist))
        else:
            base[name] = best(partial(cv2.fisheye.projectPoints, Xcv, z3, z3, K, v[4:]))
    print(f"baseline cv2 with Jacobians, {N} points: radtan {base['radtan'] * 1e3:.1f} ms, "
          f"kb {base['kb'] * 1e3:.1f} ms")
    print(f"{'model':8s} {'project ms':>11s} {'jacobian ms':>12s} {'unproject ms':>13s} {'jac/cv2':>8s}")
    for name in sorted(cameras.MODELS):
        m = cameras.get(name)
        v = np.array(TYPICAL.get(name, list(m.from_pinhole(1200, 1200, 512, 384))))
        uv, _ = m.project(v, X)
        tp = best(partial(m.project, v, X))
        tj = best(partial(m.project_jacobian, v, X))
        tu = best(partial(m.unproject, v, uv))
        ratio = f"{tj / base[name]:8.2f}" if name in base else f"{'':8s}"
        print(f"{name:8s} {tp * 1e3:11.1f} {tj * 1e3:12.1f} {tu * 1e3:13.1f} {ratio}")
