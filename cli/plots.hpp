#pragma once
// PNG figures through gnuplot: each figure is its data files (whitespace-separated columns) and a
// gnuplot script that draws NAME.png from them. Building a figure is pure (text in memory);
// render_figures writes the files into a directory and runs gnuplot there, and keeps the .dat and
// .gp next to the PNGs so that `gnuplot NAME.gp` in that directory draws the figure again.

#include <filesystem>
#include <string>
#include <vector>

#include "common/geometry.hpp"

namespace qlio::cli {

struct PlotConfig {
  int width_px = 1000;  ///< PNG width [px]
  int height_px = 600;  ///< PNG height [px]
};

/// One data file of a figure: a '#' header line naming the columns, then one row per line.
struct PlotData {
  std::string file_name;
  std::string text;
};

/// A figure: NAME.png drawn by NAME.gp from the data files (paths relative to the directory).
struct Figure {
  std::string name;
  std::string title;  ///< what it shows, for captions
  std::vector<PlotData> data;
  std::string script;
};

/// s as a gnuplot single-quoted string ('' stands for ').
std::string gnuplot_quote(const std::string& s);
/// A number as data text: the shortest decimal that reads back as the same double.
std::string plot_number(double value);
/// The script's first lines: pngcairo terminal of the configured size, output NAME.png, title.
std::string gnuplot_preamble(const std::string& name, const std::string& title,
                             const PlotConfig& config);

/// One curve of a trajectory plot: positions in the ground-truth frame (already aligned).
struct TrajectoryCurve {
  std::string label;      ///< legend, e.g. "estimate"
  std::string file_stem;  ///< data file FILE_STEM.dat: columns t_s (9 decimals) x_m y_m z_m
  common::Trajectory poses;
};

/// x-y top view of the curves, equal axis scales: "trajectory" (trajectory.png).
Figure trajectory_figure(const std::vector<TrajectoryCurve>& curves, const PlotConfig& config);

/// gnuplot on PATH; throws common::InputError "gnuplot not found (apt-get install gnuplot-nox)".
std::string find_gnuplot();

/// Writes each figure's data files and NAME.gp into dir (created) and runs gnuplot on it; the
/// PNG paths, in order. Throws common::InputError naming the figure and gnuplot's message when
/// gnuplot fails or does not write the PNG.
std::vector<std::filesystem::path> render_figures(const std::vector<Figure>& figures,
                                                  const std::filesystem::path& dir);

}  // namespace qlio::cli
