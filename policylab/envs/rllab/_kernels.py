"""Numba kernels: the cart-pole and acrobot steps of ``cartpole.py`` / ``acrobot.py``, compiled.

The NumPy code in those modules is the reference; these kernels are its speed path
(``backend="numba"``, the default where ``numba`` imports; it is a dependency of policylab).
NumPy spends a step on a chain of ~200 (cart-pole) or ~2,000 (acrobot) whole-array operations,
each a pass over the N copies with its own call overhead; here one compiled call runs the whole
step (action clip, every frame-skip substep, warm start, velocity sweeps, speed clamps, position
iterations with their per-copy early exit, reward, termination, step count, the float32
observation) over blocks of :data:`BLOCK` (cart-pole) or :data:`AC_GROUP` (acrobot) copies.

Every expression is the NumPy code's, operand for operand and in the same association (no
``fastmath``: LLVM may then neither reassociate nor contract to FMA), and the acrobot takes its
sin and cos in both paths from one polynomial (:mod:`policylab.envs.rllab._trig`), so on one
machine the two paths give the same floats (``tests/unit/test_rllab_kernels.py`` checks them for
equality over hundreds of steps with resets). Two things differ only in form:

- NumPy masks finished copies' position corrections with ``× active`` (exactly ``× 1`` or
  ``× 0``) and stops when no copy is active; the cart-pole kernel stops each copy at its own
  first solved iteration, which applies the same corrections (the acrobot's iterates the
  unsolved copies of its group packed together);
- NumPy runs the speed clamps over all copies when any copy needs one (a factor of exactly 1
  elsewhere); a kernel tests each copy (the two differ only for a copy whose speed is within one
  rounding of the cart-pole's 40 m/s limit, by that rounding).

Resets draw from each copy's own generator through NumPy's documented bit-generator interface
(``bit_generator.ctypes``: its ``next_double`` on each copy's ``state_address``), which is what
``Generator.random`` and ``Generator.uniform`` call, so a kernel reset makes the same draws as
the Python one; the acrobot's ``standard_normal`` (a ziggurat) stays in Python (it resets only at
its horizon).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from policylab.envs.rllab._solver import ANGULAR_SLOP, LINEAR_SLOP, MAX_ROTATION, MAX_TRANSLATION
from policylab.envs.rllab._trig import sincos

# --- cart-pole (policylab.envs.rllab.cartpole; constants repeated so the kernels stay plain) ---
CP_CART_W = 4.0 / math.sqrt(12.0)
CP_CART_H = 3.0 / math.sqrt(12.0)
CP_CART_M = 1.0 * CP_CART_W * CP_CART_H
CP_CART_I = CP_CART_M * (CP_CART_W**2 + CP_CART_H**2) / 12.0
CP_POLE_W = 0.1
CP_DT = 0.05
CP_VEL_ITERS, CP_POS_ITERS = 8, 3
CP_GRAVITY = -10.0
CP_VMAX = MAX_TRANSLATION / CP_DT
CP_VMAX2 = (MAX_TRANSLATION / CP_DT) ** 2
CP_WMAX = MAX_ROTATION / CP_DT
SLOP2 = LINEAR_SLOP * LINEAR_SLOP

# task codes for the reward and termination
BALANCING, SWINGUP = 0, 1


@njit(cache=True, inline="always")
def _clip(a: float, high: float) -> float:
    # np.minimum(np.maximum(u, -high), high), NaN passing through as in NumPy
    if a < -high:
        return -high
    if a > high:
        return high
    return a


# Both kernels work on blocks of copies, phase by phase: A per copy up to the first velocity
# sweep; B the remaining sweeps, one sweep of the whole block at a time (a copy's sweeps are a
# dependent chain, the block's copies are independent, so the CPU overlaps them); C per copy the
# rest. Same floats, about half the time of running each copy's step start to end.
BLOCK = 32
# rows of the cart-pole's block scratch
(_CB11, _CB12, _CB22, _CQBX, _CQBY, _CRBX, _CRBY, _CMS, _CMP, _CREL, _CPVY, _CPW, _CSX, _CSY,
 _CNS) = range(15)


@njit(cache=True, inline="always")
def _cartpole_block(s, jx_, jy_, kx_, ky_, u, i0, i1, sc):  # noqa: ANN001, ANN202
    """``CartPoleVectorEnv._physics`` for copies ``i0 .. i1 - 1`` (same expressions)."""
    nb = i1 - i0
    mc, ic, ra = 1.0 / CP_CART_M, 1.0 / CP_CART_I, CP_CART_H / 2
    # A: forces, revolute arms and K⁻¹, warm start, sweep 1
    for k in range(nb):
        i = i0 + k
        ell = s[0, i]
        h = 0.5 * ell
        pm = CP_POLE_W * ell
        mp, ip = 1.0 / pm, 1.0 / (pm * (ell * ell + CP_POLE_W * CP_POLE_W) / 12.0)
        cvx, pa, pvx, pvy, pw = s[4, i], s[9, i], s[10, i], s[11, i], s[12, i]
        jx, jy, kx, ky = jx_[i], jy_[i], kx_[i], ky_[i]
        c0, c1 = mc + mp + ic * ra * ra, mc + mp
        cvx += CP_DT * (mc * u[i])
        pvy += CP_DT * CP_GRAVITY
        cvy = CP_DT * CP_GRAVITY
        rbx, rby = h * math.sin(pa), -h * math.cos(pa)
        k11, k12, k22 = c0 + ip * rby * rby, -ip * rby * rbx, c1 + ip * rbx * rbx
        det = 1.0 / (k11 * k22 - k12 * k12)
        b11, b12, b22 = -det * k22, det * k12, -det * k11
        qbx, qby = ip * rbx, ip * rby
        cvx -= mc * jx
        cvy = cvy - mc * jy + mc * kx
        cw = ic * ra * jx + ic * ky
        pvx += mp * jx
        pvy += mp * jy
        pw += qbx * jy - qby * jx
        cdx = pvx - pw * rby - cvx + cw * ra
        cdy = pvy + pw * rbx - cvy
        ix, iy = b11 * cdx + b12 * cdy, b12 * cdx + b22 * cdy
        jx += ix
        jy += iy
        cvx -= mc * ix
        pvx += mp * ix
        pvy += mp * iy
        pw += qbx * iy - qby * ix
        kx -= (cvy - mc * iy) * CP_CART_M
        ky -= (cw + ic * ra * ix) * CP_CART_I
        s[4, i], s[10, i] = cvx, pvx
        jx_[i], jy_[i], kx_[i], ky_[i] = jx, jy, kx, ky
        sc[_CB11, k], sc[_CB12, k], sc[_CB22, k] = b11, b12, b22
        sc[_CQBX, k], sc[_CQBY, k], sc[_CRBX, k], sc[_CRBY, k] = qbx, qby, rbx, rby
        sc[_CMS, k], sc[_CMP, k] = mp + mc, mp
        sc[_CREL, k], sc[_CPVY, k], sc[_CPW, k] = pvx - cvx, pvy, pw
        sc[_CSX, k], sc[_CSY, k] = 0.0, 0.0
    # B: sweeps 2..8 (only rel = v_pole,x − v_cart,x enters the revolute row)
    b11r, b12r, b22r, qbxr, qbyr = sc[_CB11], sc[_CB12], sc[_CB22], sc[_CQBX], sc[_CQBY]
    rbxr, rbyr, msr, mpr = sc[_CRBX], sc[_CRBY], sc[_CMS], sc[_CMP]
    relr, pvyr, pwr, sxr, syr = sc[_CREL], sc[_CPVY], sc[_CPW], sc[_CSX], sc[_CSY]
    for _ in range(CP_VEL_ITERS - 1):
        for k in range(nb):
            rel, pvy, pw = relr[k], pvyr[k], pwr[k]
            cdx = rel - pw * rbyr[k]
            cdy = pvy + pw * rbxr[k]
            ix = b11r[k] * cdx + b12r[k] * cdy
            iy = b12r[k] * cdx + b22r[k] * cdy
            relr[k] = rel + msr[k] * ix
            pvyr[k] = pvy + mpr[k] * iy
            pwr[k] = pw + (qbxr[k] * iy - qbyr[k] * ix)
            sxr[k] += ix
            syr[k] += iy
    # C: accumulated impulses, speed clamps, positions, position correction
    for k in range(nb):
        i = i0 + k
        ell = s[0, i]
        h = 0.5 * ell
        pm = CP_POLE_W * ell
        mp, ip = 1.0 / pm, 1.0 / (pm * (ell * ell + CP_POLE_W * CP_POLE_W) / 12.0)
        c0, c1 = mc + mp + ic * ra * ra, mc + mp
        sx, sy = sc[_CSX, k], sc[_CSY, k]
        jx_[i] += sx
        jy_[i] += sy
        kx_[i] += sy
        ky_[i] -= ra * sx
        cvx = s[4, i] - mc * sx
        pvx = s[10, i] + mp * sx
        pvy, pw = sc[_CPVY, k], sc[_CPW, k]
        x, pcx, pcy, pa = s[1, i], s[7, i], s[8, i], s[9, i]
        # cartpole._clamp_speeds, for this copy
        if abs(cvx) > CP_VMAX or pvx * pvx + pvy * pvy > CP_VMAX2 or abs(pw) > CP_WMAX:
            if abs(cvx) > CP_VMAX:
                cvx *= CP_VMAX / max(abs(cvx), CP_VMAX)
            speed = math.sqrt(pvx * pvx + pvy * pvy)
            if speed > CP_VMAX:
                ratio = CP_VMAX / max(speed, CP_VMAX)
                pvx *= ratio
                pvy *= ratio
            if abs(pw) > CP_WMAX:
                pw *= CP_WMAX / max(abs(pw), CP_WMAX)
        pcx += CP_DT * pvx
        pcy += CP_DT * pvy
        pa += CP_DT * pw
        x += CP_DT * cvx
        for _ in range(CP_POS_ITERS):
            rbx, rby = h * math.sin(pa), -h * math.cos(pa)
            cx = pcx + rbx - x
            cy = pcy + rby - CP_CART_H
            ok = cx * cx + cy * cy <= SLOP2
            k11, k12, k22 = c0 + ip * rby * rby, -ip * rby * rbx, c1 + ip * rbx * rbx
            det = 1.0 / (k11 * k22 - k12 * k12)
            ix = -det * (k22 * cx - k12 * cy)
            iy = -det * (k11 * cy - k12 * cx)
            x -= mc * ix
            ok = ok and abs(mc * iy) <= LINEAR_SLOP and abs(ic * ra * ix) <= ANGULAR_SLOP
            pcx += mp * ix
            pcy += mp * iy
            pa += ip * (rbx * iy - rby * ix)
            if ok:
                break
        s[1, i], s[4, i] = x, cvx
        s[7, i], s[8, i], s[9, i], s[10, i], s[11, i], s[12, i] = pcx, pcy, pa, pvx, pvy, pw


@njit(cache=True, inline="always")
def _cartpole_reward(task, x, th, u):  # noqa: ANN001, ANN202
    """(reward, terminated) of ``CartPoleBalancing`` / ``CartPoleSwingUp._reward_done``."""
    if task == BALANCING:
        done = abs(x) > 2.4 or abs(th) > 0.2
        notdone = 0.0 if done else 1.0
        return notdone * 10.0 - notdone * (1.0 - math.cos(th)) - notdone * (1e-5 * u * u), done
    done = abs(x) > 3.0
    return (-100.0 if done else math.cos(th)), done


@njit(cache=True)
def cartpole_physics(s, jx, jy, kx, ky, u, task, rew, term):  # noqa: ANN001, ANN201
    """``_physics(u)`` for all copies (u already clipped): state and warm starts in place."""
    n = s.shape[1]
    sc = np.empty((_CNS, BLOCK))
    for i0 in range(0, n, BLOCK):
        i1 = min(i0 + BLOCK, n)
        _cartpole_block(s, jx, jy, kx, ky, u, i0, i1, sc)
        for i in range(i0, i1):
            rew[i], term[i] = _cartpole_reward(task, s[1, i], s[9, i], u[i])


# observation rows of the cart-pole's state: (x, ẋ, θ, θ̇)
_CP_OBS = (1, 4, 9, 12)


@njit(cache=True)
def cartpole_step(s, jx, jy, kx, ky, actions, high, task, obs_idx, steps, max_steps,  # noqa: ANN001, ANN201
                  rew, term, trunc, obs):
    """Clip, step, reward, count, observe (float32) every copy; returns how many finished."""
    n = s.shape[1]
    sc = np.empty((_CNS, BLOCK))
    u = np.empty(n)
    ndone = 0
    for i0 in range(0, n, BLOCK):
        i1 = min(i0 + BLOCK, n)
        for i in range(i0, i1):
            u[i] = _clip(actions[i], high)
        _cartpole_block(s, jx, jy, kx, ky, u, i0, i1, sc)
        for i in range(i0, i1):
            rew[i], term[i] = _cartpole_reward(task, s[1, i], s[9, i], u[i])
            steps[i] += 1
            trunc[i] = max_steps >= 0 and steps[i] >= max_steps
            for j in range(obs_idx.shape[0]):
                obs[i, j] = np.float32(s[_CP_OBS[obs_idx[j]], i])
            if term[i] or trunc[i]:
                ndone += 1
    return ndone


@njit(cache=True)
def cartpole_reset(s, jx, jy, kx, ky, steps, idx, next_double, ptrs, low, high,  # noqa: ANN001, ANN201
                   draw_param, p_low, p_high, nominal, consistent, obs_idx, obs):
    """``_initial_state`` of ``CartPoleVectorEnv`` for the copies ``idx`` from their generators.

    ``ptrs[i]`` is copy i's generator's ``state_address``; the draws are ``Generator.uniform``'s
    (SI: the pole length first) and ``Generator.random(4)``'s, in that order.
    """
    for k in range(idx.shape[0]):
        i = idx[k]
        p = ptrs[i]
        if draw_param:
            ell = p_low + (p_high - p_low) * next_double(p)
            jx[i] = jy[i] = kx[i] = ky[i] = 0.0  # SI: a new world, no warm start
        else:
            ell = nominal
        u0 = next_double(p)
        u1 = next_double(p)
        u2 = next_double(p)
        u3 = next_double(p)
        x, xd = low[0] + (high[0] - low[0]) * u0, low[1] + (high[1] - low[1]) * u1
        th, thd = low[2] + (high[2] - low[2]) * u2, low[3] + (high[3] - low[3]) * u3
        h = 0.5 * ell
        pivot_x, pvx, pvy = 0.0, 0.0, 0.0
        if consistent:
            pivot_x, pvx, pvy = x, xd - thd * h * math.cos(th), -thd * h * math.sin(th)
        s[0, i] = ell
        s[1, i], s[2, i], s[3, i], s[4, i], s[5, i], s[6, i] = x, CP_CART_H / 2, 0.0, xd, 0.0, 0.0
        s[7, i] = pivot_x - h * math.sin(th)
        s[8, i] = CP_CART_H + h * math.cos(th)
        s[9, i], s[10, i], s[11, i], s[12, i] = th, pvx, pvy, thd
        steps[i] = 0
        for j in range(obs_idx.shape[0]):
            obs[i, j] = np.float32(s[_CP_OBS[obs_idx[j]], i])


# --- acrobot (policylab.envs.rllab.acrobot) ---------------------------------------------------
AC_DENSITY, AC_WIDTH = 5.0, 0.1
AC_DT, AC_FRAME_SKIP = 0.01, 2
AC_VEL_ITERS, AC_POS_ITERS = 20, 20
AC_GRAVITY = -10.0
AC_TRANS2 = MAX_TRANSLATION * MAX_TRANSLATION
AC_ROT2 = MAX_ROTATION * MAX_ROTATION
# The acrobot's sin and cos: the NumPy reference's own polynomial (policylab.envs.rllab._trig),
# inlined: the loops over copies below have no calls and no branches, and LLVM vectorizes them.
# Numba keys its cache of these kernels on this file's text alone: after a change to _trig.py,
# bump _TRIG_REV so that the cached kernels are rebuilt with it.
_TRIG_REV = 3
_sincos = njit(cache=True, inline="always", error_model="numpy")(sincos)

# The acrobot's kernel steps groups of AC_GROUP copies held in a flat scratch array ``w``, a row
# of AC_GROUP entries per quantity (a short last group is padded with copies of its first column,
# computed and dropped). Each phase is a loop over the group's columns with a fixed trip count;
# rows at constant offsets let LLVM see that they never overlap, so it vectorizes with no alias
# checks. The position iterations run on the unsolved copies packed together, in chunks of
# AC_PGROUP (16, 4: the fastest of 16-128 × 2-16 at 1,024 copies).
# ``error_model="numpy"``: a division by zero gives inf as in NumPy (no exception branch).
AC_GROUP, AC_PGROUP = 16, 4
(_ELL, _C1X, _C1Y, _A1, _V1X, _V1Y, _W1, _C2X, _C2Y, _A2, _V2X, _V2Y, _W2, _M, _I, _H, _MOTOR,
 _EX, _EY, _SX, _SY, _B11, _B12, _B22, _CC1, _CC2, _EAX, _EAY, _F1, _F2, _RBX, _RBY,
 _G11, _G12, _G21, _G22, _R1X, _R1Y, _LSX, _LSY, _REW, _S1, _CO1, _S2, _CO2,
 _NS) = range(0, 46 * AC_GROUP, AC_GROUP)
# the position iterations' packed rows (room for a chunk past the last unsolved copy)
_PW = AC_GROUP + AC_PGROUP
(_PM, _PI, _PH, _PC1X, _PC1Y, _PA1, _PC2X, _PC2Y, _PA2, _POK, _PNS) = range(0, 11 * _PW, _PW)


@njit(cache=True, inline="always", error_model="numpy")
def _integrate_position(cx, cy, a, vx, vy, w):  # noqa: ANN001, ANN202
    """``_solver.integrate_position`` for one body of one copy (its clamps as factors, 1 if off)."""
    tx, ty = AC_DT * vx, AC_DT * vy
    t2 = tx * tx + ty * ty
    ratio = MAX_TRANSLATION / math.sqrt(t2) if t2 > AC_TRANS2 else 1.0
    vx *= ratio
    vy *= ratio
    rot = AC_DT * w
    w *= MAX_ROTATION / abs(rot) if rot * rot > AC_ROT2 else 1.0
    return cx + AC_DT * vx, cy + AC_DT * vy, a + AC_DT * w, vx, vy, w


@njit(cache=True, inline="always", error_model="numpy")
def _tip_distance(ell, c2x, c2y, ca, sa):  # noqa: ANN001, ANN202
    """``AcrobotVectorEnv.tip_distance`` from link 2's centre and cos / sin of its angle."""
    h = 0.5 * ell
    ox, oy = c2x - h * sa, c2y + h * ca
    dx, dy = ox - ell * sa, oy - ell * ca - 2.0 * ell
    return math.sqrt(dx * dx + dy * dy)


