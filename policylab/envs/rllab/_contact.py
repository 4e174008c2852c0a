"""Box2D 2.3's step for one box on a static chain of edges, in float64 (rllab's Mountain Car).

This is what ``b2World::Step(0.05, 8, 3)`` does for the car of
:mod:`policylab.envs.rllab.mountain_car` (pybox2d 2.3.10 ships Box2D 2.3.x), reduced to that
one case and written per copy as plain scalar code:

1. ``b2ContactManager::Collide``: contacts whose fat AABBs stopped overlapping are destroyed; every
   other contact re-runs ``b2CollideEdgeAndPolygon`` (the EP collider: edge normal range from the
   chain's neighbouring "ghost" vertices, edge and polygon separating axes with the 0.98 / 0.001
   hysteresis, reference-face clipping) and copies last step's impulses to the points whose
   contact feature ids match.
2. ``b2Island::Solve``: gravity and the push, then the contact solver over the touching contacts
   in the body's contact-list order (newest first): warm start, 8 sweeps of friction (μ =
   √(μ₁μ₂)) then normal impulses (a 2 × 2 block LCP for two-point manifolds, one point where its
   condition number exceeds 1000; restitution 0), ``b2_maxTranslation`` / ``b2_maxRotation``
   clamps, ``c += h v``, up to 3 Baumgarte passes (0.2, slop 0.005 m, at most 0.2 m) stopping
   once every separation ≥ −3 slop; then sleeping (0.5 s below 0.01 m/s and 2°/s).
3. Broad phase (``b2Fixture::Synchronize``, ``b2DynamicTree::MoveProxy``): the car's AABB swept
   over the step; if it left its fat AABB, the new fat AABB is it grown by 0.1 m and by twice the
   step's displacement, and the edges whose fat AABBs (edge ± 0.1 m) overlap it get new contacts,
   created in proxy order (edge index) and each put at the head of the contact list.
4. ``b2World::SolveTOI`` (continuous collision; it fires in this task, e.g. on landings and in
   the first steps' hop): per contact the time of impact of the car's swept core box against the
   edge (``b2TimeOfImpact``: GJK distance with its simplex cache, separating-axis root finder,
   target separation 0.005 m); at the earliest, the car is moved there, the contacts it touches
   there are re-collided, up to 20 TOI position passes (Baumgarte 0.75), 8 un-warm-started
   velocity sweeps and the rest of the step integrated, repeated up to 8 times per contact.

The per-copy state that persists between steps: the car's pose and velocities, its fat AABB, its
sleep time, the contact list (edge indices in order) and per contact its manifold's point count,
feature ids and accumulated normal and tangent impulses. Everything else Box2D recomputes each
step. The chain's vertices are rllab's ``(0.5/m · i · W, 1 + sin((i/m − 0.5)π))`` in the world
frame (the track body sits at (0, 1), unrotated).

Box2D computes in float32 with ``sinf``/``cosf``; this port computes the same sequence in float64,
so it follows Box2D to float32 rounding per step, amplified by the dynamics (contact switching,
TOI events) over a trajectory: ``tests/unit/test_rllab_mountain_car.py`` measures both.

One source, two executions: this module is plain Python (the reference, ``backend="numpy"``);
:func:`compiled` executes the same file a second time with every function compiled by Numba
(``backend="numba"``), so the two give the same floats.
"""

from __future__ import annotations

import functools
import importlib.util
import math
import os
import sys
import tempfile
from types import ModuleType

import numpy as np

if globals().get("_POLICYLAB_JIT"):  # set by compiled() before it executes this file
    from numba import njit
    from numba.core.cpu import CPUTargetOptions

    _NO_NRT = {"_nrt": False} if hasattr(CPUTargetOptions, "_nrt") else {}

    def kernel(f):  # noqa: ANN001, ANN201
        # Functions that allocate nothing are compiled without Numba's reference counting
        # (its private ``_nrt`` option, where this numba has it): otherwise every call that
        # passes an array costs atomic reference-count updates, several times the work of the
        # small helpers here.
        if f.__name__ in ("physics", "reset_copies"):
            return njit(cache=True)(f)
        return njit(cache=True, **_NO_NRT)(f)
else:
    def kernel(f):  # noqa: ANN001, ANN201
        return f

# --- Box2D 2.3 settings (b2Settings.h) --------------------------------------------------------
LINEAR_SLOP = 0.005
ANGULAR_SLOP = 2.0 / 180.0 * math.pi
POLYGON_RADIUS = 2.0 * LINEAR_SLOP  # b2_polygonRadius: the skin of polygons and chains
AABB_EXTENSION = 0.1
AABB_MULTIPLIER = 2.0
MAX_TRANSLATION = 2.0
MAX_ROTATION = 0.5 * math.pi
BAUMGARTE = 0.2
TOI_BAUMGARTE = 0.75
MAX_LINEAR_CORRECTION = 0.2
VELOCITY_THRESHOLD = 1.0
MAX_SUB_STEPS = 8
MAX_TOI_CONTACTS = 32
TIME_TO_SLEEP = 0.5
LINEAR_SLEEP_TOL = 0.01
ANGULAR_SLEEP_TOL = 2.0 / 180.0 * math.pi
FLT_EPSILON = 1.1920928955078125e-07  # b2_epsilon
FLT_MAX = 3.4028234663852886e38

# --- rllab's mountain_car.xml.mako ------------------------------------------------------------
DT = 0.05
VEL_ITERS, POS_ITERS, TOI_POS_ITERS = 8, 3, 20
GRAVITY = -10.0
HX, HY = 0.2, 0.1  # box="0.2, 0.1": half extents
DENSITY = 5.0
MASS = DENSITY * (2.0 * HX) * (2.0 * HY)
INERTIA = MASS * ((2.0 * HX) ** 2 + (2.0 * HY) ** 2) / 12.0
INV_MASS, INV_I = 1.0 / MASS, 1.0 / INERTIA
FRICTION = math.sqrt(0.0005 * 0.2)  # b2MixFriction(car 0.0005, chain default 0.2)
START_Y = 0.05
M_HALF = 100  # sine_chain: vertices i = -m .. m
NV = 2 * M_HALF + 1
NE = NV - 1  # edges
TRACK_Y = 1.0  # the track body's position

# the box as b2PolygonShape::SetAsBox builds it: vertices and outward normals, counter-clockwise
_PVX = np.array([-HX, HX, HX, -HX])
_PVY = np.array([-HY, -HY, HY, HY])
_PNX = np.array([0.0, 1.0, 0.0, -1.0])
_PNY = np.array([-1.0, 0.0, 1.0, 0.0])
_PEAK = math.atan2(HY, HX)  # where the box's half-extent along a direction peaks (a diagonal)
# vertex heights in the world frame (independent of the width)
_VY = np.array([1.0 * math.sin((1.0 / M_HALF * i - 0.5) * math.pi) + TRACK_Y
                for i in range(-M_HALF, M_HALF + 1)])

# contact feature types (b2ContactFeature) and manifold types
_VERTEX, _FACE = 0, 1
_FACE_A, _FACE_B = 0, 1
# rows of the per-contact manifold scratch
_MT, _MNX, _MNY, _MPX, _MPY, _MQ0X, _MQ0Y, _MQ1X, _MQ1Y = range(9)
MF_COLS = 9
# rows of the velocity-constraint scratch
(_VNX, _VNY, _VPC, _VR0X, _VR0Y, _VR1X, _VR1Y, _VNM0, _VNM1, _VTM0, _VTM1, _VB0, _VB1, _VK11,
 _VK12, _VK22, _VI11, _VI12, _VI21, _VI22, _VN0, _VN1, _VT0, _VT1) = range(24)
VC_COLS = 24
# rows of the TOI scratch
_TFLAG, _TVAL, _TCOUNT, _TEN, _TISL, _THAS = range(6)
T_COLS = 6


# --- small vector helpers -----------------------------------------------------------------------
@kernel
def _key(ia, ib, ta, tb):  # noqa: ANN001, ANN202
    """b2ContactID.key: the four feature bytes as one integer."""
    return ia | (ib << 8) | (ta << 16) | (tb << 24)


@kernel
def _normalize(x, y):  # noqa: ANN001, ANN202
    """b2Vec2::Normalize: (unit x, unit y, length); unchanged if shorter than b2_epsilon."""
    length = math.sqrt(x * x + y * y)
    if length < FLT_EPSILON:
        return x, y, 0.0
    inv = 1.0 / length
    return x * inv, y * inv, length


@kernel
def vertex_x(width, k):  # noqa: ANN001, ANN201
    """x of chain vertex ``k`` (0 … 2m): rllab's ``0.5/m · i · W``, i = k − m."""
    return 0.5 / M_HALF * (k - M_HALF) * width


# --- b2CollideEdgeAndPolygon (the EP collider) -------------------------------------------------
@kernel
def _clip(v0x, v0y, k0, v1x, v1y, k1, nx, ny, offset, vertex_a):  # noqa: ANN001, ANN202
    """b2ClipSegmentToLine: keep the part of segment (v0, v1) behind the line n·v = offset."""
    n = 0
    ax = ay = bx = by = 0.0
    ka = kb = 0
    d0 = nx * v0x + ny * v0y - offset
    d1 = nx * v1x + ny * v1y - offset
    if d0 <= 0.0:
        ax, ay, ka = v0x, v0y, k0
        n = 1
    if d1 <= 0.0:
        if n == 0:
            ax, ay, ka = v1x, v1y, k1
        else:
            bx, by, kb = v1x, v1y, k1
        n += 1
    if d0 * d1 < 0.0:
        interp = d0 / (d0 - d1)
        px = v0x + interp * (v1x - v0x)
        py = v0y + interp * (v1y - v0y)
        kp = _key(vertex_a, (k0 >> 8) & 0xFF, _VERTEX, _FACE)
        if n == 0:
            ax, ay, ka = px, py, kp
        else:
            bx, by, kb = px, py, kp
        n += 1
    return n, ax, ay, ka, bx, by, kb


