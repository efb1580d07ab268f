"""The tracker's compiled loops (numba, ``cache=True``: compiled once, then loaded from ``__pycache__``
beside this module or ``NUMBA_CACHE_DIR``).

Each kernel is a port of NumPy code kept as its reference (in the tests): the same arithmetic in the
same order and precision, so both give the same answers. Without numba they run as plain Python.

- :func:`first_wall_hits`: for each particle, the first move of its path that meets a wall
  (:meth:`dungeon.tracking.walls.WallMap.path_hits_at` followed by the first True of each column).
- :func:`move_particles`: one particle-filter move with its wall check (the arithmetic of
  :meth:`dungeon.tracking.particles.ParticleFilter.predict` after its random draws and trig).
- :func:`detect_steps`, :func:`pdr_headings`: the PDR step detector and heading filter
  (:class:`dungeon.tracking.pdr.Pdr`).
- :func:`wall_stops`, :func:`fix_weights`, :func:`systematic_indices`, :func:`weighted_moments`: the
  wall stops' reweighting, a fix's weighting, the systematic resampling and the estimate's sums of the particle filter (its random draws stay in NumPy).
"""

from __future__ import annotations

import math

import numpy as np

try:
    from numba import njit
except ImportError:  # pragma: no cover - numba is a dependency
    njit = None


def _cell(v: float, n: int) -> int:
    """A lookup coordinate clipped to [0, n - 1] and truncated to its cell (NaN: cell 0)."""
    if not v >= 0.0:
        return 0
    if v > n - 1.0:
        return n - 1
    return int(v)


def _radius_at(radius: np.ndarray, rows: int, cols: int, c: float, r: float) -> float:
    """The padded free-radius raster at lookup coordinates (``c``, ``r``), as ``free_radius_at``:
    clipped to the border (which stands for the outside), truncated to a cell (NaN: the corner)."""
    return radius[_cell(r, rows) * cols + _cell(c, cols)]