@njit(cache=True, inline="always", error_model="numpy")
def _acrobot_velocities(w):  # noqa: ANN001, ANN202
    """``_velocity_phase`` and the position integration, for the group in ``w``."""
    # velocity integration, arms, K⁻¹, warm start, sweep 1
    for k in range(AC_GROUP):
        m, ii, h, motor = w[_M + k], w[_I + k], w[_H + k], w[_MOTOR + k]
        a1, v1x, v1y, w1 = w[_A1 + k], w[_V1X + k], w[_V1Y + k], w[_W1 + k]
        a2, v2x, v2y, w2 = w[_A2 + k], w[_V2X + k], w[_V2Y + k], w[_W2 + k]
        ex, ey, sx, sy = w[_EX + k], w[_EY + k], w[_SX + k], w[_SY + k]
        v2x += AC_DT * (0.0 + m * 0.0)
        v2y += AC_DT * (AC_GRAVITY + m * 0.0)
        v1x += AC_DT * (0.0 + m * 0.0)
        v1y += AC_DT * (AC_GRAVITY + m * 0.0)
        s1, co1 = _sincos(a1)
        s2, co2 = _sincos(a2)
        rax, ray = h * s1, -h * co1
        rbx, rby = -h * s2, h * co2
        r1x, r1y = -rax, -ray
        k11 = 2 * m + ii * (ray * ray + rby * rby)
        k12 = -ii * (ray * rax + rby * rbx)
        k22 = 2 * m + ii * (rax * rax + rbx * rbx)
        det = 1.0 / (k11 * k22 - k12 * k12)
        b11, b12, b22 = -det * k22, det * k12, -det * k11
        q11, q12, q22 = m + ii * r1y * r1y, -ii * r1y * r1x, m + ii * r1x * r1x
        dets = 1.0 / (q11 * q22 - q12 * q12)
        d11, d12, d22 = -dets * q22, dets * q12, -dets * q11
        v1x -= m * ex
        v1y -= m * ey
        w1 -= ii * (rax * ey - ray * ex) + ii * motor
        v2x += m * ex
        v2y += m * ey
        w2 += ii * (rbx * ey - rby * ex) + ii * motor
        v1x += m * sx
        v1y += m * sy
        w1 += ii * (r1x * sy - r1y * sx)
        cdx = v2x - w2 * rby - v1x + w1 * ray
        cdy = v2y + w2 * rbx - v1y - w1 * rax
        lx, ly = b11 * cdx + b12 * cdy, b12 * cdx + b22 * cdy
        ex += lx
        ey += ly
        v1x -= m * lx
        v1y -= m * ly
        w1 -= ii * (rax * ly - ray * lx)
        v2x += m * lx
        v2y += m * ly
        w2 += ii * (rbx * ly - rby * lx)
        px, py = v1x - w1 * r1y, v1y + w1 * r1x
        tx, ty = d11 * px + d12 * py, d12 * px + d22 * py
        sx += tx
        sy += ty
        w1 += ii * (r1x * ty - r1y * tx)
        p11, p12 = -m - ii * ray * r1y, ii * rax * r1y
        p21, p22 = ii * ray * r1x, -m - ii * rax * r1x
        g11, g12 = d11 * p11 + d12 * p21, d11 * p12 + d12 * p22
        g21, g22 = d12 * p11 + d22 * p21, d12 * p12 + d22 * p22
        w[_B11 + k], w[_B12 + k], w[_B22 + k] = b11, b12, b22
        w[_CC1 + k] = ii * ray + ii * (r1x * g21 - r1y * g11)
        w[_CC2 + k] = -ii * rax + ii * (r1x * g22 - r1y * g12)
        w[_EAX + k], w[_EAY + k] = 2.0 * rax, 2.0 * ray
        w[_F1 + k], w[_F2 + k] = ii * rbx, ii * rby
        w[_RBX + k], w[_RBY + k] = rbx, rby
        w[_G11 + k], w[_G12 + k], w[_G21 + k], w[_G22 + k] = g11, g12, g21, g22
        w[_R1X + k], w[_R1Y + k] = r1x, r1y
        w[_W1 + k], w[_V2X + k], w[_V2Y + k], w[_W2 + k] = w1, v2x, v2y, w2
        w[_LSX + k], w[_LSY + k] = 0.0, 0.0
        w[_EX + k], w[_EY + k], w[_SX + k], w[_SY + k] = ex, ey, sx, sy
    # sweeps 2..20, a sweep of the whole group at a time
    for _ in range(AC_VEL_ITERS - 1):
        for k in range(AC_GROUP):
            w1, v2x, v2y, w2 = w[_W1 + k], w[_V2X + k], w[_V2Y + k], w[_W2 + k]
            cdx = v2x - w2 * w[_RBY + k] + w1 * w[_EAY + k]
            cdy = v2y + w2 * w[_RBX + k] - w1 * w[_EAX + k]
            lx = w[_B11 + k] * cdx + w[_B12 + k] * cdy
            ly = w[_B12 + k] * cdx + w[_B22 + k] * cdy
            w[_W1 + k] = w1 + (w[_CC1 + k] * lx + w[_CC2 + k] * ly)
            w[_V2X + k] = v2x + w[_M + k] * lx
            w[_V2Y + k] = v2y + w[_M + k] * ly
            w[_W2 + k] = w2 + (w[_F1 + k] * ly - w[_F2 + k] * lx)
            w[_LSX + k] += lx
            w[_LSY + k] += ly
    # accumulated impulses, link 1's velocity, positions
    for k in range(AC_GROUP):
        lsx, lsy = w[_LSX + k], w[_LSY + k]
        w[_EX + k] += lsx
        w[_EY + k] += lsy
        w[_SX + k] += w[_G11 + k] * lsx + w[_G12 + k] * lsy
        w[_SY + k] += w[_G21 + k] * lsx + w[_G22 + k] * lsy
        w1, v2x, v2y, w2 = w[_W1 + k], w[_V2X + k], w[_V2Y + k], w[_W2 + k]
        v1x = w1 * w[_R1Y + k]
        v1y = -w1 * w[_R1X + k]
        c2x, c2y, a2, v2x, v2y, w2 = _integrate_position(w[_C2X + k], w[_C2Y + k], w[_A2 + k],
                                                         v2x, v2y, w2)
        c1x, c1y, a1, v1x, v1y, w1 = _integrate_position(w[_C1X + k], w[_C1Y + k], w[_A1 + k],
                                                         v1x, v1y, w1)
        w[_C1X + k], w[_C1Y + k], w[_A1 + k], w[_V1X + k], w[_V1Y + k], w[_W1 + k] = (
            c1x, c1y, a1, v1x, v1y, w1)
        w[_C2X + k], w[_C2Y + k], w[_A2 + k], w[_V2X + k], w[_V2Y + k], w[_W2 + k] = (
            c2x, c2y, a2, v2x, v2y, w2)


