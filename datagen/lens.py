"""Lens distortion models, exact in both directions, in numpy only (no renderer).

A lens record is a plain dict, stored in the camera record (CameraSpec.lens, the index, the USD
camera prim's custom attributes):

    {"model": "brown_conrady", "k1", "k2", "p1", "p2", "k3"}   OpenCV's 5-coefficient model
    {"model": "kannala_brandt", "k1", "k2", "k3", "k4"}        OpenCV's fisheye model

Both act on normalised camera coordinates (a, b) = (X/Z, Y/Z) of OpenCV axes, before K:

    brown_conrady   r2 = a^2 + b^2, R = 1 + k1 r2 + k2 r2^2 + k3 r2^3
                    a' = a R + 2 p1 a b + p2 (r2 + 2 a^2),  b' = b R + p1 (r2 + 2 b^2) + 2 p2 a b
    kannala_brandt  theta = atan2(sqrt(X^2 + Y^2), Z),
                    theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)
                    (a', b') = theta_d (X, Y) / sqrt(X^2 + Y^2)

and pixels are x = fx a' + cx, y = fy b' + cy in datagen's corner-origin convention (OpenCV's
cv2.projectPoints / cv2.fisheye.projectPoints with the same coefficients and cx - 0.5, cy - 0.5).
The inverse (pixel -> ray) is solved by Newton's method to below 1e-6 px
(`UNDISTORT_TOL_PX`): the renderer shoots that ray, so distortion is rendered, not resampled.
"""

from __future__ import annotations

import math

import numpy as np

MODELS = ("none", "brown_conrady", "kannala_brandt")
COEFFS = {"brown_conrady": ("k1", "k2", "p1", "p2", "k3"), "kannala_brandt": ("k1", "k2", "k3", "k4")}
UNDISTORT_TOL_PX = 1e-6
MAX_NEWTON = 40
# A fisheye frame must stay inside this angle from the axis (beyond 90 degrees a pixel looks backwards).
MAX_THETA = math.radians(89.0)


class FoldError(ValueError):
    """The radial map is not monotonic inside the frame: some pixels would see two directions."""


def coeffs(lens: dict) -> tuple[float, ...]:
    return tuple(float(lens[k]) for k in COEFFS[lens["model"]])


def opencv_coefficients(lens: dict) -> np.ndarray:
    """The coefficient vector in OpenCV's order (distCoeffs of cv2.projectPoints, or D of
    cv2.fisheye.projectPoints)."""
    return np.array(coeffs(lens), np.float64)


# ----------------------------------------------------------------------------- forward maps
# The maps and their derivatives as plain arithmetic on coefficient tuples, so the same code
# runs on numpy arrays here and on Dr.Jit arrays in the renderer's ray generation.
def bc_map(c, a, b):
    """Brown-Conrady forward map of (a, b); c = (k1, k2, p1, p2, k3)."""
    k1, k2, p1, p2, k3 = c
    r2 = a * a + b * b
    R = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    return (a * R + 2.0 * p1 * a * b + p2 * (r2 + 2.0 * a * a),
            b * R + p1 * (r2 + 2.0 * b * b) + 2.0 * p2 * a * b)


def bc_newton_step(c, a, b, a_d, b_d):
    """One Newton step towards bc_map(a, b) = (a_d, b_d); returns (a, b, residual_a, residual_b)."""
    k1, k2, p1, p2, k3 = c
    fa, fb = bc_map(c, a, b)
    ea, eb = fa - a_d, fb - b_d
    r2 = a * a + b * b
    R = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    dR = k1 + r2 * (2.0 * k2 + r2 * 3.0 * k3)  # dR / d(r2)
    j11 = R + 2.0 * a * a * dR + 2.0 * p1 * b + 6.0 * p2 * a
    j12 = 2.0 * a * b * dR + 2.0 * p1 * a + 2.0 * p2 * b
    j22 = R + 2.0 * b * b * dR + 6.0 * p1 * b + 2.0 * p2 * a
    det = j11 * j22 - j12 * j12  # the Jacobian is symmetric (j21 = j12)
    return a - (j22 * ea - j12 * eb) / det, b - (j11 * eb - j12 * ea) / det, ea, eb


def kb_map(c, t):
    """Kannala-Brandt theta_d(theta); c = (k1, k2, k3, k4)."""
    k1, k2, k3, k4 = c
    t2 = t * t
    return t * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))


def kb_slope(c, t):
    k1, k2, k3, k4 = c
    t2 = t * t
    return 1.0 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))


# Newton steps the renderer takes without a convergence test (quadratic convergence from the
# distorted point; a test checks these rays against the converged inverse).
FIXED_NEWTON = 12


