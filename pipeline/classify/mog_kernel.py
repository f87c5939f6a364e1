"""The per-pixel MoG posterior [1]_ as one compiled pass (numba): every component, the exp and the class sums in cache.

NumPy's evaluation makes ~15 passes over (components x pixels) arrays of 10-30 MB (a GEMM of only d = 3 inner
products, the offset, square, sums, exp, log-sum-exp, posteriors): memory-bound. Here 256 pixels at a time stay in
L1 while every component's Mahalanobis term, one shared peak, the exp and the class sums are made, and the exp is
a polynomial LLVM vectorises (NumPy's float32 exp runs ~2 ns an element on these machines, this one ~0.5 ns). The
posteriors equal the NumPy path's within float32 rounding (a test checks both against float64); ``terrain bench``
shows the gain.

References
----------
.. [1] Halatci, L. (2006). Vision-based terrain classification and classifier fusion for planetary exploration rovers.
   S.M. thesis, Department of Mechanical Engineering, Massachusetts Institute of Technology. §2.2, Eq. 2 and 5.
"""

from __future__ import annotations

import threading
from typing import NamedTuple

import numba
import numpy as np

__all__ = ["ColourTable", "PatchPosteriors", "colour_patch_posteriors", "mixture_posteriors", "patch_posteriors"]

_BLOCK = 256  # pixels per pass: (components x 256) float32 buffers fit in L1
_LOG2E = np.float32(1.4426950408889634)
_LN2_HI = np.float32(0.693359375)  # ln 2 split in two (Cody-Waite) so r = v - q ln 2 keeps its low bits
_LN2_LO = np.float32(-2.12194440e-4)
_EXP_FLOOR = np.float32(-87.0)  # exp(-87) is still a normal float32; farther components count as 1.6e-38
_SQRT2 = np.float32(1.4142135623730951)


@numba.njit(cache=True, nogil=True, fastmath=True)
def _posteriors(x, factors, offsets, consts, owner, n_classes, out, total, peak_out):  # pragma: no cover - compiled
    n_pixels, d = x.shape
    m = consts.shape[0]
    xs = np.empty((d, _BLOCK), np.float32)
    comp = np.empty(m * _BLOCK, np.float32)
    scale = np.empty(m * _BLOCK, np.float32)
    scale_bits = scale.view(np.int32)  # 2^q written as the float's exponent bits
    acc = np.empty(_BLOCK, np.float32)
    t = np.empty(_BLOCK, np.float32)
    peak = np.empty(_BLOCK, np.float32)
    tot = np.empty(_BLOCK, np.float32)
    sums = np.empty((n_classes, _BLOCK), np.float32)
    for a in range(0, n_pixels, _BLOCK):
        n = min(_BLOCK, n_pixels - a)
        for i in range(n):
            for j in range(d):
                xs[j, i] = x[a + i, j]
        # ln alpha_k G_k = c_k - 1/2 |(y - mu_k) L_k|^2 of every component (Eq. 2)
        for k in range(m):
            acc[:n] = 0.0
            for j in range(d):
                t[:n] = -offsets[k, j]
                for ll in range(d):
                    f = factors[k, j, ll]
                    for i in range(n):
                        t[i] += f * xs[ll, i]
                for i in range(n):
                    acc[i] += t[i] * t[i]
            c = consts[k]
            for i in range(n):
                comp[k * _BLOCK + i] = c - np.float32(0.5) * acc[i]
        peak[:n] = comp[:n]
        for k in range(1, m):
            for i in range(n):
                peak[i] = max(peak[i], comp[k * _BLOCK + i])
        # exp(v), v <= 0: 2^q e^r with |r| <= ln2 / 2, e^r by its degree-7 Taylor/Cephes polynomial (1 ulp)
        for k in range(m):
            for i in range(n):
                v = max(comp[k * _BLOCK + i] - peak[i], _EXP_FLOOR)
                q = np.floor(v * _LOG2E + np.float32(0.5))
                r = v - q * _LN2_HI - q * _LN2_LO
                p = np.float32(1.9875691500e-4)
                p = p * r + np.float32(1.3981999507e-3)
                p = p * r + np.float32(8.3334519073e-3)
                p = p * r + np.float32(4.1665795894e-2)
                p = p * r + np.float32(1.6666665459e-1)
                p = p * r + np.float32(5.0000001201e-1)
                comp[k * _BLOCK + i] = p * r * r + r + np.float32(1.0)
                scale_bits[k * _BLOCK + i] = (np.int32(q) + np.int32(127)) << 23
        sums[:, :n] = 0.0
        for k in range(m):
            o = owner[k]
            for i in range(n):
                sums[o, i] += comp[k * _BLOCK + i] * scale[k * _BLOCK + i]
        tot[:n] = 0.0
        for c in range(n_classes):
            for i in range(n):
                tot[i] += sums[c, i]
        for i in range(n):
            for c in range(n_classes):
                out[a + i, c] = sums[c, i] / tot[i]
            total[a + i] = tot[i]
            peak_out[a + i] = peak[i]