@kernel
def box_world(px, py, c, s):  # noqa: ANN001, ANN201
    """The car's vertices and outward normals in the world (the edges' frame), as 4-tuples
    (x, y of the vertices, x, y of the normals): no allocation in the compiled code."""
    bvx = (c * _PVX[0] - s * _PVY[0] + px, c * _PVX[1] - s * _PVY[1] + px,
           c * _PVX[2] - s * _PVY[2] + px, c * _PVX[3] - s * _PVY[3] + px)
    bvy = (s * _PVX[0] + c * _PVY[0] + py, s * _PVX[1] + c * _PVY[1] + py,
           s * _PVX[2] + c * _PVY[2] + py, s * _PVX[3] + c * _PVY[3] + py)
    bnx = (c * _PNX[0] - s * _PNY[0], c * _PNX[1] - s * _PNY[1],
           c * _PNX[2] - s * _PNY[2], c * _PNX[3] - s * _PNY[3])
    bny = (s * _PNX[0] + c * _PNY[0], s * _PNX[1] + c * _PNY[1],
           s * _PNX[2] + c * _PNY[2], s * _PNX[3] + c * _PNY[3])
    return bvx, bvy, bnx, bny


@kernel
def face_apart(width, k, box):  # noqa: ANN001, ANN201
    """ComputePolygonSeparation's early exit: a box face with both vertices of edge ``k`` more
    than the radius outside it ends b2CollideEdgeAndPolygon with no points, whatever its edge
    axis and normal range say (so it is tested first; it holds for most edges of the fat AABB:
    beside or below the car)."""
    bvx, bvy, bnx, bny = box
    v1x, v1y = vertex_x(width, k), _VY[k]
    v2x, v2y = vertex_x(width, k + 1), _VY[k + 1]
    radius = 2.0 * POLYGON_RADIUS
    # the four faces written out (constant tuple indices: no loop over a spilled tuple)
    return (_face_gap(bnx[0], bny[0], bvx[0], bvy[0], v1x, v1y, v2x, v2y) > radius
            or _face_gap(bnx[1], bny[1], bvx[1], bvy[1], v1x, v1y, v2x, v2y) > radius
            or _face_gap(bnx[2], bny[2], bvx[2], bvy[2], v1x, v1y, v2x, v2y) > radius
            or _face_gap(bnx[3], bny[3], bvx[3], bvy[3], v1x, v1y, v2x, v2y) > radius)


@kernel
def _face_gap(nx, ny, bx, by, v1x, v1y, v2x, v2y):  # noqa: ANN001, ANN202
    """ComputePolygonSeparation's separation of the edge (v1, v2) along box face normal
    (nx, ny) through box vertex (bx, by): the nearer vertex's distance outside the face."""
    qx, qy = -nx, -ny
    return min(qx * (bx - v1x) + qy * (by - v1y), qx * (bx - v2x) + qy * (by - v2y))


@kernel
def collide_edge(width, k, px, py, c, s, box, mf):  # noqa: ANN001, ANN201, C901, PLR0912, PLR0915
    """Manifold of chain edge ``k`` against the car at (px, py), rotation (c, s), ``box`` =
    :func:`box_world` of that pose.

    Writes the manifold into ``mf[k]`` (type, local normal, local point, the points' local
    points) and returns ``(point count, id0, id1)``.
    """
    if face_apart(width, k, box):
        return 0, 0, 0
    bvx, bvy, bnx, bny = box
    v1x, v1y = vertex_x(width, k), _VY[k]
    v2x, v2y = vertex_x(width, k + 1), _VY[k + 1]
    radius = 2.0 * POLYGON_RADIUS
    has0 = k > 0
    has3 = k < NE - 1
    e1x, e1y, _ = _normalize(v2x - v1x, v2y - v1y)
    n1x, n1y = e1y, -e1x
    offset1 = n1x * (px - v1x) + n1y * (py - v1y)
    offset0 = offset2 = 0.0
    convex1 = convex2 = False
    n0x = n0y = n2x = n2y = 0.0
    if has0:
        v0x, v0y = vertex_x(width, k - 1), _VY[k - 1]
        e0x, e0y, _ = _normalize(v1x - v0x, v1y - v0y)
        n0x, n0y = e0y, -e0x
        convex1 = e0x * e1y - e0y * e1x >= 0.0
        offset0 = n0x * (px - v0x) + n0y * (py - v0y)
    if has3:
        v3x, v3y = vertex_x(width, k + 2), _VY[k + 2]
        e2x, e2y, _ = _normalize(v3x - v2x, v3y - v2y)
        n2x, n2y = e2y, -e2x
        convex2 = e1x * e2y - e1y * e2x > 0.0
        offset2 = n2x * (px - v2x) + n2y * (py - v2y)
    # front or back collision, and the range of admissible normals (lower, upper)
    if has0 and has3:
        if convex1 and convex2:
            front = offset0 >= 0.0 or offset1 >= 0.0 or offset2 >= 0.0
            if front:
                lox, loy, upx, upy = n0x, n0y, n2x, n2y
            else:
                lox, loy, upx, upy = -n1x, -n1y, -n1x, -n1y
        elif convex1:
            front = offset0 >= 0.0 or (offset1 >= 0.0 and offset2 >= 0.0)
            if front:
                lox, loy, upx, upy = n0x, n0y, n1x, n1y
            else:
                lox, loy, upx, upy = -n2x, -n2y, -n1x, -n1y
        elif convex2:
            front = offset2 >= 0.0 or (offset0 >= 0.0 and offset1 >= 0.0)
            if front:
                lox, loy, upx, upy = n1x, n1y, n2x, n2y
            else:
                lox, loy, upx, upy = -n1x, -n1y, -n0x, -n0y
        else:
            front = offset0 >= 0.0 and offset1 >= 0.0 and offset2 >= 0.0
            if front:
                lox, loy, upx, upy = n1x, n1y, n1x, n1y
            else:
                lox, loy, upx, upy = -n2x, -n2y, -n0x, -n0y
    elif has0:
        if convex1:
            front = offset0 >= 0.0 or offset1 >= 0.0
            if front:
                lox, loy, upx, upy = n0x, n0y, -n1x, -n1y
            else:
                lox, loy, upx, upy = n1x, n1y, -n1x, -n1y
        else:
            front = offset0 >= 0.0 and offset1 >= 0.0
            if front:
                lox, loy, upx, upy = n1x, n1y, -n1x, -n1y
            else:
                lox, loy, upx, upy = n1x, n1y, -n0x, -n0y
    elif has3:
        if convex2:
            front = offset1 >= 0.0 or offset2 >= 0.0
            if front:
                lox, loy, upx, upy = -n1x, -n1y, n2x, n2y
            else:
                lox, loy, upx, upy = -n1x, -n1y, n1x, n1y
        else:
            front = offset1 >= 0.0 and offset2 >= 0.0
            if front:
                lox, loy, upx, upy = -n1x, -n1y, n1x, n1y
            else:
                lox, loy, upx, upy = -n2x, -n2y, n1x, n1y
    else:
        front = offset1 >= 0.0
        if front:
            lox, loy, upx, upy = -n1x, -n1y, -n1x, -n1y
        else:
            lox, loy, upx, upy = n1x, n1y, n1x, n1y
    nx, ny = (n1x, n1y) if front else (-n1x, -n1y)
    # edge axis
    edge_sep = FLT_MAX
    for i in range(4):
        sep = nx * (bvx[i] - v1x) + ny * (bvy[i] - v1y)
        if sep < edge_sep:
            edge_sep = sep
    if edge_sep > radius:
        return 0, 0, 0
    # polygon axes, restricted to the admissible normal range
    poly_type = 0  # 0 unknown, 2 edgeB
    poly_index = -1
    poly_sep = -FLT_MAX
    perpx, perpy = -ny, nx
    for i in range(4):
        qx, qy = -bnx[i], -bny[i]
        s1 = qx * (bvx[i] - v1x) + qy * (bvy[i] - v1y)
        s2 = qx * (bvx[i] - v2x) + qy * (bvy[i] - v2y)
        sep = min(s1, s2)
        if sep > radius:
            poly_type, poly_index, poly_sep = 2, i, sep
            break
        if qx * perpx + qy * perpy >= 0.0:
            if (qx - upx) * nx + (qy - upy) * ny < -ANGULAR_SLOP:
                continue
        elif (qx - lox) * nx + (qy - loy) * ny < -ANGULAR_SLOP:
            continue
        if sep > poly_sep:
            poly_type, poly_index, poly_sep = 2, i, sep
    if poly_type != 0 and poly_sep > radius:
        return 0, 0, 0
    use_edge = poly_type == 0 or not (poly_sep > 0.98 * edge_sep + 0.001)
    if use_edge:
        best = 0
        best_value = nx * bnx[0] + ny * bny[0]
        for i in range(1, 4):
            value = nx * bnx[i] + ny * bny[i]
            if value < best_value:
                best_value = value
                best = i
        i1 = best
        i2 = i1 + 1 if i1 + 1 < 4 else 0
        ie0x, ie0y, ik0 = bvx[i1], bvy[i1], _key(0, i1, _FACE, _VERTEX)
        ie1x, ie1y, ik1 = bvx[i2], bvy[i2], _key(0, i2, _FACE, _VERTEX)
        if front:
            ri1, ri2 = 0, 1
            rv1x, rv1y, rv2x, rv2y = v1x, v1y, v2x, v2y
            rnx, rny = n1x, n1y
        else:
            ri1, ri2 = 1, 0
            rv1x, rv1y, rv2x, rv2y = v2x, v2y, v1x, v1y
            rnx, rny = -n1x, -n1y
    else:
        ie0x, ie0y, ik0 = v1x, v1y, _key(0, poly_index, _VERTEX, _FACE)
        ie1x, ie1y, ik1 = v2x, v2y, _key(0, poly_index, _VERTEX, _FACE)
        ri1 = poly_index
        ri2 = ri1 + 1 if ri1 + 1 < 4 else 0
        rv1x, rv1y = bvx[ri1], bvy[ri1]
        rv2x, rv2y = bvx[ri2], bvy[ri2]
        rnx, rny = bnx[ri1], bny[ri1]
    sn1x, sn1y = rny, -rnx
    so1 = sn1x * rv1x + sn1y * rv1y
    so2 = -sn1x * rv2x + -sn1y * rv2y
    n_a, ax, ay, ka, bx, by, kb = _clip(ie0x, ie0y, ik0, ie1x, ie1y, ik1, sn1x, sn1y, so1, ri1)
    if n_a < 2:
        return 0, 0, 0
    n_b, ax, ay, ka, bx, by, kb = _clip(ax, ay, ka, bx, by, kb, -sn1x, -sn1y, so2, ri2)
    if n_b < 2:
        return 0, 0, 0
    row = mf[k]
    if use_edge:
        row[_MT] = _FACE_A
        row[_MNX], row[_MNY], row[_MPX], row[_MPY] = rnx, rny, rv1x, rv1y
    else:
        row[_MT] = _FACE_B
        row[_MNX], row[_MNY] = _PNX[ri1], _PNY[ri1]
        row[_MPX], row[_MPY] = _PVX[ri1], _PVY[ri1]
    count = 0
    id0 = id1 = 0
    for j in range(2):
        qx, qy, kq = (ax, ay, ka) if j == 0 else (bx, by, kb)
        if rnx * (qx - rv1x) + rny * (qy - rv1y) <= radius:
            if use_edge:  # the point in the car's frame: b2MulT(xf, q)
                dx, dy = qx - px, qy - py
                lx, ly = c * dx + s * dy, -s * dx + c * dy
                kid = kq
            else:
                lx, ly = qx, qy
                kid = _key((kq >> 8) & 0xFF, kq & 0xFF, (kq >> 24) & 0xFF, (kq >> 16) & 0xFF)
            if count == 0:
                row[_MQ0X], row[_MQ0Y], id0 = lx, ly, kid
            else:
                row[_MQ1X], row[_MQ1Y], id1 = lx, ly, kid
            count += 1
    return count, id0, id1


