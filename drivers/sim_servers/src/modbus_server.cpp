// coil-sim's Modbus TCP / RTU slave: a libmodbus mapping kept in step with the facility.
#include <modbus.h>
#include <poll.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstring>
#include <optional>
#include <stdexcept>
#include <vector>

#include <spdlog/spdlog.h>

#include "coil/drivers/modbus_codec.hpp"
#include "coil/drivers/sim/facility.hpp"
#include "coil/sim_servers/servers.hpp"
#include "net.hpp"

namespace coil::drivers::sim {
namespace {

struct ModbusDeleter {
  void operator()(modbus_t* ctx) const noexcept {
    modbus_close(ctx);
    modbus_free(ctx);
  }
};
struct MappingDeleter {
  void operator()(modbus_mapping_t* m) const noexcept { modbus_mapping_free(m); }
};
using ModbusPtr = std::unique_ptr<modbus_t, ModbusDeleter>;
using MappingPtr = std::unique_ptr<modbus_mapping_t, MappingDeleter>;

std::uint16_t be16(const std::uint8_t* p) { return static_cast<std::uint16_t>(p[0] << 8 | p[1]); }

/// The registers one request writes: a table, a start address and the new 16-bit values (coils:
/// one 0/1 value per bit).
struct WriteRequest {
  RegisterTable table = RegisterTable::holding;
  int address = 0;
  std::vector<std::uint16_t> values;
};

/// Decodes the write part of FC 5, 6, 15, 16 and 23 (`pdu` starts at the function code);
/// nullopt for reads and for anything too short (modbus_reply rejects those itself).
std::optional<WriteRequest> parse_write(const std::uint8_t* pdu, int pdu_len) {
  auto need = [&](int n) { return pdu_len >= n; };
  WriteRequest w;
  switch (pdu[0]) {
    case MODBUS_FC_WRITE_SINGLE_COIL:
      if (!need(5)) return std::nullopt;
      w.table = RegisterTable::coil;
      w.address = be16(pdu + 1);
      w.values = {static_cast<std::uint16_t>(be16(pdu + 3) == 0xFF00 ? 1 : 0)};
      return w;
    case MODBUS_FC_WRITE_SINGLE_REGISTER:
      if (!need(5)) return std::nullopt;
      w.address = be16(pdu + 1);
      w.values = {be16(pdu + 3)};
      return w;
    case MODBUS_FC_WRITE_MULTIPLE_COILS: {
      if (!need(6)) return std::nullopt;
      w.table = RegisterTable::coil;
      w.address = be16(pdu + 1);
      const int n = be16(pdu + 3);
      if (!need(6 + (n + 7) / 8)) return std::nullopt;
      for (int i = 0; i < n; ++i)
        w.values.push_back(static_cast<std::uint16_t>((pdu[6 + i / 8] >> (i % 8)) & 1));
      return w;
    }
    case MODBUS_FC_WRITE_MULTIPLE_REGISTERS:
    case MODBUS_FC_WRITE_AND_READ_REGISTERS: {
      const int at = pdu[0] == MODBUS_FC_WRITE_MULTIPLE_REGISTERS ? 1 : 5;
      if (!need(at + 5)) return std::nullopt;
      w.address = be16(pdu + at);
      const int n = be16(pdu + at + 2);
      if (!need(at + 5 + 2 * n)) return std::nullopt;
      for (int i = 0; i < n; ++i) w.values.push_back(be16(pdu + at + 5 + 2 * i));
      return w;
    }
    default:
      return std::nullopt;
  }
}

/// The raw words of a status or output value (bits, not amperes) for `spec`'s type.
std::optional<RegisterWords> raw_words(const RegisterSpec& spec, std::uint32_t value) {
  RegisterWords w;
  switch (spec.type) {
    case RegisterType::int16:
    case RegisterType::uint16:
      w.words[0] = static_cast<std::uint16_t>(value & 0xFFFFu);
      w.count = 1;
      return w;
    case RegisterType::int32:
    case RegisterType::uint32: {
      const auto hi = static_cast<std::uint16_t>(value >> 16);
      const auto lo = static_cast<std::uint16_t>(value & 0xFFFFu);
      w.words = spec.word_order == WordOrder::big ? std::array{hi, lo} : std::array{lo, hi};
      w.count = 2;
      return w;
    }
    case RegisterType::float32: {
      RegisterSpec unit = spec;
      unit.scale = 1.0;
      unit.offset = 0.0;
      auto r = encode_register(unit, static_cast<double>(value));
      if (!r) return std::nullopt;
      return r.value();
    }
  }
  return std::nullopt;
}

bool overlaps(const RegisterSpec& spec, const WriteRequest& w) {
  if (spec.table != w.table) return false;
  const int n = static_cast<int>(register_word_count(spec));
  const int end = w.address + static_cast<int>(w.values.size());
  return spec.address < end && w.address < spec.address + n;
}

class ModbusServer final : public Server {
 public:
  ModbusServer(std::string name, ModbusSettings settings, std::vector<int> axes,
               SimulatedFacility& facility)
      : name_(std::move(name)), settings_(std::move(settings)), axes_(std::move(axes)),
        facility_(facility) {
    if (settings_.channels.empty() || settings_.channels.size() != axes_.size())
      throw std::invalid_argument(name_ + ": " + std::to_string(settings_.channels.size()) +
                                  " register channels for " + std::to_string(axes_.size()) +
                                  " axes");
    for (int a : axes_) {
      if (a < 0 || a > 2) throw std::invalid_argument(name_ + ": axis not in 0..2");
    }
    build_mapping();
    if (const auto* tcp = std::get_if<TcpEndpoint>(&settings_.link)) {
      host_ = tcp->host.empty() ? "127.0.0.1" : tcp->host;
      listen(tcp->port);
      port_ = net::local_port(listen_.get());
    } else {
      open_rtu(std::get<SerialLine>(settings_.link));
    }
    thread_.start([this] { run(); });
  }

