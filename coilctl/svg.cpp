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

}  // namespace

std::string svg_escape(const std::string& s) {
  std::string out;
  for (char c : s) {
    if (c == '<')
      out += "&lt;";
    else if (c == '>')
      out += "&gt;";
    else if (c == '&')
      out += "&amp;";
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
  svg << "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n"
      << "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"" << kW << "\" height=\"" << kH << "\" viewBox=\"0 0 "
      << kW << ' ' << kH << "\" font-family=\"sans-serif\" font-size=\"13\">\n"
      << "<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n"
      << "<text x=\"" << kW / 2 << "\" y=\"28\" text-anchor=\"middle\" font-size=\"16\">" << svg_escape(chart.title)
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
        << svg_escape(panel.y_label) << "</text>\n";
    for (std::size_t c = 0; c < panel.series.size(); ++c) {
      const Series& s = panel.series[c];
      svg << "<g stroke=\"" << s.color << "\" fill=\"" << s.color << "\">\n<polyline fill=\"none\" stroke-width=\""
          << (s.markers ? "1\" stroke-opacity=\"0.6" : "1.5") << (s.dashed ? "\" stroke-dasharray=\"6 4" : "")
          << "\" points=\"";
      for (const auto& [x, y] : s.points) svg << number(sx(x), "%.2f") << ',' << number(sy(y), "%.2f") << ' ';
      svg << "\"/>\n";
      if (s.markers) {
        for (const auto& [x, y] : s.points) {
          svg << "<circle r=\"2\" cx=\"" << number(sx(x), "%.2f") << "\" cy=\"" << number(sy(y), "%.2f") << "\"/>\n";
        }
      }
      svg << "</g>\n";
      const double ly = top + 20 + 22.0 * static_cast<double>(c);
      svg << "<line x1=\"" << kLeft + pw + 15 << "\" x2=\"" << kLeft + pw + 45 << "\" y1=\"" << ly << "\" y2=\"" << ly
          << "\" stroke=\"" << s.color << "\" stroke-width=\"3\"" << (s.dashed ? " stroke-dasharray=\"6 4\"" : "")
          << "/>\n"
          << "<text x=\"" << kLeft + pw + 52 << "\" y=\"" << ly + 4 << "\">" << svg_escape(s.name) << "</text>\n";
    }
  }
  svg << "<text x=\"" << kLeft + pw / 2 << "\" y=\"" << kH - 15 << "\" text-anchor=\"middle\">"
      << svg_escape(chart.x_label) << "</text>\n</svg>\n";
  return svg.str();
}

}  // namespace coil::coilctl
