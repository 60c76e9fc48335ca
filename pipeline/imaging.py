"""The camera's sensor image and the online ball detector (compiled).

A frame is rendered as the real sensor would give it: a dark background of quantised
read noise around the black level, the camera's fixed hot pixels, and the ball as a
shaded, anti-aliased disc with shot noise (``render_frame``). The detector is the
window manager's: the first moment of the above-threshold pixels in a window around the
predicted position (``window_centroid``), or a whole-frame search when there is no
prediction (``full_search``); an isolated hot pixel never counts.

Units: pixels with OpenCV's convention (``camera``), intensities in digital numbers
(DN, 0..255 for mono8). Every function takes plain numpy arrays, numbers, the
``pipeline.params.Cameras`` NamedTuple and a ``numpy.random.Generator``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: Shot noise gain (DN per photo-electron): a ball pixel with signal S DN gets a
#: Gaussian shot noise of standard deviation sqrt(S * gain) DN (about 7.5 DN at 230 DN).
SHOT_GAIN_DN_PER_E = 0.25

#: Relative darkening of the ball disc at its limb (mild shading): the signal at
#: distance rho from the centre is (1 - SHADING * (rho / radius)^2) times the peak.
SHADING = 0.3

#: A pixel counts for the ball only if it is above threshold AND at least one of its
#: 4-neighbours is: isolated hot pixels never contribute. The window is declared
#: "found" when at least this many such pixels contribute.
MIN_BALL_PIXELS = 3

#: Half size (px) of the window used by ``full_search`` to refine a candidate.
SEARCH_REFINE_HALF = 6


# --------------------------------------------------------------------------------------
# Sensor model and rendering (njit)
# --------------------------------------------------------------------------------------


@njit(cache=True)
def make_hot_pixels(rng, width, height, fraction):
    """Fixed hot-pixel pattern of one camera, drawn once per recording.

    Returns (idx, values): ``round(fraction * width * height)`` distinct flat row-major
    pixel indices (int64, sorted) and their brightness (uint8 DN, uniform in 60..255).
    """
    total = width * height
    count = int(round(fraction * total))
    if count > total:
        count = total
    mark = np.zeros(total, dtype=np.uint8)
    got = 0
    while got < count:
        k = rng.integers(0, total)
        if mark[k] == 0:
            mark[k] = 1
            got += 1
    idx = np.empty(count, dtype=np.int64)
    j = 0
    for k in range(total):
        if mark[k] != 0:
            idx[j] = k
            j += 1
    values = np.empty(count, dtype=np.uint8)
    for k in range(count):
        values[k] = np.uint8(rng.integers(60, 256))
    return idx, values


@njit(cache=True)
def noise_lut(black_level_dn, read_noise_dn):
    """256-entry table mapping a uniform random byte to a quantised normal level (DN).

    Entry b is the level k (0..255) whose interval [F(k-0.5), F(k+0.5)) of the normal CDF
    F with mean black_level_dn and std read_noise_dn contains (b + 0.5)/256; so tails
    rarer than ~1/512 are cut off.
    """
    lut = np.empty(256, dtype=np.uint8)
    if read_noise_dn <= 0.0:
        level = min(max(int(round(black_level_dn)), 0), 255)
        lut[:] = level
        return lut
    k = 0
    inv = 1.0 / (read_noise_dn * math.sqrt(2.0))
    upper = 0.5 * (1.0 + math.erf((k + 0.5 - black_level_dn) * inv))
    for b in range(256):
        q = (b + 0.5) / 256.0
        while upper <= q and k < 255:
            k += 1
            upper = 0.5 * (1.0 + math.erf((k + 0.5 - black_level_dn) * inv))
        lut[b] = k
    return lut


@njit(cache=True, inline="always")
def _splitmix64(state):
    state = state + np.uint64(0x9E3779B97F4A7C15)
    z = state
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return state, z ^ (z >> np.uint64(31))


@njit(cache=True)
def _fill_background(flat, lut, seed):
    n = flat.size
    state = np.uint64(seed)
    nwords = n // 8
    for w in range(nwords):
        state, z = _splitmix64(state)
        base = 8 * w
        for j in range(8):
            flat[base + j] = lut[(z >> np.uint64(8 * j)) & np.uint64(0xFF)]
    if n > 8 * nwords:
        state, z = _splitmix64(state)
        for j in range(n - 8 * nwords):
            flat[8 * nwords + j] = lut[(z >> np.uint64(8 * j)) & np.uint64(0xFF)]


@njit(cache=True)
def render_frame(out, u, v, radius_px, visible, cams, hot_idx, hot_val, rng):
    """Render one mono8 frame in place: dark noisy background, hot pixels, the ball.

    out: (H, W) uint8 C-contiguous, overwritten. (u, v): ball centre in px, ALREADY
    including the centroid jitter (the caller adds ``cams.centroid_jitter_px`` noise).
    radius_px: apparent ball radius (px, see ``ball_radius_px``). visible: False when the
    ball is occluded or dropped (no ball drawn). cams: ``Cameras`` (uses black_level_dn,
    read_noise_dn, ball_peak_dn, all DN). hot_idx, hot_val: the camera's fixed hot-pixel
    pattern from ``make_hot_pixels``. rng: numpy Generator; one 62-bit draw seeds a
    splitmix64 stream for the background bits (8 pixels per 64-bit word through the
    quantised-normal table of ``noise_lut``) and ``standard_normal`` gives the shot noise
    of the ball pixels. Ball: disc of radius radius_px, signal (ball_peak_dn -
    black_level_dn) * (1 - SHADING (rho/r)^2) on top of the background, anti-aliased by
    4x4 supersampling of the edge pixels, shot noise std sqrt(signal * SHOT_GAIN_DN_PER_E),
    result rounded and clipped to 0..255.
    """
    height, width = out.shape
    flat = out.reshape(out.size)
    lut = noise_lut(cams.black_level_dn, cams.read_noise_dn)
    seed = rng.integers(0, 4611686018427387904)
    _fill_background(flat, lut, seed)
    for k in range(hot_idx.size):
        flat[hot_idx[k]] = hot_val[k]
    if not visible or not (radius_px > 0.0) or not (math.isfinite(u) and math.isfinite(v)):
        return
    r = radius_px
    if u < -r - 1.0 or v < -r - 1.0 or u > width + r or v > height + r:
        return
    i0 = max(int(math.floor(u - r - 1.0)), 0)
    i1 = min(int(math.ceil(u + r + 1.0)), width - 1)
    j0 = max(int(math.floor(v - r - 1.0)), 0)
    j1 = min(int(math.ceil(v + r + 1.0)), height - 1)
    amp = cams.ball_peak_dn - cams.black_level_dn
    inv_r2 = 1.0 / (r * r)
    half_diag = 0.7071067811865476
    for j in range(j0, j1 + 1):
        dy = j - v
        for i in range(i0, i1 + 1):
            dx = i - u
            d = math.sqrt(dx * dx + dy * dy)
            if d >= r + half_diag:
                continue
            if d <= r - half_diag:
                shade = 1.0 - SHADING * d * d * inv_r2
            else:
                acc = 0.0
                for sj in range(4):
                    ey = dy + (sj - 1.5) * 0.25
                    for si in range(4):
                        ex = dx + (si - 1.5) * 0.25
                        e2 = ex * ex + ey * ey
                        if e2 < r * r:
                            acc += 1.0 - SHADING * e2 * inv_r2
                shade = acc * (1.0 / 16.0)
                if shade <= 0.0:
                    continue
            signal = amp * shade
            val = out[j, i] + signal + math.sqrt(signal * SHOT_GAIN_DN_PER_E) * rng.standard_normal()
            val = math.floor(val + 0.5)
            if val < 0.0:
                val = 0.0
            elif val > 255.0:
                val = 255.0
            out[j, i] = np.uint8(val)


# --------------------------------------------------------------------------------------
# Detection (njit)
# --------------------------------------------------------------------------------------


@njit(cache=True)
def window_centroid(frame, u0, v0, half, threshold, min_pixels=MIN_BALL_PIXELS):
    """Window-manager measurement: first moment of (I - threshold)+ around (u0, v0).

    frame: (H, W) uint8. Window: pixels within ``half`` (int, px) of (round(u0),
    round(v0)), clipped to the image. threshold in DN. A pixel contributes only if
    I > threshold and at least one of its 4-neighbours (looked up in the full image) is
    above threshold too, so an isolated hot pixel never biases or fakes a ball.
    Returns (found, u px, v px, mass DN): found when at least ``min_pixels``
    (default 3) pixels contribute; otherwise u, v are NaN.
    """
    height, width = frame.shape
    if not (math.isfinite(u0) and math.isfinite(v0)):
        return False, np.nan, np.nan, 0.0
    ic = int(math.floor(u0 + 0.5))
    jc = int(math.floor(v0 + 0.5))
    i0 = max(ic - half, 0)
    i1 = min(ic + half, width - 1)
    j0 = max(jc - half, 0)
    j1 = min(jc + half, height - 1)
    mass = 0.0
    su = 0.0
    sv = 0.0
    count = 0
    for j in range(j0, j1 + 1):
        for i in range(i0, i1 + 1):
            val = frame[j, i]
            if val <= threshold:
                continue
            if not ((i > 0 and frame[j, i - 1] > threshold) or (i < width - 1 and frame[j, i + 1] > threshold)
                    or (j > 0 and frame[j - 1, i] > threshold) or (j < height - 1 and frame[j + 1, i] > threshold)):
                continue
            w = val - threshold
            mass += w
            su += w * i
            sv += w * j
            count += 1
    if count < min_pixels or mass <= 0.0:
        return False, np.nan, np.nan, mass
    return True, su / mass, sv / mass, mass


@njit(cache=True)
def full_search(frame, threshold, min_pixels):
    """Whole-frame acquisition of the ball, robust to hot pixels.

    Scans every second row (a ball whose above-threshold core is >= 3 px tall cannot be
    missed: apparent radius >= ~1.2 px) for pixels above threshold (DN); each hit is a
    candidate scored by ``window_centroid`` with a 7x7 window (isolated pixels do not
    count, at least ``min_pixels`` must contribute); the candidate of largest mass is
    refined twice with a (2*SEARCH_REFINE_HALF+1)^2 window. Returns (found, u px, v px).
    """
    height, width = frame.shape
    best_mass = 0.0
    best_u = np.nan
    best_v = np.nan
    for j in range(0, height, 2):
        i = 0
        while i < width:
            if frame[j, i] > threshold:
                ok, cu, cv, m = window_centroid(frame, i, j, 3, threshold, min_pixels)
                if ok and m > best_mass:
                    best_mass = m
                    best_u = cu
                    best_v = cv
                i += 4  # the 7x7 window already covered the next pixels of this run
            else:
                i += 1
    if best_mass <= 0.0:
        return False, np.nan, np.nan
    u = best_u
    v = best_v
    for _ in range(2):
        ok, cu, cv, m = window_centroid(frame, u, v, SEARCH_REFINE_HALF, threshold, min_pixels)
        if not ok:
            break
        u = cu
        v = cv
    return True, u, v