def _first_wall_hits(radius: np.ndarray, rows: int, cols: int, px_per_m: float, col: np.ndarray,
                     row: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """First blocked move of each path (-1: none): paths of float32 lookup points ``col``, ``row``
    (m + 1, n), move k from point k to k + 1 and ``lengths`` (m, n) metres long.

    As in ``path_hits_at``: a move is blocked when it ends on a blocked cell, free when the free
    discs at its ends cover it, else its uncovered middle is sampled at ``k`` points, ``k`` one
    count for the whole call (half a cell apart on the longest uncovered middle of any move).
    """
    npts, n = col.shape
    m = npts - 1
    zero, one, tiny = np.float32(0.0), np.float32(1.0), np.float32(1e-12)
    r = np.empty((npts, n), np.float32)
    for j in range(npts):
        for i in range(n):
            r[j, i] = _radius_at(radius, rows, cols, col[j, i], row[j, i])
    longest = zero
    todo = False
    for j in range(m):
        for i in range(n):
            rb = r[j + 1, i]
            if rb < zero:
                continue
            ra = max(r[j, i], zero)
            if lengths[j, i] > ra + rb:
                L = max(lengths[j, i], tiny)
                u0 = ra / L
                du = one - rb / L - u0
                span = L * du
                if not todo or span > longest:
                    longest = span
                todo = True
    k = max(math.ceil(float(longest) * px_per_m * 2.0) + 1, 2) if todo else 2
    s = np.empty(k, np.float32)  # np.linspace(0, 1, k) in float32
    step = 1.0 / (k - 1)
    for t in range(k):
        s[t] = np.float32(t * step)
    s[k - 1] = one
    first = np.full(n, -1, np.int64)
    for i in range(n):
        for j in range(m):
            rb = r[j + 1, i]
            if rb < zero:
                first[i] = j
                break
            ra = max(r[j, i], zero)
            if not lengths[j, i] > ra + rb:
                continue
            L = max(lengths[j, i], tiny)
            u0 = ra / L
            du = one - rb / L - u0
            ca, rw = col[j, i], row[j, i]
            dc, dr = col[j + 1, i] - ca, row[j + 1, i] - rw
            c0, cd = ca + dc * u0, dc * du
            r0, rd = rw + dr * u0, dr * du
            hit = False
            for t in range(k):
                if _radius_at(radius, rows, cols, c0 + cd * s[t], r0 + rd * s[t]) < zero:
                    hit = True
                    break
            if hit:
                first[i] = j
                break
    return first


def _fma32(a: float, b: float, c: float) -> float:
    """``float32(a * b + c)`` rounded once, as BLAS's sgemm does (the product is exact in float64)."""
    return np.float32(np.float64(a) * np.float64(b) + np.float64(c))


def _move_particles(p: np.ndarray, noise: np.ndarray, cos32: np.ndarray, sin32: np.ndarray,
                    ex: np.ndarray, ey: np.ndarray, ln: np.ndarray, step_noise: float, diffusion: float,
                    affine: np.ndarray, radius: np.ndarray, rows: int, cols: int,
                    px_per_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One particle-filter move (``ParticleFilter.predict``'s arithmetic after its draws and trig).

    ``p`` (4, n): x, y, offset, scale; its x, y become the ends of the moves. ``noise`` (5, n): the
    turn (done), the stride and offset-walk (scaled) draws, the diffusion's two raw normals; the
    steps' polyline ``ex``, ``ey`` (k + 1,) with lengths ``ln`` (k,) (k = 0: diffusion only);
    ``cos32``, ``sin32``: the turns' float32 trig. With a raster (``rows`` > 0; ``affine`` the
    (2, 3) lookup map) each path start -> steps -> end is wall-checked.

    Returns (first blocked move per particle or -1, the start of that move (2, n), the walked and
    wrapped offsets (n,)).
    """
    n = p.shape[1]
    k = len(ln)
    m = k if rows > 0 else 0
    first = np.full(n, -1, np.int64)
    stop = np.empty((2, n))
    offset = np.empty(n)
    c = np.zeros(n)
    s = np.zeros(n)
    npts = m + 2 if rows > 0 else 0
    col = np.empty((npts, n), np.float32)
    row = np.empty((npts, n), np.float32)
    lengths = np.empty((max(npts - 1, 0), n), np.float32)
    a00, a01, a02 = affine[0, 0], affine[0, 1], affine[0, 2]
    a10, a11, a12 = affine[1, 0], affine[1, 1], affine[1, 2]
    uv = np.empty((2, max(m, 1), 2), np.float32)  # pixels moved by step j per unit (c, s): A e_j, A J e_j
    for j in range(m):
        uv[0, j, 0] = np.float32(a00 * ex[j + 1] + a01 * ey[j + 1])
        uv[0, j, 1] = np.float32(a00 * -ey[j + 1] + a01 * ex[j + 1])
        uv[1, j, 0] = np.float32(a10 * ex[j + 1] + a11 * ey[j + 1])
        uv[1, j, 1] = np.float32(a10 * -ey[j + 1] + a11 * ex[j + 1])
    tau = 2.0 * math.pi
    for i in range(n):
        x0, y0 = p[0, i], p[1, i]
        dx, dy = noise[3, i] * diffusion, noise[4, i] * diffusion
        x, y = x0, y0
        stride = 0.0
        if k:
            stride = max(noise[1, i] * step_noise + 1.0, 0.1) * p[3, i]
            c[i], s[i] = np.float64(cos32[i]) * stride, np.float64(sin32[i]) * stride
            x += ex[k] * c[i] - ey[k] * s[i]
            y += ey[k] * c[i] + ex[k] * s[i]
            offset[i] = (p[2, i] + noise[2, i] + math.pi) % tau - math.pi
        else:
            offset[i] = p[2, i]
        x += dx
        y += dy
        p[0, i], p[1, i] = x, y
        stop[0, i], stop[1, i] = x0, y0
        if rows > 0:
            pc, pr = np.float32(a00 * x0 + a01 * y0 + a02), np.float32(a10 * x0 + a11 * y0 + a12)
            col[0, i], row[0, i] = pc, pr
            c32, s32 = np.float32(c[i]), np.float32(s[i])
            for j in range(m):
                col[j + 1, i] = _fma32(uv[0, j, 1], s32, uv[0, j, 0] * c32) + pc
                row[j + 1, i] = _fma32(uv[1, j, 1], s32, uv[1, j, 0] * c32) + pr
                lengths[j, i] = np.float32(ln[j] * stride)
            col[m + 1, i] = np.float32(a00 * x + a01 * y + a02)
            row[m + 1, i] = np.float32(a10 * x + a11 * y + a12)
            lengths[m, i] = np.float32(math.hypot(dx, dy))
    if rows > 0:
        first = _first_wall_hits(radius, rows, cols, px_per_m, col, row, lengths)
        for i in range(n):
            j = first[i]
            if j > 0:  # stop at the start of the first blocked move (move m is the diffusion)
                stop[0, i] += ex[j] * c[i] - ey[j] * s[i]
                stop[1, i] += ey[j] * c[i] + ex[j] * s[i]
    return first, stop, offset



def _detect_steps(acc: np.ndarray, state: np.ndarray, zi: np.ndarray, b: np.ndarray, a: np.ndarray,
                  rate: float, max_gap: float, peak: float, valley: float,
                  min_step: float) -> tuple[np.ndarray, np.ndarray]:
    """The PDR step detector over one batch of accelerometer rows ``acc`` (t, x, y, z)
    (``Pdr._detect``): the norm resampled on the ``rate`` grid (``np.interp``), band-passed
    (``lfilter``'s direct form II transposed with ``b``, ``a`` and the delays ``zi``), a step at
    each peak above ``peak`` after a valley below ``-valley``, ``min_step`` apart; a gap over
    ``max_gap`` restarts the grid.

    ``state`` (9,): origin, next grid index, previous time and norm, the last two filtered values,
    armed, the valley, the last step's time (NaN: unset); it and ``zi`` are updated in place.
    Returns the step times and their (peak - valley) amplitudes.
    """
    n = acc.shape[0]
    origin, k_next, t_prev, n_prev = state[0], state[1], state[2], state[3]
    y_m2, y_m1, armed, low, last_step = state[4], state[5], state[6] != 0.0, state[7], state[8]
    norm = np.empty(n)
    for i in range(n):
        norm[i] = math.sqrt(acc[i, 1] * acc[i, 1] + acc[i, 2] * acc[i, 2] + acc[i, 3] * acc[i, 3])
    out_t = np.empty(n)
    out_a = np.empty(n)
    count = 0
    nz = len(zi)
    lo = 0
    while lo < n:
        hi = lo + 1
        while hi < n and not acc[hi, 0] - acc[hi - 1, 0] > max_gap:
            hi += 1
        t0, t1 = acc[lo, 0], acc[hi - 1, 0]
        if math.isnan(t_prev) or t0 - t_prev > max_gap:  # restart: a constant input settles at 0
            origin, k_next, t_prev, n_prev = t0, 0.0, t0, norm[lo]
            zi[:] = 0.0
            y_m2 = y_m1 = 0.0
            armed, low = False, 0.0
        k_last = math.floor((t1 - origin) * rate + 1e-9)
        if k_last >= k_next:
            t_first = origin + (k_next - 1) / rate
            m = hi - lo + 1  # the samples [previous, lo..hi)
            j = 0  # np.interp: the last sample at or before each (ascending) grid time
            for g in range(int(k_last - k_next) + 1):
                tg = origin + (k_next + g) / rate
                while j + 1 < m and acc[lo + j, 0] <= tg:
                    j += 1
                xj = t_prev if j == 0 else acc[lo + j - 1, 0]
                fj = n_prev if j == 0 else norm[lo + j - 1]
                if tg < t_prev:
                    u = n_prev
                elif j == m - 1 or xj == tg:
                    u = fj
                else:
                    xk, fk = acc[lo + j, 0], norm[lo + j]
                    slope = (fk - fj) / (xk - xj)
                    u = slope * (tg - xj) + fj
                    if math.isnan(u):
                        u = slope * (tg - xk) + fk
                        if math.isnan(u) and fj == fk:
                            u = fj
                y = zi[0] + b[0] * u  # lfilter, direct form II transposed
                for d in range(nz - 1):
                    zi[d] = zi[d + 1] + u * b[d + 1] - y * a[d + 1]
                zi[nz - 1] = u * b[nz] - y * a[nz]
                # the extremum at the previous grid time (y_m1 between y_m2 and y)
                mid = y_m1
                if y_m2 > mid and mid <= y and mid < -valley:
                    low = min(low, mid) if armed else mid
                    armed = True
                elif y_m2 < mid and mid >= y and mid > peak:
                    tj = origin + (k_next + g - 1) / rate if g >= 1 else t_first
                    if armed and (math.isnan(last_step) or tj - last_step >= min_step):
                        out_t[count], out_a[count] = tj, mid - low
                        count += 1
                        last_step, armed = tj, False
                y_m2, y_m1 = y_m1, y
            k_next = k_last + 1.0
        t_prev, n_prev = t1, norm[hi - 1]
        lo = hi
    state[0], state[1], state[2], state[3] = origin, k_next, t_prev, n_prev
    state[4], state[5], state[6], state[7], state[8] = y_m2, y_m1, 1.0 if armed else 0.0, low, last_step
    return out_t[:count], out_a[:count]


def _pdr_headings(rv: np.ndarray, gyro: np.ndarray, mag: np.ndarray, acc: np.ndarray, at: np.ndarray,
                  state: np.ndarray, min_field: float, max_field: float, max_gap: float, rate: float,
                  tau_gyro: float, tau_smooth: float) -> np.ndarray:
    """The PDR heading at each time in ``at`` (``Pdr._headings``, before the wrap; NaN without a
    source) from the rows (t, x, y, z) of the rotation vector, gyroscope, magnetometer and
    accelerometer: absolute headings (rotation vector, else a tilt-compensated compass), trusted
    while the field is Earth-like, the gyro's rate about gravity integrated, and the offset between
    the two smoothed (a one-pole filter of unit vectors on the trusted samples).

    ``state`` (10,): last field, gyro time and yaw, offset cos and sin, its time, world up in
    device coordinates (x, y, z), absolute (NaN: unset); updated in place.
    """
    nr, ng, nm, na, nq = rv.shape[0], gyro.shape[0], mag.shape[0], acc.shape[0], at.shape[0]
    g_t0, g_yaw0, c_cos, c_sin = state[1], state[2], state[3], state[4]
    # absolute heading samples (abs_t, abs_h) and world up in device coordinates (vert_t, vert)
    n_abs = 0
    abs_t = np.empty(0)
    abs_h = np.empty(0)
    vert_t = np.empty(0)
    vert = np.empty((0, 3))
    if nr > 0:
        n_abs = nr
        abs_t = np.empty(nr)
        abs_h = np.empty(nr)
        vert = np.empty((nr, 3))
        for i in range(nr):
            x, y, z = rv[i, 1], rv[i, 2], rv[i, 3]
            w = math.sqrt(max(1.0 - (x * x + y * y + z * z), 0.0))
            east = 2.0 * (x * y) - 2.0 * (z * w) - 2.0 * (x * z) - 2.0 * (y * w)  # R01 - R02
            north = -2.0 * (x * x) - 2.0 * (z * z) - 2.0 * (y * z) + 2.0 * (x * w) + 1.0  # R11 - R12
            abs_t[i] = rv[i, 0]
            abs_h[i] = math.atan2(north, east)
            vert[i, 0] = 2.0 * (x * z) - 2.0 * (y * w)  # the world z row R2.
            vert[i, 1] = 2.0 * (y * z) + 2.0 * (x * w)
            vert[i, 2] = -2.0 * (x * x) - 2.0 * (y * y) + 1.0
        vert_t = abs_t
    elif na > 0:
        vert_t = np.empty(na)
        vert = np.empty((na, 3))
        for i in range(na):
            ax, ay, az = acc[i, 1], acc[i, 2], acc[i, 3]
            norm = max(math.sqrt(ax * ax + ay * ay + az * az), 1e-9)
            vert_t[i] = acc[i, 0]
            vert[i, 0], vert[i, 1], vert[i, 2] = ax / norm, ay / norm, az / norm
        if nm > 0:  # the compass: forward (device y, or -z upright) on East and North
            n_abs = nm
            abs_t = np.empty(nm)
            abs_h = np.empty(nm)
            for k in range(nm):
                j = np.searchsorted(vert_t, mag[k, 0], side="right") - 1
                if j < 0:  # (the NumPy code's index -1: the batch's last up)
                    j = na - 1
                ux, uy, uz = vert[j, 0], vert[j, 1], vert[j, 2]
                mx, my, mz = mag[k, 1], mag[k, 2], mag[k, 3]
                ex, ey, ez = my * uz - mz * uy, mz * ux - mx * uz, mx * uy - my * ux  # m x up
                ny, nz = uz * ex - ux * ez, ux * ey - uy * ex  # (up x east) y, z
                abs_t[k] = mag[k, 0]
                abs_h[k] = math.atan2(ny - nz, ey - ez)
    n_vert = vert.shape[0]
    # which absolute samples to trust: the field's magnitude Earth-like at them
    trusted = np.ones(n_abs, dtype=np.bool_)
    if n_abs > 0 and nm > 0:
        field = np.empty(nm)
        for k in range(nm):
            field[k] = math.sqrt(mag[k, 1] * mag[k, 1] + mag[k, 2] * mag[k, 2] + mag[k, 3] * mag[k, 3])
        for i in range(n_abs):
            j = np.searchsorted(mag[:, 0], abs_t[i], side="right") - 1
            f = field[j] if j >= 0 else state[0]  # before the first reading: the last batch's
            trusted[i] = f >= min_field and f <= max_field
        state[0] = field[nm - 1]
    elif n_abs > 0 and not math.isnan(state[0]) and not (min_field <= state[0] <= max_field):
        trusted[:] = False
    # gyro yaw (integrated rate about gravity), continuous across batches
    have_gyro = ng > 0 or not math.isnan(g_t0)
    lead = 0 if math.isnan(g_t0) else 1
    gt = np.empty(ng + lead)
    g_yaw = np.empty(ng + lead)
    if lead:
        gt[0], g_yaw[0] = g_t0, g_yaw0
    total = 0.0
    for i in range(ng):
        t = gyro[i, 0]
        if n_vert == 0:
            ux, uy, uz = state[6], state[7], state[8]
        else:
            j = np.searchsorted(vert_t, t, side="right")
            if j > 0:
                ux, uy, uz = vert[j - 1, 0], vert[j - 1, 1], vert[j - 1, 2]
            else:
                ux, uy, uz = state[6], state[7], state[8]
        r = ux * gyro[i, 1] + uy * gyro[i, 2] + uz * gyro[i, 3]
        if i > 0:
            dt = t - gyro[i - 1, 0]
        else:
            dt = 0.0 if math.isnan(g_t0) else t - g_t0
        if dt > max_gap:
            dt = 0.0
        total += r * dt
        gt[lead + i], g_yaw[lead + i] = t, g_yaw0 + total
    if n_vert > 0:
        state[6], state[7], state[8] = vert[n_vert - 1, 0], vert[n_vert - 1, 1], vert[n_vert - 1, 2]
    # offset between the gyro yaw and the absolute heading, smoothed on the trusted samples
    tau = tau_gyro if have_gyro else tau_smooth
    n_ct = 0
    ct = np.empty(n_abs)
    cz_re = np.empty(n_abs)
    cz_im = np.empty(n_abs)
    if n_abs > 0:
        state[9] = 1.0
        if have_gyro:
            d = abs_h - np.interp(abs_t, gt, g_yaw)
        else:
            d = abs_h.copy()
        if math.isnan(c_cos):  # the first absolute sample sets it, trusted or not
            c_cos, c_sin = math.cos(d[0]), math.sin(d[0])
        alpha = 1.0 - math.exp(-1.0 / (rate * tau))
        keep = 1.0 - alpha
        y_re, y_im = c_cos, c_sin
        for i in range(n_abs):
            if trusted[i]:
                z_re, z_im = keep * y_re, keep * y_im  # lfilter's delay, then y = z + alpha x
                y_re, y_im = z_re + alpha * math.cos(d[i]), z_im + alpha * math.sin(d[i])
                ct[n_ct], cz_re[n_ct], cz_im[n_ct] = abs_t[i], y_re, y_im
                n_ct += 1
    out = np.full(nq, np.nan)
    if nq > 0 and (have_gyro or n_ct > 0 or not math.isnan(c_cos)):
        if have_gyro:
            out = np.interp(at, gt, g_yaw)
        else:
            out = np.zeros(nq)
        if n_ct > 0 or not math.isnan(c_cos):
            for q in range(nq):
                j = np.searchsorted(ct[:n_ct], at[q], side="right") - 1 if n_ct > 0 else -1
                if j >= 0:
                    out[q] += math.atan2(cz_im[j], cz_re[j])
                else:
                    out[q] += math.atan2(c_sin, c_cos)
    state[3], state[4] = c_cos, c_sin
    if n_ct > 0:
        state[3], state[4], state[5] = cz_re[n_ct - 1], cz_im[n_ct - 1], ct[n_ct - 1]
    if ng > 0:
        state[1], state[2] = gt[ng + lead - 1], g_yaw[ng + lead - 1]
    return out


def _fix_weights(p: np.ndarray, w: np.ndarray, fx: float, fy: float, scale: float, norm: float,
                 lik_out: float) -> tuple[np.ndarray, float, float]:
    """One fix's weighting (``ParticleFilter.update``): each particle's inlier likelihood
    ``norm * exp(scale * d^2)`` at distance ``d`` from the fix (``p[0]``, ``p[1]``), plus the
    outlier's ``lik_out``. Returns the new normalised weights (uniform if they all vanish), the
    inlier evidence ``w . lik_in`` under the old weights and ``w_new . w_new`` (1 / ESS)."""
    n = w.shape[0]
    lik = np.empty(n)
    evidence = 0.0
    for i in range(n):
        dx, dy = p[0, i] - fx, p[1, i] - fy
        lik[i] = math.exp((dx * dx + dy * dy) * scale) * norm
        evidence += w[i] * lik[i]
    out = np.empty(n)
    total = 0.0
    for i in range(n):
        out[i] = w[i] * (lik[i] + lik_out)
        total += out[i]
    ww = 0.0
    for i in range(n):
        out[i] = out[i] / total if total > 0 else 1.0 / n
        ww += out[i] * out[i]
    return out, evidence, ww


def _systematic_indices(w: np.ndarray, u: float) -> np.ndarray:
    """Systematic resampling (``ParticleFilter._maybe_resample``): for each tooth ``i / n + u``
    of the comb, the first index whose cumulative weight reaches it (``np.searchsorted`` on
    ``np.cumsum(w)``), at most ``n - 1``."""
    n = w.shape[0]
    idx = np.empty(n, dtype=np.int64)
    j = 0
    cum = w[0] if n else 0.0
    for i in range(n):
        t = i / n + u
        while j < n and cum < t:
            j += 1
            if j < n:
                cum += w[j]
        idx[i] = min(j, n - 1)
    return idx


def _weighted_moments(p: np.ndarray, w: np.ndarray, cos32: np.ndarray,
                      sin32: np.ndarray) -> tuple[float, float, float, float, float, float, float, float]:
    """The particles' weighted summaries (``ParticleFilter.estimate``): mean x and y, the
    covariance's xx, xy and yy, the weighted sums of the offsets' (float32) cos and sin, the mean
    step scale ``p[3]``."""
    n = w.shape[0]
    mx = my = 0.0
    for i in range(n):
        mx += p[0, i] * w[i]
        my += p[1, i] * w[i]
    sxx = sxy = syy = c = s = scale = 0.0
    for i in range(n):
        dx, dy = p[0, i] - mx, p[1, i] - my
        sxx += dx * w[i] * dx
        sxy += dx * w[i] * dy
        syy += dy * w[i] * dy
        c += np.float64(cos32[i]) * w[i]
        s += np.float64(sin32[i]) * w[i]
        scale += p[3, i] * w[i]
    return mx, my, sxx, sxy, syy, c, s, scale


def _wall_stops(first: np.ndarray, stop: np.ndarray, p: np.ndarray, w: np.ndarray,
                pass_prob: float) -> tuple[np.ndarray, float]:
    """The particles whose path met a wall (``first`` >= 0) moved to their stop point (``stop``,
    into ``p`` in place) and their weight times ``pass_prob``, renormalised
    (``ParticleFilter._stop_at_walls``). Returns the new weights and their squared sum; ``w`` and
    -1 when nothing changes: no particle blocked, or (with ``pass_prob`` < 1) the free ones hold
    under 1 % of the weight."""
    n = w.shape[0]
    blocked = 0
    free = 0.0
    for i in range(n):
        if first[i] >= 0:
            blocked += 1
        else:
            free += w[i]
    if blocked == 0 or (free < 0.01 and pass_prob < 1):
        return w, -1.0
    out = np.empty(n)
    total = 0.0
    for i in range(n):
        if first[i] >= 0:
            p[0, i], p[1, i] = stop[0, i], stop[1, i]
            out[i] = w[i] * pass_prob
        else:
            out[i] = w[i]
        total += out[i]
    ww = 0.0
    for i in range(n):
        out[i] = out[i] / total
        ww += out[i] * out[i]
    return out, ww


def _two_filter_weights(fxy: np.ndarray, fw: np.ndarray, bxy: np.ndarray, bw: np.ndarray, h: float,
                        h_offset: float, h_scale: float, fix_x: float, fix_y: float, fix_sigma: float,
                        outlier_prob: float, outlier_radius: float) -> tuple[np.ndarray, np.ndarray]:
    """The two-filter smoother's weights (:func:`dungeon.tracking.smoother.smooth_walk`): each forward
    particle (``fxy`` (4, n): x, y, heading offset, step scale; weights ``fw``) times the backward
    cloud's Gaussian kernel density at it (bandwidths ``h`` m, ``h_offset`` rad on 2 (1 - cos) of the
    offsets' difference, ``h_scale``; 0: that dimension left out), and each backward particle times the forward cloud's, both divided by
    the fix's likelihood (Gaussian of ``fix_sigma`` plus the uniform outlier; ``fix_sigma`` 0: no
    fix). Each set is normalised to 1/2 (a set whose products all vanish keeps its own weights)."""
    n, m = fw.shape[0], bw.shape[0]
    inv = -0.5 / (h * h)
    inv_o = -1.0 / (h_offset * h_offset) if h_offset > 0 else 0.0
    inv_s = -0.5 / (h_scale * h_scale) if h_scale > 0 else 0.0
    kf = np.zeros(n)
    kb = np.zeros(m)
    for i in range(n):
        xi, yi, oi, si = fxy[0, i], fxy[1, i], fxy[2, i], fxy[3, i]
        for j in range(m):
            dx, dy, ds = xi - bxy[0, j], yi - bxy[1, j], si - bxy[3, j]
            k = math.exp((dx * dx + dy * dy) * inv + (1.0 - math.cos(oi - bxy[2, j])) * inv_o + ds * ds * inv_s)
            kf[i] += bw[j] * k
            kb[j] += fw[i] * k
    lik_out = outlier_prob / (math.pi * outlier_radius * outlier_radius)
    out_f = np.empty(n)
    out_b = np.empty(m)
    for side in range(2):
        xy, w, kern, out = (fxy, fw, kf, out_f) if side == 0 else (bxy, bw, kb, out_b)
        total = 0.0
        for i in range(w.shape[0]):
            lik = 1.0
            if fix_sigma > 0:
                dx, dy = xy[0, i] - fix_x, xy[1, i] - fix_y
                lik = ((1.0 - outlier_prob) / (2.0 * math.pi * fix_sigma * fix_sigma)
                       * math.exp(-0.5 * (dx * dx + dy * dy) / (fix_sigma * fix_sigma)) + lik_out)
            out[i] = w[i] * kern[i] / lik
            total += out[i]
        if total > 0:
            for i in range(w.shape[0]):
                out[i] = 0.5 * out[i] / total
        else:
            total = 0.0
            for i in range(w.shape[0]):
                total += w[i]
            for i in range(w.shape[0]):
                out[i] = 0.5 * w[i] / total
    return out_f, out_b


if njit is not None:
    _cell = njit(cache=True, nogil=True, inline="always")(_cell)
    _radius_at = njit(cache=True, nogil=True, inline="always")(_radius_at)
    _fma32 = njit(cache=True, nogil=True, inline="always")(_fma32)
    _first_wall_hits = first_wall_hits = njit(cache=True, nogil=True)(_first_wall_hits)
    move_particles = njit(cache=True, nogil=True)(_move_particles)
    detect_steps = njit(cache=True, nogil=True)(_detect_steps)
    pdr_headings = njit(cache=True, nogil=True)(_pdr_headings)
    fix_weights = njit(cache=True, nogil=True)(_fix_weights)
    systematic_indices = njit(cache=True, nogil=True)(_systematic_indices)
    weighted_moments = njit(cache=True, nogil=True)(_weighted_moments)
    wall_stops = njit(cache=True, nogil=True)(_wall_stops)
    two_filter_weights = njit(cache=True, nogil=True)(_two_filter_weights)
else:  # pragma: no cover - the same functions run as (slow) Python
    first_wall_hits, move_particles, detect_steps = _first_wall_hits, _move_particles, _detect_steps
    pdr_headings, fix_weights, systematic_indices = _pdr_headings, _fix_weights, _systematic_indices
    weighted_moments, wall_stops, two_filter_weights = _weighted_moments, _wall_stops, _two_filter_weights