  ~ModbusServer() override { stop(); }

  void stop() noexcept override { thread_.stop(); }

  std::string describe() const override {
    std::string axes;
    for (int a : axes_) axes += (axes.empty() ? "" : ",") + std::to_string(a);
    if (const auto* line = std::get_if<SerialLine>(&settings_.link)) {
      return name_ + ": modbus-rtu on " + line->device + " (" + std::to_string(line->baud) + " " +
             std::to_string(line->data_bits) + line->parity + std::to_string(line->stop_bits) +
             ", unit " + std::to_string(settings_.unit) + ", axes " + axes + ")";
    }
    return name_ + ": modbus-tcp on " + host_ + ":" + std::to_string(port_) + " (unit " +
           std::to_string(settings_.unit) + ", axes " + axes + ")";
  }

  std::uint16_t port() const override { return port_; }

 private:
  void build_mapping() {
    int bits = 0, input = 0, holding = 0;
    auto reserve = [&](const std::optional<RegisterSpec>& spec) {
      if (!spec) return;
      const int end = spec->address + static_cast<int>(register_word_count(*spec));
      if (spec->address < 0 || end > 0x10000)
        throw std::invalid_argument(name_ + ": register address outside 0..65535");
      int& n = spec->table == RegisterTable::coil    ? bits
               : spec->table == RegisterTable::input ? input
                                                     : holding;
      n = std::max(n, end);
    };
    for (const ModbusChannel& ch : settings_.channels) {
      reserve(ch.setpoint);
      reserve(ch.readback);
      reserve(ch.measured);
      reserve(ch.output);
      reserve(ch.status);
    }
    mapping_.reset(modbus_mapping_new(bits, 0, holding, input));
    if (!mapping_) throw std::runtime_error(name_ + ": cannot allocate the Modbus mapping");
  }

  ModbusPtr new_context(const std::string& port) const {
    ModbusPtr ctx(modbus_new_tcp_pi(host_.c_str(), port.c_str()));
    if (!ctx) throw std::runtime_error(name_ + ": modbus_new_tcp_pi failed");
    modbus_set_slave(ctx.get(), settings_.unit);
    return ctx;
  }

  void listen(std::uint16_t port) {
    ctx_ = new_context(std::to_string(port));
    const int fd = modbus_tcp_pi_listen(ctx_.get(), 8);
    if (fd < 0)
      throw std::runtime_error(name_ + ": listen on " + host_ + ":" + std::to_string(port) +
                               ": " + std::strerror(errno));
    listen_.reset(fd);
  }