def mixture_posteriors(
    x: np.ndarray, factors: np.ndarray, offsets: np.ndarray, consts: np.ndarray, owner: np.ndarray, n_classes: int
) -> np.ndarray:
    """Class posteriors with equal priors (Eq. 5) and ln f(y) of every row, for mixtures given by their components.

    Parameters
    ----------
    x : (N, d) float32
        Finite feature vectors.
    factors : (M, d, d) float32
        Per component the matrix whose row j gives coordinate j of (y - mu) L (the scaled precision Cholesky factor,
        transposed).
    offsets : (M, d) float32
        Per component mu L, subtracted from those coordinates.
    consts : (M,) float32
        Per component ln alpha_k - d/2 ln 2pi + ln |L_k|.
    owner : (M,) int64
        Class index of each component.
    n_classes : int

    Returns
    -------
    (N, n_classes + 1) float32
        Columns 0..C-1 the posteriors (rows sum to 1), column C ln f(y) = ln (1/C sum_i f(y | x_i)): one array, so
        that the patch means of both are one pass.
    """
    n = x.shape[0]
    out = np.empty((n, n_classes + 1), np.float32)
    total, peak = np.empty(n, np.float32), np.empty(n, np.float32)
    _posteriors(
        np.ascontiguousarray(x, dtype=np.float32), factors, offsets, consts, owner, int(n_classes), out, total, peak
    )
    np.log(total, out=total)  # contiguous: NumPy's log of a strided column runs ~20x slower
    total += peak
    total -= np.float32(np.log(n_classes))
    out[:, n_classes] = total
    return out


# ---- the fused pass: posteriors straight into patch sums ---------------------------------------------------------
# Every pixel's posteriors are _posteriors' bit for bit (its operations in its order and its flags: a test checks it
# on real frames), ln f(y) within an ulp (its logarithm is a polynomial here, NumPy's there). The helpers are inlined
# into the kernels (numba IR inlining: compiled under the kernel's flags and cached with it, so not cached themselves:
# services.runtime.kernel_cache expects an index for every cached function). Their loops are written so that LLVM
# vectorises them: numba's max() of two loaded values and conditional stores stay scalar, so the peak and the argmax
# are selects by a 0/1 factor (exact: x * 1 + y * 0), and the logarithm's range reduction is arithmetic too.


