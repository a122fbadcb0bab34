#include "train/ppo.h"

#include <algorithm>
#include <cmath>
#include <utility>

namespace matgat {

void ValueNorm::moments(const float* x, size_t n, double* mean, double* mean_sq) {
  double s = 0, s2 = 0;
  for (size_t i = 0; i < n; ++i) s += x[i], s2 += static_cast<double>(x[i]) * x[i];
  *mean = n ? s / static_cast<double>(n) : 0;
  *mean_sq = n ? s2 / static_cast<double>(n) : 0;
}

void ValueNorm::update(const float* x, size_t n) {
  if (n == 0) return;
  double bm = 0, bsq = 0;
  moments(x, n, &bm, &bsq);
  update_moments(bm, bsq);
}

void ValueNorm::update_moments(double bm, double bsq) {
  running_mean = running_mean * beta + bm * (1.0 - beta);
  running_mean_sq = running_mean_sq * beta + bsq * (1.0 - beta);
  debias = debias * beta + 1.0 * (1.0 - beta);
}

double ValueNorm::mean() const { return running_mean / std::max(debias, eps); }

double ValueNorm::var() const {
  const double m = mean();
  return std::max(running_mean_sq / std::max(debias, eps) - m * m, var_floor);
}

void ValueNorm::normalize(const float* x, size_t n, float* out) const {
  const double m = mean(), inv = 1.0 / std::sqrt(var());
  for (size_t i = 0; i < n; ++i) out[i] = static_cast<float>((x[i] - m) * inv);
}

void ValueNorm::denormalize(const float* x, size_t n, float* out) const {
  const double m = mean(), sd = std::sqrt(var());
  for (size_t i = 0; i < n; ++i) out[i] = static_cast<float>(x[i] * sd + m);
}

void compute_gae(int32_t T, int32_t E, int32_t A, const GaeParams& p, const float* value, const float* reward,
                 const uint8_t* terminated, const uint8_t* truncated, float* returns, float* advantages) {
  const size_t EA = static_cast<size_t>(E) * A;
  for (int32_t e = 0; e < E; ++e) {
    for (int32_t a = 0; a < A; ++a) {
      float gae = 0;
      for (int32_t t = T - 1; t >= 0; --t) {
        const size_t te = static_cast<size_t>(t) * E + e;
        const size_t i = static_cast<size_t>(t) * EA + static_cast<size_t>(e) * A + a;
        const bool done = terminated[te] || truncated[te];
        const float m = done ? 0.f : 1.f;
        // the next state's value: the one observed, or the stand-in for an unobserved final state
        float next = value[i + EA] * m;
        if (done && !terminated[te] && p.bootstrap_on_timeout) next = value[i];
        const float delta = reward[te] + p.gamma * next - value[i];
        gae = delta + p.gamma * p.lambda * m * gae;
        returns[i] = gae + value[i];
        advantages[i] = returns[i] - value[i];
      }
    }
  }
}

void advantage_sums(const float* adv, const uint8_t* active, size_t n, double sums[2]) {
  sums[0] = sums[1] = 0;
  for (size_t i = 0; i < n; ++i)
    if (active[i]) sums[0] += adv[i], sums[1] += 1;
}

double advantage_sq(const float* adv, const uint8_t* active, size_t n, double mean) {
  double ss = 0;
  for (size_t i = 0; i < n; ++i)
    if (active[i]) ss += (adv[i] - mean) * (adv[i] - mean);
  return ss;
}

void apply_advantage_norm(float* adv, size_t n, double mean, double std) {
  const double inv = 1.0 / (std + 1e-5);
  for (size_t i = 0; i < n; ++i) adv[i] = static_cast<float>((adv[i] - mean) * inv);
}

bool normalize_advantages(float* adv, const uint8_t* active, size_t n) {
  double sums[2];
  advantage_sums(adv, active, n, sums);
  if (sums[1] == 0) return false;
  const double mean = sums[0] / sums[1];
  apply_advantage_norm(adv, n, mean, std::sqrt(advantage_sq(adv, active, n, mean) / sums[1]));
  return true;
}

double huber(double e, double d) { return std::abs(e) <= d ? 0.5 * e * e : d * (std::abs(e) - 0.5 * d); }

namespace {

double huber_grad(double e, double d) { return std::abs(e) <= d ? e : (e > 0 ? d : -d); }

// The per-entry value loss of MAT's cal_value_loss and its derivative in v.
double value_term(double v, double v_old, double target, const PpoLossParams& p, double* dv) {
  const double dvc = std::clamp(v - v_old, -static_cast<double>(p.clip), static_cast<double>(p.clip));
  const bool inside = std::abs(v - v_old) < p.clip;
  const double eo = target - v, ec = target - (v_old + dvc);
  const double lo = p.use_huber ? huber(eo, p.huber_delta) : 0.5 * eo * eo;
  const double lc = p.use_huber ? huber(ec, p.huber_delta) : 0.5 * ec * ec;
  const double go = -(p.use_huber ? huber_grad(eo, p.huber_delta) : eo);
  const double gc = -(p.use_huber ? huber_grad(ec, p.huber_delta) : ec) * (inside ? 1.0 : 0.0);
  if (!p.use_clipped_value) return *dv = go, lo;
  if (lo > lc) return *dv = go, lo;
  if (lc > lo) return *dv = gc, lc;
  return *dv = 0.5 * (go + gc), lo;  // torch.max splits the gradient on ties
}

// An agent entry's weight in the policy and in the value means (its active mask, or 1).
std::pair<double, double> entry_weights(const PpoLossIn& in, const PpoLossParams& p, size_t j) {
  return {p.policy_active_masks ? in.active[j] : 1.0, p.value_active_masks ? in.active[j] : 1.0};
}

// One entry's ratio r = exp(logp - old_logp) and the two surrogates r·a and clip(r)·a.
struct Surrogate {
  double lr, r, s1, s2;
};
Surrogate surrogate(const PpoLossIn& in, size_t i, double a, double lo, double hi) {
  Surrogate s;
  s.lr = static_cast<double>(in.logp[i]) - in.old_logp[i];
  s.r = std::exp(s.lr);
  s.s1 = s.r * a, s.s2 = std::clamp(s.r, lo, hi) * a;
  return s;
}

}  // namespace

PpoLossNorm ppo_loss_norm(const PpoLossIn& in, const PpoLossParams& p) {
  const size_t n = in.n, kd = static_cast<size_t>(in.kd);
  double wp = 0, wv = 0;  // policy and value normalisers (active count, or entry count)
  for (size_t j = 0; j < n; ++j) {
    wp += p.policy_active_masks ? in.active[j] : 1.0;
    wv += p.value_active_masks ? in.active[j] : 1.0;
  }
  // MAT: masked means divide by the active agent count; the unmasked entropy is a mean over n*kd
  PpoLossNorm nm;
  nm.pol_den = wp > 0 ? wp : 1.0, nm.val_den = wv > 0 ? wv : 1.0;
  nm.ent_den = p.policy_active_masks ? nm.pol_den : static_cast<double>(n * kd);
  return nm;
}

void ppo_loss_grad(const PpoLossIn& in, const PpoLossParams& p, const PpoLossNorm& nm, size_t j0, size_t j1,
                   float* dlogp, float* dentropy, float* dvalue) {
  const size_t kd = static_cast<size_t>(in.kd);
  const double lo = 1.0 - p.clip, hi = 1.0 + p.clip;
  for (size_t j = j0; j < j1; ++j) {
    const auto [wpj, wvj] = entry_weights(in, p, j);
    const double a = in.adv[j];
    // the clipped surrogate's derivative in logp; torch.min splits it on ties
    for (size_t d = 0; d < kd; ++d) {
      const size_t i = j * kd + d;
      const auto [lr, r, s1, s2] = surrogate(in, i, a, lo, hi);
      const double g1 = r * a, g2 = (r > lo && r < hi) ? r * a : 0.0;
      const double g = s1 < s2 ? g1 : (s2 < s1 ? g2 : 0.5 * (g1 + g2));
      dlogp[i] = static_cast<float>(-wpj * g / nm.pol_den);
      dentropy[i] = static_cast<float>(-p.entropy_coef * wpj / nm.ent_den);
    }
    double dv = 0;
    value_term(in.value[j], in.old_value[j], in.target[j], p, &dv);
    dvalue[j] = static_cast<float>(p.value_coef * wvj * dv / nm.val_den);
  }
}

PpoLossOut ppo_loss(const PpoLossIn& in, const PpoLossParams& p, float* dlogp, float* dentropy, float* dvalue) {
  const size_t n = in.n, kd = static_cast<size_t>(in.kd);
  const PpoLossNorm nm = ppo_loss_norm(in, p);
  const double lo = 1.0 - p.clip, hi = 1.0 + p.clip;
  PpoLossOut out;
  double kl = 0, clipped = 0, kl_den = 0;
  for (size_t j = 0; j < n; ++j) {
    const auto [wpj, wvj] = entry_weights(in, p, j);
    const double a = in.adv[j];
    // clipped surrogate, summed over action dims
    for (size_t d = 0; d < kd; ++d) {
      const size_t i = j * kd + d;
      const auto [lr, r, s1, s2] = surrogate(in, i, a, lo, hi);
      out.policy_loss -= wpj * std::min(s1, s2) / nm.pol_den;
      out.entropy += wpj * in.entropy[i] / nm.ent_den;
      kl += wpj * ((r - 1.0) - lr);
      clipped += wpj * (std::abs(r - 1.0) > p.clip ? 1.0 : 0.0);
      kl_den += wpj;
    }
    // clipped value loss on normalised returns
    double dv = 0;
    out.value_loss += wvj * value_term(in.value[j], in.old_value[j], in.target[j], p, &dv) / nm.val_den;
  }
  if (dlogp) ppo_loss_grad(in, p, nm, 0, n, dlogp, dentropy, dvalue);
  out.approx_kl = kl_den > 0 ? kl / kl_den : 0;
  out.clipfrac = kl_den > 0 ? clipped / kl_den : 0;
  out.loss = out.policy_loss - p.entropy_coef * out.entropy + p.value_coef * out.value_loss;
  return out;
}

}  // namespace matgat