@kernel
def update_contact(width, k, px, py, c, s, box, npts, cid, cimp, mf):  # noqa: ANN001, ANN201
    """b2Contact::Update for edge ``k`` (per-copy rows): new manifold, impulses matched by id.

    (c, s): the car's rotation at angle a, ``(cos a, sin a)`` (b2Rot::Set); ``box``: its
    :func:`box_world`. A contact without points whose edge is :func:`face_apart` stays as it
    is (no points, ids and impulses zero), so it is not re-collided.
    """
    if npts[k] == 0 and face_apart(width, k, box):
        return False
    old_n = npts[k]
    o0, o1 = cid[k, 0], cid[k, 1]
    on0, on1, ot0, ot1 = cimp[k, 0], cimp[k, 1], cimp[k, 2], cimp[k, 3]
    n, id0, id1 = collide_edge(width, k, px, py, c, s, box, mf)
    for j in range(2):
        kid = id0 if j == 0 else id1
        ni = ti = 0.0
        if j < n:
            if old_n > 0 and o0 == kid:
                ni, ti = on0, ot0
            elif old_n > 1 and o1 == kid:
                ni, ti = on1, ot1
        cid[k, j] = kid if j < n else 0
        cimp[k, j] = ni
        cimp[k, 2 + j] = ti
    npts[k] = n
    return n > 0


# --- b2ContactSolver ----------------------------------------------------------------------------
@kernel
def _init_velocity(isl, n_isl, px, py, ang, vx, vy, w, npts, cimp, mf, vc, warm):  # noqa: ANN001, ANN202
    """The constructor and InitializeVelocityConstraints for the island's contacts (A static)."""
    c, s = math.cos(ang), math.sin(ang)
    rad = POLYGON_RADIUS
    for j in range(n_isl):
        k = isl[j]
        row = vc[j]
        m = mf[k]
        n = npts[k]
        row[_VPC] = n
        row[_VN0] = cimp[k, 0] if warm else 0.0
        row[_VN1] = cimp[k, 1] if warm else 0.0
        row[_VT0] = cimp[k, 2] if warm else 0.0
        row[_VT1] = cimp[k, 3] if warm else 0.0
        # b2WorldManifold::Initialize (xfA is the identity: world-frame chain vertices)
        if m[_MT] == _FACE_A:
            nx, ny = m[_MNX], m[_MNY]
        else:
            nx, ny = c * m[_MNX] - s * m[_MNY], s * m[_MNX] + c * m[_MNY]
        for p in range(n):
            qx, qy = (m[_MQ0X], m[_MQ0Y]) if p == 0 else (m[_MQ1X], m[_MQ1Y])
            if m[_MT] == _FACE_A:
                cpx, cpy = c * qx - s * qy + px, s * qx + c * qy + py
                d = rad - ((cpx - m[_MPX]) * nx + (cpy - m[_MPY]) * ny)
                ax, ay = cpx + d * nx, cpy + d * ny
                bx, by = cpx - rad * nx, cpy - rad * ny
            else:
                plx = c * m[_MPX] - s * m[_MPY] + px
                ply = s * m[_MPX] + c * m[_MPY] + py
                d = rad - ((qx - plx) * nx + (qy - ply) * ny)
                bx, by = qx + d * nx, qy + d * ny
                ax, ay = qx - rad * nx, qy - rad * ny
            wx, wy = 0.5 * (ax + bx), 0.5 * (ay + by)
            rbx, rby = wx - px, wy - py
            row[_VR0X + 2 * p], row[_VR0Y + 2 * p] = rbx, rby
        if m[_MT] == _FACE_B:
            nx, ny = -nx, -ny
        row[_VNX], row[_VNY] = nx, ny
        tx, ty = ny, -nx
        for p in range(n):
            rbx, rby = row[_VR0X + 2 * p], row[_VR0Y + 2 * p]
            rn = rbx * ny - rby * nx
            kn = INV_MASS + INV_I * rn * rn
            row[_VNM0 + p] = 1.0 / kn if kn > 0.0 else 0.0
            rt = rbx * ty - rby * tx
            kt = INV_MASS + INV_I * rt * rt
            row[_VTM0 + p] = 1.0 / kt if kt > 0.0 else 0.0
            vrel = nx * (vx - w * rby) + ny * (vy + w * rbx)
            row[_VB0 + p] = 0.0
            if vrel < -VELOCITY_THRESHOLD:
                row[_VB0 + p] = -0.0 * vrel  # restitution 0
        if n == 2:
            rn1 = row[_VR0X] * ny - row[_VR0Y] * nx
            rn2 = row[_VR1X] * ny - row[_VR1Y] * nx
            k11 = INV_MASS + INV_I * rn1 * rn1
            k22 = INV_MASS + INV_I * rn2 * rn2
            k12 = INV_MASS + INV_I * rn1 * rn2
            if k11 * k11 < 1000.0 * (k11 * k22 - k12 * k12):
                row[_VK11], row[_VK12], row[_VK22] = k11, k12, k22
                det = k11 * k22 - k12 * k12
                if det != 0.0:
                    det = 1.0 / det
                row[_VI11], row[_VI12] = det * k22, -det * k12
                row[_VI21], row[_VI22] = -det * k12, det * k11
            else:
                row[_VPC] = 1


@kernel
def _warm_start(n_isl, vx, vy, w, vc):  # noqa: ANN001, ANN202
    for j in range(n_isl):
        row = vc[j]
        nx, ny = row[_VNX], row[_VNY]
        tx, ty = ny, -nx
        for p in range(int(row[_VPC])):
            pn, pt = row[_VN0 + p], row[_VT0 + p]
            qx, qy = pn * nx + pt * tx, pn * ny + pt * ty
            w += INV_I * (row[_VR0X + 2 * p] * qy - row[_VR0Y + 2 * p] * qx)
            vx += INV_MASS * qx
            vy += INV_MASS * qy
    return vx, vy, w


@kernel
def _apply2(vx, vy, w, d1, d2, nx, ny, r1x, r1y, r2x, r2y):  # noqa: ANN001, ANN202
    """Apply incremental normal impulses d1, d2 at the two points (block solver)."""
    p1x, p1y = d1 * nx, d1 * ny
    p2x, p2y = d2 * nx, d2 * ny
    vx += INV_MASS * (p1x + p2x)
    vy += INV_MASS * (p1y + p2y)
    w += INV_I * ((r1x * p1y - r1y * p1x) + (r2x * p2y - r2y * p2x))
    return vx, vy, w


@kernel
def _solve_velocity(n_isl, iters, vx, vy, w, vc):  # noqa: ANN001, ANN202, C901
    """``iters`` b2ContactSolver::SolveVelocityConstraints sweeps (body A static).

    (All sweeps in one call, ``vc[j, col]`` rather than row views: the calls and views cost
    as much as the arithmetic of a few contacts.)
    """
    for _ in range(iters):
        for j in range(n_isl):
            nx, ny = vc[j, _VNX], vc[j, _VNY]
            tx, ty = ny, -nx
            pc = int(vc[j, _VPC])
            for p in range(pc):
                rbx, rby = vc[j, _VR0X + 2 * p], vc[j, _VR0Y + 2 * p]
                dvx, dvy = vx - w * rby, vy + w * rbx
                vt = dvx * tx + dvy * ty - 0.0
                lam = vc[j, _VTM0 + p] * (-vt)
                max_f = FRICTION * vc[j, _VN0 + p]
                new = min(max(vc[j, _VT0 + p] + lam, -max_f), max_f)
                lam = new - vc[j, _VT0 + p]
                vc[j, _VT0 + p] = new
                qx, qy = lam * tx, lam * ty
                vx += INV_MASS * qx
                vy += INV_MASS * qy
                w += INV_I * (rbx * qy - rby * qx)
            if pc == 1:
                rbx, rby = vc[j, _VR0X], vc[j, _VR0Y]
                dvx, dvy = vx - w * rby, vy + w * rbx
                vn = dvx * nx + dvy * ny
                lam = -vc[j, _VNM0] * (vn - vc[j, _VB0])
                new = max(vc[j, _VN0] + lam, 0.0)
                lam = new - vc[j, _VN0]
                vc[j, _VN0] = new
                qx, qy = lam * nx, lam * ny
                vx += INV_MASS * qx
                vy += INV_MASS * qy
                w += INV_I * (rbx * qy - rby * qx)
            else:
                r1x, r1y, r2x, r2y = vc[j, _VR0X], vc[j, _VR0Y], vc[j, _VR1X], vc[j, _VR1Y]
                a1, a2 = vc[j, _VN0], vc[j, _VN1]
                vn1 = (vx - w * r1y) * nx + (vy + w * r1x) * ny
                vn2 = (vx - w * r2y) * nx + (vy + w * r2x) * ny
                b1 = vn1 - vc[j, _VB0]
                b2 = vn2 - vc[j, _VB1]
                k11, k12, k22 = vc[j, _VK11], vc[j, _VK12], vc[j, _VK22]
                b1 -= k11 * a1 + k12 * a2
                b2 -= k12 * a1 + k22 * a2
                # case 1: both points active
                x1 = -(vc[j, _VI11] * b1 + vc[j, _VI12] * b2)
                x2 = -(vc[j, _VI21] * b1 + vc[j, _VI22] * b2)
                if not (x1 >= 0.0 and x2 >= 0.0):
                    # case 2: point 1 only
                    x1 = -vc[j, _VNM0] * b1
                    x2 = 0.0
                    vn2 = k12 * x1 + b2
                    if not (x1 >= 0.0 and vn2 >= 0.0):
                        # case 3: point 2 only
                        x1 = 0.0
                        x2 = -vc[j, _VNM1] * b2
                        vn1 = k12 * x2 + b1
                        if not (x2 >= 0.0 and vn1 >= 0.0):
                            # case 4: none
                            x1 = 0.0
                            x2 = 0.0
                            if not (b1 >= 0.0 and b2 >= 0.0):
                                continue  # no solution: Box2D gives up for this sweep
                vx, vy, w = _apply2(vx, vy, w, x1 - a1, x2 - a2, nx, ny, r1x, r1y, r2x, r2y)
                vc[j, _VN0], vc[j, _VN1] = x1, x2
    return vx, vy, w