@njit(cache=True, inline="always", error_model="numpy")
def _position_iteration(m, ii, h, c1x, c1y, a1, c2x, c2y, a2):  # noqa: ANN001, ANN202
    """One pass of ``_position_phase``'s loop for one copy: the corrected bodies, and solved?"""
    s1, co1 = _sincos(a1)
    s2, co2 = _sincos(a2)
    rax, ray = h * s1, -h * co1
    rbx, rby = -h * s2, h * co2
    cx = c2x + rbx - c1x - rax
    cy = c2y + rby - c1y - ray
    ok = cx * cx + cy * cy <= SLOP2
    k11 = 2 * m + ii * (ray * ray + rby * rby)
    k12 = -ii * (rax * ray + rbx * rby)
    k22 = 2 * m + ii * (rax * rax + rbx * rbx)
    det = 1.0 / (k11 * k22 - k12 * k12)
    ix = det * (k12 * cy - k22 * cx)
    iy = det * (k12 * cx - k11 * cy)
    c1x -= m * ix
    c1y -= m * iy
    a1 -= ii * (rax * iy - ray * ix)
    c2x += m * ix
    c2y += m * iy
    a2 += ii * (rbx * iy - rby * ix)
    s1, co1 = _sincos(a1)
    r1x, r1y = -h * s1, h * co1
    cx = c1x + r1x
    cy = c1y + r1y
    ok = ok & (cx * cx + cy * cy <= SLOP2)
    k11 = m + ii * r1y * r1y
    k12 = -ii * r1x * r1y
    k22 = m + ii * r1x * r1x
    det = 1.0 / (k11 * k22 - k12 * k12)
    ix = det * (k12 * cy - k22 * cx)
    iy = det * (k12 * cx - k11 * cy)
    c1x += m * ix
    c1y += m * iy
    a1 += ii * (r1x * iy - r1y * ix)
    return c1x, c1y, a1, c2x, c2y, a2, ok