@numba.njit(nogil=True, fastmath=True, inline="always")
def _block_posteriors(
    xs, n, factors, offsets, consts, owner, comp, peak, sums, lnf, acc, bits, scale, ln_c
):  # pragma: no cover - compiled
    # the posteriors (Eq. 5) of the block's first n columns of xs (d, B) into sums (C, B), ln f(y) into lnf (B,):
    # _posteriors' arithmetic, and ln(total) by a polynomial, so that nothing leaves the block
    d = xs.shape[0]
    m = consts.shape[0]
    n_classes = sums.shape[0]
    one = np.float32(1.0)
    for k in range(m):  # ln alpha_k G_k = c_k - 1/2 |(y - mu_k) L_k|^2 (Eq. 2)
        ck = comp[k]
        c = consts[k]
        if d == 3:  # the color and texture features: the coefficients in registers
            x0, x1, x2 = xs[0], xs[1], xs[2]
            f00, f01, f02 = factors[k, 0, 0], factors[k, 0, 1], factors[k, 0, 2]
            f10, f11, f12 = factors[k, 1, 0], factors[k, 1, 1], factors[k, 1, 2]
            f20, f21, f22 = factors[k, 2, 0], factors[k, 2, 1], factors[k, 2, 2]
            o0, o1, o2 = -offsets[k, 0], -offsets[k, 1], -offsets[k, 2]
            # one pass a coordinate, as _posteriors sums the squares (fastmath would reorder one expression's sum)
            for i in range(n):
                t0 = o0 + f00 * x0[i] + f01 * x1[i] + f02 * x2[i]
                acc[i] = t0 * t0
            for i in range(n):
                t1 = o1 + f10 * x0[i] + f11 * x1[i] + f12 * x2[i]
                acc[i] += t1 * t1
            for i in range(n):
                t2 = o2 + f20 * x0[i] + f21 * x1[i] + f22 * x2[i]
                acc[i] += t2 * t2
            for i in range(n):
                ck[i] = c - np.float32(0.5) * acc[i]
        else:
            t = scale  # free until the exp below
            acc[:n] = 0.0
            for j in range(d):
                t[:n] = -offsets[k, j]
                for ll in range(d):
                    f = factors[k, j, ll]
                    xl = xs[ll]
                    for i in range(n):
                        t[i] += f * xl[i]
                for i in range(n):
                    acc[i] += t[i] * t[i]
            for i in range(n):
                ck[i] = c - np.float32(0.5) * acc[i]
        if k == 0:
            peak[:n] = ck[:n]
        else:
            for i in range(n):
                v, p = ck[i], peak[i]
                s = np.float32(v > p)
                peak[i] = v * s + p * (one - s)
    for c in range(n_classes):
        sums[c, :n] = 0.0
    for k in range(m):  # exp(v - peak) as _posteriors makes it, added into its class's sum
        ck = comp[k]
        sk = sums[owner[k]]
        for i in range(n):
            v = max(ck[i] - peak[i], _EXP_FLOOR)
            q = np.floor(v * _LOG2E + np.float32(0.5))
            r = v - q * _LN2_HI - q * _LN2_LO
            p = np.float32(1.9875691500e-4)
            p = p * r + np.float32(1.3981999507e-3)
            p = p * r + np.float32(8.3334519073e-3)
            p = p * r + np.float32(4.1665795894e-2)
            p = p * r + np.float32(1.6666665459e-1)
            p = p * r + np.float32(5.0000001201e-1)
            bits[i] = (np.int32(q) + np.int32(127)) << 23
            sk[i] += (p * r * r + r + one) * scale[i]
    total = acc
    total[:n] = sums[0, :n]
    for c in range(1, n_classes):
        sc = sums[c]
        for i in range(n):
            total[i] += sc[i]
    for c in range(n_classes):
        sc = sums[c]
        for i in range(n):
            sc[i] = sc[i] / total[i]
    # ln f(y) = ln(total) + peak - ln C. total is in [1, M] (the peak component adds exactly 1): scaled by powers of
    # two into [sqrt(1/2), sqrt(2)], then Cephes' logf polynomial (1 ulp)
    for i in range(n):
        v = total[i]
        ex = np.float32(0.0)
        s = np.float32(v >= np.float32(65536.0))
        v *= one + s * np.float32(1.0 / 65536.0 - 1.0)
        ex += s * np.float32(16.0)
        s = np.float32(v >= np.float32(256.0))
        v *= one + s * np.float32(1.0 / 256.0 - 1.0)
        ex += s * np.float32(8.0)
        s = np.float32(v >= np.float32(16.0))
        v *= one + s * np.float32(1.0 / 16.0 - 1.0)
        ex += s * np.float32(4.0)
        s = np.float32(v >= np.float32(4.0))
        v *= one + s * np.float32(0.25 - 1.0)
        ex += s * np.float32(2.0)
        s = np.float32(v >= np.float32(2.0))
        v *= one + s * np.float32(0.5 - 1.0)
        ex += s
        s = np.float32(v > _SQRT2)
        v *= one + s * np.float32(0.5 - 1.0)
        ex += s
        z = v - one
        zz = z * z
        y = np.float32(7.0376836292e-2)
        y = y * z - np.float32(1.1514610310e-1)
        y = y * z + np.float32(1.1676998740e-1)
        y = y * z - np.float32(1.2420140846e-1)
        y = y * z + np.float32(1.4249322787e-1)
        y = y * z - np.float32(1.6668057665e-1)
        y = y * z + np.float32(2.0000714765e-1)
        y = y * z - np.float32(2.4999993993e-1)
        y = y * z + np.float32(3.3333331174e-1)
        y = y * z * zz
        y += ex * _LN2_LO
        y -= np.float32(0.5) * zz
        lnf[i] = (z + y + ex * _LN2_HI + peak[i]) - ln_c