@kernel
def _solve_position(isl, n_isl, px, py, ang, npts, mf, baumgarte, toi):  # noqa: ANN001, ANN202
    """One (TOI) position pass: returns the new (px, py, ang) and min separation."""
    min_sep = 0.0
    rad2 = 2.0 * POLYGON_RADIUS
    for j in range(n_isl):
        k = isl[j]
        m = mf[k]
        for p in range(npts[k]):
            c, s = math.cos(ang), math.sin(ang)
            qx, qy = (m[_MQ0X], m[_MQ0Y]) if p == 0 else (m[_MQ1X], m[_MQ1Y])
            if m[_MT] == _FACE_A:
                nx, ny = m[_MNX], m[_MNY]
                cpx, cpy = c * qx - s * qy + px, s * qx + c * qy + py
                sep = (cpx - m[_MPX]) * nx + (cpy - m[_MPY]) * ny - rad2
            else:
                nx, ny = c * m[_MNX] - s * m[_MNY], s * m[_MNX] + c * m[_MNY]
                plx = c * m[_MPX] - s * m[_MPY] + px
                ply = s * m[_MPX] + c * m[_MPY] + py
                cpx, cpy = qx, qy
                sep = (cpx - plx) * nx + (cpy - ply) * ny - rad2
                nx, ny = -nx, -ny
            rbx, rby = cpx - px, cpy - py
            min_sep = min(min_sep, sep)
            cc = min(max(baumgarte * (sep + LINEAR_SLOP), -MAX_LINEAR_CORRECTION), 0.0)
            rn = rbx * ny - rby * nx
            kk = INV_MASS + INV_I * rn * rn
            imp = -cc / kk if kk > 0.0 else 0.0
            qx, qy = imp * nx, imp * ny
            px += INV_MASS * qx
            py += INV_MASS * qy
            ang += INV_I * (rbx * qy - rby * qx)
    return px, py, ang, min_sep


@kernel
def _store_impulses(isl, n_isl, cimp, vc):  # noqa: ANN001, ANN202
    for j in range(n_isl):
        k = isl[j]
        row = vc[j]
        for p in range(int(row[_VPC])):
            cimp[k, p] = row[_VN0 + p]
            cimp[k, 2 + p] = row[_VT0 + p]


@kernel
def _integrate(h, px, py, ang, vx, vy, w):  # noqa: ANN001, ANN202
    """Box2D's translation / rotation clamps, then c += h v, a += h ω."""
    tx, ty = h * vx, h * vy
    if tx * tx + ty * ty > MAX_TRANSLATION * MAX_TRANSLATION:
        ratio = MAX_TRANSLATION / math.sqrt(tx * tx + ty * ty)
        vx *= ratio
        vy *= ratio
    rot = h * w
    if rot * rot > MAX_ROTATION * MAX_ROTATION:
        w *= MAX_ROTATION / abs(rot)
    return px + h * vx, py + h * vy, ang + h * w, vx, vy, w


# --- broad phase --------------------------------------------------------------------------------
@kernel
def car_aabb(px, py, ang):  # noqa: ANN001, ANN201
    """b2PolygonShape::ComputeAABB of the car (with its skin radius)."""
    c, s = math.cos(ang), math.sin(ang)
    lox = hix = c * _PVX[0] - s * _PVY[0] + px
    loy = hiy = s * _PVX[0] + c * _PVY[0] + py
    for i in range(1, 4):
        x = c * _PVX[i] - s * _PVY[i] + px
        y = s * _PVX[i] + c * _PVY[i] + py
        lox, loy, hix, hiy = min(lox, x), min(loy, y), max(hix, x), max(hiy, y)
    return lox - POLYGON_RADIUS, loy - POLYGON_RADIUS, hix + POLYGON_RADIUS, hiy + POLYGON_RADIUS


@kernel
def _edge_overlaps(width, k, f0, f1, f2, f3):  # noqa: ANN001, ANN202
    """b2TestOverlap of edge ``k``'s fat AABB (edge ± b2_aabbExtension) with the car's, f0 … f3.

    (Hot helpers take scalars: an array argument costs a reference-count round trip per call
    in the compiled code.)
    """
    x1, x2 = vertex_x(width, k), vertex_x(width, k + 1)
    y1, y2 = _VY[k], _VY[k + 1]
    lox, hix = min(x1, x2) - AABB_EXTENSION, max(x1, x2) + AABB_EXTENSION
    loy, hiy = min(y1, y2) - AABB_EXTENSION, max(y1, y2) + AABB_EXTENSION
    if lox - f2 > 0.0 or loy - f3 > 0.0:
        return False
    return not (f0 - hix > 0.0 or f1 - hiy > 0.0)


@kernel
def move_proxy(fat, lox, loy, hix, hiy, dx, dy):  # noqa: ANN001, ANN201
    """b2DynamicTree::MoveProxy: refit the fat AABB if the swept AABB left it; True if moved."""
    if fat[0] <= lox and fat[1] <= loy and hix <= fat[2] and hiy <= fat[3]:
        return False
    lox, loy = lox - AABB_EXTENSION, loy - AABB_EXTENSION
    hix, hiy = hix + AABB_EXTENSION, hiy + AABB_EXTENSION
    dx, dy = AABB_MULTIPLIER * dx, AABB_MULTIPLIER * dy
    if dx < 0.0:
        lox += dx
    else:
        hix += dx
    if dy < 0.0:
        loy += dy
    else:
        hiy += dy
    fat[0], fat[1], fat[2], fat[3] = lox, loy, hix, hiy
    return True


@kernel
def find_new_contacts(width, fat, order, ncon, npts, cid, cimp, tscr):  # noqa: ANN001, ANN201
    """UpdatePairs + AddPair: contacts for overlapping edges not yet paired, newest at the head.

    Returns the new contact count.
    """
    n = ncon
    dx = 0.5 / M_HALF * width
    # the edges' x ranges increase with k: scan only those near the fat AABB (clamped first, so
    # a far-away car converts to an in-range integer)
    flo = min(max((fat[0] - AABB_EXTENSION) / dx, -1e6), 1e6)
    fhi = min(max((fat[2] + AABB_EXTENSION) / dx, -1e6), 1e6)
    lo = int(math.floor(flo)) + M_HALF - 2
    hi = int(math.floor(fhi)) + M_HALF + 2
    lo = max(lo, 0)
    hi = min(hi, NE - 1)
    f0, f1, f2, f3 = fat[0], fat[1], fat[2], fat[3]
    for j in range(n):  # membership flags of the existing contacts
        tscr[order[j], _THAS] = 1.0
    for k in range(lo, hi + 1):
        if tscr[k, _THAS] != 0.0 or not _edge_overlaps(width, k, f0, f1, f2, f3):
            continue
        for j in range(n, 0, -1):  # prepend (ascending proxy ids: the highest edge ends first)
            order[j] = order[j - 1]
        order[0] = k
        n += 1
        npts[k] = 0
        cid[k, 0] = cid[k, 1] = 0
        cimp[k, 0] = cimp[k, 1] = cimp[k, 2] = cimp[k, 3] = 0.0
        tscr[k, _TFLAG], tscr[k, _TVAL], tscr[k, _TCOUNT] = 0.0, 1.0, 0.0
        tscr[k, _TEN], tscr[k, _TISL] = 1.0, 0.0
    for j in range(n):
        tscr[order[j], _THAS] = 0.0
    return n


@kernel
def synchronize(width, fat, x0, y0, a0, x1, y1, a1, order, ncon, npts, cid, cimp, tscr):  # noqa: ANN001, ANN201
    """b2Body::SynchronizeFixtures from pose 0 to pose 1, then FindNewContacts if it moved."""
    l0x, l0y, h0x, h0y = car_aabb(x0, y0, a0)
    l1x, l1y, h1x, h1y = car_aabb(x1, y1, a1)
    moved = move_proxy(fat, min(l0x, l1x), min(l0y, l1y), max(h0x, h1x), max(h0y, h1y),
                       x1 - x0, y1 - y0)
    if moved:
        return find_new_contacts(width, fat, order, ncon, npts, cid, cimp, tscr)
    return ncon


