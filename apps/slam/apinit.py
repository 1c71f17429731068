"""Initial guess of an access point's Pose2 (position and array yaw) from bearings, never from truth.

Every bearing between a robot antenna at ``p`` (from the current trajectory estimate) and the AP is a ray:

- a robot-side bearing (AoA at the robot) gives its world direction from ``p`` toward the AP;
- an AP-side bearing (AoA at the AP toward the robot) gives the direction from the AP toward ``p`` up to the AP yaw
  (and, for a y-axis linear AP array, up to the mirror twin ``θ ≡ π − θ``).

:func:`init_ap_pose` finds the position by RANSAC over pairs of robot-side rays (deterministic seed), the yaw by a
robust grid search over the AP-side bearings, and then refines (x, y, yaw) jointly by Gauss-Newton on the angular
residuals of both sides with Cauchy weights (so the ~10 % outliers of real data do not drag it). Without robot-side
bearings (and a non-linear AP array) it searches the yaw grid with RANSAC on the AP-side rays. The result carries
its covariance, inlier count and the ray parallax so the caller can wait until the AP is well determined.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wiros.convention import fold_to_front, wrap_angle

INLIER_Z = 3.0
CAUCHY_C = 2.5
AMBIGUITY_RATIO = 0.8   # AP-side-only init: second-best distinct hypothesis must score below this x best


@dataclass(frozen=True)
class ApInitResult:
    """An AP pose guess: position (m), array yaw (rad), 1-sigma (max axis) position uncertainty, parallax, inliers."""

    xy_m: np.ndarray
    yaw_rad: float
    sigma_xy_m: float
    sigma_yaw_rad: float
    parallax_rad: float
    n_inliers: int
    n_total: int


def _ransac_point(points_m: np.ndarray, dirs_rad: np.ndarray, sigma_rad: np.ndarray, n_trials: int = 300,
                  seed: int = 7) -> np.ndarray | None:
    """The intersection of two rays (both in front) that has the most inlier rays."""
    n = len(points_m)
    if n < 2:
        return None
    rng = np.random.default_rng(seed)
    u = np.stack([np.cos(dirs_rad), np.sin(dirs_rad)], axis=1)
    best, best_score = None, -1.0
    for _ in range(n_trials):
        i, j = rng.choice(n, size=2, replace=False)
        m = np.column_stack([u[i], -u[j]])
        if abs(np.linalg.det(m)) < np.sin(np.deg2rad(5.0)):
            continue
        s = np.linalg.solve(m, points_m[j] - points_m[i])
        if s[0] < 0.3 or s[1] < 0.3:
            continue
        c = points_m[i] + s[0] * u[i]
        d = c[None, :] - points_m
        z = np.abs(np.asarray(wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - dirs_rad))) / sigma_rad
        score = float(np.sum(1.0 / (1.0 + (z / CAUCHY_C) ** 2)))
        if score > best_score:
            best, best_score = c, score
    return best


def _ap_side_pred(xy: np.ndarray, yaw: float, pts: np.ndarray) -> np.ndarray:
    d = pts - xy[None, :]
    return np.asarray(wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - yaw))


def _resolve_twins(meas: np.ndarray, pred: np.ndarray, linear: bool) -> np.ndarray:
    if not linear:
        return meas
    twin = np.asarray(wrap_angle(np.pi - meas))
    use_twin = np.abs(wrap_angle(twin - pred)) < np.abs(wrap_angle(meas - pred))
    return np.where(use_twin, twin, meas)


def _best_yaw(world_dir_rad: np.ndarray, local_rad: np.ndarray, sigma_rad: np.ndarray, linear: bool) -> float:
    """Yaw minimising a robust cost of ``local - fold(world_dir - yaw)`` on a 1° grid, refined to 0.05°."""
    def cost(yaws: np.ndarray) -> np.ndarray:
        pred = wrap_angle(world_dir_rad[None, :] - yaws[:, None])
        if linear:
            pred = fold_to_front(pred)
        z = np.asarray(wrap_angle(local_rad[None, :] - pred)) / sigma_rad[None, :]
        return np.log1p((z / CAUCHY_C) ** 2).sum(axis=1)

    grid = np.deg2rad(np.arange(-180.0, 180.0, 1.0))
    best = grid[int(np.argmin(cost(grid)))]
    fine = best + np.deg2rad(np.arange(-1.0, 1.0, 0.05))
    return float(wrap_angle(fine[int(np.argmin(cost(fine)))]))


def _refine(xy: np.ndarray, yaw: float, rp: np.ndarray, rdir: np.ndarray, rsig: np.ndarray,
            ap_pts: np.ndarray, ap_loc: np.ndarray, ap_sig: np.ndarray, linear: bool, use_yaw: bool,
            n_iter: int = 12) -> tuple[np.ndarray, float, np.ndarray, np.ndarray]:
    """Gauss-Newton with Cauchy IRLS on (x, y[, yaw]); returns xy, yaw, covariance (3x3 or 2x2), whitened residuals."""
    dim = 3 if use_yaw else 2
    x = np.array([xy[0], xy[1], yaw])
    for it in range(n_iter + 1):
        rows, res = [], []
        if len(rp):
            d = x[None, :2] - rp
            r2 = np.maximum(np.sum(d * d, axis=1), 1e-6)
            e = np.asarray(wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - rdir)) / rsig
            j = np.column_stack([-d[:, 1] / r2, d[:, 0] / r2, np.zeros(len(rp))]) / rsig[:, None]
            rows.append(j)
            res.append(e)
        if use_yaw and len(ap_pts):
            d = ap_pts - x[None, :2]
            r2 = np.maximum(np.sum(d * d, axis=1), 1e-6)
            pred = np.asarray(wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - x[2]))
            meas = _resolve_twins(ap_loc, pred, linear)
            e = np.asarray(wrap_angle(pred - meas)) / ap_sig
            j = np.column_stack([d[:, 1] / r2, -d[:, 0] / r2, -np.ones(len(ap_pts))]) / ap_sig[:, None]
            rows.append(j)
            res.append(e)
        jac = np.vstack(rows)[:, :dim]
        r = np.concatenate(res)
        w = 1.0 / (1.0 + (r / CAUCHY_C) ** 2)
        h = jac.T @ (jac * w[:, None])
        if it == n_iter or np.linalg.cond(h) > 1e10:
            break
        step = np.linalg.solve(h, -(jac.T @ (w * r)))
        x[:dim] += step
        x[2] = float(wrap_angle(x[2]))
        if np.linalg.norm(step[:2]) < 1e-4:
            n_iter = it + 1
    inl = np.abs(r) < INLIER_Z
    ji = jac[inl]
    cov = np.linalg.pinv(ji.T @ ji) if len(ji) >= dim else np.full((dim, dim), np.inf)
    return x[:2].copy(), float(x[2]), cov, r


def _parallax(points_m: np.ndarray, xy_m: np.ndarray) -> float:
    """Angular spread (rad) of the directions from the AP at ``xy_m`` to the robot positions."""
    if len(points_m) < 2:
        return 0.0
    d = points_m - xy_m[None, :]
    ang = np.sort(np.arctan2(d[:, 1], d[:, 0]))
    gaps = np.diff(np.concatenate([ang, ang[:1] + 2 * np.pi]))
    return float(2 * np.pi - gaps.max())


def ray_region_radius_m(xy_m: np.ndarray, robot_xy_m: np.ndarray, robot_world_dir_rad: np.ndarray,
                        robot_sigma_rad: np.ndarray, weight: float = 1.0, *, margin_m: float = 35.0,
                        n_cells: int = 60, chi2: float = 6.18) -> float:
    """How far (m) from ``xy_m`` the robot-side rays still place the AP: the largest distance of a point whose
    robust (Cauchy) cost is within ``chi2`` of the best, the cost of each ray counted ``weight`` times (effective
    number of independent rays over rays given). A parallax check that does not trust ``xy_m``: a well-determined
    AP gives a small radius, rays that leave the range open (or a second minimum) a large one.

    The cost is evaluated at ``xy_m`` and on a grid over the robot positions plus ``margin_m`` on every side
    (``n_cells`` cells along its longer side, at least 0.5 m); a cell counts from its nearest corner to ``xy_m``.
    inf without rays.
    """
    rp = np.asarray(robot_xy_m, float).reshape(-1, 2)
    if len(rp) < 2:
        return float("inf")
    rdir = np.asarray(robot_world_dir_rad, float).reshape(-1)
    rsig = np.asarray(robot_sigma_rad, float).reshape(-1)
    xy = np.asarray(xy_m, float).reshape(2)
    lo = np.minimum(rp.min(0), xy) - margin_m
    hi = np.maximum(rp.max(0), xy) + margin_m
    cell_m = max(0.5, float(np.max(hi - lo)) / n_cells)
    gx = np.arange(lo[0], hi[0] + cell_m, cell_m)
    gy = np.arange(lo[1], hi[1] + cell_m, cell_m)
    pts = np.vstack([xy[None, :], np.stack(np.meshgrid(gx, gy), axis=-1).reshape(-1, 2)])
    cost = np.zeros(len(pts))
    for i in range(0, len(rp), 32):          # chunks of rays keep the temporaries small
        d = pts[:, None, :] - rp[None, i:i + 32, :]
        z = np.asarray(wrap_angle(np.arctan2(d[..., 1], d[..., 0]) - rdir[None, i:i + 32])) / rsig[None, i:i + 32]
        cost += np.sum(CAUCHY_C ** 2 * np.log1p((z / CAUCHY_C) ** 2), axis=1)
    cost *= weight
    near = cost - cost.min() <= chi2
    dist = np.hypot(*(pts[near] - xy[None, :]).T)
    return float(max(0.0, np.max(dist) - cell_m / np.sqrt(2.0)))


def init_ap_pose(robot_xy_m: np.ndarray, robot_world_dir_rad: np.ndarray, robot_sigma_rad: np.ndarray,
                 ap_robot_xy_m: np.ndarray, ap_local_rad: np.ndarray, ap_sigma_rad: np.ndarray,
                 ap_array_linear: bool = False) -> ApInitResult | None:
    """Guess an AP's Pose2 from bearings.

    Args:
        robot_xy_m: (N, 2) robot antenna positions of the robot-side bearings.
        robot_world_dir_rad: (N,) world direction from the robot antenna toward the AP (array yaw + AoA).
        robot_sigma_rad: (N,) their 1-sigma.
        ap_robot_xy_m: (M, 2) robot antenna positions of the AP-side bearings.
        ap_local_rad: (M,) AoA at the AP toward the robot, in the AP array frame.
        ap_sigma_rad: (M,) their 1-sigma.
        ap_array_linear: the AP array is a y-axis linear array (reports the front twin only).

    Returns:
        The guess, or None when the bearings cannot determine it.
    """
    rp = np.asarray(robot_xy_m, float).reshape(-1, 2)
    rdir = np.asarray(robot_world_dir_rad, float).reshape(-1)
    rsig = np.asarray(robot_sigma_rad, float).reshape(-1)
    ap_pts = np.asarray(ap_robot_xy_m, float).reshape(-1, 2)
    ap_loc = np.asarray(ap_local_rad, float).reshape(-1)
    ap_sig = np.asarray(ap_sigma_rad, float).reshape(-1)
    have_yaw = len(ap_pts) >= 3
    if len(rp) >= 3:
        xy0 = _ransac_point(rp, rdir, rsig)
        if xy0 is None:
            return None
        xy, _, _, _ = _refine(xy0, 0.0, rp, rdir, rsig, ap_pts, ap_loc, ap_sig, ap_array_linear, False)
        yaw0 = _best_yaw(np.arctan2(ap_pts[:, 1] - xy[1], ap_pts[:, 0] - xy[0]), ap_loc, ap_sig,
                         ap_array_linear) if have_yaw else 0.0
    elif have_yaw and not ap_array_linear and len(ap_pts) >= 5:
        # AP-side only: for each yaw the AP lies on the lines through the robot with direction yaw + θ + π.
        cands = []
        for yaw in np.deg2rad(np.arange(-180.0, 180.0, 5.0)):
            dirs = np.asarray(wrap_angle(yaw + ap_loc + np.pi))
            c = _ransac_point(ap_pts, dirs, ap_sig, n_trials=60)
            if c is None:
                continue
            z = np.abs(np.asarray(wrap_angle(np.arctan2(c[1] - ap_pts[:, 1], c[0] - ap_pts[:, 0]) - dirs))) / ap_sig
            cands.append((float(np.sum(1.0 / (1.0 + (z / CAUCHY_C) ** 2))), c, float(yaw)))
        if not cands:
            return None
        cands.sort(key=lambda e: -e[0])
        best = cands[0]
        # Reject an ambiguous geometry (e.g. an AP right on the robot's line of travel): a distinct pose (another
        # yaw, >30° away) must not explain the bearings almost as well.
        for score, c, yaw in cands[1:]:
            if abs(wrap_angle(yaw - best[2])) > np.deg2rad(30.0) and score > AMBIGUITY_RATIO * best[0]:
                return None
        xy, yaw0 = best[1], best[2]
    else:
        return None
    xy, yaw, cov, r = _refine(xy, yaw0, rp, rdir, rsig, ap_pts, ap_loc, ap_sig, ap_array_linear, have_yaw)
    if not np.all(np.isfinite(cov)):
        return None
    inl = np.abs(r) < INLIER_Z
    pts = np.vstack([rp, ap_pts]) if have_yaw else rp
    return ApInitResult(xy, yaw if have_yaw else 0.0, float(np.sqrt(np.linalg.eigvalsh(cov[:2, :2]).max())),
                        float(np.sqrt(cov[2, 2])) if have_yaw else np.pi, _parallax(pts[inl[:len(pts)]], xy),
                        int(inl.sum()), len(r))