  void open_rtu(const SerialLine& line) {
    ctx_.reset(modbus_new_rtu(line.device.c_str(), static_cast<int>(line.baud), line.parity,
                              line.data_bits, line.stop_bits));
    if (!ctx_) throw std::runtime_error(name_ + ": modbus_new_rtu(" + line.device + ") failed");
    modbus_set_slave(ctx_.get(), settings_.unit);
    if (modbus_connect(ctx_.get()) != 0)
      throw std::runtime_error(name_ + ": open " + line.device + ": " + std::strerror(errno));
  }

  bool is_tcp() const { return std::holds_alternative<TcpEndpoint>(settings_.link); }

  void run() {
    std::uint8_t query[MODBUS_TCP_MAX_ADU_LENGTH];
    while (!thread_.stopping()) {
      const InjectedFaults f = facility_.device_faults(axes_);
      if (is_tcp()) {
        if (f.disconnected) {
          if (listen_.valid()) spdlog::info("{}: simulated disconnect, closing", name_);
          clients_.clear();
          listen_.reset();
          thread_.sleep_s(0.02);
          continue;
        }
        if (!listen_.valid()) {
          try {
            listen(port_);
            spdlog::info("{}: listening again on {}:{}", name_, host_, port_);
          } catch (const std::exception& e) {
            spdlog::warn("{}", e.what());
            thread_.sleep_s(0.1);
            continue;
          }
        }
      }

      std::vector<pollfd> fds{{thread_.wake_fd(), POLLIN, 0}};
      if (is_tcp()) {
        fds.push_back({listen_.get(), POLLIN, 0});
        for (const net::Fd& c : clients_) fds.push_back({c.get(), POLLIN, 0});
      } else {
        fds.push_back({modbus_get_socket(ctx_.get()), POLLIN, 0});
      }
      // A bounded wait so that a fault injected while idle takes effect promptly.
      if (::poll(fds.data(), fds.size(), 50) <= 0) continue;
      if (thread_.stopping()) break;

      if (!is_tcp()) {
        if (fds[1].revents & POLLIN) serve_one(query);
        continue;
      }
      if (fds[1].revents & POLLIN) {
        net::Fd c = net::accept_client(listen_.get());
        if (c.valid()) clients_.push_back(std::move(c));
      }
      for (std::size_t i = 2; i < fds.size(); ++i) {
        if (!(fds[i].revents & (POLLIN | POLLHUP | POLLERR))) continue;
        modbus_set_socket(ctx_.get(), fds[i].fd);
        if (!serve_one(query)) {
          auto it = std::find_if(clients_.begin(), clients_.end(),
                                 [&](const net::Fd& c) { return c.get() == fds[i].fd; });
          if (it != clients_.end()) clients_.erase(it);
        }
      }
      modbus_set_socket(ctx_.get(), -1);
    }
    clients_.clear();
  }

  /// Receives and answers one request; false when the (TCP) connection is finished.
  bool serve_one(std::uint8_t* query) {
    const int len = modbus_receive(ctx_.get(), query);
    // The faults as they are now, not as they were when the poll started.
    const InjectedFaults f = facility_.device_faults(axes_);
    if (len == 0) return true;  // RTU: a frame for another unit
    if (len < 0) {
      if (!is_tcp()) modbus_flush(ctx_.get());  // resynchronise on the next frame
      return !is_tcp();
    }
    if (f.disconnected) return true;  // RTU: a dead device on the bus answers nothing
    if (f.stall_s > 0.0 && !thread_.sleep_s(f.stall_s)) return false;
    if (f.modbus_exception != 0) {
      modbus_reply_exception(ctx_.get(), query, static_cast<unsigned>(f.modbus_exception));
      return true;
    }
    refresh();
    const int hl = modbus_get_header_length(ctx_.get());
    const auto write = parse_write(query + hl, len - hl);
    std::vector<std::optional<double>> setpoints(settings_.channels.size());
    std::vector<std::optional<bool>> outputs(settings_.channels.size());
    if (write) {
      for (std::size_t c = 0; c < settings_.channels.size(); ++c) {
        const ModbusChannel& ch = settings_.channels[c];
        if (overlaps(ch.setpoint, *write)) {
          const auto v = decoded_after(ch.setpoint, *write);
          if (!v || std::abs(*v) > facility_.settings().sources.range_A) {
            modbus_reply_exception(ctx_.get(), query, MODBUS_EXCEPTION_ILLEGAL_DATA_VALUE);
            return true;
          }
          setpoints[c] = *v;
        }
        if (ch.output && overlaps(*ch.output, *write)) {
          RegisterSpec raw = *ch.output;
          raw.scale = 1.0;
          raw.offset = 0.0;
          const auto v = decoded_after(raw, *write);
          if (v) outputs[c] = *v != 0.0;
        }
      }
    }
    // Program the facility before acknowledging: a client that reads the facility right after
    // the reply must see the write, as with a real device.
    for (std::size_t c = 0; c < settings_.channels.size(); ++c) {
      if (setpoints[c]) (void)facility_.set_setpoint(axes_[c], *setpoints[c]);
      if (outputs[c]) facility_.set_output(axes_[c], *outputs[c]);
    }
    return modbus_reply(ctx_.get(), query, len, mapping_.get()) >= 0 || !is_tcp();
  }

