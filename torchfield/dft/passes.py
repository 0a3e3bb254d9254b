"""The two passes of a separable 2D kernel as C helpers of the generated loop.

A plane holds ``rows`` rows of ``cp`` values, ``cp`` a whole number of vectors (a row of the
field and then padding). Down the columns,

    out[r][c] = sum_j w[j] x[r + j - up][c],

four output rows at a time, so that each vector loaded from a row of ``x`` is used by all four
(the pass is bound by its multiplies, not its loads). An output row adds only the rows within
its reach, so a NaN or an infinity reaches only the outputs within the kernel's reach (the
stacked step's dense matrices, where it uses them, spread one over a whole row or column).
Along the rows, each row is copied once with its wrapped (or zero) margins and summed eight
vectors at a time, the taps in order (the row's last vectors in two partial sums). Rows
outside a finite field read a row of zeros. These are the sums the stacked step computes;
only the rounding of fused multiply-adds and of the order of a few sums differs.
"""

from __future__ import annotations

HELPERS = r"""
/* down the columns of planes rows x cp: see torchfield.dft.passes */
static void tf_down(const real *restrict x, real *restrict out, const int64_t rows, const int64_t cp,
                    const real *restrict w, const int64_t up, const int64_t down, const int circular,
                    const real *restrict zero) {
  const int64_t taps = up + down + 1, nv = cp / LANES;
  real wp[taps + 6];
  const real *from[taps + 3];
  for (int64_t j = 0; j < taps + 6; j++) wp[j] = j >= 3 && j < taps + 3 ? w[j - 3] : (real)0;
  for (int64_t r0 = 0; r0 < rows; r0 += 4) {
    const int64_t q4 = rows - r0 < 4 ? rows - r0 : 4, reads = q4 - 1 + taps;
    for (int64_t t = 0; t < reads; t++) {
      int64_t k = r0 - up + t;
      if (circular) { k %= rows; if (k < 0) k += rows; }
      from[t] = k >= 0 && k < rows ? x + k * cp : zero;
    }
    for (int64_t v = 0; v < nv; v += 2) {
      const int64_t o = v * LANES, second = v + 1 < nv ? LANES : 0;
      vec a00 = {0}, a01 = {0}, a10 = {0}, a11 = {0}, a20 = {0}, a21 = {0}, a30 = {0}, a31 = {0};
      for (int64_t t = 0; t < reads; t++) {
        const vec x0 = load(from[t] + o), x1 = load(from[t] + o + second);
        if (t >= 3 && t < taps) {  /* a row every output row reads */
          const vec w0 = splat(wp[t + 3]), w1 = splat(wp[t + 2]), w2 = splat(wp[t + 1]), w3 = splat(wp[t]);
          a00 = a00 + w0 * x0; a01 = a01 + w0 * x1; a10 = a10 + w1 * x0; a11 = a11 + w1 * x1;
          a20 = a20 + w2 * x0; a21 = a21 + w2 * x1; a30 = a30 + w3 * x0; a31 = a31 + w3 * x1;
        } else {  /* near the block's first or last rows: only the outputs whose reach holds row t */
          if (t < taps) { const vec w0 = splat(wp[t + 3]); a00 = a00 + w0 * x0; a01 = a01 + w0 * x1; }
          if (t >= 1 && t - 1 < taps) { const vec w1 = splat(wp[t + 2]); a10 = a10 + w1 * x0; a11 = a11 + w1 * x1; }
          if (t >= 2 && t - 2 < taps) { const vec w2 = splat(wp[t + 1]); a20 = a20 + w2 * x0; a21 = a21 + w2 * x1; }
          if (t >= 3 && t - 3 < taps) { const vec w3 = splat(wp[t]); a30 = a30 + w3 * x0; a31 = a31 + w3 * x1; }
        }
      }
      real *p = out + r0 * cp + o;
      store(p, a00); if (second) store(p + LANES, a01);
      if (q4 > 1) { store(p + cp, a10); if (second) store(p + cp + LANES, a11); }
      if (q4 > 2) { store(p + 2 * cp, a20); if (second) store(p + 2 * cp + LANES, a21); }
      if (q4 > 3) { store(p + 3 * cp, a30); if (second) store(p + 3 * cp + LANES, a31); }
    }
  }
}

/* along the rows: out[r][c] = sum_j w[j] x[r][c + j - left], each row of cols values (stride cp) */
static void tf_along(const real *restrict x, real *restrict out, const int64_t rows, const int64_t cols,
                     const int64_t cp, const real *restrict w, const int64_t left, const int64_t right,
                     const int circular, real *restrict pad) {
  const int64_t taps = left + right + 1, nv = cp / LANES;
  for (int64_t r = 0; r < rows; r++) {
    const real *row = x + r * cp;
    for (int64_t i = 0; i < left; i++) pad[i] = circular ? row[cols - left + i] : (real)0;
    for (int64_t i = 0; i < cols; i++) pad[left + i] = row[i];
    for (int64_t i = 0; i < right; i++) pad[left + cols + i] = circular ? row[i] : (real)0;
    for (int64_t i = left + cols + right; i < cp + taps; i++) pad[i] = 0;
    real *dst = out + r * cp;
    int64_t v = 0;
    for (; v + 8 <= nv; v += 8) {
      vec a0 = {0}, a1 = {0}, a2 = {0}, a3 = {0}, a4 = {0}, a5 = {0}, a6 = {0}, a7 = {0};
      const real *p = pad + v * LANES;
      for (int64_t j = 0; j < taps; j++) {
        const vec wj = splat(w[j]);
        a0 = a0 + wj * load(p + j); a1 = a1 + wj * load(p + j + LANES);
        a2 = a2 + wj * load(p + j + 2 * LANES); a3 = a3 + wj * load(p + j + 3 * LANES);
        a4 = a4 + wj * load(p + j + 4 * LANES); a5 = a5 + wj * load(p + j + 5 * LANES);
        a6 = a6 + wj * load(p + j + 6 * LANES); a7 = a7 + wj * load(p + j + 7 * LANES);
      }
      real *q = dst + v * LANES;
      store(q, a0); store(q + LANES, a1); store(q + 2 * LANES, a2); store(q + 3 * LANES, a3);
      store(q + 4 * LANES, a4); store(q + 5 * LANES, a5); store(q + 6 * LANES, a6); store(q + 7 * LANES, a7);
    }
    for (; v + 4 <= nv; v += 4) {
      vec a0 = {0}, a1 = {0}, a2 = {0}, a3 = {0};
      const real *p = pad + v * LANES;
      for (int64_t j = 0; j < taps; j++) {
        const vec wj = splat(w[j]);
        a0 = a0 + wj * load(p + j); a1 = a1 + wj * load(p + j + LANES);
        a2 = a2 + wj * load(p + j + 2 * LANES); a3 = a3 + wj * load(p + j + 3 * LANES);
      }
      real *q = dst + v * LANES;
      store(q, a0); store(q + LANES, a1); store(q + 2 * LANES, a2); store(q + 3 * LANES, a3);
    }
    for (; v < nv; v++) {
      vec a0 = {0}, a1 = {0};
      const real *p = pad + v * LANES;
      int64_t j = 0;
      for (; j + 1 < taps; j += 2) { a0 = a0 + splat(w[j]) * load(p + j); a1 = a1 + splat(w[j + 1]) * load(p + j + 1); }
      if (j < taps) a0 = a0 + splat(w[j]) * load(p + j);
      store(dst + v * LANES, a0 + a1);
    }
  }
}
"""
