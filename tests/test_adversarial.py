"""Adversarial inputs: what other data than the examples does to every layer.

Rotations at the edges (scale, singularity, 180 degrees, odd dtypes and layouts, one bad matrix
in a batch), streams that jump or stand still, programs that are huge, tiny, degenerate or
written oddly, limits and rates far from the defaults, loop runs that are shorter than a
period, interrupted, frozen or stalled, and the CLI on every example and on odd ``--option``
values. Each case asserts either the right answer or the one clear error a person can act on.
Budget: well under 30 s.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from motionctl import so3
from motionctl.errors import RotationError


def _svd_nearest(B):
    U, _, Vt = np.linalg.svd(B)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def _cols(R):
    """A matrix as the 9 floats Projector.step takes: the columns ex, ey, ez."""
    return np.asarray(R, dtype=float).T.ravel().tolist()


R1 = so3.rotvec_to_matrix(np.array([0.3, -1.2, 2.0]))


# --------------------------------------------------------------------------------------- so3
@pytest.mark.parametrize("scale", [1e-300, 1e-150, 1e-10, 1e-3, 1e3, 1e10, 1e150, 1e300])
def test_nearest_rotation_is_scale_invariant(scale):
    # the nearest rotation of s R (s > 0) is R: det(1e-150 R) underflows to 0 and det(1e200 R)
    # overflows, which once gave "det = 0 <= 0" / "det = nan" refusals and an OverflowError
    B = scale * R1
    with warnings.catch_warnings():
        warnings.simplefilter("error")          # no overflow warnings either
        C, info = so3.nearest_rotation(B, return_info=True)
        P = so3.Projector()
        Cp = P.project(B)
    assert np.abs(C - R1).max() < 1e-14 and info["fallback"] == 0
    assert np.abs(Cp - R1).max() < 1e-14 and P.fallbacks == 0
    batch = np.stack([R1, scale * R1, R1.T])
    assert np.abs(so3.nearest_rotation(batch) - np.stack([R1, R1, R1.T])).max() < 1e-14


def test_a_scaled_reflection_is_still_refused_with_its_index():
    B = np.stack([R1, R1, -1e-200 * R1])
    with pytest.raises(RotationError, match=r"B\[2\] has det .*<= 0"):
        so3.nearest_rotation(B)
    with pytest.raises(RotationError, match="det <= 0"):
        so3.Projector().project(-1e200 * R1)


@pytest.mark.parametrize("s3", [1e-3, 1e-8, 1e-12])
def test_near_singular_pseudo_frames(s3):
    U = so3.rotvec_to_matrix(np.array([1.0, 2.0, 3.0]))
    V = so3.rotvec_to_matrix(np.array([-0.3, 0.1, 2.0]))
    for sv in ([1.0, 0.7, s3], [1.0, s3, s3], [s3, s3, s3 * 0.5]):
        B = U @ np.diag(sv) @ V.T
        assert np.linalg.det(B) > 0
        ref = U @ V.T
        # the answer moves by ~ eps / (s2 + s3) when B is rounded: compare the objective
        # tr(C^T B) (paper eq. 12) with the optimum's, and C with U V^T within that conditioning
        tol = 1e-14 / (sv[1] + sv[2]) + 1e-12
        for C in (so3.nearest_rotation(B), so3.Projector().project(B)):
            assert np.abs(C.T @ C - np.eye(3)).max() < 1e-14 and np.linalg.det(C) > 0
            assert np.trace(C.T @ B) >= np.trace(ref.T @ B) - 1e-14 * sv[0]
            assert np.abs(C - ref).max() < tol


def test_exact_integer_matrices_never_divide_by_zero():
    # every 3x3 matrix with entries in {-1, 0, 1/2, 1} and det > 0 (a Newton system of the
    # projector was exactly singular for some: ZeroDivisionError instead of an answer)
    rng = np.random.default_rng(7)
    vals = np.array([-1.0, 0.0, 0.5, 1.0, -0.5, 2.0])
    Bs = rng.choice(vals, size=(3000, 3, 3))
    Bs = Bs[np.linalg.det(Bs) > 1e-9]
    Bs = np.concatenate([Bs, [[[0.0, 0.0, -1.0], [2.0, -0.5, 0.0], [-1.0, 0.0, 0.5]]]])
    ref = np.stack([_svd_nearest(B) for B in Bs])
    sv = np.linalg.svd(Bs, compute_uv=False)
    unique = sv[:, 1] + sv[:, 2] > 1e-6          # otherwise the nearest rotation is not unique
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        C = so3.nearest_rotation(Bs)
        P = so3.Projector()
        Cp = np.stack([P.project(B) for B in Bs])
    assert np.abs(C - ref)[unique].max() < 1e-9
    assert np.abs(Cp - ref)[unique].max() < 1e-9


def _half_turns():
    axes = [(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 0), (1, 0, 1), (0, 1, 1), (1, 1, 1),
            (1, -1, 0), (-1, 1, 1), (1, -1, -1), (0, -1, 1)]
    for a in axes:
        u = np.array(a, float) / np.linalg.norm(a)
        yield a, u, 2.0 * np.outer(u, u) - np.eye(3)


@pytest.mark.parametrize("axis,u,R", list(_half_turns()), ids=lambda v: str(v) if isinstance(v, tuple) else "")
def test_exact_half_turns_about_axes_and_diagonals(axis, u, R):
    assert np.abs(so3.nearest_rotation(R) - R).max() < 1e-15 * 8
    assert np.abs(so3.Projector().project(R) - R).max() < 1e-15 * 8
    q = so3.matrix_to_quat(R)
    assert abs(q[0]) < 1e-15 and abs(abs(q[1:] @ u) - 1.0) < 1e-15 * 4
    rv = so3.matrix_to_rotvec(R)
    assert abs(np.linalg.norm(rv) - math.pi) < 1e-14
    assert np.abs(so3.rotvec_to_matrix(rv) - R).max() < 1e-15 * 8
    assert abs(so3.rotation_angle(R) - math.pi) < 1e-14
    # the rotation vector of a half turn kept next to the previous one: +pi u or -pi u
    for sign in (1.0, -1.0):
        v = so3.continuous_rotvec(rv, sign * 3.0 * u)
        assert np.allclose(v, sign * math.pi * u, atol=1e-14)


def test_one_bad_matrix_in_a_batch_is_named_by_its_index():
    Bs = np.stack([R1] * 6).reshape(2, 3, 3, 3)
    Bs[1, 2] = np.diag([1.0, 1.0, -1.0])
    with pytest.raises(RotationError, match=r"B\[1, 2\] has det = -1 <= 0"):
        so3.nearest_rotation(Bs)
    Bs = np.stack([R1] * 5)
    Bs[3, 0, 1] = np.nan
    with pytest.raises(RotationError, match=r"B\[3\] has a NaN or infinite entry \(1 such matrix\)"):
        so3.nearest_rotation(Bs)
    big = np.broadcast_to(R1, (40000, 3, 3)).copy()      # past the first chunk
    big[30001] = -R1
    with pytest.raises(RotationError, match=r"B\[30001\]"):
        so3.nearest_rotation(big)
    with pytest.raises(RotationError, match=r"R\[4\]"):
        so3.matrix_to_quat(np.concatenate([Bs[:3], [R1, -R1]]))


def test_empty_batches_keep_their_shape():
    assert so3.nearest_rotation(np.empty((0, 3, 3))).shape == (0, 3, 3)
    assert so3.nearest_rotation(np.empty((2, 0, 3, 3))).shape == (2, 0, 3, 3)
    assert so3.matrix_to_quat(np.empty((0, 3, 3))).shape == (0, 4)
    assert so3.matrix_to_rotvec(np.empty((0, 3, 3))).shape == (0, 3)
    assert so3.rotvec_to_matrix(np.empty((0, 3))).shape == (0, 3, 3)
    assert so3.quat_to_matrix(np.empty((0, 4))).shape == (0, 3, 3)
    assert so3.continuous_rotvec(np.empty((0, 3)), np.zeros(3)).shape == (0, 3)
    assert so3.geodesic(np.empty((0, 3, 3)), np.empty((0, 3, 3)), np.empty(0)).shape == (0, 3, 3)


def test_dtypes_and_memory_layouts():
    rng = np.random.default_rng(2)
    Rs = so3.rotvec_to_matrix(rng.normal(size=(10, 3)))
    C = so3.nearest_rotation(R1.astype(np.float32))
    assert C.dtype == np.float64 and np.abs(C - R1).max() < 1e-7     # float32 rounding only
    assert np.array_equal(so3.nearest_rotation(np.eye(3, dtype=int)), np.eye(3))
    assert np.array_equal(so3.nearest_rotation(np.diag([1, -1, -1])), np.diag([1.0, -1, -1]))
    assert np.array_equal(so3.nearest_rotation([[1, 0, 0], [0, 1, 0], [0, 0, 1]]), np.eye(3))
    for B in (Rs[::2], np.swapaxes(Rs, 1, 2), np.asfortranarray(Rs), Rs[:, ::1, :][::-1]):
        assert not (B.flags.c_contiguous and B is Rs)
        assert np.abs(so3.nearest_rotation(B) - B).max() < 1e-14
    P = so3.Projector()
    for B in (Rs[::2][1], np.asfortranarray(R1), R1.T):
        assert np.abs(P.project(B) - B).max() < 1e-14


def test_bad_shapes_and_references_are_rotation_errors():
    for B in (np.eye(3)[0], np.eye(4), np.zeros((3, 3, 2))):
        with pytest.raises(RotationError, match="shape"):
            so3.nearest_rotation(B)
    Rs = np.stack([R1] * 10)
    with pytest.raises(RotationError, match="does not broadcast"):
        so3.nearest_rotation(Rs, reference=np.stack([np.eye(3)] * 3))
    assert np.abs(so3.nearest_rotation(Rs, reference=np.eye(3)) - Rs).max() < 1e-14
    with pytest.raises(RotationError, match="det"):
        so3.Projector(reference=np.zeros((3, 3)))
    for B in (np.zeros((3, 3)), np.full((3, 3), np.nan), np.full((3, 3), np.inf), np.diag([1.0, 1, -1])):
        with pytest.raises(RotationError, match="det <= 0 or a non-finite entry"):
            so3.Projector().project(B)


def test_projector_on_jumps_repeats_and_tiny_steps():
    P = so3.Projector()
    R0 = so3.rotvec_to_matrix(np.array([0.3, 0.2, 0.1]))
    flip = R0 @ so3.rotvec_to_matrix(np.array([0.0, math.pi, 0.0]))
    for k in range(40):                                     # 180-degree jumps every call
        R = R0 if k % 2 == 0 else flip
        assert np.abs(P.project(R) - R).max() < 1e-14
    assert P.fallbacks == 0
    half = so3.rotvec_to_matrix(np.array([0.0, 0.0, math.pi]))
    out = {P.rotvec(_cols(half)) for _ in range(10)}        # the same frame again and again
    assert len(out) == 1 and abs(np.linalg.norm(next(iter(out))) - math.pi) < 1e-14
    assert P.steps <= 2
    for k in range(300):                                    # steps of 1e-12 rad
        R = so3.rotvec_to_matrix(np.array([0.1, 0.2, 0.3 + 1e-12 * k]))
        assert np.abs(P.project(R) - R).max() < 1e-15 * 4
    P.reset()
    assert P.q is None
    assert np.abs(P.project(flip) - flip).max() < 1e-14


def test_rotvec_stays_continuous_over_several_turns_and_through_the_identity():
    rng = np.random.default_rng(4)
    P = so3.Projector()
    prev = None
    for k in range(2000):                                  # 3.2 turns about z, with noise
        th = k * 0.01
        B = so3.rotvec_to_matrix(np.array([0.0, 0.0, th])) + rng.normal(scale=1e-9, size=(3, 3))
        rv = np.array(P.rotvec(_cols(B)))
        if prev is not None:
            # never a 2 pi jump (near |rv| = 2 pi k the lift amplifies the noise's off-axis
            # part by |rv| / angle-from-identity: noise of a smooth spline's size, 1e-9)
            assert np.linalg.norm(rv - prev) < 0.0101
        prev = rv
    assert abs(prev[2] - 1999 * 0.01) < 1e-4
    P.reset()
    out = np.array([P.rotvec(_cols(so3.rotvec_to_matrix(np.array([math.pi + 1e-3 * math.sin(0.1 * k), 0, 0]))))
                    for k in range(200)])                  # wobbling across pi about x
    assert np.abs(np.diff(out, axis=0)).max() < 2e-4 and np.all(out[:, 0] > 3.0)
    P.reset()
    out = np.array([P.rotvec(_cols(so3.rotvec_to_matrix(np.array([k * 1e-3, 0, 0])))) for k in range(-50, 51)])
    assert np.abs(np.diff(out, axis=0)).max() < 1.001e-3   # through the identity
    # the batch helper: the identity keeps the previous direction, 2 pi k is added, not jumped
    assert np.allclose(so3.continuous_rotvec([0, 0, 0], [0, 0, 6.2]), [0, 0, 2 * math.pi])
    assert np.allclose(so3.continuous_rotvec([0, 0, math.pi], [0, 0, -3.1]), [0, 0, -math.pi])
    assert np.allclose(so3.continuous_rotvec([0, 0, 0], [0, 0, 0]), [0, 0, 0])
    assert np.allclose(so3.continuous_rotvec([0.1, 0, 0], [-2 * math.pi, 0, 0]), [0.1 - 2 * math.pi, 0, 0])