@njit(cache=True, inline="always", error_model="numpy")
def _acrobot_positions(w, pw, q):  # noqa: ANN001, ANN202
    """``_position_phase`` for the group: each copy until its first solved iteration.

    The unsolved copies (at first all) sit packed in the rows of ``pw`` (their columns in ``q``);
    an iteration runs over them in chunks of AC_PGROUP (lanes past the last one compute on stale
    values and are dropped), then writes them back and packs the still unsolved ones.
    """
    for k in range(AC_GROUP):  # all copies start unsolved
        q[k] = k
        pw[_PM + k], pw[_PI + k], pw[_PH + k] = w[_M + k], w[_I + k], w[_H + k]
        pw[_PC1X + k], pw[_PC1Y + k], pw[_PA1 + k] = w[_C1X + k], w[_C1Y + k], w[_A1 + k]
        pw[_PC2X + k], pw[_PC2Y + k], pw[_PA2 + k] = w[_C2X + k], w[_C2Y + k], w[_A2 + k]
    na = AC_GROUP
    for _ in range(AC_POS_ITERS):
        if na == 0:
            break
        for c0 in range(0, na, AC_PGROUP):
            for k in range(c0, c0 + AC_PGROUP):
                c1x, c1y, a1, c2x, c2y, a2, ok = _position_iteration(
                    pw[_PM + k], pw[_PI + k], pw[_PH + k], pw[_PC1X + k], pw[_PC1Y + k],
                    pw[_PA1 + k], pw[_PC2X + k], pw[_PC2Y + k], pw[_PA2 + k])
                pw[_PC1X + k], pw[_PC1Y + k], pw[_PA1 + k] = c1x, c1y, a1
                pw[_PC2X + k], pw[_PC2Y + k], pw[_PA2 + k] = c2x, c2y, a2
                pw[_POK + k] = 1.0 if ok else 0.0
        nn = 0
        for j in range(na):  # back to the columns; repack the unsolved
            k = q[j]
            w[_C1X + k], w[_C1Y + k], w[_A1 + k] = pw[_PC1X + j], pw[_PC1Y + j], pw[_PA1 + j]
            w[_C2X + k], w[_C2Y + k], w[_A2 + k] = pw[_PC2X + j], pw[_PC2Y + j], pw[_PA2 + j]
            q[nn] = k
            pw[_PM + nn], pw[_PI + nn], pw[_PH + nn] = pw[_PM + j], pw[_PI + j], pw[_PH + j]
            pw[_PC1X + nn], pw[_PC1Y + nn], pw[_PA1 + nn] = w[_C1X + k], w[_C1Y + k], w[_A1 + k]
            pw[_PC2X + nn], pw[_PC2Y + nn], pw[_PA2 + nn] = w[_C2X + k], w[_C2Y + k], w[_A2 + k]
            nn += 0 if pw[_POK + j] == 1.0 else 1
        na = nn


