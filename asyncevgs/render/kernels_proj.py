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
        1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y),
        2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x),
        2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y),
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


@nb.njit(**_JIT)
def _covar_world(q, s, R, M, cov):
    """Fill rotation R, M = R diag(s) and covariance M M^T (row-major 3x3 in 9-arrays)."""
    Rt = _quat_rot(q[0], q[1], q[2], q[3])
    for i in range(9):
        R[i] = Rt[i]
    for i in range(3):
        for j in range(3):
            M[i * 3 + j] = R[i * 3 + j] * s[j]
    for i in range(3):
        for j in range(3):
            cov[i * 3 + j] = M[i * 3] * M[j * 3] + M[i * 3 + 1] * M[j * 3 + 1] + M[i * 3 + 2] * M[j * 3 + 2]


CHUNK = 256  # Gaussians per parallel chunk: scratch arrays are allocated once per chunk


@nb.njit(parallel=True, **_JIT)
def project_fwd(means, quats, scales, opacities, viewmats, Ks, width, height, eps2d, near, far,
                radius_clip, antialiased, radii, means2d, depths, conics, comps, cov2ds):
    """Project N Gaussians into C cameras. Outputs are [C, N, ...] arrays filled in place.

    ``cov2ds`` [C, N, 3] receives the blurred 2D covariance (xx, xy, yy), which binning reuses.
    Invisible entries get radii 0 and zero means2d / conics.
    """
    C = viewmats.shape[0]
    N = means.shape[0]
    for ch in nb.prange((N + CHUNK - 1) // CHUNK):
        R = np.empty(9, dtype=means.dtype)
        Mw = np.empty(9, dtype=means.dtype)
        cov = np.empty(9, dtype=means.dtype)
        WC = np.empty(9, dtype=means.dtype)
        cc = np.empty(9, dtype=means.dtype)
        for n in range(ch * CHUNK, min(N, (ch + 1) * CHUNK)):
            _covar_world(quats[n], scales[n], R, Mw, cov)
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
                px = V[0, 0] * means[n, 0] + V[0, 1] * means[n, 1] + V[0, 2] * means[n, 2] + V[0, 3]
                py = V[1, 0] * means[n, 0] + V[1, 1] * means[n, 1] + V[1, 2] * means[n, 2] + V[1, 3]
                pz = V[2, 0] * means[n, 0] + V[2, 1] * means[n, 1] + V[2, 2] * means[n, 2] + V[2, 3]
                depths[c, n] = pz
                if pz < near or pz > far:
                    continue
                # camera-space covariance W cov W^T (W = rotation block of the viewmat)
                for i in range(3):
                    for j in range(3):
                        WC[i * 3 + j] = V[i, 0] * cov[j] + V[i, 1] * cov[3 + j] + V[i, 2] * cov[6 + j]
                for i in range(3):
                    for j in range(3):
                        cc[i * 3 + j] = WC[i * 3] * V[j, 0] + WC[i * 3 + 1] * V[j, 1] + WC[i * 3 + 2] * V[j, 2]
                K = Ks[c]
                fx, fy = K[0, 0], K[1, 1]
                lxp, lxn, lyp, lyn = _fov_limits(K, width, height)
                rz = 1.0 / pz
                tx = pz * min(lxp, max(-lxn, px * rz))
                ty = pz * min(lyp, max(-lyn, py * rz))
                j00, j02 = fx * rz, -fx * tx * rz * rz
                j11, j12 = fy * rz, -fy * ty * rz * rz
                # cov2d = J cc J^T with J = [[j00, 0, j02], [0, j11, j12]]
                a0 = j00 * cc[0] + j02 * cc[6]
                a1 = j00 * cc[1] + j02 * cc[7]
                a2 = j00 * cc[2] + j02 * cc[8]
                b1 = j11 * cc[4] + j12 * cc[7]
                b2 = j11 * cc[5] + j12 * cc[8]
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
                opac = opacities[n]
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
                cov2ds[c, n, 0] = s00
                cov2ds[c, n, 1] = s01
                cov2ds[c, n, 2] = s11


# The backward only produces gradients, so it may reassociate and contract (no nnan/ninf: its
# branches keep IEEE comparisons); the forward stays strict, its radii are integer-rounded.
_FM = {"reassoc", "contract", "nsz", "arcp"}


@nb.njit(parallel=True, fastmath=_FM, **_JIT)
def project_bwd(means, quats, scales, viewmats, Ks, width, height, eps2d, radii, conics, comps,
                v_means2d, v_depths, v_conics, v_comps, has_comp,
                v_means, v_quats, v_scales, v_view_parts):
    """Backward of :func:`project_fwd` for the visible (radii > 0) entries.

    ``v_means`` [N,3], ``v_quats`` [N,4], ``v_scales`` [N,3] are written (summed over cameras);
    ``v_view_parts`` [n_chunks, C, 12] (float64) receives each chunk of ``CHUNK`` Gaussians'
    contribution to d/d viewmat[c, :3, :4] (row-major), summed afterwards in a fixed order by
    :func:`reduce_view_grads`.
    """
    C = viewmats.shape[0]
    N = means.shape[0]
    for ch in nb.prange((N + CHUNK - 1) // CHUNK):
        R = np.empty(9, dtype=means.dtype)
        M = np.empty(9, dtype=means.dtype)
        cov = np.empty(9, dtype=means.dtype)
        vcov = np.empty(9, dtype=means.dtype)  # d/d world covariance, summed over cameras
        WC = np.empty(9, dtype=means.dtype)
        cc = np.empty(9, dtype=means.dtype)
        vcc = np.empty(9, dtype=means.dtype)
        vJ = np.empty(6, dtype=means.dtype)
        vR = np.empty(9, dtype=means.dtype)
        for c in range(C):
            for k in range(12):
                v_view_parts[ch, c, k] = 0.0
        for n in range(ch * CHUNK, min(N, (ch + 1) * CHUNK)):
            _covar_world(quats[n], scales[n], R, M, cov)
            for k in range(9):
                vcov[k] = 0.0
            vm0 = 0.0
            vm1 = 0.0
            vm2 = 0.0
            for c in range(C):
                if radii[c, n, 0] <= 0 or radii[c, n, 1] <= 0:
                    continue
                V = viewmats[c]
                px = V[0, 0] * means[n, 0] + V[0, 1] * means[n, 1] + V[0, 2] * means[n, 2] + V[0, 3]
                py = V[1, 0] * means[n, 0] + V[1, 1] * means[n, 1] + V[1, 2] * means[n, 2] + V[1, 3]
                pz = V[2, 0] * means[n, 0] + V[2, 1] * means[n, 1] + V[2, 2] * means[n, 2] + V[2, 3]
                for i in range(3):
                    for j in range(3):
                        WC[i * 3 + j] = V[i, 0] * cov[j] + V[i, 1] * cov[3 + j] + V[i, 2] * cov[6 + j]
                for i in range(3):
                    for j in range(3):
                        cc[i * 3 + j] = WC[i * 3] * V[j, 0] + WC[i * 3 + 1] * V[j, 1] + WC[i * 3 + 2] * V[j, 2]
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
                g00, g01, g11 = v_conics[c, n, 0], 0.5 * v_conics[c, n, 1], v_conics[c, n, 2]
                # P G P with P = [[ca, cb], [cb, cd]], G = [[g00, g01], [g01, g11]]
                pg00 = ca * g00 + cb * g01
                pg01 = ca * g01 + cb * g11
                pg10 = cb * g00 + cd * g01
                pg11 = cb * g01 + cd * g11
                vs00 = -(pg00 * ca + pg01 * cb)
                vs01 = -(pg00 * cb + pg01 * cd)
                vs10 = -(pg10 * ca + pg11 * cb)
                vs11 = -(pg10 * cb + pg11 * cd)
                if has_comp:
                    comp = comps[c, n]
                    if comp > 0.0:
                        det_conic = ca * cd - cb * cb
                        f = v_comps[c, n] * 0.5 / comp
                        om = 1.0 - comp * comp
                        vs00 += f * (om * ca - eps2d * det_conic)
                        vs01 += f * (om * cb)
                        vs10 += f * (om * cb)
                        vs11 += f * (om * cd - eps2d * det_conic)
                # cov2d = J cc J^T: v_cc = J^T VS J,  v_J = VS J cc^T + VS^T J cc
                J = (j00, 0.0, j02, 0.0, j11, j12)
                VS = (vs00, vs01, vs10, vs11)
                for i in range(3):
                    for j in range(3):
                        acc = 0.0
                        for a in range(2):
                            for b in range(2):
                                acc += J[a * 3 + i] * VS[a * 2 + b] * J[b * 3 + j]
                        vcc[i * 3 + j] = acc
                for k in range(6):
                    vJ[k] = 0.0
                for a in range(2):
                    for i in range(3):
                        acc = 0.0
                        for b in range(2):
                            for k in range(3):
                                jbk = J[b * 3 + k]
                                acc += VS[a * 2 + b] * jbk * cc[i * 3 + k] + VS[b * 2 + a] * jbk * cc[k * 3 + i]
                        vJ[a * 3 + i] = acc
                # mean2d = (fx x/z + cx, fy y/z + cy), depth = z
                vx2 = v_means2d[c, n, 0]
                vy2 = v_means2d[c, n, 1]
                vpx = fx * rz * vx2
                vpy = fy * rz * vy2
                vpz = -(fx * px * vx2 + fy * py * vy2) * rz2 + v_depths[c, n]
                # Jacobian entries through the clamped tx, ty
                if ux <= lxp and ux >= -lxn:
                    vpx += -fx * rz2 * vJ[2]
                else:
                    vpz += -fx * rz3 * vJ[2] * tx
                if uy <= lyp and uy >= -lyn:
                    vpy += -fy * rz2 * vJ[5]
                else:
                    vpz += -fy * rz3 * vJ[5] * ty
                vpz += -fx * rz2 * vJ[0] - fy * rz2 * vJ[4] + 2.0 * fx * tx * rz3 * vJ[2] + 2.0 * fy * ty * rz3 * vJ[5]
                # cc = W cov W^T: v_cov += W^T vcc W,  v_W = vcc W cov^T + vcc^T W cov
                for i in range(3):
                    for j in range(3):
                        acc = 0.0
                        for a in range(3):
                            for b in range(3):
                                acc += V[a, i] * vcc[a * 3 + b] * V[b, j]
                        vcov[i * 3 + j] += acc
                for i in range(3):
                    for j in range(3):
                        acc = 0.0
                        for k in range(3):
                            # (vcc W cov^T)_ij + (vcc^T W cov)_ij, with WC = W cov
                            wct = V[k, 0] * cov[j * 3] + V[k, 1] * cov[j * 3 + 1] + V[k, 2] * cov[j * 3 + 2]
                            acc += vcc[i * 3 + k] * wct + vcc[k * 3 + i] * WC[k * 3 + j]
                        v_view_parts[ch, c, i * 4 + j] += acc
                # p = W m + t
                vp = (vpx, vpy, vpz)
                for i in range(3):
                    v_view_parts[ch, c, i * 4 + 0] += vp[i] * means[n, 0]
                    v_view_parts[ch, c, i * 4 + 1] += vp[i] * means[n, 1]
                    v_view_parts[ch, c, i * 4 + 2] += vp[i] * means[n, 2]
                    v_view_parts[ch, c, i * 4 + 3] += vp[i]
                vm0 += V[0, 0] * vpx + V[1, 0] * vpy + V[2, 0] * vpz
                vm1 += V[0, 1] * vpx + V[1, 1] * vpy + V[2, 1] * vpz
                vm2 += V[0, 2] * vpx + V[1, 2] * vpy + V[2, 2] * vpz
            v_means[n, 0] = vm0
            v_means[n, 1] = vm1
            v_means[n, 2] = vm2
            # cov = M M^T with M = R diag(s): v_M = (vcov + vcov^T) M
            for j in range(3):
                vsj = 0.0
                for i in range(3):
                    vM = 0.0
                    for k in range(3):
                        vM += (vcov[i * 3 + k] + vcov[k * 3 + i]) * M[k * 3 + j]
                    vR[i * 3 + j] = vM * scales[n, j]
                    vsj += vM * R[i * 3 + j]
                v_scales[n, j] = vsj
            # rotation from the normalised quaternion, then through the normalisation
            qw, qx, qy, qz = quats[n, 0], quats[n, 1], quats[n, 2], quats[n, 3]
            inv = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
            w, x, y, z = qw * inv, qx * inv, qy * inv, qz * inv
            V0, V1, V2, V3, V4, V5, V6, V7, V8 = vR[0], vR[1], vR[2], vR[3], vR[4], vR[5], vR[6], vR[7], vR[8]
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
