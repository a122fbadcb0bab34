#include "train/metrics.h"

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstring>
#include <sstream>

#include <nlohmann/json.hpp>

#include "core/atomic_file.h"
#include "core/error.h"

namespace matgat {

const std::vector<std::string>& metrics_columns() {
  static const std::vector<std::string> c = {
      "update",     "env_steps", "wall_s",   "sps",       "episodes",     "win_rate",      "episodic_return",
      "episode_length", "policy_loss", "value_loss", "entropy", "approx_kl", "clipfrac", "grad_norm",
      "value_mean", "eval_win_rate", "eval_return", "t_sim", "t_infer", "t_update"};
  return c;
}

namespace {

std::string num(double v) {
  if (std::isnan(v)) return "";
  char b[32];
  std::snprintf(b, sizeof b, "%.6g", v);
  return b;
}

double parse_num(const std::string& s) { return s.empty() ? NAN : std::strtod(s.c_str(), nullptr); }

}  // namespace

std::string metrics_csv_line(const MetricsRow& r) {
  return cat(r.update, ",", r.env_steps, ",", num(r.wall_s), ",", num(r.sps), ",", r.episodes, ",", num(r.win_rate), ",",
             num(r.episodic_return), ",", num(r.episode_length), ",", num(r.policy_loss), ",", num(r.value_loss), ",",
             num(r.entropy), ",", num(r.approx_kl), ",", num(r.clipfrac), ",", num(r.grad_norm), ",",
             num(r.value_mean), ",", num(r.eval_win_rate), ",", num(r.eval_return), ",", num(r.t_sim), ",",
             num(r.t_infer), ",", num(r.t_update), "\n");
}

ProgressCsv::~ProgressCsv() { close(); }

void ProgressCsv::open(const std::string& path) {
  close();
  path_ = path;
  f_ = std::fopen(path.c_str(), "ab");
  if (!f_) throw Error(cat("cannot open '", path, "': ", std::strerror(errno)));
  if (std::ftell(f_) == 0) {
    std::string head;
    for (const auto& c : metrics_columns()) head += (head.empty() ? "" : ",") + c;
    std::fputs((head + "\n").c_str(), f_);
    std::fflush(f_);
  }
}

void ProgressCsv::append(const MetricsRow& r) {
  if (!f_) return;
  if (std::fputs(metrics_csv_line(r).c_str(), f_) < 0) throw Error(cat("cannot write '", path_, "'"));
  std::fflush(f_);
}

void ProgressCsv::close() {
  if (f_) std::fclose(f_);
  f_ = nullptr;
}

std::vector<MetricsRow> read_progress_csv(const std::string& path, int64_t max_update) {
  std::vector<MetricsRow> rows;
  std::istringstream in(read_file(path));
  std::string line;
  std::getline(in, line);  // header
  while (std::getline(in, line)) {
    std::vector<std::string> f;
    std::string cell;
    std::istringstream ls(line);
    while (std::getline(ls, cell, ',')) f.push_back(cell);
    if (!line.empty() && line.back() == ',') f.push_back("");
    if (f.size() != metrics_columns().size()) continue;  // a half-written last line of a killed run
    MetricsRow r;
    double* d[] = {&r.wall_s, &r.sps, &r.win_rate, &r.episodic_return, &r.episode_length, &r.policy_loss,
                   &r.value_loss, &r.entropy, &r.approx_kl, &r.clipfrac, &r.grad_norm, &r.value_mean,
                   &r.eval_win_rate, &r.eval_return, &r.t_sim, &r.t_infer, &r.t_update};
    const int idx[] = {2, 3, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19};
    r.update = std::atoll(f[0].c_str());
    r.env_steps = std::atoll(f[1].c_str());
    r.episodes = std::atoll(f[4].c_str());
    for (size_t k = 0; k < std::size(idx); ++k) *d[k] = parse_num(f[static_cast<size_t>(idx[k])]);
    if (r.update <= max_update) rows.push_back(r);
  }
  return rows;
}

void write_progress_csv(const std::string& path, const std::vector<MetricsRow>& rows) {
  std::string out;
  for (const auto& c : metrics_columns()) out += (out.empty() ? "" : ",") + c;
  out += "\n";
  for (const auto& r : rows) out += metrics_csv_line(r);
  write_file_atomic(path, out);
}

EvalSummary summarize_episodes(const std::vector<float>& returns, const std::vector<uint8_t>& won,
                               const std::vector<int32_t>& lengths) {
  EvalSummary s;
  const size_t n = returns.size();
  s.episodes = static_cast<int32_t>(n);
  if (n == 0) return s;
  double wins = 0, sum = 0, len = 0;
  for (size_t i = 0; i < n; ++i) wins += won[i], sum += returns[i], len += lengths[i];
  const double dn = static_cast<double>(n), p = wins / dn, z = 1.959963984540054;
  // Wilson score interval
  const double den = 1 + z * z / dn, centre = (p + z * z / (2 * dn)) / den;
  const double half = z * std::sqrt(p * (1 - p) / dn + z * z / (4 * dn * dn)) / den;
  s.win_rate = p, s.win_lo = std::max(0.0, centre - half), s.win_hi = std::min(1.0, centre + half);
  s.mean_return = sum / dn;
  s.mean_length = len / dn;
  double ss = 0;
  for (size_t i = 0; i < n; ++i) ss += (returns[i] - s.mean_return) * (returns[i] - s.mean_return);
  s.return_ci95 = n > 1 ? z * std::sqrt(ss / (dn - 1)) / std::sqrt(dn) : 0;
  return s;
}

namespace {

// Where report.html holds the link to the last evaluation's replay.
constexpr const char* kReplayOpen = "<!--matgat:eval-replay-->";
constexpr const char* kReplayClose = "<!--/matgat:eval-replay-->";

std::string esc(const std::string& s) {
  std::string o;
  for (char c : s) {
    if (c == '<') o += "&lt;";
    else if (c == '>') o += "&gt;";
    else if (c == '&') o += "&amp;";
    else if (c == '"') o += "&quot;";
    else o += c;
  }
  return o;
}

// One line chart of y against env steps, as inline SVG; NaN points are skipped.
std::string svg_chart(const std::string& title, const std::vector<MetricsRow>& rows, double MetricsRow::*field) {
  const double W = 440, H = 220, L = 64, R = 12, T = 24, B = 34;
  std::vector<std::pair<double, double>> pts;
  for (const auto& r : rows)
    if (std::isfinite(r.*field)) pts.emplace_back(static_cast<double>(r.env_steps), r.*field);
  std::ostringstream o;
  o << "<svg xmlns='http://www.w3.org/2000/svg' width='" << W << "' height='" << H << "' class='chart'>";
  o << "<text x='" << L << "' y='16' class='t'>" << esc(title) << "</text>";
  if (pts.empty()) return o.str() + "<text x='" + num(L) + "' y='110'>no data</text></svg>";
  double x0 = pts.front().first, x1 = pts.back().first, y0 = pts[0].second, y1 = pts[0].second;
  for (const auto& [x, y] : pts) y0 = std::min(y0, y), y1 = std::max(y1, y);
  if (x1 <= x0) x1 = x0 + 1;
  if (y1 <= y0) y1 = y0 + (y0 == 0 ? 1 : std::abs(y0) * 0.1);
  const auto sx = [&](double x) { return L + (x - x0) / (x1 - x0) * (W - L - R); };
  const auto sy = [&](double y) { return H - B - (y - y0) / (y1 - y0) * (H - T - B); };
  o << "<rect x='" << L << "' y='" << T << "' width='" << W - L - R << "' height='" << H - T - B
    << "' fill='none' stroke='#bbb'/>";
  for (int k = 0; k <= 4; ++k) {
    const double y = y0 + (y1 - y0) * k / 4.0;
    char tick[32];
    std::snprintf(tick, sizeof tick, "%.3g", y);
    o << "<text x='" << L - 4 << "' y='" << sy(y) + 4 << "' text-anchor='end'>" << tick << "</text>";
  }
  o << "<text x='" << L << "' y='" << H - 8 << "'>" << num(x0) << "</text><text x='" << W - R << "' y='" << H - 8
    << "' text-anchor='end'>" << num(x1) << " env steps</text>";
  o << "<polyline fill='none' stroke='#1f6fb2' stroke-width='1.5' points='";
  for (const auto& [x, y] : pts) o << sx(x) << "," << sy(y) << " ";
  o << "'/></svg>";
  return o.str();
}

}  // namespace

std::string render_report(const std::string& title, const std::string& config_json, const std::vector<MetricsRow>& rows,
                          const EvalSummary* final_eval, double wall_s) {
  std::ostringstream o;
  o << "<!doctype html><html><head><meta charset='utf-8'><title>" << esc(title) << "</title><style>"
    << "body{font:14px sans-serif;margin:24px;max-width:1000px}table{border-collapse:collapse}"
    << "td,th{border:1px solid #ccc;padding:2px 8px;text-align:left}.chart{margin:6px;font:11px sans-serif}"
    << ".t{font-weight:bold;font-size:12px}</style></head><body>";
  o << "<h1>" << esc(title) << "</h1>";
  const int64_t steps = rows.empty() ? 0 : rows.back().env_steps;
  o << "<p>" << rows.size() << " updates, " << steps << " env steps, wall time " << num(wall_s) << " s";
  if (wall_s > 0) o << " (" << num(static_cast<double>(steps) / wall_s) << " env steps/s)";
  o << ".</p>";
  o << "<h2>Final evaluation (greedy)</h2>";
  if (final_eval && final_eval->episodes > 0) {
    o << "<table><tr><th>episodes</th><td>" << final_eval->episodes << "</td></tr><tr><th>win rate</th><td>"
      << num(final_eval->win_rate) << " (95% CI " << num(final_eval->win_lo) << " – " << num(final_eval->win_hi)
      << ")</td></tr><tr><th>mean return</th><td>" << num(final_eval->mean_return) << " ± "
      << num(final_eval->return_ci95) << "</td></tr><tr><th>mean length</th><td>" << num(final_eval->mean_length)
      << "</td></tr></table>";
  } else {
    o << "<p>none</p>";
  }
  o << kReplayOpen << kReplayClose;
  o << "<h2>Learning curves</h2><div>";
  o << svg_chart("eval win rate (greedy)", rows, &MetricsRow::eval_win_rate);
  o << svg_chart("eval return (greedy)", rows, &MetricsRow::eval_return);
  o << svg_chart("train win rate", rows, &MetricsRow::win_rate);
  o << svg_chart("train episodic return", rows, &MetricsRow::episodic_return);
  o << svg_chart("policy loss", rows, &MetricsRow::policy_loss);
  o << svg_chart("value loss", rows, &MetricsRow::value_loss);
  o << svg_chart("entropy", rows, &MetricsRow::entropy);
  o << svg_chart("approx KL", rows, &MetricsRow::approx_kl);
  o << svg_chart("clip fraction", rows, &MetricsRow::clipfrac);
  o << svg_chart("env steps/s", rows, &MetricsRow::sps);
  o << "</div><h2>Config</h2><table>";
  try {
    const auto j = nlohmann::ordered_json::parse(config_json);
    for (const auto& [k, v] : j.items()) o << "<tr><th>" << esc(k) << "</th><td>" << esc(v.dump()) << "</td></tr>";
  } catch (const std::exception&) {
    o << "<tr><td>" << esc(config_json) << "</td></tr>";
  }
  o << "</table></body></html>\n";
  return o.str();
}

namespace {

bool ends_with(const std::string& s, const std::string& suffix) {
  return s.size() >= suffix.size() && s.compare(s.size() - suffix.size(), suffix.size(), suffix) == 0;
}

// `html` with the text between the replay markers replaced by `section` (false: no markers).
bool replace_replay_section(std::string& html, const std::string& section) {
  const size_t b = html.find(kReplayOpen), e = html.find(kReplayClose);
  if (b == std::string::npos || e == std::string::npos || e < b) return false;
  const size_t from = b + std::strlen(kReplayOpen);
  html.replace(from, e - from, section);
  return true;
}

}  // namespace

bool link_replay_in_report(const std::string& report_path, const std::string& file, const std::string& caption) {
  std::string html;
  try {
    html = read_file(report_path);
  } catch (const Error&) {
    return false;
  }
  const std::string href = esc(file);
  std::string media;
  if (ends_with(file, ".gif")) media = "<p><img src=\"" + href + "\" alt=\"the evaluated episode\"></p>";
  if (ends_with(file, ".mp4")) media = "<p><video src=\"" + href + "\" controls loop></video></p>";
  const std::string section = "<h2>Replay of the last evaluation</h2><p><a id=\"eval-replay\" href=\"" + href + "\">" +
                              href + "</a>: " + esc(caption) + "</p>" + media;
  if (!replace_replay_section(html, section)) {
    // a report written before the link existed: put it before the learning curves
    const size_t at = html.find("<h2>Learning curves</h2>");
    if (at == std::string::npos) return false;
    html.insert(at, std::string(kReplayOpen) + section + kReplayClose);
  }
  write_file_atomic(report_path, html);
  return true;
}

std::string keep_replay_link(const std::string& html, const std::string& report_path) {
  std::string old;
  try {
    old = read_file(report_path);
  } catch (const Error&) {
    return html;
  }
  const size_t b = old.find(kReplayOpen), e = old.find(kReplayClose);
  if (b == std::string::npos || e == std::string::npos || e < b) return html;
  std::string out = html;
  const size_t from = b + std::strlen(kReplayOpen);
  replace_replay_section(out, old.substr(from, e - from));
  return out;
}

}  // namespace matgat
