#include "cli/plots.hpp"

#include <fmt/format.h>

#include <fstream>
#include <sstream>

#include "cli/process.hpp"
#include "common/error.hpp"
#include "common/output_dir.hpp"
#include "dataset/trajectory_io.hpp"

namespace qlio::cli {

namespace fs = std::filesystem;

std::string gnuplot_quote(const std::string& s) {
  std::string q = "'";
  for (const char c : s) {
    if (c == '\n') {
      q += ' ';
    } else {
      q += c == '\'' ? std::string("''") : std::string(1, c);
    }
  }
  return q + "'";
}

std::string plot_number(double value) { return fmt::format("{}", value); }

std::string gnuplot_preamble(const std::string& name, const std::string& title,
                             const PlotConfig& config) {
  if (config.width_px < 16 || config.height_px < 16 || config.width_px > 20000 ||
      config.height_px > 20000) {
    throw common::InputError(
        fmt::format("plot size {}x{} px outside 16..20000", config.width_px, config.height_px));
  }
  return fmt::format(
      "# {0}.png: {1}. Re-plot in this directory with: gnuplot {0}.gp\n"
      "set terminal pngcairo size {2},{3} noenhanced font 'sans,10'\n"
      "set output {4}\n"
      "set title {5}\n"
      "set grid\n"
      "set key outside top center horizontal\n",
      name, title, config.width_px, config.height_px, gnuplot_quote(name + ".png"),
      gnuplot_quote(title));
}

Figure trajectory_figure(const std::vector<TrajectoryCurve>& curves, const PlotConfig& config) {
  Figure f;
  f.name = "trajectory";
  f.title = "Trajectory, x-y top view (estimate aligned onto the ground truth)";
  std::string plot;
  for (const auto& curve : curves) {
    std::ostringstream text;
    text << "# t_s x_m y_m z_m\n";
    for (const auto& p : curve.poses) {
      const auto& t = p.T_world_body.translation();
      text << dataset::format_stamp(p.stamp) << ' ' << plot_number(t.x()) << ' '
           << plot_number(t.y()) << ' ' << plot_number(t.z()) << '\n';
    }
    const std::string file = curve.file_stem + ".dat";
    f.data.push_back({file, text.str()});
    plot += fmt::format("{}{} using 2:3 with lines lw 2 title {}", plot.empty() ? "" : ", \\\n  ",
                        gnuplot_quote(file), gnuplot_quote(curve.label));
  }
  f.script =
      gnuplot_preamble(f.name, f.title, config) +
      "set size ratio -1\n"
      "set xlabel 'x [m]'\n"
      "set ylabel 'y [m]'\n" +
      (plot.empty() ? std::string("set label 'no poses' at graph 0.5,0.5\nplot NaN notitle\n")
                    : "plot " + plot + "\n");
  return f;
}

std::string find_gnuplot() {
  auto path = find_on_path("gnuplot");
  if (!path) throw common::InputError("gnuplot not found (apt-get install gnuplot-nox)");
  return *path;
}

namespace {

void write_text(const fs::path& path, const std::string& text) {
  std::ofstream out(path, std::ios::binary);
  out << text;
  out.close();
  if (!out) throw common::InputError(fmt::format("cannot write {}", path.string()));
}

std::string read_text(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  std::ostringstream text;
  text << in.rdbuf();
  return text.str();
}

}  // namespace

std::vector<fs::path> render_figures(const std::vector<Figure>& figures, const fs::path& dir) {
  const std::string gnuplot = find_gnuplot();
  common::make_output_dir(dir);
  const fs::path abs = fs::absolute(dir);
  std::vector<fs::path> pngs;
  for (const auto& figure : figures) {
    for (const auto& data : figure.data) write_text(abs / data.file_name, data.text);
    const fs::path script = abs / (figure.name + ".gp");
    write_text(script, figure.script);
    const fs::path png = abs / (figure.name + ".png");
    std::error_code ec;
    fs::remove(png, ec);
    const fs::path log = abs / (figure.name + ".gnuplot.log");
    // The script names its files relative to the directory: gnuplot changes into it first.
    ChildProcess child(gnuplot, {"-e", "cd " + gnuplot_quote(abs.string()), script.string()}, log);
    const auto exit = child.wait_for(std::chrono::seconds(60));
    if (exit != 0 || !fs::exists(png)) {
      throw common::InputError(fmt::format(
          "gnuplot {} failed ({}): {}", script.string(),
          exit ? fmt::format("exit {}", *exit) : std::string("no exit in 60 s"), read_text(log)));
    }
    fs::remove(log, ec);
    pngs.push_back(dir / (figure.name + ".png"));
  }
  return pngs;
}

}  // namespace qlio::cli