@njit(cache=True, inline="always", error_model="numpy")
def _acrobot_group(s, ex_, ey_, sx_, sy_, u, i0, i1, w, pw, q):  # noqa: ANN001, ANN202
    """``AcrobotVectorEnv._physics`` (both Box2D steps) for copies ``i0 .. i1 - 1``, then the
    reward and sin / cos of both angles (rows _REW, _S1 .. _CO2 of ``w``)."""
    nb = i1 - i0
    for r in range(13):  # rows of s and w in the same order: ℓ, then the bodies
        for k in range(nb):
            w[r * AC_GROUP + k] = s[r, i0 + k]
    for k in range(nb):
        i = i0 + k
        w[_EX + k], w[_EY + k], w[_SX + k], w[_SY + k] = ex_[i], ey_[i], sx_[i], sy_[i]
        w[_MOTOR + k] = AC_DT * u[i]
    for r in range(0, _SY + AC_GROUP, AC_GROUP):
        for k in range(nb, AC_GROUP):
            w[r + k] = w[r]
    for k in range(AC_GROUP):
        ell = w[_ELL + k]
        w[_M + k] = 1.0 / (AC_DENSITY * AC_WIDTH * ell)
        w[_I + k] = 1.0 / (AC_DENSITY * AC_WIDTH * ell * (ell * ell + AC_WIDTH * AC_WIDTH) / 12.0)
        w[_H + k] = 0.5 * ell
    for _sub in range(AC_FRAME_SKIP):
        _acrobot_velocities(w)
        _acrobot_positions(w, pw, q)
    for k in range(AC_GROUP):
        s1, co1 = _sincos(w[_A1 + k])
        s2, co2 = _sincos(w[_A2 + k])
        w[_REW + k] = -_tip_distance(w[_ELL + k], w[_C2X + k], w[_C2Y + k], co2, s2)
        w[_S1 + k], w[_CO1 + k], w[_S2 + k], w[_CO2 + k] = s1, co1, s2, co2
    for r in range(1, 13):
        for k in range(nb):
            s[r, i0 + k] = w[r * AC_GROUP + k]
    for k in range(nb):
        i = i0 + k
        ex_[i], ey_[i], sx_[i], sy_[i] = w[_EX + k], w[_EY + k], w[_SX + k], w[_SY + k]