@numba.njit(nogil=True, fastmath=True, inline="always")
def _block_labels(sums, n, best, lab):  # pragma: no cover - compiled
    # argmax over the classes of the block's posteriors (the first of equal ones, as np.argmax) into lab (B,) float32
    one = np.float32(1.0)
    best[:n] = sums[0, :n]
    lab[:n] = 0.0
    for c in range(1, sums.shape[0]):
        sc = sums[c]
        fc = np.float32(c)
        for i in range(n):
            v, b = sc[i], best[i]
            s = np.float32(v > b)
            best[i] = v * s + b * (one - s)
            lab[i] = fc * s + lab[i] * (one - s)


@numba.njit(nogil=True, inline="always")
def _run_sum(a, i, j):  # pragma: no cover - compiled
    # a[i:j] summed in float64, four chains (a run of pixels is short: LLVM's vector reduction would not start)
    s0 = s1 = s2 = s3 = 0.0
    u = i
    while u + 4 <= j:
        s0 += a[u]
        s1 += a[u + 1]
        s2 += a[u + 2]
        s3 += a[u + 3]
        u += 4
    while u < j:
        s0 += a[u]
        u += 1
    return (s0 + s1) + (s2 + s3)


@numba.njit(nogil=True, inline="always")
def _add_runs(pid, n, sums, lnf, xs, with_x, out, counts):  # pragma: no cover - compiled
    # the block's posteriors, ln f and (with_x) features into their patch's float64 sums, a run of equal ids at a time
    n_classes = sums.shape[0]
    i = 0
    while i < n:
        q = pid[i]
        j = i + 1
        while j < n and pid[j] == q:
            j += 1
        if q >= 0:
            counts[q] += j - i
            for c in range(n_classes):
                out[q, c] += _run_sum(sums[c], i, j)
            out[q, n_classes] += _run_sum(lnf, i, j)
            if with_x:
                for dj in range(xs.shape[0]):
                    out[q, n_classes + 1 + dj] += _run_sum(xs[dj], i, j)
        i = j


@numba.njit(nogil=True, inline="always")
def _scratch(d, m, n_classes):  # pragma: no cover - compiled
    bits = np.empty(_BLOCK, np.int32)
    return (
        np.empty((d, _BLOCK), np.float32),  # xs
        np.empty((m, _BLOCK), np.float32),  # comp
        np.empty(_BLOCK, np.float32),  # peak
        np.empty((n_classes, _BLOCK), np.float32),  # sums
        np.empty(_BLOCK, np.float32),  # lnf
        np.empty(_BLOCK, np.float32),  # acc
        bits,
        bits.view(np.float32),  # scale: 2^q written as its exponent bits
        np.empty(_BLOCK, np.float32),  # best
        np.empty(_BLOCK, np.float32),  # lab
    )


