// The calibration certificate of `coilctl calibrate` and `coilctl coil calibrate` (--report
// FILE.html): one self-contained HTML page (inline CSS and SVG, nothing fetched) for a person to
// read and sign. It shows the fitted parameters with 1σ in every convention the fit reports, the
// residuals against the point index and on a map of the field directions, the points the fit
// down-weighted (as far as the reply tells them), and where, when and how the sweep was measured.
#pragma once

#include <nlohmann/json.hpp>
#include <set>
#include <string>

#include "client.hpp"

namespace coil::coilctl {

/// What a certificate is made from: the fit, the sweep it fitted, and what coild said about
/// itself when the fit was made.
struct CertificateSources {
  nlohmann::json fit;     ///< calibration.fit's result
  nlohmann::json sweep;   ///< the sweep.result it was fitted from (as a result file holds it)
  nlohmann::json hello;   ///< coild's hello params (its version)
  nlohmann::json status;  ///< facility.status at the fit (the magnetometers' identities)
  nlohmann::json coil;    ///< coil.describe at the fit (the coil model a sensor was measured in)
  std::string daemon;     ///< HOST:PORT of the coild that made the fit
  std::string issued;     ///< when the certificate was made, ISO 8601 UTC
};

/// The certificate page, UTF-8 HTML. Every fitted number in its tables is in a cell whose
/// `data-fit` attribute is the JSON pointer of that number in `sources.fit` (and `data-sigma`
/// that of its 1σ), so a reader or a test can trace each one back to the reply.
std::string certificate_html(const CertificateSources& sources);

/// Whether `path` asks for the certificate (it ends in .html or .htm) rather than the fit JSON.
bool is_html_report(const std::string& path);

/// Writes the report of calibration.fit's result `fit` on `sweep` (a sweep.result) to `path`:
/// the certificate for an HTML path, with what `client` (connected to `daemon`, HOST:PORT)
/// reports of the facility now; otherwise the fit JSON as it came.
void write_report(const std::string& path, Client& client, const std::string& daemon,
                  const nlohmann::json& fit, const nlohmann::json& sweep);

/// calibration.fit's `residuals` ([index, r] or [index, r_x, r_y, r_z] per point, in `unit`)
/// against the point index, one series per channel, with the points in `downweighted` (point
/// indices) ringed: an SVG line chart.
std::string residual_chart(const nlohmann::json& residuals, const std::string& title,
                           const std::string& unit, const std::set<long>& downweighted = {});

}  // namespace coil::coilctl