@njit(cache=True, error_model="numpy")
def acrobot_physics(s, ex, ey, sx, sy, u, rew):  # noqa: ANN001, ANN201
    """``_physics(u)`` for all copies (u already clipped): state and warm starts in place."""
    n = s.shape[1]
    w = np.empty(_NS)
    pw, q = np.zeros(_PNS), np.empty(AC_GROUP, np.int64)
    for i0 in range(0, n, AC_GROUP):
        i1 = min(i0 + AC_GROUP, n)
        _acrobot_group(s, ex, ey, sx, sy, u, i0, i1, w, pw, q)
        for k in range(i1 - i0):
            rew[i0 + k] = w[_REW + k]


@njit(cache=True, error_model="numpy")
def acrobot_obs(s, out):  # noqa: ANN001, ANN201
    """``AcrobotVectorEnv._full_obs`` (float64) of the states ``s`` (S, k) into ``out`` (k, 6)."""
    for i in range(s.shape[1]):
        s1, co1 = _sincos(s[3, i])
        s2, co2 = _sincos(s[9, i])
        out[i, 0], out[i, 1], out[i, 2] = s1, co1, s[6, i]
        out[i, 3], out[i, 4], out[i, 5] = s2, co2, s[12, i]


# the acrobot's observation from the rows of ``w``: (sin θ₁, cos θ₁, θ̇₁, sin θ₂, cos θ₂, θ̇₂)
_AC_OBS = (_S1, _CO1, _W1, _S2, _CO2, _W2)