@numba.njit(cache=True, nogil=True, fastmath=True)
def _pixel_patch_sums(
    x, ids, n_patches, factors, offsets, consts, owner, n_classes, every, labels, post_out, with_x
):  # pragma: no cover - compiled
    n_pixels, d = x.shape
    xs, comp, peak, sums, lnf, acc, bits, scale, best, lab = _scratch(d, consts.shape[0], n_classes)
    ln_c = np.float32(np.log(n_classes))
    pix = np.empty(_BLOCK, np.int64)
    pid = np.empty(_BLOCK, np.int64)
    out = np.zeros((n_patches, n_classes + 1 + (d if with_x else 0)), np.float64)
    counts = np.zeros(n_patches, np.int64)
    want_labels = labels.shape[0] == n_pixels
    want_post = post_out.shape[0] == n_pixels
    for a in range(0, n_pixels, _BLOCK):
        e = min(a + _BLOCK, n_pixels)
        n = 0
        if every:  # the block's pixels (every one, or those in a patch), transposed
            n = e - a
            for i in range(n):
                pix[i] = a + i
                pid[i] = ids[a + i]
        else:
            for p in range(a, e):
                if ids[p] >= 0:
                    pix[n] = p
                    pid[n] = ids[p]
                    n += 1
        if d == 3:
            x0, x1, x2 = xs[0], xs[1], xs[2]
            for i in range(n):
                p = pix[i]
                x0[i] = x[p, 0]
                x1[i] = x[p, 1]
                x2[i] = x[p, 2]
        else:
            for i in range(n):
                for j in range(d):
                    xs[j, i] = x[pix[i], j]
        if n == 0:
            continue
        _block_posteriors(xs, n, factors, offsets, consts, owner, comp, peak, sums, lnf, acc, bits, scale, ln_c)
        _add_runs(pid, n, sums, lnf, xs, with_x, out, counts)
        if want_labels:
            _block_labels(sums, n, best, lab)
            for i in range(n):
                labels[pix[i]] = np.uint8(lab[i])
        if want_post:
            for i in range(n):
                for c in range(n_classes):
                    post_out[pix[i], c] = sums[c, i]
    return out, counts


@numba.njit(cache=True, nogil=True, fastmath=True)
def _colour_patch_sums(
    rgb, rows, ids, table, n_patches, factors, offsets, consts, owner, n_classes, every, labels, post_out
):  # pragma: no cover - compiled
    n_pixels, d = rows.shape
    # the distinct 8-bit colours of the pixels in a patch (of every pixel when every) by the direct table
    first = np.empty(n_pixels, np.int64)
    inverse = np.empty(n_pixels, np.int32)
    u = 0
    for i in range(n_pixels):
        if ids[i] < 0 and not every:
            inverse[i] = -1
            continue
        code = (np.int32(rgb[i, 0]) << 16) | (np.int32(rgb[i, 1]) << 8) | np.int32(rgb[i, 2])
        k = table[code] - 1  # 0 = not seen in this image
        if k < 0:
            k = u
            table[code] = u + 1
            first[u] = i
            u += 1
        inverse[i] = k
    for j in range(u):  # leave the table empty for the next image
        r = first[j]
        table[(np.int32(rgb[r, 0]) << 16) | (np.int32(rgb[r, 1]) << 8) | np.int32(rgb[r, 2])] = 0
    # each distinct colour's posteriors, ln f(y) and label, a block at a time
    xs, comp, peak, sums, lnf, acc, bits, scale, best, lab = _scratch(d, consts.shape[0], n_classes)
    ln_c = np.float32(np.log(n_classes))
    width = n_classes + 1
    values = np.empty((u, width), np.float32)
    colour_label = np.empty(u, np.uint8)
    for a in range(0, u, _BLOCK):
        n = min(_BLOCK, u - a)
        for i in range(n):
            for j in range(d):
                xs[j, i] = rows[first[a + i], j]
        _block_posteriors(xs, n, factors, offsets, consts, owner, comp, peak, sums, lnf, acc, bits, scale, ln_c)
        _block_labels(sums, n, best, lab)
        for i in range(n):
            for c in range(n_classes):
                values[a + i, c] = sums[c, i]
            values[a + i, n_classes] = lnf[i]
            colour_label[a + i] = np.uint8(lab[i])
    # the patch sums over the pixels, a run of equal ids at a time, one float64 chain per column
    out = np.zeros((n_patches, width), np.float64)
    counts = np.zeros(n_patches, np.int64)
    run = np.zeros(width, np.float64)
    i = 0
    while i < n_pixels:
        q = ids[i]
        j = i + 1
        while j < n_pixels and ids[j] == q:
            j += 1
        if q >= 0:
            counts[q] += j - i
            run[:] = 0.0
            for t in range(i, j):
                k = inverse[t]
                for c in range(width):
                    run[c] += values[k, c]
            for c in range(width):
                out[q, c] += run[c]
        i = j
    if labels.shape[0] == n_pixels:
        for i in range(n_pixels):
            labels[i] = colour_label[inverse[i]]
    if post_out.shape[0] == n_pixels:
        for i in range(n_pixels):
            for c in range(n_classes):
                post_out[i, c] = values[inverse[i], c]
    return out, counts


