// `qlio sweep`: the paper's Tables I-V on the simulated suite. It lists one `qlio run` per
// configuration (deduplicated), runs them (or prints them for GNU parallel), and collects their
// summaries into sweep.csv and tables.md.
#include <fmt/format.h>
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <atomic>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <map>
#include <mutex>
#include <nlohmann/json.hpp>
#include <optional>
#include <set>
#include <thread>

#include "cli/commands.hpp"
#include "cli/option_checks.hpp"
#include "cli/process.hpp"
#include "cli/run_support.hpp"
#include "common/error.hpp"
#include "common/output_dir.hpp"
#include "dataset/sim_trajectory.hpp"
#include "sim_link/link_config.hpp"

namespace qlio::cli {
namespace {

struct SweepOptions {
  std::string out_dir = "qlio-sweep";
  std::vector<std::string> tables = {"methods", "ln", "lz", "lnlz", "lp", "rqmode", "estimator"};
  std::vector<std::string> sequences;  ///< empty: all
  std::vector<std::string> sensors = {"ouster", "livox"};
  double duration_s = 60.0;
  std::string link = "spi:10M";
  std::vector<int> lp_values = {3, 4, 5, 6, 7, 8, 9, 10, 11, 12};  ///< Table V columns
  int jobs = 1;
  bool bags = true;  ///< simulate each sequence once into DIR/bags/ and run on the bags
  bool emit_jobs = false;
  bool collect_only = false;
  std::string qlio_binary;  ///< empty: this executable
};

/// One run of the sweep: its configuration and the `qlio run` arguments that make it.
struct Job {
  std::string sensor, sequence, mode = "qlio", rq_mode = "normal", estimator = "qmap";
  int l_p = 12, l_n = 3, l_z = 2;
  bool resample = true;

