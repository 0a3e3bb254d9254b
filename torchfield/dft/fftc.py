"""Fast Fourier transforms as generated C, for the ``KernelFFT`` element of the C loop.

A transform runs along the first axis of a pair of planes (real and imaginary parts, each
``n`` rows of ``w`` contiguous values), so that every butterfly is a few vector operations
across the ``w`` columns. It is Stockham's self-sorting form: each stage of radix ``p`` reads
one pair of planes and writes the other,

    y[p q + t] = w_n^(q t) sum_r x[q + r m] w_p^(r t),   m = n / (p s),

for the blocks ``q < m`` of ``s`` rows (``s`` the product of the radices before), ``w_k`` the
root ``exp(sign 2 pi i / k)``. The radices are 4, 2, 3 and 5, then any other prime factor by
its own sum of ``p`` terms. The twiddles are constants of the source.

A whole-field kernel ``K`` (real and even in each dimension, as cosivina's are) is applied by
:func:`convolve`'s C form: the transform of the columns of a real field two at a time (one as
the real part, one as the imaginary), their spectra separated by the symmetry of a real
sequence's transform, transposed, transformed along the rows, multiplied by the kernel's
spectrum (real), and back the same way. It gives the circular convolution that
``irfft2(rfft2(x) * rfft2(K))`` gives, to rounding. Two real fields with one such kernel go
together as the real and imaginary parts of one complex field (:func:`convolve_pair`).
"""

from __future__ import annotations

import functools
import math

import torch

LANES_OF = {"double": 4, "float": 8}  # values in the header's 32-byte ``vec``


def factors(n: int) -> list[int]:
    """The radices of a transform of length ``n``: fours, then a two, then odd primes rising."""
    out, rest = [], n
    while rest % 4 == 0:
        out.append(4)
        rest //= 4
    if rest % 2 == 0:
        out.append(2)
        rest //= 2
    p = 3
    while rest > 1:
        while rest % p == 0:
            out.append(p)
            rest //= p
        p += 2
    return out


