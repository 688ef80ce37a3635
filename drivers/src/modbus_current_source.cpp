// ModbusCurrentSource (see modbus_current_source.hpp).
#include "coil/drivers/modbus_current_source.hpp"

#include <array>
#include <cmath>
#include <cstdio>
#include <stdexcept>
#include <utility>

#include "coil/drivers/modbus_codec.hpp"

namespace coil::drivers {
namespace {

// Transaction durations for IoStats, in real time whatever clock the daemon runs on.
using IoClock = std::chrono::steady_clock;

void validate(const std::string& name, const ModbusSettings& s) {
  if (s.channels.empty()) throw std::invalid_argument(name + ": no channels in the register map");
  for (std::size_t c = 0; c < s.channels.size(); ++c) {
    const auto& ch = s.channels[c];
    const std::string where = name + ": channel " + std::to_string(c) + ": ";
    if (ch.setpoint.table != RegisterTable::holding) {
      throw std::invalid_argument(where + "setpoint must be a holding register");
    }
    if (ch.output && ch.output->table == RegisterTable::input) {
      throw std::invalid_argument(where + "output cannot be an input register (read-only)");
    }
    for (const auto* spec : {&ch.setpoint, ch.readback ? &*ch.readback : nullptr,
                             ch.measured ? &*ch.measured : nullptr}) {
      if (spec == nullptr) continue;
      if (spec->table == RegisterTable::coil) {
        throw std::invalid_argument(where + "a current cannot live in a coil");
      }
      if (spec->scale == 0.0 || !std::isfinite(spec->scale) || !std::isfinite(spec->offset)) {
        throw std::invalid_argument(where + "register " + std::to_string(spec->address) +
                                    " needs a finite non-zero scale and a finite offset");
      }
    }
    for (const auto* spec : {&ch.setpoint, ch.readback ? &*ch.readback : nullptr,
                             ch.measured ? &*ch.measured : nullptr,
                             ch.output ? &*ch.output : nullptr, ch.status ? &*ch.status : nullptr}) {
      if (spec != nullptr && (spec->address < 0 || spec->address > 0xFFFF)) {
        throw std::invalid_argument(where + "register address " + std::to_string(spec->address) +
                                    " outside 0..65535");
      }
    }
  }
}

const char* table_label(RegisterTable t) noexcept {
  return t == RegisterTable::input ? "input register" : "holding register";
}

// "status 0x0005: fault bits 0, 2"
std::string fault_text(std::uint32_t status, std::uint32_t mask) {
  const std::uint32_t bits = status & mask;
  if (bits == 0) return {};
  char head[40];
  std::snprintf(head, sizeof head, "status 0x%04X: fault bit%s ", static_cast<unsigned>(status),
                (bits & (bits - 1)) != 0 ? "s" : "");
  std::string text = head;
  bool first = true;
  for (int b = 0; b < 32; ++b) {
    if ((bits >> b) & 1u) {
      if (!first) text += ", ";
      text += std::to_string(b);
      first = false;
    }
  }
  return text;
}

}  // namespace

ModbusCurrentSource::ModbusCurrentSource(std::string name, ModbusSettings settings)
    : name_((validate(name, settings), std::move(name))),
      settings_(std::move(settings)),
      link_(name_, settings_),
      backoff_(settings_.reconnect_min_s, settings_.reconnect_max_s) {}

Result<void> ModbusCurrentSource::open_and_probe() {
  const auto t0 = IoClock::now();
  if (auto r = link_.open(); !r) {
    stats_.record_error(IoClock::now() - t0, r.error().message);
    return r;
  }
  // A TCP connect or an opened serial port proves nothing about the device; one harmless read
  // does. An exception reply still means a live device, so only silence or a broken link fail.
  const auto& ch = settings_.channels.front();
  const RegisterSpec& probe = ch.readback ? *ch.readback : ch.setpoint;
  std::array<std::uint16_t, 2> words{};
  auto r = link_.read(probe.table, probe.address,
                      std::span(words.data(), register_word_count(probe)));
  const auto dt = IoClock::now() - t0;
  if (!r && r.error().code != Errc::device_exception) {
    stats_.record_error(dt, r.error().message);
    link_.close();
    return r;
  }
  stats_.record_ok(dt);
  return {};
}

Result<void> ModbusCurrentSource::connect() {
  backoff_.enable();
  auto r = open_and_probe();
  stats_.set_connected(r.ok());
  if (r) {
    backoff_.connected();
  } else {
    backoff_.lost();
  }
  return r;
}

void ModbusCurrentSource::disconnect() noexcept {
  backoff_.disable();
  link_.close();
  stats_.set_connected(false);
}

void ModbusCurrentSource::lose_link() {
  link_.close();
  backoff_.lost();
  stats_.set_connected(false);
}

Result<void> ModbusCurrentSource::ensure_link() {
  return reopen_if_due(link_, backoff_, stats_, name_, [&] { return open_and_probe(); });
}

template <class Op>
Result<void> ModbusCurrentSource::transact(Op&& op) {
  if (auto r = ensure_link(); !r) return r;
  for (int attempt = 0;; ++attempt) {
    const auto t0 = IoClock::now();
    Result<void> r = op();
    const auto dt = IoClock::now() - t0;
    if (r) {
      stats_.record_ok(dt);
      return r;
    }
    stats_.record_error(dt, r.error().message);
    switch (r.error().code) {
      case Errc::timeout:
      case Errc::protocol_error:
        // A late or garbled reply must not be taken as the answer to the next request.
        link_.flush();
        if (r.error().code == Errc::timeout && attempt < settings_.retries) continue;
        return r;
      case Errc::io_error:
        lose_link();
        return r;
      default:
        return r;
    }
  }
}

Result<void> ModbusCurrentSource::check_channel(std::size_t channel) const {
  if (channel < settings_.channels.size()) return {};
  return make_error(Errc::invalid_argument, name_ + ": no channel " + std::to_string(channel) +
                                                " (has " +
                                                std::to_string(settings_.channels.size()) + ")");
}

Result<RegisterWords> ModbusCurrentSource::encode(const RegisterSpec& spec, double value) const {
  auto encoded = encode_register(spec, value);
  if (!encoded) return Error{encoded.error().code, name_ + ": " + encoded.error().message};
  return encoded;
}

Result<void> ModbusCurrentSource::write_value(const RegisterSpec& spec, double value) {
  auto encoded = encode(spec, value);
  if (!encoded) return encoded.error();
  const RegisterWords w = encoded.value();
  return transact([&]() -> Result<void> {
    if (spec.table == RegisterTable::coil) return link_.write_coil(spec.address, w.words[0] != 0);
    return link_.exchange(ModbusWrite{spec.address, w.span()}, {});
  });
}

Result<void> ModbusCurrentSource::set_current(std::size_t channel, double amps) {
  if (auto r = check_channel(channel); !r) return r;
  return write_value(settings_.channels[channel].setpoint, amps);
}

Result<void> ModbusCurrentSource::set_output(std::size_t channel, bool on) {
  if (auto r = check_channel(channel); !r) return r;
  const auto& ch = settings_.channels[channel];
  if (!ch.output) {
    return make_error(Errc::invalid_argument,
                      name_ + ": channel " + std::to_string(channel) + " has no output register");
  }
  RegisterSpec spec = *ch.output;
  // The output register holds a 0/1 state, not a current: write the raw count.
  spec.scale = 1.0;
  spec.offset = 0.0;
  return write_value(spec, on ? 1.0 : 0.0);
}

Result<ChannelState> ModbusCurrentSource::exchange_channel(std::size_t channel,
                                                           const std::optional<ModbusWrite>& write) {
  const auto& ch = settings_.channels[channel];
  // The registers of a ChannelState, in the order they are read.
  const RegisterSpec& setpoint = ch.readback ? *ch.readback : ch.setpoint;
  const std::array<const RegisterSpec*, 4> specs{&setpoint, ch.measured ? &*ch.measured : nullptr,
                                                 ch.output ? &*ch.output : nullptr,
                                                 ch.status ? &*ch.status : nullptr};
  std::array<std::array<std::uint16_t, 2>, 4> words{};
  std::array<std::span<std::uint16_t>, 4> got{};  // per entry of `specs`
  std::array<ModbusRead, 4> reads;
  std::size_t n = 0;
  for (std::size_t i = 0; i < specs.size(); ++i) {
    if (specs[i] == nullptr) continue;
    got[i] = std::span(words[i].data(), register_word_count(*specs[i]));
    reads[n++] = {specs[i]->table, specs[i]->address, got[i]};
  }
  if (auto r = transact([&] { return link_.exchange(write, std::span(reads.data(), n)); }); !r) {
    return r.error();
  }
  const auto current = [&](std::size_t i) -> Result<double> {
    auto v = decode_register(*specs[i], got[i]);
    if (!v) return Error{v.error().code, name_ + ": " + v.error().message};
    // A float32 register can hold NaN or Inf: the device's number, and no current.
    if (!std::isfinite(v.value())) {
      return make_error(Errc::device_fault, name_ + ": " + table_label(specs[i]->table) + " " +
                                                std::to_string(specs[i]->address) +
                                                ": not a finite current (" +
                                                std::to_string(v.value()) + ")");
    }
    return v;
  };
  // An output or status register holds a raw state, not a current.
  const auto raw = [&](std::size_t i) { return register_raw(*specs[i], got[i]); };
  ChannelState state;
  auto sp = current(0);
  if (!sp) return sp.error();
  state.setpoint_A = sp.value();
  if (ch.measured) {
    auto m = current(1);
    if (!m) return m.error();
    state.measured_A = m.value();
  }
  if (ch.output) state.output_on = raw(2) != 0;
  if (ch.status) {
    state.status = raw(3);
    state.fault = fault_text(state.status, ch.status_fault_mask);
  }
  return state;
}

double ModbusCurrentSource::quantise(std::size_t channel, double amps) const {
  if (channel >= settings_.channels.size()) return amps;
  const RegisterSpec& spec = settings_.channels[channel].setpoint;
  const auto words = encode_register(spec, amps);
  if (!words) return amps;  // the write refuses it, naming the register
  const auto held = decode_register(spec, words.value().span());
  return held ? held.value() : amps;
}

double ModbusCurrentSource::resolution_A(std::size_t channel) const {
  if (channel >= settings_.channels.size()) return 0.0;
  return register_step(settings_.channels[channel].setpoint);
}

Result<ChannelState> ModbusCurrentSource::read_channel(std::size_t channel) {
  if (auto r = check_channel(channel); !r) return r.error();
  return exchange_channel(channel, std::nullopt);
}

Result<ChannelState> ModbusCurrentSource::set_current_and_read(std::size_t channel, double amps) {
  if (auto r = check_channel(channel); !r) return r.error();
  const RegisterSpec& spec = settings_.channels[channel].setpoint;
  auto encoded = encode(spec, amps);
  if (!encoded) return encoded.error();
  const RegisterWords w = encoded.value();
  return exchange_channel(channel, ModbusWrite{spec.address, w.span()});
}

}  // namespace coil::drivers
