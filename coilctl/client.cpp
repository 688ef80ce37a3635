// Client: blocking calls built from Asio's asynchronous operations and io_context::run_for, which
// gives every connect, read and write its own deadline without threads.
#include "client.hpp"

#include <boost/asio/connect.hpp>
#include <boost/asio/read_until.hpp>
#include <boost/asio/write.hpp>
#include <iostream>
#include <istream>

#include <pwd.h>
#include <unistd.h>

#include <cstdlib>
#include <cstring>

namespace coil::coilctl {

namespace asio = boost::asio;
using nlohmann::json;
using Clock = std::chrono::steady_clock;

namespace {

// A sweep result of thousands of points is a few MB; anything far beyond is not coild.
constexpr std::size_t kMaxLineBytes = 256u << 20;

Clock::duration seconds(double s) {
  return std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(s));
}

}  // namespace

RpcFailure::RpcFailure(int c, std::string m, json d)
    : std::runtime_error(m), code(c), message(std::move(m)), data(std::move(d)) {}

std::string RpcFailure::reason() const {
  if (data.is_object() && data.contains("reason") && data["reason"].is_string()) {
    return data["reason"].get<std::string>();
  }
  return "";
}

json RpcFailure::to_json() const {
  json j{{"code", code}, {"message", message}};
  if (!data.is_null()) j["data"] = data;
  return j;
}

std::string first_magnetometer(Client& client) {
  json s = client.call("facility.status");
  for (const auto& d : s["devices"]) {
    if (d.value("kind", "") == "magnetometer") return d.value("name", "");
  }
  throw std::runtime_error("coild has no magnetometer configured");
}

int exit_code_for(const RpcFailure& e) { return e.code == -32008 ? kExitTimeout : kExitRpc; }

Client::Client(const ConnectOptions& options)
    : buffer_(kMaxLineBytes), timeout_s_(options.timeout_s), owner_(options.owner), lease_s_(options.lease_s) {
  peer_ = options.host + ":" + std::to_string(options.port);
  asio::ip::tcp::resolver resolver(io_);
  boost::system::error_code ec;
  auto endpoints = resolver.resolve(options.host, std::to_string(options.port), ec);
  if (ec) throw ConnectError("cannot resolve " + options.host + ": " + ec.message());

  bool done = false;
  asio::async_connect(socket_, endpoints, [&](boost::system::error_code e, const auto&) {
    done = true;
    ec = e;
  });
  io_.restart();
  io_.run_for(seconds(timeout_s_));
  if (!done) {
    socket_.close();
    io_.restart();
    io_.run();
    throw TimeoutError("no connection to coild at " + peer_ + " within " +
                       std::to_string(timeout_s_) + " s");
  }
  if (ec) throw ConnectError("cannot connect to coild at " + peer_ + ": " + ec.message());

  auto line = read_line(seconds(timeout_s_));
  if (!line) throw TimeoutError("coild at " + peer_ + " sent no hello");
  json hello = json::parse(*line, nullptr, false);
  if (hello.is_object() && hello.contains("error") && hello["error"].is_object()) {
    const json& e = hello["error"];
    throw RpcFailure(e.value("code", 0), e.value("message", ""), e.value("data", json(nullptr)));
  }
  if (!hello.is_object() || hello.value("method", "") != "hello") {
    throw ConnectError(peer_ + " did not greet like coild (no hello notification)");
  }
  hello_ = hello.value("params", json::object());
  if (!options.token.empty()) call("auth", {{"token", options.token}});
}

std::string ConnectOptions::default_owner() {
  if (const char* owner = std::getenv("COILD_OWNER"); owner && *owner) return owner;
  std::string user = "unknown";
  if (const passwd* pw = getpwuid(geteuid())) user = pw->pw_name;
  char host[256] = {};
  if (gethostname(host, sizeof host - 1) != 0) std::strcpy(host, "localhost");
  return user + "@" + host;
}

json Client::take_control(bool force) {
  json params{{"owner", owner_}};
  if (lease_s_) params["lease_s"] = *lease_s_;
  if (force) params["force"] = true;
  json result = call("control.acquire", params);
  const json holder = result.value("holder", json::object());
  held_lease_s_ = holder.is_object() ? holder.value("lease_s", 0.0) : 0.0;
  return result;
}

void Client::keep_control() {
  if (held_lease_s_ <= 0.0 || Clock::now() - last_request_ < seconds(held_lease_s_ / 3.0)) return;
  try {
    call("control.renew");
  } catch (const RpcFailure& e) {
    held_lease_s_ = 0.0;
    std::cerr << "coilctl: control is no longer held by " << owner_ << ": " << e.message << '\n';
  }
}

