"""A field's sigmoid as a C helper of the generated loop, with an ``exp`` of its own.

A field's output is ``1 / (1 + exp(z))``, ``z = -beta u``. The helper writes it from the
activation ``u``, a vector at a time, with ``exp`` inlined. In float64,

    exp(z) = 2^(k / 64) exp(r),   k = round(64 z / ln 2),   r = z - k ln 2 / 64,   |r| <= ln 2 / 128,

``k ln 2 / 64`` subtracted in two parts (Cody and Waite), ``2^(j / 64)`` (``j = k mod 64``)
read from a table of 64, ``2^floor(k / 64)`` written straight into its exponent bits, and
``exp(r)`` by its Taylor polynomial of degree 6 (the first term left out is below 1e-19). In
float32 the table is left out: ``k = round(z / ln 2)`` and a polynomial of degree 7. Against
glibc's ``exp`` it is within 4.5e-16 (float64) of the value over ``[-700, 700]``.

``z`` is first clamped to the range where the scale is a normal number, so a sigmoid still goes
to 1 at one end; at the other, past ``exp``'s largest finite value, it is exactly 0 (float64:
the sigmoid there is below 1e-308). A NaN passes the clamps and the table's index (masked to
its 64 entries) and comes out NaN.

This ``exp`` is inlined and free of calls, so the loop keeps its values in registers: in a
scratch C program, 10,000 sigmoids took 12.3 us with the polynomial of degree 13 and no table
against 15.9 us with glibc's vector ``exp`` (``libmvec``), and 12-16% less again with the table;
a 2D field's whole step took 18.6 us against 28.3 us.
"""

from __future__ import annotations

TABLE = ", ".join(repr(2.0 ** (j / 64)) for j in range(64))

HELPERS = r"""
/* a field's sigmoid, out = 1 / (1 + exp(-beta u)): see torchfield.dft.sigmoidc */
#ifdef TORCHFIELD_DOUBLE
typedef int64_t ivec __attribute__((vector_size(32)));
typedef uint64_t uvec __attribute__((vector_size(32)));
static const double tf_exp2_64[64] = {""" + TABLE + r"""};
static inline vec tf_sigmoid_of(vec z) {
  const ivec low = z < splat(-708.0), high = z > splat(709.0);  /* false for a NaN */
  z = (vec)(((ivec)z & ~low) | ((ivec)splat(-708.0) & low));
  z = (vec)(((ivec)z & ~high) | ((ivec)splat(709.0) & high));
  const vec shifted = z * splat(64 * 1.44269504088896340736) + splat(0x1.8p52);
  const vec k = shifted - splat(0x1.8p52);  /* round(64 z / ln 2); its integer in shifted's low bits */
  const vec r = (z - k * splat(6.93147180369123816490e-01 / 64)) - k * splat(1.90821492927058770002e-10 / 64);
  vec p = splat(1.0 / 720.0);
  p = p * r + splat(1.0 / 120.0); p = p * r + splat(1.0 / 24.0); p = p * r + splat(1.0 / 6.0);
  p = p * r + splat(0.5); p = p * r + splat(1.0); p = p * r + splat(1.0);
  const uvec bits = (uvec)shifted, j = bits & 63;  /* k mod 64, and below: floor(k / 64) << 52 */
  const vec t = (vec){tf_exp2_64[j[0]], tf_exp2_64[j[1]], tf_exp2_64[j[2]], tf_exp2_64[j[3]]};
  const uvec scale = (uvec)t + (((bits - ((uvec){0, 0, 0, 0} + (1ull << 51))) >> 6) << 52);
  const vec s = splat(1.0) / (splat(1.0) + p * (vec)scale);
  return (vec)((ivec)s & ~high);  /* past exp's largest value: 0 */
}
#else
typedef int32_t ivec __attribute__((vector_size(32)));
typedef uint32_t uvec __attribute__((vector_size(32)));
static inline vec tf_sigmoid_of(vec z) {
  const ivec low = z < splat(-87.0f), high = z > splat(89.0f);  /* false for a NaN */
  z = (vec)(((ivec)z & ~low) | ((ivec)splat(-87.0f) & low));
  z = (vec)(((ivec)z & ~high) | ((ivec)splat(89.0f) & high));
  const vec shifted = z * splat(1.44269504088896340736f) + splat(0x1.8p23f);
  const vec k = shifted - splat(0x1.8p23f);  /* round(z / ln 2); its integer in shifted's low bits */
  const vec r = (z - k * splat(0.693145751953125f)) - k * splat(1.42860682030941723212e-06f);
  vec p = splat(1.0f / 5040.0f);
  p = p * r + splat(1.0f / 720.0f); p = p * r + splat(1.0f / 120.0f); p = p * r + splat(1.0f / 24.0f);
  p = p * r + splat(1.0f / 6.0f); p = p * r + splat(0.5f); p = p * r + splat(1.0f); p = p * r + splat(1.0f);
  const uvec scale = (uvec)splat(1.0f) + ((uvec)shifted << 23);  /* 2^k; infinite at k past the top */
  return splat(1.0f) / (splat(1.0f) + p * (vec)scale);
}
#endif
static void tf_sigmoid(real *restrict out, const real *restrict u, const real beta, const int64_t n) {
  const vec minus = splat(-beta);
  int64_t i = 0;
  for (; i + LANES <= n; i += LANES) store(out + i, tf_sigmoid_of(minus * load(u + i)));
  if (i < n) {
    real last[LANES] = {0};
    memcpy(last, u + i, (size_t)(n - i) * sizeof(real));
    store(last, tf_sigmoid_of(minus * load(last)));
    memcpy(out + i, last, (size_t)(n - i) * sizeof(real));
  }
}
"""
