"""Numba kernels for the EWA projection of 3D Gaussians (forward and explicit backward).

Same maths as gsplat 1.5.3's ``projection_ewa_3dgs_fused`` CUDA kernels (pinhole camera): world ->
camera with a camera-from-world 4x4, covariance ``R S S^T R^T`` from a wxyz quaternion (normalised
here) and linear scales, Jacobian with the 1.3x-field-of-view clamp, ``eps2d`` blur, opacity-aware
radius ``ceil(min(3.33, sqrt(2 ln(255 o))) * sqrt(diag(cov2d)))`` and off-image culling.

Every kernel is written for float32 and float64 alike (numba compiles one version per dtype).
Parallel loops run over Gaussians; each one writes only its own slots, so results are
deterministic and the camera-pose gradient is reduced afterwards in a fixed order.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

_JIT = dict(cache=True, error_model="numpy")
ALPHA_THRESHOLD = 1.0 / 255.0


@nb.njit(**_JIT)
def _quat_rot(qw, qx, qy, qz):
    """Row-major rotation matrix entries of a (not necessarily unit) wxyz quaternion."""
    inv = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    w, x, y, z = qw * inv, qx * inv, qy * inv, qz * inv
    return (
        1.0 - 2.0 * (y * y + z * z),
        2.0 * (x * y - w * z),
        2.0 * (x * z + w * y),
        2.0 * (x * y + w * z),
        1.0 - 2.0 * (x * x + z * z),
        2.0 * (y * z - w * x),
        2.0 * (x * z - w * y),
        2.0 * (y * z + w * x),
        1.0 - 2.0 * (x * x + y * y),
    )


@nb.njit(**_JIT)
def _fov_limits(K, width, height):
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    tan_fovx = 0.5 * width / fx
    tan_fovy = 0.5 * height / fy
    return (
        (width - cx) / fx + 0.3 * tan_fovx,
        cx / fx + 0.3 * tan_fovx,
        (height - cy) / fy + 0.3 * tan_fovy,
        cy / fy + 0.3 * tan_fovy,
    )


CHUNK = 256  # Gaussians per parallel chunk (the backward keeps one camera-pose gradient row per chunk)


@nb.njit(parallel=True, **_JIT)
def project_fwd(
    means,
    quats,
    scales,
    opacities,
    viewmats,
    Ks,
    width,
    height,
    eps2d,
    near,
    far,
    radius_clip,
    antialiased,
    radii,
    means2d,
    depths,
    conics,
    comps,
):
    """Project N Gaussians into C cameras. Outputs are [C, N, ...] arrays, every entry written
    (they may come uninitialised). Invisible entries get radii 0 and zero means2d / conics / comps. All per-Gaussian intermediates are
    scalar locals (same operation order as the array formulation: strict IEEE, no fastmath).
    """
    C = viewmats.shape[0]
    N = means.shape[0]
    ft = means.dtype.type  # intermediates rounded to the working dtype, as 3x3 scratch arrays would be
    for ch in nb.prange((N + CHUNK - 1) // CHUNK):
        for n in range(ch * CHUNK, min(N, (ch + 1) * CHUNK)):
            R = _quat_rot(quats[n, 0], quats[n, 1], quats[n, 2], quats[n, 3])
            r00, r01, r02 = ft(R[0]), ft(R[1]), ft(R[2])
            r10, r11, r12 = ft(R[3]), ft(R[4]), ft(R[5])
            r20, r21, r22 = ft(R[6]), ft(R[7]), ft(R[8])
            s0, s1, s2 = scales[n, 0], scales[n, 1], scales[n, 2]
            m00, m01, m02 = ft(r00 * s0), ft(r01 * s1), ft(r02 * s2)
            m10, m11, m12 = ft(r10 * s0), ft(r11 * s1), ft(r12 * s2)
            m20, m21, m22 = ft(r20 * s0), ft(r21 * s1), ft(r22 * s2)
            c00 = ft(m00 * m00 + m01 * m01 + m02 * m02)
            c01 = ft(m00 * m10 + m01 * m11 + m02 * m12)
            c02 = ft(m00 * m20 + m01 * m21 + m02 * m22)
            c11 = ft(m10 * m10 + m11 * m11 + m12 * m12)
            c12 = ft(m10 * m20 + m11 * m21 + m12 * m22)
            c22 = ft(m20 * m20 + m21 * m21 + m22 * m22)
            mx0, mx1, mx2 = means[n, 0], means[n, 1], means[n, 2]
            opn = opacities[n]
            for c in range(C):
                V = viewmats[c]
                radii[c, n, 0] = 0
                radii[c, n, 1] = 0
                means2d[c, n, 0] = 0.0
                means2d[c, n, 1] = 0.0
                conics[c, n, 0] = 0.0
                conics[c, n, 1] = 0.0
                conics[c, n, 2] = 0.0
                comps[c, n] = 0.0
                w00, w01, w02 = V[0, 0], V[0, 1], V[0, 2]
                w10, w11, w12 = V[1, 0], V[1, 1], V[1, 2]
                w20, w21, w22 = V[2, 0], V[2, 1], V[2, 2]
                px = w00 * mx0 + w01 * mx1 + w02 * mx2 + V[0, 3]
                py = w10 * mx0 + w11 * mx1 + w12 * mx2 + V[1, 3]
                pz = w20 * mx0 + w21 * mx1 + w22 * mx2 + V[2, 3]
                depths[c, n] = pz
                if pz < near or pz > far:
                    continue
                # camera-space covariance W cov W^T (W = rotation block of the viewmat)
                a00 = ft(w00 * c00 + w01 * c01 + w02 * c02)
                a01 = ft(w00 * c01 + w01 * c11 + w02 * c12)
                a02 = ft(w00 * c02 + w01 * c12 + w02 * c22)
                a10 = ft(w10 * c00 + w11 * c01 + w12 * c02)
                a11 = ft(w10 * c01 + w11 * c11 + w12 * c12)
                a12 = ft(w10 * c02 + w11 * c12 + w12 * c22)
                a20 = ft(w20 * c00 + w21 * c01 + w22 * c02)
                a21 = ft(w20 * c01 + w21 * c11 + w22 * c12)
                a22 = ft(w20 * c02 + w21 * c12 + w22 * c22)
                q0 = ft(a00 * w00 + a01 * w01 + a02 * w02)
                q1 = ft(a00 * w10 + a01 * w11 + a02 * w12)
                q2 = ft(a00 * w20 + a01 * w21 + a02 * w22)
                q4 = ft(a10 * w10 + a11 * w11 + a12 * w12)
                q5 = ft(a10 * w20 + a11 * w21 + a12 * w22)
                q6 = ft(a20 * w00 + a21 * w01 + a22 * w02)
                q7 = ft(a20 * w10 + a21 * w11 + a22 * w12)
                q8 = ft(a20 * w20 + a21 * w21 + a22 * w22)
                K = Ks[c]
                fx, fy = K[0, 0], K[1, 1]
                lxp, lxn, lyp, lyn = _fov_limits(K, width, height)
                rz = 1.0 / pz
                tx = pz * min(lxp, max(-lxn, px * rz))
                ty = pz * min(lyp, max(-lyn, py * rz))
                j00, j02 = fx * rz, -fx * tx * rz * rz
                j11, j12 = fy * rz, -fy * ty * rz * rz
                # cov2d = J cc J^T with J = [[j00, 0, j02], [0, j11, j12]]
                a0 = j00 * q0 + j02 * q6
                a1 = j00 * q1 + j02 * q7
                a2 = j00 * q2 + j02 * q8
                b1 = j11 * q4 + j12 * q7
                b2 = j11 * q5 + j12 * q8
                s00 = a0 * j00 + a2 * j02
                s01 = a1 * j11 + a2 * j12
                s11 = b1 * j11 + b2 * j12
                det_orig = s00 * s11 - s01 * s01
                s00 += eps2d
                s11 += eps2d
                det = s00 * s11 - s01 * s01
                if det <= 0.0:
                    continue
                comp = math.sqrt(max(0.0, det_orig / det))
                opac = opn
                if antialiased:
                    opac = opac * comp
                if opac < ALPHA_THRESHOLD:
                    continue
                extend = min(3.33, math.sqrt(2.0 * math.log(opac / ALPHA_THRESHOLD)))
                rx = math.ceil(extend * math.sqrt(s00))
                ry = math.ceil(extend * math.sqrt(s11))
                if rx <= radius_clip and ry <= radius_clip:
                    continue
                mx = fx * px * rz + K[0, 2]
                my = fy * py * rz + K[1, 2]
                if mx + rx <= 0 or mx - rx >= width or my + ry <= 0 or my - ry >= height:
                    continue
                radii[c, n, 0] = np.int32(rx)
                radii[c, n, 1] = np.int32(ry)
                means2d[c, n, 0] = mx
                means2d[c, n, 1] = my
                conics[c, n, 0] = s11 / det
                conics[c, n, 1] = -s01 / det
                conics[c, n, 2] = s00 / det
                comps[c, n] = comp


# The backward only produces gradients, so it may reassociate and contract (no nnan/ninf: its
# branches keep IEEE comparisons); the forward stays strict, its radii are integer-rounded.
_FM = {"reassoc", "contract", "nsz", "arcp"}


@nb.njit(parallel=True, fastmath=_FM, **_JIT)
def project_bwd(
    means,
    quats,
    scales,
    viewmats,
    Ks,
    width,
    height,
    eps2d,
    radii,
    conics,
    comps,
    v_means2d,
    v_depths,
    v_conics,
    v_comps,
    has_comp,
    v_means,
    v_quats,
    v_scales,
    v_view_parts,
):
    """Backward of :func:`project_fwd` for the visible (radii > 0) entries.

    ``v_means`` [N,3], ``v_quats`` [N,4], ``v_scales`` [N,3] are written (summed over cameras);
    ``v_view_parts`` [n_chunks, C, 12] (float64) receives each chunk of ``CHUNK`` Gaussians'
    contribution to d/d viewmat[c, :3, :4] (row-major), summed afterwards in a fixed order by
    :func:`reduce_view_grads`.

    Everything per Gaussian lives in scalar locals. The world covariance ``cov``, the camera
    covariance ``cc``, the 2D-covariance gradient ``VS`` (``P G P`` with symmetric ``P``, ``G``) and
    hence ``v_cc`` and ``v_cov`` are symmetric, so only their upper triangles are formed and
    ``v_J = 2 VS J cc``, ``v_W = 2 v_cc W cov``, ``v_M = 2 v_cov M``.
    """
    C = viewmats.shape[0]
    N = means.shape[0]
    for ch in nb.prange((N + CHUNK - 1) // CHUNK):
        for c in range(C):
            for k in range(12):
                v_view_parts[ch, c, k] = 0.0
        for n in range(ch * CHUNK, min(N, (ch + 1) * CHUNK)):
            qw, qx, qy, qz = quats[n, 0], quats[n, 1], quats[n, 2], quats[n, 3]
            inv = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
            w, x, y, z = qw * inv, qx * inv, qy * inv, qz * inv
            r00 = 1.0 - 2.0 * (y * y + z * z)
            r01 = 2.0 * (x * y - w * z)
            r02 = 2.0 * (x * z + w * y)
            r10 = 2.0 * (x * y + w * z)
            r11 = 1.0 - 2.0 * (x * x + z * z)
            r12 = 2.0 * (y * z - w * x)
            r20 = 2.0 * (x * z - w * y)
            r21 = 2.0 * (y * z + w * x)
            r22 = 1.0 - 2.0 * (x * x + y * y)
            s0, s1, s2 = scales[n, 0], scales[n, 1], scales[n, 2]
            m00, m01, m02 = r00 * s0, r01 * s1, r02 * s2
            m10, m11, m12 = r10 * s0, r11 * s1, r12 * s2
            m20, m21, m22 = r20 * s0, r21 * s1, r22 * s2
            c00 = m00 * m00 + m01 * m01 + m02 * m02
            c01 = m00 * m10 + m01 * m11 + m02 * m12
            c02 = m00 * m20 + m01 * m21 + m02 * m22
            c11 = m10 * m10 + m11 * m11 + m12 * m12
            c12 = m10 * m20 + m11 * m21 + m12 * m22
            c22 = m20 * m20 + m21 * m21 + m22 * m22
            mx0, mx1, mx2 = means[n, 0], means[n, 1], means[n, 2]
            # d/d world covariance (upper triangle), summed over cameras
            g00 = 0.0
            g01 = 0.0
            g02 = 0.0
            g11 = 0.0
            g12 = 0.0
            g22 = 0.0
            vm0 = 0.0
            vm1 = 0.0
            vm2 = 0.0
            for c in range(C):
                if radii[c, n, 0] <= 0 or radii[c, n, 1] <= 0:
                    continue
                V = viewmats[c]
                w00, w01, w02 = V[0, 0], V[0, 1], V[0, 2]
                w10, w11, w12 = V[1, 0], V[1, 1], V[1, 2]
                w20, w21, w22 = V[2, 0], V[2, 1], V[2, 2]
                px = w00 * mx0 + w01 * mx1 + w02 * mx2 + V[0, 3]
                py = w10 * mx0 + w11 * mx1 + w12 * mx2 + V[1, 3]
                pz = w20 * mx0 + w21 * mx1 + w22 * mx2 + V[2, 3]
                # A = W cov
                a00 = w00 * c00 + w01 * c01 + w02 * c02
                a01 = w00 * c01 + w01 * c11 + w02 * c12
                a02 = w00 * c02 + w01 * c12 + w02 * c22
                a10 = w10 * c00 + w11 * c01 + w12 * c02
                a11 = w10 * c01 + w11 * c11 + w12 * c12
                a12 = w10 * c02 + w11 * c12 + w12 * c22
                a20 = w20 * c00 + w21 * c01 + w22 * c02
                a21 = w20 * c01 + w21 * c11 + w22 * c12
                a22 = w20 * c02 + w21 * c12 + w22 * c22
                # cc = A W^T (symmetric)
                q00 = a00 * w00 + a01 * w01 + a02 * w02
                q01 = a00 * w10 + a01 * w11 + a02 * w12
                q02 = a00 * w20 + a01 * w21 + a02 * w22
                q11 = a10 * w10 + a11 * w11 + a12 * w12
                q12 = a10 * w20 + a11 * w21 + a12 * w22
                q22 = a20 * w20 + a21 * w21 + a22 * w22
                K = Ks[c]
                fx, fy = K[0, 0], K[1, 1]
                lxp, lxn, lyp, lyn = _fov_limits(K, width, height)
                rz = 1.0 / pz
                rz2 = rz * rz
                rz3 = rz2 * rz
                ux = px * rz
                uy = py * rz
                tx = pz * min(lxp, max(-lxn, ux))
                ty = pz * min(lyp, max(-lyn, uy))
                j00, j02 = fx * rz, -fx * tx * rz2
                j11, j12 = fy * rz, -fy * ty * rz2
                # conic = inverse(cov2d_blur): d cov = -conic * d conic_sym * conic
                ca, cb, cd = conics[c, n, 0], conics[c, n, 1], conics[c, n, 2]
                h00, h01, h11 = v_conics[c, n, 0], 0.5 * v_conics[c, n, 1], v_conics[c, n, 2]
                pg00 = ca * h00 + cb * h01
                pg01 = ca * h01 + cb * h11
                pg10 = cb * h00 + cd * h01
                pg11 = cb * h01 + cd * h11
                vs00 = -(pg00 * ca + pg01 * cb)
                vs01 = -(pg00 * cb + pg01 * cd)
                vs11 = -(pg10 * cb + pg11 * cd)
                if has_comp:
                    comp = comps[c, n]
                    if comp > 0.0:
                        det_conic = ca * cd - cb * cb
                        f = v_comps[c, n] * 0.5 / comp
                        om = 1.0 - comp * comp
                        vs00 += f * (om * ca - eps2d * det_conic)
                        vs01 += f * (om * cb)
                        vs11 += f * (om * cd - eps2d * det_conic)
                # T = VS J with J = [[j00, 0, j02], [0, j11, j12]]
                t00 = vs00 * j00
                t01 = vs01 * j11
                t02 = vs00 * j02 + vs01 * j12
                t10 = vs01 * j00
                t11 = vs11 * j11
                t12 = vs01 * j02 + vs11 * j12
                # v_cc = J^T T (symmetric)
                e00 = j00 * t00
                e01 = j00 * t01
                e02 = j00 * t02
                e11 = j11 * t11
                e12 = j11 * t12
                e22 = j02 * t02 + j12 * t12
                # v_J = 2 T cc (only the entries where J is not structurally zero)
                vj00 = 2.0 * (t00 * q00 + t01 * q01 + t02 * q02)
                vj02 = 2.0 * (t00 * q02 + t01 * q12 + t02 * q22)
                vj11 = 2.0 * (t10 * q01 + t11 * q11 + t12 * q12)
                vj12 = 2.0 * (t10 * q02 + t11 * q12 + t12 * q22)
                # mean2d = (fx x/z + cx, fy y/z + cy), depth = z
                vx2 = v_means2d[c, n, 0]
                vy2 = v_means2d[c, n, 1]
                vpx = fx * rz * vx2
                vpy = fy * rz * vy2
                vpz = -(fx * px * vx2 + fy * py * vy2) * rz2 + v_depths[c, n]
                # Jacobian entries through the clamped tx, ty
                if ux <= lxp and ux >= -lxn:
                    vpx += -fx * rz2 * vj02
                else:
                    vpz += -fx * rz3 * vj02 * tx
                if uy <= lyp and uy >= -lyn:
                    vpy += -fy * rz2 * vj12
                else:
                    vpz += -fy * rz3 * vj12 * ty
                vpz += -fx * rz2 * vj00 - fy * rz2 * vj11 + 2.0 * fx * tx * rz3 * vj02 + 2.0 * fy * ty * rz3 * vj12
                # v_cov += W^T v_cc W via D = v_cc W
                d00 = e00 * w00 + e01 * w10 + e02 * w20
                d01 = e00 * w01 + e01 * w11 + e02 * w21
                d02 = e00 * w02 + e01 * w12 + e02 * w22
                d10 = e01 * w00 + e11 * w10 + e12 * w20
                d11 = e01 * w01 + e11 * w11 + e12 * w21
                d12 = e01 * w02 + e11 * w12 + e12 * w22
                d20 = e02 * w00 + e12 * w10 + e22 * w20
                d21 = e02 * w01 + e12 * w11 + e22 * w21
                d22 = e02 * w02 + e12 * w12 + e22 * w22
                g00 += w00 * d00 + w10 * d10 + w20 * d20
                g01 += w00 * d01 + w10 * d11 + w20 * d21
                g02 += w00 * d02 + w10 * d12 + w20 * d22
                g11 += w01 * d01 + w11 * d11 + w21 * d21
                g12 += w01 * d02 + w11 * d12 + w21 * d22
                g22 += w02 * d02 + w12 * d12 + w22 * d22
                # v_W = 2 v_cc A, plus p = W m + t
                vp = v_view_parts[ch, c]
                vp[0] += 2.0 * (e00 * a00 + e01 * a10 + e02 * a20) + vpx * mx0
                vp[1] += 2.0 * (e00 * a01 + e01 * a11 + e02 * a21) + vpx * mx1
                vp[2] += 2.0 * (e00 * a02 + e01 * a12 + e02 * a22) + vpx * mx2
                vp[3] += vpx
                vp[4] += 2.0 * (e01 * a00 + e11 * a10 + e12 * a20) + vpy * mx0
                vp[5] += 2.0 * (e01 * a01 + e11 * a11 + e12 * a21) + vpy * mx1
                vp[6] += 2.0 * (e01 * a02 + e11 * a12 + e12 * a22) + vpy * mx2
                vp[7] += vpy
                vp[8] += 2.0 * (e02 * a00 + e12 * a10 + e22 * a20) + vpz * mx0
                vp[9] += 2.0 * (e02 * a01 + e12 * a11 + e22 * a21) + vpz * mx1
                vp[10] += 2.0 * (e02 * a02 + e12 * a12 + e22 * a22) + vpz * mx2
                vp[11] += vpz
                vm0 += w00 * vpx + w10 * vpy + w20 * vpz
                vm1 += w01 * vpx + w11 * vpy + w21 * vpz
                vm2 += w02 * vpx + w12 * vpy + w22 * vpz
            v_means[n, 0] = vm0
            v_means[n, 1] = vm1
            v_means[n, 2] = vm2
            # cov = M M^T with M = R diag(s): v_M = 2 v_cov M, v_R = v_M diag(s), v_s_j = sum_i v_M_ij R_ij
            u00 = 2.0 * (g00 * m00 + g01 * m10 + g02 * m20)
            u01 = 2.0 * (g00 * m01 + g01 * m11 + g02 * m21)
            u02 = 2.0 * (g00 * m02 + g01 * m12 + g02 * m22)
            u10 = 2.0 * (g01 * m00 + g11 * m10 + g12 * m20)
            u11 = 2.0 * (g01 * m01 + g11 * m11 + g12 * m21)
            u12 = 2.0 * (g01 * m02 + g11 * m12 + g12 * m22)
            u20 = 2.0 * (g02 * m00 + g12 * m10 + g22 * m20)
            u21 = 2.0 * (g02 * m01 + g12 * m11 + g22 * m21)
            u22 = 2.0 * (g02 * m02 + g12 * m12 + g22 * m22)
            v_scales[n, 0] = u00 * r00 + u10 * r10 + u20 * r20
            v_scales[n, 1] = u01 * r01 + u11 * r11 + u21 * r21
            v_scales[n, 2] = u02 * r02 + u12 * r12 + u22 * r22
            V0, V1, V2 = u00 * s0, u01 * s1, u02 * s2
            V3, V4, V5 = u10 * s0, u11 * s1, u12 * s2
            V6, V7, V8 = u20 * s0, u21 * s1, u22 * s2
            # rotation from the normalised quaternion, then through the normalisation
            dw = 2.0 * (-z * V1 + y * V2 + z * V3 - x * V5 - y * V6 + x * V7)
            dx = 2.0 * (y * V1 + z * V2 + y * V3 - 2.0 * x * V4 - w * V5 + z * V6 + w * V7 - 2.0 * x * V8)
            dy = 2.0 * (-2.0 * y * V0 + x * V1 + w * V2 + x * V3 + z * V5 - w * V6 + z * V7 - 2.0 * y * V8)
            dz = 2.0 * (-2.0 * z * V0 - w * V1 + x * V2 + w * V3 - 2.0 * z * V4 + y * V5 + x * V6 + y * V7)
            dot = dw * w + dx * x + dy * y + dz * z
            v_quats[n, 0] = (dw - dot * w) * inv
            v_quats[n, 1] = (dx - dot * x) * inv
            v_quats[n, 2] = (dy - dot * y) * inv
            v_quats[n, 3] = (dz - dot * z) * inv


@nb.njit(**_JIT)
def reduce_view_grads(v_view_parts, out):
    """Sum ``v_view_parts`` [n_chunks, C, 12] over chunks into ``out`` [C, 12], fixed order."""
    for c in range(v_view_parts.shape[1]):
        for k in range(12):
            acc = 0.0
            for ch in range(v_view_parts.shape[0]):
                acc += v_view_parts[ch, c, k]
            out[c, k] = acc