std::optional<std::string> Client::read_line(Clock::duration wait) {
  bool done = false;
  boost::system::error_code ec;
  std::size_t n = 0;
  asio::async_read_until(socket_, buffer_, '\n', [&](boost::system::error_code e, std::size_t k) {
    done = true;
    ec = e;
    n = k;
  });
  io_.restart();
  io_.run_for(wait);
  if (!done) {
    // Bytes already read stay in buffer_, so a line split across a deadline is not lost.
    socket_.cancel();
    io_.restart();
    io_.run();
  }
  if (ec == asio::error::operation_aborted) return std::nullopt;
  if (ec == asio::error::eof) throw ConnectError("coild at " + peer_ + " closed the connection");
  if (ec) throw ConnectError("connection to coild at " + peer_ + " lost: " + ec.message());
  std::string line(n, '\0');
  std::istream in(&buffer_);
  in.read(line.data(), static_cast<std::streamsize>(n));
  while (!line.empty() && (line.back() == '\n' || line.back() == '\r')) line.pop_back();
  return line;
}

void Client::write_line(const std::string& line, Clock::duration wait) {
  std::string out = line + "\n";
  bool done = false;
  boost::system::error_code ec;
  asio::async_write(socket_, asio::buffer(out), [&](boost::system::error_code e, std::size_t) {
    done = true;
    ec = e;
  });
  io_.restart();
  io_.run_for(wait);
  if (!done) {
    socket_.close();
    io_.restart();
    io_.run();
    throw TimeoutError("coild at " + peer_ + " does not read its requests");
  }
  if (ec) throw ConnectError("connection to coild at " + peer_ + " lost: " + ec.message());
}

json Client::await_reply(const json& id, double timeout_s) {
  const auto deadline = Clock::now() + seconds(timeout_s);
  for (;;) {
    auto now = Clock::now();
    if (now >= deadline) {
      throw TimeoutError("no reply from coild within " + std::to_string(timeout_s) + " s");
    }
    auto line = read_line(deadline - now);
    if (!line) continue;
    if (line->empty()) continue;
    json msg = json::parse(*line, nullptr, false);
    if (msg.is_discarded()) throw std::runtime_error("coild sent a line that is not JSON");
    if (msg.is_array()) {
      if (id.is_null()) return msg;  // the reply to a batch sent with `raw`
      continue;
    }
    if (!msg.is_object()) continue;
    if (msg.contains("method") && !msg.contains("id")) {
      notifications_.push_back(std::move(msg));
      continue;
    }
    // A framing error (oversized line, ...) is answered with id null: it is ours, we sent it.
    if (msg.value("id", json(nullptr)) == id || msg.value("id", json(nullptr)).is_null())
      return msg;
  }
}

json Client::call_raw(json request, std::optional<double> timeout_s) {
  json id = nullptr;
  if (request.is_object()) {
    if (!request.contains("jsonrpc")) request["jsonrpc"] = "2.0";
    if (!request.contains("id")) request["id"] = next_id_++;
    id = request["id"];
  }
  double t = timeout_s.value_or(timeout_s_);
  last_request_ = Clock::now();  // every request renews the owner's lease
  write_line(request.dump(), seconds(t));
  return await_reply(id, t);
}

json Client::call(const std::string& method, const json& params, std::optional<double> timeout_s) {
  json request{{"jsonrpc", "2.0"}, {"id", next_id_++}, {"method", method}};
  if (!params.is_null()) request["params"] = params;
  json reply = call_raw(std::move(request), timeout_s);
  if (reply.contains("error")) {
    const json& e = reply["error"];
    if (!e.is_object()) throw RpcFailure(0, "malformed error reply", nullptr);
    throw RpcFailure(e.value("code", 0), e.value("message", ""), e.value("data", json(nullptr)));
  }
  return reply.value("result", json(nullptr));
}

std::optional<json> Client::next_notification(std::chrono::milliseconds wait) {
  const auto deadline = Clock::now() + wait;
  while (notifications_.empty()) {
    auto now = Clock::now();
    if (now >= deadline) return std::nullopt;
    auto line = read_line(deadline - now);
    if (!line) return std::nullopt;
    json msg = json::parse(*line, nullptr, false);
    if (msg.is_object() && msg.contains("method") && !msg.contains("id")) {
      notifications_.push_back(std::move(msg));
    }
  }
  json n = std::move(notifications_.front());
  notifications_.pop_front();
  return n;
}

}  // namespace coil::coilctl
