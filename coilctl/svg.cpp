#include "svg.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <sstream>

namespace coil::coilctl {

namespace {

// A 1-2-5 step giving about `target` intervals over `span`.
double nice_step(double span, int target) {
  double raw = span / target;
  double mag = std::pow(10.0, std::floor(std::log10(raw)));
  for (double m : {1.0, 2.0, 5.0, 10.0}) {
    if (raw <= m * mag) return m * mag;
  }
  return 10.0 * mag;
}

struct Range {
  double lo = 1e300, hi = -1e300;
  void add(double v) {
    lo = std::min(lo, v);
    hi = std::max(hi, v);
  }
};

// Viridis (matplotlib's perceptually uniform map) at nine stops: dark blue for 0 to yellow for
// the top of the scale, readable in greyscale print and by colour-blind readers.
std::string viridis(double t) {
  static constexpr double kStops[][3] = {{68, 1, 84},    {71, 45, 123},  {59, 82, 139},
                                         {44, 114, 142}, {33, 145, 140}, {40, 174, 128},
                                         {94, 201, 98},  {173, 220, 48}, {253, 231, 37}};
  constexpr int kLast = 8;
  const double u = std::clamp(t, 0.0, 1.0) * kLast;
  const int i = std::min(static_cast<int>(u), kLast - 1);
  const double f = u - i;
  char buf[8];
  std::snprintf(
      buf, sizeof buf, "#%02x%02x%02x",
      static_cast<int>(std::lround(kStops[i][0] + f * (kStops[i + 1][0] - kStops[i][0]))),
      static_cast<int>(std::lround(kStops[i][1] + f * (kStops[i + 1][1] - kStops[i][1]))),
      static_cast<int>(std::lround(kStops[i][2] + f * (kStops[i + 1][2] - kStops[i][2]))));
  return buf;
}

}  // namespace

std::string xml_escape(const std::string& s) {
  std::string out;
  for (char c : s) {
    if (c == '<')
      out += "&lt;";
    else if (c == '>')
      out += "&gt;";
    else if (c == '&')
      out += "&amp;";
    else if (c == '"')
      out += "&quot;";
    else
      out += c;
  }
  return out;
}

std::string number(double v, const char* format) {
  char buf[48];
  std::snprintf(buf, sizeof buf, format, v);
  return buf;
}

std::string line_chart(const Chart& chart) {
  constexpr double kW = 960, kPanelH = 430, kLeft = 90, kRight = 150, kTop = 50, kBottom = 60, kGap = 30;
  const std::size_t panels = std::max<std::size_t>(1, chart.panels.size());
  const double ph = chart.panels.size() > 1 ? 260.0 : kPanelH;
  const double kH = kTop + kBottom + ph * static_cast<double>(panels) + kGap * static_cast<double>(panels - 1);
  const double pw = kW - kLeft - kRight;
  Range xr;
  for (const auto& panel : chart.panels)
    for (const auto& s : panel.series)
      for (const auto& [x, y] : s.points) xr.add(x);
  if (xr.hi < xr.lo) xr = {0, 1};
  if (xr.hi <= xr.lo) xr.hi = xr.lo + 1;
  auto sx = [&](double x) { return kLeft + (x - xr.lo) / (xr.hi - xr.lo) * pw; };

  std::ostringstream svg;
  svg << "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"" << kW << "\" height=\"" << kH << "\" viewBox=\"0 0 "
      << kW << ' ' << kH << "\" font-family=\"sans-serif\" font-size=\"13\">\n"
      << "<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n"
      << "<text x=\"" << kW / 2 << "\" y=\"28\" text-anchor=\"middle\" font-size=\"16\">" << xml_escape(chart.title)
      << "</text>\n";
  for (std::size_t p = 0; p < chart.panels.size(); ++p) {
    const Panel& panel = chart.panels[p];
    const double top = kTop + static_cast<double>(p) * (ph + kGap);
    Range yr = chart.include_zero ? Range{0, 0} : Range{};
    for (const auto& s : panel.series)
      for (const auto& [x, y] : s.points) yr.add(y);
    if (yr.hi - yr.lo < 1e-12) yr.lo -= 1, yr.hi += 1;
    const double pad = 0.05 * (yr.hi - yr.lo);
    yr.lo -= pad;
    yr.hi += pad;
    auto sy = [&](double y) { return top + (yr.hi - y) / (yr.hi - yr.lo) * ph; };
    const double ystep = nice_step(yr.hi - yr.lo, 8);
    for (double y = std::ceil(yr.lo / ystep) * ystep; y <= yr.hi; y += ystep) {
      const double v = std::abs(y) < ystep * 1e-9 ? 0.0 : y;
      svg << "<line x1=\"" << kLeft << "\" x2=\"" << kLeft + pw << "\" y1=\"" << sy(v) << "\" y2=\"" << sy(v)
          << "\" stroke=\"" << (v == 0.0 ? "#888" : "#e5e5e5") << "\"/>\n"
          << "<text x=\"" << kLeft - 8 << "\" y=\"" << sy(v) + 4 << "\" text-anchor=\"end\">" << number(v)
          << "</text>\n";
    }
    double xstep = nice_step(xr.hi - xr.lo, 10);
    if (chart.integer_x) xstep = std::max(1.0, xstep);
    for (double x = std::ceil(xr.lo / xstep) * xstep; x <= xr.hi; x += xstep) {
      svg << "<line x1=\"" << sx(x) << "\" x2=\"" << sx(x) << "\" y1=\"" << top + ph << "\" y2=\"" << top + ph + 5
          << "\" stroke=\"black\"/>\n";
      if (p + 1 == chart.panels.size()) {
        svg << "<text x=\"" << sx(x) << "\" y=\"" << top + ph + 20 << "\" text-anchor=\"middle\">" << number(x)
            << "</text>\n";
      }
    }
    svg << "<rect x=\"" << kLeft << "\" y=\"" << top << "\" width=\"" << pw << "\" height=\"" << ph
        << "\" fill=\"none\" stroke=\"black\"/>\n"
        << "<text transform=\"translate(22," << top + ph / 2 << ") rotate(-90)\" text-anchor=\"middle\">"
        << xml_escape(panel.y_label) << "</text>\n";
    for (std::size_t c = 0; c < panel.series.size(); ++c) {
      const Series& s = panel.series[c];
      svg << "<g stroke=\"" << s.color << "\" fill=\"" << s.color << "\">\n";
      if (s.rings) {
        for (const auto& [x, y] : s.points) {
          svg << "<circle r=\"5\" fill=\"none\" stroke-width=\"1.5\" cx=\"" << number(sx(x), "%.2f")
              << "\" cy=\"" << number(sy(y), "%.2f") << "\"/>\n";
        }
      } else {
        svg << "<polyline fill=\"none\" stroke-width=\""
            << (s.markers ? "1\" stroke-opacity=\"0.6" : "1.5")
            << (s.dashed ? "\" stroke-dasharray=\"6 4" : "") << "\" points=\"";
        for (const auto& [x, y] : s.points)
          svg << number(sx(x), "%.2f") << ',' << number(sy(y), "%.2f") << ' ';
        svg << "\"/>\n";
      }
      if (s.markers) {
        for (const auto& [x, y] : s.points) {
          svg << "<circle r=\"2\" cx=\"" << number(sx(x), "%.2f") << "\" cy=\""
              << number(sy(y), "%.2f") << "\"/>\n";
        }
      }
      svg << "</g>\n";
      const double ly = top + 20 + 22.0 * static_cast<double>(c);
      if (s.rings) {
        svg << "<circle r=\"5\" fill=\"none\" stroke-width=\"1.5\" stroke=\"" << s.color
            << "\" cx=\"" << kLeft + pw + 30 << "\" cy=\"" << ly << "\"/>\n";
      } else {
        svg << "<line x1=\"" << kLeft + pw + 15 << "\" x2=\"" << kLeft + pw + 45 << "\" y1=\"" << ly
            << "\" y2=\"" << ly << "\" stroke=\"" << s.color << "\" stroke-width=\"3\""
            << (s.dashed ? " stroke-dasharray=\"6 4\"" : "") << "/>\n";
      }
      svg << "<text x=\"" << kLeft + pw + 52 << "\" y=\"" << ly + 4 << "\">" << xml_escape(s.name)
          << "</text>\n";
    }
  }
  svg << "<text x=\"" << kLeft + pw / 2 << "\" y=\"" << kH - 15 << "\" text-anchor=\"middle\">"
      << xml_escape(chart.x_label) << "</text>\n</svg>\n";
  return svg.str();
}

std::string direction_map(const DirectionMap& map) {
  constexpr double kW = 960, kH = 480, kLeft = 70, kTop = 50, kPlotW = 720, kPlotH = 360;
  constexpr double kBarX = kLeft + kPlotW + 40, kBarW = 18;
  auto sx = [&](double lon) { return kLeft + (lon + 180.0) / 360.0 * kPlotW; };
  auto sy = [&](double lat) { return kTop + (90.0 - lat) / 180.0 * kPlotH; };
  double largest = 0;
  bool any_value = false;
  for (const auto& p : map.points) {
    if (!p.value) continue;
    any_value = true;
    largest = std::max(largest, *p.value);
  }
  // The scale runs from 0 to a round number at or above the largest value.
  const double step = nice_step(largest > 0 ? largest : 1.0, 5);
  const double top = std::max(step, std::ceil(largest / step) * step);

  std::ostringstream svg;
  svg << "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"" << kW << "\" height=\"" << kH
      << "\" viewBox=\"0 0 " << kW << ' ' << kH
      << "\" font-family=\"sans-serif\" font-size=\"13\">\n"
      << "<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n"
      << "<text x=\"" << kW / 2 << "\" y=\"28\" text-anchor=\"middle\" font-size=\"16\">"
      << xml_escape(map.title) << "</text>\n";
  for (int lon = -180; lon <= 180; lon += 30) {
    svg << "<line x1=\"" << sx(lon) << "\" x2=\"" << sx(lon) << "\" y1=\"" << kTop << "\" y2=\""
        << kTop + kPlotH << "\" stroke=\"" << (lon == 0 ? "#888" : "#e5e5e5") << "\"/>\n";
    if (lon % 60 == 0) {
      svg << "<text x=\"" << sx(lon) << "\" y=\"" << kTop + kPlotH + 20
          << "\" text-anchor=\"middle\">" << lon << "</text>\n";
    }
  }
  for (int lat = -90; lat <= 90; lat += 30) {
    svg << "<line x1=\"" << kLeft << "\" x2=\"" << kLeft + kPlotW << "\" y1=\"" << sy(lat)
        << "\" y2=\"" << sy(lat) << "\" stroke=\"" << (lat == 0 ? "#888" : "#e5e5e5") << "\"/>\n"
        << "<text x=\"" << kLeft - 8 << "\" y=\"" << sy(lat) + 4 << "\" text-anchor=\"end\">" << lat
        << "</text>\n";
  }
  svg << "<rect x=\"" << kLeft << "\" y=\"" << kTop << "\" width=\"" << kPlotW << "\" height=\""
      << kPlotH << "\" fill=\"none\" stroke=\"black\"/>\n"
      << "<text transform=\"translate(22," << kTop + kPlotH / 2
      << ") rotate(-90)\" text-anchor=\"middle\">latitude (°)</text>\n"
      << "<text x=\"" << kLeft + kPlotW / 2 << "\" y=\"" << kTop + kPlotH + 42
      << "\" text-anchor=\"middle\">longitude (°)</text>\n";
  for (const auto& p : map.points) {
    svg << "<circle r=\"4.5\" stroke=\"white\" stroke-width=\"0.5\" cx=\""
        << number(sx(p.longitude_deg), "%.2f") << "\" cy=\"" << number(sy(p.latitude_deg), "%.2f")
        << "\" fill=\"" << (p.value ? viridis(*p.value / top) : std::string("#999")) << "\"/>\n";
  }
  for (const auto& p : map.points) {
    if (!p.ringed) continue;
    svg << "<circle r=\"7\" fill=\"none\" stroke=\"black\" stroke-width=\"1.5\" cx=\""
        << number(sx(p.longitude_deg), "%.2f") << "\" cy=\"" << number(sy(p.latitude_deg), "%.2f")
        << "\"/>\n";
  }
  if (!map.ring_label.empty()) {
    const double ly = kTop + kPlotH + 38;
    svg << "<circle r=\"7\" fill=\"none\" stroke=\"black\" stroke-width=\"1.5\" cx=\"" << kLeft + 8
        << "\" cy=\"" << ly - 4 << "\"/>\n<text x=\"" << kLeft + 22 << "\" y=\"" << ly << "\">"
        << xml_escape(map.ring_label) << "</text>\n";
  }
  if (any_value) {
    // The colour bar: a vertical gradient through the same stops, 0 at the bottom.
    svg << "<defs><linearGradient id=\"scale\" x1=\"0\" y1=\"1\" x2=\"0\" y2=\"0\">";
    for (int i = 0; i <= 8; ++i) {
      svg << "<stop offset=\"" << i / 8.0 << "\" stop-color=\"" << viridis(i / 8.0) << "\"/>";
    }
    svg << "</linearGradient></defs>\n"
        << "<rect x=\"" << kBarX << "\" y=\"" << kTop << "\" width=\"" << kBarW << "\" height=\""
        << kPlotH << "\" fill=\"url(#scale)\" stroke=\"black\"/>\n";
    for (double v = 0; v <= top + step * 1e-9; v += step) {
      const double y = kTop + kPlotH - v / top * kPlotH;
      svg << "<line x1=\"" << kBarX + kBarW << "\" x2=\"" << kBarX + kBarW + 5 << "\" y1=\"" << y
          << "\" y2=\"" << y << "\" stroke=\"black\"/>\n<text x=\"" << kBarX + kBarW + 8
          << "\" y=\"" << y + 4 << "\">" << number(v) << "</text>\n";
    }
    svg << "<text transform=\"translate(" << kW - 14 << "," << kTop + kPlotH / 2
        << ") rotate(-90)\" text-anchor=\"middle\">" << xml_escape(map.value_label) << "</text>\n";
  }
  svg << "</svg>\n";
  return svg.str();
}

}  // namespace coil::coilctl