class PatchPosteriors(NamedTuple):
    """What :func:`patch_posteriors` and :func:`colour_patch_posteriors` give.

    Attributes
    ----------
    means : (n_patches, C + 1 [+ d]) float64
        Per patch the mean posterior of each class (Eq. 17), of ln f(y) and (``feature_sums``) of each feature
        column; NaN in a patch without pixels.
    labels : (N,) uint8 or None
        Every pixel's ML class (argmax of its posteriors), when asked for.
    posteriors : (N, C) float32 or None
        Every pixel's posteriors, when asked for.
    """

    means: np.ndarray
    labels: np.ndarray | None
    posteriors: np.ndarray | None


def _outputs(n: int, n_classes: int, labels: bool, posteriors: bool) -> tuple[np.ndarray, np.ndarray]:
    """The label and posterior arrays the kernels fill, or empty ones they leave alone."""
    return (
        np.empty(n if labels else 0, np.uint8),
        np.empty((n if posteriors else 0, n_classes), np.float32),
    )


def _means(sums: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """The patch sums divided by their pixel counts, NaN where there is none."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(counts[:, None] > 0, sums / np.maximum(counts, 1)[:, None], np.nan)


def patch_posteriors(
    x: np.ndarray,
    ids: np.ndarray,
    n_patches: int,
    factors: np.ndarray,
    offsets: np.ndarray,
    consts: np.ndarray,
    owner: np.ndarray,
    n_classes: int,
    *,
    labels: bool = False,
    posteriors: bool = False,
    feature_sums: bool = False,
) -> PatchPosteriors:
    """The patch means of :func:`mixture_posteriors` (Eq. 5, 17) in one pass: per block of pixels the posteriors
    and ln f(y) are made in cache and added into their patch's sums, so the (N, C + 1) array is never written.

    Pixels in no patch (id < 0) are not evaluated unless ``labels`` or ``posteriors`` asks for every pixel.

    Parameters
    ----------
    x : (N, d) float32
        Finite feature vectors, one a pixel.
    ids : (N,) int32
        Patch of each pixel, ``< n_patches``; -1 in none.
    n_patches : int
    factors, offsets, consts, owner, n_classes
        The mixtures, as :func:`mixture_posteriors` takes them (``MixtureEvaluator.kernel_args``).
    labels : bool
        Also every pixel's ML class.
    posteriors : bool
        Also every pixel's posteriors.
    feature_sums : bool
        Also the patch means of ``x`` (the texture stage's HDV means, Eq. 23).

    Returns
    -------
    PatchPosteriors
        Means equal to ``patch_mean_of_rows(mixture_posteriors(x, ...), grid)`` within float32 rounding (the
        posteriors are the same arithmetic; ln f's logarithm is a polynomial here, NumPy's there), labels equal to
        their argmax.
    """
    x = np.ascontiguousarray(x, dtype=np.float32)
    ids = np.ascontiguousarray(ids, dtype=np.int32).ravel()
    if x.ndim != 2 or len(ids) != len(x):
        raise ValueError(f"x must be (N, d) with one id a row, got x {x.shape} and {len(ids)} ids")
    lab, post = _outputs(len(x), int(n_classes), labels, posteriors)
    sums, counts = _pixel_patch_sums(
        x, ids, int(n_patches), factors, offsets, consts, owner, int(n_classes), labels or posteriors, lab, post,
        feature_sums,
    )  # fmt: skip
    return PatchPosteriors(_means(sums, counts), lab if labels else None, post if posteriors else None)


class ColourTable:
    """A direct table of all 2^24 8-bit colours (zeroed memory: only the pages of the colours met are ever
    written), for :func:`colour_patch_posteriors`; one thread at a time (a lock)."""

    def __init__(self) -> None:
        self._table: np.ndarray | None = None
        self.lock = threading.Lock()

    @property
    def table(self) -> np.ndarray:
        """(2^24,) int32, zero between calls."""
        if self._table is None:
            self._table = np.zeros(1 << 24, np.int32)  # calloc: pages appear as colours are met
        return self._table


def colour_patch_posteriors(
    rgb: np.ndarray,
    rows: np.ndarray,
    ids: np.ndarray,
    n_patches: int,
    colours: ColourTable,
    factors: np.ndarray,
    offsets: np.ndarray,
    consts: np.ndarray,
    owner: np.ndarray,
    n_classes: int,
    *,
    labels: bool = False,
    posteriors: bool = False,
) -> PatchPosteriors:
    """:func:`patch_posteriors` of pixels whose features are a function of their 8-bit colour (the color
    classifier, §2.3): each distinct colour of the pixels in a patch (of every pixel when ``labels`` or
    ``posteriors``) is evaluated once, then its posteriors and ln f(y) added into the patch sums of its pixels.

    Parameters
    ----------
    rgb : (N, 3) uint8
        The pixels' colours.
    rows : (N, d) float32
        The pixels' finite features (equal colours, equal rows).
    ids : (N,) int32
        Patch of each pixel; -1 in none.
    n_patches : int
    colours : ColourTable
    factors, offsets, consts, owner, n_classes
        The mixtures (``MixtureEvaluator.kernel_args``).
    labels, posteriors : bool
        Also every pixel's ML class, posteriors.

    Returns
    -------
    PatchPosteriors
        Means (n_patches, C + 1): the class posteriors' and ln f(y)'s.
    """
    rgb = np.ascontiguousarray(rgb)
    rows = np.ascontiguousarray(rows, dtype=np.float32)
    ids = np.ascontiguousarray(ids, dtype=np.int32).ravel()
    if rgb.dtype != np.uint8 or rgb.shape != (len(ids), 3) or rows.ndim != 2 or len(rows) != len(ids):
        raise ValueError(f"rgb must be (N, 3) uint8 and rows (N, d), got {rgb.dtype} {rgb.shape}, {rows.shape}")
    lab, post = _outputs(len(ids), int(n_classes), labels, posteriors)
    with colours.lock:
        sums, counts = _colour_patch_sums(
            rgb, rows, ids, colours.table, int(n_patches), factors, offsets, consts, owner, int(n_classes),
            labels or posteriors, lab, post,
        )  # fmt: skip
    return PatchPosteriors(_means(sums, counts), lab if labels else None, post if posteriors else None)


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernels before a service's first frame (~2 s otherwise)."""
    args = (np.eye(3, dtype=np.float32)[None], np.zeros((1, 3), np.float32), np.zeros(1, np.float32))
    args = (*args, np.zeros(1, np.int64), 1)
    x, ids = np.zeros((2, 3), np.float32), np.zeros(2, np.int32)
    mixture_posteriors(x, *args)
    for pixels in (False, True):
        patch_posteriors(x, ids, 1, *args, labels=pixels, posteriors=pixels, feature_sums=pixels)
    for d in (1, 4):  # the general path of other feature widths (one band, distance-augmented texture)
        general = (np.eye(d, dtype=np.float32)[None], np.zeros((1, d), np.float32), *args[2:])
        patch_posteriors(np.zeros((2, d), np.float32), ids, 1, *general)
    colour_patch_posteriors(np.zeros((2, 3), np.uint8), x, ids, 1, _WARM_TABLE, *args, labels=True)


_WARM_TABLE = ColourTable()  # the warm-up's (64 MB of address space, two pages touched)