  bool quantized() const { return mode == "qlio"; }
  std::string key() const {
    if (!quantized()) return fmt::format("{}-{}-{}", sensor, sequence, mode);
    return fmt::format("{}-{}-qlio-lp{}-ln{}-lz{}-{}-{}-{}", sensor, sequence, l_p, l_n, l_z,
                       rq_mode, resample ? "rqrs" : "all", estimator);
  }
};

std::string profile_of(const std::string& sensor) {
  return sensor == "livox" ? "mcd-livox" : "mcd-ouster";
}

std::filesystem::path bag_dir(const SweepOptions& o, const std::string& sensor,
                              const std::string& sequence) {
  return std::filesystem::path(o.out_dir) / "bags" / (sensor + "-" + sequence);
}

std::vector<std::string> run_args(const Job& job, const SweepOptions& o) {
  std::vector<std::string> a = {"run",
                                "--mode",
                                job.mode,
                                "--link",
                                o.link,
                                "--profile",
                                profile_of(job.sensor),
                                "--out",
                                (std::filesystem::path(o.out_dir) / "runs" / job.key()).string(),
                                "--quiet",
                                "--zero-compute"};
  if (o.bags) {
    const auto dir = bag_dir(o, job.sensor, job.sequence);
    a.insert(a.end(), {"--source", "bag:" + (dir / (job.sequence + ".bag")).string(), "--gt",
                       (dir / "pose_inW.csv").string()});
  } else {
    a.insert(a.end(),
             {"--source", "sim:" + job.sequence, "--duration", fmt::format("{}", o.duration_s)});
  }
  if (job.quantized()) {
    a.insert(a.end(),
             {"--lp", std::to_string(job.l_p), "--ln", std::to_string(job.l_n), "--lz",
              std::to_string(job.l_z), "--rq-mode", job.rq_mode, "--estimator", job.estimator});
    if (!job.resample) a.emplace_back("--no-resample");
  }
  return a;
}

std::vector<Job> build_jobs(const SweepOptions& o) {
  const std::vector<std::string> sequences =
      o.sequences.empty() ? dataset::sequence_names() : o.sequences;
  std::vector<Job> jobs;
  std::set<std::string> keys;
  auto add = [&](Job job) {
    if (keys.insert(job.key()).second) jobs.push_back(std::move(job));
  };
  const std::set<std::string> tables(o.tables.begin(), o.tables.end());
  for (const auto& sensor : o.sensors) {
    for (const auto& seq : sequences) {
      const Job base{sensor, seq};
      if (tables.count("methods")) {
        for (const char* mode : {"central", "rqrs", "qlio", "int8", "draco"}) {
          Job j = base;
          j.mode = mode;
          add(j);
        }
      }
      if (tables.count("ln")) {
        for (int ln = 1; ln <= 3; ++ln)
          add([&] {
            Job j = base;
            j.l_n = ln;
            return j;
          }());
      }
      if (tables.count("lz")) {
        for (int lz = 1; lz <= 4; ++lz)
          add([&] {
            Job j = base;
            j.l_z = lz;
            return j;
          }());
      }
      if (tables.count("lnlz") && sensor == "livox" && seq == "night13") {
        for (int ln = 1; ln <= 3; ++ln) {
          for (int lz = 1; lz <= 4; ++lz) {
            add([&] {
              Job j = base;
              j.l_n = ln;
              j.l_z = lz;
              return j;
            }());
          }
        }
      }
      if (tables.count("lp") && sensor == "ouster") {
        for (const int lp : o.lp_values) {
          for (const bool rs : {false, true}) {
            add([&] {
              Job j = base;
              j.l_p = lp;
              j.resample = rs;
              return j;
            }());
          }
        }
      }
      if (tables.count("rqmode")) {
        for (const char* rq : {"normal", "residual"}) {
          add([&] {
            Job j = base;
            j.rq_mode = rq;
            return j;
          }());
        }
      }
      if (tables.count("estimator")) {
        for (int lz = 1; lz <= 2; ++lz) {
          for (const char* est : {"qmap", "qmap-seq", "midpoint"}) {
            add([&] {
              Job j = base;
              j.l_z = lz;
              j.estimator = est;
              return j;
            }());
          }
        }
      }
    }
  }
  return jobs;
}

std::filesystem::path summary_path(const SweepOptions& o, const Job& job) {
  return std::filesystem::path(o.out_dir) / "runs" / job.key() / "summary.json";
}

/// Simulates every (sensor, sequence) the jobs use into DIR/bags/ once (kept across sweeps: the
/// bag's own sim_summary.json must match the duration).
void make_bags(const SweepOptions& o, const std::vector<Job>& jobs) {
  const std::string binary = o.qlio_binary.empty() ? this_executable() : o.qlio_binary;
  std::set<std::pair<std::string, std::string>> done;
  common::make_output_dir(
      (std::filesystem::path(o.out_dir) / "bags").string());  // names a bad --out
  for (const auto& job : jobs) {
    if (!done.insert({job.sensor, job.sequence}).second) continue;
    const auto dir = bag_dir(o, job.sensor, job.sequence);
    const auto marker = dir / fmt::format("complete-{}s", o.duration_s);
    if (std::filesystem::exists(marker)) continue;
    std::filesystem::create_directories(dir);
    std::cerr << fmt::format("qlio sweep: simulating {} {} ({} s) into {}\n", job.sensor,
                             job.sequence, o.duration_s, dir.string());
    const std::string cmd =
        command_line(binary,
                     {"sim", "--sequence", job.sequence, "--sensor", job.sensor, "--duration",
                      fmt::format("{}", o.duration_s), "--out", dir.string(), "--json"}) +
        " > " + shell_quote((dir / "sim.json").string()) + " 2> " +
        shell_quote((dir / "sim.log").string());
    if (std::system(cmd.c_str()) != 0) {
      throw common::InputError(fmt::format("simulating {} {} with {} failed {}", job.sensor,
                                           job.sequence, binary, see_log(dir / "sim.log", 3)));
    }
    std::ofstream(marker) << "ok\n";
  }
}

void run_jobs(const SweepOptions& o, const std::vector<Job>& jobs) {
  const std::string binary = o.qlio_binary.empty() ? this_executable() : o.qlio_binary;
  std::vector<const Job*> todo;
  for (const auto& job : jobs) {
    if (!std::filesystem::exists(summary_path(o, job))) todo.push_back(&job);
  }
  std::cerr << fmt::format("qlio sweep: {} runs ({} already done), {} at a time\n", jobs.size(),
                           jobs.size() - todo.size(), o.jobs);
  std::atomic<size_t> next{0}, done{0}, failed{0};
  std::mutex log;
  auto worker = [&] {
    for (size_t i = next++; i < todo.size(); i = next++) {
      const Job& job = *todo[i];
      const auto dir = std::filesystem::path(o.out_dir) / "runs" / job.key();
      std::filesystem::create_directories(dir);
      const std::string cmd = command_line(binary, run_args(job, o)) + " > " +
                              shell_quote((dir / "stdout.txt").string()) + " 2> " +
                              shell_quote((dir / "stderr.txt").string());
      const int rc = std::system(cmd.c_str());
      if (rc != 0) ++failed;
      const std::lock_guard lock(log);
      std::cerr << fmt::format("qlio sweep: [{}/{}] {} {}\n", ++done, todo.size(), job.key(),
                               rc == 0 ? "ok" : "FAILED (see stderr.txt; kept as X)");
    }
  };
  std::vector<std::thread> workers;
  for (int w = 0; w < std::max(1, o.jobs); ++w) workers.emplace_back(worker);
  for (auto& w : workers) w.join();
  if (failed > 0)
    std::cerr << fmt::format("qlio sweep: {} runs failed or diverged\n", failed.load());
}

/// What one finished run reported (nullopt: missing, failed or diverged -> "X").
struct Result {
  double ate_m = 0, ate_deg = 0, bits_per_meas = 0, paper_bits = 0, meas = 0, bytes = 0,
         bytes_max = 0, encode_decode_ms = 0, latency_p99_ms = 0;
  bool diverged = false;
};

std::optional<Result> read_result(const SweepOptions& o, const Job& job) {
  std::ifstream in(summary_path(o, job));
  if (!in) return std::nullopt;
  try {
    const auto j = nlohmann::json::parse(in);
    Result r;
    r.diverged = j.value("diverged", false) || !j.contains("accuracy");
    if (j.contains("accuracy")) {
      r.ate_m = j["accuracy"]["ate_trans_rmse_m"].get<double>();
      r.ate_deg = j["accuracy"]["ate_rot_rmse_deg"].get<double>();
    }
    r.bits_per_meas = j.value("bits_per_measurement", 0.0);
    r.paper_bits = j.value("paper_bits_per_measurement", 0.0);
    r.meas = j.value("measurements_per_scan_mean", 0.0);
    r.bytes = j.value("bytes_per_scan_mean", 0.0);
    r.bytes_max = j.value("bytes_per_scan_max", 0.0);
    r.encode_decode_ms = j.value("encode_decode_ms_mean", 0.0);
    if (j.contains("latency_ms")) r.latency_p99_ms = j["latency_ms"]["p99_ms"].get<double>();
    return r;
  } catch (const nlohmann::json::exception&) {
    return std::nullopt;
  }
}

const char* short_name(const std::string& sensor) { return sensor == "livox" ? "Mid" : "OS"; }

std::string ate_cell(const std::optional<Result>& r, bool with_rot = true) {
  if (!r || r->diverged) return "X";
  return with_rot ? fmt::format("{:.3f}/{:.3f}", r->ate_m, r->ate_deg)
                  : fmt::format("{:.3f}", r->ate_m);
}

class Tables {
 public:
  Tables(const SweepOptions& o, std::vector<std::string> sequences)
      : o_(o), seqs_(std::move(sequences)) {}