  std::uint16_t* words_of(RegisterTable t) {
    return t == RegisterTable::input ? mapping_->tab_input_registers : mapping_->tab_registers;
  }

  /// The value `spec` decodes to once `w` has been applied (the mapping itself unchanged).
  std::optional<double> decoded_after(const RegisterSpec& spec, const WriteRequest& w) {
    std::array<std::uint16_t, 2> words{};
    const std::size_t n = register_word_count(spec);
    for (std::size_t k = 0; k < n; ++k) {
      const int addr = spec.address + static_cast<int>(k);
      const int in_write = addr - w.address;
      if (in_write >= 0 && in_write < static_cast<int>(w.values.size())) {
        words[k] = w.values[static_cast<std::size_t>(in_write)];
      } else if (spec.table == RegisterTable::coil) {
        words[k] = mapping_->tab_bits[addr];
      } else {
        words[k] = words_of(spec.table)[addr];
      }
    }
    auto v = decode_register(spec, std::span<const std::uint16_t>(words.data(), n));
    if (!v || !std::isfinite(v.value())) return std::nullopt;
    return v.value();
  }

  void store(const RegisterSpec& spec, const RegisterWords& w) {
    if (spec.table == RegisterTable::coil) {
      mapping_->tab_bits[spec.address] = w.words[0] != 0 ? 1 : 0;
      return;
    }
    std::uint16_t* tab = words_of(spec.table);
    for (std::size_t k = 0; k < w.count; ++k) tab[spec.address + static_cast<int>(k)] = w.words[k];
  }

  void store_value(const RegisterSpec& spec, double value) {
    // A value the register cannot hold (e.g. a set-point beyond an int16 scale) keeps the
    // previous words, as a real device's firmware would refuse to show it.
    if (auto w = encode_register(spec, value)) store(spec, w.value());
  }

  void store_raw(const RegisterSpec& spec, std::uint32_t value) {
    if (spec.table == RegisterTable::coil) {
      mapping_->tab_bits[spec.address] = value != 0 ? 1 : 0;
      return;
    }
    if (auto w = raw_words(spec, value)) store(spec, *w);
  }

  /// Brings every mapped register up to date with the facility.
  void refresh() {
    for (std::size_t c = 0; c < settings_.channels.size(); ++c) {
      const ModbusChannel& ch = settings_.channels[c];
      const SourceReading s = facility_.read_source(axes_[c]);
      store_value(ch.setpoint, s.setpoint_A);
      if (ch.readback) store_value(*ch.readback, s.setpoint_A);
      if (ch.measured) store_value(*ch.measured, s.measured_A);
      if (ch.output) store_raw(*ch.output, s.output_on ? 1u : 0u);
      if (ch.status) store_raw(*ch.status, s.status);
    }
  }

  std::string name_;
  ModbusSettings settings_;
  std::vector<int> axes_;
  SimulatedFacility& facility_;
  std::string host_;
  std::uint16_t port_ = 0;
  ModbusPtr ctx_;
  net::Fd listen_;
  std::vector<net::Fd> clients_;
  MappingPtr mapping_;
  net::ServerThread thread_;  // last: its thread uses everything above
};

}  // namespace

std::unique_ptr<Server> make_modbus_server(const std::string& name, const ModbusSettings& settings,
                                           const std::vector<int>& axes,
                                           SimulatedFacility& facility) {
  return std::make_unique<ModbusServer>(name, settings, axes, facility);
}

}  // namespace coil::drivers::sim