@kernel
def fresh_world(width, px, py, ang, fat, order, npts, cid, cimp, tscr):  # noqa: ANN001, ANN201
    """A new world with the car created at rllab's (0, 0.05) and then set to (px, py, ang).

    Its proxy's fat AABB is the creation AABB ± 0.1 m, refitted by the pose change (no
    displacement) if needed; the first Step's FindNewContacts pairs it with the edges. Returns
    the contact count.
    """
    lx, ly, hx, hy = car_aabb(0.0, START_Y, 0.0)
    fat[0], fat[1] = lx - AABB_EXTENSION, ly - AABB_EXTENSION
    fat[2], fat[3] = hx + AABB_EXTENSION, hy + AABB_EXTENSION
    lx, ly, hx, hy = car_aabb(px, py, ang)
    move_proxy(fat, lx, ly, hx, hy, 0.0, 0.0)
    for k in range(NE):
        npts[k] = 0
        cid[k, 0] = cid[k, 1] = 0
        cimp[k, 0] = cimp[k, 1] = cimp[k, 2] = cimp[k, 3] = 0.0
    return find_new_contacts(width, fat, order, 0, npts, cid, cimp, tscr)


# --- b2Distance (GJK) and b2TimeOfImpact ---------------------------------------------------------
@kernel
def _support_box(dx, dy):  # noqa: ANN001, ANN202
    best, best_v = 0, _PVX[0] * dx + _PVY[0] * dy
    for i in range(1, 4):
        v = _PVX[i] * dx + _PVY[i] * dy
        if v > best_v:
            best, best_v = i, v
    return best


@kernel
def _edge_vertex(ev, i):  # noqa: ANN001, ANN202
    return ev[2 * i], ev[2 * i + 1]


@kernel
def _copy_vertex(sv, dst, src):  # noqa: ANN001, ANN202
    for j in range(7):
        sv[dst, j] = sv[src, j]


@kernel
def _distance(ev, px, py, c, s, cache, sv, save):  # noqa: ANN001, ANN202, C901, PLR0912, PLR0915
    """b2Distance (no radii) between edge ``ev`` (world) and the box at (px, py, c, s).

    ``cache``: [count, metric, iA0, iB0, iA1, iB1, iA2, iB2], read and written as Box2D's
    b2SimplexCache. ``sv`` (3, 7): scratch for the simplex vertices (wA, wB, a, iA, iB);
    ``save`` (2, 3) int. Returns the distance of the witness points.
    """
    count = int(cache[0])
    for i in range(count):
        ia, ib = int(cache[2 + 2 * i]), int(cache[3 + 2 * i])
        ax, ay = _edge_vertex(ev, ia)
        sv[i, 0], sv[i, 1] = ax, ay
        sv[i, 2] = c * _PVX[ib] - s * _PVY[ib] + px
        sv[i, 3] = s * _PVX[ib] + c * _PVY[ib] + py
        sv[i, 4], sv[i, 5], sv[i, 6] = 0.0, ia, ib
    if count > 1:
        metric1 = cache[1]
        if count == 2:
            metric2 = math.sqrt(((sv[1, 2] - sv[1, 0]) - (sv[0, 2] - sv[0, 0])) ** 2
                                + ((sv[1, 3] - sv[1, 1]) - (sv[0, 3] - sv[0, 1])) ** 2)
        else:
            w1x, w1y = sv[0, 2] - sv[0, 0], sv[0, 3] - sv[0, 1]
            w2x, w2y = sv[1, 2] - sv[1, 0], sv[1, 3] - sv[1, 1]
            w3x, w3y = sv[2, 2] - sv[2, 0], sv[2, 3] - sv[2, 1]
            metric2 = (w2x - w1x) * (w3y - w1y) - (w2y - w1y) * (w3x - w1x)
        if metric2 < 0.5 * metric1 or 2.0 * metric1 < metric2 or metric2 < FLT_EPSILON:
            count = 0
    if count == 0:
        ax, ay = _edge_vertex(ev, 0)
        sv[0, 0], sv[0, 1] = ax, ay
        sv[0, 2] = c * _PVX[0] - s * _PVY[0] + px
        sv[0, 3] = s * _PVX[0] + c * _PVY[0] + py
        sv[0, 4], sv[0, 5], sv[0, 6] = 1.0, 0.0, 0.0
        count = 1
    save_a, save_b = save[0], save[1]
    it = 0
    while it < 20:
        save_count = count
        for i in range(save_count):
            save_a[i], save_b[i] = int(sv[i, 5]), int(sv[i, 6])
        w1x, w1y = sv[0, 2] - sv[0, 0], sv[0, 3] - sv[0, 1]
        if count == 2:  # Solve2
            w2x, w2y = sv[1, 2] - sv[1, 0], sv[1, 3] - sv[1, 1]
            ex, ey = w2x - w1x, w2y - w1y
            d12_2 = -(w1x * ex + w1y * ey)
            d12_1 = w2x * ex + w2y * ey
            if d12_2 <= 0.0:
                sv[0, 4] = 1.0
                count = 1
            elif d12_1 <= 0.0:
                sv[1, 4] = 1.0
                _copy_vertex(sv, 0, 1)
                count = 1
            else:
                inv = 1.0 / (d12_1 + d12_2)
                sv[0, 4], sv[1, 4] = d12_1 * inv, d12_2 * inv
        elif count == 3:  # Solve3
            w2x, w2y = sv[1, 2] - sv[1, 0], sv[1, 3] - sv[1, 1]
            w3x, w3y = sv[2, 2] - sv[2, 0], sv[2, 3] - sv[2, 1]
            e12x, e12y = w2x - w1x, w2y - w1y
            d12_1 = w2x * e12x + w2y * e12y
            d12_2 = -(w1x * e12x + w1y * e12y)
            e13x, e13y = w3x - w1x, w3y - w1y
            d13_1 = w3x * e13x + w3y * e13y
            d13_2 = -(w1x * e13x + w1y * e13y)
            e23x, e23y = w3x - w2x, w3y - w2y
            d23_1 = w3x * e23x + w3y * e23y
            d23_2 = -(w2x * e23x + w2y * e23y)
            n123 = e12x * e13y - e12y * e13x
            d123_1 = n123 * (w2x * w3y - w2y * w3x)
            d123_2 = n123 * (w3x * w1y - w3y * w1x)
            d123_3 = n123 * (w1x * w2y - w1y * w2x)
            if d12_2 <= 0.0 and d13_2 <= 0.0:
                sv[0, 4] = 1.0
                count = 1
            elif d12_1 > 0.0 and d12_2 > 0.0 and d123_3 <= 0.0:
                inv = 1.0 / (d12_1 + d12_2)
                sv[0, 4], sv[1, 4] = d12_1 * inv, d12_2 * inv
                count = 2
            elif d13_1 > 0.0 and d13_2 > 0.0 and d123_2 <= 0.0:
                inv = 1.0 / (d13_1 + d13_2)
                sv[0, 4], sv[2, 4] = d13_1 * inv, d13_2 * inv
                _copy_vertex(sv, 1, 2)
                count = 2
            elif d12_1 <= 0.0 and d23_2 <= 0.0:
                sv[1, 4] = 1.0
                _copy_vertex(sv, 0, 1)
                count = 1
            elif d13_1 <= 0.0 and d23_1 <= 0.0:
                sv[2, 4] = 1.0
                _copy_vertex(sv, 0, 2)
                count = 1
            elif d23_1 > 0.0 and d23_2 > 0.0 and d123_1 <= 0.0:
                inv = 1.0 / (d23_1 + d23_2)
                sv[1, 4], sv[2, 4] = d23_1 * inv, d23_2 * inv
                _copy_vertex(sv, 0, 2)
                count = 2
            else:
                inv = 1.0 / (d123_1 + d123_2 + d123_3)
                sv[0, 4], sv[1, 4], sv[2, 4] = d123_1 * inv, d123_2 * inv, d123_3 * inv
                count = 3
        if count == 3:
            break
        # search direction
        w1x, w1y = sv[0, 2] - sv[0, 0], sv[0, 3] - sv[0, 1]
        if count == 1:
            dx, dy = -w1x, -w1y
        else:
            w2x, w2y = sv[1, 2] - sv[1, 0], sv[1, 3] - sv[1, 1]
            ex, ey = w2x - w1x, w2y - w1y
            if ex * (-w1y) - ey * (-w1x) > 0.0:
                dx, dy = -ey, ex
            else:
                dx, dy = ey, -ex
        if dx * dx + dy * dy < FLT_EPSILON * FLT_EPSILON:
            break
        # support points: edge (identity frame) along -d, box along d (in its frame)
        ia = 0 if ev[0] * -dx + ev[1] * -dy >= ev[2] * -dx + ev[3] * -dy else 1
        ib = _support_box(c * dx + s * dy, -s * dx + c * dy)
        ax, ay = _edge_vertex(ev, ia)
        sv[count, 0], sv[count, 1] = ax, ay
        sv[count, 2] = c * _PVX[ib] - s * _PVY[ib] + px
        sv[count, 3] = s * _PVX[ib] + c * _PVY[ib] + py
        sv[count, 5], sv[count, 6] = ia, ib
        it += 1
        dup = False
        for i in range(save_count):
            if ia == save_a[i] and ib == save_b[i]:
                dup = True
                break
        if dup:
            break
        count += 1
    # witness points, cache
    if count == 1:
        pax, pay, pbx, pby = sv[0, 0], sv[0, 1], sv[0, 2], sv[0, 3]
    elif count == 2:
        pax = sv[0, 4] * sv[0, 0] + sv[1, 4] * sv[1, 0]
        pay = sv[0, 4] * sv[0, 1] + sv[1, 4] * sv[1, 1]
        pbx = sv[0, 4] * sv[0, 2] + sv[1, 4] * sv[1, 2]
        pby = sv[0, 4] * sv[0, 3] + sv[1, 4] * sv[1, 3]
    else:
        pax = sv[0, 4] * sv[0, 0] + sv[1, 4] * sv[1, 0] + sv[2, 4] * sv[2, 0]
        pay = sv[0, 4] * sv[0, 1] + sv[1, 4] * sv[1, 1] + sv[2, 4] * sv[2, 1]
        pbx, pby = pax, pay
    dist = math.sqrt((pbx - pax) ** 2 + (pby - pay) ** 2)
    if count == 1:
        metric = 0.0
    elif count == 2:
        metric = math.sqrt(((sv[1, 2] - sv[1, 0]) - (sv[0, 2] - sv[0, 0])) ** 2
                           + ((sv[1, 3] - sv[1, 1]) - (sv[0, 3] - sv[0, 1])) ** 2)
    else:
        w1x, w1y = sv[0, 2] - sv[0, 0], sv[0, 3] - sv[0, 1]
        w2x, w2y = sv[1, 2] - sv[1, 0], sv[1, 3] - sv[1, 1]
        w3x, w3y = sv[2, 2] - sv[2, 0], sv[2, 3] - sv[2, 1]
        metric = (w2x - w1x) * (w3y - w1y) - (w2y - w1y) * (w3x - w1x)
    cache[0], cache[1] = count, metric
    for i in range(count):
        cache[2 + 2 * i], cache[3 + 2 * i] = sv[i, 5], sv[i, 6]
    return dist