@njit(cache=True, error_model="numpy")
def acrobot_step(s, ex, ey, sx, sy, actions, high, obs_idx, steps, max_steps,  # noqa: ANN001, ANN201
                 rew, term, trunc, obs):
    """Clip, step, reward, count, observe (float32) every copy; returns how many finished."""
    n = s.shape[1]
    w = np.empty(_NS)
    pw, q = np.zeros(_PNS), np.empty(AC_GROUP, np.int64)
    u = np.empty(n)
    rows = np.empty(obs_idx.shape[0], np.int64)
    for j in range(obs_idx.shape[0]):
        rows[j] = _AC_OBS[obs_idx[j]]
    ndone = 0
    for i0 in range(0, n, AC_GROUP):
        i1 = min(i0 + AC_GROUP, n)
        for i in range(i0, i1):
            u[i] = _clip(actions[i], high)
        _acrobot_group(s, ex, ey, sx, sy, u, i0, i1, w, pw, q)
        for k in range(i1 - i0):
            i = i0 + k
            rew[i] = w[_REW + k]
            term[i] = False
            steps[i] += 1
            trunc[i] = max_steps >= 0 and steps[i] >= max_steps
            for j in range(rows.shape[0]):
                obs[i, j] = np.float32(w[rows[j] + k])
            if trunc[i]:
                ndone += 1
    return ndone