  std::optional<Result> get(Job job) const { return read_result(o_, job); }

  std::string header(const std::string& first, const std::string& second = "") const {
    std::string h = "| " + first + (second.empty() ? "" : " | " + second);
    std::string rule = "|---" + std::string(second.empty() ? "" : "|---");
    for (const auto& s : seqs_) h += " | " + s, rule += "|---";
    return h + " |\n" + rule + "|\n";
  }

  /// One row per (sensor, variant), one column per sequence.
  template <typename Vary>
  std::string by_sequence(const std::string& title, const std::string& variant_name,
                          const std::vector<std::string>& variants, Vary vary,
                          bool only_ouster = false) const {
    std::string md = "### " + title + "\n\n" + header("sensor", variant_name);
    for (const auto& sensor : o_.sensors) {
      if (only_ouster && sensor != "ouster") continue;
      for (const auto& v : variants) {
        std::string row = fmt::format("| {} | {}", short_name(sensor), v);
        for (const auto& seq : seqs_) {
          Job j{sensor, seq};
          vary(j, v);
          row += " | " + ate_cell(get(j));
        }
        md += row + " |\n";
      }
    }
    return md + "\n";
  }

  const std::vector<std::string>& sequences() const { return seqs_; }
  const SweepOptions& options() const { return o_; }