@kernel
def _sweep_xf(sw, t):  # noqa: ANN001, ANN202
    """b2Sweep::GetTransform at t: (px, py, c, s). ``sw`` = [c0x, c0y, a0, cx, cy, a]."""
    px = (1.0 - t) * sw[0] + t * sw[3]
    py = (1.0 - t) * sw[1] + t * sw[4]
    ang = (1.0 - t) * sw[2] + t * sw[5]
    return px, py, math.cos(ang), math.sin(ang)


@kernel
def _sep_eval(ftype, axx, axy, lpx, lpy, ev, sw, xf, ia, ib, t):  # noqa: ANN001, ANN202
    """b2SeparationFunction::Evaluate (A: the edge, identity frame; B: the box's sweep)."""
    px, py, c, s = _xf_at(sw, xf, t)
    if ftype == 0:  # points
        ax, ay = _edge_vertex(ev, ia)
        bx = c * _PVX[ib] - s * _PVY[ib] + px
        by = s * _PVX[ib] + c * _PVY[ib] + py
        return (bx - ax) * axx + (by - ay) * axy
    if ftype == 1:  # face A
        bx = c * _PVX[ib] - s * _PVY[ib] + px
        by = s * _PVX[ib] + c * _PVY[ib] + py
        return (bx - lpx) * axx + (by - lpy) * axy
    nx, ny = c * axx - s * axy, s * axx + c * axy  # face B
    pbx, pby = c * lpx - s * lpy + px, s * lpx + c * lpy + py
    ax, ay = _edge_vertex(ev, ia)
    return (ax - pbx) * nx + (ay - pby) * ny


@kernel
def _sep_min(ftype, axx, axy, lpx, lpy, ev, sw, xf, t):  # noqa: ANN001, ANN202
    """b2SeparationFunction::FindMinSeparation: (separation, indexA, indexB)."""
    px, py, c, s = _xf_at(sw, xf, t)
    if ftype == 0:
        ia = 0 if ev[0] * axx + ev[1] * axy >= ev[2] * axx + ev[3] * axy else 1
        ib = _support_box(c * -axx + s * -axy, -s * -axx + c * -axy)
    elif ftype == 1:
        ia = -1
        ib = _support_box(c * -axx + s * -axy, -s * -axx + c * -axy)
    else:
        nx, ny = c * axx - s * axy, s * axx + c * axy
        ib = -1
        ia = 0 if ev[0] * -nx + ev[1] * -ny >= ev[2] * -nx + ev[3] * -ny else 1
    return _sep_eval(ftype, axx, axy, lpx, lpy, ev, sw, xf, ia, ib, t), ia, ib


@kernel
def normalized_sweep(sw, swn, xf):  # noqa: ANN001, ANN201
    """b2Sweep::Normalize of ``sw`` into ``swn``; ``xf`` gets its transforms at t = 0 and 1."""
    two_pi = 2.0 * math.pi
    d = two_pi * math.floor(sw[2] / two_pi)
    swn[0], swn[1], swn[2] = sw[0], sw[1], sw[2] - d
    swn[3], swn[4], swn[5] = sw[3], sw[4], sw[5] - d
    xf[0], xf[1], xf[2], xf[3] = _sweep_xf(swn, 0.0)
    xf[4], xf[5], xf[6], xf[7] = _sweep_xf(swn, 1.0)


@kernel
def _point_segment_distance(px, py, ax, ay, bx, by):  # noqa: ANN001, ANN202
    ex, ey = bx - ax, by - ay
    ee = ex * ex + ey * ey
    t = 0.0 if ee <= 0.0 else min(max(((px - ax) * ex + (py - ay) * ey) / ee, 0.0), 1.0)
    dx, dy = px - (ax + t * ex), py - (ay + t * ey)
    return math.sqrt(dx * dx + dy * dy)


@kernel
def surely_apart(ax, ay, bx, by, cx, cy, ca, sa, dx, dy, cb, sb, a0, a1):  # noqa: ANN001, ANN201, PLR0913
    """True if no pose of the sweep brings the car's core within TOI's target.

    Edge (a, b); the car's centre moves c → d while its angle turns from a0 to a1, rotations
    (ca, sa) and (cb, sb).

    Two lower bounds of the core-to-edge distance over the sweep: (1) the core lies within
    R = |(hx, hy)| of its centre, whose path is the segment c0 → c1: the distance between that
    segment and the edge, less R; (2) the centre's distance to the edge's line changes linearly
    along the path, and the core's half-extent across the line, h(a) = hx |cos(a − φ)| +
    hy |sin(a − φ)| (φ: the line normal's angle), peaks (at R) only where the normal points
    along a box diagonal, a − φ ≡ ±atan(hy / hx) (mod π): if the path stays on one side,
    min |d| − max(h₀, h₁), or − R where the turn passes such a peak (checked after the cheaper
    R-Lipschitz bound min |d| − (h₀ + h₁ + R |Δa|) / 2).
    Above target + tolerance (+ 1 µm for rounding) b2TimeOfImpact cannot report touching: each
    distance it computes, and each separation it evaluates along an axis from a closest-feature
    pair, is at least the true distance at that time. SolveTOI then gets alpha = 1 from it, as
    from this test, which only spares the GJK and root-finder work for the contacts of the edges
    the car is not about to hit (most of the fat AABB's).
    """
    limit = max(LINEAR_SLOP, 2.0 * POLYGON_RADIUS - 3.0 * LINEAR_SLOP) + 0.25 * LINEAR_SLOP + 1e-6
    radius = math.sqrt(HX * HX + HY * HY)
    # (2) the edge's line
    ux, uy, _ = _normalize(-(by - ay), bx - ax)
    d0 = (cx - ax) * ux + (cy - ay) * uy
    d1 = (dx - ax) * ux + (dy - ay) * uy
    if d0 * d1 > 0.0:
        h0 = HX * abs(ux * ca + uy * sa) + HY * abs(-ux * sa + uy * ca)
        h1 = HX * abs(ux * cb + uy * sb) + HY * abs(-ux * sb + uy * cb)
        gap = min(abs(d0), abs(d1)) - limit
        if gap > 0.5 * (h0 + h1 + radius * abs(a1 - a0)):  # h is R-Lipschitz: a quick bound
            return True
        if gap > max(h0, h1):
            phi = math.atan2(uy, ux)
            lo, hi = min(a0, a1) - phi - 1e-9, max(a0, a1) - phi + 1e-9
            if (-_PEAK + math.ceil((lo + _PEAK) / math.pi) * math.pi > hi
                    and _PEAK + math.ceil((lo - _PEAK) / math.pi) * math.pi > hi):
                return True
    # (1) the centre's path
    o1 = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    o2 = (bx - ax) * (dy - ay) - (by - ay) * (dx - ax)
    o3 = (dx - cx) * (ay - cy) - (dy - cy) * (ax - cx)
    o4 = (dx - cx) * (by - cy) - (dy - cy) * (bx - cx)
    if o1 * o2 <= 0.0 and o3 * o4 <= 0.0:
        return False  # the centre's path crosses (or touches) the edge
    dist = min(_point_segment_distance(cx, cy, ax, ay, bx, by),
               _point_segment_distance(dx, dy, ax, ay, bx, by),
               _point_segment_distance(ax, ay, cx, cy, dx, dy),
               _point_segment_distance(bx, by, cx, cy, dx, dy))
    return dist - radius > limit


@kernel
def line_apart(ax, ay, bx, by, cx, cy, ca, sa, dx, dy, cb, sb, a0, a1):  # noqa: ANN001, ANN201, PLR0913
    """surely_apart's quick bound (2) without its square root and division: True only where
    that bound holds with room to spare, so surely_apart returns True too.

    With the edge's normal unnormalized, n = L u (L = |b − a|), every distance and half-extent
    of bound (2) is L times its own: it holds iff g = min |n·(c − a)|, |n·(d − a)| − (H₀ + H₁)/2
    exceeds L (target + tol + R |Δa| / 2) (the centre on one side follows, as g > 0). Here
    g² must exceed L² (…)² by the factor 1 + 1e-6: a margin of at least ~3e-9 m (the target
    term alone is 6.25e-3 m) against rounding errors of ~1e-15 m in either computation, so
    surely_apart's own float evaluation of the bound, and its sign test d₀ d₁ > 0, agree.
    """
    limit = max(LINEAR_SLOP, 2.0 * POLYGON_RADIUS - 3.0 * LINEAR_SLOP) + 0.25 * LINEAR_SLOP + 1e-6
    radius = math.sqrt(HX * HX + HY * HY)
    nx, ny = -(by - ay), bx - ax
    ee = nx * nx + ny * ny
    if ee < 1e-6:  # edges shorter than 1 mm: leave them to surely_apart
        return False
    e0 = (cx - ax) * nx + (cy - ay) * ny
    e1 = (dx - ax) * nx + (dy - ay) * ny
    if e0 * e1 <= 0.0:
        return False
    hh = (HX * abs(nx * ca + ny * sa) + HY * abs(-nx * sa + ny * ca)
          + HX * abs(nx * cb + ny * sb) + HY * abs(-nx * sb + ny * cb))
    g = min(abs(e0), abs(e1)) - 0.5 * hh
    if g <= 0.0:
        return False
    kk = limit + 0.5 * radius * abs(a1 - a0)
    return g * g > ee * kk * kk * (1.0 + 1e-6)


