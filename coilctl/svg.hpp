// SVG line charts for coilctl's plots (calibration residuals, profile playback): stacked panels
// sharing one x axis, with gridlines, 1-2-5 ticks, axis labels and a legend.
#pragma once

#include <string>
#include <utility>
#include <vector>

namespace coil::coilctl {

struct Series {
  std::string name;
  std::string color;  ///< an SVG colour, e.g. "#1f77b4"
  std::vector<std::pair<double, double>> points;  ///< (x, y), drawn in this order
  bool markers = false;  ///< a dot at every point, the line drawn faint
  bool dashed = false;
};

struct Panel {
  std::string y_label;
  std::vector<Series> series;
};

struct Chart {
  std::string title;
  std::string x_label;
  std::vector<Panel> panels;
  bool integer_x = false;  ///< x ticks at whole numbers only (point indices)
  bool include_zero = true;  ///< every y range reaches 0 (residuals are read against it)
};

std::string svg_escape(const std::string& s);
/// `v` with a printf format ("%g" by default).
std::string number(double v, const char* format = "%g");
std::string line_chart(const Chart& chart);

}  // namespace coil::coilctl
