// A 16-lane vector vocabulary in plain C++ (test only): the width and the bitmask masks of
// kernels/vec_avx512.inc, every operation a loop over the lanes. The kernel templates
// (dense_simd_impl.inc, distributions_simd_impl.inc) instantiated over it run their 16-lane
// logic — row tails, groups of rows, whole-vector vs masked accesses — on any CPU, so a machine
// without AVX-512 still tests what the AVX-512 build computes (not its intrinsics, which only an
// AVX-512 CPU runs). A masked load reads only its lanes, so the sanitizer build catches a
// template that reads past a row at this width. Include inside an anonymous namespace.

constexpr int kW = 16;
struct V {
  float l[kW];
};
using Mask = uint32_t;  // bit k = lane k

template <typename F>
inline V vmap(F f) {
  V r;
  for (int k = 0; k < kW; ++k) r.l[k] = f(k);
  return r;
}
inline V vzero() { return vmap([](int) { return 0.f; }); }
inline V vset1(float a) { return vmap([a](int) { return a; }); }
inline V vload(const float* p) { return vmap([p](int k) { return p[k]; }); }
inline void vstore(float* p, V v) {
  for (int k = 0; k < kW; ++k) p[k] = v.l[k];
}
inline V vfma(V a, V b, V c) { return vmap([&](int k) { return std::fma(a.l[k], b.l[k], c.l[k]); }); }
inline V vfnma(V a, V b, V c) { return vmap([&](int k) { return std::fma(-a.l[k], b.l[k], c.l[k]); }); }  // c - a·b
inline V vadd(V a, V b) { return vmap([&](int k) { return a.l[k] + b.l[k]; }); }
inline V vsub(V a, V b) { return vmap([&](int k) { return a.l[k] - b.l[k]; }); }
inline V vmul(V a, V b) { return vmap([&](int k) { return a.l[k] * b.l[k]; }); }
inline V vdiv(V a, V b) { return vmap([&](int k) { return a.l[k] / b.l[k]; }); }
// the x86 max/min rule (the second operand when either is NaN or both are zero)
inline V vmax(V a, V b) { return vmap([&](int k) { return a.l[k] > b.l[k] ? a.l[k] : b.l[k]; }); }
inline V vmin(V a, V b) { return vmap([&](int k) { return a.l[k] < b.l[k] ? a.l[k] : b.l[k]; }); }
inline V vabs(V a) { return vmap([&](int k) { return std::fabs(a.l[k]); }); }
inline V vcopysign(V a, V s) { return vmap([&](int k) { return std::copysign(a.l[k], s.l[k]); }); }
// exp(x): the Cephes expf reduction and polynomial of the SIMD vocabularies, lane by lane
inline float exp_lane(float x) {
  x = std::fmax(std::fmin(x, 88.3762626647949f), -87.3365447504f);
  const float n = std::nearbyint(x * 1.44269504088896341f);
  float r = std::fma(-n, 0.693359375f, x);
  r = std::fma(-n, -2.12194440e-4f, r);
  float p = 1.9875691500e-4f;
  p = std::fma(p, r, 1.3981999507e-3f);
  p = std::fma(p, r, 8.3334519073e-3f);
  p = std::fma(p, r, 4.1665795894e-2f);
  p = std::fma(p, r, 1.6666665459e-1f);
  p = std::fma(p, r, 5.0000001201e-1f);
  p = std::fma(p, r * r, r + 1.f);
  return std::ldexp(p, int(n));
}
inline V vexp(V x) { return vmap([&](int k) { return exp_lane(x.l[k]); }); }
// lanes [0, n) of a vector, n in [0, kW]
inline Mask mask_n(int n) { return Mask((1u << n) - 1u); }
// (an if, not `m >> k & 1 ? p[k] : 0.f`: GCC 12 at -O3, that form inlined into the layernorm
// template summed wrong lanes at C = 129; right at -O2, under the sanitizers and not inlined)
inline V vload_m(const float* p, Mask m) {
  V r = vzero();
  for (int k = 0; k < kW; ++k)
    if (m >> k & 1) r.l[k] = p[k];
  return r;
}
inline void vstore_m(float* p, V v, Mask m) {
  for (int k = 0; k < kW; ++k)
    if (m >> k & 1) p[k] = v.l[k];
}
inline V vkeep(V v, Mask m) { return vmap([&](int k) { return m >> k & 1 ? v.l[k] : 0.f; }); }  // lanes outside m zeroed
inline V vload_n(const float* p, int n) { return vload_m(p, mask_n(n)); }
inline void vstore_n(float* p, V v, int n) { vstore_m(p, v, mask_n(n)); }
// horizontal sum by halving (the shape of the SIMD reduction trees)
inline float vhsum(V v) {
  for (int w = kW / 2; w >= 1; w /= 2)
    for (int k = 0; k < w; ++k) v.l[k] += v.l[k + w];
  return v.l[0];
}
inline float vhmax(V v) {
  for (int w = kW / 2; w >= 1; w /= 2)
    for (int k = 0; k < w; ++k) v.l[k] = v.l[k] > v.l[k + w] ? v.l[k] : v.l[k + w];
  return v.l[0];
}
// the horizontal sums (maxima) of four vectors in lanes 0..3, zero elsewhere
inline V vhsum4_v(V a, V b, V c, V d) {
  V r = vzero();
  r.l[0] = vhsum(a), r.l[1] = vhsum(b), r.l[2] = vhsum(c), r.l[3] = vhsum(d);
  return r;
}
inline void vhsum4(V a, V b, V c, V d, float* out) {
  const V r = vhsum4_v(a, b, c, d);
  for (int k = 0; k < 4; ++k) out[k] = r.l[k];
}
inline V vhmax4_v(V a, V b, V c, V d) {
  V r = vzero();
  r.l[0] = vhmax(a), r.l[1] = vhmax(b), r.l[2] = vhmax(c), r.l[3] = vhmax(d);
  return r;
}
inline float fsqrt(float x) { return std::sqrt(x); }
// ---- masks, selects, log (distributions) ----
inline Mask mand(Mask a, Mask b) { return a & b; }
inline bool many(Mask a) { return a != 0; }
inline Mask vgt(V a, V b) {
  Mask m = 0;
  for (int k = 0; k < kW; ++k) m |= Mask(a.l[k] > b.l[k]) << k;
  return m;
}
inline V vselect(Mask m, V a, V b) { return vmap([&](int k) { return m >> k & 1 ? a.l[k] : b.l[k]; }); }  // a where m
inline V vbroadcast_lane(V v, int s) { return vset1(v.l[s]); }
inline float vlane(V v, int s) { return v.l[s]; }
inline int mask_bits(Mask m) { return int(m); }
// lane j alone (none when j is outside [0, kW))
inline Mask lane_eq(int j) { return j >= 0 && j < kW ? Mask(1u << j) : Mask(0); }
// lanes k < n whose byte p[k] is non-zero; bytes >= n are not read
inline Mask mask_bytes(const uint8_t* p, int n) {
  Mask m = 0;
  for (int k = 0; k < n; ++k) m |= Mask(p[k] != 0) << k;
  return m;
}
// r[l] lane k -> r[k] lane l (kW x kW)
inline void vtranspose(V* r) {
  V t[kW];
  for (int k = 0; k < kW; ++k) t[k] = vmap([&](int l) { return r[l].l[k]; });
  for (int k = 0; k < kW; ++k) r[k] = t[k];
}
// quads: lanes [4b, 4b + 4) = p[b·stride + c] (c < 4, b < kW/4); mask_quads the same of the
// bytes != 0; vtranspose_quads a 4 x 4 transpose inside every quad (q[c] lane 4b + g -> q[g] lane 4b + c)
inline V vload_quads(const float* p, int64_t stride) { return vmap([&](int k) { return p[k / 4 * stride + k % 4]; }); }
inline Mask mask_quads(const uint8_t* p, int64_t stride) {
  Mask m = 0;
  for (int k = 0; k < kW; ++k) m |= Mask(p[k / 4 * stride + k % 4] != 0) << k;
  return m;
}
inline void vtranspose_quads(V* q) {
  V t[4];
  for (int g = 0; g < 4; ++g) t[g] = vmap([&](int k) { return q[k % 4].l[k / 4 * 4 + g]; });
  for (int g = 0; g < 4; ++g) q[g] = t[g];
}
// log(x) for x > 0: x = m·2^e with m in [0.5, 1), then the shared Cephes body (vlog_poly.inc)
inline V vlog(V x) {
  V m, e;
  for (int k = 0; k < kW; ++k) {
    int ex = 0;
    m.l[k] = std::frexp(x.l[k], &ex);
    e.l[k] = float(ex);
    if (m.l[k] < 0.707106781186547524f) e.l[k] -= 1.f, m.l[k] += m.l[k];
    m.l[k] -= 1.f;
  }
#include "kernels/vlog_poly.inc"
}
