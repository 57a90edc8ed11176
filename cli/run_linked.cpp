// `qlio run` over the link: co-processor and host in one process, in virtual time, with the link's
// bit-time model delaying every message.
#include <fmt/format.h>

#include <algorithm>
#include <iostream>
#include <numeric>
#include <stdexcept>

#include "cli/run_support.hpp"
#include "common/error.hpp"
#include "common/output_dir.hpp"
#include "dataset/trajectory_io.hpp"
#include "pipeline/linked_run.hpp"
#include "protocol/codec.hpp"
#include "protocol/quantizer.hpp"

namespace qlio::cli {
namespace {

/// --link, or the default link of a run over a link.
std::string link_spec(const RunOptions& o) { return o.link.empty() ? "spi:10M" : o.link; }

pipeline::LinkedRunConfig linked_config(const RunOptions& o, const pipeline::LioProfile& profile) {
  pipeline::LinkedRunConfig c =
      pipeline::linked_run_config(profile, pipeline::parse_run_mode(o.mode));
  if (o.l_p > 0) c.quantizer.l_p = o.l_p;
  if (o.l_n > 0) c.quantizer.l_n = o.l_n;
  if (o.l_z > 0) c.quantizer.l_z = o.l_z;
  if (o.r_thr_m > 0) c.quantizer.r_thr_m = o.r_thr_m;
  if (o.r_gate_m >= 0) c.quantizer.r_gate_m = o.r_gate_m;
  set_if_named(protocol::kRqModeNames, o.rq_mode, c.quantizer.mode);
  c.resample.enabled = o.resample;
  c.resample.seed = o.seed == 0 ? c.resample.seed : o.seed;
  set_if_named(host::kQuantizedUpdateMethodNames, o.estimator, c.update.method);
  c.update.newton_steps = o.newton_steps;
  if (c.update.method == host::QuantizedUpdateMethod::kQmapSequential &&
      c.update.newton_steps > 0) {
    throw common::InputError(
        "--newton-steps: the sequential QMAP update (qmap-seq) is single pass; Newton steps are "
        "those of the batch pass, --estimator qmap");
  }
  if (o.motion_samples >= 0) c.motion_samples = o.motion_samples;
  if (o.prior_spread >= 0) c.prior_spread = o.prior_spread == 1;
  if (o.dither >= 0) c.quantizer.dither = o.dither == 1;
  if (o.max_message_bytes >= 0) c.budget.max_message_bytes = o.max_message_bytes;
  if (o.refine_iterations >= 0) c.refine.iterations = o.refine_iterations;
  if (o.plane_threshold_m > 0.0) c.coprocessor_plane_threshold_m = o.plane_threshold_m;
  set_if_named(coprocessor::kResidualAnchorNames, o.residual_anchor, c.refine.anchor);
  try {
    protocol::validate(c.quantizer);
  } catch (const std::invalid_argument& e) {
    throw common::InputError(
        fmt::format("--lp/--ln/--lz/--rthr/--gate with profile {}: {}", o.profile, e.what()));
  }
  c.link = parse_link_option("--link", link_spec(o));
  apply_impairments(c.link, o);
  c.measured_compute = !o.zero_compute;
  return c;
}

constexpr const char* kLinkedCsvHeader =
    "stamp_s,scan_id,fused,points_in,points_preprocessed,points_downsampled,matches,in_range,"
    "measurements,points_sent,groups,message_bytes,wire_bits,frames,iterations,coprocessor_ms,"
    "host_ms,encode_ms,decode_ms,update_ms,link_ms,latency_ms,cycle_ms,abandoned\n";

void write_row(std::ostream& out, const pipeline::LinkedScan& s) {
  out << fmt::format(
      "{:.9f},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{:.4f},{:.4f},{:.4f},{:.4f},{:.4f},{:.4f},"
      "{:.4f},{:.4f},{}\n",
      s.t_k.sec(), s.scan_id, s.fused ? 1 : 0, s.points_in, s.points_preprocessed,
      s.points_downsampled, s.matches, s.in_range, s.measurements, s.points_sent, s.groups,
      s.message_bytes, s.wire_bits, s.frames, s.iterations, s.coprocessor_ms, s.host_ms,
      s.encode_ms, s.decode_ms, s.update_ms, 1e3 * s.link_s, 1e3 * s.latency_s, 1e3 * s.cycle_s,
      s.abandoned);
}

struct LinkedResult {
  std::vector<pipeline::LinkedScan> scans;
  common::Trajectory estimate;
  bool diverged = false;
  std::string error;
  double wall_s = 0.0;
};

template <typename Member>
std::vector<double> column(const std::vector<pipeline::LinkedScan>& scans, Member m,
                           double scale = 1.0) {
  std::vector<double> v;
  for (const auto& s : scans) {
    if (s.fused) v.push_back(scale * static_cast<double>(s.*m));
  }
  return v;
}

double mean(const std::vector<double>& v) {
  return v.empty() ? 0.0 : std::accumulate(v.begin(), v.end(), 0.0) / static_cast<double>(v.size());
}

nlohmann::json linked_summary(const RunOptions& o, const Input& input,
                              const pipeline::LioProfile& profile, const pipeline::LinkedRun& run,
                              const LinkedResult& result, const std::filesystem::path& out) {
  const bool split = pipeline::is_split(run.config().mode);
  // The per-scan figures are over the scans that carried measurements (the split's first scan
  // only starts the map); the per-measurement ones charge every message of every fused scan,
  // that first one's included.
  std::vector<pipeline::LinkedScan> measured;
  double total_bytes = 0, total_wire = 0;
  for (const auto& s : result.scans) {
    if (!s.fused) continue;
    total_bytes += static_cast<double>(s.message_bytes);
    total_wire += static_cast<double>(s.wire_bits);
    if (s.measurements > 0 || !split) measured.push_back(s);
  }
  const auto bytes = column(measured, &pipeline::LinkedScan::message_bytes);
  const auto meas = column(measured, &pipeline::LinkedScan::measurements);
  const auto groups = column(measured, &pipeline::LinkedScan::groups);
  const auto wire = column(measured, &pipeline::LinkedScan::wire_bits);
  const double total_meas = std::accumulate(meas.begin(), meas.end(), 0.0);
  const double total_groups = std::accumulate(groups.begin(), groups.end(), 0.0);
  const auto& q = run.config().quantizer;
  nlohmann::json j = {
      {"mode", o.mode},
      {"source", input.description},
      {"profile", profile.dataset.name},
      {"link", sim_link::to_string(run.config().link)},
      {"quantizer",
       {{"l_p", q.l_p},
        {"l_n", q.l_n},
        {"l_z", q.l_z},
        {"r_max_m", q.r_max_m},
        {"r_thr_m", q.r_thr_m},
        {"r_gate_m", q.r_gate_m},
        {"rq_mode", protocol::to_string(q.mode)},
        {"dither", q.dither},
        {"resample", o.resample},
        {"estimator", host::to_string(run.config().update.method)},
        {"newton_steps", o.newton_steps},
        {"refine_iterations", run.config().refine.iterations},
        {"residual_anchor", coprocessor::to_string(run.config().refine.anchor)},
        {"host_point_var_m2", run.config().host_point_var_m2},
        {"host_acc_cov", pipeline::host_node_config(run.config()).estimator.noise.acc_cov},
        {"coprocessor_plane_threshold_m",
         pipeline::coprocessor_node_config(run.config()).association.plane_threshold_m},
        {"max_message_bytes", run.config().budget.max_message_bytes},
        {"motion_samples", run.config().motion_samples},
        {"prior_spread", run.config().prior_spread}}},
      {"scans", result.estimate.size()},
      {"scans_dropped", run.scans_dropped()},
      {"rejected_messages", run.rejected_messages()},
      {"scans_abandoned", run.scans_abandoned()},
      {"scans_timed_out", run.scans_timed_out()},
      {"diverged", result.diverged},
      {"error", result.error},
      {"measurements_per_scan_mean", mean(meas)},
      {"groups_per_scan_mean", mean(groups)},
      {"bytes_per_scan_mean", mean(bytes)},
      {"bytes_per_scan_max", bytes.empty() ? 0.0 : *std::max_element(bytes.begin(), bytes.end())},
      {"bits_per_measurement", total_meas > 0 ? 8.0 * total_bytes / total_meas : 0.0},
      {"wire_bits_per_scan_mean", mean(wire)},
      {"wire_bits_per_measurement", total_meas > 0 ? total_wire / total_meas : 0.0},
      {"encode_ms", distribution_json(column(measured, &pipeline::LinkedScan::encode_ms))},
      {"decode_ms", distribution_json(column(measured, &pipeline::LinkedScan::decode_ms))},
      {"coprocessor_ms",
       distribution_json(column(measured, &pipeline::LinkedScan::coprocessor_ms))},
      {"host_ms", distribution_json(column(measured, &pipeline::LinkedScan::host_ms))},
      {"link_ms", distribution_json(column(measured, &pipeline::LinkedScan::link_s, 1e3))},
      {"latency_ms", distribution_json(column(measured, &pipeline::LinkedScan::latency_s, 1e3))},
      {"link_totals",
       {{"messages", run.totals().messages},
        {"message_bytes", run.totals().message_bytes},
        {"wire_bits", run.totals().wire_bits},
        {"frames", run.totals().frames},
        {"messages_lost", run.totals().messages_lost},
        {"error_frames", run.totals().error_frames},
        {"virtual_s", run.virtual_time_s()}}},
      {"wall_s", result.wall_s},
      {"peak_rss_kib", peak_rss_kib()},
      {"out_dir", out.string()},
  };
  // The paper's count is of quantized residual codes: it has no meaning for float32 residuals
  // (rqrs) or compressed scans.
  if (run.config().mode == pipeline::RunMode::kQlio) {
    j["paper_bits_per_measurement"] =
        total_meas > 0
            ? protocol::paper_bits_per_measurement(q, static_cast<std::size_t>(total_groups),
                                                   static_cast<std::size_t>(total_meas))
            : 0.0;
  }
  if (!split) {  // measurements are the points the host's estimator used; these, the points sent
    j["points_sent_per_scan_mean"] = mean(column(measured, &pipeline::LinkedScan::points_sent));
  }
  j["impairments"] = sim_link::to_string(run.config().link.impairments);
  if (const sim_link::CanBusStats* bus = run.link().can_bus_stats()) {
    const double span_s = run.virtual_time_s();
    j["background"] = sim_link::to_string(run.config().link.can_background);
    j["can_bus"] = {{"frames", bus->frames},
                    {"background_frames", bus->background_frames},
                    {"error_frames", bus->error_frames},
                    {"retransmissions", bus->retransmissions},
                    {"frames_lost", bus->frames_lost},
                    {"busy_s", bus->busy_s},
                    {"bus_load", span_s > 0 ? bus->busy_s / span_s : 0.0}};
  }
  const double encode_decode = mean(column(measured, &pipeline::LinkedScan::encode_ms)) +
                               mean(column(measured, &pipeline::LinkedScan::decode_ms));
  j["encode_decode_ms_mean"] = encode_decode;
  return j;
}

void print_linked(const nlohmann::json& j) {
  std::cout << fmt::format("qlio run ({} over {}): {}\n", j["mode"].get<std::string>(),
                           j["link"].get<std::string>(), j["source"].get<std::string>());
  std::cout << fmt::format(
      "  scans          {} fused ({} dropped, {} abandoned, {} timed out, {} rejected "
      "messages){}\n",
      j["scans"].get<int64_t>(), j["scans_dropped"].get<int64_t>(),
      j["scans_abandoned"].get<int64_t>(), j["scans_timed_out"].get<int64_t>(),
      j["rejected_messages"].get<int64_t>(), j["diverged"].get<bool>() ? "  DIVERGED" : "");
  std::cout << fmt::format(
      "  per scan       {:.1f} measurements in {:.1f} groups, {:.0f} B mean / {:.0f} B max, "
      "{:.0f} bits on the wire\n",
      j["measurements_per_scan_mean"].get<double>(), j["groups_per_scan_mean"].get<double>(),
      j["bytes_per_scan_mean"].get<double>(), j["bytes_per_scan_max"].get<double>(),
      j["wire_bits_per_scan_mean"].get<double>());
  if (j.contains("can_bus")) {
    const auto& bus = j["can_bus"];
    std::cout << fmt::format(
        "  can bus        load {:.1f} %, {} background frames, {} error frames, {} frames lost "
        "({} messages lost; impairments {}, background {})\n",
        100.0 * bus["bus_load"].get<double>(), bus["background_frames"].get<uint64_t>(),
        bus["error_frames"].get<uint64_t>(), bus["frames_lost"].get<uint64_t>(),
        j["link_totals"]["messages_lost"].get<uint64_t>(), j["impairments"].get<std::string>(),
        j["background"].get<std::string>());
  } else if (j["impairments"] != "none") {
    std::cout << fmt::format("  link           {} messages lost (impairments {})\n",
                             j["link_totals"]["messages_lost"].get<uint64_t>(),
                             j["impairments"].get<std::string>());
  }
  std::cout << fmt::format("  bits/meas.     {:.2f} (every bit of the messages{})\n",
                           j["bits_per_measurement"].get<double>(),
                           j.contains("paper_bits_per_measurement")
                               ? fmt::format("; the paper's accounting: {:.2f}",
                                             j["paper_bits_per_measurement"].get<double>())
                           : j.contains("points_sent_per_scan_mean")
                               ? fmt::format(" / points used; {:.1f} points sent per scan",
                                             j["points_sent_per_scan_mean"].get<double>())
                               : std::string());
  std::cout << fmt::format(
      "  time/scan      co-processor {:.2f} ms, host {:.2f} ms (encode {:.3f}, decode {:.3f}), "
      "link {:.2f} ms\n",
      j["coprocessor_ms"]["median_ms"].get<double>(), j["host_ms"]["median_ms"].get<double>(),
      j["encode_ms"]["median_ms"].get<double>(), j["decode_ms"]["median_ms"].get<double>(),
      j["link_ms"]["median_ms"].get<double>());
  std::cout << fmt::format("  latency        p50 {:.2f} ms, p99 {:.2f} ms, max {:.2f} ms\n",
                           j["latency_ms"]["median_ms"].get<double>(),
                           j["latency_ms"]["p99_ms"].get<double>(),
                           j["latency_ms"]["max_ms"].get<double>());
  std::cout << fmt::format("  wall           {:.2f} s, peak memory {:.1f} MiB\n",
                           j["wall_s"].get<double>(), j["peak_rss_kib"].get<double>() / 1024.0);
  print_accuracy(j);
  std::cout << fmt::format("  output         {}\n", j["out_dir"].get<std::string>());
}

LinkedResult run_events(Input& input, pipeline::LinkedRun& run, std::ostream& csv, bool quiet) {
  LinkedResult result;
  const auto t_start = Clock::now();
  Progress progress(input.duration_s, quiet);
  std::optional<common::Stamp> first;
  auto consume = [&](std::vector<pipeline::LinkedScan> batch) {
    for (auto& s : batch) {
      write_row(csv, s);
      if (s.fused) {
        if (!s.pose.T_world_body.matrix().allFinite() ||
            s.pose.T_world_body.translation().norm() > 1e5) {
          result.diverged = true;
        } else if (!result.diverged) {
          result.estimate.push_back(s.pose);
        }
      }
      result.scans.push_back(std::move(s));
    }
  };
  try {
    while (!result.diverged) {
      auto event = input.source->next();
      if (!event) break;
      const common::Stamp at = common::available_at(*event);
      if (!first) first = at;
      run.add(*event);
      consume(run.take_scans());
      progress.update(at.sec_since(*first), static_cast<int64_t>(result.estimate.size()));
    }
  } catch (const common::InputError& e) {
    result.error = e.what();
  }
  run.finish();
  consume(run.take_scans());
  result.wall_s = std::chrono::duration<double>(Clock::now() - t_start).count();
  return result;
}

}  // namespace

void run_linked(const RunOptions& o) {
  const pipeline::LioProfile profile = [&] {
    pipeline::LioProfile p = pipeline::load_lio_profile(o.profile);
    if (o.threads > 0) p.central.association.threads = o.threads;
    return p;
  }();
  if (!o.gt_path.empty() && o.source.rfind("sim:", 0) == 0) {
    throw common::InputError("--gt applies to bag sources; a sim: source has its own ground truth");
  }
  const pipeline::LinkedRunConfig config = linked_config(o, profile);
  const std::string warning =
      scan_cycle_warning(config, link_spec(o), profile.dataset.scan_period_s);
  if (!warning.empty()) std::cerr << warning << "\n";
  Input input = open_input(o, profile);
  const std::optional<common::Trajectory> gt = load_ground_truth(o, input);
  const std::filesystem::path out = common::make_output_dir(o.out_dir);

  pipeline::LinkedRun run(config, wall_seconds);
  std::ofstream csv = open_output(out / "scans.csv");
  csv << kLinkedCsvHeader;
  const LinkedResult result = run_events(input, run, csv, o.quiet);
  csv.close();
  if (!csv)
    throw common::InputError(fmt::format("writing {} failed", (out / "scans.csv").string()));
  dataset::write_tum(out / "trajectory.tum", result.estimate);
  nlohmann::json summary = linked_summary(o, input, profile, run, result, out);
  add_accuracy(summary, gt, input, result.estimate, out);
  open_output(out / "summary.json") << summary.dump(2) << "\n";
  if (o.json) {
    std::cout << summary.dump(2) << "\n";
  } else {
    print_linked(summary);
  }
  if (!result.error.empty()) {
    throw common::InputError(fmt::format("{} (stopped after {} scans; outputs in {})", result.error,
                                         result.estimate.size(), out.string()));
  }
  if (result.estimate.empty()) {
    throw common::InputError(fmt::format(
        "no scan was fused ({} dropped before the link was up or the IMU initialized; {}); "
        "outputs in {}",
        run.scans_dropped(), run.last_error().empty() ? "no error" : run.last_error(),
        out.string()));
  }
  if (result.diverged) {
    throw common::InputError(fmt::format("the estimate diverged after {} scans (outputs in {})",
                                         result.estimate.size(), out.string()));
  }
}

}  // namespace qlio::cli