@kernel
def _xf_at(swn, xf, t):  # noqa: ANN001, ANN202
    """_sweep_xf(swn, t), read from ``xf`` at t = 0 and 1 (the same floats)."""
    if t == 0.0:
        return xf[0], xf[1], xf[2], xf[3]
    if t == 1.0:
        return xf[4], xf[5], xf[6], xf[7]
    return _sweep_xf(swn, t)


@kernel
def time_of_impact(ev, swn, xf, cache, sv, save):  # noqa: ANN001, ANN201, C901, PLR0912, PLR0915
    """b2TimeOfImpact of the box's normalized sweep ``swn`` against edge ``ev``: (touching, t).

    ``xf``, ``cache``, ``sv``, ``save``: see :func:`normalized_sweep` and :func:`_distance`.
    Only the touching state matters to SolveTOI (the others give alpha = 1).
    """
    t_max = 1.0
    total_radius = 2.0 * POLYGON_RADIUS
    target = max(LINEAR_SLOP, total_radius - 3.0 * LINEAR_SLOP)
    tol = 0.25 * LINEAR_SLOP
    t1 = 0.0
    cache[0] = 0.0
    it = 0
    while True:
        px, py, c, s = _xf_at(swn, xf, t1)
        dist = _distance(ev, px, py, c, s, cache, sv, save)
        if dist <= 0.0:
            return False, 0.0  # overlapped
        if dist < target + tol:
            return True, t1
        # b2SeparationFunction::Initialize at t1
        count = int(cache[0])
        ia0, ib0 = int(cache[2]), int(cache[3])
        lpx = lpy = 0.0
        if count == 1:
            ftype = 0
            ax, ay = _edge_vertex(ev, ia0)
            bx = c * _PVX[ib0] - s * _PVY[ib0] + px
            by = s * _PVX[ib0] + c * _PVY[ib0] + py
            axx, axy, _ = _normalize(bx - ax, by - ay)
        elif ia0 == int(cache[4]):  # two points on B, one on A
            ftype = 2
            ib1 = int(cache[5])
            ex, ey = _PVX[ib1] - _PVX[ib0], _PVY[ib1] - _PVY[ib0]
            axx, axy, _ = _normalize(ey, -ex)
            nx, ny = c * axx - s * axy, s * axx + c * axy
            lpx, lpy = 0.5 * (_PVX[ib0] + _PVX[ib1]), 0.5 * (_PVY[ib0] + _PVY[ib1])
            pbx, pby = c * lpx - s * lpy + px, s * lpx + c * lpy + py
            ax, ay = _edge_vertex(ev, ia0)
            if (ax - pbx) * nx + (ay - pby) * ny < 0.0:
                axx, axy = -axx, -axy
        else:  # two points on A
            ftype = 1
            ia1 = int(cache[4])
            a1x, a1y = _edge_vertex(ev, ia0)
            a2x, a2y = _edge_vertex(ev, ia1)
            axx, axy, _ = _normalize(a2y - a1y, -(a2x - a1x))
            lpx, lpy = 0.5 * (a1x + a2x), 0.5 * (a1y + a2y)
            bx = c * _PVX[ib0] - s * _PVY[ib0] + px
            by = s * _PVX[ib0] + c * _PVY[ib0] + py
            if (bx - lpx) * axx + (by - lpy) * axy < 0.0:
                axx, axy = -axx, -axy
        done = False
        t2 = t_max
        push_back = 0
        while True:
            s2, ia, ib = _sep_min(ftype, axx, axy, lpx, lpy, ev, swn, xf, t2)
            if s2 > target + tol:
                return False, t_max  # separated
            if s2 > target - tol:
                t1 = t2
                break
            s1 = _sep_eval(ftype, axx, axy, lpx, lpy, ev, swn, xf, ia, ib, t1)
            if s1 < target - tol:
                return False, t1  # failed
            if s1 <= target + tol:
                return True, t1
            root_it = 0
            a1, a2 = t1, t2
            while True:
                if root_it & 1:
                    t = a1 + (target - s1) * (a2 - a1) / (s2 - s1)
                else:
                    t = 0.5 * (a1 + a2)
                root_it += 1
                st = _sep_eval(ftype, axx, axy, lpx, lpy, ev, swn, xf, ia, ib, t)
                if abs(st - target) < tol:
                    t2 = t
                    break
                if st > target:
                    a1, s1 = t, st
                else:
                    a2, s2 = t, st
                if root_it == 50:
                    break
            push_back += 1
            if push_back == 16:  # b2_maxPolygonVertices
                break
        it += 1
        if done:
            break
        if it == 20:
            return False, t1  # failed
    return False, t1


# --- one world step ----------------------------------------------------------------------------
@kernel
def _island(order, n, npts, tscr, isl):  # noqa: ANN001, ANN202
    """The touching, enabled contacts in contact-list order."""
    m = 0
    for j in range(n):
        k = order[j]
        if npts[k] > 0 and tscr[k, _TEN] != 0.0:
            isl[m] = k
            m += 1
    return m


@kernel
def _solve_toi(width, st, fat, order, ncon, npts, cid, cimp, mf, vc, tscr, isl, sw, tk, sv,
               save):  # noqa: ANN001, ANN202, C901, PLR0912, PLR0915
    """b2World::SolveTOI for the car (``st`` = [x, y, a, vx, vy, w]); returns the contact count.

    ``sw`` holds the car's sweep [c0x, c0y, a0, cx, cy, a] (pose at the step's start, at its
    end); the track is static, so only the car's sweep advances. ``tk`` (26,), ``sv`` (3, 7),
    ``save`` (2, 3) int: scratch of the TOI queries.
    """
    n = ncon
    alpha0 = 0.0
    for j in range(n):
        k = order[j]
        tscr[k, _TFLAG], tscr[k, _TVAL], tscr[k, _TCOUNT] = 0.0, 1.0, 0.0
        tscr[k, _TEN], tscr[k, _TISL] = 1.0, 0.0
    ev, swn, xf, cache = tk[0:4], tk[4:10], tk[10:18], tk[18:26]
    toi_far = (math.sqrt(HX * HX + HY * HY) + max(LINEAR_SLOP, 2.0 * POLYGON_RADIUS
               - 3.0 * LINEAR_SLOP) + 0.25 * LINEAR_SLOP + 1e-6 + 1e-9)
    while True:
        min_k = -1
        min_alpha = 1.0
        normalized_sweep(sw, swn, xf)
        plox, phix = min(swn[0], swn[3]), max(swn[0], swn[3])
        ploy, phiy = min(swn[1], swn[4]), max(swn[1], swn[4])
        for j in range(n):
            k = order[j]
            if tscr[k, _TEN] == 0.0 or tscr[k, _TCOUNT] > MAX_SUB_STEPS:
                continue
            if tscr[k, _TFLAG] != 0.0:
                alpha = tscr[k, _TVAL]
            else:
                ax, ay = vertex_x(width, k), _VY[k]
                bx, by = vertex_x(width, k + 1), _VY[k + 1]
                alpha = 1.0
                # The centre's path lies in [plox, phix] x [ploy, phiy], the edge in its own
                # box (ax < bx: the vertices' x grow with k): the larger gap between the two
                # boxes along x or y is at most the path-to-edge distance of surely_apart's
                # bound (1), and the boxes are disjoint, so its path-crossing case cannot
                # occur. So a gap above R + target + tolerance (+ 1e-9 for rounding, far above
                # the 1e-16 relative error of either computation) means surely_apart returns
                # True: alpha = 1 either way, without its square roots.
                gap = max(ax - phix, plox - bx, min(ay, by) - phiy, ploy - max(ay, by))
                if gap > toi_far:
                    tscr[k, _TVAL] = alpha
                    tscr[k, _TFLAG] = 1.0
                    continue
                if line_apart(ax, ay, bx, by, swn[0], swn[1], xf[2], xf[3], swn[3], swn[4],
                              xf[6], xf[7], swn[2], swn[5]):
                    tscr[k, _TVAL] = alpha
                    tscr[k, _TFLAG] = 1.0
                    continue
                ev[0], ev[1], ev[2], ev[3] = ax, ay, bx, by
                if not surely_apart(ev[0], ev[1], ev[2], ev[3], swn[0], swn[1], xf[2], xf[3],
                                    swn[3], swn[4], xf[6], xf[7], swn[2], swn[5]):
                    touching, beta = time_of_impact(ev, swn, xf, cache, sv, save)
                    if touching:
                        alpha = min(alpha0 + (1.0 - alpha0) * beta, 1.0)
                tscr[k, _TVAL] = alpha
                tscr[k, _TFLAG] = 1.0
            if alpha < min_alpha:
                min_k = k
                min_alpha = alpha
        if min_k < 0 or 1.0 - 10.0 * FLT_EPSILON < min_alpha:
            break
        b0, b1, b2, b3, b4, b5 = sw[0], sw[1], sw[2], sw[3], sw[4], sw[5]
        # b2Body::Advance(minAlpha)
        beta = (min_alpha - alpha0) / (1.0 - alpha0)
        sw[0] += beta * (sw[3] - sw[0])
        sw[1] += beta * (sw[4] - sw[1])
        sw[2] += beta * (sw[5] - sw[2])
        old_alpha0 = alpha0
        alpha0 = min_alpha
        sw[3], sw[4], sw[5] = sw[0], sw[1], sw[2]
        cq, sq = math.cos(sw[5]), math.sin(sw[5])
        box = box_world(sw[3], sw[4], cq, sq)
        touching = update_contact(width, min_k, sw[3], sw[4], cq, sq, box, npts, cid, cimp, mf)
        tscr[min_k, _TEN] = 1.0
        tscr[min_k, _TFLAG] = 0.0
        tscr[min_k, _TCOUNT] += 1.0
        if not touching:
            tscr[min_k, _TEN] = 0.0
            sw[0], sw[1], sw[2], sw[3], sw[4], sw[5] = b0, b1, b2, b3, b4, b5
            alpha0 = old_alpha0  # the backup sweep holds the old alpha0
            continue
        # the TOI island: the car's touching contacts at the TOI pose
        isl[0] = min_k
        n_isl = 1
        tscr[min_k, _TISL] = 1.0
        for j in range(n):
            if n_isl == MAX_TOI_CONTACTS:
                break
            k = order[j]
            if tscr[k, _TISL] != 0.0:
                continue
            touching = update_contact(width, k, sw[3], sw[4], cq, sq, box, npts, cid, cimp, mf)
            tscr[k, _TEN] = 1.0
            if not touching:
                continue
            tscr[k, _TISL] = 1.0
            isl[n_isl] = k
            n_isl += 1
        h = (1.0 - min_alpha) * DT
        # b2Island::SolveTOI: position passes (Baumgarte 0.75), velocity sweeps, integration
        px, py, pa = sw[3], sw[4], sw[5]
        for _ in range(TOI_POS_ITERS):
            px, py, pa, min_sep = _solve_position(isl, n_isl, px, py, pa, npts, mf,
                                                  TOI_BAUMGARTE, True)
            if min_sep >= -1.5 * LINEAR_SLOP:
                break
        sw[0], sw[1], sw[2] = px, py, pa
        vx, vy, w = st[3], st[4], st[5]
        _init_velocity(isl, n_isl, px, py, pa, vx, vy, w, npts, cimp, mf, vc, False)
        vx, vy, w = _solve_velocity(n_isl, VEL_ITERS, vx, vy, w, vc)
        px, py, pa, vx, vy, w = _integrate(h, px, py, pa, vx, vy, w)
        sw[3], sw[4], sw[5] = px, py, pa
        st[0], st[1], st[2], st[3], st[4], st[5] = px, py, pa, vx, vy, w
        for j in range(n):
            k = order[j]
            tscr[k, _TFLAG] = 0.0
            tscr[k, _TISL] = 0.0
        n = synchronize(width, fat, sw[0], sw[1], sw[2], sw[3], sw[4], sw[5], order, n, npts,
                        cid, cimp, tscr)
    return n