def distort_normalised(lens: dict, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Brown-Conrady: undistorted (a, b) -> distorted (a', b') normalised coordinates."""
    return bc_map(coeffs(lens), a, b)


def _theta_d(lens: dict, theta: np.ndarray) -> np.ndarray:
    return kb_map(coeffs(lens), theta)


def _theta_d_prime(lens: dict, theta: np.ndarray) -> np.ndarray:
    return kb_slope(coeffs(lens), theta)


def project_camera(lens: dict | None, p_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) OpenCV camera-space points -> (N, 2) distorted normalised coordinates, (N,) Z."""
    p = np.asarray(p_cam, np.float64)
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    if lens is None or lens["model"] == "none":
        return np.stack([x / z, y / z], axis=1), z
    if lens["model"] == "brown_conrady":
        a, b = distort_normalised(lens, x / z, y / z)
        return np.stack([a, b], axis=1), z
    rho = np.hypot(x, y)
    theta = np.arctan2(rho, z)
    td = _theta_d(lens, theta)
    s = np.where(rho > 0, td / np.where(rho > 0, rho, 1.0), 1.0 / np.where(z != 0, z, 1.0))
    return np.stack([x * s, y * s], axis=1), z


# ----------------------------------------------------------------------------- inverse maps
def camera_directions(lens: dict | None, a_d: np.ndarray, b_d: np.ndarray, f_px: float) -> np.ndarray:
    """Distorted normalised coordinates -> (N, 3) unnormalised camera-space ray directions
    (z = 1 for Brown-Conrady and no lens; unit vectors for the fisheye). Newton iterations stop
    when every residual is below UNDISTORT_TOL_PX pixels (f_px: the focal length in pixels)."""
    a_d = np.asarray(a_d, np.float64)
    b_d = np.asarray(b_d, np.float64)
    if lens is None or lens["model"] == "none":
        return np.stack([a_d, b_d, np.ones_like(a_d)], axis=-1)
    tol = UNDISTORT_TOL_PX / float(f_px)
    if lens["model"] == "brown_conrady":
        a, b = _undistort_bc(lens, a_d, b_d, tol)
        return np.stack([a, b, np.ones_like(a)], axis=-1)
    rd = np.hypot(a_d, b_d)
    theta = _solve_theta(lens, rd, tol)
    s = np.where(rd > 0, np.sin(theta) / np.where(rd > 0, rd, 1.0), 0.0)
    return np.stack([a_d * s, b_d * s, np.cos(theta)], axis=-1)


def _undistort_bc(lens, a_d, b_d, tol):
    c = coeffs(lens)
    a, b = a_d.copy(), b_d.copy()
    for _ in range(MAX_NEWTON):
        na, nb, ea, eb = bc_newton_step(c, a, b, a_d, b_d)
        if float(np.max(np.abs(ea), initial=0.0)) < tol and float(np.max(np.abs(eb), initial=0.0)) < tol:
            return a, b
        a, b = na, nb
    raise FoldError(f"Brown-Conrady inverse did not converge to {UNDISTORT_TOL_PX} px in {MAX_NEWTON} steps")


def _solve_theta(lens, rd, tol):
    theta = np.minimum(rd, MAX_THETA)
    for _ in range(MAX_NEWTON):
        e = _theta_d(lens, theta) - rd
        if float(np.max(np.abs(e), initial=0.0)) < tol:
            return theta
        theta = np.clip(theta - e / _theta_d_prime(lens, theta), 0.0, math.pi / 2)
    raise FoldError(f"fisheye inverse did not converge to {UNDISTORT_TOL_PX} px in {MAX_NEWTON} steps")


# ----------------------------------------------------------------------------- folds
def frame_radius(width: float, height: float, cx: float, cy: float, f_px: float) -> float:
    """Largest distorted normalised radius inside the frame (its farthest corner)."""
    return max(math.hypot(u - cx, v - cy) for u in (0.0, width) for v in (0.0, height)) / f_px


def radial_limit(model: str, coefficient_sets: list[dict], radius: float) -> float:
    """Undistorted radius (Brown-Conrady: r; fisheye: theta) up to which every coefficient set's
    radial map must be increasing so that it reaches `radius` without folding.

    Both radial maps are linear in their coefficients, so over a box of coefficients the value
    and the slope at any r are smallest at one of the box's corners: checking the corners
    (`coefficient_sets`) bounds every lens drawn from the box. Raises FoldError naming what failed."""
    rs = np.linspace(0.0, MAX_THETA if model == "kannala_brandt" else 4.0, 20001)
    if model == "brown_conrady":
        vals = [rs * (1 + rs**2 * (c["k1"] + rs**2 * (c["k2"] + rs**2 * c["k3"]))) for c in coefficient_sets]
        slopes = [1 + rs**2 * (3 * c["k1"] + rs**2 * (5 * c["k2"] + rs**2 * 7 * c["k3"])) for c in coefficient_sets]
    else:
        lens = [{"model": model, **c} for c in coefficient_sets]
        vals = [_theta_d(l, rs) for l in lens]
        slopes = [_theta_d_prime(l, rs) for l in lens]
    low, slope = np.min(vals, axis=0), np.min(slopes, axis=0)
    reach = np.nonzero(low >= radius)[0]
    bad = np.nonzero(slope <= 0)[0]
    first_bad = bad[0] if bad.size else len(rs)
    if reach.size == 0 or reach[0] > first_bad:
        if first_bad < len(rs):
            raise FoldError(f"the radial map stops increasing at undistorted radius {rs[first_bad]:.4g} (distorted "
                            f"{low[first_bad]:.4g}) before reaching the frame's corner (distorted normalised radius "
                            f"{radius:.4g}): the image folds")
        raise FoldError(f"the frame's corner (normalised radius {radius:.4g}) lies beyond "
                        f"{'89 degrees from the axis' if model == 'kannala_brandt' else 'r = 4'}")
    return float(rs[reach[0]])


def check_lens(lens: dict, width: int, height: int, cx: float, cy: float, f_px: float) -> None:
    """Raise FoldError if this lens folds inside this frame."""
    if lens is None or lens["model"] == "none":
        return
    c = {k: float(lens[k]) for k in COEFFS[lens["model"]]}
    radial_limit(lens["model"], [c], frame_radius(width, height, cx, cy, f_px))