def padded(n: int, real: str) -> int:
    """``n`` rounded up to whole vectors of ``real``."""
    lanes = LANES_OF[real]
    return -(-n // lanes) * lanes


def _numbers(values: list[float]) -> str:
    return "{" + ", ".join(repr(v) for v in values) + "}" if values else "{0}"


@functools.cache
def transform(name: str, n: int, sign: int) -> tuple[str, list[tuple[int, int, int, str]]]:
    """The twiddle tables of a transform of length ``n`` (C declarations, named from ``name``)
    and its stages ``(p, m, s, table)``; the result is in the second pair of planes where the
    number of stages is odd."""
    declarations, stages = [], []
    rest, s = n, 1
    for k, p in enumerate(factors(n)):
        m = rest // p
        re, im = [], []
        for q in range(m):
            for t in range(1, p):
                angle = sign * 2 * math.pi * q * t / rest
                re.append(math.cos(angle))
                im.append(math.sin(angle))
        table = f"{name}_{k}"
        declarations.append(f"static const real {table}r[] = {_numbers(re)};\n"
                            f"static const real {table}i[] = {_numbers(im)};")
        stages.append((p, m, s, table))
        rest, s = m, s * p
    return "\n".join(declarations), stages


def calls(stages: list[tuple[int, int, int, str]], width: str, a: tuple[str, str], b: tuple[str, str],
          sign: int, mul: str | None = None) -> tuple[str, tuple[str, str]]:
    """The C calls of ``stages`` on planes ``width`` wide, starting in the pair ``a`` with ``b``
    as the other, the last stage's outputs times the table ``mul`` where one is given; returns
    the calls and the pair holding the result."""
    lines, now, other = [], a, b
    for i, (p, m, s, table) in enumerate(stages):
        scaled = mul is not None and i == len(stages) - 1
        lines.append(f"fft_stage{'_scaled' if scaled else ''}({p}, {m}, {s}, {width}, {now[0]}, {now[1]}, "
                     f"{other[0]}, {other[1]}, {table}r, {table}i, {sign}{', ' + mul if scaled else ''});")
        now, other = other, now
    return "\n    ".join(lines), now


HELPERS = r"""
/* one Stockham stage of radix P over planes of W columns: see torchfield.dft.fftc; scaled, each
   output times the table mul at its place (the spectrum product, in the last stage before it) */
static inline __attribute__((always_inline)) void fft_stage_of(
    const int P, const int m, const int s, const int64_t W, const real *restrict xr, const real *restrict xi,
    real *restrict yr, real *restrict yi, const real *restrict twr, const real *restrict twi, const int sign,
    const real *restrict mul, const int scaled) {
  const int64_t B = (int64_t)s * W;
  for (int q = 0; q < m; q++) {
    const real *wr = twr + q * (P - 1), *wi = twi + q * (P - 1);
#define IN(r) ((int64_t)(q + (r) * m) * B + k)
#define OUT(t) ((int64_t)(P * q + (t)) * B + k)
#define PUT(y, o, v) store(y + (o), scaled ? (v) * load(mul + (o)) : (v))
#define TURN(t, ar, ai, c, d) PUT(yr, OUT(t), ar * c - ai * d); PUT(yi, OUT(t), ar * d + ai * c)
    if (P == 2) {
      const vec c = splat(wr[0]), d = splat(wi[0]);
      for (int64_t k = 0; k < B; k += LANES) {
        const vec a0r = load(xr + IN(0)), a0i = load(xi + IN(0)), a1r = load(xr + IN(1)), a1i = load(xi + IN(1));
        PUT(yr, OUT(0), a0r + a1r); PUT(yi, OUT(0), a0i + a1i);
        const vec tr = a0r - a1r, ti = a0i - a1i;
        TURN(1, tr, ti, c, d);
      }
    } else if (P == 3) {
      const vec c1 = splat(wr[0]), d1 = splat(wi[0]), c2 = splat(wr[1]), d2 = splat(wi[1]);
      const real h = (real)sign * (real)0.86602540378443864676;
      for (int64_t k = 0; k < B; k += LANES) {
        const vec a0r = load(xr + IN(0)), a0i = load(xi + IN(0)), a1r = load(xr + IN(1)), a1i = load(xi + IN(1));
        const vec a2r = load(xr + IN(2)), a2i = load(xi + IN(2));
        const vec pr = a1r + a2r, pi = a1i + a2i, mr = a1r - a2r, mi = a1i - a2i;
        PUT(yr, OUT(0), a0r + pr); PUT(yi, OUT(0), a0i + pi);
        const vec ur = a0r - (real)0.5 * pr, ui = a0i - (real)0.5 * pi, vr = -h * mi, vi = h * mr;
        const vec t1r = ur + vr, t1i = ui + vi, t2r = ur - vr, t2i = ui - vi;
        TURN(1, t1r, t1i, c1, d1); TURN(2, t2r, t2i, c2, d2);
      }
    } else if (P == 4) {
      const vec c1 = splat(wr[0]), d1 = splat(wi[0]), c2 = splat(wr[1]), d2 = splat(wi[1]);
      const vec c3 = splat(wr[2]), d3 = splat(wi[2]);
      const real g = (real)sign;
      for (int64_t k = 0; k < B; k += LANES) {
        const vec a0r = load(xr + IN(0)), a0i = load(xi + IN(0)), a1r = load(xr + IN(1)), a1i = load(xi + IN(1));
        const vec a2r = load(xr + IN(2)), a2i = load(xi + IN(2)), a3r = load(xr + IN(3)), a3i = load(xi + IN(3));
        const vec s02r = a0r + a2r, s02i = a0i + a2i, d02r = a0r - a2r, d02i = a0i - a2i;
        const vec s13r = a1r + a3r, s13i = a1i + a3i, d13r = a1r - a3r, d13i = a1i - a3i;
        const vec jr = -g * d13i, ji = g * d13r;
        PUT(yr, OUT(0), s02r + s13r); PUT(yi, OUT(0), s02i + s13i);
        const vec t1r = d02r + jr, t1i = d02i + ji, t2r = s02r - s13r, t2i = s02i - s13i;
        const vec t3r = d02r - jr, t3i = d02i - ji;
        TURN(1, t1r, t1i, c1, d1); TURN(2, t2r, t2i, c2, d2); TURN(3, t3r, t3i, c3, d3);
      }
    } else if (P == 5) {
      const vec c1 = splat(wr[0]), d1 = splat(wi[0]), c2 = splat(wr[1]), d2 = splat(wi[1]);
      const vec c3 = splat(wr[2]), d3 = splat(wi[2]), c4 = splat(wr[3]), d4 = splat(wi[3]);
      const real k1 = (real)0.30901699437494742410, k2 = (real)-0.80901699437494742410;
      const real s1 = (real)sign * (real)0.95105651629515357212, s2 = (real)sign * (real)0.58778525229247312917;
      for (int64_t k = 0; k < B; k += LANES) {
        const vec a0r = load(xr + IN(0)), a0i = load(xi + IN(0));
        const vec b1r = load(xr + IN(1)), b1i = load(xi + IN(1)), b4r = load(xr + IN(4)), b4i = load(xi + IN(4));
        const vec b2r = load(xr + IN(2)), b2i = load(xi + IN(2)), b3r = load(xr + IN(3)), b3i = load(xi + IN(3));
        const vec p1r = b1r + b4r, p1i = b1i + b4i, m1r = b1r - b4r, m1i = b1i - b4i;
        const vec p2r = b2r + b3r, p2i = b2i + b3i, m2r = b2r - b3r, m2i = b2i - b3i;
        PUT(yr, OUT(0), a0r + p1r + p2r); PUT(yi, OUT(0), a0i + p1i + p2i);
        const vec u1r = a0r + k1 * p1r + k2 * p2r, u1i = a0i + k1 * p1i + k2 * p2i;
        const vec u2r = a0r + k2 * p1r + k1 * p2r, u2i = a0i + k2 * p1i + k1 * p2i;
        const vec v1r = -(s1 * m1i + s2 * m2i), v1i = s1 * m1r + s2 * m2r;
        const vec v2r = -(s2 * m1i - s1 * m2i), v2i = s2 * m1r - s1 * m2r;
        const vec t1r = u1r + v1r, t1i = u1i + v1i, t4r = u1r - v1r, t4i = u1i - v1i;
        const vec t2r = u2r + v2r, t2i = u2i + v2i, t3r = u2r - v2r, t3i = u2i - v2i;
        TURN(1, t1r, t1i, c1, d1); TURN(2, t2r, t2i, c2, d2); TURN(3, t3r, t3i, c3, d3); TURN(4, t4r, t4i, c4, d4);
      }
    } else { /* any other prime: its P sums of P terms */
      for (int64_t k = 0; k < B; k += LANES) {
        for (int t = 0; t < P; t++) {
          vec sr = {0}, si = {0};
          for (int r = 0; r < P; r++) {
            const double angle = sign * 6.283185307179586476925 * (double)((r * t) % P) / P;
            const real c = (real)cos(angle), d = (real)sin(angle);
            const vec ar = load(xr + IN(r)), ai = load(xi + IN(r));
            sr = sr + ar * c - ai * d; si = si + ar * d + ai * c;
          }
          if (t == 0) { PUT(yr, OUT(0), sr); PUT(yi, OUT(0), si); }
          else { const vec c = splat(wr[t - 1]), d = splat(wi[t - 1]); TURN(t, sr, si, c, d); }
        }
      }
    }
#undef IN
#undef OUT
#undef TURN
#undef PUT
  }
}

static void fft_stage(const int P, const int m, const int s, const int64_t W, const real *restrict xr,
                      const real *restrict xi, real *restrict yr, real *restrict yi, const real *restrict twr,
                      const real *restrict twi, const int sign) {
  fft_stage_of(P, m, s, W, xr, xi, yr, yi, twr, twi, sign, 0, 0);
}

static void fft_stage_scaled(const int P, const int m, const int s, const int64_t W, const real *restrict xr,
                             const real *restrict xi, real *restrict yr, real *restrict yi, const real *restrict twr,
                             const real *restrict twi, const int sign, const real *restrict mul) {
  fft_stage_of(P, m, s, W, xr, xi, yr, yi, twr, twi, sign, mul, 1);
}

/* dst[c * ds + r] = src[r * ss + c] for r < rows, c < cols (whole vectors of each) */
static void fft_transpose(const real *restrict src, const int64_t rows, const int64_t cols, const int64_t ss,
                          real *restrict dst, const int64_t ds) {
#if (defined(__clang__) || __GNUC__ >= 12) && defined(TORCHFIELD_DOUBLE)
  for (int64_t r = 0; r < rows; r += 4) for (int64_t c = 0; c < cols; c += 4) {
    const vec a0 = load(src + (r + 0) * ss + c), a1 = load(src + (r + 1) * ss + c);
    const vec a2 = load(src + (r + 2) * ss + c), a3 = load(src + (r + 3) * ss + c);
    const vec t0 = __builtin_shufflevector(a0, a1, 0, 4, 2, 6), t1 = __builtin_shufflevector(a0, a1, 1, 5, 3, 7);
    const vec t2 = __builtin_shufflevector(a2, a3, 0, 4, 2, 6), t3 = __builtin_shufflevector(a2, a3, 1, 5, 3, 7);
    store(dst + (c + 0) * ds + r, __builtin_shufflevector(t0, t2, 0, 1, 4, 5));
    store(dst + (c + 1) * ds + r, __builtin_shufflevector(t1, t3, 0, 1, 4, 5));
    store(dst + (c + 2) * ds + r, __builtin_shufflevector(t0, t2, 2, 3, 6, 7));
    store(dst + (c + 3) * ds + r, __builtin_shufflevector(t1, t3, 2, 3, 6, 7));
  }
#else
  for (int64_t r = 0; r < rows; r++) for (int64_t c = 0; c < cols; c++) dst[c * ds + r] = src[r * ss + c];
#endif
}
"""


def convolve(name: str, rows: int, cols: int, real: str, x: str, out: str, spectrum: str,
             planes: list[str]) -> tuple[str, str]:
    """The C statements that write to ``out`` the circular convolution of the real field at
    ``x`` (``rows`` x ``cols``) with an even kernel whose spectrum, divided by ``rows * cols``,
    is at ``spectrum`` as ``[fx][fy]`` (``cols`` rows of ``padded(rows // 2 + 1)``, column
    ``fy`` of row ``fx`` holding ``K(fy, fx)``); ``planes`` names six scratch buffers of
    :func:`plane_cells` values. Returns the twiddle declarations and the statements."""
    half = (cols + 1) // 2  # the columns paired: x[:, j] + i x[:, j + half]
    w, f, cp = padded(half, real), padded(rows // 2 + 1, real), padded(cols, real)
    ky = rows // 2
    zr, zi, yr, yi, sr, si = planes
    fy_decl, fy = transform(f"{name}_fy", rows, -1)
    by_decl, by = transform(f"{name}_by", rows, 1)
    fx_decl, fx = transform(f"{name}_fx", cols, -1)
    bx_decl, bx = transform(f"{name}_bx", cols, 1)
    forward_y, (ar, ai) = calls(fy, str(w), (zr, zi), (yr, yi), -1)
    # the transposed planes [x][fy] live in the y pair, their other in the z pair
    tr, ti = yr, yi
    forward_x, (br, bi) = calls(fx, str(f), (tr, ti), (zr, zi), -1, spectrum)  # times the kernel's spectrum
    if not fx:  # one column: no stage to multiply in
        forward_x = (f"for (int64_t i = 0; i < {cols * f}; i++) {{ {br}[i] *= {spectrum}[i]; "
                     f"{bi}[i] *= {spectrum}[i]; }}")
    other = (zr, zi) if br == tr else (tr, ti)
    backward_x, (er, ei) = calls(bx, str(f), (br, bi), other, 1)
    backward_y, (gr, gi) = calls(by, str(w), (zr, zi), (yr, yi), 1)
    code = f"""{{
    const real *restrict X = {x};
    real *restrict Y = {out};
    for (int64_t r = 0; r < {rows}; r++) {{
      const real *row = X + r * {cols};
      for (int64_t j = 0; j < {half}; j++) {zr}[r * {w} + j] = row[j];
      for (int64_t j = 0; j < {cols - half}; j++) {zi}[r * {w} + j] = row[{half} + j];
      for (int64_t j = {cols - half}; j < {w}; j++) {zi}[r * {w} + j] = 0;
      for (int64_t j = {half}; j < {w}; j++) {zr}[r * {w} + j] = 0;
    }}
    {forward_y}
    for (int64_t f = 0; f < {f}; f++) {{  /* the spectra of columns j and j + {half}, row fy = f */
      real *restrict pr = {sr} + f * {cp}, *restrict pi = {si} + f * {cp};
      if (f > {ky}) {{ for (int64_t c = 0; c < {cp}; c++) {{ pr[c] = 0; pi[c] = 0; }} continue; }}
      const int64_t g = f == 0 ? 0 : {rows} - f;
      const real *ur = {ar} + f * {w}, *ui = {ai} + f * {w}, *vr = {ar} + g * {w}, *vi = {ai} + g * {w};
      for (int64_t j = 0; j < {half}; j++) {{
        pr[j] = (real)0.5 * (ur[j] + vr[j]); pi[j] = (real)0.5 * (ui[j] - vi[j]);
      }}
      for (int64_t j = 0; j < {cols - half}; j++) {{
        pr[{half} + j] = (real)0.5 * (ui[j] + vi[j]); pi[{half} + j] = (real)-0.5 * (ur[j] - vr[j]);
      }}
      for (int64_t c = {cols}; c < {cp}; c++) {{ pr[c] = 0; pi[c] = 0; }}
    }}
    fft_transpose({sr}, {f}, {cp}, {cp}, {tr}, {f}); fft_transpose({si}, {f}, {cp}, {cp}, {ti}, {f});
    {forward_x}
    {backward_x}
    fft_transpose({er}, {cp}, {f}, {f}, {sr}, {cp}); fft_transpose({ei}, {cp}, {f}, {f}, {si}, {cp});
    for (int64_t f = 0; f < {rows}; f++) {{  /* column j + i column j + {half}, each Hermitian in fy */
      real *restrict pr = {zr} + f * {w}, *restrict pi = {zi} + f * {w};
      const int direct = f <= {ky}, mirror = !direct && {rows} - f <= {ky};
      if (!direct && !mirror) {{ for (int64_t j = 0; j < {w}; j++) {{ pr[j] = 0; pi[j] = 0; }} continue; }}
      const int64_t g = direct ? f : {rows} - f;
      const real s = direct ? (real)1 : (real)-1;
      const real *ur = {sr} + g * {cp}, *ui = {si} + g * {cp};
      for (int64_t j = 0; j < {cols - half}; j++) {{
        pr[j] = ur[j] - s * ui[{half} + j]; pi[j] = s * ui[j] + ur[{half} + j];
      }}
      for (int64_t j = {cols - half}; j < {half}; j++) {{ pr[j] = ur[j]; pi[j] = s * ui[j]; }}
      for (int64_t j = {half}; j < {w}; j++) {{ pr[j] = 0; pi[j] = 0; }}
    }}
    {backward_y}
    for (int64_t r = 0; r < {rows}; r++) {{
      real *row = Y + r * {cols};
      for (int64_t j = 0; j < {half}; j++) row[j] = {gr}[r * {w} + j];
      for (int64_t j = 0; j < {cols - half}; j++) row[{half} + j] = {gi}[r * {w} + j];
    }}
  }}"""
    return "\n".join([fy_decl, by_decl, fx_decl, bx_decl]), code


def plane_cells(rows: int, cols: int, real: str) -> int:
    """The values of each scratch plane :func:`convolve` uses."""
    w, f, cp = padded((cols + 1) // 2, real), padded(rows // 2 + 1, real), padded(cols, real)
    return max(rows * w, cp * f, f * cp) + LANES_OF[real]


def _spectrum(fft: torch.Tensor, rows: int, cols: int, fys: int) -> torch.Tensor:
    """``(B, fys, cols)``: ``K(fy, fx)`` for ``fy < fys`` and every ``fx``, divided by
    ``rows * cols``, from ``rfft2`` of the kernel ``(B, rows, cols // 2 + 1)``; the kernel being
    even, its spectrum is real, and the imaginary parts (rounding) are dropped."""
    half = fft.shape[-1]
    fx = torch.arange(cols)
    fy = torch.arange(fys)
    low = fx < half
    # K(fy, fx) for fx past the half from the conjugate symmetry of a real kernel's transform
    direct = fft[:, fy[:, None], torch.where(low, fx, 0)[None, :]]
    mirrored = fft[:, (-fy[:, None]) % rows, torch.where(low, 0, (cols - fx) % cols)[None, :]].conj()
    return torch.where(low[None, None, :], direct, mirrored).real / (rows * cols)


def spectrum_rows(fft: torch.Tensor, rows: int, cols: int, real: str) -> torch.Tensor:
    """The table :func:`convolve` reads, from ``rfft2`` of the kernel ``(B, rows, cols // 2 + 1)``:
    ``(B, cols * padded(rows // 2 + 1))``, ``K(fy, fx)`` at ``[fx][fy]``, divided by ``rows * cols``."""
    f = padded(rows // 2 + 1, real)
    full = _spectrum(fft, rows, cols, rows // 2 + 1)
    table = full.new_zeros(fft.shape[0], cols, f)
    table[:, :, : rows // 2 + 1] = full.transpose(1, 2)
    return table.reshape(fft.shape[0], cols * f).contiguous()


def convolve_pair(name: str, rows: int, cols: int, real: str, x: tuple[str, str], out: tuple[str, str],
                  spectrum: str, planes: list[str]) -> tuple[str, str]:
    """The C statements that write to ``out`` the circular convolutions of the two real fields
    at ``x`` with one even kernel: as ``x[0] + i x[1]``, whose transform times the kernel's
    (real) spectrum transforms back to ``out[0] + i out[1]``. There is no pairing of columns to
    undo, so it takes no more transforms than two real fields and fewer passes. ``rows`` and
    ``cols`` are whole numbers of vectors; ``spectrum`` is ``[fx][fy]`` over every frequency
    (:func:`spectrum_full`); ``planes`` names four scratch buffers of ``rows * cols`` values."""
    fy_decl, fy = transform(f"{name}_fy", rows, -1)
    by_decl, by = transform(f"{name}_by", rows, 1)
    fx_decl, fx = transform(f"{name}_fx", cols, -1)
    bx_decl, bx = transform(f"{name}_bx", cols, 1)
    a, b = (planes[0], planes[1]), (planes[2], planes[3])
    other = {a: b, b: a}
    first, _ = calls(fy[:1], str(cols), x, a, -1)  # the first stage reads the fields themselves
    lines = [first]
    rest, now = calls(fy[1:], str(cols), a, b, -1)
    lines.append(rest)
    turned = other[now]
    lines.append(f"fft_transpose({now[0]}, {rows}, {cols}, {cols}, {turned[0]}, {rows}); "
                 f"fft_transpose({now[1]}, {rows}, {cols}, {cols}, {turned[1]}, {rows});")
    forward, now = calls(fx, str(rows), turned, other[turned], -1, spectrum)  # times the kernel's spectrum
    lines.append(forward)
    backward, now = calls(bx, str(rows), now, other[now], 1)
    lines.append(backward)
    turned = other[now]
    lines.append(f"fft_transpose({now[0]}, {cols}, {rows}, {rows}, {turned[0]}, {cols}); "
                 f"fft_transpose({now[1]}, {cols}, {rows}, {rows}, {turned[1]}, {cols});")
    rest, now = calls(by[:-1], str(cols), turned, other[turned], 1)
    lines.append(rest)
    lines.append(calls(by[-1:], str(cols), now, out, 1)[0])  # the last stage writes the outputs themselves
    code = "{\n    " + "\n    ".join(line for line in lines if line) + "\n  }"
    return "\n".join([fy_decl, by_decl, fx_decl, bx_decl]), code


def spectrum_full(fft: torch.Tensor, rows: int, cols: int) -> torch.Tensor:
    """The table :func:`convolve_pair` reads, from ``rfft2`` of an even kernel
    ``(B, rows, cols // 2 + 1)``: ``(B, cols * rows)``, ``K(fy, fx)`` at ``[fx][fy]`` over every
    frequency, divided by ``rows * cols``."""
    full = _spectrum(fft, rows, cols, rows)
    return full.transpose(1, 2).reshape(fft.shape[0], cols * rows).contiguous()