@kernel
def step_copy(width, st, u, fat, order, ncon, npts, cid, cimp, mf, vc, tscr, isl, sw, tk, sv,
              save):  # noqa: ANN001, ANN201, PLR0915
    """One ``world.Step(0.05, 8, 3)`` of one copy after rllab's push ``u`` (N, along the car's x).

    ``st`` = [x, y, angle, vx, vy, ω, sleep time] (updated in place); ``fat``, ``order``,
    ``npts``, ``cid``, ``cimp``: this copy's broad-phase and contact rows. Returns the contact
    count.
    """
    px, py, pa, vx, vy, w = st[0], st[1], st[2], st[3], st[4], st[5]
    # ApplyForce(GetWorldVector((u, 0)), GetWorldPoint((0, 0)), wake=True): no torque
    c, s = math.cos(pa), math.sin(pa)
    fx, fy = c * u - s * 0.0, s * u + c * 0.0
    # 1. Collide: destroy what left the broad phase, update the rest
    n = 0
    f0, f1, f2, f3 = fat[0], fat[1], fat[2], fat[3]
    box = box_world(px, py, c, s)
    for j in range(ncon):
        k = order[j]
        if _edge_overlaps(width, k, f0, f1, f2, f3):
            order[n] = k
            n += 1
            # update_contact's own first test, taken here: most contacts are pointless and
            # face-apart, and the call (array arguments) costs more than the test
            if npts[k] != 0 or not face_apart(width, k, box):
                update_contact(width, k, px, py, c, s, box, npts, cid, cimp, mf)
            tscr[k, _TEN] = 1.0
        else:
            npts[k] = 0
            cid[k, 0] = cid[k, 1] = 0
            cimp[k, 0] = cimp[k, 1] = cimp[k, 2] = cimp[k, 3] = 0.0
    # 2. the island: integrate velocities, contact solver, integrate positions, position passes
    x0, y0, a0 = px, py, pa
    vx += DT * (0.0 + INV_MASS * fx)
    vy += DT * (GRAVITY + INV_MASS * fy)
    n_isl = _island(order, n, npts, tscr, isl)
    _init_velocity(isl, n_isl, px, py, pa, vx, vy, w, npts, cimp, mf, vc, True)
    vx, vy, w = _warm_start(n_isl, vx, vy, w, vc)
    vx, vy, w = _solve_velocity(n_isl, VEL_ITERS, vx, vy, w, vc)
    _store_impulses(isl, n_isl, cimp, vc)
    px, py, pa, vx, vy, w = _integrate(DT, px, py, pa, vx, vy, w)
    solved = False
    for _ in range(POS_ITERS):
        px, py, pa, min_sep = _solve_position(isl, n_isl, px, py, pa, npts, mf, BAUMGARTE, False)
        if min_sep >= -3.0 * LINEAR_SLOP:
            solved = True
            break
    # sleeping
    awake = True
    if w * w > ANGULAR_SLEEP_TOL * ANGULAR_SLEEP_TOL or vx * vx + vy * vy > \
            LINEAR_SLEEP_TOL * LINEAR_SLEEP_TOL:
        st[6] = 0.0
    else:  # Box2D sums the sleep time in float32: asleep after 10 slow steps (float64: 11)
        st[6] = np.float32(np.float32(st[6]) + np.float32(DT))
    if st[6] >= np.float32(TIME_TO_SLEEP) and solved:
        vx = vy = w = 0.0
        st[6] = 0.0
        awake = False
    st[0], st[1], st[2], st[3], st[4], st[5] = px, py, pa, vx, vy, w
    # 3. broad phase
    n = synchronize(width, fat, x0, y0, a0, px, py, pa, order, n, npts, cid, cimp, tscr)
    # 4. continuous collision
    if awake:
        sw[0], sw[1], sw[2], sw[3], sw[4], sw[5] = x0, y0, a0, px, py, pa
        n = _solve_toi(width, st, fat, order, n, npts, cid, cimp, mf, vc, tscr, isl, sw, tk,
                       sv, save)
    return n


@kernel
def physics(s, fat, order, ncon, npts, cid, cimp, u, goal_x, max_x, rew, done):  # noqa: ANN001, ANN201
    """Step every copy (``s``: (8, N) rows width, x, y, angle, vx, vy, ω, sleep time).

    A copy whose pose or velocity is not finite is left as it is (the caller reports it).
    """
    mf = np.zeros((NE, MF_COLS))
    vc = np.zeros((NE, VC_COLS))
    tscr = np.zeros((NE, T_COLS))
    isl = np.zeros(NE, dtype=np.int64)
    sw = np.zeros(6)
    st = np.zeros(7)
    tk, sv, save = np.zeros(26), np.zeros((3, 7)), np.zeros((2, 3), dtype=np.int64)
    physics_loop(s, fat, order, ncon, npts, cid, cimp, u, goal_x, max_x, rew, done, mf, vc,
                 tscr, isl, sw, st, tk, sv, save)


def scratch() -> tuple[np.ndarray, ...]:
    """The scratch arrays of :func:`physics_loop` (mf, vc, tscr, isl, sw, st, tk, sv, save).

    A caller may keep them across calls: every step reads only what it wrote in that step
    (the copies already share them in turn), except the tscr flags that FindNewContacts
    clears after use, zero from here.
    """
    return (np.zeros((NE, MF_COLS)), np.zeros((NE, VC_COLS)), np.zeros((NE, T_COLS)),
            np.zeros(NE, dtype=np.int64), np.zeros(6), np.zeros(7), np.zeros(26),
            np.zeros((3, 7)), np.zeros((2, 3), dtype=np.int64))


@kernel
def physics_loop(s, fat, order, ncon, npts, cid, cimp, u, goal_x, max_x, rew, done, mf, vc,
                 tscr, isl, sw, st, tk, sv, save):  # noqa: ANN001, ANN201
    """:func:`physics` with the :func:`scratch` arrays passed in, compiled without reference
    counting: the per-copy row views it passes on cost no atomic count updates here."""
    n_copies = s.shape[1]
    for i in range(n_copies):
        finite = True
        for r in range(8):
            if not math.isfinite(s[r, i]):
                finite = False
        if finite and math.isfinite(u[i]):
            for r in range(7):
                st[r] = s[1 + r, i]
            ncon[i] = step_copy(s[0, i], st, u[i], fat[i], order[i], ncon[i], npts[i], cid[i],
                                cimp[i], mf, vc, tscr, isl, sw, tk, sv, save)
            for r in range(7):
                s[1 + r, i] = st[r]
        else:
            for r in range(1, 7):
                s[r, i] = math.nan
        x = s[1, i]
        done[i] = x >= goal_x or abs(x) >= max_x
        rew[i] = -1.0 + 1.0 * s[2, i]


@kernel
def reset_copies(s, fat, order, ncon, npts, cid, cimp, idx):  # noqa: ANN001, ANN201
    """A fresh world for each copy in ``idx`` at its state column (contacts, fat AABB)."""
    tscr = np.zeros((NE, T_COLS))
    for j in range(idx.shape[0]):
        i = idx[j]
        ncon[i] = fresh_world(s[0, i], s[1, i], s[2, i], s[3, i], fat[i], order[i], npts[i],
                              cid[i], cimp[i], tscr)


@functools.cache
def compiled() -> ModuleType | None:
    """This module with every function compiled by Numba, or None where numba is missing.

    Numba caches the compiled functions beside this file, else under the user's cache folder,
    else (both read-only) in a per-user folder of the system's temporary directory.
    """
    try:
        import numba
    except ImportError:
        return None
    for attempt in range(2):
        spec = importlib.util.spec_from_file_location(f"{__name__}_jit", __file__)
        assert spec is not None and spec.loader is not None
        mod = importlib.util.module_from_spec(spec)
        mod.__dict__["_POLICYLAB_JIT"] = True
        try:
            spec.loader.exec_module(mod)
        except RuntimeError:  # "cannot cache function ...: no locator available"
            if attempt:
                return None
            uid = os.getuid() if hasattr(os, "getuid") else "user"
            numba.config.CACHE_DIR = os.path.join(tempfile.gettempdir(), f"policylab-numba-{uid}")
            continue
        sys.modules[spec.name] = mod
        return mod
    return None