 private:
  const SweepOptions& o_;
  std::vector<std::string> seqs_;
};

std::string methods_tables(const Tables& t) {
  const std::vector<std::string> modes = {"central", "rqrs", "qlio", "int8", "draco"};
  std::string md = t.by_sequence("Table I: ATE m/deg by method", "method", modes,
                                 [](Job& j, const std::string& v) { j.mode = v; });
  md +=
      "### Table II: cost by method (means over the sequences)\n\n"
      "| sensor | method | encode+decode ms | bytes/scan | compression vs central | "
      "measurements/scan | bits/measurement (ours) | bits/measurement (paper's count) | "
      "latency p99 ms |\n|---|---|---|---|---|---|---|---|---|\n";
  for (const auto& sensor : t.options().sensors) {
    double central_bytes = 0;
    for (const auto& mode : modes) {
      double ed = 0, bytes = 0, meas = 0, bits = 0, paper = 0, lat = 0;
      int n = 0;
      for (const auto& seq : t.sequences()) {
        Job j{sensor, seq};
        j.mode = mode;
        if (const auto r = t.get(j)) {
          ed += r->encode_decode_ms, bytes += r->bytes, meas += r->meas;
          bits += r->bits_per_meas, paper += r->paper_bits, lat += r->latency_p99_ms, ++n;
        }
      }
      if (n == 0) continue;
      if (mode == "central") central_bytes = bytes / n;
      md += fmt::format("| {} | {} | {:.3f} | {:.0f} | {:.2f} | {:.1f} | {:.2f} | {} | {:.1f} |\n",
                        short_name(sensor), mode, ed / n, bytes / n,
                        central_bytes > 0 ? central_bytes / (bytes / n) : 0.0, meas / n, bits / n,
                        mode == "qlio" ? fmt::format("{:.2f}", paper / n) : std::string("-"),
                        lat / n);
    }
  }
  return md + "\n";
}

std::string lp_table(const Tables& t) {
  std::string md =
      "### Table V: ATE m/deg and bits per measurement by l_p (OS1-128, l_n=3, l_z=2)\n\n| seq | "
      "rQrs";
  std::string rule = "|---|---";
  const auto& lps = t.options().lp_values;
  for (const int lp : lps) md += fmt::format(" | l_p={}", lp), rule += "|---";
  md += " |\n" + rule + "|\n";
  std::map<std::pair<bool, int>, std::vector<Result>> per;
  for (const auto& seq : t.sequences()) {
    for (const bool rs : {false, true}) {
      std::string row = fmt::format("| {} | {}", seq, rs ? "w/" : "w/o");
      for (const int lp : lps) {
        Job j{"ouster", seq};
        j.l_p = lp;
        j.resample = rs;
        const auto r = t.get(j);
        if (r) per[{rs, lp}].push_back(*r);
        row += " | " + ate_cell(r);
      }
      md += row + " |\n";
    }
  }
  for (const bool rs : {false, true}) {
    std::string ours = fmt::format("| bits/meas. (ours) | {}", rs ? "w/" : "w/o");
    std::string paper = fmt::format("| bits/meas. (paper's count) | {}", rs ? "w/" : "w/o");
    std::string bytes = fmt::format("| bytes/scan mean/max | {}", rs ? "w/" : "w/o");
    for (const int lp : lps) {
      const auto& v = per[{rs, lp}];
      double b = 0, p = 0, by = 0, bm = 0;
      for (const auto& r : v) b += r.bits_per_meas, p += r.paper_bits, by += r.bytes;
      for (const auto& r : v) bm = std::max(bm, r.bytes_max);
      const double n = std::max<size_t>(1, v.size());
      ours += fmt::format(" | {:.2f}", b / n);
      paper += fmt::format(" | {:.2f}", p / n);
      bytes += fmt::format(" | {:.0f}/{:.0f}", by / n, bm);
    }
    md += ours + " |\n" + paper + " |\n" + bytes + " |\n";
  }
  return md + "\n";
}

std::string lnlz_table(const Tables& t) {
  std::string md =
      "### Table IV: ATE m/deg by l_z and l_n (Mid-70, night13)\n\n| | l_n=1 | l_n=2 | l_n=3 |\n"
      "|---|---|---|---|\n";
  for (int lz = 1; lz <= 4; ++lz) {
    md += fmt::format("| l_z={}", lz);
    for (int ln = 1; ln <= 3; ++ln) {
      Job j{"livox", "night13"};
      j.l_n = ln;
      j.l_z = lz;
      md += " | " + ate_cell(t.get(j));
    }
    md += " |\n";
  }
  return md + "\n";
}

void write_csv(const SweepOptions& o, const std::vector<Job>& jobs) {
  std::ofstream csv(std::filesystem::path(o.out_dir) / "sweep.csv");
  csv << "key,sensor,sequence,mode,l_p,l_n,l_z,rq_mode,resample,estimator,status,ate_m,ate_deg,"
         "measurements_per_scan,bytes_per_scan_mean,bytes_per_scan_max,bits_per_measurement,"
         "paper_bits_per_measurement,encode_decode_ms,latency_p99_ms\n";
  for (const auto& j : jobs) {
    const auto r = read_result(o, j);
    const Result v = r.value_or(Result{});
    csv << fmt::format(
        "{},{},{},{},{},{},{},{},{},{},{},{:.5f},{:.5f},{:.2f},{:.1f},{:.0f},{:.3f},"
        "{:.3f},{:.4f},{:.2f}\n",
        j.key(), j.sensor, j.sequence, j.mode, j.l_p, j.l_n, j.l_z, j.rq_mode, j.resample ? 1 : 0,
        j.estimator, !r ? "missing" : (r->diverged ? "diverged" : "ok"), v.ate_m, v.ate_deg, v.meas,
        v.bytes, v.bytes_max, v.bits_per_meas, v.paper_bits, v.encode_decode_ms, v.latency_p99_ms);
  }
  if (!csv) throw common::InputError(fmt::format("cannot write {}/sweep.csv", o.out_dir));
}

void collect(const SweepOptions& o, const std::vector<Job>& jobs) {
  write_csv(o, jobs);
  const Tables t(o, o.sequences.empty() ? dataset::sequence_names() : o.sequences);
  const std::set<std::string> tables(o.tables.begin(), o.tables.end());
  std::string md = fmt::format(
      "# qlio sweep\n\n{} s per run on the simulated suite over {}; ATE RMSE after SE(3) "
      "alignment, m/deg; X = failed or diverged. Defaults: l_p=12, l_n=3, l_z=2, rQ mode normal, "
      "rQrs on, QMAP single pass.\n\n",
      o.duration_s, o.link);
  if (tables.count("methods")) md += methods_tables(t);
  if (tables.count("ln")) {
    md += t.by_sequence("Table III a: ATE m/deg by l_n (l_z=2)", "l_n", {"1", "2", "3"},
                        [](Job& j, const std::string& v) { j.l_n = std::stoi(v); });
  }
  if (tables.count("lz")) {
    md += t.by_sequence("Table III b: ATE m/deg by l_z (l_n=3)", "l_z", {"1", "2", "3", "4"},
                        [](Job& j, const std::string& v) { j.l_z = std::stoi(v); });
  }
  if (tables.count("lnlz")) md += lnlz_table(t);
  if (tables.count("lp")) md += lp_table(t);
  if (tables.count("rqmode")) {
    md += t.by_sequence("rQ vector: unit normal (authors' code) vs residual vector (paper text)",
                        "rQ mode", {"normal", "residual"},
                        [](Job& j, const std::string& v) { j.rq_mode = v; });
  }
  if (tables.count("estimator")) {
    md +=
        t.by_sequence("QMAP (batch and sequential) vs midpoint dequantization", "estimator, l_z",
                      {"qmap 1", "qmap-seq 1", "midpoint 1", "qmap 2", "qmap-seq 2", "midpoint 2"},
                      [](Job& j, const std::string& v) {
                        j.estimator = v.substr(0, v.find(' '));
                        j.l_z = std::stoi(v.substr(v.find(' ') + 1));
                      });
  }
  std::ofstream(std::filesystem::path(o.out_dir) / "tables.md") << md;
  std::cout << md;
}

/// A run that diverged wrote its summary and is an X in the tables; a run of this sweep with no
/// summary failed (bad arguments, a crash, a missing binary) and fails the sweep, naming the first
/// one. --collect may come while runs are still going, so it fails only when none has finished.
void require_summaries(const SweepOptions& o, const std::vector<Job>& jobs) {
  std::vector<const Job*> missing;
  for (const auto& job : jobs) {
    if (!std::filesystem::exists(summary_path(o, job))) missing.push_back(&job);
  }
  const auto runs = std::filesystem::path(o.out_dir) / "runs";
  if (o.collect_only) {
    if (missing.size() < jobs.size()) return;
    throw common::InputError(fmt::format(
        "--collect: none of the {} runs has a summary.json under {} (run them first, e.g. "
        "--emit-jobs | parallel)",
        jobs.size(), runs.string()));
  }
  if (missing.empty()) return;
  throw common::InputError(
      fmt::format("{} of {} runs failed without a summary.json (X in the tables); the first, {} {}",
                  missing.size(), jobs.size(), missing.front()->key(),
                  see_log(runs / missing.front()->key() / "stderr.txt", 2)));
}

void sweep(const SweepOptions& o) {
  const auto& names = dataset::sequence_names();
  for (const auto& s : o.sequences) {
    if (std::find(names.begin(), names.end(), s) == names.end()) {
      throw common::InputError(
          fmt::format("--sequences: unknown sequence '{}' (valid: {})", s, fmt::join(names, ", ")));
    }
  }
  // Emitted jobs may run on other hosts, where the binary's path is theirs.
  const bool runs_here = !o.collect_only && (o.bags || !o.emit_jobs);
  if (runs_here && !o.qlio_binary.empty()) {
    // std::system looks a bare name up on PATH, as find_on_path does.
    const auto found = o.qlio_binary.find('/') == std::string::npos
                           ? find_on_path(o.qlio_binary)
                           : std::optional<std::string>(o.qlio_binary);
    std::error_code ec;
    if (!found || !std::filesystem::is_regular_file(*found, ec) ||
        ::access(found->c_str(), X_OK) != 0) {
      throw common::InputError(fmt::format("--qlio {}: not an executable file{}", o.qlio_binary,
                                           found ? "" : " on PATH"));
    }
  }
  parse_link_option("--link", o.link);  // refused before any run
  const std::vector<Job> jobs = build_jobs(o);
  if (o.bags && !o.collect_only) make_bags(o, jobs);
  if (o.emit_jobs) {
    const std::string binary = o.qlio_binary.empty() ? "qlio" : o.qlio_binary;
    for (const auto& job : jobs) {
      if (!std::filesystem::exists(summary_path(o, job))) {
        std::cout << command_line(binary, run_args(job, o)) << "\n";
      }
    }
    return;
  }
  common::make_output_dir((std::filesystem::path(o.out_dir) / "runs").string());
  if (!o.collect_only) run_jobs(o, jobs);
  collect(o, jobs);
  require_summaries(o, jobs);
}

}  // namespace

void add_sweep_command(CLI::App& app) {
  auto o = std::make_shared<SweepOptions>();
  auto* cmd = app.add_subcommand(
      "sweep",
      "The paper's Tables I-V on the simulated suite: runs (or lists, for GNU parallel) one "
      "`qlio run` per configuration, then writes sweep.csv and tables.md");
  cmd->add_option("--out", o->out_dir, "Output directory (runs/<key>/, sweep.csv, tables.md)")
      ->capture_default_str();
  cmd->add_option("--tables", o->tables, "Which: methods ln lz lnlz lp rqmode estimator")
      ->check(CLI::IsMember({"methods", "ln", "lz", "lnlz", "lp", "rqmode", "estimator"}))
      ->delimiter(',');
  cmd->add_option("--sequences", o->sequences, "Sequences (default: all six)")->delimiter(',');
  cmd->add_option("--sensors", o->sensors, "ouster, livox")
      ->check(CLI::IsMember({"ouster", "livox"}))
      ->delimiter(',');
  cmd->add_option("--duration", o->duration_s, "Seconds per run")
      ->check(finite_in(1.0, 3600.0))
      ->capture_default_str();
  cmd->add_option("--link", o->link, "Link of every run")->capture_default_str();
  cmd->add_option("--lp-values", o->lp_values, "l_p values of the l_p table")
      ->check(CLI::Range(1, 16))
      ->delimiter(',');
  cmd->add_option("-j,--jobs", o->jobs, "Runs at a time")->check(CLI::Range(1, 256));
  cmd->add_flag("--emit-jobs", o->emit_jobs,
                "Print the runs still to do, one shell command per line (for GNU parallel), and "
                "exit; then `qlio sweep --collect` with the same options");
  cmd->add_flag("!--no-bags", o->bags,
                "Simulate in every run instead of simulating each sequence once into DIR/bags/");
  cmd->add_flag("--collect", o->collect_only, "Only collect the finished runs into the tables");
  cmd->add_option("--qlio", o->qlio_binary, "The qlio binary the runs use (default: this one)");
  cmd->callback([o] { sweep(*o); });
}

}  // namespace qlio::cli
