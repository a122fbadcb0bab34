// What a run records per update: progress.csv (one row per update), and at the end a
// self-contained report.html (learning curves as inline SVG, the config table, the final
// evaluation).
#pragma once

#include <cstdint>
#include <cstdio>
#include <string>
#include <vector>

namespace matgat {

struct MetricsRow {
  int64_t update = 0;
  int64_t env_steps = 0;
  double wall_s = 0;
  double sps = 0;            // env steps per second of this update (rollout + update)
  int64_t episodes = 0;      // finished in this update
  double win_rate = 0;       // over this update's finished episodes (NaN when none)
  double episodic_return = 0;
  double episode_length = 0;
  double policy_loss = 0, value_loss = 0, entropy = 0, approx_kl = 0, clipfrac = 0, grad_norm = 0;
  double value_mean = 0;     // ValueNorm's running mean (denormalised return scale)
  double eval_win_rate = 0, eval_return = 0;  // NaN when no evaluation ran this update
  double t_sim = 0, t_infer = 0, t_update = 0;  // seconds of this update
};

// The CSV columns, in order.
const std::vector<std::string>& metrics_columns();
std::string metrics_csv_line(const MetricsRow& r);

class ProgressCsv {
 public:
  ~ProgressCsv();
  // Opens path for appending; writes the header when the file is new or empty.
  void open(const std::string& path);
  void append(const MetricsRow& r);
  void close();

 private:
  std::FILE* f_ = nullptr;
  std::string path_;
};

// Reads the rows of a progress.csv with update <= max_update (a resumed run rewrites the rest).
std::vector<MetricsRow> read_progress_csv(const std::string& path, int64_t max_update);
// Rewrites path with exactly these rows (atomically).
void write_progress_csv(const std::string& path, const std::vector<MetricsRow>& rows);

struct EvalSummary {
  int32_t episodes = 0;
  double win_rate = 0, win_lo = 0, win_hi = 0;     // Wilson 95% interval
  double mean_return = 0, return_ci95 = 0;         // mean +- 1.96 sd / sqrt(n)
  double mean_length = 0;
};
EvalSummary summarize_episodes(const std::vector<float>& returns, const std::vector<uint8_t>& won,
                               const std::vector<int32_t>& lengths);

// The whole report as one HTML string.
std::string render_report(const std::string& title, const std::string& config_json, const std::vector<MetricsRow>& rows,
                          const EvalSummary* final_eval, double wall_s);

// report.html's link to the last evaluation's replay (matgat eval --render): `file` relative to
// the report, `caption` what it shows. Rewrites the report at `report_path` atomically with the
// link in place of an earlier one; returns false (and writes nothing) when there is no report.
bool link_replay_in_report(const std::string& report_path, const std::string& file, const std::string& caption);
// `html` (a freshly rendered report) with the replay link of the report at `report_path`, if it
// has one, so the trainer's rewrite of report.html keeps it.
std::string keep_replay_link(const std::string& html, const std::string& report_path);

}  // namespace matgat
