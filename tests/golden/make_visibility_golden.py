#!/usr/bin/env python3
"""Makes tests/golden/visibility_small.json once, from a plain numpy transcription of the
paper's equations (no range cut, product-form soft union, the paper's J):

    d = |c - p|, phi = atan2(dy, dx), dtheta = atan2(sin(phi - theta), cos(phi - theta))
    R = sigmoid(k_r (r_max - d)), A = sigmoid(k_theta (theta_fov - |dtheta|)), V_t = R A
    V_b = 1 - prod_t (1 - V_t), V_union = 1 - prod_b (1 - V_b)
    J = 1 - sum(B (1 - V_union)) / (sum B + eps)

The gradient of J is taken by central differences (h = 1e-6) in float64, independently of
the analytic gradient the Rust code implements. Run: python3 make_visibility_golden.py
(needs numpy). The Rust test tests/golden.rs never calls Python.
"""
import json
import numpy as np

H, W = 24, 32
R_MAX, FOV_DEG, K_R, K_THETA, EPS = 9.0, 70.0, 0.8, 4.0, 1e-6

rng = np.random.default_rng(20261214)
belief = rng.uniform(0.0, 1.0, size=(H, W))
belief[rng.uniform(size=(H, W)) < 0.1] = 0.0
trajs = [
    [[rng.uniform(2.3, W - 2.3), rng.uniform(2.3, H - 2.3), rng.uniform(-3, 3)] for _ in range(5)]
    for _ in range(2)
]


def sigmoid(z):
    return 1.0 / (1.0 + np.exp(-z))


def traj_visibility(poses):
    ys, xs = np.mgrid[0:H, 0:W].astype(np.float64)
    keep = np.ones((H, W))
    for x, y, th in poses:
        dx, dy = xs - x, ys - y
        d = np.sqrt(dx * dx + dy * dy)
        phi = np.arctan2(dy, dx)
        dth = np.arctan2(np.sin(phi - th), np.cos(phi - th))
        r = sigmoid(K_R * (R_MAX - d))
        a = sigmoid(K_THETA * (np.radians(FOV_DEG / 2) - np.abs(dth)))
        keep *= 1.0 - r * a
    return 1.0 - keep


def objective(ts):
    vb = [traj_visibility(t) for t in ts]
    union = 1.0 - np.prod([1.0 - v for v in vb], axis=0)
    t_before = belief.sum()
    t_after = (belief - belief * union).sum()
    return 1.0 - t_after / (t_before + EPS), vb, union


j, vb, union = objective(trajs)
h = 1e-6
grad = []
for b, t in enumerate(trajs):
    for i in range(len(t)):
        for c in range(3):
            plus = [[list(p) for p in tr] for tr in trajs]
            minus = [[list(p) for p in tr] for tr in trajs]
            plus[b][i][c] += h
            minus[b][i][c] -= h
            grad.append((objective(plus)[0] - objective(minus)[0]) / (2 * h))

out = {
    "made_by": "tests/golden/make_visibility_golden.py (numpy %s)" % np.__version__,
    "sensor": {"r_max": R_MAX, "fov_deg": FOV_DEG, "k_r": K_R, "k_theta": K_THETA},
    "height": H,
    "width": W,
    "belief": belief.ravel().tolist(),
    "trajectories": trajs,
    "traj_maps": [v.ravel().tolist() for v in vb],
    "union_map": union.ravel().tolist(),
    "objective": j,
    "grad": grad,
}
with open("visibility_small.json", "w") as f:
    json.dump(out, f)
print("J =", j)
