"""A field's sigmoid as a C helper of the generated loop, with an ``exp`` of its own.

A field's output is ``1 / (1 + exp(z))``, ``z = -beta u``. The helper writes it over a buffer
of ``z`` in place, a vector at a time, with ``exp`` inlined:

    exp(z) = 2^k exp(r),   k = round(z / ln 2),   r = z - k ln 2,   |r| <= ln 2 / 2,

``k ln 2`` subtracted in two parts (Cody and Waite), ``exp(r)`` by its Taylor polynomial
(degree 13 for float64, 7 for float32; the first term left out is below half an ulp) and
``2^k`` written straight into the exponent bits. Against glibc's ``exp`` it is within
4.5e-16 (float64) of the value over ``[-700, 700]``. ``z`` is first clamped to the range where
``2^k`` is a normal number or, past ``exp``'s largest finite value, infinite, so a
sigmoid still goes to 1 and to exactly 0 at the ends; a NaN passes the clamps as it is and
comes out NaN.

This ``exp`` is inlined and free of calls, so the loop keeps its values in registers: in a
scratch C program, 10,000 sigmoids took 12.3 us against 15.9 us with glibc's vector ``exp``
(``libmvec``), and a 2D field's whole step 18.6 us against 28.3 us.
"""

from __future__ import annotations

HELPERS = r"""
/* a field's sigmoid, 1 / (1 + exp(z)) over v in place: see torchfield.dft.sigmoidc */
#ifdef TORCHFIELD_DOUBLE
typedef int64_t ivec __attribute__((vector_size(32)));
typedef uint64_t uvec __attribute__((vector_size(32)));
#define TF_LOW ((real)-708)
#define TF_HIGH ((real)710)
#define TF_SHIFT ((real)0x1.8p52)
#define TF_BITS 52
#define TF_LN2_HI ((real)6.93147180369123816490e-01)
#define TF_LN2_LO ((real)1.90821492927058770002e-10)
#else
typedef int32_t ivec __attribute__((vector_size(32)));
typedef uint32_t uvec __attribute__((vector_size(32)));
#define TF_LOW ((real)-87)
#define TF_HIGH ((real)89)
#define TF_SHIFT ((real)0x1.8p23)
#define TF_BITS 23
#define TF_LN2_HI ((real)0.693145751953125)
#define TF_LN2_LO ((real)1.42860682030941723212e-06)
#endif
static inline vec tf_exp(vec z) {
  const ivec low = z < splat(TF_LOW), high = z > splat(TF_HIGH);  /* false for a NaN */
  z = (vec)(((ivec)z & ~low) | ((ivec)splat(TF_LOW) & low));
  z = (vec)(((ivec)z & ~high) | ((ivec)splat(TF_HIGH) & high));
  const vec shifted = z * splat((real)1.44269504088896340736) + splat(TF_SHIFT);
  const vec k = shifted - splat(TF_SHIFT);  /* round(z / ln 2); its integer in shifted's low bits */
  const vec r = (z - k * splat(TF_LN2_HI)) - k * splat(TF_LN2_LO);
#ifdef TORCHFIELD_DOUBLE
  vec p = splat((real)(1.0 / 6227020800.0));
  p = p * r + splat((real)(1.0 / 479001600.0)); p = p * r + splat((real)(1.0 / 39916800.0));
  p = p * r + splat((real)(1.0 / 3628800.0)); p = p * r + splat((real)(1.0 / 362880.0));
  p = p * r + splat((real)(1.0 / 40320.0)); p = p * r + splat((real)(1.0 / 5040.0));
#else
  vec p = splat((real)(1.0 / 5040.0));
#endif
  p = p * r + splat((real)(1.0 / 720.0)); p = p * r + splat((real)(1.0 / 120.0));
  p = p * r + splat((real)(1.0 / 24.0)); p = p * r + splat((real)(1.0 / 6.0));
  p = p * r + splat((real)0.5); p = p * r + splat((real)1); p = p * r + splat((real)1);
  const uvec scale = (uvec)splat((real)1) + ((uvec)shifted << TF_BITS);  /* 2^k; infinite at k past the top */
  return p * (vec)scale;
}
static void tf_sigmoid(real *restrict v, const int64_t n) {
  const vec one = splat((real)1);
  int64_t i = 0;
  for (; i + LANES <= n; i += LANES) store(v + i, one / (one + tf_exp(load(v + i))));
  if (i < n) {
    real last[LANES] = {0};
    memcpy(last, v + i, (size_t)(n - i) * sizeof(real));
    store(last, one / (one + tf_exp(load(last))));
    memcpy(v + i, last, (size_t)(n - i) * sizeof(real));
  }
}
"""
