// SVG charts for coilctl's plots: line charts (calibration residuals, profile playback) as
// stacked panels sharing one x axis, with gridlines, 1-2-5 ticks, axis labels and a legend; and
// direction maps (a sweep's field directions, coloured by a value such as the fit residual).
// Each is one <svg> element without an XML declaration (optional for UTF-8), so the same markup
// is a standalone .svg file and goes inline into an HTML page.
#pragma once

#include <optional>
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
  bool rings = false;  ///< an open ring at every point and no line: points picked out of others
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

/// `s` with <, >, & and " escaped: text or an attribute value in SVG or HTML.
std::string xml_escape(const std::string& s);
/// `v` with a printf format ("%g" by default).
std::string number(double v, const char* format = "%g");
std::string line_chart(const Chart& chart);

/// A direction on a DirectionMap.
struct MapPoint {
  double latitude_deg = 0;   ///< -90 .. 90: asin(z / |B|)
  double longitude_deg = 0;  ///< -180 .. 180: atan2(y, x)
  std::optional<double> value;  ///< coloured by it on the map's colour scale; none: grey
  bool ringed = false;          ///< circled in black (e.g. a point the fit down-weighted)
};

struct DirectionMap {
  std::string title;
  std::string value_label;  ///< the colour scale's label, with its unit
  std::string ring_label;   ///< the legend of ringed points ("" when none is ringed)
  std::vector<MapPoint> points;
};

/// Latitude against longitude (equirectangular, 30° grid), each point coloured by its value on
/// a viridis scale from 0 to the largest value, with the colour bar as its legend.
std::string direction_map(const DirectionMap& map);

}  // namespace coil::coilctl
